"""Typed configuration: ``[machine]``, ``[head]`` and ``[print]`` sections of a TOML file.

Validation is pydantic's; every problem becomes one :class:`ConfigError` line that names the key.
Lengths are mm, speeds mm/s (U: deg/s), accelerations mm/s^2 (U: deg/s^2), angles degrees.
"""

from __future__ import annotations

import math
import os
import stat
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import annotated_types
import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator
from pydantic.fields import FieldInfo

from .errors import ConfigError


@dataclass(frozen=True)
class Unit:
    """Annotated marker: the unit a bounded field's error message states."""

    name: str


def _listed_tuple(value):
    """TOML arrays are lists; strict validation wants a tuple for a ``tuple[...]`` field."""
    return tuple(value) if isinstance(value, list) else value


def bounded(lo: float, hi: float, unit: str, *, above: bool = False):
    """A float in ``[lo, hi]`` (``(lo, hi]`` when ``above``); every float here is also finite."""
    return Annotated[float, Field(gt=lo) if above else Field(ge=lo), Field(le=hi), Unit(unit)]


# The sane ranges, all in this one place (PrusaSlicer's where it has one). Besides these, the
# layer heights and the line width are bounded by the nozzle diameter: see NOZZLE_BOUNDS.
Fraction = bounded(0.0, 1.0, "")
Coord = bounded(-10_000.0, 10_000.0, "mm")
Limits = Annotated[tuple[Coord, Coord], BeforeValidator(_listed_tuple)]
Distance = bounded(0.0, 1000.0, "mm")
Spacing = bounded(0.0, 1000.0, "mm", above=True)
Speed = bounded(0.0, 1000.0, "mm/s", above=True)
AngularSpeed = bounded(0.0, 36_000.0, "deg/s", above=True)
Accel = bounded(0.0, 100_000.0, "mm/s^2", above=True)
AngularAccel = bounded(0.0, 1_000_000.0, "deg/s^2", above=True)
Jerk = bounded(0.0, 1000.0, "mm/s")
AngularJerk = bounded(0.0, 36_000.0, "deg/s")
Count = bounded(0.0, 100_000.0, "", above=True)
Temperature = bounded(0.0, 500.0, "degC")
LayerHeight = bounded(0.02, 2.0, "mm")
Angle = bounded(-360.0, 360.0, "deg")
LineWidth = bounded(0.0, 6.0, "mm", above=True)
RetractLength = bounded(0.0, 20.0, "mm")
Microsteps = bounded(0.0, 256.0, "", above=True)
NozzleDiameter = bounded(0.05, 2.0, "mm")
FilamentDiameter = bounded(1.0, 3.5, "mm")
BedTemperature = bounded(0.0, 200.0, "degC")
#: a material's name as the header writes it (``; mnslice:materials``): no spaces
MaterialName = Annotated[str, Field(pattern=r"^\S{1,64}$")]

# {field: (low, high)} as multiples of head.nozzle_diameter (PrusaSlicer: a layer no higher
# than the nozzle, an extrusion narrower than 3 nozzles); checked once the whole config is read.
NOZZLE_BOUNDS: dict[str, tuple[float | None, float | None]] = {
    "layer_height": (None, 1.0),
    "first_layer_height": (None, 1.0),
    "line_width": (1.0, 3.0),
}

WIDTH_PER_DIAMETER = 1.125   # PrusaSlicer's default extrusion width: 1.125 x the nozzle diameter

RANGE_ERRORS = {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class MachineConfig(_Section):
    platform_radius: Spacing = 100.0
    x_limits: Limits = (-150.0, 150.0)
    y_limits: Limits = (-150.0, 150.0)
    max_z: Spacing = 150.0
    # per-axis limits for the time model and the firmware lines
    max_speed_xy: Speed = 200.0
    max_speed_z: Speed = 12.0
    max_speed_u: AngularSpeed = 180.0
    max_speed_e: Speed = 60.0
    accel_xy: Accel = 1000.0
    accel_z: Accel = 200.0
    accel_u: AngularAccel = 720.0
    accel_e: Accel = 3000.0
    jerk_xy: Jerk = 8.0
    jerk_z: Jerk = 0.4
    jerk_u: AngularJerk = 10.0
    jerk_e: Jerk = 5.0
    travel_speed: Speed = 120.0
    z_speed: Speed = 10.0
    rotation_speed: AngularSpeed = 90.0
    retract_length: RetractLength = 0.8
    retract_speed: Speed = 35.0
    retract_min_travel: Distance = 2.0
    # firmware: U drive = 15-tooth pinion on a 70-tooth platform gear (thesis table 5)
    u_motor_steps: Count = 200.0
    u_microsteps: Microsteps = 16.0
    u_pinion_teeth: Count = 15.0
    u_gear_teeth: Count = 70.0
    start_gcode: str = "G28 X Y Z\n"
    end_gcode: str = "M104 S0\nG28 X\nM84\n"

    @model_validator(mode="after")
    def _limits(self) -> "MachineConfig":
        for name in ("x_limits", "y_limits"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: low end {lo} must be below high end {hi}")
        return self


class HeadConfig(_Section):
    layout: Literal["linear", "polygon", "custom"] = "linear"
    nozzles: Annotated[int, Field(ge=1, le=16)] = 1
    pitch: Spacing = 20.0
    side: Spacing = 20.0
    offsets: list[Limits] | None = None
    nozzle_diameter: NozzleDiameter = 0.4
    filament_diameter: FilamentDiameter = 1.75
    temperature: Temperature = 210.0
    bed_temperature: BedTemperature = 0.0
    # contract 2's optional per-nozzle header lines (one value per nozzle). With uniform
    # nozzles the planner lays print.line_width, so line_widths must state it for every nozzle;
    # with nozzle_diameters of different sizes each nozzle lays its own width (planner.sizes),
    # line_widths defaulting to 1.125 x each diameter (PrusaSlicer's default extrusion width)
    line_widths: list[LineWidth] | None = None
    materials: list[MaterialName] | None = None
    nozzle_diameters: list[NozzleDiameter] | None = None

    @model_validator(mode="after")
    def _per_nozzle(self) -> "HeadConfig":
        for name in ("line_widths", "materials", "nozzle_diameters"):
            values = getattr(self, name)
            if values is not None and len(values) != self.nozzles:
                raise ValueError(f"{name}: {len(values)} values given for {self.nozzles} nozzles")
        if self.nozzle_diameters is not None and self.nozzle_diameters[0] != self.nozzle_diameter:
            raise ValueError(f"nozzle_diameters: nozzle 1's {self.nozzle_diameters[0]:g} mm differs "
                             f"from nozzle_diameter {self.nozzle_diameter:g} mm")
        return self

    def diameters(self) -> list[float]:
        """Each nozzle's diameter (mm): ``nozzle_diameters``, else ``nozzle_diameter`` for all."""
        return list(self.nozzle_diameters or [self.nozzle_diameter] * self.nozzles)

    def bead_widths(self) -> list[float] | None:
        """Each nozzle's line width where the head states them (``line_widths``, else with
        ``nozzle_diameters`` 1.125 x each diameter); None: every nozzle lays print.line_width."""
        if self.line_widths is not None:
            return list(self.line_widths)
        if self.nozzle_diameters is not None:
            return [round(WIDTH_PER_DIAMETER * d, 4) for d in self.nozzle_diameters]
        return None

    @model_validator(mode="after")
    def _offsets(self) -> "HeadConfig":
        if self.layout == "custom":
            if self.offsets is None:
                raise ValueError("offsets: required when layout = 'custom'")
            if len(self.offsets) != self.nozzles:
                raise ValueError(
                    f"offsets: {len(self.offsets)} offsets given for {self.nozzles} nozzles")
            if tuple(self.offsets[0]) != (0.0, 0.0):
                raise ValueError("offsets: the first nozzle must be at 0,0")
        if self.layout == "polygon" and self.nozzles < 3:
            raise ValueError("nozzles: a polygon head needs at least 3 nozzles")
        return self

    def offset_array(self) -> np.ndarray:
        """Nozzle offsets in the machine frame, ``(n, 2) float``, nozzle 1 at the origin."""
        from .frames import head_offsets

        return head_offsets(self.layout, self.nozzles, self.pitch, self.side, self.offsets)


class PrintConfig(_Section):
    layer_height: LayerHeight = 0.2
    first_layer_height: LayerHeight = 0.2
    line_width: LineWidth = 0.45
    perimeters: Annotated[int, Field(ge=0, le=20)] = 2
    top_solid_layers: Annotated[int, Field(ge=0, le=100)] = 3
    bottom_solid_layers: Annotated[int, Field(ge=0, le=100)] = 3
    infill_pattern: Literal["rectilinear", "concentric", "honeycomb", "gyroid"] = "rectilinear"
    infill_density: Fraction = 0.2
    infill_angle: Angle = 45.0
    external_perimeter_first: bool = False
    skirt_loops: Annotated[int, Field(ge=0, le=20)] = 1
    skirt_distance: Distance = 3.0
    copy_gap: Distance = 3.0  # plates: the smallest distance between two parts (mnslice.plates)
    brim_width: Distance = 0.0     # mm of brim around the first layer's outline (Skirt/Brim)
    perimeter_speed: Speed = 40.0
    external_perimeter_speed: Speed = 30.0
    infill_speed: Speed = 60.0
    solid_infill_speed: Speed = 40.0
    top_solid_infill_speed: Speed = 30.0
    skirt_speed: Speed = 30.0
    gap_fill_speed: Speed = 20.0   # thin walls go at external_perimeter_speed
    coarse_solid_infill: bool = False  # nozzles of different sizes: the coarse ones lay the solid infill (planner.sizes)
    solid_gap_fill: bool = True    # gap fill in the strips solid lines leave, inside perimeters (planner.solidgaps)
    strip_walls: bool = True       # narrow straight islands as lines along them where faster (planner.strips)
    arc_infill: bool = True        # rings round the platform axis filled in arcs where faster (planner.arcs)
    joint_materials: bool = True   # several materials: one band lays both groups' infill where faster (planner.groups)
    first_layer_speed: Speed = 20.0
    # planner: "thesis" = Mhatre 2019 as published (uni-directional passes, perimeter pairs
    # turning at every vertex); "fast" = bi-directional serpentine bands, one-nozzle perimeters
    strategy: Literal["thesis", "fast"] = "fast"
    # overhangs (slicer.overhang, slicer.support; PrusaSlicer's names and behaviour)
    overhang_speed: Speed = 15.0
    bridge_speed: Speed = 25.0
    bridge_angle: Angle | None = None        # None: the direction that anchors both ends best
    support: Literal["none", "buildplate", "everywhere"] = "none"
    support_angle: bounded(0.0, 90.0, "deg", above=True) = 45.0  # faces flatter than this need support
    support_z_gap: Annotated[int, Field(ge=0, le=10)] = 1        # layers between support and part
    support_xy_gap: Distance = 0.6
    support_density: bounded(0.0, 1.0, "", above=True) = 0.2
    support_interface_layers: Annotated[int, Field(ge=0, le=20)] = 2
    support_speed: Speed = 50.0
    # orientation (slicer.orient): keep the file's, lay it on its largest resting face, or
    # time the leading resting faces' plans (and the file's own) and keep the fastest
    orient: Literal["keep", "auto", "flat"] = "keep"
    orient_candidates: Annotated[int, Field(ge=1, le=12)] = 3   # auto: real plans besides keep


class Config(_Section):
    machine: MachineConfig = MachineConfig()
    head: HeadConfig = HeadConfig()
    print: PrintConfig = PrintConfig()

    @model_validator(mode="after")
    def _cross(self) -> "Config":
        for key, relative in NOZZLE_BOUNDS.items():
            _check_nozzle_bound(key, getattr(self.print, key), relative, self.head.nozzle_diameter)
        if self.head.nozzle_diameters is not None:
            _check_nozzle_sizes(self)
        elif self.head.line_widths is not None:
            _check_stated_widths(self)
        if self.head.nozzles > 1:
            offs = self.head.offset_array()
            d = np.linalg.norm(offs[:, None, :] - offs[None, :, :], axis=-1)
            d = d[~np.eye(len(offs), dtype=bool)]
            if d.min() < self.print.line_width:
                raise ValueError(
                    f"head: nozzle pitch {d.min():.3g} mm is smaller than the line width "
                    f"{self.print.line_width} mm")
        return self

    @property
    def filament_area(self) -> float:
        return math.pi * (self.head.filament_diameter / 2.0) ** 2

    def e_per_mm(self, height: float) -> float:
        """Filament length per mm of track at layer height ``height`` (contract bead model)."""
        return self.print.line_width * height / self.filament_area


def _check_nozzle_sizes(cfg: "Config") -> None:
    """With ``nozzle_diameters``: nozzle 1's width is ``print.line_width`` (the header's
    ``line_width``), each nozzle's within PrusaSlicer's 1..3 diameters, and nozzles of
    different sizes need the ``fast`` planner (:mod:`mnslice.planner.sizes`)."""
    h = cfg.head
    widths = h.bead_widths()
    if abs(widths[0] - cfg.print.line_width) > 1e-9:
        raise ValueError(f"head.line_widths: nozzle 1's width {widths[0]:g} mm differs from "
                         f"print.line_width {cfg.print.line_width:g} mm")
    lo, hi = NOZZLE_BOUNDS["line_width"]
    for k, (w, d) in enumerate(zip(widths, h.nozzle_diameters)):
        if not lo * d - 1e-9 <= w <= hi * d + 1e-9:
            raise ValueError(f"head.line_widths[{k}]: {w:g} mm is outside the sane range "
                             f"[{lo * d:g}, {hi * d:g}] mm for nozzle {k + 1}'s {d:g} mm")
    if len(set(h.nozzle_diameters)) > 1 and cfg.print.strategy != "fast":
        raise ValueError("head.nozzle_diameters: nozzles of different sizes need strategy = 'fast'")


def _check_stated_widths(cfg: "Config") -> None:
    """``line_widths`` without ``nozzle_diameters``: the planner lays ``print.line_width`` with
    every nozzle, so a stated width that differs would write a header the program contradicts."""
    for k, w in enumerate(cfg.head.line_widths):
        if abs(w - cfg.print.line_width) > 1e-9:
            raise ValueError(f"head.line_widths[{k}]: {w:g} mm differs from print.line_width "
                             f"{cfg.print.line_width:g} mm, which every nozzle lays without "
                             "nozzle_diameters (give nozzle_diameters for nozzles of their own widths)")


def _bounds(field: FieldInfo) -> tuple[float, float, bool, str]:
    """``(low, high, low_is_open, unit)`` of a :func:`bounded` field (infinite ends when unbounded)."""
    lo, hi, lo_open, unit = -math.inf, math.inf, False, ""
    for m in field.metadata:
        if isinstance(m, annotated_types.Ge):
            lo = m.ge
        elif isinstance(m, annotated_types.Gt):
            lo, lo_open = m.gt, True
        elif isinstance(m, annotated_types.Le):
            hi = m.le
        elif isinstance(m, Unit):
            unit = m.name
    return lo, hi, lo_open, unit


def _range_text(lo: float, hi: float, lo_open: bool, unit: str) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]" + (f" {unit}" if unit else "")


def _check_nozzle_bound(key: str, value: float, relative: tuple[float | None, float | None],
                        nozzle: float) -> None:
    lo, hi, lo_open, unit = _bounds(PrintConfig.model_fields[key])
    if relative[0] is not None and relative[0] * nozzle >= lo:
        lo, lo_open = relative[0] * nozzle, False
    if relative[1] is not None:
        hi = min(hi, relative[1] * nozzle)
    if value < lo or (lo_open and value == lo) or value > hi:
        raise ValueError(f"print.{key}: {value:g} {unit} is outside the sane range "
                         f"{_range_text(lo, hi, lo_open, unit)} for head.nozzle_diameter = {nozzle:g} mm")


def _field(loc: tuple) -> FieldInfo | None:
    """The section field at ``loc`` (``(section, key, ...)``), None for anything else."""
    section = Config.model_fields.get(loc[0]) if loc else None
    if section is None or len(loc) != 2:
        return None
    return section.annotation.model_fields.get(loc[1])


def _nozzle_note(key: str) -> str:
    lo, hi = NOZZLE_BOUNDS.get(key, (None, None))
    notes = [f"{word} {f:g} x head.nozzle_diameter" for word, f in (("at least", lo), ("at most", hi))
             if f is not None]
    return f", and {' and '.join(notes)}" if notes else ""


def _format_error(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in first["loc"]).lstrip(".")
    msg = first["msg"].removeprefix("Value error, ")
    field = _field(first["loc"])
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif field is not None and first["type"] in RANGE_ERRORS:
        msg = (f"{first['input']:g} is outside the sane range {_range_text(*_bounds(field))}"
               f"{_nozzle_note(first['loc'][1])}")
    elif not isinstance(first["input"], (dict, list, tuple)):
        msg += f", got {first['input']!r}"
    where = f"{source}: " if source else ""
    return f"{where}{loc}: {msg}" if loc else f"{where}{msg}"


def config_from_dict(data: dict, source: str = "") -> Config:
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError("invalid config " + _format_error(err, source)) from None


def one_nozzle_config(cfg: Config) -> Config:
    """``cfg`` with its head replaced by nozzle 1 alone: machine and print settings identical
    (the ``single`` twin every preset is measured against, and the one-nozzle layer plans)."""
    data = cfg.model_dump()
    data["head"].update(layout="linear", nozzles=1, offsets=None)
    for key in ("line_widths", "materials", "nozzle_diameters"):   # per-nozzle lists: nozzle 1's
        if data["head"].get(key) is not None:
            data["head"][key] = data["head"][key][:1]
    return config_from_dict(data, "single")


def config_path(path: str | Path) -> Path:
    """``path`` when something is there (`_read_config_text` then says what it is), else the
    shipped preset of that name (``square4``, ``rip/square4``: see ``mnslice presets``). A path
    that does not exist and is no preset is an error naming the presets; one that cannot even
    be looked up (a name too long) is left to the reader's error."""
    from .shipped import preset_names, preset_path

    given = Path(path)
    try:
        os.lstat(given)
        return given
    except FileNotFoundError:
        pass
    except OSError:
        return given
    found = preset_path(str(path))
    if found is None:
        raise ConfigError(f"config file not found: {given} (nor a preset: {', '.join(preset_names())})")
    return found


FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
              (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
              (stat.S_ISSOCK, "a socket"))


def _read_config_text(p: Path) -> str:
    """The text of the config file ``p``; anything but a readable regular file is a ConfigError."""
    try:
        mode = p.stat().st_mode
        for is_kind, kind in FILE_KINDS:
            if is_kind(mode):
                raise ConfigError(f"config {p} is {kind}, not a file")
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"invalid config {p}: not valid TOML ({err})") from None
    except OSError as err:
        raise ConfigError(f"cannot read config {p}: {err.strerror}") from None


def _check_sections(data: dict, source: str) -> None:
    """Each section present is one TOML table (``[print]``), not an array of them or a value."""
    for section in Config.model_fields:
        value = data.get(section, {})
        if isinstance(value, list):
            raise ConfigError(f"invalid config {source}: {section}: an array of tables "
                              f"[[{section}]]; write one table [{section}]")
        if not isinstance(value, dict):
            raise ConfigError(f"invalid config {source}: {section}: must be a table "
                              f"[{section}], got {value!r}")


def load_config(path: str | Path | None, overrides: dict | None = None) -> Config:
    """Read and validate a TOML file or a preset (:func:`config_path`); ``overrides`` is
    ``{section: {key: value}}``."""
    data: dict = {}
    source = ""
    if path is not None:
        p = config_path(path)
        source = str(p)
        try:
            data = tomllib.loads(_read_config_text(p))
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"invalid config {p}: not valid TOML ({err})") from None
        _check_sections(data, source)
    for section, values in (overrides or {}).items():
        sec = dict(data.get(section, {}))
        sec.update({k: v for k, v in values.items() if v is not None})
        data[section] = sec
    return config_from_dict(data, source)

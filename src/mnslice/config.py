"""Typed configuration: ``[machine]``, ``[head]`` and ``[print]`` sections of a TOML file.

Validation is pydantic's; every problem becomes one :class:`ConfigError` line that names the key.
Lengths are mm, speeds mm/s (U: deg/s), accelerations mm/s^2 (U: deg/s^2), angles degrees.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import ConfigError

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MachineConfig(_Section):
    platform_radius: Pos = 100.0
    x_limits: tuple[float, float] = (-150.0, 150.0)
    y_limits: tuple[float, float] = (-150.0, 150.0)
    max_z: Pos = 150.0
    # per-axis limits for the time model and the firmware lines
    max_speed_xy: Pos = 200.0
    max_speed_z: Pos = 12.0
    max_speed_u: Pos = 180.0
    max_speed_e: Pos = 60.0
    accel_xy: Pos = 1000.0
    accel_z: Pos = 200.0
    accel_u: Pos = 720.0
    accel_e: Pos = 3000.0
    jerk_xy: NonNeg = 8.0
    jerk_z: NonNeg = 0.4
    jerk_u: NonNeg = 10.0
    jerk_e: NonNeg = 5.0
    travel_speed: Pos = 120.0
    z_speed: Pos = 10.0
    rotation_speed: Pos = 90.0
    retract_length: NonNeg = 0.8
    retract_speed: Pos = 35.0
    retract_min_travel: NonNeg = 2.0
    # firmware: U drive = 15-tooth pinion on a 70-tooth platform gear (thesis table 5)
    u_motor_steps: Pos = 200.0
    u_microsteps: Pos = 16.0
    u_pinion_teeth: Pos = 15.0
    u_gear_teeth: Pos = 70.0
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
    pitch: Pos = 20.0
    side: Pos = 20.0
    offsets: list[tuple[float, float]] | None = None
    nozzle_diameter: Pos = 0.4
    filament_diameter: Pos = 1.75
    temperature: NonNeg = 210.0
    bed_temperature: NonNeg = 0.0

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
    layer_height: Pos = 0.2
    first_layer_height: Pos = 0.2
    line_width: Pos = 0.45
    perimeters: Annotated[int, Field(ge=0, le=20)] = 2
    top_solid_layers: Annotated[int, Field(ge=0, le=100)] = 3
    bottom_solid_layers: Annotated[int, Field(ge=0, le=100)] = 3
    infill_pattern: Literal["rectilinear", "concentric"] = "rectilinear"
    infill_density: Annotated[float, Field(ge=0, le=1)] = 0.2
    infill_angle: float = 45.0
    external_perimeter_first: bool = False
    skirt_loops: Annotated[int, Field(ge=0, le=20)] = 1
    skirt_distance: NonNeg = 3.0
    perimeter_speed: Pos = 40.0
    external_perimeter_speed: Pos = 30.0
    infill_speed: Pos = 60.0
    solid_infill_speed: Pos = 40.0
    top_solid_infill_speed: Pos = 30.0
    skirt_speed: Pos = 30.0
    first_layer_speed: Pos = 20.0
    # planner: "thesis" = Mhatre 2019 as published (uni-directional passes, perimeter pairs
    # turning at every vertex); "fast" = bi-directional serpentine bands, one-nozzle perimeters
    strategy: Literal["thesis", "fast"] = "fast"

    @model_validator(mode="after")
    def _heights(self) -> "PrintConfig":
        if self.layer_height > 0 and self.line_width < self.layer_height:
            raise ValueError("line_width: must not be smaller than layer_height")
        return self


class Config(_Section):
    machine: MachineConfig = MachineConfig()
    head: HeadConfig = HeadConfig()
    print: PrintConfig = PrintConfig()

    @model_validator(mode="after")
    def _cross(self) -> "Config":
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


def _format_error(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"] if not isinstance(p, int) or len(first["loc"]) == 1)
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    msg = msg.removeprefix("Value error, ")
    where = f"{source}: " if source else ""
    return f"{where}{loc}: {msg}" if loc else f"{where}{msg}"


def config_from_dict(data: dict, source: str = "") -> Config:
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        raise ConfigError("invalid config " + _format_error(err, source)) from None


def config_path(path: str | Path) -> Path:
    """``path`` when it is a file, else the shipped preset of that name (``square4``,
    ``rip/square4``: see ``mnslice presets``); anything else is an error naming the presets."""
    from .shipped import preset_names, preset_path

    given = Path(path)
    found = given if given.is_file() else preset_path(str(path))
    if found is None:
        raise ConfigError(f"config file not found: {given} (nor a preset: {', '.join(preset_names())})")
    return found


def load_config(path: str | Path | None, overrides: dict | None = None) -> Config:
    """Read and validate a TOML file or a preset (:func:`config_path`); ``overrides`` is
    ``{section: {key: value}}``."""
    data: dict = {}
    source = ""
    if path is not None:
        p = config_path(path)
        source = str(p)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ConfigError(f"invalid config {p}: not valid TOML ({err})") from None
    for section, values in (overrides or {}).items():
        sec = dict(data.get(section, {}))
        sec.update({k: v for k, v in values.items() if v is not None})
        data[section] = sec
    return config_from_dict(data, source)

"""LayerPlans -> contract G-code text (../shared/spec/gcode-contract.md, version 1).

Each pass becomes one G1 per interval between consecutive on/off events, every nozzle's E its
own length on that interval times ``w h / A_filament`` (0 when off). A nozzle is retracted the
moment it stops and primed just before it starts (stationary E-only lines); between passes
the platform turns and the head travels with every nozzle retracted.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mnslice.config import Config
from mnslice.errors import MnsliceError, PlanError
from mnslice.frames import machine_to_part, part_to_machine
from mnslice.planner.model import LayerPlan, Pass

EPS = 5e-4  # mm: events closer than this merge (positions are written to 1e-3)


def _num(v: float, digits: int = 3) -> str:
    s = f"{v:.{digits}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _pairs(arr: np.ndarray) -> str:
    return " ".join(f"{_num(x, 4)},{_num(y, 4)}" for x, y in arr)


@dataclass
class ProgramInfo:
    source: str
    transform: np.ndarray  # (3, 4)
    extra: dict


class _Writer:
    def __init__(self, cfg: Config, offsets: np.ndarray):
        self.cfg = cfg
        self.offsets = offsets
        self.n = len(offsets)
        self.lines: list[str] = []
        self.pos = np.array([0.0, 0.0])      # machine X, Y of nozzle 1
        self.z = 0.0
        self.u = 0.0
        self.primed = np.ones(self.n, bool)  # nozzles start primed; the first travel retracts
        self.feature: str | None = None
        self.h = cfg.print.layer_height
        self.e_per_mm = cfg.e_per_mm(self.h)
        m = cfg.machine
        self.limits = (m.x_limits, m.y_limits)
        self.violation: str | None = None
        self.prime_at_pass_start = cfg.print.strategy == "fast"

    # ------------------------------------------------------------ words
    def _e(self, values: np.ndarray) -> str:
        return "E" + ":".join(_num(v, 5) for v in values)

    def _check(self, xy: np.ndarray) -> None:
        if self.violation:
            return
        pts = xy[None, :] + self.offsets
        (x0, x1), (y0, y1) = self.limits
        bad = (pts[:, 0] < x0 - 1e-6) | (pts[:, 0] > x1 + 1e-6) | (pts[:, 1] < y0 - 1e-6) | (pts[:, 1] > y1 + 1e-6)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            self.violation = (f"nozzle {k + 1} would leave the travel limits at machine point "
                              f"({pts[k, 0]:.1f}, {pts[k, 1]:.1f}) mm (X {x0:g}..{x1:g}, Y {y0:g}..{y1:g}); "
                              "the head's over-travel does not fit this part")

    def _check_platform(self, xy: np.ndarray, u: float, depositing: np.ndarray) -> None:
        if self.violation:
            return
        q = machine_to_part(xy[None, :] + self.offsets[depositing], u)
        r = float(np.hypot(q[:, 0], q[:, 1]).max())
        if r > self.cfg.machine.platform_radius + 1e-6:
            self.violation = (f"a nozzle would deposit {r:.1f} mm from the platform axis, beyond "
                              f"the platform radius {self.cfg.machine.platform_radius:g} mm")

    def retract(self, mask: np.ndarray) -> None:
        mask = mask & self.primed
        if not mask.any():
            return
        r = self.cfg.machine.retract_length
        if r > 0:
            e = np.where(mask, -r, 0.0)
            f = self.cfg.machine.retract_speed * 60.0 * int(mask.sum())
            self.lines.append(f"G1 {self._e(e)} F{_num(f, 0)}")
        self.primed &= ~mask

    def prime(self, mask: np.ndarray) -> None:
        mask = mask & ~self.primed
        if not mask.any():
            return
        r = self.cfg.machine.retract_length
        if r > 0:
            e = np.where(mask, r, 0.0)
            f = self.cfg.machine.retract_speed * 60.0 * int(mask.sum())
            self.lines.append(f"G1 {self._e(e)} F{_num(f, 0)}")
        self.primed |= mask

    def travel(self, xy: np.ndarray, u: float) -> None:
        moved = np.hypot(*(xy - self.pos)) > EPS
        turned = abs(u - self.u) > 1e-6
        if not (moved or turned):
            return
        words = ["G0"]
        if turned:
            words.append(f"U{_num(u)}")
        if moved:
            words += [f"X{_num(xy[0])}", f"Y{_num(xy[1])}"]
            words.append(f"F{_num(self.cfg.machine.travel_speed * 60.0, 0)}")
        else:
            words.append(f"F{_num(self.cfg.machine.rotation_speed * 60.0, 0)}")
        self.lines.append(" ".join(words))
        self._check(xy)
        self.pos, self.u = np.round(xy, 3), u

    def set_feature(self, feature: str) -> None:
        if feature != self.feature:
            self.lines.append(f";TYPE:{feature}")
            self.feature = feature

    # ------------------------------------------------------------ passes
    def write_pass(self, p: Pass, keep_primed_at_end: np.ndarray, short_hop: bool) -> None:
        """One pass. ``thesis``: every nozzle primed at its start and retracted at its stop with
        the head standing (thesis 3.2.4). ``fast``: the pass's nozzles primed together before
        it moves, each retracted on the move right after its stop (no extra stops)."""
        start_machine = part_to_machine(p.origin, p.u)
        if not p.chain:
            if not short_hop:
                self.retract(self.primed.copy())
            self.travel(start_machine, p.u)
        self.set_feature(p.feature)
        spans = p.spans
        k = spans[:, 0].astype(int)
        if self.prime_at_pass_start:
            members = np.zeros(self.n, bool)
            members[k] = True
            self.prime(members)
        events = np.unique(np.round(np.concatenate([[0.0, p.length], spans[:, 1], spans[:, 2]]) / EPS) * EPS)
        events = events[(events >= -EPS) & (events <= p.length + EPS)]
        f = _num(p.speed * 60.0, 0)
        r = self.cfg.machine.retract_length
        for s0, s1 in zip(events[:-1], events[1:]):
            mid = 0.5 * (s0 + s1)
            on = (spans[:, 1] <= mid) & (spans[:, 2] >= mid)
            depositing = np.zeros(self.n, bool)
            depositing[k[on]] = True
            later = np.zeros(self.n, bool)
            later[k[spans[:, 1] >= mid]] = True
            end = np.round(part_to_machine(p.point(s1), p.u), 3)  # as written
            run = float(np.hypot(*(end - self.pos)))  # E from the written geometry
            e = np.where(depositing, run * self.e_per_mm, 0.0)
            if self.prime_at_pass_start:
                done = self.primed & ~depositing & ~later
                if r > 0:
                    e = np.where(done, -r, e)  # retract at once, on the move
                self.primed &= ~done
                self.prime(depositing)  # a nozzle that was not in the start set (chained)
            else:
                self.retract(self.primed & ~depositing)
                self.prime(depositing)
            if depositing.any():
                self._check_platform(self.pos, p.u, depositing)
                self._check_platform(end, p.u, depositing)
            if depositing.any() or (e != 0).any():
                self.lines.append(f"G1 X{_num(end[0])} Y{_num(end[1])} {self._e(e)} F{f}")
            else:
                self.lines.append(f"G0 X{_num(end[0])} Y{_num(end[1])} F{_num(self.cfg.machine.travel_speed * 60.0, 0)}")
            self._check(end)
            self.pos = end
        self.retract(self.primed & ~keep_primed_at_end)

    def _short_hop(self, p: Pass, q: Pass, min_hop: float) -> bool:
        """Pass ``q`` continues ``p``'s single nozzle after a hop shorter than ``min_hop``."""
        if self.n > 1 and self.cfg.print.strategy == "thesis":
            return False
        one = p.nozzles
        return (len(one) == 1 and np.array_equal(one, q.nozzles) and abs(q.u - p.u) < 1e-9
                and float(np.hypot(*(q.origin - p.end))) < min_hop)

    def write_layer(self, plan: LayerPlan, first: bool) -> None:
        layer = plan.layer
        self.h = layer.height
        self.e_per_mm = self.cfg.e_per_mm(self.h)
        self.retract(self.primed.copy())
        self.lines += [";LAYER_CHANGE", f";Z:{_num(layer.z)}", f";HEIGHT:{_num(layer.height)}",
                       f";LAYER:{layer.index}"]
        self.lines.append(f"G1 Z{_num(layer.z)} F{_num(self.cfg.machine.z_speed * 60.0, 0)}")
        self.z = layer.z
        self.feature = None
        passes = plan.passes
        min_hop = self.cfg.machine.retract_min_travel
        for i, p in enumerate(passes):
            nxt = passes[i + 1] if i + 1 < len(passes) else None
            keep = np.zeros(self.n, bool)
            short_hop = False
            if nxt is not None and nxt.chain:
                ending = p.spans[p.spans[:, 2] >= p.length - EPS, 0].astype(int)
                starting = nxt.spans[nxt.spans[:, 1] <= EPS, 0].astype(int)
                keep[np.intersect1d(ending, starting)] = True
            elif nxt is not None and self._short_hop(p, nxt, min_hop):
                keep[:] = True  # one nozzle, short hop: no retraction (as single-nozzle slicers)
            prev = passes[i - 1] if i else None
            if prev is not None and not p.chain and self._short_hop(prev, p, min_hop):
                short_hop = True
            self.write_pass(p, keep, short_hop)


def header_lines(cfg: Config, offsets: np.ndarray, info: ProgramInfo) -> list[str]:
    h, p, m = cfg.head, cfg.print, cfg.machine
    n = len(offsets)
    tf = " ".join(_num(v, 6) for v in np.asarray(info.transform, float).reshape(-1))
    lines = [
        "; generated by mnslice (4-axis concurrent multi-nozzle G-code)",
        "; mnslice:contract = 1",
        f"; mnslice:nozzles = {n}",
        f"; mnslice:offsets = {_pairs(offsets)}",
        "; mnslice:nozzle_diameters = " + " ".join(_num(h.nozzle_diameter, 4) for _ in range(n)),
        f"; mnslice:filament_diameter = {_num(h.filament_diameter, 4)}",
        f"; mnslice:line_width = {_num(p.line_width, 4)}",
        f"; mnslice:layer_height = {_num(p.layer_height, 4)}",
        f"; mnslice:first_layer_height = {_num(p.first_layer_height, 4)}",
        f"; mnslice:platform_radius = {_num(m.platform_radius, 4)}",
        f"; mnslice:travel_limits = {_num(m.x_limits[0])},{_num(m.x_limits[1])} "
        f"{_num(m.y_limits[0])},{_num(m.y_limits[1])}",
        f"; mnslice:transform = {tf}",
        f"; mnslice:source = {info.source}",
        f"; mnslice:layout = {h.layout}",
        f"; mnslice:strategy = {p.strategy}",
    ]
    lines += [f"; mnslice:{k} = {v}" for k, v in info.extra.items()]
    return lines


def start_lines(cfg: Config, n: int) -> list[str]:
    m, h = cfg.machine, cfg.head
    e = lambda v: ":".join(_num(v, 0) for _ in range(n))  # noqa: E731
    out = ["G21 ; millimetres", "G90 ; absolute positions", "M83 ; relative extrusion",
           f"M201 X{_num(m.accel_xy, 0)} Y{_num(m.accel_xy, 0)} Z{_num(m.accel_z, 0)} "
           f"U{_num(m.accel_u, 0)} E{e(m.accel_e)}",
           f"M203 X{_num(m.max_speed_xy * 60, 0)} Y{_num(m.max_speed_xy * 60, 0)} "
           f"Z{_num(m.max_speed_z * 60, 0)} U{_num(m.max_speed_u * 60, 0)} E{e(m.max_speed_e * 60)}",
           f"M204 P{_num(m.accel_xy, 0)} T{_num(m.accel_xy, 0)}",
           f"M566 X{_num(m.jerk_xy * 60, 0)} Y{_num(m.jerk_xy * 60, 0)} Z{_num(m.jerk_z * 60, 0)} "
           f"U{_num(m.jerk_u * 60, 0)} E{e(m.jerk_e * 60)}",
           "T0 ; the tool that drives all nozzles (see `mnslice firmware`)"]
    if h.bed_temperature > 0:
        out.append(f"M190 S{_num(h.bed_temperature, 0)}")
    out.append(f"M109 S{_num(h.temperature, 0)}")
    out += [ln for ln in m.start_gcode.strip().splitlines() if ln.strip()]
    out.append("G92 E0")
    return out


def write_program(plans: list[LayerPlan], cfg: Config, offsets: np.ndarray, info: ProgramInfo) -> str:
    """The whole program as text. Raises :class:`PlanError` when a nozzle leaves the limits."""
    offsets = np.asarray(offsets, float)
    w = _Writer(cfg, offsets)
    w.lines += header_lines(cfg, offsets, info)
    w.lines += start_lines(cfg, len(offsets))
    for i, plan in enumerate(plans):
        w.write_layer(plan, i == 0)
    w.retract(w.primed.copy())
    w.lines.append(";TYPE:Custom")
    w.lines.append(f"G0 Z{_num(min(cfg.machine.max_z, w.z + 10.0))} F{_num(cfg.machine.z_speed * 60, 0)}")
    w.lines += [ln for ln in cfg.machine.end_gcode.strip().splitlines() if ln.strip()]
    if w.violation:
        raise PlanError(w.violation)
    return "\n".join(w.lines) + "\n"


def write_atomically(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same folder, then rename."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise MnsliceError(f"output folder does not exist: {folder}")
    if path.is_dir():
        raise MnsliceError(f"output path is a folder, not a file: {path}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as err:
        raise MnsliceError(f"cannot write into {folder}: {err.strerror or err}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as err:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(err, OSError):
            raise MnsliceError(f"cannot write {path}: {err.strerror or err}") from None
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask

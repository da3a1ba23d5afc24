"""LayerPlans -> contract G-code text (../shared/spec/gcode-contract.md, version 1).

Each pass becomes one G1 per interval between consecutive on/off events, every nozzle's E its
own length on that interval times ``w h / A_filament`` (0 when off). A nozzle is retracted the
moment it stops and primed just before it starts (stationary E-only lines); between passes
the platform turns and the head travels with every nozzle retracted.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mnslice.config import Config
from mnslice.errors import PlanError
from mnslice.files import write_text_atomically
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
    def _enter(self, p: Pass, short_hop: bool) -> None:
        """Get to the start of pass ``p``: unless it continues the last one, retract (not after
        a short one-nozzle hop), turn and travel; then its ``;TYPE:``."""
        if not p.chain:
            if not short_hop:
                self.retract(self.primed.copy())
            self.travel(part_to_machine(p.origin, p.u), p.u)
        self.set_feature(p.feature)

    def write_pass(self, p: Pass, keep_primed_at_end: np.ndarray, short_hop: bool) -> None:
        """One pass. ``thesis``: every nozzle primed at its start and retracted at its stop with
        the head standing (thesis 3.2.4). ``fast``: the pass's nozzles primed together before
        it moves, each retracted on the move right after its stop (no extra stops)."""
        self._enter(p, short_hop)
        spans = p.spans
        k = spans[:, 0].astype(int)
        n = self.n
        if self.prime_at_pass_start:
            members = np.zeros(n, bool)
            members[k] = True
            self.prime(members)
        if len(spans) == 1 and spans[0, 1] <= EPS and spans[0, 2] >= p.length - EPS:
            events = np.array([0.0, p.length])  # one nozzle over the whole pass
        else:
            events = np.unique(np.round(np.concatenate([[0.0, p.length], spans[:, 1], spans[:, 2]]) / EPS) * EPS)
            events = events[(events >= -EPS) & (events <= p.length + EPS)]
        mid = 0.5 * (events[:-1] + events[1:])
        on = (spans[None, :, 1] <= mid[:, None]) & (spans[None, :, 2] >= mid[:, None])   # (m, j)
        starts_later = spans[None, :, 1] >= mid[:, None]
        dep = np.zeros((len(mid), n), bool)
        later = np.zeros((len(mid), n), bool)
        for c, kc in enumerate(k):
            dep[:, kc] |= on[:, c]
            later[:, kc] |= starts_later[:, c]
        pts = np.round(part_to_machine(p.origin + events[:, None] * p.direction, p.u), 3)
        pts[0] = self.pos  # the head stands at the written start
        run = np.hypot(*np.diff(pts, axis=0).T)   # E from the written geometry
        self._check_points(pts)
        self._check_platform_pass(pts, p.u, dep)
        xs = [_num(v) for v in pts[1:, 0]]
        ys = [_num(v) for v in pts[1:, 1]]
        e_dep = [_num(v, 5) for v in (run * self.e_per_mm)]
        f = "F" + _num(p.speed * 60.0, 0)
        f_travel = "F" + _num(self.cfg.machine.travel_speed * 60.0, 0)
        r = self.cfg.machine.retract_length
        neg_r = _num(-r, 5)
        fast = self.prime_at_pass_start
        lines = self.lines
        for i, (d_row, l_row) in enumerate(zip(dep.tolist(), later.tolist())):
            primed = self.primed
            if fast:
                done = [pr and not d and not la for pr, d, la in zip(primed.tolist(), d_row, l_row)]
                if any(done):
                    self.primed = primed & ~np.array(done)
                if not all(pr or not d for pr, d in zip(self.primed.tolist(), d_row)):
                    self.prime(np.array(d_row))  # a chained nozzle outside the start set
            else:
                done = [False] * n
                d_arr = np.array(d_row)
                self.retract(primed & ~d_arr)
                self.prime(d_arr)
            words = [e_dep[i] if d else (neg_r if (dn and r > 0) else "0")
                     for d, dn in zip(d_row, done)]
            if any(d_row) or (r > 0 and any(done)):
                lines.append(f"G1 X{xs[i]} Y{ys[i]} E{':'.join(words)} {f}")
            else:
                lines.append(f"G0 X{xs[i]} Y{ys[i]} {f_travel}")
        self.pos = pts[-1]
        self.retract(self.primed & ~keep_primed_at_end)

    def _check_points(self, pts: np.ndarray) -> None:
        """Every nozzle inside the travel limits at the machine points ``pts (m, 2)``."""
        if self.violation:
            return
        lo = pts.min(axis=0)[None, :] + self.offsets
        hi = pts.max(axis=0)[None, :] + self.offsets
        (x0, x1), (y0, y1) = self.limits
        if lo[:, 0].min() < x0 - 1e-6 or hi[:, 0].max() > x1 + 1e-6 or \
                lo[:, 1].min() < y0 - 1e-6 or hi[:, 1].max() > y1 + 1e-6:
            for q in pts:
                self._check(q)
                if self.violation:
                    return

    def _check_platform_pass(self, pts: np.ndarray, u: float, dep: np.ndarray) -> None:
        """Depositing nozzles over the platform at both ends of each interval."""
        if self.violation or not dep.any():
            return
        ends = np.stack([pts[:-1], pts[1:]], axis=1)                 # (m, 2, 2)
        q = machine_to_part(ends[:, :, None, :] + self.offsets[None, None], u)  # (m, 2, n, 2)
        rad = np.hypot(q[..., 0], q[..., 1]).max(axis=1)             # (m, n)
        rad = np.where(dep, rad, 0.0)
        worst = float(rad.max())
        if worst > self.cfg.machine.platform_radius + 1e-6:
            self.violation = (f"a nozzle would deposit {worst:.1f} mm from the platform axis, beyond "
                              f"the platform radius {self.cfg.machine.platform_radius:g} mm")

    def _short_hop(self, p: Pass, q: Pass, min_hop: float) -> bool:
        """Pass ``q`` continues ``p``'s single nozzle after a hop shorter than ``min_hop``."""
        if self.n > 1 and self.cfg.print.strategy == "thesis":
            return False
        a, b = p.spans[:, 0], q.spans[:, 0]
        if a.min() != a.max() or b.min() != b.max() or a[0] != b[0] or q.u != p.u:
            return False
        dx, dy = q.origin - p.end
        return dx * dx + dy * dy < min_hop * min_hop

    def _keep_and_hop(self, passes, i: int, min_hop: float) -> tuple[np.ndarray, bool]:
        """Which nozzles stay primed after pass ``i``; whether pass ``i`` starts after a short hop."""
        p = passes[i]
        nxt = passes[i + 1] if i + 1 < len(passes) else None
        keep = np.zeros(self.n, bool)
        if nxt is not None and nxt.chain:
            ending = p.spans[p.spans[:, 2] >= p.length - EPS, 0].astype(int)
            starting = nxt.spans[nxt.spans[:, 1] <= EPS, 0].astype(int)
            keep[np.intersect1d(ending, starting)] = True
        elif nxt is not None and self._short_hop(p, nxt, min_hop):
            keep[:] = True  # one nozzle, short hop: no retraction (as single-nozzle slicers)
        prev = passes[i - 1] if i else None
        short_hop = prev is not None and not p.chain and self._short_hop(prev, p, min_hop)
        return keep, short_hop

    @staticmethod
    def _simple(p: Pass) -> bool:
        """One nozzle depositing over the whole pass (a polyline edge)."""
        sp = p.spans
        return len(sp) == 1 and sp[0, 1] <= EPS and sp[0, 2] >= p.length - EPS

    def _write_run(self, run: list[Pass], keep_end: np.ndarray, short_hop: bool) -> None:
        """One-nozzle edges at a fixed U, each chained to the previous one or a short hop away
        (a loop, a polyline, a one-nozzle infill zig-zag), written in one go."""
        first = run[0]
        self._enter(first, short_hop)
        k = int(first.spans[0, 0])
        mask = np.zeros(self.n, bool)
        mask[k] = True
        self.retract(self.primed & ~mask)
        self.prime(mask)
        m = len(run)
        starts = np.round(part_to_machine(np.array([p.origin for p in run]), first.u), 3)
        ends = np.round(part_to_machine(np.array([p.end for p in run]), first.u), 3)
        chained = np.array([p.chain for p in run])
        chained[0] = True
        starts[0] = self.pos
        starts[1:][chained[1:]] = ends[:-1][chained[1:]]   # a chained edge starts where the last ended
        pts = np.empty((2 * m, 2))
        pts[0::2], pts[1::2] = starts, ends
        dep = np.zeros((2 * m - 1, self.n), bool)
        dep[0::2, k] = True
        self._check_points(pts)
        self._check_platform_pass(pts, first.u, dep)
        seg = np.hypot(*(ends - starts).T)
        pre, post = ":".join(["0"] * k), ":".join(["0"] * (self.n - k - 1))
        pre = pre + ":" if pre else ""
        post = ":" + post if post else ""
        f_travel = _num(self.cfg.machine.travel_speed * 60.0, 0)
        lines = self.lines
        for (sx, sy), (x, y), e, f, ch in zip(starts.tolist(), ends.tolist(),
                                              (seg * self.e_per_mm).tolist(),
                                              [p.speed * 60.0 for p in run], chained.tolist()):
            if not ch:
                lines.append(f"G0 X{_num(sx)} Y{_num(sy)} F{f_travel}")
            lines.append(f"G1 X{_num(x)} Y{_num(y)} E{pre}{_num(e, 5)}{post} F{_num(f, 0)}")
        self.pos = ends[-1]
        self.retract(self.primed & ~keep_end)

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
        i = 0
        while i < len(passes):
            p = passes[i]
            j = i + 1
            if self._simple(p):
                while j < len(passes) and self._simple(passes[j]) \
                        and passes[j].u == p.u and passes[j].feature == p.feature \
                        and passes[j].spans[0, 0] == p.spans[0, 0] \
                        and (passes[j].chain or self._short_hop(passes[j - 1], passes[j], min_hop)):
                    j += 1
            _, short_hop = self._keep_and_hop(passes, i, min_hop)
            keep, _ = self._keep_and_hop(passes, j - 1, min_hop)
            if j - i > 1:
                self._write_run(list(passes[i:j]), keep, short_hop)
            else:
                self.write_pass(p, keep, short_hop)
            i = j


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
    return write_text_atomically(path, text)

"""LayerPlans -> contract G-code text (../shared/spec/gcode-contract.md, version 1).

Each pass becomes one G1 per interval between consecutive on/off events, every nozzle's E its
own length on that interval times ``w h / A_filament`` (0 when off). A nozzle is retracted the
moment it stops and primed just before it starts (stationary E-only lines); between passes
the platform turns and the head travels with every nozzle retracted.
"""

from __future__ import annotations

import re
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


_TRAILING_ZEROS = re.compile(r"\.?0+$", re.M)
_MINUS_ZERO = re.compile(r"^-0$", re.M)


def _nums(values, digits: int = 3) -> list[str]:
    """``_num`` of every value of ``values`` ``(m,)`` in one C-level format call."""
    vals = np.asarray(values, dtype=float).ravel().tolist()
    if not vals:
        return []
    text = (f"%.{digits}f\n" * len(vals)) % tuple(vals)
    if digits:
        text = _TRAILING_ZEROS.sub("", text)
    return _MINUS_ZERO.sub("0", text).split("\n")[:-1]


def _pairs(arr: np.ndarray) -> str:
    return " ".join(f"{_num(x, 4)},{_num(y, 4)}" for x, y in arr)


@dataclass
class ProgramInfo:
    source: str
    transform: np.ndarray  # (3, 4)
    extra: dict


class _LayerPasses:
    """One layer's passes as arrays (``P`` passes), for grouping and formatting in bulk.

    ``start``/``end``: machine points of nozzle 1 at each pass's ends, rounded as written
    ``(P, 2)`` (``start_raw`` unrounded); ``simple``: one nozzle over the whole pass;
    ``nozzle``: its first span's nozzle; ``span_pass``/``span_nozzle`` ``(S,)``: every span's
    pass and nozzle; ``hop``: pass p starts a short one-nozzle hop after pass p - 1 (``hop[0]``
    False); ``*_x``/``*_y``/``f``/``e_text``: the words, formatted; ``safe`` (set by the
    writer, ``_safe_passes``): the pass needs no exact limit checks.
    """

    def __init__(self, passes: tuple[Pass, ...], min_hop: float, hops_allowed: bool, e_per_mm: float):
        P = len(passes)
        self.passes = passes
        origin = np.array([p.origin for p in passes], dtype=float).reshape(P, 2)
        direction = np.array([p.direction for p in passes], dtype=float).reshape(P, 2)
        self.length = np.array([p.length for p in passes], dtype=float)
        self.u = np.array([p.u for p in passes], dtype=float)
        self.chain = np.array([p.chain for p in passes], dtype=bool)
        self.feature = [p.feature for p in passes]
        self.speed = np.array([p.speed for p in passes], dtype=float)
        n_spans = np.array([len(p.spans) for p in passes])
        first = np.array([p.spans[0] for p in passes], dtype=float).reshape(P, 3)
        self.nozzle = first[:, 0].astype(int)
        self.span_pass = np.repeat(np.arange(P), n_spans)              # (S,) each span's pass
        self.span_nozzle = (np.concatenate([p.spans[:, 0] for p in passes]).astype(int)
                            if P else np.zeros(0, int))                # (S,) its nozzle
        end = origin + self.length[:, None] * direction
        self.simple = (n_spans == 1) & (first[:, 1] <= EPS) & (first[:, 2] >= self.length - EPS)
        single = n_spans == 1
        for i in np.flatnonzero(~single):
            k = passes[i].spans[:, 0]
            single[i] = k.min() == k.max()
        self.start_raw = part_to_machine(origin, self.u)
        self.start = np.round(self.start_raw, 3)
        self.end = np.round(part_to_machine(end, self.u), 3)
        hop = np.zeros(P, bool)
        if hops_allowed and P > 1:
            gap = origin[1:] - end[:-1]
            hop[1:] = (single[1:] & single[:-1] & (self.nozzle[1:] == self.nozzle[:-1])
                       & (self.u[1:] == self.u[:-1])
                       & (gap[:, 0] * gap[:, 0] + gap[:, 1] * gap[:, 1] < min_hop * min_hop))
        self.hop = hop
        # the words of every pass, formatted in bulk (``_nums``): ends as written, travel
        # targets unrounded, feeds, and each edge's E as if it starts where the last one
        # ended (chained) or at its own start (``nominal_start``; the run fixes its first)
        self.start_x, self.start_y = _nums(self.start[:, 0]), _nums(self.start[:, 1])
        self.end_x, self.end_y = _nums(self.end[:, 0]), _nums(self.end[:, 1])
        self.start_raw_x, self.start_raw_y = _nums(self.start_raw[:, 0]), _nums(self.start_raw[:, 1])
        self.f = _nums(self.speed * 60.0, 0)
        nominal = self.start.copy()
        chained = self.chain.copy()
        chained[0] = False
        nominal[1:][chained[1:]] = self.end[:-1][chained[1:]]
        self.nominal_start = nominal
        self.e_text = _nums(np.hypot(*(self.end - nominal).T) * e_per_mm, 5)

    def groups(self) -> list[tuple[int, int]]:
        """``[i, j)`` ranges: runs of simple passes (same U, feature and nozzle, each chained
        to or a short hop after the previous one) and every other pass on its own."""
        P = len(self.passes)
        same_feature = np.array([a == b for a, b in zip(self.feature[1:], self.feature[:-1])], bool)
        joins = np.zeros(P, bool)
        if P > 1:
            joins[1:] = (self.simple[1:] & self.simple[:-1] & (self.u[1:] == self.u[:-1])
                         & same_feature & (self.nozzle[1:] == self.nozzle[:-1])
                         & (self.chain[1:] | self.hop[1:]))
        starts = np.flatnonzero(~joins)
        ends = np.r_[starts[1:], P]
        return list(zip(starts.tolist(), ends.tolist()))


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
        self.f_travel = _num(cfg.machine.travel_speed * 60.0, 0)
        self.u_shift = 0.0       # set per layer: multiple of 360 added to the plan's U words
        self.fresh = True        # the next travel is the first of a layer: write it in full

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

    def travel(self, xy: np.ndarray, u: float, x_text: str, y_text: str, checked: bool) -> None:
        """Head to machine ``xy``, platform to ``u`` (already unwound). The first travel of a
        layer is written in full, so a layer's text depends on nothing before it.
        ``x_text``/``y_text``: ``xy`` already formatted (``_num``); ``checked``: ``xy`` is known
        to be inside the travel limits."""
        dx, dy = float(xy[0] - self.pos[0]), float(xy[1] - self.pos[1])
        moved = self.fresh or dx * dx + dy * dy > EPS * EPS
        turned = self.fresh or abs(u - self.u) > 1e-6
        self.fresh = False
        if not (moved or turned):
            return
        words = ["G0"]
        if turned:
            words.append(f"U{_num(u)}")
        if moved:
            words += [f"X{x_text}", f"Y{y_text}", f"F{self.f_travel}"]
        else:
            words.append(f"F{_num(self.cfg.machine.rotation_speed * 60.0, 0)}")
        self.lines.append(" ".join(words))
        if not checked:
            self._check(xy)
        self.pos, self.u = np.round(xy, 3), u

    def set_feature(self, feature: str) -> None:
        if feature != self.feature:
            self.lines.append(f";TYPE:{feature}")
            self.feature = feature

    # ------------------------------------------------------------ passes
    def _enter(self, lp: _LayerPasses, i: int, short_hop: bool) -> None:
        """Get to the start of pass ``i`` of ``lp``: unless it continues the last one, retract
        (not after a short one-nozzle hop), turn and travel; then its ``;TYPE:``."""
        p = lp.passes[i]
        if not p.chain:
            if not short_hop and self.primed.any():
                self.retract(self.primed.copy())
            self.travel(lp.start_raw[i], p.u + self.u_shift, lp.start_raw_x[i], lp.start_raw_y[i],
                        checked=bool(lp.safe[i]))
        self.set_feature(p.feature)

    def write_pass(self, lp: _LayerPasses, i: int, keep_primed_at_end: np.ndarray, short_hop: bool) -> None:
        """One pass. ``thesis``: every nozzle primed at its start and retracted at its stop with
        the head standing (thesis 3.2.4). ``fast``: the pass's nozzles primed together before
        it moves, each retracted on the move right after its stop (no extra stops).
        The pass is ``lp.passes[i]``."""
        p = lp.passes[i]
        self._enter(lp, i, short_hop)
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
        if not lp.safe[i]:
            self._check_points(pts)
            self._check_platform_pass(pts, p.u, dep)
        xs = _nums(pts[1:, 0])
        ys = _nums(pts[1:, 1])
        e_dep = _nums(run * self.e_per_mm, 5)
        f = "F" + _num(p.speed * 60.0, 0)
        f_travel = "F" + _num(self.cfg.machine.travel_speed * 60.0, 0)
        r = self.cfg.machine.retract_length
        neg_r = _num(-r, 5)
        fast = self.prime_at_pass_start
        lines = self.lines
        pr = self.primed.tolist()  # fast: the primed state as a list while the rows are written
        for row, (d_row, l_row) in enumerate(zip(dep.tolist(), later.tolist())):
            if fast:
                done = [a and not d and not la for a, d, la in zip(pr, d_row, l_row)]
                if any(done):
                    pr = [a and not dn for a, dn in zip(pr, done)]
                if not all(a or not d for a, d in zip(pr, d_row)):
                    self.primed = np.array(pr)
                    self.prime(np.array(d_row))  # a chained nozzle outside the start set
                    pr = self.primed.tolist()
            else:
                done = [False] * n
                d_arr = np.array(d_row)
                self.retract(self.primed & ~d_arr)
                self.prime(d_arr)
            words = [e_dep[row] if d else (neg_r if (dn and r > 0) else "0")
                     for d, dn in zip(d_row, done)]
            if any(d_row) or (r > 0 and any(done)):
                lines.append(f"G1 X{xs[row]} Y{ys[row]} E{':'.join(words)} {f}")
            else:
                lines.append(f"G0 X{xs[row]} Y{ys[row]} {f_travel}")
        if fast:
            self.primed = np.array(pr, dtype=bool)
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

    def _keep_at_end(self, lp: _LayerPasses, i: int) -> np.ndarray:
        """Which nozzles stay primed after pass ``i``: those the chained next pass continues;
        all after a one-nozzle pass followed by a short hop (as single-nozzle slicers)."""
        keep = np.zeros(self.n, bool)
        if i + 1 >= len(lp.passes):
            return keep
        if lp.chain[i + 1]:
            p, nxt = lp.passes[i], lp.passes[i + 1]
            ending = p.spans[p.spans[:, 2] >= p.length - EPS, 0].astype(int)
            starting = nxt.spans[nxt.spans[:, 1] <= EPS, 0].astype(int)
            keep[np.intersect1d(ending, starting)] = True
        elif lp.hop[i + 1]:
            keep[:] = True
        return keep

    def _write_run(self, lp: _LayerPasses, i: int, j: int, keep_end: np.ndarray, short_hop: bool) -> None:
        """Passes ``i..j-1``: one-nozzle edges at a fixed U, each chained to the previous one
        or a short hop away (a loop, a polyline, a one-nozzle infill zig-zag), in one go."""
        first = lp.passes[i]
        self._enter(lp, i, short_hop)
        k = int(lp.nozzle[i])
        mask = np.zeros(self.n, bool)
        mask[k] = True
        self.retract(self.primed & ~mask)
        self.prime(mask)
        m = j - i
        starts = lp.start[i:j].copy()
        ends = lp.end[i:j]
        chained = lp.chain[i:j].copy()
        chained[0] = True
        starts[0] = self.pos
        starts[1:][chained[1:]] = ends[:-1][chained[1:]]   # a chained edge starts where the last ended
        if not self.violation and not lp.safe[i:j].all():
            pts = np.empty((2 * m, 2))
            pts[0::2], pts[1::2] = starts, ends
            dep = np.zeros((2 * m - 1, self.n), bool)
            dep[0::2, k] = True
            self._check_points(pts)
            self._check_platform_pass(pts, first.u, dep)
        pre, post = ":".join(["0"] * k), ":".join(["0"] * (self.n - k - 1))
        pre = pre + ":" if pre else ""
        post = ":" + post if post else ""
        f_travel = self.f_travel
        xs, ys = lp.start_x[i:j], lp.start_y[i:j]
        xe, ye = lp.end_x[i:j], lp.end_y[i:j]
        fs = lp.f[i:j]
        es = lp.e_text[i:j]
        if starts[0, 0] != lp.nominal_start[i, 0] or starts[0, 1] != lp.nominal_start[i, 1]:
            es[0] = _num(float(np.hypot(*(ends[0] - starts[0]))) * self.e_per_mm, 5)
        lines = self.lines
        if chained[1:].all():
            lines += [f"G1 X{x} Y{y} E{pre}{e}{post} F{f}" for x, y, e, f in zip(xe, ye, es, fs)]
        else:
            for q, ch in enumerate(chained.tolist()):
                if not ch:
                    lines.append(f"G0 X{xs[q]} Y{ys[q]} F{f_travel}")
                lines.append(f"G1 X{xe[q]} Y{ye[q]} E{pre}{es[q]}{post} F{fs[q]}")
        self.pos = ends[-1]
        self.retract(self.primed & ~keep_end)

    def _safe_passes(self, lp: _LayerPasses) -> np.ndarray:
        """``(P,) bool``: every nozzle well inside the travel limits at both ends of the pass
        and every depositing nozzle well inside the platform (0.01 mm margin). Where true
        the exact per-pass checks are skipped (the head moves straight between the ends)."""
        margin = 0.01
        ends = np.stack([lp.start, lp.end], axis=1)                   # (P, 2, 2)
        noz = ends[:, :, None, :] + self.offsets[None, None]          # (P, 2, n, 2)
        (x0, x1), (y0, y1) = self.limits
        inside = ((noz[..., 0] >= x0 + margin) & (noz[..., 0] <= x1 - margin)
                  & (noz[..., 1] >= y0 + margin) & (noz[..., 1] <= y1 - margin)).all(axis=(1, 2))
        # a nozzle's part-frame distance from the axis is |R(-U)(P + o_k)| = |P + o_k|, and
        # along a straight move it is largest at an end
        rad = np.hypot(noz[..., 0], noz[..., 1]).max(axis=1)           # (P, n)
        dep = np.zeros(rad.shape, bool)
        dep[lp.span_pass, lp.span_nozzle] = True
        reach = np.where(dep, rad, 0.0).max(axis=1)
        return inside & (reach < self.cfg.machine.platform_radius - margin)

    def write_layer(self, plan: LayerPlan, u_shift: float = 0.0) -> None:
        """One layer; its U words are the plan's plus ``u_shift`` (see :func:`unwind_shifts`)."""
        layer = plan.layer
        self.u_shift = u_shift
        self.fresh = True
        self.h = layer.height
        self.e_per_mm = self.cfg.e_per_mm(self.h)
        self.retract(self.primed.copy())
        self.lines += [";LAYER_CHANGE", f";Z:{_num(layer.z)}", f";HEIGHT:{_num(layer.height)}",
                       f";LAYER:{layer.index}"]
        self.lines.append(f"G1 Z{_num(layer.z)} F{_num(self.cfg.machine.z_speed * 60.0, 0)}")
        self.z = layer.z
        self.feature = None
        passes = plan.passes
        if not passes:
            return
        hops_allowed = not (self.n > 1 and self.cfg.print.strategy == "thesis")
        lp = _LayerPasses(passes, self.cfg.machine.retract_min_travel, hops_allowed, self.e_per_mm)
        lp.safe = self._safe_passes(lp)
        for i, j in lp.groups():
            short_hop = bool(lp.hop[i] and not lp.chain[i])
            keep = self._keep_at_end(lp, j - 1)
            others_primed = (self.primed & (np.arange(self.n) != lp.nozzle[i])).any()
            if j - i > 1 or (lp.simple[i] and not (short_hop and others_primed)):
                self._write_run(lp, i, j, keep, short_hop)
            else:
                self.write_pass(lp, i, keep, short_hop)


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


def unwind_shifts(u_ends: list[tuple[float, float] | None], u0: float = 0.0) -> list[float]:
    """Per layer, the multiple of 360 degrees to add to its U values so the platform turns the
    short way from where the last layer left it: ``u_ends`` is each layer's (first, last) pass
    U, ``None`` for a layer without passes; the platform starts at ``u0``."""
    shifts, cur = [], u0
    for ends in u_ends:
        if ends is None:
            shifts.append(0.0)
            continue
        first, last = ends
        shift = 360.0 * round((cur - first) / 360.0)
        shifts.append(shift)
        cur = last + shift
    return shifts


def unwound_end(u_ends: list[tuple[float, float] | None], shifts: list[float], u0: float = 0.0) -> float:
    """Where the platform is after these layers (``u0`` when none has passes)."""
    for ends, shift in zip(reversed(u_ends), reversed(shifts)):
        if ends is not None:
            return ends[1] + shift
    return u0


def layer_u_ends(plans: list[LayerPlan]) -> list[tuple[float, float] | None]:
    """``(first, last)`` pass U of each plan (``None`` when it has no passes)."""
    return [(p.passes[0].u, p.passes[-1].u) if p.passes else None for p in plans]


def program_head(cfg: Config, offsets: np.ndarray, info: ProgramInfo) -> list[str]:
    """Header comments and start G-code."""
    offsets = np.asarray(offsets, float)
    return header_lines(cfg, offsets, info) + start_lines(cfg, len(offsets))


def layer_lines(plans: list[LayerPlan], shifts: list[float], cfg: Config, offsets: np.ndarray,
                program_start: bool) -> tuple[list[str], str | None]:
    """The text of consecutive layers, and the first limit violation among them (or None).

    Each layer's text depends only on its plan, its U shift and whether it is the program's
    first (nozzles start primed), so runs of layers can be written in parallel.
    """
    w = _Writer(cfg, np.asarray(offsets, float))
    if not program_start:
        w.primed[:] = False  # every layer ends with all nozzles retracted
    for plan, shift in zip(plans, shifts):
        w.write_layer(plan, shift)
    return w.lines, w.violation


def program_tail(cfg: Config, offsets: np.ndarray, last_z: float, any_layers: bool) -> list[str]:
    """Final retraction (only when no layer was written), lift and end G-code."""
    w = _Writer(cfg, np.asarray(offsets, float))
    if any_layers:
        w.primed[:] = False
    w.retract(w.primed.copy())
    w.lines.append(";TYPE:Custom")
    w.lines.append(f"G0 Z{_num(min(cfg.machine.max_z, last_z + 10.0))} F{_num(cfg.machine.z_speed * 60, 0)}")
    w.lines += [ln for ln in cfg.machine.end_gcode.strip().splitlines() if ln.strip()]
    return w.lines


def write_program(plans: list[LayerPlan], cfg: Config, offsets: np.ndarray, info: ProgramInfo) -> str:
    """The whole program as text. Raises :class:`PlanError` when a nozzle leaves the limits."""
    shifts = unwind_shifts(layer_u_ends(plans))
    body, violation = layer_lines(plans, shifts, cfg, offsets, program_start=True)
    if violation:
        raise PlanError(violation)
    last_z = plans[-1].layer.z if plans else 0.0
    lines = program_head(cfg, offsets, info) + body + program_tail(cfg, offsets, last_z, bool(plans))
    return "\n".join(lines) + "\n"


def write_atomically(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same folder, then rename."""
    return write_text_atomically(path, text)

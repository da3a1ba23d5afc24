"""Arc infill: an area that lies round the platform axis (a ring) filled with arcs of circles
about the axis, laid by the platform turning under a head that stands still.

A nozzle standing at machine point ``p`` while the platform turns traces the part-frame circle
of radius ``|p|`` exactly (``q = R(-U) p``), so two nozzles ``a``, ``b`` (``d = o_b - o_a``,
``|d| = D``) lay two circles of radii ``r_a``, ``r_b`` at once wherever ``|r_a - r_b| <= D <=
r_a + r_b``: nozzle a stands at radius ``r_a``, at the angle that puts nozzle b at ``r_b``
(:func:`pair_position`). One sweep of U lays both circles' pieces inside the area (each nozzle
switching on and off at its own pieces' ends, primed throughout), as one
:class:`~.model.CoupledPass` whose moves turn U only (F in deg/min).

:func:`arc_passes` lays an area's arcs ``spacing`` apart (sparse: radii on a grid fixed to the
part frame; solid: the first half a spacing inside the area), two circles per sweep; the
planner keeps them only where the trapezoidal estimate of their rows beats its straight plan
(``LayerPlanner._infill_passes``). A ring's straight infill crosses its hole at every line and
its nozzles rarely meet the ring together; its arcs run along it, two at a time.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from mnslice.config import Config
from mnslice.features import Feature
from mnslice.frames import machine_to_part, nozzle_part_positions

from .coupled import circle_segment_roots
from .head import Head
from .model import CoupledPass
from .pairs import pairs_by_distance

#: an area is laid in arcs only where its radial extent about the axis is at most this share
#: of its outer radius (a ring; a disc or a far-off area keeps its straight lines)
RING_SHARE = 0.5
#: an arc piece whose centre keeps ``HUG_DEPTH * w`` inside its area over less than
#: ``HUG_SHARE`` of its length runs along the area's edge (on the perimeter bead): dropped
HUG_DEPTH, HUG_SHARE = 0.3, 0.5
#: radians: arc pieces shorter than this many line widths (at their radius) are dropped
MIN_ARC_W = 1.0
#: samples per radian of the arc pieces when they are tested against the area
TEST_PER_RAD = 200


def around_axis(area) -> tuple[float, float] | None:
    """``(r_min, r_max)`` of ``area`` about the platform axis (the part frame's origin) where it
    is a ring round it: the axis outside the area but inside its convex hull, and the radial
    extent at most :data:`RING_SHARE` of ``r_max``; else None."""
    if area is None or area.is_empty:
        return None
    origin = shapely.Point(0.0, 0.0)
    if area.contains(origin) or not area.convex_hull.contains(origin):
        return None
    r_min = float(area.distance(origin))
    r_max = _r_max(area)
    if r_max <= 0 or r_max - r_min > RING_SHARE * r_max:
        return None
    return r_min, r_max


def _r_max(area) -> float:
    pts = shapely.get_coordinates(area)
    return float(np.hypot(pts[:, 0], pts[:, 1]).max()) if len(pts) else 0.0


def _boundary_segments(area) -> tuple[np.ndarray, np.ndarray]:
    """Every boundary edge of ``area``: ``p0 (k, 2)``, ``p1 (k, 2)``."""
    rings = shapely.get_rings(shapely.get_parts(area))
    p0, p1 = [], []
    for ring in rings:
        c = shapely.get_coordinates(ring)
        p0.append(c[:-1])
        p1.append(c[1:])
    return np.concatenate(p0), np.concatenate(p1)


def circle_pieces(area, radii: np.ndarray) -> list[np.ndarray]:
    """Per radius, the angular intervals ``(j, 2)`` (radians, ``lo < hi``, ``lo`` in
    ``[-pi, pi)``) of the circle about the origin that lie inside ``area``; a whole circle is
    ``[[-pi, pi]]``."""
    p0, p1 = _boundary_segments(area)
    d0, d1 = np.hypot(*p0.T), np.hypot(*p1.T)
    e = p1 - p0
    # nearest distance of each segment to the origin
    lam = np.clip(-np.einsum("ij,ij->i", p0, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-300), 0, 1)
    near = np.hypot(*(p0 + lam[:, None] * e).T)
    far = np.maximum(d0, d1)
    shapely.prepare(area)
    out = []
    for r in np.asarray(radii, float):
        cand = np.flatnonzero((near <= r) & (far >= r))
        roots = circle_segment_roots(np.zeros(2), r, p0[cand], p1[cand])
        lam_r = roots.ravel()
        seg = np.repeat(cand, 2)
        ok = np.isfinite(lam_r) & (lam_r >= 0.0) & (lam_r < 1.0)
        pts = p0[seg[ok]] + lam_r[ok, None] * e[seg[ok]]
        ang = np.unique(np.round(np.arctan2(pts[:, 1], pts[:, 0]), 12))
        if len(ang) == 0:
            mid = shapely.points([[r, 0.0]])
            out.append(np.array([[-math.pi, math.pi]]) if shapely.contains(area, mid)[0]
                       else np.zeros((0, 2)))
            continue
        lo = ang
        hi = np.r_[ang[1:], ang[0] + 2 * math.pi]
        mid = 0.5 * (lo + hi)
        inside = shapely.contains_xy(area, r * np.cos(mid), r * np.sin(mid))
        out.append(np.column_stack([lo[inside], hi[inside]]))
    return out


def _keep_pieces(deep, r: float, pieces: np.ndarray, w: float) -> np.ndarray:
    """``pieces (j, 2)`` of the circle of radius ``r`` without the short ones and those that
    hug the area's edge (``deep``: the area shrunk by ``HUG_DEPTH * w``)."""
    if not len(pieces):
        return pieces
    long_enough = (pieces[:, 1] - pieces[:, 0]) * r >= MIN_ARC_W * w
    pieces = pieces[long_enough]
    if deep.is_empty:
        return pieces[:0]
    keep = np.ones(len(pieces), bool)
    for i, (lo, hi) in enumerate(pieces):
        t = np.linspace(lo, hi, max(3, int((hi - lo) * TEST_PER_RAD)))
        inside = shapely.contains_xy(deep, r * np.cos(t), r * np.sin(t))
        keep[i] = inside.mean() >= HUG_SHARE
    return pieces[keep]


def _slack(r_min: float, r_max: float, spacing: float) -> tuple[int, float]:
    """Whole beads ``spacing`` wide across ``[r_min, r_max]`` and the width they leave."""
    count = max(1, int(math.floor((r_max - r_min) / spacing + 1e-9)))
    return count, max(r_max - r_min - count * spacing, 0.0)


def arc_alignments(area, spacing: float, solid: bool, w: float) -> tuple[float, ...]:
    """The shares of a solid ring's slack (what its whole beads leave) to put inside its
    beads, to try: split between both edges where it is narrower than the narrowest gap fill
    (``w / 4``: both strips within the perimeters' reach), else all outside or all inside
    (one strip of gap fill, not two)."""
    ring = around_axis(area)
    if not solid or ring is None or _slack(*ring, spacing)[1] < w / 4.0:
        return (0.5,)
    return (0.0, 1.0)


def arc_radii(r_min: float, r_max: float, spacing: float, solid: bool,
              align: float = 0.5) -> np.ndarray:
    """Radii ``(k,)`` of the arcs: sparse on the grid ``j spacing`` (fixed to the part frame),
    solid ``spacing`` apart across ``[r_min, r_max]``, the share ``align`` of the width the
    whole beads leave inside them (:func:`arc_alignments`)."""
    if solid:
        count, slack = _slack(r_min, r_max, spacing)
        return r_min + align * slack + spacing * (np.arange(count) + 0.5)
    j0 = math.floor(r_min / spacing) + 1
    return spacing * np.arange(j0, math.ceil(r_max / spacing) + 1, dtype=float)


def pair_position(offsets: np.ndarray, a: int, b: int, r_a: float, r_b: float) -> np.ndarray | None:
    """Nozzle 1's machine position ``(2,)`` that puts nozzle ``a`` at radius ``r_a`` and nozzle
    ``b`` at ``r_b`` from the platform axis (of the two, the one with nozzle a on the far side
    of ``d``'s left), or None where no position does."""
    d = offsets[b] - offsets[a]
    D = float(np.hypot(*d))
    if D <= 0 or r_a <= 0:
        return None
    c = (r_b * r_b - r_a * r_a - D * D) / (2.0 * r_a * D)
    if abs(c) > 1.0:
        return None
    phi = math.atan2(d[1], d[0]) + math.acos(c)
    return r_a * np.array([math.cos(phi), math.sin(phi)]) - offsets[a]


def _covering_turn(lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """The shortest ``(u0, u1)`` (radians, ``u1 - u0 <= 2 pi``) that covers every interval
    ``[lo_i, hi_i]`` (``lo`` in ``[0, 2 pi)``) modulo a turn: the circle less the largest
    stretch that none covers."""
    turn = 2 * math.pi
    merged: list[list[float]] = []
    for a, b in sorted(zip(lo.tolist(), hi.tolist())):
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    while len(merged) > 1 and merged[-1][1] - turn >= merged[0][0]:   # the last wraps over the first
        first = merged.pop(0)
        merged[-1][1] = max(merged[-1][1], first[1] + turn)
    if merged[-1][1] - merged[0][0] >= turn:                              # the circle whole
        return merged[0][0], merged[0][0] + turn
    gaps = [merged[i + 1][0] - merged[i][1] for i in range(len(merged) - 1)]
    gaps.append(merged[0][0] + turn - merged[-1][1])
    g = int(np.argmax(gaps))
    if g == len(merged) - 1:
        return merged[0][0], merged[-1][1]
    return merged[g + 1][0], merged[g][1] + turn


def _sweep(offsets: np.ndarray, p: np.ndarray, nozzles: tuple, pieces: list[np.ndarray]):
    """The U sweep that lays ``pieces[j]`` (angle intervals) by nozzle ``nozzles[j]`` with the
    head at ``p``: ``(u0, u1)`` radians (``u1 > u0``, at most one turn: the circle less the
    largest stretch no nozzle needs) and each nozzle's U intervals ``[(k, 2)]`` within it."""
    u_iv = []
    for k, pc in zip(nozzles, pieces):
        m = p + offsets[k]
        base = math.atan2(m[1], m[0])          # U = base - theta
        u_iv.append(np.column_stack([base - pc[:, 1], base - pc[:, 0]]))
    allv = np.vstack([iv for iv in u_iv if len(iv)])
    u0, u1 = _covering_turn(np.mod(allv[:, 0], 2 * math.pi), np.mod(allv[:, 0], 2 * math.pi)
                            + (allv[:, 1] - allv[:, 0]))
    out = []
    for iv in u_iv:
        if not len(iv):
            out.append(np.zeros((0, 2)))
            continue
        shift = 2 * math.pi * np.ceil((u0 - iv[:, 1]) / (2 * math.pi) - 1e-12)
        a = iv + shift[:, None]
        # the interval may also sit one turn later (partly past u1): keep its part in the sweep
        a = np.vstack([a, a - 2 * math.pi, a + 2 * math.pi])
        a = np.column_stack([np.maximum(a[:, 0], u0), np.minimum(a[:, 1], u1)])
        out.append(a[a[:, 1] > a[:, 0] + 1e-12])
    return u0, u1, out


def _sweep_pass(offsets: np.ndarray, p: np.ndarray, nozzles: tuple, radii: tuple,
                pieces: list[np.ndarray], feature: Feature, speed: float, machine,
                u_now: float, backwards: bool) -> CoupledPass | None:
    """One U sweep as a :class:`~.model.CoupledPass` (head at ``p``), U started near
    ``u_now``; ``backwards`` sweeps from the sweep's end to its start."""
    u0, u1, ivs = _sweep(offsets, p, nozzles, pieces)
    cuts = np.unique(np.concatenate([[u0, u1]] + [iv.ravel() for iv in ivs]))
    mid = 0.5 * (cuts[:-1] + cuts[1:])
    dep = np.stack([((iv[:, 0][None, :] <= m[:, None]) & (m[:, None] <= iv[:, 1][None, :])).any(axis=1)
                    if len(iv) else np.zeros(len(mid), bool)
                    for iv, m in zip(ivs, [mid] * len(ivs))], axis=1)          # (k, nozzles)
    if not dep.any():
        return None
    dth = np.diff(cuts)
    e_mm = dep * dth[:, None] * np.asarray(radii)[None, :]
    r_out = max(radii)
    omega = min(speed / r_out, math.radians(machine.max_speed_u))             # rad/s
    u = np.degrees(cuts)
    if backwards:
        u, e_mm = u[::-1], e_mm[::-1]
    u = u + 360.0 * round((u_now - float(u[0])) / 360.0)
    feed = np.full(len(dth), 60.0 * math.degrees(omega))
    xy = np.repeat(np.round(p, 3)[None, :], len(u), axis=0)
    origin, end = machine_to_part(xy[[0, -1]], u[[0, -1]])
    duration = float(np.radians(abs(u[-1] - u[0]))) / omega
    return CoupledPass(feature=feature, nozzles=tuple(int(k) for k in nozzles), u_path=u, xy=xy,
                       e_mm=e_mm, feed=feed, origin=origin, end=end, length=duration * speed,
                       speed=speed)


def arc_passes(area, feature: Feature, spacing: float, solid: bool, head: Head, cfg: Config,
               speed: float, u_now: float, align: float = 0.5) -> list[CoupledPass]:
    """``area`` filled with arcs about the platform axis ``spacing`` apart, two circles a sweep
    (the perimeter pair's distance first; one circle where no pair reaches), or ``[]`` where
    the area is no ring round the axis (:func:`around_axis`); ``align``: see :func:`arc_radii`."""
    ring = around_axis(area)
    if ring is None:
        return []
    w = cfg.print.line_width
    radii = arc_radii(*ring, spacing, solid, align)
    deep = shapely.buffer(area, -HUG_DEPTH * w, join_style="mitre")
    shapely.prepare(deep)
    kept = [(r, pc) for r, pieces in zip(radii, circle_pieces(area, radii))
            for pc in [_keep_pieces(deep, r, pieces, w)] if len(pc)]
    if not kept:
        return []
    o = head.offsets
    pairs = [g[0] for g in pairs_by_distance(head)] if head.n > 1 else []
    out: list[CoupledPass] = []
    u = u_now
    i = len(kept) - 1                          # outside in: the outer circle first
    backwards = False
    while i >= 0:
        sweep = None
        if i >= 1:
            (r_b, pb), (r_a, pa) = kept[i], kept[i - 1]
            for a, b in pairs:
                for (na, ra, qa), (nb, rb, qb) in (((a, r_a, pa), (b, r_b, pb)),
                                                   ((b, r_a, pa), (a, r_b, pb))):
                    pos = pair_position(o, na, nb, ra, rb)
                    if pos is not None:
                        sweep = _sweep_pass(o, pos, (na, nb), (ra, rb), [qa, qb], feature, speed,
                                            cfg.machine, u, backwards)
                        break
                if sweep is not None:
                    break
        if sweep is not None:
            i -= 2
        else:
            r, pc = kept[i]
            pos = np.array([r, 0.0]) - o[0]
            sweep = _sweep_pass(o, pos, (0,), (r,), [pc], feature, speed, cfg.machine, u, backwards)
            i -= 1
        if sweep is not None:
            out.append(sweep)
            u = sweep.u
            backwards = not backwards
    return out



#: degrees: the U step at which a sweep's beads are sampled (:func:`sweep_lines`)
BEAD_STEP_DEG = 1.0


def sweep_lines(p: CoupledPass, offsets: np.ndarray) -> list[np.ndarray]:
    """The part-frame centre lines ``[(m, 2)]`` that coupled pass ``p`` lays: each nozzle's
    runs of depositing moves, sampled every :data:`BEAD_STEP_DEG` of U (X/Y interpolated with it)."""
    steps = np.maximum(1, np.ceil(np.abs(np.diff(p.u_path)) / BEAD_STEP_DEG).astype(int))
    move = np.repeat(np.arange(len(steps)), steps)
    tau = (np.arange(len(move)) - np.repeat(np.cumsum(steps) - steps, steps)) / steps[move]
    u = np.r_[p.u_path[move] + tau * np.diff(p.u_path)[move], p.u_path[-1]]
    xy = np.vstack([p.xy[move] + tau[:, None] * np.diff(p.xy, axis=0)[move], p.xy[-1:]])
    pts = nozzle_part_positions(xy, u, offsets)                                 # (s + 1, n, 2)
    out = []
    for j, k in enumerate(p.nozzles):
        dep = p.e_mm[move, j] > 0                                              # (s,) per sample step
        edges = np.diff(np.r_[0, dep.astype(np.int8), 0])
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            out.append(pts[a:b + 1, k])
    return out

"""Closed loops (perimeters, concentric rings, skirt) printed by one nozzle or by a nozzle group.

A group prints g parallel loops at once (thesis 3.2.2.1, eq. 10-21): edge by edge, the
platform turns at each vertex so that nozzle j lies ``j * spacing`` inside nozzle 0's edge.
Edges that do not pair up (a loop split or vanished, edges too short) are printed by one nozzle.
"""

from __future__ import annotations

import math

import numpy as np

from mnslice.features import Feature
from mnslice.frames import rotate, track_offsets
from mnslice.tolerances import SEAM_TIE_TOL

from .head import Head
from .model import Pass
from .passes import build_pass


def _edges(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed ring ``(m, 2)`` -> edge starts and ends, each ``(m, 2)``."""
    return points, np.concatenate([points[1:], points[:1]])  # np.roll(points, -1), without its overhead


def rotate_to_start(points: np.ndarray, near: np.ndarray | None) -> np.ndarray:
    """Start the ring at the vertex nearest to ``near`` (the seam), keeping its orientation.

    Vertices as near as the nearest within ``SEAM_TIE_TOL`` tie (the two rear corners of a square
    seen from far behind): the left-most of them starts, so the choice does not hang on
    rounding noise in the coordinates."""
    if near is None or len(points) == 0:
        return points
    dist = np.hypot(*(points - near).T)
    tied = np.flatnonzero(dist <= dist.min() + SEAM_TIE_TOL)
    i = int(tied[np.argmin(points[tied, 0])])
    return np.concatenate([points[i:], points[:i]])


def polyline_passes(points: np.ndarray, nozzle: int, u: float, offsets: np.ndarray,
                    feature: Feature, speed: float, closed: bool = True,
                    widths: np.ndarray | None = None) -> list[Pass]:
    """Nozzle ``nozzle`` prints the polyline ``points (m, 2)`` (a ring when ``closed``) at a
    fixed ``u``: one chained pass per edge. Nozzle 1 runs ``r_k = R(-u) o_k`` behind it.
    ``widths`` (one per edge) gives each edge's bead width (``Pass.width``; default the line's)."""
    pts = np.asarray(points, dtype=float)
    a, b = (_edges(pts) if closed else (pts[:-1], pts[1:]))
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 1e-6
    a, d, length = a[keep], d[keep], length[keep]
    bead = np.zeros(len(keep)) if widths is None else np.asarray(widths, float)
    bead = bead[keep].tolist()
    if len(a) == 0:
        return []
    t = d / length[:, None]
    r = rotate(np.asarray(offsets, float)[nozzle], -u)
    origins = a - r
    spans = np.zeros((len(length), 1, 3))   # one (1, 3) span per edge: views of one array
    spans[:, 0, 0] = nozzle
    spans[:, 0, 2] = length
    u, speed = float(u), float(speed)
    return [Pass(feature, u, o, tt, L, sp, speed, chain=i > 0, width=wd)
            for i, (o, tt, L, sp, wd) in enumerate(zip(origins, t, length.tolist(), spans, bead))]


def single_loop_passes(points: np.ndarray, nozzle: int, u: float, offsets: np.ndarray,
                       feature: Feature, speed: float) -> list[Pass]:
    """Nozzle ``nozzle`` prints the closed ring ``points (m, 2)`` at fixed ``u``: chained passes."""
    return polyline_passes(points, nozzle, u, offsets, feature, speed, closed=True)


def match_edges(outer: np.ndarray, inner: np.ndarray, spacing: float, tol: float = 2e-3) -> np.ndarray:
    """For each edge of ring ``outer (m, 2)``, the edge of ``inner (k, 2)`` parallel to it and
    ``spacing`` to its left, overlapping it along the edge; ``(m,) int``, -1 where none."""
    a0, a1 = _edges(outer)
    b0, b1 = _edges(inner)
    da = a1 - a0
    la = np.linalg.norm(da, axis=1)
    ta = da / np.maximum(la, 1e-12)[:, None]
    na = np.stack([-ta[:, 1], ta[:, 0]], -1)
    db = b1 - b0
    tb = db / np.maximum(np.linalg.norm(db, axis=1), 1e-12)[:, None]
    # candidates: parallel edge pairs (one (m, k) product), then the offsets of those only
    ii, jj = np.nonzero(ta @ tb.T > 1.0 - 1e-7)                      # row-major: i, then j
    v0, v1 = b0[jj] - a0[ii], b1[jj] - a0[ii]
    n_i, t_i = na[ii], ta[ii]
    off0 = n_i[:, 0] * v0[:, 0] + n_i[:, 1] * v0[:, 1]
    off1 = n_i[:, 0] * v1[:, 0] + n_i[:, 1] * v1[:, 1]
    s0 = t_i[:, 0] * v0[:, 0] + t_i[:, 1] * v0[:, 1]
    s1 = t_i[:, 0] * v1[:, 0] + t_i[:, 1] * v1[:, 1]
    ok = ((np.abs(off0 - spacing) < tol) & (np.abs(off1 - spacing) < tol)
          & ((np.minimum(s1, la[ii]) - np.maximum(s0, 0.0)) > 0))
    ii, jj = ii[ok], jj[ok]
    best = np.full(len(a0), -1)
    first_i, at = np.unique(ii, return_index=True)                  # the lowest j per edge i
    best[first_i] = jj[at]
    # keep only one-to-one matches
    used, counts = np.unique(best[best >= 0], return_counts=True)
    dup = used[counts > 1]
    best[np.isin(best, dup)] = -1
    return best


def group_loop_passes(rings: list[np.ndarray], nozzles: list[int], spacing: float, head: Head,
                      features: list[Feature], speeds: list[float], min_edge: float,
                      u_start: float) -> tuple[list[Pass], float]:
    """Print the parallel rings (ring j lies ``j * spacing`` inside ring 0) with one nozzle each.

    ``rings[0]`` sets the edges; an edge of ring 0 at least ``min_edge`` long whose partners on
    every other ring exist is printed by the whole group at once (the platform turned so that
    nozzle ``nozzles[j]`` lies ``j * spacing`` left of ``nozzles[0]``); the rest of every ring is
    printed by its own nozzle. Returns the passes and the last platform angle.
    """
    offsets = head.offsets
    g = len(rings)
    matches = [np.arange(len(rings[0]))]
    for j in range(1, g):
        mj = match_edges(rings[j - 1], rings[j], spacing)
        prev = matches[-1]
        matches.append(np.where(prev >= 0, mj[np.maximum(prev, 0)], -1))
    a0, a1 = _edges(rings[0])
    lengths = np.linalg.norm(a1 - a0, axis=1)
    grouped = np.all(np.stack(matches) >= 0, axis=0) & (lengths >= min_edge)
    # the group's geometry: nozzles[j] at lateral j*spacing from nozzles[0]
    a, b = nozzles[0], nozzles[-1]
    passes: list[Pass] = []
    printed = [np.zeros(len(r), bool) for r in rings]
    u = u_start
    inner_features = tuple((nozzles[j], features[j]) for j in range(1, g)
                           if features[j] != features[0])
    for i in np.flatnonzero(grouped):
        t = (a1[i] - a0[i]) / lengths[i]
        nrm = np.array([-t[1], t[0]])
        phi = head.spacing_angle(a, b, (g - 1) * spacing, lead=False)
        u = nearest_angle(phi - math.degrees(math.atan2(t[1], t[0])), u)
        lateral, _ = track_offsets(offsets, u, t)
        base = a0[i] - lateral[a] * nrm
        seg = []
        for j in range(g):
            e = matches[j][i]
            p0, p1 = _edges(rings[j])
            s = np.array([(p0[e] - base) @ t, (p1[e] - base) @ t])
            seg.append((nozzles[j], s.min(), s.max()))
            printed[j][e] = True
        # a group pass carries its outermost ring's feature, each other ring's nozzle its own
        p = build_pass(features[0], u, t, base, seg, offsets, speeds[0],
                       nozzle_features=inner_features)
        if p is not None:
            passes.append(p)
    # everything not printed by the group: its own nozzle, contiguous runs chained
    for j in range(g):
        ring = rings[j]
        todo = ~printed[j]
        if not todo.any():
            continue
        if todo.all():
            passes += single_loop_passes(ring, nozzles[j], u, offsets, features[j], speeds[j])
            continue
        start = int(np.flatnonzero(~todo)[-1]) + 1
        order = (np.arange(len(ring)) + start) % len(ring)
        run: list[int] = []
        for e in list(order) + [None]:
            if e is not None and todo[e]:
                run.append(e)
                continue
            if run:
                pts = np.vstack([ring[run], ring[(run[-1] + 1) % len(ring)]])
                passes += polyline_passes(pts, nozzles[j], u, offsets, features[j], speeds[j],
                                          closed=False)
                run = []
    return passes, u


def nearest_first(ends: np.ndarray, start: np.ndarray, leave=None) -> list[tuple[int, bool]]:
    """Items with two ends ``ends (k, 2, 2)`` taken greedily from ``start``: each next the one
    with an end nearest where the last was left, as ``(index, reversed)`` (reversed: entered at
    its second end, the strictly nearer; on ties the lower index, as it is). An item is left at
    its other end, or where ``leave(index, at)`` says (a closed line, entered and left at its
    vertex nearest ``at``)."""
    ends = np.asarray(ends, float).reshape(-1, 2, 2)
    left = np.ones(len(ends), bool)
    out: list[tuple[int, bool]] = []
    at = np.asarray(start, float)
    for _ in range(len(ends)):
        d = np.hypot(*(ends - at).transpose(2, 0, 1))      # (k, 2)
        d[~left] = np.inf
        i = int(np.argmin(d.min(axis=1)))
        back = bool(d[i, 1] < d[i, 0])
        left[i] = False
        out.append((i, back))
        at = leave(i, at) if leave is not None else ends[i, 0 if back else 1]
    return out


def nearest_angle(target: float, current: float) -> float:
    """``target`` shifted by whole turns to lie within 180 degrees of ``current``."""
    return target + 360.0 * round((current - target) / 360.0)

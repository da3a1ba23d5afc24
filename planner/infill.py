"""Rectilinear infill with all nozzles: lines, bands of lines, serpentine or thesis order.

Lines are indexed on a grid ``y_i = y0 + i * spacing`` across the part-frame direction ``t``.
A head band at pitch ``m * spacing`` lays lines ``i0 + rank_k * m`` in one pass (thesis fig. 16:
``m`` interleaved passes, then a step of ``n * m`` lines).
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from mnslice.frames import rotate

from .head import Band
from .model import Pass
from .passes import MIN_SPAN


def line_segments(region, angle_deg: float, spacing: float, y0: float,
                  bead_width: float = 0.0) -> dict[int, np.ndarray]:
    """Clip the grid lines at ``angle_deg`` to ``region`` (vectorised ray/region intersection).

    Returns ``{line index: (j, 2) float}``: the pieces ``[a, b]`` along ``t`` of each line,
    measured in the frame rotated by ``-angle_deg`` (t = +x, left normal = +y).
    With ``bead_width`` w, an end that meets the boundary at a slant alpha is pulled back by
    ``min(w/4, (w/8) cot alpha)``: a flat bead end there half overlaps the perimeter bead
    and half leaves a gap; pulling back cuts the overlap to about a half.
    """
    if region is None or region.is_empty:
        return {}
    local = shapely.affinity.rotate(region, -angle_deg, origin=(0, 0), use_radians=False)
    xmin, ymin, xmax, ymax = local.bounds
    i_lo = math.ceil((ymin - y0) / spacing - 1e-9)
    i_hi = math.floor((ymax - y0) / spacing + 1e-9)
    if i_hi < i_lo:
        return {}
    idx = np.arange(i_lo, i_hi + 1)
    y = y0 + idx * spacing
    coords = np.stack([np.stack([np.full_like(y, xmin - 1), y], -1),
                       np.stack([np.full_like(y, xmax + 1), y], -1)], 1)
    lines = shapely.linestrings(coords)
    shapely.prepare(local)
    clipped = shapely.intersection(lines, local)
    parts, owner = shapely.get_parts(clipped, return_index=True)
    keep = (shapely.get_type_id(parts) == 1) & ~shapely.is_empty(parts)  # LineStrings
    parts, owner = parts[keep], owner[keep]
    out: dict[int, np.ndarray] = {}
    if len(parts) == 0:
        return out
    first = shapely.get_coordinates(shapely.get_point(parts, 0))[:, 0]
    last = shapely.get_coordinates(shapely.get_point(parts, -1))[:, 0]
    ends = np.sort(np.column_stack([first, last]), axis=1)
    if bead_width > 0:
        ends = _pull_back(local.boundary, ends, shapely.get_coordinates(shapely.get_point(parts, 0))[:, 1],
                          bead_width)
    order = np.lexsort((ends[:, 0], owner))
    owner, ends = owner[order], ends[order]
    cuts = np.flatnonzero(np.diff(owner)) + 1
    for line_no, seg in zip(owner[np.r_[0, cuts]], np.split(ends, cuts)):
        out[int(idx[line_no])] = seg
    return out


def _pull_back(boundary, ends: np.ndarray, y: np.ndarray, w: float) -> np.ndarray:
    """Shorten ``ends (k, 2)`` (pieces on lines at heights ``y (k,)``) where they meet the
    ``boundary`` obliquely; never by more than a quarter of the piece."""
    parts = shapely.get_parts(boundary)
    edges = []
    for part in parts:  # one ring at a time: its consecutive vertices are its edges
        c = shapely.get_coordinates(part)
        edges.append(np.stack([c[:-1], c[1:]], axis=1))
    edges = np.concatenate(edges) if edges else np.zeros((0, 2, 2))
    tree = shapely.STRtree(shapely.linestrings(edges))
    pts = shapely.points(np.column_stack([ends.reshape(-1), np.repeat(y, 2)]))
    hit = tree.query_nearest(pts, return_distance=False, all_matches=False)[1]
    tvec = edges[hit, 1] - edges[hit, 0]
    tx, ty = np.abs(tvec[:, 0]), np.abs(tvec[:, 1])
    cot = np.where(ty > 1e-12, tx / np.maximum(ty, 1e-12), np.inf)
    delta = np.minimum(w / 4.0, 0.125 * w * cot).reshape(-1, 2)
    delta = np.minimum(delta, 0.25 * (ends[:, 1:2] - ends[:, 0:1]))
    return np.column_stack([ends[:, 0] + delta[:, 0], ends[:, 1] - delta[:, 1]])


def flatten_segments(segments: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``{line: (j, 2)}`` -> ``(line (k,) int, ends (k, 2) float)``, sorted by line then start."""
    if not segments:
        return np.zeros(0, int), np.zeros((0, 2))
    lines = sorted(segments)
    idx = np.concatenate([np.full(len(segments[i]), i) for i in lines])
    return idx, np.vstack([segments[i] for i in lines])


def band_passes(segments: tuple[np.ndarray, np.ndarray], band: Band, spacing: float, y0: float,
                angle_deg: float, u: float, offsets: np.ndarray, feature: str, speed: float,
                serpentine: bool, phase: int = 0) -> list[Pass]:
    """Group the line pieces into passes of ``band`` and build them in lateral order.

    ``segments`` is :func:`flatten_segments`' output. ``band.lateral``/``band.ahead`` are the
    nozzles' offsets (left of / ahead of nozzle 1) for direction ``t`` at platform angle ``u``;
    the laterals must be multiples of ``spacing``. ``serpentine`` alternates the travel
    direction. ``phase`` shifts the grouping of lines into blocks of ``n * m`` lines.
    """
    line, ends = segments
    if len(line) == 0:
        return []
    members = band.members
    lat = band.lateral[members]
    rank = np.rint((lat - lat[0]) / spacing).astype(int)     # 0, m, 2m, ...
    m = int(rank[1]) if len(rank) > 1 else 1
    n = len(members)
    q = ((line - phase) // m) % n
    i0 = line - q * m
    nozzle = members[q]
    ahead = band.ahead
    t = rotate(np.array([1.0, 0.0]), angle_deg)
    nrm = rotate(np.array([0.0, 1.0]), angle_deg)
    order = np.lexsort((ends[:, 0], i0))
    i0, nozzle, ends = i0[order], nozzle[order], ends[order]
    cuts = np.flatnonzero(np.diff(i0)) + 1
    passes: list[Pass] = []
    forward = True
    for start, k, ab in zip(i0[np.r_[0, cuts]], np.split(nozzle, cuts), np.split(ends, cuts)):
        base = (y0 + start * spacing - lat[0]) * nrm   # nozzle 1's line: the first member is on `start`
        lead = ahead[k]
        if forward:
            s_on, s_off, d = ab[:, 0] - lead, ab[:, 1] - lead, t
        else:  # the same line laid backwards: positions along -t, the lead flips sign
            s_on, s_off, d = -ab[:, 1] + lead, -ab[:, 0] + lead, -t
        keep = (s_off - s_on) > MIN_SPAN
        if keep.any():
            k, s_on, s_off = k[keep], s_on[keep], s_off[keep]
            s0 = float(s_on.min())
            o = np.lexsort((k, s_on))
            spans = np.column_stack([k[o], s_on[o] - s0, s_off[o] - s0])
            passes.append(Pass(feature, float(u), base + s0 * d, d, float(s_off.max()) - s0,
                               spans, float(speed)))
        if serpentine:
            forward = not forward
    return passes

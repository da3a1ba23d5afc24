"""Rectilinear infill with all nozzles: lines, bands of lines, serpentine or thesis order.

Lines are indexed on a grid ``y_i = y0 + i * spacing`` across the part-frame direction ``t``.
A head band at pitch ``m * spacing`` lays lines ``i0 + rank_k * m`` in one pass (thesis fig. 16:
``m`` interleaved passes, then a step of ``n * m`` lines).
"""

from __future__ import annotations


from dataclasses import dataclass

import numpy as np
import shapely

from mnslice.features import Feature
from mnslice.frames import rotate

from .head import Band
from .model import Pass
from .passes import MIN_SPAN


def line_segments(region, angle_deg: float, spacing: float, y0: float,
                  bead_width: float = 0.0) -> dict[int, np.ndarray]:
    """Clip the grid lines at ``angle_deg`` to ``region``: the thesis' ray/region intersection
    (fig. 25-26) as one vectorised scanline pass over all boundary edges.

    Returns ``{line index: (j, 2) float}``: the pieces ``[a, b]`` along ``t`` of each line,
    measured in the frame rotated by ``-angle_deg`` (t = +x, left normal = +y). Crossings of
    a line with the boundary, sorted along it, alternate in and out (even-odd rule).
    With ``bead_width`` w, an end that meets the boundary at a slant alpha is pulled back by
    ``min(w/8, (w/16) cot alpha)`` (``PULL_BACK_*``): a flat bead end there half overlaps the
    perimeter bead and half leaves a gap; pulling back trades some overlap for some gap.
    """
    if region is None or region.is_empty:
        return {}
    polys = shapely.get_parts(region)
    polys = polys[shapely.get_type_id(polys) == 3]
    rings = shapely.get_rings(polys)
    xy, ring = shapely.get_coordinates(rings, return_index=True)
    if len(xy) == 0:
        return {}
    xy = rotate(xy, -angle_deg)
    same = ring[1:] == ring[:-1]                      # consecutive vertices of one ring: edges
    a, b = xy[:-1][same], xy[1:][same]                # (E, 2)
    lo, hi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    # line i (y = y0 + i s) crosses an edge when lo <= y < hi (half-open: a vertex counts once)
    i0 = np.ceil((lo - y0) / spacing - 1e-12).astype(np.int64)
    i1 = np.ceil((hi - y0) / spacing - 1e-12).astype(np.int64)
    count = np.maximum(i1 - i0, 0)
    total = int(count.sum())
    if total == 0:
        return {}
    edge = np.repeat(np.arange(len(a)), count)
    line = i0[edge] + (np.arange(total) - np.repeat(np.cumsum(count) - count, count))
    y = y0 + line * spacing
    ea, eb = a[edge], b[edge]
    x = ea[:, 0] + (y - ea[:, 1]) * (eb[:, 0] - ea[:, 0]) / (eb[:, 1] - ea[:, 1])
    order = np.lexsort((x, line))
    line, x, edge = line[order], x[order], edge[order]
    # pair crossings per line: (0,1), (2,3), ... (a closed boundary crosses a line evenly)
    starts = np.r_[0, np.flatnonzero(np.diff(line)) + 1]
    rank = np.arange(total) - np.repeat(starts, np.diff(np.r_[starts, total]))
    first = rank % 2 == 0
    nxt = np.flatnonzero(first) + 1
    ok = nxt < total
    fi, ni = np.flatnonzero(first)[ok], nxt[ok]
    ok = line[fi] == line[ni]
    fi, ni = fi[ok], ni[ok]
    ends = np.column_stack([x[fi], x[ni]])
    owner = line[fi]
    keep = ends[:, 1] - ends[:, 0] > 1e-9
    ends, owner, fi, ni = ends[keep], owner[keep], fi[keep], ni[keep]
    if len(ends) == 0:
        return {}
    if bead_width > 0:
        ends = _pull_back(b[edge[fi]] - a[edge[fi]], b[edge[ni]] - a[edge[ni]], ends, bead_width)
    out: dict[int, np.ndarray] = {}
    cuts = np.flatnonzero(np.diff(owner)) + 1
    for line_no, seg in zip(owner[np.r_[0, cuts]], np.split(ends, cuts)):
        out[int(line_no)] = seg
    return out


#: a slanted line end's pull-back: ``min(PULL_BACK_MAX w, PULL_BACK_COT w cot alpha)``
PULL_BACK_MAX, PULL_BACK_COT = 0.125, 0.0625


def _pull_back(edge_in: np.ndarray, edge_out: np.ndarray, ends: np.ndarray, w: float) -> np.ndarray:
    """Shorten ``ends (k, 2)`` where the boundary edges they end on (``edge_in``/``edge_out``,
    ``(k, 2)`` direction vectors) meet the line obliquely; never by more than a quarter."""
    def slant(v: np.ndarray) -> np.ndarray:
        tx, ty = np.abs(v[:, 0]), np.abs(v[:, 1])
        cot = np.where(ty > 1e-12, tx / np.maximum(ty, 1e-12), np.inf)
        return np.minimum(PULL_BACK_MAX * w, PULL_BACK_COT * w * cot)

    cap = 0.25 * (ends[:, 1] - ends[:, 0])
    d0, d1 = np.minimum(slant(edge_in), cap), np.minimum(slant(edge_out), cap)
    return np.column_stack([ends[:, 0] + d0, ends[:, 1] - d1])


def flatten_segments(segments: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``{line: (j, 2)}`` -> ``(line (k,) int, ends (k, 2) float)``, sorted by line then start."""
    if not segments:
        return np.zeros(0, int), np.zeros((0, 2))
    lines = sorted(segments)
    idx = np.concatenate([np.full(len(segments[i]), i) for i in lines])
    return idx, np.vstack([segments[i] for i in lines])


@dataclass(frozen=True)
class Raster:
    """The line pieces of one area: lines ``spacing`` apart at part-frame angle ``angle_deg``,
    line ``i`` at lateral ``y0 + i * spacing``; ``line (k,) int`` and ``ends (k, 2)`` are
    :func:`flatten_segments`' output (positions along the line direction)."""

    line: np.ndarray
    ends: np.ndarray
    spacing: float
    y0: float
    angle_deg: float


def band_tiling(band: Band, spacing: float) -> tuple[np.ndarray, int, np.ndarray]:
    """How ``band``'s nozzles share the lines ``spacing`` apart: ``rank (n,)`` each member's
    line offset from the first member's (0, m, 2m, ... for equally spaced tracks; any whole
    numbers that tile the lines for other bands), ``g`` their greatest common divisor and
    ``by_residue (n,)`` the member whose ``rank / g`` is each residue mod n. The pass that
    starts on line ``i0`` lays ``i0 + rank``; passes start on the lines whose block
    ``(i - phase) // g`` is a multiple of n, so every line is laid once (the ranks over ``g``
    are a complete residue system mod n, :meth:`~.head.Head.tiling_bands`)."""
    lat = band.lateral[band.members]
    rank = np.rint((lat - lat[0]) / spacing).astype(int)
    n = len(rank)
    g = max(1, int(np.gcd.reduce(rank[1:]))) if n > 1 else 1
    by_residue = np.zeros(n, int)
    by_residue[(rank // g) % n] = np.arange(n)
    return rank, g, by_residue


def band_passes(raster: Raster, band: Band, u: float, feature: Feature, speed: float,
                serpentine: bool, phase: int = 0) -> list[Pass]:
    """Group the raster's line pieces into passes of ``band`` and build them in lateral order.

    ``band.lateral``/``band.ahead`` are the nozzles' offsets (left of / ahead of nozzle 1) for
    the raster's direction at platform angle ``u``; the laterals must be multiples of the
    raster's spacing (:func:`band_tiling`). ``serpentine`` alternates the travel direction.
    ``phase`` shifts the grouping of lines into blocks of ``n * g`` lines.
    """
    line, ends, spacing, y0, angle_deg = raster.line, raster.ends, raster.spacing, raster.y0, raster.angle_deg
    if len(line) == 0:
        return []
    members = band.members
    lat = band.lateral[members]
    rank, g, by_residue = band_tiling(band, spacing)
    n = len(members)
    q = by_residue[((line - phase) // g) % n]
    return head_line_passes(line - rank[q], members[q], ends, y0, float(lat[0]), spacing, band.ahead,
                            angle_deg, u, feature, speed, serpentine, one_nozzle=n == 1)


def head_line_passes(i0: np.ndarray, nozzle: np.ndarray, ends: np.ndarray, y0: float,
                     lat0: float, spacing: float, ahead: np.ndarray, angle_deg: float, u: float,
                     feature: Feature, speed: float, serpentine: bool,
                     one_nozzle: bool = False) -> list[Pass]:
    """Line pieces ``ends (k, 2)`` (along the raster direction ``angle_deg``), each laid by
    ``nozzle (k,)`` while nozzle 1 runs on its head line ``i0 (k,)`` (lateral ``y0 + i0 *
    spacing - lat0``), as passes in lateral order, one per head line (``one_nozzle``: one per piece, so
    the toolpath retracts over long gaps); ``ahead (n,)`` each nozzle's lead along the
    direction at platform angle ``u``; ``serpentine`` alternates the travel direction."""
    t = rotate(np.array([1.0, 0.0]), angle_deg)
    nrm = rotate(np.array([0.0, 1.0]), angle_deg)
    order = np.lexsort((ends[:, 0], i0))
    i0, nozzle, ends = i0[order], nozzle[order], ends[order]
    cuts = np.flatnonzero(np.diff(i0)) + 1
    passes: list[Pass] = []
    forward = True
    for start, k, ab in zip(i0[np.r_[0, cuts]], np.split(nozzle, cuts), np.split(ends, cuts)):
        base = (y0 + start * spacing - lat0) * nrm   # nozzle 1's line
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
            if one_nozzle:
                for kk, a, b in zip(k[o].tolist(), s_on[o].tolist(), s_off[o].tolist()):
                    passes.append(Pass(feature, float(u), base + a * d, d, b - a,
                                       np.array([[kk, 0.0, b - a]]), float(speed)))
            else:
                spans = np.column_stack([k[o], s_on[o] - s0, s_off[o] - s0])
                passes.append(Pass(feature, float(u), base + s0 * d, d, float(s_off.max()) - s0,
                                   spans, float(speed)))
        if serpentine:
            forward = not forward
    return passes

"""Medial axis of narrow areas -> centre polylines with the width the area has along them.

Shapely 2 has no medial axis; this approximates it from the Voronoi diagram of the areas'
boundaries sampled densely (from Qhull's Delaunay triangulation): the Voronoi edges that lie inside an
area are (up to the sampling step) its medial axis. Branches that only run into a corner (a leaf
shorter than the area is wide) are pruned, free ends are extended to the boundary, and each
segment gets the width ``2 r`` of the clearance ``r`` there, clamped to ``[w_min, w_max]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

SAMPLE_STEP = 0.04   # mm: boundary sampling of the Voronoi sites (the axis' accuracy ~ step^2 / r)
SEGMENT_MAX = 0.5    # mm: longest bead segment (the width is taken per segment)
SIMPLIFY = 0.01      # mm: centre lines without vertices closer than this to a straight line
PRUNE_ROUNDS = 3


@dataclass(frozen=True)
class ThickLine:
    """An open centre polyline ``points (k, 2)`` and its bead width per segment ``(k - 1,)``."""

    points: np.ndarray
    widths: np.ndarray


def _unique_rows(pts: np.ndarray, decimals: int) -> tuple[np.ndarray, np.ndarray]:
    """``pts (k, 2)`` rounded, without repeats (sorted by x, then y), and each row's index
    into them (``np.unique(axis=0)``, faster through a complex view)."""
    r = np.round(pts, decimals)
    z, inv = np.unique(r[:, 0] + 1j * r[:, 1], return_inverse=True)
    return np.column_stack([z.real, z.imag]), inv.ravel()


def _circumcentres(tri: np.ndarray) -> np.ndarray:
    """``(t, 2)`` circumcentres of the triangles ``tri (t, 3, 2)`` (degenerate ones: NaN)."""
    a, b, c = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = 2.0 * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    bb, cc = (b * b).sum(axis=1), (c * c).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (c[:, 1] * bb - b[:, 1] * cc) / d
        uy = (b[:, 0] * cc - c[:, 0] * bb) / d
    return a + np.column_stack([ux, uy])


def _axis_edges(area, step: float):
    """The Voronoi edges of the sampled boundary that lie inside ``area``: LineStrings, and the
    sites ``(s, 2)``. The diagram is the dual of Qhull's Delaunay triangulation
    (``scipy.spatial.Delaunay``: ~10x faster than GEOS' diagram): one vertex per triangle (its
    circumcentre, those closer than 1e-9 mm merged: cocircular sites), one edge per pair of
    neighbouring triangles, so the edges share exact ends."""
    from scipy.spatial import Delaunay

    boundary = shapely.segmentize(shapely.boundary(area), step)
    sites, _ = _unique_rows(shapely.get_coordinates(boundary), 9)
    if len(sites) < 4:
        return np.array([], dtype=object), sites
    tri = Delaunay(sites)
    centres = _circumcentres(sites[tri.simplices])
    shapely.prepare(area)
    inside = np.isfinite(centres).all(axis=1)
    inside[inside] = shapely.contains_xy(area, centres[inside, 0], centres[inside, 1])
    verts, vid = _unique_rows(np.where(inside[:, None], centres, 0.0), 9)
    t = np.repeat(np.arange(len(centres)), 3)
    nb = tri.neighbors.ravel()
    pair = (nb > t) & inside[t] & inside[np.maximum(nb, 0)]   # each inner edge once
    ridges = np.column_stack([vid[t[pair]], vid[nb[pair]]])
    ridges = ridges[ridges[:, 0] != ridges[:, 1]]
    ridges = np.unique(np.sort(ridges, axis=1), axis=0) if len(ridges) else ridges
    if len(ridges) == 0:
        return np.array([], dtype=object), sites
    edges = shapely.linestrings(verts[ridges])
    return edges[shapely.contains_properly(area, edges)], sites


class _Clearance:
    """Distance from points to the nearest boundary site (the clearance of the area there)."""

    def __init__(self, sites: np.ndarray):
        from scipy.spatial import cKDTree

        self.tree = cKDTree(sites)

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        if len(pts) == 0:
            return np.zeros(0)
        return self.tree.query(np.asarray(pts, float).reshape(-1, 2))[0]


def _end_keys(lines) -> tuple[np.ndarray, np.ndarray]:
    """First and last vertex of each line, as rounded keys ``(k, 2)``."""
    first = np.round(shapely.get_coordinates(shapely.get_point(lines, 0)), 7)
    last = np.round(shapely.get_coordinates(shapely.get_point(lines, -1)), 7)
    return first, last


def _prune(lines, clearance: _Clearance, r_min: float):
    """Drop leaf branches (one free end) shorter than twice the clearance where they join."""
    for _ in range(PRUNE_ROUNDS):
        if len(lines) < 2:
            return lines
        first, last = _end_keys(lines)
        ends = np.concatenate([first, last])
        _, inv, counts = np.unique(ends, axis=0, return_inverse=True, return_counts=True)
        deg = counts[inv.ravel()]
        k = len(lines)
        d_first, d_last = deg[:k], deg[k:]
        length = shapely.length(lines)
        r_first, r_last = clearance(first), clearance(last)
        leaf = ((d_first == 1) & (d_last >= 3) & (length < 2.0 * r_last)) | \
               ((d_last == 1) & (d_first >= 3) & (length < 2.0 * r_first))
        if not leaf.any():
            return lines
        merged = shapely.line_merge(shapely.multilinestrings(lines[~leaf]))
        lines = shapely.get_parts(merged)
    return lines


def _extend_ends(pts: np.ndarray, area, reach: float) -> np.ndarray:
    """``pts (k, 2)`` with each end moved outwards along its last segment to the boundary of
    ``area`` (at most ``reach``)."""
    pts = pts.copy()
    for end, prev in ((0, 1), (-1, -2)):
        d = pts[end] - pts[prev]
        n = float(np.hypot(*d))
        if n < 1e-9:
            continue
        far = pts[end] + d / n * reach
        seg = shapely.intersection(shapely.linestrings([pts[end], far]), area)
        inside = shapely.get_parts(seg)
        if len(inside) == 0:
            continue
        # the piece that starts at the end point
        start = shapely.points(pts[end])
        piece = inside[np.argmin(shapely.distance(inside, start))]
        ext = float(shapely.length(piece)) if shapely.distance(piece, start) < 1e-7 else 0.0
        pts[end] = pts[end] + d / n * ext
    return pts


def thick_lines(area, w_min: float, w_max: float) -> list[ThickLine]:
    """Centre polylines of the narrow ``area`` (a (Multi)Polygon) with per-segment widths.

    Parts of the axis where the area is narrower than ``w_min`` are left out; widths are
    clamped to ``w_max``. Ordered as the axis pieces come (deterministic for equal input)."""
    if area is None or area.is_empty:
        return []
    edges, sites = _axis_edges(area, SAMPLE_STEP)
    if len(edges) == 0:
        return []
    clearance = _Clearance(sites)
    r_min = w_min / 2.0
    coords = shapely.get_coordinates(edges).reshape(-1, 2, 2)
    r = clearance(coords.reshape(-1, 2)).reshape(-1, 2)
    edges = edges[(r >= r_min).all(axis=1)]
    if len(edges) == 0:
        return []
    lines = shapely.get_parts(shapely.line_merge(shapely.multilinestrings(edges)))
    lines = _prune(lines, clearance, r_min)
    lines = shapely.simplify(lines, SIMPLIFY)
    lines = shapely.segmentize(lines, SEGMENT_MAX)
    first, last = _end_keys(lines)
    ends = np.concatenate([first, last])
    _, inv, counts = np.unique(ends, axis=0, return_inverse=True, return_counts=True)
    free = (counts[inv.ravel()] == 1).reshape(2, -1)
    out = []
    for i, line in enumerate(lines):
        pts = shapely.get_coordinates(line)
        pts = pts[np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-6]]
        if len(pts) < 2:
            continue
        rv = clearance(pts)
        rm = clearance(0.5 * (pts[:-1] + pts[1:]))
        width = np.clip(2.0 * (rv[:-1] + 4.0 * rm + rv[1:]) / 6.0, w_min, w_max)
        if free[0, i] or free[1, i]:
            ext = _extend_ends(pts, area, 2.0 * float(rv[[0, -1]].max()))
            pts[0] = ext[0] if free[0, i] else pts[0]
            pts[-1] = ext[-1] if free[1, i] else pts[-1]
        out.append(ThickLine(np.ascontiguousarray(pts), np.ascontiguousarray(width)))
    return out

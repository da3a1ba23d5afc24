"""Medial axis of narrow areas -> centre polylines with the width the area has along them.

Shapely 2 has no medial axis; this approximates it from the Voronoi diagram of the areas'
boundaries sampled densely (the dual of ``shapely.delaunay_triangles``): the Voronoi edges that lie inside an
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
CAP_CORNER = 0.9     # the share of the half width at which a free end's cap corners are traced
STUB_MIN = 0.1       # mm: shortest narrower stub finishing a rounded free end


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
    """The Voronoi edges of the sampled boundary that lie inside ``area``: LineStrings, the
    clearance at their ends ``(k, 2)`` and the sites ``(s, 2)``.

    The diagram is the dual of GEOS' Delaunay triangulation of the sites
    (``shapely.delaunay_triangles``; GEOS' own diagram is ~20x slower to build): one vertex per
    triangle, its circumcentre (no site is nearer than the circumradius: the clearance there;
    vertices closer than 1e-9 mm are one, cocircular sites), and one edge per pair of triangles
    sharing a side, so the edges share exact ends."""
    boundary = shapely.segmentize(shapely.boundary(area), step)
    sites, _ = _unique_rows(shapely.get_coordinates(boundary), 9)
    none = np.array([], dtype=object), np.zeros((0, 2))
    if len(sites) < 4:
        return *none, sites
    try:
        tris = shapely.get_parts(shapely.delaunay_triangles(shapely.multipoints(sites)))
    except shapely.errors.GEOSException:   # near-degenerate sites (a tiny part): GEOS' diagram
        return _voronoi_edges(area, sites)
    corners = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]          # (t, 3, 2)
    centres = _circumcentres(corners)
    radius = np.hypot(*(corners[:, 0] - centres).T)
    shapely.prepare(area)
    inside = np.isfinite(centres).all(axis=1)
    inside[inside] = shapely.contains_xy(area, centres[inside, 0], centres[inside, 1])
    # the triangles' sides by their sites' indices: a side inside the diagram has two triangles
    key = sites[:, 0] + 1j * sites[:, 1]
    ids = np.searchsorted(key, corners[..., 0] + 1j * corners[..., 1])         # (t, 3)
    side = np.sort(np.stack([ids, np.roll(ids, -1, axis=1)], axis=2), axis=2).reshape(-1, 2)
    code = side[:, 0] * len(sites) + side[:, 1]
    order = np.argsort(code, kind="stable")
    twin = np.flatnonzero(code[order][1:] == code[order][:-1])
    t1, t2 = order[twin] // 3, order[twin + 1] // 3
    both = inside[t1] & inside[t2]
    verts, vid = _unique_rows(np.where(inside[:, None], centres, 0.0), 9)
    r = np.zeros(len(verts))
    r[vid] = radius
    ridges = np.column_stack([vid[t1[both]], vid[t2[both]]])
    ridges = ridges[ridges[:, 0] != ridges[:, 1]]
    if len(ridges) == 0:
        return *none, sites
    ridges = np.unique(np.sort(ridges, axis=1), axis=0)
    edges = shapely.linestrings(verts[ridges])
    inner = shapely.contains_properly(area, edges)
    return edges[inner], r[ridges[inner]], sites


def _voronoi_edges(area, sites: np.ndarray):
    """:func:`_axis_edges` by GEOS' own (slower, sturdier) Voronoi diagram of ``sites``."""
    edges = shapely.get_parts(shapely.voronoi_polygons(shapely.multipoints(sites), only_edges=True))
    shapely.prepare(area)
    edges = edges[shapely.contains_properly(area, edges)]
    r = _Clearance(sites)(shapely.get_coordinates(edges)).reshape(-1, 2)
    return edges, r, sites


class _Clearance:
    """Distance from points to the nearest boundary site (the clearance of the area there)."""

    def __init__(self, sites: np.ndarray):
        self.tree = shapely.STRtree(shapely.points(sites))

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        if len(pts) == 0:
            return np.zeros(0)
        _, dist = self.tree.query_nearest(shapely.points(pts), return_distance=True, all_matches=False)
        return dist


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


def _ray_reach(origins: np.ndarray, ends: np.ndarray, area) -> np.ndarray:
    """``(k,)`` share of each segment ``origins (k, 2) -> ends (k, 2)`` (each starting inside
    ``area``) before it first meets the boundary of ``area`` (1 where it does not)."""
    rings = shapely.get_rings(shapely.get_parts(area))
    pts, ring = shapely.get_coordinates(rings, return_index=True)
    same = ring[1:] == ring[:-1]
    a, e = pts[:-1][same], (pts[1:] - pts[:-1])[same]            # boundary edges a -> a + e
    tree = shapely.STRtree(shapely.linestrings(np.stack([a, a + e], axis=1)))
    ray, edge = tree.query(shapely.linestrings(np.stack([origins, ends], axis=1)),
                           predicate="intersects")
    v, q = (ends - origins)[ray], a[edge] - origins[ray]
    ee = e[edge]
    den = v[:, 0] * ee[:, 1] - v[:, 1] * ee[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[:, 0] * ee[:, 1] - q[:, 1] * ee[:, 0]) / den
    t = np.where(np.abs(den) > 1e-300, np.clip(t, 0.0, 1.0), 1.0)  # parallel: touching only
    share = np.ones(len(origins))
    np.minimum.at(share, ray, t)
    return share


def _extend_ends(lines: list[np.ndarray], widths: list[np.ndarray], free: np.ndarray,
                 reach: np.ndarray, area, clearance: "_Clearance", w_min: float, w_max: float) -> None:
    """Each free end (``free (2, k)``: first, last point of line k) of the open polylines
    ``lines`` (each ``(m, 2)``, with ``widths`` per segment; both changed in place) moved
    outwards along its end segment to the boundary of ``area``, at most ``reach (k,)`` far.

    The end bead keeps its width as far as its flat cap fits (the cap's centre or either corner
    inside the area, traced at ``CAP_CORNER`` of the half width, meets the boundary); where the
    centre goes on further (a rounded end), a narrower stub as wide as the area there finishes it.
    A cap square to a wall reaches the wall; none crosses into what bounds the area."""
    rows = []
    for end, prev, f in ((0, 1, free[0]), (-1, -2, free[1])):
        for i in np.flatnonzero(f):
            d = lines[i][end] - lines[i][prev]
            n = float(np.hypot(*d))
            if n >= 1e-9:
                rows.append((i, end, *lines[i][end], *(d / n), widths[i][end] / 2.0))
    if not rows:
        return
    rows_a = np.array(rows, float)
    line, end = rows_a[:, 0].astype(int), rows_a[:, 1].astype(int)
    origin, unit, half = rows_a[:, 2:4], rows_a[:, 4:6], rows_a[:, 6]
    far = reach[line][:, None]
    normal = np.stack([-unit[:, 1], unit[:, 0]], axis=1) * (CAP_CORNER * half)[:, None]
    starts = np.concatenate([origin, origin + normal, origin - normal])
    share = _ray_reach(starts, starts + np.tile(unit * far, (3, 1)), area).reshape(3, -1)
    inside = shapely.contains_xy(area, *starts[len(origin):].T).reshape(2, -1)
    centre = origin + unit * far * share[0][:, None]
    corner = np.where(inside, share[1:], 1.0).min(axis=0)
    capped = origin + unit * far * np.minimum(share[0], corner)[:, None]
    tip = 0.5 * (capped + centre)
    stub = np.clip(2.0 * clearance(tip), w_min, w_max)
    longer = np.hypot(*(centre - capped).T) > STUB_MIN
    for i, k, c, t, w, more in zip(line.tolist(), end.tolist(), capped, centre, stub, longer):
        lines[i][k] = c
        if more:
            lines[i] = np.vstack([t, lines[i]]) if k == 0 else np.vstack([lines[i], t])
            widths[i] = np.r_[w, widths[i]] if k == 0 else np.r_[widths[i], w]


def thick_lines(area, w_min: float, w_max: float) -> list[ThickLine]:
    """Centre polylines of the narrow ``area`` (a (Multi)Polygon) with per-segment widths.

    Parts of the axis where the area is narrower than ``w_min`` are left out; widths are
    clamped to ``w_max``. Ordered as the axis pieces come (deterministic for equal input)."""
    if area is None or area.is_empty:
        return []
    edges, r, sites = _axis_edges(area, SAMPLE_STEP)
    if len(edges) == 0:
        return []
    clearance = _Clearance(sites)
    r_min = w_min / 2.0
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
    pts, li = shapely.get_coordinates(lines, return_index=True)
    if len(pts) < 2:
        return []
    step = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    same = li[1:] == li[:-1]
    kept = np.r_[True, ~same | step]                  # no repeated vertex within a line
    pts, li = pts[kept], li[kept]
    seg = li[1:] == li[:-1]                           # consecutive vertices of one line
    rv = clearance(pts)
    rm = clearance(0.5 * (pts[:-1][seg] + pts[1:][seg]))
    width = np.clip(2.0 * (rv[:-1][seg] + 4.0 * rm + rv[1:][seg]) / 6.0, w_min, w_max)
    starts = np.flatnonzero(np.r_[True, ~seg])        # each line's first vertex
    counts = np.diff(np.r_[starts, len(pts)])
    good = counts >= 2
    if not good.any():
        return []
    pieces = [p.copy() for p, g in zip(np.split(pts, starts[1:]), good) if g]
    seg_of = np.cumsum(np.r_[0, counts - 1])          # each line's first segment
    widths = [width[seg_of[k]:seg_of[k + 1]] for k in np.flatnonzero(good)]
    first, last = starts[good], starts[good] + counts[good] - 1
    reach = 2.0 * np.maximum(rv[first], rv[last])
    _extend_ends(pieces, widths, free[:, li[first]], reach, area, clearance, w_min, w_max)
    return [ThickLine(np.ascontiguousarray(p), np.ascontiguousarray(w)) for p, w in zip(pieces, widths)]

"""Per layer, what a one-nozzle program laid, as the planner's input (:class:`LayerRegions`).

Perimeter loops are the closed chains of consecutive perimeter moves (a chain whose end comes
back within ``CLOSE_GAP`` line widths of its start: PrusaSlicer and Slic3r leave a small seam
gap). External loops (the ``External perimeter`` / ``WALL-OUTER`` role, or in Slic3r 1.3 the
external width) nest into islands and holes by containment; every other loop takes the depth
of its distance from the nearest external loop, and that loop's island and side. The layer's
section is the external loops grown by half a line width; the fill area is the section less
every bead the source laid there but infill (all perimeters, gap fill, bridges, ...), opened
to drop slivers, and only where the source laid infill. A fill piece is solid when the
source's infill there covers most of it (``SOLID_COVER``), top when most of that infill is top
skin. The source's infill moves inside the fill area are left to the planner; every other
depositing move is kept as it was (:mod:`.kept`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from mnslice.features import Feature
from mnslice.slicer.model import Layer, LayerRegions, Loop

from .source import SourceProgram

CLOSE_GAP = 2.0      # line widths: a perimeter chain ending this near its start is a loop
SOLID_COVER = 0.6    # share of a fill piece the source's infill beads cover: solid fill
GRID = 1e-5         # mm: the grid beads are snapped to where GEOS fails on them
SLIVER = 0.3         # line widths: fill pieces narrower than twice this are dropped
_PERIMETERS = (int(Feature.EXTERNAL_PERIMETER), int(Feature.PERIMETER))
_INFILL = (int(Feature.INTERNAL_INFILL), int(Feature.SOLID_INFILL), int(Feature.TOP_SOLID_INFILL))


@dataclass(frozen=True)
class RecoveredLayer:
    """One layer: the planner's regions and which of its source moves are kept as they were
    (``kept`` indexes the :class:`SourceProgram` arrays, in program order)."""

    regions: LayerRegions
    kept: np.ndarray
    replanned: np.ndarray


def _chains(rows: np.ndarray, src: SourceProgram) -> list[np.ndarray]:
    """Runs of consecutive program rows of one role (indices into the source arrays)."""
    if len(rows) == 0:
        return []
    brk = (np.diff(src.row[rows]) != 1) | (np.diff(src.feature[rows]) != 0)
    return np.split(rows, np.flatnonzero(brk) + 1)


def _ring(chain: np.ndarray, src: SourceProgram, w: float) -> np.ndarray | None:
    """The chain's points when it closes into a loop (no closing repeat), else None."""
    pts = np.vstack([src.a[chain[:1]], src.b[chain]])
    if np.hypot(*(pts[-1] - pts[0])) > CLOSE_GAP * w:
        return None
    pts = pts[:-1]   # the end meets the start (or stops a seam gap short of it)
    if len(pts) < 3:
        return None
    x, y = pts[:, 0], pts[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return pts if abs(area) > w * w else None


def _closed_rings(rings: list[np.ndarray]) -> np.ndarray:
    """The rings (no closing repeat, any lengths) as an array of shapely LinearRings."""
    if not rings:
        return np.array([], dtype=object)
    coords = np.vstack([np.vstack([r, r[:1]]) for r in rings])
    ids = np.repeat(np.arange(len(rings)), [len(r) + 1 for r in rings])
    return shapely.linearrings(coords, indices=ids)


def _oriented(pts: np.ndarray, ccw: bool) -> np.ndarray:
    x, y = pts[:, 0], pts[:, 1]
    area = float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return pts if (area > 0) == ccw else pts[::-1].copy()


def _is_external(chains: list[np.ndarray], rings: list[np.ndarray], src: SourceProgram,
                 w_ext: tuple[float, float] | None, w: float, others: np.ndarray) -> np.ndarray:
    """Per chain: laid as the external perimeter, by role; in Slic3r 1.3 (one role for every
    loop) by its narrower width, or where all loops are as wide by shape (:func:`_outermost`)."""
    ext = np.array([src.feature[c[0]] == int(Feature.EXTERNAL_PERIMETER) for c in chains], bool)
    if ext.any() or not chains:
        return ext
    if w_ext is not None:
        widths = np.array([float(np.median(src.width[c])) for c in chains])
        return np.abs(widths - w_ext[0]) < np.abs(widths - w_ext[1])
    return _outermost(rings, w, others)


def _outermost(rings: list[np.ndarray], w: float, others: np.ndarray) -> np.ndarray:
    """Loops that lie on a boundary: no loop within 1.5 w outside them (an island's outline),
    or none inside them and nothing laid inside (a hole's). ``others`` ``(p, 2)``: the
    midpoints of the layer's other beads."""
    n = len(rings)
    lines = _closed_rings(rings)
    polys = shapely.polygons(lines)
    near = shapely.dwithin(lines[:, None], lines[None, :], 1.5 * w) & ~np.eye(n, dtype=bool)
    probe = np.array([r[0] for r in rings])
    inside = np.array([shapely.contains_xy(polys, *probe[i]) for i in range(n)]).reshape(n, n)
    inside[np.arange(n), np.arange(n)] = False          # inside[i, j]: ring i lies in ring j
    out = np.zeros(n, bool)
    for i in range(n):
        nb = np.flatnonzero(near[i])
        if not inside[i, nb].any():
            out[i] = True                                 # nothing near it is around it
        elif not inside[nb, i].any():                     # nothing near it inside it ...
            empty = not inside[:, i].any() and not (
                len(others) and shapely.contains_xy(polys[i], others[:, 0], others[:, 1]).any())
            out[i] = empty                                # ... and nothing laid inside: a hole
    return out


def _loops(rings: list[np.ndarray], ext: np.ndarray, w: float, max_depth: int):
    """``(loops, outer polygons, hole polygons, used)``: rings nested into islands and holes."""
    polys = shapely.polygons(_closed_rings(rings)) if rings else np.array([])
    ext_idx = np.flatnonzero(ext)
    loops: list[Loop] = []
    used = np.zeros(len(rings), bool)
    if len(ext_idx) == 0:
        return loops, [], [], used
    ep = polys[ext_idx]
    probe = np.array([rings[i][0] for i in ext_idx])
    inside = np.array([[j != i and shapely.contains_xy(ep[j], *probe[i]) for j in range(len(ext_idx))]
                       for i in range(len(ext_idx))], bool).reshape(len(ext_idx), len(ext_idx))
    is_hole = inside.sum(axis=1) % 2 == 1
    area = shapely.area(ep)
    island = np.arange(len(ext_idx))
    for i in np.flatnonzero(is_hole):
        hosts = np.flatnonzero(inside[i] & ~is_hole)
        island[i] = hosts[np.argmin(area[hosts])] if len(hosts) else i
    rank = {int(v): k for k, v in enumerate(np.unique(island[~is_hole]))}
    for k, i in enumerate(ext_idx):
        if int(island[k]) in rank:
            loops.append(Loop(_oriented(rings[i], not is_hole[k]), 0, bool(is_hole[k]),
                              rank[int(island[k])]))
            used[i] = True
    rings_geo = _closed_rings([rings[i] for i in ext_idx])
    for i in np.flatnonzero(~ext):
        dist = shapely.distance(_closed_rings([rings[i]])[0], rings_geo)
        k = int(np.argmin(dist))
        depth = int(round(float(dist[k]) / w))
        if depth < 1 or depth > max_depth or int(island[k]) not in rank:
            continue
        loops.append(Loop(_oriented(rings[i], not is_hole[k]), depth, bool(is_hole[k]),
                          rank[int(island[k])]))
        used[i] = True
    outer = [polys[ext_idx[k]] for k in range(len(ext_idx)) if not is_hole[k] and used[ext_idx[k]]]
    holes = [polys[ext_idx[k]] for k in range(len(ext_idx)) if is_hole[k] and used[ext_idx[k]]]
    loops.sort(key=lambda lp: (lp.island, lp.depth, lp.is_hole))
    return loops, outer, holes, used


def _beads(idx: np.ndarray, src: SourceProgram, w: float):
    """The beads of source moves ``idx`` (their segments grown by half a line width)."""
    idx = idx[np.hypot(*(src.b[idx] - src.a[idx]).T) > GRID] if len(idx) else idx
    if len(idx) == 0:
        return shapely.Polygon()
    segs = shapely.linestrings(np.stack([src.a[idx], src.b[idx]], axis=1))
    try:
        return shapely.buffer(shapely.multilinestrings(segs), w / 2.0, cap_style="flat",
                              join_style="mitre")
    except shapely.errors.GEOSException:   # a robustness failure: bead by bead on a grid
        return _on_grid(shapely.union_all, shapely.buffer(segs, w / 2.0, cap_style="flat"))


def _on_grid(op, *geoms):
    """``op(*geoms)``; where GEOS fails on nearly touching edges, on the geometries made valid,
    then also snapped to a ``GRID`` mm grid."""
    try:
        return op(*geoms)
    except shapely.errors.GEOSException:
        valid = [shapely.make_valid(g) for g in geoms]
    try:
        return op(*valid)
    except shapely.errors.GEOSException:
        return op(*[shapely.make_valid(shapely.set_precision(g, GRID)) for g in valid])


def _as_multi(geom) -> shapely.MultiPolygon:
    parts = [g for g in shapely.get_parts(geom) if g.geom_type == "Polygon" and not g.is_empty]
    return shapely.orient_polygons(shapely.MultiPolygon(parts)) if parts else shapely.MultiPolygon()


def recover_layer(src: SourceProgram, k: int, w: float, max_depth: int,
                  w_ext: tuple[float, float] | None = None) -> RecoveredLayer:
    """Layer ``k`` of ``src`` for the planner at line width ``w``."""
    index, z, h = src.layers[k]
    rows = np.flatnonzero(src.layer == k)
    per = rows[np.isin(src.feature[rows], _PERIMETERS)]
    chains = _chains(per, src)
    closed = [(c, _ring(c, src, w)) for c in chains]
    closed = [(c, r) for c, r in closed if r is not None]
    nonper = rows[~np.isin(src.feature[rows], _PERIMETERS)]
    ext = _is_external([c for c, _ in closed], [r for _, r in closed], src, w_ext, w,
                       0.5 * (src.a[nonper] + src.b[nonper]))
    loops, outer, holes, used = _loops([r for _, r in closed], ext, w, max_depth)
    in_loops = np.concatenate([c for (c, _), u in zip(closed, used) if u] or [np.zeros(0, int)])
    empty = shapely.MultiPolygon()
    section = empty
    if outer:
        shell = _on_grid(shapely.union_all, outer)
        if holes:
            shell = _on_grid(shapely.difference, shell, _on_grid(shapely.union_all, holes))
        section = _as_multi(shapely.buffer(shell, w / 2.0, join_style="mitre", mitre_limit=3.0))
    infill = rows[np.isin(src.feature[rows], _INFILL)]
    others = np.setdiff1d(rows, np.concatenate([in_loops, infill]))
    solid = top = sparse = empty
    replanned = np.zeros(0, int)
    if not section.is_empty and len(infill):
        taken = _on_grid(shapely.union, _beads(in_loops, src, w), _beads(others, src, w))
        fill = _on_grid(shapely.difference, section, taken)
        fill = shapely.buffer(shapely.buffer(fill, -SLIVER * w, join_style="mitre", mitre_limit=3.0),
                              SLIVER * w, join_style="mitre", mitre_limit=3.0)
        fill = _as_multi(_on_grid(shapely.intersection, fill, section))
        mid = 0.5 * (src.a[infill] + src.b[infill])
        pieces = list(fill.geoms)
        owner = np.full(len(infill), -1)
        for j, piece in enumerate(pieces):
            grown = shapely.buffer(piece, w / 2.0)
            shapely.prepare(grown)
            hit = (owner < 0) & shapely.contains_xy(grown, mid[:, 0], mid[:, 1])
            owner[hit] = j
        length = np.hypot(*(src.b[infill] - src.a[infill]).T)
        s_parts, t_parts, p_parts = [], [], []
        for j, piece in enumerate(pieces):
            mine = owner == j
            if not mine.any():
                continue
            cover = float(length[mine].sum()) * w / max(piece.area, 1e-12)
            feats = src.feature[infill[mine]]
            typed_solid = np.isin(feats, _INFILL[1:]).mean()
            solid_piece = cover > SOLID_COVER if src.flavor == "slic3r" else typed_solid > 0.5
            if not solid_piece:
                p_parts.append(piece)
                continue
            s_parts.append(piece)
            if (feats == int(Feature.TOP_SOLID_INFILL)).mean() > 0.5:
                t_parts.append(piece)
        solid, top, sparse = (_as_multi(shapely.MultiPolygon(p)) if p else empty
                              for p in (s_parts, t_parts, p_parts))
        replanned = infill[owner >= 0]
    kept = np.setdiff1d(rows, np.concatenate([in_loops, replanned]))
    layer = Layer(index=int(index), z=float(z), height=float(h), region=section)
    regions = LayerRegions(layer=layer, loops=tuple(loops), solid=solid, top=top, sparse=sparse)
    return RecoveredLayer(regions, kept, replanned)

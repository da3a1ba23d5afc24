"""Per layer, what a one-nozzle program laid, as the planner's input (:class:`LayerRegions`).

Perimeter loops are the closed chains of consecutive perimeter moves (a chain whose end comes
back within ``CLOSE_GAP`` line widths of its start: PrusaSlicer and Slic3r leave a small seam
gap). External loops (the ``External perimeter`` / ``WALL-OUTER`` role, or in Slic3r 1.3 the
external width) nest into islands and holes by containment; every other loop takes the depth
of its distance from the nearest external loop, and that loop's island and side. The layer's
section is the external loops grown by half a line width; the fill area is the section less
every bead the source laid there but infill (all perimeters, gap fill, bridges, ...), opened
to drop slivers, and only where the source laid infill. A fill piece is solid when the
source's infill there covers most of it (``SOLID_COVER``, Slic3r 1.3: one role for all infill);
PrusaSlicer's and Cura's pieces are split where the source laid solid infill in them (the area
its solid lines span), the rest sparse, and top where top skin was laid. The source's
infill moves inside the fill area are left to the planner; every other depositing move is
kept as it was (:mod:`.kept`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from mnslice.features import INFILL_FEATURES, PERIMETER_FEATURES, Feature
from mnslice.slicer.model import Layer, LayerRegions, Loop
from mnslice.tolerances import GEOS_GRID as GRID

from .source import SourceProgram

CLOSE_GAP = 2.0      # line widths: a perimeter chain ending this near its start is a loop
SOLID_COVER = 0.6    # share of a fill piece the source's infill beads cover: solid fill
SLIVER = 0.3         # line widths: fill pieces narrower than twice this are dropped
MAX_OVERLAP = 0.25   # line widths: the most the fill reaches under the loops (PrusaSlicer's
                     # default infill_overlap)
BRIDGE_CLOSE = 1.0   # line widths: a bridge's area closes over gaps up to twice this between
                     # its lines and their turns (bridge lines lie wider apart than w)
_PERIMETERS = tuple(int(f) for f in PERIMETER_FEATURES)
_OVERHANG = int(Feature.OVERHANG_PERIMETER)
_LOOP_ROLES = (*_PERIMETERS, _OVERHANG)
_INFILL = tuple(int(f) for f in INFILL_FEATURES)


@dataclass(frozen=True)
class RecoveredLayer:
    """One layer: the planner's regions and which of its source moves are kept as they were
    (``kept`` indexes the :class:`SourceProgram` arrays, in program order)."""

    regions: LayerRegions
    kept: np.ndarray
    replanned: np.ndarray


def _chains(rows: np.ndarray, src: SourceProgram) -> list[np.ndarray]:
    """Runs of consecutive program rows of one perimeter role (indices into the source
    arrays); an ``Overhang perimeter`` stretch belongs to the run it interrupts (PrusaSlicer
    and Slic3r retype a loop's stretches over air)."""
    if len(rows) == 0:
        return []
    f = src.feature[rows]
    over = f == _OVERHANG
    brk = (np.diff(src.row[rows]) != 1) | ((np.diff(f) != 0) & ~over[1:] & ~over[:-1])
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
    ext = np.array([(src.feature[c] == int(Feature.EXTERNAL_PERIMETER)).any() for c in chains], bool)
    over = np.array([(src.feature[c] == _OVERHANG).all() for c in chains], bool)
    if not chains:
        return ext
    if ext.any():   # by role; loops laid all over air (no role left) by shape
        return ext | (over & _outermost(rings, w, others)) if over.any() else ext
    if w_ext is not None:
        widths = np.array([float(np.median(src.width[c][src.feature[c] != _OVERHANG]))
                           if not o else math.nan for c, o in zip(chains, over)])
        by_width = np.abs(widths - w_ext[0]) < np.abs(widths - w_ext[1])
        return np.where(over, _outermost(rings, w, others), by_width) if over.any() else by_width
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


def _air(idx: np.ndarray, src: SourceProgram, w: float):
    """Where the source laid its re-planned loops' ``Overhang perimeter`` stretches: the
    planner's air (its perimeter passes there become overhang perimeters again), None if none."""
    if len(idx) == 0:
        return None
    air = _as_multi(_beads(idx, src, w))
    return None if air.is_empty else air


def outline_gap(flavor: str, h: float) -> float:
    """How much farther inside the part's outline (mm) the source lays its loops than the
    contract's bead model does: PrusaSlicer and Slic3r put the external loop half its nominal
    width ``w + h (1 - pi / 4)`` inside (their bead: a rectangle with round sides, ``w`` the
    spacing and the contract width of the same volume), the contract ``w / 2``; Cura's line
    width is its spacing (0)."""
    return 0.0 if flavor == "cura" or not math.isfinite(h) else h * (1.0 - math.pi / 4.0) / 2.0


def _shifted(lp: Loop, d: float) -> Loop:
    """``lp`` moved ``d`` mm towards its island's outline (islands' loops out, holes' in), its
    seam where it was; ``lp`` itself where the offset does not stay one ring."""
    g = shapely.buffer(shapely.Polygon(lp.points), -d if lp.is_hole else d, join_style="mitre",
                       mitre_limit=3.0)
    if g.geom_type != "Polygon" or g.is_empty:
        return lp
    pts = _oriented(np.asarray(g.exterior.coords)[:-1], not lp.is_hole)
    start = int(np.argmin(np.hypot(*(pts - lp.points[0]).T)))
    return Loop(np.roll(pts, -start, axis=0), lp.depth, lp.is_hole, lp.island)


def _loop_beads(loops, w: float):
    """The beads the re-planned loops lay (their rings grown by half a line width)."""
    if not loops:
        return shapely.Polygon()
    rings = _closed_rings([lp.points for lp in loops])
    return _on_grid(shapely.union_all, shapely.buffer(rings, w / 2.0, join_style="mitre", mitre_limit=3.0))


def _grown(area, d: float, within):
    """``area`` grown by ``d`` mm, inside ``within``."""
    if d > 0:
        area = shapely.buffer(area, d, join_style="mitre", mitre_limit=3.0)
    return _on_grid(shapely.intersection, area, within)


def fill_overlap(src: SourceProgram, w: float) -> float:
    """How far (mm, at most ``MAX_OVERLAP w``) the source's infill reaches under its loops:
    PrusaSlicer's and Slic3r's ``infill_overlap`` (a percentage of the line width, or mm);
    0 where the program does not say (Cura)."""
    text = str(src.comments.get("infill_overlap", "")).strip()
    try:
        v = float(text.rstrip("%")) * (w / 100.0 if text.endswith("%") else 1.0)
    except ValueError:
        return 0.0
    return float(np.clip(v, 0.0, MAX_OVERLAP * w)) if math.isfinite(v) else 0.0


def _owners(pieces, pts: np.ndarray, reach: float) -> np.ndarray:
    """``(p,)`` per point the first of ``pieces`` within ``reach`` of it (-1: none)."""
    owner = np.full(len(pts), -1)
    for j, piece in enumerate(pieces):
        grown = shapely.buffer(piece, reach)
        shapely.prepare(grown)
        hit = (owner < 0) & shapely.contains_xy(grown, pts[:, 0], pts[:, 1])
        owner[hit] = j
    return owner


def _line_angle(d: np.ndarray) -> float:
    """Degrees in [0, 180): the length-weighted mean direction of undirected segments ``d`` ``(k, 2)``."""
    theta = 2.0 * np.arctan2(d[:, 1], d[:, 0])
    length = np.hypot(d[:, 0], d[:, 1])
    mean = np.arctan2((length * np.sin(theta)).sum(), (length * np.cos(theta)).sum())
    return float(np.degrees(mean / 2.0) % 180.0)


def _polylines(idx: np.ndarray, src: SourceProgram):
    """The source moves ``idx`` (program order) as a MultiLineString, runs of consecutive
    moves that meet joined into one line (a zigzag fill's lines and turns: one buffer of a
    polyline is several times cheaper than of its segments)."""
    apart = np.hypot(*(src.a[idx[1:]] - src.b[idx[:-1]]).T) > GRID
    starts = np.r_[0, np.flatnonzero((np.diff(src.row[idx]) != 1) | apart) + 1]
    pts = np.insert(src.b[idx], starts, src.a[idx[starts]], axis=0)
    runs = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(idx)]) + 1)
    return shapely.multilinestrings(shapely.linestrings(pts, indices=runs))


def _spanned(idx: np.ndarray, src: SourceProgram, w: float, within):
    """The area (inside ``within``) that the source's lines ``idx`` span: their beads closed
    across gaps up to ``2 BRIDGE_CLOSE w`` (bridge lines lie wider apart than ``w``; a fill
    line's turns leave notches)."""
    idx = idx[np.hypot(*(src.b[idx] - src.a[idx]).T) > GRID]
    if len(idx) == 0:
        return shapely.Polygon()
    lines = _polylines(idx, src)
    grown = _on_grid(lambda g: shapely.buffer(g, (0.5 + BRIDGE_CLOSE) * w, cap_style="square",
                                              join_style="mitre", mitre_limit=3.0), lines)
    area = shapely.buffer(grown, -BRIDGE_CLOSE * w, join_style="mitre", mitre_limit=3.0)
    return _on_grid(shapely.intersection, area, within)


def _opened(area, r: float):
    """``area`` without pieces and necks narrower than ``2 r``."""
    return shapely.buffer(shapely.buffer(area, -r, join_style="mitre", mitre_limit=3.0), r,
                          join_style="mitre", mitre_limit=3.0)


def _solid_part(rows: np.ndarray, src: SourceProgram, w: float, piece):
    """The part of the fill ``piece`` the source laid solid (its solid infill ``rows``: the
    area they span; PrusaSlicer's solid and sparse infill share one fill area where a shell
    thickens it along sloping walls)."""
    return _opened(_spanned(rows, src, w, piece), SLIVER * w)


def _bridges(idx: np.ndarray, src: SourceProgram, w: float, room,
             infill: np.ndarray) -> tuple[tuple, np.ndarray]:
    """The source's bridge infill ``idx`` as the planner's bridges: ``((area, angle), ...)``
    and the moves they replace. A piece of ``room`` (the layer's area inside its loops) where
    the source laid bridges and no ``infill`` is bridged whole; elsewhere the area the bridge
    lines span, closed across their spacing and turns. Each piece takes its lines' mean
    direction. The planner lays them as ``Bridge infill`` at the line width ``w`` (contract 2
    gives bridge beads no width of their own: a source's wider bridge beads, kept, would read
    back as gaps)."""
    none = np.zeros(0, int)
    if len(idx) == 0 or room.is_empty:
        return (), none
    rooms = shapely.get_parts(room)
    mid = 0.5 * (src.a[idx] + src.b[idx])
    fill_mid = 0.5 * (src.a[infill] + src.b[infill])
    whole = np.array([shapely.contains_xy(r, mid[:, 0], mid[:, 1]).any() and not (
        len(infill) and shapely.contains_xy(r, fill_mid[:, 0], fill_mid[:, 1]).any()) for r in rooms], bool)
    area = _spanned(idx, src, w, room)
    if whole.any():
        area = _on_grid(shapely.union, area, shapely.union_all(rooms[whole]))
    area = _opened(area, SLIVER * w)
    pieces = list(_as_multi(_on_grid(shapely.intersection, area, room)).geoms)
    owner = _owners(pieces, mid, w / 2.0)
    out = tuple((piece, _line_angle(src.b[idx[owner == j]] - src.a[idx[owner == j]]))
                for j, piece in enumerate(pieces) if (owner == j).any())
    return (out, idx[owner >= 0]) if out else ((), none)


def _bridges_nothing(idx: np.ndarray, src: SourceProgram, k: int, w: float, reach: float,
                     section) -> bool:
    """Whether the source's bridge moves ``idx`` of layer ``k`` bridge nothing by mnslice's own
    rule (:func:`mnslice.slicer.overhang.bridges`: air pieces anchored on two or more sides)
    over the layer below, its beads closed across ``reach`` (its sparse infill's spacing).
    PrusaSlicer bridges every skin over sparse infill ("internal bridges") and every bottom
    surface over an overhang held on one side (a torus' first layers); the planner lays solid
    infill there (with overhang perimeters over the air), as on its own layers. A bridge
    across a void between walls, or over nothing at all, stays one."""
    from mnslice.slicer.overhang import bridges, unheld

    below = np.flatnonzero(src.layer == k - 1) if k > 0 else np.zeros(0, int)
    if len(idx) == 0 or len(below) == 0 or section.is_empty:
        return False
    r = max(reach, 2.0 * w) / 2.0
    held = shapely.buffer(shapely.buffer(_beads(below, src, w), r, join_style="mitre",
                                         mitre_limit=3.0), -r, join_style="mitre", mitre_limit=3.0)
    air = unheld(_spanned(idx, src, w, section), held, w / 2.0)
    return not bridges(air, section, held, w)


def recover_layer(src: SourceProgram, k: int, w: float, max_depth: int,
                  w_ext: tuple[float, float] | None = None, overlap: float = 0.0,
                  sparse_reach: float = 0.0) -> RecoveredLayer:
    """Layer ``k`` of ``src`` for the planner at line width ``w``; its fill and bridge areas
    reach ``overlap`` mm under the beads around them, as the source's infill did
    (:func:`fill_overlap`); bridges that bridge nothing over the layer below (its sparse
    infill's spacing ``sparse_reach`` closed) are solid infill (:func:`_bridges_nothing`)."""
    index, z, h = src.layers[k]
    rows = np.flatnonzero(src.layer == k)
    per = rows[np.isin(src.feature[rows], _LOOP_ROLES)]
    chains = _chains(per, src)
    closed = [(c, _ring(c, src, w)) for c in chains]
    closed = [(c, r) for c, r in closed if r is not None]
    nonper = rows[~np.isin(src.feature[rows], _LOOP_ROLES)]
    ext = _is_external([c for c, _ in closed], [r for _, r in closed], src, w_ext, w,
                       0.5 * (src.a[nonper] + src.b[nonper]))
    loops, outer, holes, used = _loops([r for _, r in closed], ext, w, max_depth)
    gap = outline_gap(src.flavor, h)
    loops = [_shifted(lp, gap) for lp in loops] if gap > 0 else loops
    in_loops = np.concatenate([c for (c, _), u in zip(closed, used) if u] or [np.zeros(0, int)])
    empty = shapely.MultiPolygon()
    section = empty
    if outer:
        shell = _on_grid(shapely.union_all, outer)
        if holes:
            shell = _on_grid(shapely.difference, shell, _on_grid(shapely.union_all, holes))
        section = _as_multi(shapely.buffer(shell, w / 2.0 + gap, join_style="mitre", mitre_limit=3.0))
    overlap = max(overlap - gap, 0.0)   # the source's infill reaches as far as it did
    infill = rows[np.isin(src.feature[rows], _INFILL)]
    bridge = rows[src.feature[rows] == int(Feature.BRIDGE_INFILL)]
    others = np.setdiff1d(rows, np.concatenate([in_loops, infill, bridge]))
    solid = top = sparse = empty
    replanned = np.zeros(0, int)
    bridges: tuple = ()
    if _bridges_nothing(bridge, src, k, w, sparse_reach, section):   # solid infill
        infill, bridge = np.sort(np.concatenate([infill, bridge])), bridge[:0]
    if not section.is_empty and (len(infill) or len(bridge)):
        taken = _on_grid(shapely.union, _loop_beads(loops, w), _beads(others, src, w))
        room = _on_grid(shapely.difference, section, taken)
        bridges, replanned = _bridges(bridge, src, w, _grown(room, overlap, section), infill)
        if bridges:
            taken = _on_grid(shapely.union, taken, shapely.union_all([a for a, _ in bridges]))
    if not section.is_empty and len(infill):
        fill = _on_grid(shapely.difference, section, taken)
        fill = _opened(fill, SLIVER * w)
        fill = _as_multi(_grown(fill, overlap, section))
        mid = 0.5 * (src.a[infill] + src.b[infill])
        pieces = list(fill.geoms)
        owner = _owners(pieces, mid, w / 2.0)
        length = np.hypot(*(src.b[infill] - src.a[infill]).T)
        s_parts, t_parts, p_parts = [], [], []
        for j, piece in enumerate(pieces):
            mine = owner == j
            if not mine.any():
                continue
            cover = float(length[mine].sum()) * w / max(piece.area, 1e-12)
            feats = src.feature[infill[mine]]
            feats = np.where(feats == int(Feature.BRIDGE_INFILL), int(Feature.SOLID_INFILL), feats)
            if src.flavor == "slic3r":   # one role for every infill: solid where it covers
                (s_parts if cover > SOLID_COVER else p_parts).append(piece)
                continue
            solid_rows = infill[mine][np.isin(feats, _INFILL[1:])]
            solid_part = (piece if len(solid_rows) == mine.sum() else
                          _solid_part(solid_rows, src, w, piece) if len(solid_rows) else empty)
            if solid_part.is_empty:
                p_parts.append(piece)
                continue
            s_parts.append(solid_part)
            rest = _opened(_on_grid(shapely.difference, piece, solid_part), SLIVER * w)
            if not rest.is_empty:
                p_parts.append(rest)
            top_rows = infill[mine][feats == int(Feature.TOP_SOLID_INFILL)]
            if len(top_rows) == len(solid_rows):
                t_parts.append(solid_part)
            elif len(top_rows):
                t_parts.append(_solid_part(top_rows, src, w, solid_part))
        solid, top, sparse = (_as_multi(_on_grid(shapely.union_all, p)) if p else empty
                              for p in (s_parts, t_parts, p_parts))
        placed = owner >= 0
        if bridges:   # infill the bridges' areas took over is re-planned with them
            placed |= _owners([shapely.union_all([a for a, _ in bridges])], mid, w / 2.0) == 0
        replanned = np.concatenate([replanned, infill[placed]])
    kept = np.setdiff1d(rows, np.concatenate([in_loops, replanned]))
    layer = Layer(index=int(index), z=float(z), height=float(h), region=section)
    air = _air(in_loops[src.feature[in_loops] == _OVERHANG], src, w)
    regions = LayerRegions(layer=layer, loops=tuple(loops), solid=solid, top=top, sparse=sparse,
                           bridges=bridges, air=air)
    return RecoveredLayer(regions, kept, replanned)

"""Layers -> what to print: perimeter loops, solid / top / sparse fill areas, skirt.

All geometry is shapely 2, vectorised over the islands of a layer (one ``buffer`` call per
perimeter depth on the whole island array); offsets use mitre joins so corners stay sharp.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import shapely

from mnslice.config import PrintConfig

from .layers import as_multipolygon
from .model import Layer, LayerRegions, Loop
from .walls import WallGaps, gap_area, gap_beads, next_loop_polygons

MITRE_LIMIT = 3.0      # as PrusaSlicer: corners sharper than ~39 deg get bevelled (GEOS is ~1.5x faster than at 5)
SIMPLIFY_TOL = 0.01    # mm: loop vertices closer than this to a straight line are dropped
PRE_SIMPLIFY = 0.002  # mm: region simplification before offsetting (sections of dense meshes)
MIN_RING_AREA = 1e-4   # mm^2: rings smaller than this are dropped
NOISE = 1e-3           # mm: opening radius that removes numerical slivers from solid areas


def _inset(geoms, d: float):
    """Inward offset by ``d`` (>= 0) with mitre joins; vectorised over an array of geometries."""
    if d <= 0:
        return geoms
    return shapely.buffer(geoms, -d, join_style="mitre", mitre_limit=MITRE_LIMIT)


def opening_of(geom, r: float):
    return shapely.buffer(shapely.buffer(geom, -r, join_style="mitre", mitre_limit=MITRE_LIMIT),
                          r, join_style="mitre", mitre_limit=MITRE_LIMIT)


def clean_polygons(geom) -> shapely.MultiPolygon:
    """Polygon parts only, CCW shells / CW holes."""
    mp = as_multipolygon(geom)
    if mp.is_empty:
        return mp
    return as_multipolygon(shapely.orient_polygons(mp))


def _simplified(region: shapely.MultiPolygon) -> shapely.MultiPolygon:
    """The region without near-collinear vertices (``PRE_SIMPLIFY``): cheaper offsets."""
    if region.is_empty:
        return region
    out = clean_polygons(shapely.simplify(region, PRE_SIMPLIFY))
    return out if not out.is_empty else region


def perimeter_loops(region: shapely.MultiPolygon, cfg: PrintConfig) -> tuple[Loop, ...]:
    """``cfg.perimeters`` loops per island: depth d at (d + 1/2) w inside the boundary.

    Each ring of each offset polygon is its own :class:`Loop` (loops that split give several,
    loops that vanish give none). Outer rings CCW, hole rings CW. Ordered by island, depth,
    then outer before holes, then by the ring's first-vertex position (lowest y, x).
    """
    return _perimeters(region, cfg)[0]


def _perimeters(region: shapely.MultiPolygon, cfg: PrintConfig
                ) -> tuple[tuple[Loop, ...], shapely.MultiPolygon, WallGaps]:
    """The perimeter loops, the fill area inside them and the gaps they leave.

    The region is offset as a whole (outer boundary and holes together, each loop polygon
    from the previous one, :mod:`.walls`): loops that do not fit end, and what they leave
    becomes thin walls (depth 0) and gap fill (between the loops, and the fill area's parts
    narrower than two beads)."""
    if region.is_empty or cfg.perimeters == 0:
        return (), region, WallGaps()
    w = cfg.line_width
    islands = np.asarray(region.geoms)
    loops: list[tuple] = []
    fill = shapely.MultiPolygon()
    thin = gap = shapely.MultiPolygon()
    prev = islands
    for d in range(cfg.perimeters + 1):
        off = next_loop_polygons(prev, w / 2.0 if d == 0 else w, w, MITRE_LIMIT)
        off = shapely.orient_polygons(shapely.simplify(off, SIMPLIFY_TOL))
        outer = prev if d == 0 else _inset(prev, w / 2.0)
        between, covered = gap_area(outer, off, w, w / 4.0, MITRE_LIMIT)
        if d == 0:
            thin = between
        else:
            gap = shapely.union(gap, between)
        if d == cfg.perimeters:
            fill = clean_polygons(shapely.intersection(shapely.union_all(outer), covered))
            break
        if shapely.is_empty(off).all():
            break
        _append_rings(off, d, loops)
        prev = off
    loops.sort(key=lambda t: t[:5])
    return tuple(t[5] for t in loops), fill, WallGaps(gap_beads(thin, w), gap_beads(gap, w))


class _PerimeterCache:
    """:func:`_perimeters` of the last few distinct regions (a prismatic part's layers repeat
    the same section: its walls are offset and medialised once). Keyed by the region's exact
    WKB and the two settings they depend on, so a hit is what the computation gives."""

    SIZE = 16

    def __init__(self):
        self.entries: dict[tuple, tuple] = {}

    def get(self, region: shapely.MultiPolygon, cfg: PrintConfig):
        key = (shapely.to_wkb(region), cfg.line_width, cfg.perimeters)
        hit = self.entries.pop(key, None)
        if hit is None:
            hit = _perimeters(region, cfg)
            if len(self.entries) >= self.SIZE:
                self.entries.pop(next(iter(self.entries)))
        self.entries[key] = hit   # most recently used last
        return hit


_PERIMETER_CACHE = _PerimeterCache()   # one per process (the pipeline's chunks run in forks)


def _append_rings(off: np.ndarray, d: int, loops: list[tuple]) -> None:
    """Each ring of the depth-``d`` loop polygons ``off`` (one array entry per island) as a
    sortable ``(island, depth, is_hole, y, x, Loop)`` row of ``loops``."""
    polys, isl = shapely.get_parts(off, return_index=True)
    if len(polys) == 0:
        return
    polys = np.asarray(polys)
    keep = shapely.get_type_id(polys) == 3  # Polygon
    polys, isl = polys[keep], isl[keep]
    rings, poly_idx = shapely.get_rings(polys, return_index=True)
    if len(rings) == 0:
        return
    n_int = shapely.get_num_interior_rings(polys)
    # position of a ring within its polygon: 0 = exterior
    starts = np.r_[0, np.cumsum(n_int + 1)[:-1]]
    pos = np.arange(len(rings)) - starts[poly_idx]
    ring_area = shapely.area(shapely.polygons(rings))
    coords, ring_of = shapely.get_coordinates(rings, return_index=True)
    split = np.flatnonzero(np.diff(ring_of)) + 1
    for k, pts in enumerate(np.split(coords, split)):
        if ring_area[k] < MIN_RING_AREA:
            continue
        pts = pts[:-1]  # drop the closing repeat
        if len(pts) < 3:
            continue
        is_hole = bool(pos[k] > 0)
        j = int(np.lexsort((pts[:, 0], pts[:, 1]))[0])
        pts = np.concatenate([pts[j:], pts[:j]])   # from its lowest vertex: seam ties resolve alike
        loops.append((int(isl[poly_idx[k]]), d, int(is_hole),
                      round(float(pts[0, 1]), 6), round(float(pts[0, 0]), 6),
                      Loop(points=np.ascontiguousarray(pts), depth=d, is_hole=is_hole,
                           island=int(isl[poly_idx[k]]))))


class _Coverage:
    """Intersections of windows of consecutive regions, cached (bottom and top windows repeat).

    ``get(lo, hi)`` is the intersection of ``regions[lo:hi]`` or ``None`` when it is empty or
    reaches outside ``0..n-1`` (those layers count as empty). Identical consecutive regions
    (prismatic parts) are detected with ``equals_exact`` and not intersected again.
    """

    def __init__(self, regions: list[shapely.MultiPolygon]):
        self.regions = regions
        self.cache: dict[tuple[int, int], object] = {}

    def get(self, lo: int, hi: int):
        if lo < 0 or hi > len(self.regions) or hi <= lo:
            return None
        key = (lo, hi)
        if key not in self.cache:
            acc = self.regions[lo]
            prev = acc
            for r in self.regions[lo + 1:hi]:
                if acc.is_empty or r.is_empty:
                    acc = shapely.MultiPolygon()
                    break
                if not shapely.equals_exact(r, prev, tolerance=0.0):
                    acc = shapely.intersection(acc, r)
                prev = r
            self.cache[key] = None if acc.is_empty else acc
        return self.cache[key]


def _skin(fill, cov, fill_region, window_regions):
    """``fill`` minus the coverage ``cov`` (``None`` = nothing covers it)."""
    if cov is None:
        return fill
    if all(shapely.equals_exact(r, fill_region, tolerance=0.0) for r in window_regions):
        return shapely.MultiPolygon()  # the same section all the way: fully covered
    return shapely.difference(fill, cov)


def drop_tiny(geom, min_area: float) -> shapely.MultiPolygon:
    mp = clean_polygons(geom)
    if mp.is_empty:
        return mp
    parts = np.asarray(mp.geoms)
    parts = parts[shapely.area(parts) >= min_area]
    return shapely.MultiPolygon(list(parts)) if len(parts) else shapely.MultiPolygon()


def skirt_loops(region: shapely.MultiPolygon, cfg: PrintConfig) -> tuple[np.ndarray, ...]:
    """Closed skirt centrelines ``(m, 2)`` (no closing repeat, CCW) around the region's hull."""
    if region.is_empty or cfg.skirt_loops == 0:
        return ()
    w = cfg.line_width
    hull = shapely.convex_hull(region)
    out = []
    for j in range(cfg.skirt_loops):
        g = shapely.buffer(hull, cfg.skirt_distance + w / 2.0 + j * w, quad_segs=8)
        g = shapely.orient_polygons(shapely.simplify(g, SIMPLIFY_TOL))
        out.append(np.asarray(g.exterior.coords)[:-1])
    return tuple(out)


def brim_loops(region: shapely.MultiPolygon, cfg: PrintConfig) -> tuple[np.ndarray, ...]:
    """Closed brim centrelines ``(m, 2)`` (no closing repeat) around the region's outline (its
    islands' outer boundaries, holes filled): ``ceil(brim_width / w)`` loops, the first
    touching the part (``w / 2`` out), ordered outermost first. Outer rings CCW."""
    if region.is_empty or cfg.brim_width <= 0:
        return ()
    w = cfg.line_width
    islands = np.asarray(region.geoms)
    outline = shapely.union_all(shapely.polygons(shapely.get_exterior_ring(islands)))
    out = []
    for j in range(int(math.ceil(cfg.brim_width / w - 1e-9))):
        g = clean_polygons(shapely.simplify(shapely.buffer(outline, w / 2.0 + j * w, join_style="mitre",
                                                   mitre_limit=MITRE_LIMIT), SIMPLIFY_TOL))
        for poly in g.geoms:
            out += [np.asarray(r.coords)[:-1] for r in (poly.exterior, *poly.interiors)]
    return tuple(out[::-1])


def make_regions(layers: list[Layer], cfg: PrintConfig, lo: int = 0,
                 hi: int | None = None) -> list[LayerRegions]:
    """Perimeters, solid/top/sparse fill areas and (layer 0) the skirt for ``layers[lo:hi]``
    (every layer by default; the layers around the range are read for the skins).

    A layer's fill area is solid where it is not covered by the regions of every one of
    the ``bottom_solid_layers`` layers below (bottom skin; layers below 0 are empty) or of
    every one of the ``top_solid_layers`` layers above (top skin; ``top``). Solid pieces
    smaller than w^2 go to sparse. With ``infill_density >= 0.999`` everything is solid.
    ``fill = solid | sparse`` always (disjoint).
    """
    w = cfg.line_width
    regions = [layer.region for layer in layers]
    kb, kt = cfg.bottom_solid_layers, cfg.top_solid_layers
    min_area = w * w
    coverage = _Coverage(regions)
    out: list[LayerRegions] = []
    hi = len(layers) if hi is None else hi
    for i in range(lo, hi):
        layer = layers[i]
        region = layer.region
        work = _simplified(region)
        loops, fill, gaps = _PERIMETER_CACHE.get(work, cfg)
        empty = shapely.MultiPolygon()
        if fill.is_empty:
            solid = top = sparse = empty
        elif cfg.infill_density >= 0.999:
            solid, sparse = fill, empty
            top = fill
            if kt > 0:
                cov = coverage.get(i + 1, i + 1 + kt)
                top = _skin(fill, cov, region, regions[i + 1:i + 1 + kt])
                top = drop_tiny(opening_of(top, NOISE), min_area)
                top = clean_polygons(shapely.intersection(top, fill)) if not top.is_empty else top
        else:
            top = empty
            bottom = empty
            if kt > 0:
                cov = coverage.get(i + 1, i + 1 + kt)
                top = _skin(fill, cov, region, regions[i + 1:i + 1 + kt])
            if kb > 0:
                cov = coverage.get(i - kb, i)
                bottom = _skin(fill, cov, region, regions[max(i - kb, 0):i])
            solid = shapely.union(top, bottom) if not top.is_empty else bottom
            solid = drop_tiny(opening_of(solid, NOISE), min_area) if not solid.is_empty else solid
            if solid.is_empty:
                solid = top = empty
                sparse = fill
            else:
                solid = clean_polygons(shapely.intersection(solid, fill))
                if not top.is_empty:
                    top = drop_tiny(opening_of(shapely.intersection(top, solid), NOISE), 1e-6)
                sparse = drop_tiny(opening_of(shapely.difference(fill, solid), NOISE), 1e-6)
                if sparse.is_empty:  # solid == fill up to rounding: use fill exactly
                    top = fill if abs(top.area - solid.area) < 1e-6 else top
                    solid = fill
        brim = brim_loops(region, cfg) if i == 0 else ()
        skirt = () if i else skirt_loops(shapely.buffer(region, cfg.brim_width) if brim else region, cfg)
        reg = LayerRegions(layer=layer, loops=loops, solid=clean_polygons(solid), top=clean_polygons(top),
                           sparse=clean_polygons(sparse), skirt=skirt, brim=brim, thin_walls=gaps.thin,
                           gap_fill=gaps.gap)
        reg = with_air(reg, layers[i - 1] if i > 0 else None, cfg)
        # the planner reads the section the loops were made from (``Loop.island`` indexes its
        # polygons): equal for every layer of a prism, whatever vertices the mesh put on its walls
        out.append(replace(reg, layer=replace(layer, region=work)))
    return out


def with_air(reg: LayerRegions, below: Layer | None, cfg: PrintConfig) -> LayerRegions:
    """Air, bridges and support of a layer (:func:`.overhang.with_air`)."""
    from .overhang import with_air as over_air

    return over_air(reg, below, cfg)


def thin_feature_warning(layers: list[Layer], cfg: PrintConfig, name: str) -> str | None:
    """One line naming the heights where whole islands are narrower than a quarter of a line
    width (the narrowest thin wall, :mod:`.walls`: they print nothing), else None.

    An island's inradius is at least area / boundary length, so only islands with
    ``2 area / length < w / 4`` are offset to check.
    """
    w = cfg.line_width
    thinnest = w / 4.0
    thin_z = []
    for layer in layers:
        islands = np.asarray(layer.region.geoms)
        if len(islands) == 0:
            continue
        narrow = islands[2.0 * shapely.area(islands) < thinnest * shapely.length(islands)]
        if len(narrow) and shapely.is_empty(_inset(narrow, thinnest / 2.0)).any():
            thin_z.append(layer.z)
    if not thin_z:
        return None
    return (f"{name}: features thinner than {thinnest:g} mm (a quarter of the {w:g} mm line "
            f"width) print nothing at z = {_ranges(thin_z, cfg.layer_height)} mm ({len(thin_z)} layers)")


def _ranges(zs: list[float], step: float) -> str:
    """``[0.2, 0.4, 0.6, 1.4]`` with step 0.2 -> ``"0.2-0.6, 1.4"``."""
    runs: list[list[float]] = []
    for z in zs:
        if runs and z - runs[-1][-1] <= step * 1.5:
            runs[-1].append(z)
        else:
            runs.append([z])
    return ", ".join(f"{r[0]:g}" if len(r) == 1 else f"{r[0]:g}-{r[-1]:g}" for r in runs)

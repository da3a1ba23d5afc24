"""Slice a placed part into layers: ``slice_part`` and the reusable ``section_polygons``.

Sections come from manifold3d (``Manifold.slice``: closed contours, overlapping bodies
united by the positive fill rule); a mesh manifold3d refuses falls back to trimesh's
vectorised ``mesh_multiplane`` on faces pre-binned by Z. Contours become shapely polygons
by even-odd containment depth, so holes nest correctly.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import shapely

from mnslice.config import PrintConfig
from mnslice.errors import MeshError

from .mesh import closed_manifold
from .model import Layer, Part

EMPTY = shapely.MultiPolygon()


def as_multipolygon(geom) -> shapely.MultiPolygon:
    """Any (multi)polygonal/collection geometry -> MultiPolygon of its polygon parts."""
    if geom is None or geom.is_empty:
        return shapely.MultiPolygon()
    if isinstance(geom, shapely.MultiPolygon):
        return geom
    if isinstance(geom, shapely.Polygon):
        return shapely.MultiPolygon([geom])
    parts = shapely.get_parts(geom)
    polys = [g for g in parts if isinstance(g, shapely.Polygon) and not g.is_empty]
    polys += [q for g in parts if isinstance(g, shapely.MultiPolygon) for q in g.geoms]
    return shapely.MultiPolygon(polys) if polys else shapely.MultiPolygon()


def _sort_islands(mp: shapely.MultiPolygon) -> shapely.MultiPolygon:
    """Deterministic island order: by min y, then min x of the bounding box."""
    if mp.is_empty or len(mp.geoms) < 2:
        return mp
    geoms = np.asarray(mp.geoms)
    b = shapely.bounds(geoms)
    order = np.lexsort((b[:, 0].round(6), b[:, 1].round(6)))
    return shapely.MultiPolygon(list(geoms[order]))


def rings_to_multipolygon(rings: list[np.ndarray], min_area: float = 1e-9) -> shapely.MultiPolygon:
    """Closed contours ``(n, 2)`` (any orientation) -> MultiPolygon by even-odd nesting.

    A ring's depth is the number of other rings containing it: even depth = an outer
    boundary, odd = a hole of its innermost container.
    """
    rings = [r for r in rings if len(r) >= 3]
    if not rings:
        return shapely.MultiPolygon()
    coords = np.concatenate([np.asarray(r, dtype=float)[:, :2] for r in rings])
    idx = np.repeat(np.arange(len(rings)), [len(r) for r in rings])
    polys = shapely.polygons(shapely.linearrings(coords, indices=idx))
    areas = shapely.area(polys)
    keep = areas > min_area
    polys, areas = polys[keep], areas[keep]
    if len(polys) == 0:
        return shapely.MultiPolygon()
    polys = shapely.make_valid(polys) if not shapely.is_valid(polys).all() else polys
    if len(polys) == 1:
        return as_multipolygon(shapely.orient_polygons(polys[0]))
    # containment: a ring's representative point inside another (larger) ring
    pts = shapely.point_on_surface(polys)
    tree = shapely.STRtree(polys)
    pi, ci = tree.query(pts, predicate="within")
    ok = (pi != ci) & (areas[ci] > areas[pi])
    pi, ci = pi[ok], ci[ok]
    depth = np.bincount(pi, minlength=len(polys))
    # innermost container: the containing ring with the smallest area
    parent = np.full(len(polys), -1)
    if len(pi):
        order = np.lexsort((-areas[ci], pi))  # per child, containers by decreasing area
        last = np.r_[pi[order][1:] != pi[order][:-1], True]
        parent[pi[order][last]] = ci[order][last]
    outers = np.flatnonzero(depth % 2 == 0)
    holes = np.flatnonzero(depth % 2 == 1)
    result = []
    hole_parent = parent[holes]
    for o in outers:
        hs = polys[holes[hole_parent == o]]
        if len(hs):
            result.append(shapely.difference(polys[o], shapely.union_all(hs)))
        else:
            result.append(polys[o])
    mp = as_multipolygon(shapely.union_all(result) if len(result) > 1 else result[0])
    return _sort_islands(as_multipolygon(shapely.orient_polygons(mp)))


def _sections_trimesh(vertices: np.ndarray, faces: np.ndarray, heights: np.ndarray) -> list[shapely.MultiPolygon]:
    """Fallback: ``mesh_multiplane`` on the faces spanning each height, segments -> rings."""
    import trimesh

    out = []
    tri_z = vertices[faces][:, :, 2]
    zlo, zhi = tri_z.min(axis=1), tri_z.max(axis=1)
    origin = np.zeros(3)
    normal = np.array([0.0, 0.0, 1.0])
    for h in heights:
        idx = np.flatnonzero((zlo <= h) & (zhi >= h))
        if len(idx) == 0:
            out.append(shapely.MultiPolygon())
            continue
        sub = trimesh.Trimesh(vertices, faces[idx], process=False)
        lines, _, _ = trimesh.intersections.mesh_multiplane(sub, origin, normal, [float(h)])
        segs = np.asarray(lines[0]).reshape(-1, 2, 2)
        if len(segs) == 0:
            out.append(shapely.MultiPolygon())
            continue
        # node by snapping, then polygonize the segment network
        segs = np.round(segs, 6)
        ls = shapely.linestrings(segs)
        merged = shapely.line_merge(shapely.union_all(ls))
        cells = shapely.get_parts(shapely.polygonize(shapely.get_parts(merged)))
        rings = [np.asarray(f.exterior.coords)[:-1] for f in cells]
        out.append(rings_to_multipolygon(rings))
    return out


def section_polygons(mesh, heights: np.ndarray) -> list[shapely.MultiPolygon]:
    """Horizontal sections of a closed mesh at each Z in ``heights`` ``(m,)``.

    ``mesh``: anything with ``vertices (n, 3)`` and ``faces (k, 3)`` (a Part, a trimesh).
    Returns one MultiPolygon per height (possibly empty), islands CCW, holes CW, islands
    ordered by bounding box (min y, min x).
    """
    heights = np.asarray(heights, dtype=float).reshape(-1)
    vertices = np.asarray(mesh.vertices, dtype=float)
    m = getattr(mesh, "solid", None)  # a Part carries the Manifold its loading built
    if m is None:
        m = closed_manifold(vertices, mesh.faces)
    if m is None:
        return _sections_trimesh(vertices, np.asarray(mesh.faces), heights)
    zmin, zmax = vertices[:, 2].min(), vertices[:, 2].max()
    out = []
    for h in heights:
        if h < zmin or h > zmax:
            out.append(shapely.MultiPolygon())
            continue
        contours = m.slice(float(h)).to_polygons()
        out.append(rings_to_multipolygon([np.asarray(c) for c in contours]))
    return out


def layer_heights(height: float, cfg: PrintConfig) -> tuple[np.ndarray, np.ndarray]:
    """Layer tops ``z`` and thicknesses for a part ``height`` mm tall: ``(n,), (n,)``.

    Layer 0 is ``first_layer_height`` thick, the others ``layer_height``; a layer exists
    while its mid-plane lies below the part top.
    """
    first, lh = cfg.first_layer_height, cfg.layer_height
    if first / 2.0 >= height:
        return np.zeros(0), np.zeros(0)
    n = 1 + max(0, math.ceil((height - first - lh / 2.0) / lh - 1e-9))
    z = np.round(first + lh * np.arange(n), 9)
    h = np.full(n, lh)
    h[0] = first
    return z, h


MAX_LAYERS = 20_000  # more is a mistake (a 0.01 mm layer height), not a print: refused before slicing


def slice_part(part: Part, cfg: PrintConfig) -> list[Layer]:
    """Slice ``part`` into layers; layer ``i``'s region is the section at ``z - height / 2``.

    Empty layers are dropped only at the bottom and top; indices run 0..n-1. A part with no
    printable layer or more than :data:`MAX_LAYERS` layers is a one-line :class:`MeshError`.
    """
    name = Path(part.source).name
    height = float(part.vertices[:, 2].max())
    z, h = layer_heights(height, cfg)
    if len(z) > MAX_LAYERS:
        raise MeshError(f"{name}: {len(z)} layers of {cfg.layer_height:g} mm; at most {MAX_LAYERS} "
                        "are sliced (use a larger --layer-height)")
    regions = section_polygons(part, z - h / 2.0)
    nonempty = [i for i, r in enumerate(regions) if not r.is_empty]
    if not nonempty:
        ext = part.bounds[1] - part.bounds[0]
        raise MeshError(f"{name}: no printable layer: the part is {ext[0]:.3g} x {ext[1]:.3g} x "
                        f"{ext[2]:.3g} mm and the first layer is {cfg.first_layer_height:g} mm thick")
    lo, hi = nonempty[0], nonempty[-1]
    layers = [Layer(index=i - lo, z=float(z[i]), height=float(h[i]), region=regions[i])
              for i in range(lo, hi + 1)]
    from .support import with_supports  # the support areas (support != none)

    return with_supports(layers, cfg)

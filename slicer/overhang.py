"""What hangs over air: a layer's unheld area, and the parts of it that bridge.

- **Unheld** (``unheld``): the part of a layer's region farther than ``margin`` beyond the
  layer below's outline. With ``margin = w / 2`` (half a bead) it is the *air* the planner
  types overhang perimeters and bridges over; with ``margin = h / tan(support_angle)`` it is
  what needs support (:mod:`.support`; PrusaSlicer's overhang threshold).
- **Bridges** (``bridges``): an unheld piece whose boundary touches the layer below on two
  or more separate stretches (anchored on two or more sides) is laid by straight lines across
  it, in the direction whose lines have both ends on the layer below over most of their air
  length (PrusaSlicer's bridge detector, in spirit). A piece held on one side only (a cap's
  rim around its post, a ramp's lip, the crescents of an arch) is not a bridge.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from mnslice.frames import rotate

from .regions import NOISE, clean_polygons, drop_tiny, opening_of

BRIDGE_ANGLES = np.arange(0.0, 180.0, 15.0)   # directions tried (degrees)
BRIDGE_MIN_SCORE = 0.5    # share of the air length whose line has both ends anchored
ANCHOR_WIDTHS = 2.0       # a bridge reaches this many line widths into its anchors
EMPTY = shapely.MultiPolygon()


def unheld(region, below, margin: float, min_area: float = 0.0) -> shapely.MultiPolygon:
    """``region`` minus ``below`` grown by ``margin`` (mitre), without slivers (an opening by
    ``NOISE``) and without pieces smaller than ``min_area``."""
    if region.is_empty:
        return EMPTY
    if below is None or below.is_empty:
        out = region
    else:
        grown = shapely.buffer(below, margin, join_style="mitre", mitre_limit=3.0)
        out = shapely.difference(region, grown)
    out = clean_polygons(opening_of(out, NOISE)) if not out.is_empty else EMPTY
    if out.is_empty or min_area <= 0:
        return out
    parts = np.asarray(out.geoms)
    parts = parts[shapely.area(parts) >= min_area]
    return shapely.MultiPolygon(list(parts)) if len(parts) else EMPTY


def anchored_sides(piece, held, w: float) -> int:
    """How many separate stretches (each at least ``w`` long) of ``piece``'s boundary lie in
    ``held`` (the layer below grown by a little more than the unheld margin)."""
    edge = shapely.intersection(piece.boundary, held)
    if edge.is_empty:
        return 0
    merged = shapely.line_merge(shapely.union_all(shapely.get_parts(edge)))
    parts = shapely.get_parts(merged)
    parts = parts[shapely.get_type_id(parts) == 1]  # LineStrings
    return int((shapely.length(parts) >= w).sum())


def _lines_across(area, angle: float, spacing: float) -> np.ndarray:
    """Straight lines ``spacing`` apart at ``angle`` (degrees) over ``area``'s bounds."""
    flat = shapely.affinity.rotate(area, -angle, origin=(0, 0))
    x0, y0, x1, y1 = flat.bounds
    ys = np.arange(y0 + spacing / 2.0, y1, spacing)
    if len(ys) == 0:
        ys = np.array([(y0 + y1) / 2.0])
    a = rotate(np.column_stack([np.full(len(ys), x0 - 1.0), ys]), angle)
    b = rotate(np.column_stack([np.full(len(ys), x1 + 1.0), ys]), angle)
    return shapely.linestrings(np.stack([a, b], axis=1))


def bridge_score(air, reach, held, angle: float, spacing: float) -> float:
    """Share of the air length (lines over ``air``) whose line piece in ``reach`` (the air
    and its anchors) has both ends in ``held``."""
    lines = _lines_across(reach, angle, spacing)
    pieces = shapely.get_parts(shapely.intersection(lines, reach))
    pieces = pieces[shapely.get_type_id(pieces) == 1]
    if len(pieces) == 0:
        return 0.0
    over_air = shapely.length(shapely.intersection(pieces, air))
    total = float(over_air.sum())
    if total <= 0:
        return 0.0
    ends = shapely.get_coordinates(shapely.boundary(pieces)).reshape(-1, 2, 2)
    both = shapely.contains_xy(held, ends[:, 0]) & shapely.contains_xy(held, ends[:, 1])
    return float(over_air[both].sum() / total)


def bridges(air, region, below, w: float, fixed_angle: float | None = None,
            within=None) -> list[tuple[shapely.Polygon, float]]:
    """``(area, angle)`` of each bridge over ``air`` (this layer's unheld area, margin w/2):
    the air pieces anchored on two or more sides, grown ``ANCHOR_WIDTHS * w`` into their
    anchors inside ``within`` (default ``region``), with the direction whose lines anchor
    both ends best (``fixed_angle`` when given). Sorted by the first point of each area."""
    if air.is_empty or below is None or below.is_empty:
        return []
    within = region if within is None else within
    held = shapely.buffer(below, 0.5 * w + 2 * NOISE, join_style="mitre", mitre_limit=3.0)
    shapely.prepare(held)
    out = []
    for piece in shapely.get_parts(air):
        if piece.area < w * w or anchored_sides(piece, held, w) < 2:
            continue
        reach = shapely.intersection(shapely.buffer(piece, ANCHOR_WIDTHS * w, join_style="mitre",
                                                    mitre_limit=3.0), within)
        reach = clean_polygons(reach)
        if reach.is_empty:
            continue
        spacing = max(w, math.sqrt(piece.area) / 20.0)
        if fixed_angle is not None:
            angles = [float(fixed_angle)]
        else:
            angles = BRIDGE_ANGLES.tolist()
        scores = [bridge_score(piece, reach, held, a, spacing) for a in angles]
        best = int(np.argmax(scores))
        if scores[best] >= BRIDGE_MIN_SCORE:
            for poly in shapely.get_parts(reach):
                if poly.area >= w * w:
                    out.append((poly, float(angles[best])))
    out.sort(key=lambda t: (round(t[0].bounds[1], 6), round(t[0].bounds[0], 6)))
    return out


def with_air(reg, below, cfg):
    """``reg`` (:class:`~.model.LayerRegions`) with its air, its bridges (cut out of its
    solid, top and sparse areas) and its layer's support areas; ``below`` the layer under it
    (``None`` on the first layer)."""
    from dataclasses import replace

    layer = reg.layer
    extra = {"support": layer.support, "support_interface": layer.support_interface}
    if below is None or layer.region.is_empty:
        return replace(reg, **extra) if layer.support is not None or layer.support_interface is not None else reg
    w = cfg.line_width
    air = unheld(layer.region, below.region, 0.5 * w)
    if air.is_empty:
        return replace(reg, **extra)
    fill = clean_polygons(shapely.union(reg.solid, reg.sparse))
    found = []
    if not fill.is_empty:
        fill_air = clean_polygons(shapely.intersection(fill, air))
        found = bridges(fill_air, layer.region, below.region, w, cfg.bridge_angle, within=fill)
    if not found:
        return replace(reg, air=air, **extra)
    cut = shapely.union_all([a for a, _ in found])

    def minus(g):
        if g.is_empty:
            return g
        return drop_tiny(opening_of(shapely.difference(g, cut), w / 8.0), 0.1 * w * w)

    return replace(reg, air=air, bridges=tuple(found), solid=minus(reg.solid), top=minus(reg.top),
                   sparse=minus(reg.sparse), **extra)


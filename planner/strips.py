"""Narrow straight islands laid as lines along their length (issue 10: a machined box's walls).

An island that is a straight strip about as narrow as its perimeters (the shared box's 2.4 mm
walls: two loops each way and a 0.6 mm gap fill at the gap fill speed down the middle) can
instead be laid as straight lines along its length that tile it from edge to edge, each as wide
as the strip over their count (``Thin wall``, ``STRIP_WIDTHS`` line widths): pairs or bands of
nozzles then lay several of them in one head move, as they lay solid infill. A pass that lays
one of the two edge lines goes at the external perimeter's speed, the others at the
perimeters'. Each such island is laid one way or the other, whichever the trapezoidal estimate
of its passes says is faster (``planner.plan.LayerPlanner``); ``[print] strip_walls = false``
keeps every island's loops.
"""

from __future__ import annotations

import numpy as np
import shapely
import shapely.affinity

from mnslice.frames import rotate

#: an island is a strip when it fills its minimum rotated rectangle to this share, that
#: rectangle's long side is this many times its short side, and the short side lies between
#: ``STRIP_MIN_W`` line widths and its perimeters' beads with two more (at most a sliver of
#: infill inside the loops)
STRIP_FILL = 0.97
STRIP_ASPECT = 8.0
STRIP_MIN_W = 1.5
#: the lines replace the loops only where they save this share of their estimated time
STRIP_SAVING = 0.02
#: a strip line's width, in line widths (PrusaSlicer's default external perimeter is 1.125
#: nozzle diameters, its perimeters up to about 1.5 are common)
STRIP_WIDTHS = (0.9, 1.35)


def strip_angle(island, w: float, perimeters: int) -> float | None:
    """The direction (degrees, in [0, 180)) of the long axis of ``island`` (a Polygon) when it
    is a narrow straight strip (see the module), else ``None``."""
    if island.is_empty or len(island.interiors):
        return None
    rect = shapely.minimum_rotated_rectangle(island)
    if rect.geom_type != "Polygon" or rect.area <= 0:
        return None
    c = np.asarray(rect.exterior.coords)[:3]
    sides = np.diff(c, axis=0)                       # (2, 2): two adjacent sides
    lengths = np.hypot(*sides.T)
    long_i = int(np.argmax(lengths))
    long_side, short_side = lengths[long_i], lengths[1 - long_i]
    if not (STRIP_MIN_W * w <= short_side <= (2 * perimeters + 2) * w):
        return None
    if long_side < STRIP_ASPECT * short_side or island.area < STRIP_FILL * rect.area:
        return None
    dx, dy = sides[long_i]
    return float(np.degrees(np.arctan2(dy, dx)) % 180.0)


def strip_islands(region, w: float, perimeters: int, air=None) -> dict[int, float]:
    """``{island index: long-axis angle}`` of the islands of ``region`` (a MultiPolygon, in
    the order ``Loop.island`` indexes) that are strips, leaving out any island over air
    (its overhang perimeters and bridges are planned as they are)."""
    out: dict[int, float] = {}
    for i, island in enumerate(region.geoms):
        angle = strip_angle(island, w, perimeters)
        if angle is None:
            continue
        if air is not None and not air.is_empty and island.intersection(air).area > 1e-6:
            continue
        out[i] = angle
    return out


def strip_counts(across: float, w: float) -> list[int]:
    """How many lines may tile a strip ``across`` wide: each from ``STRIP_WIDTHS[0]`` to
    ``STRIP_WIDTHS[1]`` line widths wide (at least 2 lines; the nearest count where none fits).
    An even count lets a pair of nozzles lay every line in pairs."""
    lo, hi = STRIP_WIDTHS
    counts = [k for k in range(max(2, int(np.ceil(across / (hi * w)))),
                               int(np.floor(across / (lo * w))) + 1)]
    return counts or [max(2, int(round(across / w)))]


def edge_passes(passes, island, offsets: np.ndarray, spacing: float) -> np.ndarray:
    """``(p,) bool``: the strip passes that lay one of ``island``'s two edge lines (a track
    within ``spacing`` of its boundary); nozzle k's track is nozzle 1's shifted by
    ``R(-u) o_k`` (``offsets (n, 2)``, machine frame)."""
    boundary = island.exterior
    out = np.zeros(len(passes), bool)
    for i, p in enumerate(passes):
        k = p.spans[:, 0].astype(int)
        mid = 0.5 * (p.spans[:, 1] + p.spans[:, 2])
        at = p.origin + mid[:, None] * p.direction + rotate(offsets[k], -p.u)
        out[i] = bool((shapely.distance(shapely.points(at), boundary) < spacing).any())
    return out


def lines_within(lines, island) -> tuple[list, list]:
    """The thick lines (``ThickLine``) of ``lines`` inside ``island`` (their first point
    covered by it, buffered a little) and the others, each in their order."""
    if not lines:
        return [], []
    grown = island.buffer(1e-3)
    firsts = shapely.points(np.array([ln.points[0] for ln in lines]))
    inside = shapely.covered_by(firsts, grown)
    return ([ln for ln, k in zip(lines, inside) if k], [ln for ln, k in zip(lines, inside) if not k])


def strip_edge_bands(island, angle: float, spacing: float, count: int):
    """``(edges, middle)``: ``island`` (a strip along ``angle`` degrees, tiled by ``count``
    lines ``spacing`` apart) cut across its width into its two edge lines' bands (a
    MultiPolygon, each band ``spacing`` wide) and the band of the ``count - 2`` lines
    between them."""
    turned = shapely.affinity.rotate(island, -angle, origin=(0, 0))
    x0, y0, x1, _ = turned.bounds
    inner = shapely.box(x0 - 1.0, y0 + spacing, x1 + 1.0, y0 + (count - 1) * spacing)
    middle = shapely.affinity.rotate(turned.intersection(inner), angle, origin=(0, 0))
    return island.difference(middle), middle

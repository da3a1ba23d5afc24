"""Perimeters of a region offset as a whole, and the gaps they leave (thin walls, gap fill).

Each loop polygon is the previous one (the region for the external perimeter) inset by the
step (``w / 2``, then ``w``) and *opened* by ``w / 2``: the parts where two sides of a loop
would lie closer than a bead width vanish, so a loop that does not fit ends there (it turns
back where the polygon is exactly one bead wide) instead of running into itself or into the
loop beside it. What the loops leave between their beads is a gap:

- depth 0: the region minus the external perimeters' beads (narrower than two beads):
  ``Thin wall``;
- depth d >= 1: the previous loops' inner bead edge minus the next loops' beads: ``Gap fill``;
- inside the innermost loop: the fill area's parts narrower than two beads (one more, virtual,
  loop would not fit there): ``Gap fill``; the fill area is the rest.

Gaps narrower than ``w / 4`` are left out; each gap gets one bead along its medial axis with
the width it has there (``w / 4`` to ``2 w``, :mod:`.medial`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from .medial import ThickLine, thick_lines

SAFETY = 1e-4   # mm: an opening keeps parts exactly its width wide (numerical slack)


@dataclass(frozen=True)
class WallGaps:
    """What the perimeters leave: ``thin`` beads (depth 0, ``Thin wall``) and ``gap`` beads
    (between and inside the loops, ``Gap fill``)."""

    thin: tuple[ThickLine, ...] = ()
    gap: tuple[ThickLine, ...] = ()


def _buffer(geoms, d: float, mitre_limit: float):
    return shapely.buffer(geoms, d, join_style="mitre", mitre_limit=mitre_limit)


def next_loop_polygons(prev, step: float, w: float, mitre_limit: float):
    """Loop centreline polygons ``step`` inside ``prev`` (array, one per island) where a loop
    fits: inset by ``step + w / 2``, then outset by ``w / 2`` (parts narrower than ``w`` go)."""
    inner = _buffer(prev, -(step + w / 2.0 - SAFETY), mitre_limit)
    return _buffer(inner, w / 2.0 - SAFETY, mitre_limit)


def gap_area(outer, loops, w: float, w_min: float, mitre_limit: float):
    """``outer`` (the area up to the previous beads' inner edge) minus the beads of ``loops``
    (their centreline polygons), without the parts narrower than ``w_min``; and the beads'
    area (``covered``, the union of the loops' beads: the fill area's bound at the last depth).

    Where the beads cover all of ``outer`` but less than ``w_min^2`` nothing is subtracted: the
    difference of two outlines that nearly coincide is the costly step here."""
    outer = shapely.union_all(outer)
    covered = shapely.union_all(_buffer(loops, w / 2.0, mitre_limit))
    if outer.is_empty:
        return outer, covered
    if outer.area - covered.area < w_min * w_min:   # no gap worth a bead: skip the costly difference
        return shapely.MultiPolygon(), covered
    rest = shapely.difference(outer, covered) if not covered.is_empty else outer
    if rest.is_empty:
        return rest, covered
    r = w_min / 2.0
    return _buffer(_buffer(rest, -r, mitre_limit), r, mitre_limit), covered


def gap_beads(area, w: float) -> tuple[ThickLine, ...]:
    """One bead along the middle of each gap, ``w / 4`` to ``2 w`` wide."""
    if area is None or area.is_empty:
        return ()
    return tuple(thick_lines(area, w / 4.0, 2.0 * w))

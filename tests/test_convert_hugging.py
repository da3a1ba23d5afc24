"""``plan._hugging`` on the fragmented fill areas a conversion hands the planner (thin solid
bands along a sloping wall): each raster piece's length inside the area's deep part, from the
deep part's own scanline pieces, is the polygon intersection's (what it was computed as)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from mnslice.frames import rotate
from mnslice.planner.infill import flatten_segments, line_segments
from mnslice.planner.plan import HUG_DEPTH, _hugging, _length_within


def _bands() -> shapely.MultiPolygon:
    """Thin annular bands with notches: many short raster pieces, some along the edges."""
    ring = shapely.Point(0, 0).buffer(20.0, 64).difference(shapely.Point(0, 0).buffer(18.2, 64))
    inner = shapely.Point(0, 0).buffer(9.0, 64).difference(shapely.Point(0, 0).buffer(7.9, 64))
    cuts = shapely.union_all([shapely.box(-30, y, 30, y + 0.7) for y in (-12.0, 3.0, 15.5)])
    return shapely.MultiPolygon(list(shapely.get_parts(shapely.union(ring, inner).difference(cuts))))


@pytest.mark.parametrize("angle", [0.0, 45.0, 90.0, 17.0])
def test_length_within_is_the_intersection_length(angle):
    area, w, spacing = _bands(), 0.45, 0.45
    y0 = 0.123
    line, ends = flatten_segments(line_segments(area, angle, spacing, y0, w))
    deep = shapely.buffer(area, -HUG_DEPTH * w, join_style="mitre")
    y = y0 + line * spacing
    pieces = shapely.linestrings(np.stack([rotate(np.column_stack([ends[:, 0], y]), angle),
                                           rotate(np.column_stack([ends[:, 1], y]), angle)], axis=1))
    want = shapely.length(shapely.intersection(pieces, deep))
    got = _length_within(deep, angle, line, ends, spacing, y0)
    assert len(line) > 200
    assert np.allclose(got, want, atol=1e-9), np.abs(got - want).max()
    hug = _hugging(area, angle, line, ends, spacing, y0, w, True)
    assert 0 < hug.sum() < len(hug)          # some pieces hug the edges, most do not

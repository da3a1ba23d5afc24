"""Gap fill inside solid infill: the strips a solid area's lines leave uncovered.

A raster of solid lines covers its area up to a strip narrower than one line spacing where an
edge of the area runs (nearly) parallel to the lines (a hole's flat side, the cap of a round
section). PrusaSlicer fills what its solid infill leaves as gap fill; so does this module:
the area minus the lines' beads (flat ends, as wide as the line), opened by ``w / 8`` so that
seams between neighbouring beads vanish, becomes centre lines of the width each strip needs
(:func:`mnslice.slicer.medial.thick_lines`, ``[w/4, 2w]``), laid by nozzle 1 as ``Gap fill``.
Lines shorter than ``MIN_LENGTH_W`` bead widths (the small triangles at slanted line ends) are
left out: each would cost a travel and a stop for a few hundredths of a square millimetre.
"""

from __future__ import annotations

import numpy as np
import shapely

from mnslice.features import Feature
from mnslice.frames import rotate
from mnslice.slicer.medial import thick_lines

from .arcs import sweep_lines
from .gapfill import thick_line_passes
from .model import CoupledPass, Pass

#: centre lines shorter than this many bead widths are not laid
MIN_LENGTH_W = 3.0
#: mm: the grid a difference is taken on where GEOS fails on it
GRID = 1e-5


def pass_beads(passes, offsets: np.ndarray) -> np.ndarray:
    """Part-frame bead segments ``(k, 2, 2)`` of the straight passes' spans (every nozzle:
    nozzle ``j`` lies ``R(-u)(o_j - o_1)`` from nozzle 1)."""
    segs = []
    for p in passes:
        if not isinstance(p, Pass) or not len(p.spans):
            continue
        nz = p.spans[:, 0].astype(int)
        shift = rotate(offsets[nz] - offsets[0], -p.u)                    # (j, 2)
        a = p.origin + p.spans[:, 1:2] * p.direction + shift
        b = p.origin + p.spans[:, 2:3] * p.direction + shift
        segs.append(np.stack([a, b], axis=1))
    return np.concatenate(segs) if segs else np.zeros((0, 2, 2))


def uncovered(area, passes, offsets: np.ndarray, w: float):
    """What of ``area`` the passes' beads (width ``w``, flat ends) leave, without the seams
    between neighbouring beads and slivers narrower than ``w / 4``."""
    segs = pass_beads(passes, offsets)
    arcs = [line for p in passes if isinstance(p, CoupledPass) for line in sweep_lines(p, offsets)]
    if not len(segs) and not arcs:
        return area
    lines = [shapely.multilinestrings(segs)] if len(segs) else []
    lines += [shapely.multilinestrings([shapely.linestrings(a) for a in arcs])] if arcs else []
    beads = shapely.union_all(shapely.buffer(lines, w / 2.0, cap_style="flat", join_style="mitre"))
    left = shapely.difference(area, beads)
    return shapely.buffer(shapely.buffer(left, -w / 8.0, join_style="mitre"), w / 8.0,
                          join_style="mitre")


def solid_gap_passes(area, passes, offsets: np.ndarray, w: float, u: float, speed: float,
                     cursor, beside=None) -> list[Pass]:
    """Nozzle-1 ``Gap fill`` passes over the strips of the solid ``area`` that ``passes``
    leave uncovered (see the module docstring), nearest first from ``cursor``; none inside
    ``beside`` (the sparse infill next to the area, grown: a solid skin's edge towards sparse
    infill has no perimeter bead to close up to, as PrusaSlicer fills no gap there)."""
    if area is None or area.is_empty:
        return []
    left = uncovered(area, passes, offsets, w)
    if beside is not None and not left.is_empty:
        try:
            left = shapely.difference(left, beside)
        except shapely.errors.GEOSException:   # a robustness failure: on a fine grid
            left = shapely.difference(shapely.make_valid(left), shapely.make_valid(beside),
                                      grid_size=GRID)
    if left.is_empty or left.area < MIN_LENGTH_W * w * w / 4.0:
        return []
    lines = [ln for ln in thick_lines(left, w / 4.0, 2.0 * w)
             if float(np.hypot(*np.diff(ln.points, axis=0).T).sum()) >= MIN_LENGTH_W * w]
    return thick_line_passes(lines, Feature.GAP_FILL, u, offsets, speed, cursor)

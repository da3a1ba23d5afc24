"""Thin walls and gap fill: variable-width open centre lines laid by nozzle 1.

Each line (:class:`~mnslice.slicer.medial.ThickLine`) becomes a chain of one-nozzle edge
passes, each edge carrying its own bead width (``Pass.width``, E from that width). The lines
are taken greedily nearest first from where the head is, each entered at its nearer end (a
closed line at its nearest vertex). One nozzle lays them in the multi-nozzle plan as in the
one-nozzle twin, so they cost both the same (the never-slower choice is not moved by them).
"""

from __future__ import annotations

import numpy as np

from mnslice.features import Feature

from .loops import nearest_first, polyline_passes
from .model import Pass


def _oriented(points: np.ndarray, widths: np.ndarray, near: np.ndarray):
    """The line entered at the end (or, closed, the vertex) nearest ``near``."""
    closed = len(points) > 2 and np.allclose(points[0], points[-1])
    if closed:
        ring, ring_w = points[:-1], widths
        d = ring - near
        i = int(np.argmin(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]))
        ring = np.concatenate([ring[i:], ring[:i]])
        return np.vstack([ring, ring[:1]]), np.concatenate([ring_w[i:], ring_w[:i]])
    if np.hypot(*(points[-1] - near)) < np.hypot(*(points[0] - near)):
        return points[::-1], widths[::-1]
    return points, widths


def _nearest_order(lines, cursor: np.ndarray) -> list[int]:
    """Indices of ``lines`` taken greedily, each next the one with an end nearest the last end
    (:func:`.loops.nearest_first`; a closed line left at its vertex nearest where it is entered)."""
    if not lines:
        return []
    ends = np.array([[ln.points[0], ln.points[-1]] for ln in lines], float)   # (k, 2, 2)
    return [i for i, _ in nearest_first(
        ends, cursor, lambda i, at: _oriented(lines[i].points, lines[i].widths, at)[0][-1])]


def thick_line_passes(lines, feature: Feature, u: float, offsets: np.ndarray, speed: float,
                      cursor: np.ndarray | None) -> list[Pass]:
    """Nozzle 1 lays ``lines`` (ThickLines) at platform angle ``u``, nearest first from ``cursor``."""
    out: list[Pass] = []
    at = np.zeros(2) if cursor is None else np.asarray(cursor, float)
    for i in _nearest_order(list(lines), at):
        pts, widths = _oriented(lines[i].points, lines[i].widths, at)
        out += polyline_passes(pts, 0, u, offsets, feature, speed, closed=False, widths=widths)
        at = pts[-1]
    return out

"""Data types handed from the slicer to the planner (one per hand-off)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
import trimesh


@dataclass(frozen=True)
class Part:
    """A watertight mesh in the part frame (lowest point at Z = 0, XY bbox centred on the axis)."""

    mesh: trimesh.Trimesh
    transform: np.ndarray  # (3, 4) float: input-mesh coordinates -> part frame
    source: str            # file name as given
    warnings: tuple[str, ...] = ()  # one-line notes for the user (e.g. "looks like inches")


@dataclass(frozen=True)
class Layer:
    """One layer: printed at top ``z``; ``region`` is the section at ``z - height / 2``."""

    index: int
    z: float
    height: float
    region: shapely.MultiPolygon


@dataclass(frozen=True)
class Loop:
    """One closed perimeter centreline, part frame.

    ``points`` is ``(m, 2) float`` without the closing repeat; islands' outer loops run CCW,
    loops around holes CW. ``depth`` 0 is the external perimeter (w/2 inside the boundary),
    depth d lies (d + 1/2) w inside it. ``island`` indexes the layer's region polygons.
    """

    points: np.ndarray
    depth: int
    is_hole: bool
    island: int


@dataclass(frozen=True)
class LayerRegions:
    """What to print on one layer.

    ``solid``/``sparse`` are the bead areas to fill (inside the innermost perimeter bead):
    infill centrelines are clipped to them directly, beads (width w, flat ends) tile them.
    ``top`` is the part of ``solid`` that is top skin (``;TYPE:Top solid infill``).
    ``skirt`` holds closed centrelines ``(m, 2)`` (first layer only).
    """

    layer: Layer
    loops: tuple[Loop, ...]
    solid: shapely.MultiPolygon
    top: shapely.MultiPolygon
    sparse: shapely.MultiPolygon
    skirt: tuple[np.ndarray, ...] = field(default=())

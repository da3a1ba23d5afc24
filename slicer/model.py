"""Data types handed from the slicer to the planner (one per hand-off)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import shapely


@dataclass(frozen=True)
class Part:
    """A closed mesh in the part frame (lowest point at Z = 0, XY bbox centred on the axis).

    ``vertices`` ``(n, 3) float64``, ``faces`` ``(m, 3) int64`` (outward winding). The
    trimesh view (``mesh``) is built only on demand: the slicing path never imports trimesh.
    """

    vertices: np.ndarray
    faces: np.ndarray
    transform: np.ndarray  # (3, 4) float: input-mesh coordinates -> part frame
    source: str            # file name as given
    warnings: tuple[str, ...] = ()  # one-line notes for the user (e.g. "looks like inches")
    solid: object = field(default=None, repr=False, compare=False)  # its manifold3d.Manifold, if built

    @classmethod
    def from_trimesh(cls, mesh, transform: np.ndarray, source: str, warnings: tuple[str, ...] = ()):
        return cls(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64),
                   transform, source, warnings)

    @property
    def bounds(self) -> np.ndarray:
        """``(2, 3)``: min and max corner."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @cached_property
    def mesh(self):
        """The part as a ``trimesh.Trimesh`` (imports trimesh)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)


@dataclass(frozen=True)
class Layer:
    """One layer: printed at top ``z``; ``region`` is the section at ``z - height / 2``."""

    index: int
    z: float
    height: float
    region: shapely.MultiPolygon
    # support areas to fill (slicer.support; None = no support on this layer)
    support: shapely.MultiPolygon | None = None
    support_interface: shapely.MultiPolygon | None = None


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
    ``skirt`` holds closed centrelines ``(m, 2)`` (first layer only), ``brim`` likewise.
    ``thin_walls`` / ``gap_fill``: open centre lines with their bead width per segment
    (:class:`~mnslice.slicer.medial.ThickLine`) where the region is narrower than the
    external perimeter / between and inside the loops where no loop fits.
    """

    layer: Layer
    loops: tuple[Loop, ...]
    solid: shapely.MultiPolygon
    top: shapely.MultiPolygon
    sparse: shapely.MultiPolygon
    skirt: tuple[np.ndarray, ...] = field(default=())
    thin_walls: tuple = field(default=())
    gap_fill: tuple = field(default=())
    brim: tuple[np.ndarray, ...] = field(default=())
    # over air (slicer.overhang): ``air`` the region beyond the layer below by more than w/2
    # (perimeters there are overhang perimeters), ``bridges`` (area, angle) cut out of the fill;
    # the layer's support areas (slicer.support)
    air: shapely.MultiPolygon | None = None
    bridges: tuple = field(default=())
    support: shapely.MultiPolygon | None = None
    support_interface: shapely.MultiPolygon | None = None

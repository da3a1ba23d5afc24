"""Test shapes that hang over air, built with manifold3d and written as STL (issue 14)."""

from __future__ import annotations

import math
from pathlib import Path

import manifold3d
import numpy as np
import trimesh


def _box(x0, y0, z0, x1, y1, z1) -> manifold3d.Manifold:
    return manifold3d.Manifold.cube((x1 - x0, y1 - y0, z1 - z0)).translate((x0, y0, z0))


def t_shape(cap: float = 20.0) -> manifold3d.Manifold:
    """A 6 x 6 x 10 mm post with a ``cap`` x ``cap`` x 2 mm cap on it."""
    return _box(-3, -3, 0, 3, 3, 10) + _box(-cap / 2, -cap / 2, 10, cap / 2, cap / 2, 12)


def shelf() -> manifold3d.Manifold:
    """A 20 x 4 x 15 mm wall with an 8 mm shelf at 90 degrees (z 8..10)."""
    return _box(-10, -2, 0, 10, 2, 15) + _box(-10, 2, 8, 10, 10, 10)


def ramp(angle_deg: float, height: float = 8.0) -> manifold3d.Manifold:
    """A 4 mm thick slab 10 mm wide leaning at ``angle_deg`` from horizontal."""
    run = height / math.tan(math.radians(angle_deg))
    pts = [(x + dx, y, z) for x, z, dx in ((0, 0, 0), (4, 0, 0), (0, height, run), (4, height, run))
           for y in (0.0, 10.0)]
    return manifold3d.Manifold.hull_points(np.array(pts, float))


def bridge() -> manifold3d.Manifold:
    """Two 5 x 10 x 10 mm pillars 20 mm apart, joined by a 2 mm deck."""
    return _box(-15, 0, 0, -10, 10, 10) + _box(10, 0, 0, 15, 10, 10) + _box(-15, 0, 10, 15, 10, 12)


def ring_on_side() -> manifold3d.Manifold:
    """A ring (outer radius 10, hole 5, 6 mm long) lying on its side: a hole through a wall."""
    outer = manifold3d.Manifold.cylinder(6.0, 10.0, 10.0, 64)
    hole = manifold3d.Manifold.cylinder(6.0, 5.0, 5.0, 48)
    return (outer - hole).rotate((90.0, 0.0, 0.0))


def mushroom() -> manifold3d.Manifold:
    """A stem (radius 3, 8 mm) under a dome cap (radius 10, flat underside)."""
    stem = manifold3d.Manifold.cylinder(8.0, 3.0, 3.0, 32)
    dome = manifold3d.Manifold.sphere(10.0, 64) ^ _box(-11, -11, 0, 11, 11, 11)
    return stem + dome.translate((0, 0, 8.0))


SHAPES = {"t": t_shape, "shelf": shelf, "ramp30": lambda: ramp(30.0), "ramp60": lambda: ramp(60.0),
          "bridge": bridge, "ring": ring_on_side, "mushroom": mushroom}


def write_stl(solid: manifold3d.Manifold, path: Path) -> Path:
    mesh = solid.to_mesh()
    trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts),
                    process=False).export(path)
    return path

"""Regenerate the sample models (binary STL, mm) in this folder, deterministically.

Run: ``python models/make_models.py``. Built with manifold3d CSG; every solid sits on
Z = 0 with its XY bounding box centred on the origin.

* ``square_{25,50,100,150,200}.stl`` - square prisms of that side, 10 mm tall (Rip study)
* ``spear.stl`` - spear-head outline (convex and concave vertices), 60 mm long, 5 mm tall
* ``star.stl`` - 5-point star, outer radius 25 mm, inner 10 mm, 5 mm tall
* ``ring.stl`` - annulus 40 / 20 mm diameter (64 segments), 5 mm tall
* ``two_islands.stl`` - two 20 x 20 x 5 blocks, 10 mm apart
* ``overhang_step.stl`` - 30 x 30 x 5 base, 30 x 15 x 5 block on top (on the y > 0 half)
* ``cube_10.stl`` - 10 mm cube
* ``sphere_20.stl`` - icosphere (4 subdivisions), diameter 20
"""

from __future__ import annotations

import math
from pathlib import Path

import manifold3d as mf
import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent

SPEAR = [(0.0, -3.0), (32.0, -3.0), (27.0, -11.0), (60.0, 0.0), (27.0, 11.0), (32.0, 3.0),
         (0.0, 3.0), (3.0, 0.0)]  # shaft with a notched butt, barbed head


def prism(outline, height: float) -> mf.Manifold:
    pts = np.asarray(outline, dtype=float)
    return mf.Manifold.extrude(mf.CrossSection([pts]), height)


def box(x: float, y: float, z: float, at=(0.0, 0.0, 0.0)) -> mf.Manifold:
    return mf.Manifold.cube([x, y, z]).translate(list(at))


def star(points: int = 5, r_out: float = 25.0, r_in: float = 10.0):
    a = np.pi / 2 + np.arange(2 * points) * np.pi / points
    r = np.where(np.arange(2 * points) % 2 == 0, r_out, r_in)
    return np.c_[r * np.cos(a), r * np.sin(a)]


def circle(d: float, n: int = 64):
    a = np.arange(n) * 2 * np.pi / n
    return np.c_[d / 2 * np.cos(a), d / 2 * np.sin(a)]


def to_trimesh(m: mf.Manifold) -> trimesh.Trimesh:
    mesh = m.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3].astype(np.float64),
                           np.asarray(mesh.tri_verts), process=True)


def centred(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return mesh


def build() -> dict[str, trimesh.Trimesh]:
    models: dict[str, trimesh.Trimesh] = {}
    for side in (25, 50, 100, 150, 200):
        models[f"square_{side}.stl"] = to_trimesh(box(side, side, 10.0))
    models["spear.stl"] = to_trimesh(prism(SPEAR, 5.0))
    models["star.stl"] = to_trimesh(prism(star(), 5.0))
    ring = mf.CrossSection([circle(40.0)]) - mf.CrossSection([circle(20.0)])
    models["ring.stl"] = to_trimesh(mf.Manifold.extrude(ring, 5.0))
    models["two_islands.stl"] = to_trimesh(box(20, 20, 5) + box(20, 20, 5, at=(30, 0, 0)))
    models["overhang_step.stl"] = to_trimesh(box(30, 30, 5) + box(30, 15, 5, at=(0, 15, 5)))
    models["cube_10.stl"] = to_trimesh(box(10, 10, 10))
    models["sphere_20.stl"] = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    return {k: centred(v) for k, v in models.items()}


def main(out_dir: Path = HERE) -> None:
    out_dir = Path(out_dir)
    for name, mesh in build().items():
        assert mesh.is_volume, name
        data = trimesh.exchange.stl.export_stl(mesh)
        data = b"mnslice sample model".ljust(80, b" ") + data[80:]  # fixed header
        (out_dir / name).write_bytes(data)
        print(f"{name:20s} {len(mesh.faces):6d} faces {mesh.extents.round(3)} "
              f"volume {mesh.volume:.1f}")


if __name__ == "__main__":
    import sys

    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)

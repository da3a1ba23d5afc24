"""The committed sample models are what models/make_models.py generates."""

from __future__ import annotations

import importlib.util

import pytest
import numpy as np
import trimesh

from mnslice.config import MachineConfig
from mnslice.errors import MeshError
from mnslice.slicer.mesh import load_part

EXPECTED = {  # name: (extents, volume)
    "square_25.stl": ((25, 25, 10), 6250.0),
    "square_50.stl": ((50, 50, 10), 25000.0),
    "square_100.stl": ((100, 100, 10), 100000.0),
    "square_150.stl": ((150, 150, 10), 225000.0),
    "square_200.stl": ((200, 200, 10), 400000.0),
    "spear.stl": ((60, 22, 5), 2380.0),
    "star.stl": ((47.553, 45.225, 5), 3673.7),
    "ring.stl": ((40, 40, 5), 4704.8),
    "two_islands.stl": ((50, 20, 5), 4000.0),
    "overhang_step.stl": ((30, 30, 10), 6750.0),
    "cube_10.stl": ((10, 10, 10), 1000.0),
    "sphere_20.stl": ((20, 20, 20), 4179.7),
}


def _make_models(models_dir):
    spec = importlib.util.spec_from_file_location("make_models", models_dir / "make_models.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_models_regenerate_identically(models_dir, tmp_path, capsys):
    _make_models(models_dir).main(tmp_path)
    made = sorted(p.name for p in tmp_path.glob("*.stl"))
    assert made == sorted(EXPECTED)
    for name in made:
        made_bytes, shipped = (tmp_path / name).read_bytes(), (models_dir / name).read_bytes()
        if made_bytes != shipped:   # another manifold3d may triangulate the same solid otherwise
            assert _same_solid(tmp_path / name, models_dir / name), name


def _same_solid(a_path, b_path) -> bool:
    """The two meshes bound the same solid: their symmetric difference has no volume."""
    import manifold3d

    def solid(path):
        m = trimesh.load(path, force="mesh")
        return manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(m.vertices, np.float32),
                                                   tri_verts=np.asarray(m.faces, np.uint32)))

    a, b = solid(a_path), solid(b_path)
    return ((a - b).volume() + (b - a).volume()) <= 1e-6 * max(a.volume(), 1.0)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_model_shapes(models_dir, name):
    extents, volume = EXPECTED[name]
    mesh = trimesh.load(models_dir / name, force="mesh")
    assert mesh.is_volume
    assert mesh.extents == pytest.approx(extents, abs=1e-3)
    assert mesh.volume == pytest.approx(volume, rel=1e-4)


def test_square_200_needs_a_bigger_platform(models_dir):
    with pytest.raises(MeshError, match=r"needs radius 141\.4 mm, the platform has 100 mm"):
        load_part(models_dir / "square_200.stl", machine=MachineConfig())
    big = MachineConfig(platform_radius=150.0, x_limits=(-200.0, 200.0), y_limits=(-200.0, 200.0))
    assert load_part(models_dir / "square_200.stl", machine=big).mesh.extents[0] == pytest.approx(200)

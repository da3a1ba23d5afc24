"""load_part: placement, units, repair and refusal messages."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh

from mnslice.config import MachineConfig, PrintConfig
from mnslice.errors import MeshError
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part

CFG = PrintConfig()


def _write(tmp_path, mesh, name="part.stl", **kw):
    p = tmp_path / name
    mesh.export(p, **kw)
    return p


def test_placement_and_transform(tmp_path):
    box = trimesh.creation.box((10, 20, 5))
    box.apply_translation((7.0, -3.0, 12.0))
    part = load_part(_write(tmp_path, box))
    lo, hi = part.mesh.bounds
    assert lo[2] == pytest.approx(0.0, abs=1e-9)
    assert hi[2] == pytest.approx(5.0, abs=1e-9)
    assert (lo[:2] + hi[:2]) == pytest.approx([0.0, 0.0], abs=1e-9)
    assert part.transform.shape == (3, 4)
    # the transform maps the input vertices onto the part frame
    mapped = box.vertices @ part.transform[:, :3].T + part.transform[:, 3]
    assert np.sort(mapped, axis=0) == pytest.approx(np.sort(part.mesh.vertices, axis=0), abs=1e-9)
    assert part.mesh.is_volume
    assert part.warnings == ()
    assert part.source.endswith("part.stl")


def test_units_scale_rotation(tmp_path):
    box = trimesh.creation.box((1.0, 0.5, 0.25))
    p = _write(tmp_path, box)
    inch = load_part(p, units="inch")
    assert inch.mesh.extents == pytest.approx([25.4, 12.7, 6.35], rel=1e-9)
    assert inch.transform[:, :3] == pytest.approx(np.eye(3) * 25.4)
    assert inch.warnings == ()
    mm = load_part(p)  # 1.1 mm diagonal: looks like inches
    assert len(mm.warnings) == 1 and "--units inch" in mm.warnings[0]
    rot = load_part(p, units="inch", scale=2.0, rotate_deg=90.0)
    assert rot.mesh.extents == pytest.approx([25.4, 50.8, 12.7], rel=1e-9)
    assert rot.transform[:, :3] == pytest.approx(np.array([[0, -50.8, 0], [50.8, 0, 0], [0, 0, 50.8]]),
                                                abs=1e-9)


def test_ascii_stl_obj_3mf(tmp_path):
    box = trimesh.creation.box((12, 12, 12))
    for name, kw in [("a.stl", {"file_type": "stl_ascii"}), ("b.obj", {}), ("c.3mf", {})]:
        part = load_part(_write(tmp_path, box, name, **kw))
        assert part.mesh.volume == pytest.approx(1728.0, rel=1e-6), name


def test_inverted_normals_are_fixed(tmp_path):
    box = trimesh.creation.box((10, 10, 10))
    box.invert()
    part = load_part(_write(tmp_path, box))
    assert part.mesh.volume == pytest.approx(1000.0)


@pytest.mark.parametrize("content, expect", [
    (b"", r"^x\.stl: file is empty$"),
    (b"solid x\nendsolid x\n", r"^x\.stl: file is empty"),
    (b"hello, this is not a mesh at all" * 3, r"^x\.stl: not a mesh file \("),
])
def test_unreadable(tmp_path, content, expect):
    p = tmp_path / "x.stl"
    p.write_bytes(content)
    with pytest.raises(MeshError, match=expect) as err:
        load_part(p)
    assert "\n" not in str(err.value)


def test_missing_and_bad_args(tmp_path):
    with pytest.raises(MeshError, match=r"^nope\.stl: file not found$"):
        load_part(tmp_path / "nope.stl")
    p = _write(tmp_path, trimesh.creation.box((10, 10, 10)))
    with pytest.raises(MeshError, match="unknown units"):
        load_part(p, units="furlong")
    with pytest.raises(MeshError, match="scale must be a positive"):
        load_part(p, scale=0.0)


def test_open_box_refused(tmp_path):
    box = trimesh.creation.box((10, 10, 10))
    box.update_faces(box.face_normals[:, 2] < 0.5)  # remove the top side (2 triangles)
    # a missing quad is a "small hole": trimesh fills it
    assert load_part(_write(tmp_path, box)).mesh.volume == pytest.approx(1000.0)
    cyl = trimesh.creation.cylinder(radius=10, height=10, sections=32)
    top = cyl.triangles_center[:, 2] > 4.99
    cyl.update_faces(~top)
    with pytest.raises(MeshError, match=r"not a closed volume \(open surface with 32 boundary "
                                        r"edges\) — repair it in a mesh tool$"):
        load_part(_write(tmp_path, cyl))


def test_fit_checks(tmp_path):
    p = _write(tmp_path, trimesh.creation.box((120, 120, 160)))
    machine = MachineConfig()
    with pytest.raises(MeshError) as e:
        load_part(p, machine=machine)
    assert str(e.value) == "part.stl: part is too tall: 160.0 mm, the machine reaches 150 mm"
    with pytest.raises(MeshError) as e:
        load_part(p, machine=machine, scale=1.25)
    # 150 x 150 -> radius 106.07 > 100: the largest scale that fits is 1.25 * 100/106.07 = 1.178
    assert str(e.value) == ("part.stl: part does not fit the platform: it needs radius 106.1 mm, "
                            "the platform has 100 mm (scale it by <= 1.17)")
    assert load_part(p, machine=machine, scale=0.9).mesh.extents[2] == pytest.approx(144.0)
    assert load_part(p, machine=None).mesh.extents[2] == pytest.approx(160.0)


# ---- real-world meshes (../shared/models) ---------------------------------------------------

def _refusal(path, **kw):
    with pytest.raises(MeshError) as err:
        load_part(path, machine=MachineConfig(), **kw)
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def test_shared_refusals(shared_models):
    assert _refusal(shared_models / "empty.stl").startswith("empty.stl: file is empty")
    assert _refusal(shared_models / "soup.stl") == (
        "soup.stl: not a closed volume (triangle soup with 300 boundary edges) "
        "— repair it in a mesh tool")
    # the teapot is four open bodies (16-edge holes where spout/handle/lid meet the pot):
    # not a small hole, so it is refused rather than guessed at
    assert _refusal(shared_models / "teapot.stl") == (
        "teapot.stl: not a closed volume (open surface with 64 boundary edges) "
        "— repair it in a mesh tool")
    msg = _refusal(shared_models / "plate_holes.STL")
    m = re.fullmatch(r"plate_holes\.STL: part does not fit the platform: it needs radius "
                     r"([\d.]+) mm, the platform has 100 mm \(scale it by <= ([\d.]+)\)", msg)
    assert m, msg
    radius, fit = float(m[1]), float(m[2])
    assert 170 < radius < 184  # 203 x 305 plate with rounded corners (bbox half-diagonal 183.2)
    assert fit == pytest.approx(np.floor(100 / radius * 100) / 100)
    # the suggested scale does fit
    assert load_part(shared_models / "plate_holes.STL", machine=MachineConfig(), scale=fit)


def test_shared_loads_and_slices(shared_models):
    machine = MachineConfig()
    busted = load_part(shared_models / "busted.STL", machine=machine)  # unmerged vertices: repaired
    assert busted.mesh.is_volume and busted.warnings == ()
    layers = slice_part(busted, CFG)
    assert len(layers) == 48 and all(not la.region.is_empty for la in layers)

    feat = load_part(shared_models / "featuretype.STL", units="inch", machine=machine)
    assert feat.mesh.extents[0] == pytest.approx(127.0, abs=0.01)
    assert feat.warnings == ()
    layers = slice_part(feat, CFG)
    assert len(layers) == 175  # 1.375 in = 34.925 mm
    assert load_part(shared_models / "featuretype.STL").warnings[0].endswith(
        "pass --units inch (x25.4)")

    torus = load_part(shared_models / "torus.STL", units="inch", machine=machine)
    layers = slice_part(torus, CFG)
    assert len(layers) == 127
    for la in layers:
        assert len(la.region.geoms) == 1, la.index
        assert len(la.region.geoms[0].interiors) == 1, la.index

    counter = load_part(shared_models / "counter.unitsmm.STL", scale=0.6, machine=machine)
    assert counter.mesh.extents[:2] == pytest.approx([182.88, 182.65], abs=0.01)
    assert np.hypot(*counter.mesh.vertices[:, :2].T).max() <= 100.0


def test_numpy_stl_reader_matches_trimesh(tmp_path, models_dir):
    """Binary and ASCII STL read by numpy: the same triangles trimesh reads, merged the same."""
    import subprocess
    import sys

    import trimesh

    from mnslice.slicer.mesh import merge_triangles, read_stl_triangles

    ring = trimesh.load(models_dir / "ring.stl", process=False)
    ascii_path = tmp_path / "ring_ascii.stl"
    ring.export(ascii_path, file_type="stl_ascii")
    for path in (models_dir / "ring.stl", ascii_path):
        tris = read_stl_triangles(path, path.name)
        assert tris.shape == (len(ring.faces), 3, 3)
        assert np.allclose(tris, ring.triangles, atol=1e-5)
        vertices, faces = merge_triangles(tris)
        merged = trimesh.Trimesh(ring.vertices, ring.faces, process=True)
        assert len(vertices) == len(merged.vertices) and len(faces) == len(merged.faces)
    # a closed STL never imports trimesh (it pulls in scipy and networkx: most of a small job)
    code = ("import sys; from mnslice.slicer.mesh import load_part; "
            f"p = load_part({str(models_dir / 'ring.stl')!r}); "
            "print(len(p.faces), 'trimesh' in sys.modules, p.solid is not None)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == [str(len(ring.faces)), "False", "True"]

"""Meshes the slicer used to get wrong: sealed voids, walls too thin to print, parts with no
printable layer or too many layers, 3MF units, files that are not meshes, and
``simulate --mesh`` with a mesh the slicer refuses.

The void box is a 20 mm cube minus a sealed 8 x 8 x 4 mm cube at its centre (z 8..12), the
ship in a bottle the same with a 4 x 4 x 2 mm body (z 9..11) floating in the void; both are
built with manifold3d booleans and written as STL in ``tmp_path``.
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import zipfile

import manifold3d
import numpy as np
import pytest
import shapely
import trimesh

from _paths import CONFIGS
from mnslice.cli import main
from mnslice.config import load_config
from mnslice.analysis.check import deposition_check, load_part_mesh
from mnslice.gcode.reader import read_program
from mnslice.analysis.simulate import simulate
from mnslice.pipeline import slice_file
from mnslice.slicer import layers as layers_mod
from mnslice.slicer.layers import section_polygons, slice_part
from mnslice.slicer.mesh import load_part

VOID = (4.0, 8.0, 12.0)   # half width, bottom, top of the void (mm, part frame)
SHIP = (2.0, 9.0, 11.0)   # the same for the body floating in it


# ------------------------------------------------------------------ helpers
def _cube(size, centre) -> manifold3d.Manifold:
    return manifold3d.Manifold.cube(size, True).translate(centre)


def _trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    mesh = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts),
                           process=False)


def _void_box(ship: bool) -> trimesh.Trimesh:
    solid = _cube((20, 20, 20), (0, 0, 10)) - _cube((8, 8, 4), (0, 0, 10))
    if ship:
        solid = solid + _cube((4, 4, 2), (0, 0, 10))
    return _trimesh(solid)


def _write(tmp_path, mesh: trimesh.Trimesh, name: str):
    path = tmp_path / name
    mesh.export(path)
    return path


def _run(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _error_line(rc: int, err: str) -> str:
    assert rc == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def _threemf(tmp_path, mesh: trimesh.Trimesh, name: str, edit=lambda model: model):
    """``mesh`` as a 3MF whose model XML went through ``edit(bytes) -> bytes``."""
    data = trimesh.exchange.threemf.export_3MF(mesh)
    path = tmp_path / name
    with zipfile.ZipFile(io.BytesIO(data)) as src, zipfile.ZipFile(path, "w") as dst:
        for entry in src.namelist():
            text = src.read(entry)
            dst.writestr(entry, edit(text) if entry.endswith(".model") else text)
    return path


def _unit(unit: str):
    return lambda model: model.replace(b'unit="millimeter"', f'unit="{unit}"'.encode())


def _deposit_length_in(sim, half: float, z_lo: float, z_hi: float) -> float:
    """Centreline length the program lays inside the square |x|, |y| < ``half`` between the
    heights (layer tops) ``z_lo`` and ``z_hi``."""
    dep = sim.deposits
    sel = (dep.z > z_lo) & (dep.z < z_hi)
    segs = shapely.linestrings(np.stack([dep.a[sel], dep.b[sel]], axis=1))
    return float(shapely.length(shapely.intersection(segs, shapely.box(-half, -half, half, half))).sum())


# ------------------------------------------------------------------ voids
@pytest.mark.parametrize("ship", [False, True], ids=["void", "ship_in_bottle"])
def test_sections_honour_every_shell(tmp_path, ship):
    part = load_part(_write(tmp_path, _void_box(ship), "part.stl"))
    below, inside = section_polygons(part, [5.0, 10.0])
    assert below.area == pytest.approx(400.0)
    assert [len(island.interiors) for island in inside.geoms] == [1, 0][:1 + ship]
    assert inside.area == pytest.approx(400.0 - 64.0 + 16.0 * ship)


@pytest.mark.parametrize("fmt", ["obj", "3mf"])
def test_voids_survive_the_repair_path(tmp_path, fmt):
    """OBJ and 3MF go through trimesh's repair, which turns every body outwards: the void
    must be turned back in (and the body inside it stay a solid)."""
    part = load_part(_write(tmp_path, _void_box(ship=True), f"part.{fmt}"))
    assert section_polygons(part, [10.0])[0].area == pytest.approx(400.0 - 64.0 + 16.0)


def test_overlapping_solids_are_not_voids(tmp_path):
    a = trimesh.creation.box((10, 10, 10))
    b = trimesh.creation.box((10, 10, 10))
    b.apply_translation((5, 5, 0))
    part = load_part(_write(tmp_path, trimesh.util.concatenate([a, b]), "two.obj"))
    assert section_polygons(part, [5.0])[0].area == pytest.approx(175.0)


def test_an_inside_out_body_beside_a_solid_is_still_turned(tmp_path):
    a = trimesh.creation.box((10, 10, 10))
    b = trimesh.creation.box((10, 10, 10))
    b.apply_translation((20, 0, 0))
    b.invert()
    part = load_part(_write(tmp_path, trimesh.util.concatenate([a, b]), "pair.stl"))
    assert section_polygons(part, [5.0])[0].area == pytest.approx(200.0)


@pytest.mark.parametrize("preset", ["single", "square4"])
@pytest.mark.parametrize("ship", [False, True], ids=["void", "ship_in_bottle"])
def test_nothing_is_laid_in_the_void(tmp_path, preset, ship):
    mesh_path = _write(tmp_path, _void_box(ship), "part.stl")
    out = tmp_path / "part.gcode"
    slice_file(mesh_path, load_config(CONFIGS / f"{preset}.toml"), out, with_stats=False, jobs=1)
    prog = read_program(out)
    sim = simulate(prog)
    chk = deposition_check(sim, load_part_mesh(mesh_path, prog.header.transform))
    assert chk["outside_share"] <= 0.001
    half, lo, hi = VOID  # layers whose mid-plane (0.1 mm below the top) is in the void
    w = prog.header.line_width
    in_void = _deposit_length_in(sim, half - w, lo + 0.15, hi + 0.05)
    in_ship = _deposit_length_in(sim, SHIP[0] + w / 2, lo + 0.15, hi + 0.05)
    if ship:
        assert in_ship > 100.0  # the body in the void is printed, layer by layer
        assert in_void - in_ship < 0.5
    else:
        assert in_void < 0.5


# ------------------------------------------------------------------ thin walls
def test_thin_walls_warn_once_with_their_heights(tmp_path, capsys):
    walls = []
    for thickness, x in ((0.1, 10.0), (0.05, -10.0)):   # below w / 4: no thin wall either
        wall = trimesh.creation.box((thickness, 15, 5))
        wall.apply_translation((x, 0, 2.5))
        walls.append(wall)
    path = _write(tmp_path, trimesh.util.concatenate(walls), "walls.stl")
    rc, out, err = _run(capsys, path, "--config", CONFIGS / "single.toml", "-o", tmp_path / "w.gcode")
    assert rc == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert warnings == ["warning: walls.stl: features thinner than 0.1125 mm (a quarter of the "
                        "0.45 mm line width) print nothing at z = 0.2-5 mm (25 layers)"]
    assert "nan" not in out.lower() and "Rip: -" in out


def test_printable_walls_do_not_warn(tmp_path, capsys):
    wall = trimesh.creation.box((1.0, 15, 5))
    path = _write(tmp_path, wall, "wall.stl")
    rc, out, err = _run(capsys, path, "--config", CONFIGS / "single.toml", "-o", tmp_path / "w.gcode")
    assert rc == 0 and "warning" not in err, err
    assert re.search(r"Rip: \d+\.\d\d   concurrency: 1\.00", out), out


# ------------------------------------------------------------------ no printable layer, too many layers
@pytest.mark.parametrize("extents, args", [
    ((20, 20, 20), ["--scale", "1e-9"]),
    ((1e-6, 1e-6, 1e-6), []),
    ((20, 20, 0.05), []),
], ids=["scale_1e-9", "micro_part", "flat_0.05mm"])
def test_parts_without_a_printable_layer_are_refused(tmp_path, capsys, extents, args):
    path = _write(tmp_path, trimesh.creation.box(extents), "part.stl")
    out = tmp_path / "part.gcode"
    rc, stdout, err = _run(capsys, path, "--config", CONFIGS / "single.toml", "-o", out, *args)
    line = _error_line(rc, err)
    assert "no printable layer" in line and "first layer is 0.2 mm" in line
    assert "nan" not in line and "inch" not in line
    assert not out.exists() and stdout == ""


def test_too_many_layers_are_refused_before_slicing(tmp_path, monkeypatch):
    monkeypatch.setattr(layers_mod, "MAX_LAYERS", 40)
    monkeypatch.setattr(layers_mod, "section_polygons", lambda *a: pytest.fail("sliced anyway"))
    part = load_part(_write(tmp_path, trimesh.creation.box((10, 10, 10)), "cube.stl"))
    with pytest.raises(layers_mod.MeshError, match=r"^cube\.stl: 50 layers of 0\.2 mm; at most 40 "):
        slice_part(part, load_config(CONFIGS / "single.toml").print)


def test_the_layer_limit_is_generous():
    assert layers_mod.MAX_LAYERS == 20_000  # 400 mm at 0.02 mm


# ------------------------------------------------------------------ 3MF units
@pytest.mark.parametrize("unit, extents, mm", [
    ("inch", (1.0, 0.5, 0.25), 25.4),
    ("micron", (20000.0, 10000.0, 5000.0), 0.001),
    ("centimeter", (2.0, 1.0, 0.5), 10.0),
    ("millimeter", (20.0, 10.0, 5.0), 1.0),
])
def test_3mf_unit_is_honoured(tmp_path, unit, extents, mm):
    path = _threemf(tmp_path, trimesh.creation.box(extents), "part.3mf", _unit(unit))
    part = load_part(path)
    assert part.bounds[1] - part.bounds[0] == pytest.approx(np.array(extents) * mm)
    assert part.warnings == ()


def test_3mf_inch_part_prints_at_its_size(tmp_path):
    path = _threemf(tmp_path, trimesh.creation.box((1.0, 0.5, 0.25)), "part.3mf", _unit("inch"))
    out = tmp_path / "part.gcode"
    slice_file(path, load_config(CONFIGS / "single.toml"), out, with_stats=False, jobs=1)
    prog = read_program(out)
    dep = simulate(prog).deposits
    part = dep.feature != prog.feature_names.index("Skirt/Brim")
    pts = np.concatenate([dep.a[part], dep.b[part]])
    w = prog.header.line_width
    assert np.ptp(pts, axis=0) == pytest.approx([25.4 - w, 12.7 - w], abs=0.02)
    assert prog.layers[-1][1] == pytest.approx(6.4)


def test_units_option_against_a_3mf_unit(tmp_path):
    """The 3MF's unit wins; --units other than mm is then ignored, with a warning; --units
    still scales formats without a unit."""
    mm = _threemf(tmp_path, trimesh.creation.box((20.0, 10.0, 5.0)), "mm.3mf")
    part = load_part(mm, units="inch")
    assert part.bounds[1] - part.bounds[0] == pytest.approx([20.0, 10.0, 5.0])
    assert part.warnings == ("mm.3mf: --units inch ignored: the 3MF declares its unit (millimeter)",)
    inch = _threemf(tmp_path, trimesh.creation.box((1.0, 0.5, 0.25)), "in.3mf", _unit("inch"))
    assert load_part(inch, units="inch").warnings == ()
    stl = _write(tmp_path, trimesh.creation.box((1.0, 0.5, 0.25)), "in.stl")
    assert load_part(stl, units="inch").bounds[1] == pytest.approx([12.7, 6.35, 6.35])


def test_unknown_3mf_unit_is_refused(tmp_path):
    path = _threemf(tmp_path, trimesh.creation.box((1, 1, 1)), "part.3mf", _unit("furlong"))
    with pytest.raises(layers_mod.MeshError, match="declares an unknown unit 'furlong'"):
        load_part(path)


# ------------------------------------------------------------------ what the file is
def _folder(tmp_path):
    (tmp_path / "part.stl").mkdir()
    return tmp_path / "part.stl"


def _fifo(tmp_path):
    os.mkfifo(tmp_path / "part.stl")
    return tmp_path / "part.stl"


def _loop(tmp_path):
    (tmp_path / "a.stl").symlink_to(tmp_path / "part.stl")
    (tmp_path / "part.stl").symlink_to(tmp_path / "a.stl")
    return tmp_path / "part.stl"


def _dangling(tmp_path):
    (tmp_path / "part.stl").symlink_to(tmp_path / "gone.stl")
    return tmp_path / "part.stl"


def _empty(tmp_path):
    (tmp_path / "part.stl").write_bytes(b"")
    return tmp_path / "part.stl"


def _ascii(tmp_path, keep):
    text = trimesh.exchange.stl.export_stl_ascii(trimesh.creation.box((10, 10, 10)))
    path = tmp_path / "part.stl"
    path.write_text(keep(text.splitlines(keepends=True)))
    return path


def _cut_mid_line(tmp_path):   # 6 facets, then line 44 cut short ("facet n")
    return _ascii(tmp_path, lambda lines: "".join(lines[:43]) + lines[43][:7])


def _cut_mid_facet(tmp_path):  # the file ends after line 40 (an "outer loop")
    return _ascii(tmp_path, lambda lines: "".join(lines[:40]))


def _no_objects(tmp_path):
    return _threemf(tmp_path, trimesh.creation.box((1, 1, 1)), "part.3mf",
                    lambda m: re.sub(rb"<resources>.*</resources>", b"<resources/>", m, flags=re.S))


@pytest.mark.parametrize("make, message", [
    (_folder, "part.stl: is a folder, not a mesh file"),
    (_fifo, "part.stl: is not a regular file (a FIFO)"),
    (_loop, "part.stl: is a symlink loop (the link never reaches a file)"),
    (_dangling, "part.stl: is a broken symlink (its target does not exist)"),
    (_empty, "part.stl: file is empty"),
    (_cut_mid_line, "part.stl: truncated ASCII STL: the file ends inside a facet (line 44)"),
    (_cut_mid_facet, "part.stl: truncated ASCII STL: the file ends inside a facet (line 40)"),
    (_no_objects, "part.3mf: the 3MF holds no objects (no <object> in its model)"),
], ids=["folder", "fifo", "symlink_loop", "dangling_symlink", "empty", "cut_mid_line",
        "cut_mid_facet", "3mf_without_objects"])
def test_the_error_says_what_the_file_is(tmp_path, capsys, make, message):
    path = make(tmp_path)
    out = tmp_path / "out.gcode"
    rc, _, err = _run(capsys, path, "--config", CONFIGS / "single.toml", "-o", out)
    assert _error_line(rc, err) == f"error: {message}"
    assert not out.exists()


def test_a_malformed_ascii_stl_names_the_line(tmp_path, capsys):
    path = _ascii(tmp_path, lambda lines: "".join(lines[:10] + ["  colour 1 0 0\n"] + lines[10:20]))
    rc, _, err = _run(capsys, path, "--config", CONFIGS / "single.toml", "-o", tmp_path / "o.gcode")
    assert _error_line(rc, err) == "error: part.stl: malformed ASCII STL: unexpected text (line 11)"


def test_loading_prints_nothing_but_the_error_line(tmp_path):
    """trimesh logs a warning for a 3MF build item without its object: it must not reach stderr."""
    path = _no_objects(tmp_path)
    assert b"<item" in zipfile.ZipFile(path).read("3D/3dmodel.model")
    r = subprocess.run([sys.executable, "-m", "mnslice.cli", str(path), "--config",
                        str(CONFIGS / "single.toml"), "-o", str(tmp_path / "o.gcode")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr == "error: part.3mf: the 3MF holds no objects (no <object> in its model)\n"


# ------------------------------------------------------------------ simulate --mesh
def test_simulate_mesh_refuses_what_the_slicer_refuses(tmp_path, capsys):
    cube = _write(tmp_path, trimesh.creation.box((10, 10, 10)), "cube.stl")
    program = tmp_path / "cube.gcode"
    assert _run(capsys, cube, "--config", CONFIGS / "single.toml", "-o", program, "-q")[0] == 0
    sphere = trimesh.creation.icosphere(3, 5.0)
    sphere.update_faces(sphere.triangles_center[:, 2] < 4.0)  # an open bowl
    bowl = _write(tmp_path, sphere, "bowl.stl")
    sliced = _error_line(*_run(capsys, bowl, "--config", CONFIGS / "single.toml",
                               "-o", tmp_path / "b.gcode")[::2])
    simulated = _error_line(*_run(capsys, "simulate", program, "--mesh", bowl, "--json")[::2])
    assert simulated == sliced
    assert "not a closed volume" in simulated

"""``--orient keep | auto | flat`` (slicer.orient, thesis 5.2.3): resting faces, the flat
choice, auto never slower than keep (times read back from both programs), the header's
transform (the deposition check against the file's mesh), a part too tall standing, bad values.
"""

from __future__ import annotations

import json

import manifold3d
import numpy as np
import pytest
import trimesh

from mnslice.analysis.timing import estimate
from mnslice.cli import main
from mnslice.config import load_config
from mnslice.gcode.reader import read_program
from mnslice.slicer import orient
from mnslice.slicer.mesh import load_part

from _paths import CONFIGS


def plate_stl(tmp_path, size=(40.0, 4.0, 30.0), name="plate.stl"):
    """A plate standing on its thin edge (``size`` x, y, z in mm)."""
    path = tmp_path / name
    trimesh.creation.box(size).export(path)
    return path


def l_bracket_stl(tmp_path):
    """An L bracket standing up: a 30 x 20 x 4 foot and a 4 x 20 x 24 leg (manifold3d union)."""
    foot = manifold3d.Manifold.cube([30.0, 20.0, 4.0])
    leg = manifold3d.Manifold.cube([4.0, 20.0, 24.0]).translate([0.0, 0.0, 4.0])
    m = (foot + leg).to_mesh()
    path = tmp_path / "bracket.stl"
    trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts)).export(path)
    return path


def small_config(tmp_path, base="square4", **print_fields):
    """A preset with a few ``[print]`` (and ``max_z``) fields changed, as a file."""
    import tomllib

    data = tomllib.loads((CONFIGS / f"{base}.toml").read_text())
    max_z = print_fields.pop("max_z", None)
    if max_z is not None:
        data["machine"]["max_z"] = max_z
    data["print"].update(print_fields)
    lines = []
    for section, values in data.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in values.items()]
    path = tmp_path / f"{base}_small.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def run(capsys, args) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def program_figures(path):
    """``(seconds, layers, transform (3, 4))`` read back from a written program."""
    prog = read_program(path)
    cfg = load_config("square4")
    return estimate(prog, cfg.machine).total, int(prog.moves.layer.max()) + 1, prog.header.transform


def test_flat_picks_the_largest_resting_face(tmp_path):
    cfg = load_config("square4")
    plate = load_part(plate_stl(tmp_path))
    cands = orient.orientations(plate, cfg)
    assert cands[0].is_keep and cands[0].height == pytest.approx(30.0)
    flat = orient.flattest(cands)
    assert flat.contact == pytest.approx(40.0 * 30.0, rel=1e-6)
    assert flat.height == pytest.approx(4.0)
    # laid, the plate's long side is along X: footprint 40 x 30
    from mnslice.slicer.mesh import reoriented

    ext = np.ptp(reoriented(plate, flat.rotation).vertices, axis=0)
    assert ext == pytest.approx([40.0, 30.0, 4.0], abs=1e-9)
    # with --rotate 30 the plate is laid the same way, then turned by 30 degrees about Z
    turned = load_part(plate_stl(tmp_path), rotate_deg=30.0)
    flat30 = orient.flattest(orient.orientations(turned, cfg, 30.0))
    back = reoriented(turned, flat30.rotation).vertices @ orient.rotation_z(30.0)
    assert np.ptp(back, axis=0) == pytest.approx([40.0, 30.0, 4.0], abs=1e-9)
    bracket = load_part(l_bracket_stl(tmp_path))
    b = orient.flattest(orient.orientations(bracket, cfg))
    # the foot's underside (30 x 20) and the leg's back (28 x 20) are the two large faces
    assert b.contact == pytest.approx(30.0 * 20.0, rel=1e-6)
    assert b.is_keep  # it already stands on it: no needless turn


def test_resting_faces_are_stable_and_turned_by_the_head_symmetry(tmp_path):
    plate = load_part(plate_stl(tmp_path))
    rests = orient.resting_rotations(plate.vertices, plate.faces)
    assert len(rests) == 6   # a box rests on each of its faces
    for r in rests:
        assert np.linalg.det(r) == pytest.approx(1.0)
    assert orient.z_turns(load_config("square4").head) == (0.0, 45.0)
    assert orient.z_turns(load_config("linear2").head) == (0.0, 90.0)
    assert orient.z_turns(load_config("single").head) == (0.0,)
    # the cheap estimate prefers the plate lying down (fewer layers, far less wall)
    cands = orient.orientations(plate, load_config("square4"))
    assert cands[1].height == pytest.approx(4.0)
    assert cands[1].estimate_s < cands[0].estimate_s


def test_auto_lays_the_plate_down_never_slower_than_keep(tmp_path, capsys):
    mesh = plate_stl(tmp_path, (16.0, 3.0, 6.0))
    cfg = small_config(tmp_path, orient_candidates=1)
    keep, auto = tmp_path / "keep.gcode", tmp_path / "auto.gcode"
    assert run(capsys, ["slice", mesh, "-c", cfg, "-o", keep, "-j", "1", "-q"])[0] == 0
    rc, out, _ = run(capsys, ["slice", mesh, "-c", cfg, "--orient", "auto", "-o", auto, "-j", "1"])
    assert rc == 0
    lines = [line for line in out.splitlines() if line.startswith("orient:")]
    assert len(lines) == 2 and lines[0].startswith("orient: keep 30 layers")
    assert sum("<- chosen" in line for line in lines) == 1 and "<- chosen" in lines[1]
    t_keep, n_keep, _ = program_figures(keep)
    t_auto, n_auto, tf = program_figures(auto)
    assert n_keep == 30 and n_auto == 15
    assert t_auto <= t_keep
    # the reported minutes are the program's own estimate
    assert f"{t_auto / 60:.1f} min <- chosen" in lines[1]
    # the header's transform takes the file's mesh into the part frame: lying, 3 mm high
    v = np.asarray(trimesh.load(mesh).vertices)
    placed = v @ tf[:, :3].T + tf[:, 3]
    assert placed[:, 2].min() == pytest.approx(0.0, abs=1e-6)
    assert placed[:, 2].max() == pytest.approx(3.0, abs=1e-6)
    assert "; mnslice:orient = auto: face" in auto.read_text()
    rc, out, _ = run(capsys, ["simulate", auto, "--mesh", mesh, "--json"])
    assert rc == 0
    sim = json.loads(out)
    assert sim["outside_share"] == 0.0 and sim["layers"] == 15


def test_auto_keeps_the_file_orientation_when_it_is_fastest(tmp_path, capsys):
    # a plate already lying: keep is timed first and wins ties; its program is the keep one
    mesh = plate_stl(tmp_path, (20.0, 14.0, 3.0))
    cfg = small_config(tmp_path, base="single", orient_candidates=1)
    keep, auto = tmp_path / "keep.gcode", tmp_path / "auto.gcode"
    assert run(capsys, ["slice", mesh, "-c", cfg, "-o", keep, "-j", "1", "-q"])[0] == 0
    assert run(capsys, ["slice", mesh, "-c", cfg, "--orient", "auto", "-o", auto, "-j", "1", "-q"])[0] == 0
    assert program_figures(auto)[0] <= program_figures(keep)[0]


def test_too_tall_standing_is_laid_down_by_auto_and_flat_refused_by_keep(tmp_path, capsys):
    mesh = plate_stl(tmp_path, (20.0, 3.0, 30.0))
    cfg = small_config(tmp_path, max_z=20.0, orient_candidates=1)
    out = tmp_path / "out.gcode"
    rc, _, err = run(capsys, ["slice", mesh, "-c", cfg, "-o", out, "-q"])
    assert rc == 2 and err.strip().count("\n") == 0 and "too tall: 30.0 mm" in err
    assert not out.exists()
    for mode in ("flat", "auto"):
        rc, stdout, _ = run(capsys, ["slice", mesh, "-c", cfg, "--orient", mode, "-o", out, "-j", "1"])
        assert rc == 0
        assert "orient: keep: part is too tall: 30.0 mm, the machine reaches 20 mm" in stdout
        assert program_figures(out)[1] == 15
    # a cube too tall every way up is refused in one line
    cube = plate_stl(tmp_path, (25.0, 25.0, 25.0), "cube.stl")
    rc, _, err = run(capsys, ["slice", cube, "-c", cfg, "--orient", "auto", "-o", out, "-q"])
    assert rc == 2 and err.strip().count("\n") == 0
    assert "fits lying on none of its resting faces" in err


@pytest.mark.parametrize("args", [
    ["slice", "{mesh}", "--orient", "sideways", "-o", "{out}"],
    ["batch", "{mesh}", "-c", "square4", "--orient", "sideways", "--out", "{dir}"],
    ["bench", "parts", "--orient", "sideways", "--out", "{dir}"],
])
def test_bad_orient_is_one_line_exit_2(tmp_path, capsys, args):
    mesh = plate_stl(tmp_path)
    filled = [a.format(mesh=mesh, out=tmp_path / "o.gcode", dir=tmp_path / "d") for a in args]
    rc, out, err = run(capsys, filled)
    assert rc == 2
    assert err.strip() == "error: --orient: 'sideways' is not one of keep, auto, flat"
    assert not (tmp_path / "o.gcode").exists() and not (tmp_path / "d").exists()


def test_config_orient_is_validated_in_one_line(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[print]\norient = "upside"\n')
    rc, _, err = run(capsys, ["slice", plate_stl(tmp_path), "-c", cfg, "-o", tmp_path / "o.gcode"])
    assert rc == 2 and err.strip().count("\n") == 0 and "print.orient" in err


def test_study_and_batch_carry_orient(tmp_path):
    from mnslice.batch import input_digest, plan_jobs
    from mnslice.partstudy import load_manifest, plan_study

    mesh = plate_stl(tmp_path)
    manifest = tmp_path / "parts.toml"
    manifest.write_text(f'[[part]]\nname = "a"\npath = "{mesh.name}"\n\n'
                        f'[[part]]\nname = "b"\npath = "{mesh.name}"\norient = "flat"\n')
    parts = load_manifest(manifest)
    _, programs = plan_study(parts, [("square4", load_config("square4"))], orient="auto")
    modes = sorted(json.loads(j.config_text)["print"]["orient"] for j in programs.values())
    assert modes == ["auto", "auto", "flat", "flat"]   # each part's preset and one-nozzle twin
    jobs = plan_jobs([mesh], [CONFIGS / "square4.toml"], tmp_path / "out", orient="flat")
    assert jobs[0].orient == "flat"
    keep_job = plan_jobs([mesh], [CONFIGS / "square4.toml"], tmp_path / "out")[0]
    cfg = load_config(CONFIGS / "square4.toml")
    flat_cfg = load_config(CONFIGS / "square4.toml", {"print": {"orient": "flat"}})
    assert input_digest(jobs[0], flat_cfg) != input_digest(keep_job, cfg)

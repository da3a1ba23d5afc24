"""Plates (issue 11): copies at the nozzle offsets and packed plates, read back from the programs."""

from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest
import shapely

from _paths import MNSLICE, MODELS, shared_model
from mnslice.analysis.platecheck import plate_check
from mnslice.analysis.simulate import simulate
from mnslice.analysis.timing import estimate
from mnslice.config import load_config, one_nozzle_config
from mnslice.errors import MnsliceError
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text
from mnslice.plates import (CopyFit, PlateError, copies_program, distinct_objects, load_sources,
                            plate_program)


def _seconds(text: str, cfg) -> float:
    return float(estimate(read_program("p.gcode", text=text), cfg.machine).time.sum())


def _plate(text: str):
    prog = read_program("plate.gcode", text=text)
    return prog, simulate(prog)


def test_square_footprint_fits_two_on_the_diagonal_not_four():
    cfg = load_config("square4")
    fit = CopyFit(shapely.box(-10, -10, 10, 10), cfg.head.offset_array(), 3.0, 90.0)
    assert fit.best(4) is None and fit.best(3) is None
    two = fit.best(2)
    assert two.count == 2 and fit.most().count == 2
    o = cfg.head.offset_array()[list(two.nozzles)]
    assert np.hypot(*(o[1] - o[0])) == pytest.approx(20 * math.sqrt(2))     # a diagonal pair
    assert 30.0 < two.u0 < 60.0                         # the platform turns the pair off the diagonal
    assert two.clearance >= 20 * math.sqrt(2) - 20 - 0.5  # within a step of the widest (8.28 at 45)
    assert "come at best 0.0 mm apart" in fit.why_not(4)


def test_linear_head_fits_copies_up_to_the_pitch():
    cfg = load_config("linear2")
    fit = CopyFit(shapely.Point(0, 0).buffer(8.0), cfg.head.offset_array(), 3.0, 90.0)
    assert fit.most().count == 2                        # 16 mm + 3 mm gap < 20 mm pitch
    fit = CopyFit(shapely.Point(0, 0).buffer(9.0), cfg.head.offset_array(), 3.0, 90.0)
    assert fit.most().count == 1                        # 18 mm + 3 mm > 20 mm


def _copies_and_single(mesh, preset, k):
    cfg = load_config(preset)
    src = load_sources(mesh, machine=cfg.machine)[0]
    res = copies_program(src, cfg, k)
    single, _, _ = slice_to_text(mesh, one_nozzle_config(cfg))
    return cfg, res, single


def _check_copies(cfg, res, single, mesh, k, ratio):
    prog, sim = _plate(res.text)
    assert len(prog.header.parts) == k
    e = prog.moves.e[:, list(res.layout.nozzles)]
    assert (e == e[:, :1]).all()                           # one E for every nozzle in use
    assert np.isclose(np.mod(prog.moves.end[:, 3], 360.0), res.layout.u0 % 360.0).all()
    t_plate, t_one = _seconds(res.text, cfg), _seconds(single, cfg)
    assert t_plate <= ratio * k * t_one
    chk = plate_check(sim, [mesh])
    one = plate_single_coverage(single, mesh)
    assert chk["outside_share"] == 0.0
    assert chk["overlap_max"] <= 0.0301
    assert chk["touching"] == [] and chk["min_distance_mm"] >= cfg.print.copy_gap - 0.05
    for part in chk["parts"]:
        assert part["coverage_min"] >= one - 0.005
    return t_plate / (k * t_one)


def plate_single_coverage(single_text, mesh) -> float:
    from mnslice.analysis.check import deposition_check

    prog = read_program("single.gcode", text=single_text)
    return deposition_check(simulate(prog), mesh)["coverage_min"]


def test_four_copies_of_a_small_cube_print_in_the_time_of_one():
    mesh = MODELS / "cube_10.stl"
    cfg, res, single = _copies_and_single(mesh, "square4", 4)
    assert res.layout.u0 == 0.0 and res.layout.count == 4
    # about one copy's time: a little under it, since each copy's skirt is pulled in to the gap
    assert _check_copies(cfg, res, single, mesh, 4, 0.27) > 0.24


@pytest.mark.slow
def test_four_copies_of_ball_a_with_square4():
    mesh = shared_model("ballA.off")
    cfg, res, single = _copies_and_single(mesh, "square4", 4)
    assert _check_copies(cfg, res, single, mesh, 4, 0.27) <= 0.27


@pytest.mark.slow
def test_two_bolts_with_linear2():
    mesh = shared_model("bolt_25x8_socket.stl")
    cfg, res, single = _copies_and_single(mesh, "linear2", 2)
    assert _check_copies(cfg, res, single, mesh, 2, 0.52) <= 0.52


def test_copies_that_do_not_fit_say_how_many_fit(tmp_path):
    out = tmp_path / "cube.gcode"
    out.write_text("old\n")
    r = subprocess.run([str(MNSLICE), str(MODELS / "sphere_20.stl"), "-c", "square4", "--copies", "4",
                        "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "4 copies do not fit: at most 2 fit" in lines[0]
    assert out.read_text() == "old\n"


def test_a_missing_part_of_a_plate_is_named(tmp_path):
    out = tmp_path / "p.gcode"
    r = subprocess.run([str(MNSLICE), "plate", str(MODELS / "cube_10.stl"), str(tmp_path / "nope.stl"),
                        "-c", "square4", "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "nope.stl" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_more_copies_than_nozzles_is_refused():
    cfg = load_config("linear2")
    src = load_sources(MODELS / "cube_10.stl", machine=cfg.machine)[0]
    with pytest.raises(PlateError, match="the head has 2 nozzles and 2 copies fit"):
        copies_program(src, cfg, 3)


def _box(tmp_path, name, size):
    import trimesh

    path = tmp_path / name
    trimesh.creation.box(extents=size).export(path)
    return path


def test_a_plate_of_different_parts_is_packed_apart_and_checked(tmp_path):
    cfg = load_config("square4")
    meshes = [_box(tmp_path, "a.stl", (8, 6, 1.0)), _box(tmp_path, "b.stl", (5, 9, 0.8)),
              _box(tmp_path, "a2.stl", (8, 6, 1.0))]
    srcs = [s for m in meshes for s in load_sources(m, machine=cfg.machine)]
    res = plate_program(srcs, cfg)
    assert "copies+" in res.report              # the two same boxes print as copies beside b
    prog, sim = _plate(res.text)
    assert [n for n, _ in prog.header.parts] == ["a.stl", "b.stl", "a2.stl"]
    chk = plate_check(sim, meshes)
    assert chk["outside_share"] < 0.001 and chk["touching"] == []
    assert chk["min_distance_mm"] >= cfg.print.copy_gap - 0.05
    assert min(p["coverage_min"] for p in chk["parts"]) > 0.9
    with pytest.raises(MnsliceError, match="no mesh given for the plate's part b.stl"):
        plate_check(sim, meshes[::2])


def test_batch_plates_writes_one_program_per_plate(tmp_path):
    r = subprocess.run([str(MNSLICE), "batch", f"{MODELS / 'cube_10.stl'}:5", "-c", "square4",
                        "--out", str(tmp_path / "b"), "--plates", "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "b" / "summary.csv").read_text().splitlines()
    assert rows[0].startswith("plate,part,copies,time_s,time_per_part_s")
    assert [ln.split(",")[2] for ln in rows[1:]] == ["4", "1"]
    t4, t1 = (float(ln.split(",")[3]) for ln in rows[1:])
    assert t4 < 1.1 * t1                                   # four copies in about one's time
    assert len(read_program(tmp_path / "b" / "plate_01.gcode").header.parts) == 4


def test_the_reader_checks_the_plate_lines():
    from mnslice.errors import GcodeError

    head = ("; mnslice:contract = 2\n; mnslice:nozzles = 1\n; mnslice:parts = {n}\n"
            "; mnslice:part = 1 a.stl 1 0 0 5 0 1 0 0 0 0 1 0\n"
            "; mnslice:part = 2 b.stl 1 0 0 -5 0 1 0 0 0 0 1 0\nG1 X0 Y0 F600\n")
    prog = read_program("p.gcode", text=head.format(n=2))
    assert [n for n, _ in prog.header.parts] == ["a.stl", "b.stl"]
    assert prog.header.parts[1][1][0, 3] == -5.0 and "part:1" not in prog.header.extra
    with pytest.raises(GcodeError, match="3 parts but 2 .; mnslice:part. lines"):
        read_program("p.gcode", text=head.format(n=3))


def _hull(tmp_path, name, points):
    import trimesh

    path = tmp_path / name
    trimesh.convex.convex_hull(np.asarray(points, float)).export(path)
    return path


def _slab(x, y, z):
    return [(sx * x / 2, sy * y / 2, z) for sx in (-1, 1) for sy in (-1, 1)]


def test_parts_alike_but_at_the_bottom_print_as_copies_layer_by_layer(tmp_path):
    from mnslice.plates import copy_blocks

    cfg = load_config("square4")
    meshes = [_hull(tmp_path, "box.stl", _slab(8, 6, 0) + _slab(8, 6, 3)),       # a box
              _hull(tmp_path, "chamfered.stl", _slab(6, 4, 0) + _slab(8, 6, 1) + _slab(8, 6, 3))]
    srcs = [s for m in meshes for s in load_sources(m, machine=cfg.machine)]
    blocks, tps = copy_blocks(srcs, cfg)
    assert [b.members for b in blocks] == [(0, 1)]
    res = plate_program(srcs, cfg)
    assert "copies+none" in res.report
    prog, sim = _plate(res.text)
    singles = [slice_to_text(m, one_nozzle_config(cfg))[0] for m in meshes]
    t_alone = sum(_seconds(t, cfg) for t in singles)
    assert _seconds(res.text, cfg) <= 0.75 * t_alone    # most layers one motion for both
    chk = plate_check(sim, meshes)
    assert chk["outside_share"] == 0.0 and chk["touching"] == []
    assert chk["overlap_max"] <= 0.0301
    for part, single, mesh in zip(chk["parts"], singles, meshes):
        assert part["coverage_min"] >= plate_single_coverage(single, mesh) - 0.005


@pytest.mark.slow
def test_pyramids_plate_against_one_after_another():
    """The five pyramid objects of pyramids.3mf at x0.5 (the labelled ones differ from the plain
    one on two layers): <= 0.75x of the five printed one after another with single."""
    cfg = load_config("square4")
    mesh = shared_model("pyramids.3mf")
    five = distinct_objects(load_sources(mesh, scale=0.5, machine=cfg.machine), "Pyramid")
    res = plate_program(five, cfg, jobs=2)
    one = one_nozzle_config(cfg)
    from mnslice.gcode.writer import program_text
    from mnslice.pipeline import plan_and_write, program_info
    from mnslice.slicer.layers import slice_part

    alone = 0.0
    for s in five:
        layers = slice_part(s.part, one.print)
        text = program_text(one, program_info(s.name, s.part, "mm", 1.0, 0.0),
                            plan_and_write(layers, one, 2), layers[-1].z)
        alone += _seconds(text, one)
    assert _seconds(res.text, cfg) <= 0.75 * alone
    chk = plate_check(_plate(res.text)[1], [mesh])
    assert chk["outside_share"] == 0.0 and chk["touching"] == [] and chk["overlap_max"] <= 0.0301


def test_a_copy_block_that_leaves_a_small_platform_is_not_tried(tmp_path):
    from mnslice.config import config_from_dict

    data = load_config("square4").model_dump()
    data["machine"]["platform_radius"] = 22.0
    cfg = config_from_dict(data, "square4")
    meshes = [_hull(tmp_path, "box.stl", _slab(8, 6, 0) + _slab(8, 6, 1)),
              _hull(tmp_path, "box2.stl", _slab(8, 6, 0) + _slab(8, 6, 1)),
              _hull(tmp_path, "other.stl", _slab(5, 5, 0) + _slab(5, 5, 1))]
    srcs = [s for m in meshes for s in load_sources(m, machine=cfg.machine)]
    res = plate_program(srcs, cfg)       # the block beside the rest would leave the platform
    assert "copies+" not in res.report
    chk = plate_check(_plate(res.text)[1], meshes)
    assert chk["outside_share"] == 0.0 and chk["touching"] == []

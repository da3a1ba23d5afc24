"""`mnslice convert`: reading other slicers' programs, recovering their layers, re-planning them.

The fixtures in ``tests/data/convert`` (PrusaSlicer and Slic3r 1.3 programs of the 10 mm cube cut
to their first layers, and a Cura one written by hand in Cura's comment format) test the parser
without slicers; the real-slicer tests make their programs with prusa-slicer / slic3r and skip
when those are not installed.
"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from _paths import MODELS, MNSLICE, shared_model

from mnslice.analysis.stats import summarize
from mnslice.config import load_config
from mnslice.convert import convert_program, read_source
from mnslice.convert.reference import slicer_binary, slicer_command
from mnslice.convert.run import RecoveredLayers, _centre, conversion_config
from mnslice.errors import GcodeError
from mnslice.features import Feature
from mnslice.gcode.reader import read_program
from mnslice.slicer.mesh import load_part

DATA = Path(__file__).parent / "data" / "convert"
FIXTURES = {"prusaslicer": DATA / "prusa_cube10_4layers.gcode",
            "slic3r": DATA / "slic3r_cube10_4layers.gcode",
            "cura": DATA / "cura_cube10_3layers.gcode"}


def _recovered(path: Path, preset: str = "linear2"):
    src = read_source(path)
    cfg = conversion_config(load_config(preset), src)
    layers = RecoveredLayers(src, cfg, _centre(src))
    return src, cfg, [layers.recovered(k) for k in range(len(src.layers))]


@pytest.mark.parametrize("flavor", sorted(FIXTURES))
def test_fixture_layers_recover_nested_loops_and_fill(flavor):
    src, cfg, recs = _recovered(FIXTURES[flavor])
    assert src.flavor == flavor
    assert len(src.layers) == (3 if flavor == "cura" else 4)
    w = cfg.print.line_width
    for rec in recs:
        loops = rec.regions.loops
        depths = sorted(lp.depth for lp in loops)
        assert depths == list(range(len(depths))) and len(depths) >= 2, depths
        assert not any(lp.is_hole for lp in loops)
        outer = loops[0].points
        # the external loop of the 10 mm cube runs w/2 inside its 10 mm outline
        span = outer.max(axis=0) - outer.min(axis=0)
        assert np.all((span > 9.4) & (span < 9.7)), span
        area = rec.regions.solid.area + rec.regions.sparse.area
        inner = loops[-1].points
        inner_box = np.prod(inner.max(axis=0) - inner.min(axis=0) - w)
        assert area == pytest.approx(inner_box, rel=0.08)      # inside the innermost bead
        assert len(rec.replanned) > 0


@pytest.mark.parametrize("flavor", sorted(FIXTURES))
def test_fixture_conversion_reads_back_inside_and_balanced(flavor, tmp_path):
    cfg = load_config("linear2")
    res = convert_program(FIXTURES[flavor], cfg)
    out = tmp_path / "out.gcode"
    out.write_text(res.text)
    part = load_part(MODELS / "cube_10.stl")
    s = summarize(out, mesh=part, machine=res.cfg.machine)
    assert s["retract_balance_ok"], s["violations"]
    assert s["outside_share"] <= 0.001
    assert s["layers"] == len(res.source.layers)
    prog = read_program(out)
    assert prog.header.source == FIXTURES[flavor].name
    assert np.allclose(prog.header.transform[:2, 3], [-100.0, -100.0], atol=0.3)
    # filament volume: on the layers the source lays solid, re-planned and kept beads lay what
    # the source laid (a sparse layer is filled at our own density)
    src = res.source
    _, _, recs = _recovered(FIXTURES[flavor])
    mv = prog.moves
    solid = [k for k, rec in enumerate(recs)
             if rec.regions.sparse.area == 0 and rec.regions.solid.area > 0]
    assert solid
    for k in solid:
        src_mm3 = src.e[src.layer == k].sum() * src.filament_area
        ours_mm3 = mv.e[mv.layer == k].sum() * res.cfg.filament_area
        assert ours_mm3 == pytest.approx(src_mm3, rel=0.05), k


def test_cura_fixture_solid_and_sparse_layers():
    _, _, recs = _recovered(FIXTURES["cura"])
    assert [r.regions.solid.area > 0 for r in recs] == [True, True, False]
    assert [r.regions.sparse.area > 0 for r in recs] == [False, False, True]


BAD = {
    "tools": ("T1\n", "several tools"),
    "colon": ("G1 X1 Y1 E0.1:0.1\n", "several extruders"),
    "relative": ("G91\nG1 X1 Y1 E0.1\nG90\n", "relative"),
}


def _run(*args):
    return subprocess.run([str(MNSLICE), *map(str, args)], capture_output=True, text=True)


@pytest.mark.parametrize("case", sorted(BAD) + ["no_layers", "cut_short"])
def test_bad_programs_refused_in_one_line(case, tmp_path):
    text = FIXTURES["prusaslicer"].read_text()
    if case in BAD:
        cut = text.index(";LAYER_CHANGE", text.index(";LAYER_CHANGE") + 1)
        text = text[:cut] + BAD[case][0] + text[cut:]
        word = BAD[case][1]
    elif case == "no_layers":
        text, word = text.replace(";LAYER_CHANGE", ";"), "layer markers"
    else:
        text, word = text[: len(text) * 2 // 3], "cut short"
    src = tmp_path / "bad.gcode"
    src.write_text(text)
    out = tmp_path / "out.gcode"
    r = _run("convert", src, "-c", "linear2", "-o", out)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and word in lines[0], r.stderr
    assert not out.exists()
    with pytest.raises(GcodeError):
        read_source(src)


def test_cli_converts_with_mesh_check(tmp_path):
    out = tmp_path / "c.gcode"
    r = _run("convert", FIXTURES["cura"], "-c", "square4", "-o", out, "--mesh",
             MODELS / "cube_10.stl", "-j", "1")
    assert r.returncode == 0, r.stderr
    assert "outside share: 0.000 %" in r.stdout
    assert out.is_file()


# ----------------------------------------------------------------------------- real slicers
def _source(flavor: str, mesh: Path, tmp_path: Path, cfg, scale: float = 1.0) -> Path:
    if slicer_binary(flavor) is None:
        pytest.skip(f"{flavor} is not installed (apt-get install prusa-slicer slic3r)")
    out = tmp_path / f"src_{flavor}.gcode"
    subprocess.run(slicer_command(flavor, mesh, out, cfg, scale), check=True, capture_output=True)
    return out


def _check_converted(flavor, mesh, preset, tmp_path, scale=1.0, units="mm"):
    cfg = load_config(preset)
    src = _source(flavor, mesh, tmp_path, cfg, scale)
    res = convert_program(src, cfg, jobs=2)
    prog = read_program("c.gcode", text=res.text)
    part = load_part(mesh, units=units)
    s = summarize("c.gcode", mesh=part, machine=res.cfg.machine, program=prog)
    assert s["retract_balance_ok"], s["violations"]
    assert s["outside_share"] <= 0.001
    # the re-planned beads of nozzles 2.. have the header's flow exactly
    from mnslice.analysis.simulate import simulate

    dep = simulate(prog).deposits
    hdr = prog.header
    heights = np.array([L[2] for L in prog.layers])
    sel = (dep.nozzle > 0) & (dep.length > 0.05)
    if sel.any():
        ratio = dep.e[sel] / dep.length[sel] / (
            hdr.line_width * heights[dep.layer[sel]] / (math.pi * (hdr.filament_diameter / 2) ** 2))
        assert np.abs(ratio - 1).max() <= 0.01
    assert s["time_s"] <= 1.0 * res.source.time_s   # never slower than the source here
    return s, res


def test_prusaslicer_cube_converted_linear2(tmp_path):
    _check_converted("prusaslicer", MODELS / "cube_10.stl", "linear2", tmp_path)


def test_slic3r_cube_converted_square4(tmp_path):
    _check_converted("slic3r", MODELS / "cube_10.stl", "square4", tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["linear2", "triangle3", "square4"])
@pytest.mark.parametrize("flavor", ["prusaslicer", "slic3r"])
@pytest.mark.parametrize("model", ["square_100", "bolt", "torus"])
def test_real_programs_converted(model, flavor, preset, tmp_path):
    if model == "square_100":
        mesh, scale, units = MODELS / "square_100.stl", 1.0, "mm"
    elif model == "bolt":
        mesh, scale, units = shared_model("bolt_25x8_socket.stl"), 1.0, "mm"
    else:
        mesh, scale, units = shared_model("torus.STL"), 25.4, "inch"
    _check_converted(flavor, mesh, preset, tmp_path, scale, units)


def test_loops_of_different_lengths_nest_into_island_and_hole():
    from mnslice.convert.recover import _loops

    sq = lambda r: np.array([[-r, -r], [r, -r], [r, r], [-r, r]], float)
    octagon = lambda r: r * np.column_stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)])
    w = 0.45
    rings = [sq(10.0), sq(10.0 - w), octagon(3.0), octagon(3.0 + w)]
    loops, outer, holes, used = _loops(rings, np.array([True, False, True, False]), w, 4)
    assert used.all() and len(outer) == 1 and len(holes) == 1
    got = sorted((lp.depth, lp.is_hole, len(lp.points)) for lp in loops)
    assert got == [(0, False, 4), (0, True, 8), (1, False, 4), (1, True, 8)]
    for lp in loops:   # islands CCW, holes CW
        x, y = lp.points.T
        assert (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0) == (not lp.is_hole)


@pytest.mark.slow
def test_prusaslicer_ring_converted_square4(tmp_path):
    s, res = _check_converted("prusaslicer", MODELS / "ring.stl", "square4", tmp_path)
    assert s["concurrency"] > 1.0          # the re-planned layers share the work


def test_conversion_byte_identical_for_any_jobs_and_thesis_strategy():
    cfg = load_config("square4")
    one = convert_program(FIXTURES["slic3r"], cfg, strategy="thesis", jobs=1).text
    two = convert_program(FIXTURES["slic3r"], cfg, strategy="thesis", jobs=2).text
    assert one == two
    prog = read_program("t.gcode", text=one)
    assert prog.header.extra.get("strategy") == "thesis"
    s = summarize("t.gcode", program=prog)
    assert s["retract_balance_ok"] and s["layers"] == 4


def _source_coverage(src_path: Path, mesh: Path, res) -> dict:
    """Per layer coverage of the source program itself against ``mesh`` placed in its frame."""
    import trimesh

    part = load_part(mesh)
    centre = -res.transform[:2, 3]
    at_source = trimesh.Trimesh(part.vertices + [centre[0], centre[1], 0.0], part.faces, process=False)
    s = summarize(src_path, mesh=at_source)
    return {r["layer"]: r["coverage"] for r in s["check_per_layer"] if r["solid"]}


@pytest.mark.slow
def test_prusaslicer_bridges_replanned_at_our_width_cover_as_the_source(tmp_path):
    """The source's bridges (wider beads than the contract width) are re-planned at our width:
    every solid layer covers within 1 point of the source's own coverage (kept bridges read
    back at the header width left 8 points of gaps), and every bead there has the header's
    flow. The step's two bridged layers (22 and 47) bridge over the sparse infill below
    (PrusaSlicer's internal bridges): they are solid infill, as mnslice lays over its own
    sparse layers (``recover._over_sparse``; a bridge over a void stays one)."""
    from mnslice.analysis.simulate import simulate

    cfg = load_config("linear2")
    mesh = MODELS / "overhang_step.stl"
    src = _source("prusaslicer", mesh, tmp_path, cfg)
    res = convert_program(src, cfg, jobs=1)
    prog = read_program("c.gcode", text=res.text)
    s = summarize("c.gcode", mesh=load_part(mesh), machine=res.cfg.machine, program=prog)
    assert s["outside_share"] <= 0.001 and s["retract_balance_ok"]
    ours = {r["layer"]: r["coverage"] for r in s["check_per_layer"] if r["solid"]}
    theirs = _source_coverage(src, mesh, res)
    bridged = sorted(set(res.source.layer[res.source.feature == int(Feature.BRIDGE_INFILL)].tolist()))
    assert any(k in ours for k in bridged)   # a solid layer bridged (layer 47 of 50)
    drops = {k: theirs[k] - ours[k] for k in theirs if k in ours}
    assert max(drops.values()) <= 0.01, drops
    dep = simulate(prog).deposits
    hdr = prog.header
    assert not (dep.feature == prog.feature_names.index("Bridge infill")).any()
    sel = (dep.feature == prog.feature_names.index("Solid infill")) & (dep.length > 0.05) & \
        np.isin(dep.layer, bridged)
    assert set(np.unique(dep.layer[sel]).tolist()) == set(bridged)
    h = np.array([L[2] for L in prog.layers])[dep.layer[sel]]
    ratio = dep.e[sel] / dep.length[sel] / (hdr.line_width * h / (math.pi * (hdr.filament_diameter / 2) ** 2))
    assert np.abs(ratio - 1).max() <= 0.01


@pytest.mark.parametrize("flavor", sorted(FIXTURES))
def test_loops_at_the_contract_placement_inside_the_source_outline(flavor):
    """PrusaSlicer / Slic3r lay the 10 mm cube's external loop half their nominal 0.45 mm width
    inside its outline (a 9.55 mm span); the recovered section is the cube's outline and the
    re-planned external loop lies w / 2 inside it (w the contract width, 0.407 mm), as mnslice
    lays its own; Cura's line width is its spacing already."""
    _, cfg, recs = _recovered(FIXTURES[flavor])
    w = cfg.print.line_width
    for rec in recs:
        lo, hi = np.reshape(rec.regions.layer.region.bounds, (2, 2))
        assert np.allclose(lo, -5.0, atol=0.005) and np.allclose(hi, 5.0, atol=0.005), (lo, hi)
        outer = rec.regions.loops[0].points
        assert np.allclose(outer.max(axis=0) - outer.min(axis=0), 10.0 - w, atol=0.005)


def test_slic3r_bridge_flow_roles():
    from mnslice.convert.source import _slic3r_roles

    text = ("G1 X1 Y1 E0.1 ; infill (bridge)\nG1 X2 Y1 E0.1 ; perimeter (bridge)\n"
            "G1 X3 Y1 E0.1 ; perimeter\n")
    roles = _slic3r_roles(text)
    assert roles == {1: int(Feature.BRIDGE_INFILL), 2: int(Feature.OVERHANG_PERIMETER),
                     3: int(Feature.PERIMETER)}



def test_slic3r_layer_changes_read_as_layers_and_checked_against_the_mesh():
    """The reader takes Slic3r 1.3's ``G1 Z.. ; move to next layer (N)`` as its layer changes
    (``simulate --mesh`` checks its layers); the converter reads the same layers."""
    import trimesh

    prog = read_program(FIXTURES["slic3r"])
    assert [L[0] for L in prog.layers] == [0, 1, 2, 3]
    assert np.allclose([L[1] for L in prog.layers], [0.2, 0.4, 0.6, 0.8])
    assert np.allclose([L[2] for L in prog.layers], 0.2)
    src = read_source(FIXTURES["slic3r"])
    assert src.layers == prog.layers
    part = load_part(MODELS / "cube_10.stl")
    centre = _centre(src)
    cube = trimesh.Trimesh(part.vertices + [centre[0], centre[1], 0.0], part.faces, process=False)
    s = summarize(FIXTURES["slic3r"], mesh=cube)
    cov = [r["coverage"] for r in s["check_per_layer"]]
    assert len(cov) == 4 and min(cov[:3]) > 0.95, cov   # layers 0-2 solid (bottom skin)


# ----------------------------------------------------------------------------- bench rip --source slic3r
def test_rip_study_on_slic3r_programs_converted(tmp_path):
    """``bench rip --source slic3r``: Slic3r 1.3's first layer of the 25 mm square converted
    with the thesis strategy for 2 nozzles reads back with about the thesis' Rip (2.97) and a
    first-layer time below the source's own."""
    from mnslice.ripstudy import CONFIGS, MODELS as SQUARES, RipJob, run_rip_job

    if slicer_binary("slic3r") is None:
        pytest.skip("slic3r is not installed (apt-get install slic3r)")
    job = RipJob(25, 2, "thesis", ("first_layer",), str(SQUARES / "square_25.stl"),
                 str(CONFIGS / "linear2.toml"), source="slic3r")
    (row,) = run_rip_job(job)
    assert row["source"] == "slic3r" and row["layers"] == 1
    assert row["rip_head"] == pytest.approx(2.97, rel=0.15)
    assert 0 < row["time_naive_s"] < 1.6 * 60          # Table 6: 1.74 min


def test_rip_study_source_refused_in_one_line(monkeypatch):
    r = _run("bench", "rip", "--source", "cura", "--sizes", "25", "--out", "/nonexistent/x")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--source" in r.stderr, r.stderr
    import mnslice.convert.reference as reference
    from mnslice.errors import ConfigError
    from mnslice.ripstudy import plan_study

    monkeypatch.setattr(reference.shutil, "which", lambda name: None)
    with pytest.raises(ConfigError, match="slic3r is not installed"):
        plan_study((25,), sources=("slic3r",))


@pytest.mark.slow
def test_prusaslicer_solid_and_sparse_of_one_fill_area_kept_apart(tmp_path):
    """PrusaSlicer's solid bands along a sphere's sloping walls share one fill area with its
    sparse infill: the conversion lays solid only where the source did (the solid infill's
    length within 10 % of the source's; the whole area solid laid 64 % more)."""
    from mnslice.analysis.simulate import simulate

    cfg = load_config("linear2")
    src = _source("prusaslicer", MODELS / "sphere_20.stl", tmp_path, cfg)
    res = convert_program(src, cfg, jobs=1)
    s = res.source
    solid_roles = [int(Feature.SOLID_INFILL), int(Feature.TOP_SOLID_INFILL)]
    theirs = np.hypot(*(s.b - s.a).T)[np.isin(s.feature, solid_roles)].sum()
    prog = read_program("c.gcode", text=res.text)
    dep = simulate(prog).deposits
    ids = [prog.feature_names.index(f) for f in ("Solid infill", "Top solid infill")]
    ours = dep.length[np.isin(dep.feature, ids)].sum()
    assert ours == pytest.approx(theirs, rel=0.10)


def test_prusaslicer_verbose_layer_comments_are_not_extra_layers():
    """PrusaSlicer's ``--gcode-comments`` programs say ``; move to next layer (N)`` after their
    ``;LAYER_CHANGE``: one layer each, as without the comments."""
    text = "".join(f";LAYER_CHANGE\n;Z:{z:.1f}\n;HEIGHT:0.2\nG1 Z{z:.1f} F7800 ; move to next layer ({k})\n"
                   f"G1 X{k + 1} Y1 F600\nG1 X{k + 2} Y1 E0.1\n" for k, z in enumerate((0.2, 0.4)))
    prog = read_program("p.gcode", text="M83\n" + text)
    assert [L[:2] for L in prog.layers] == [(0, 0.2), (1, 0.4)]
    assert (prog.moves.layer[prog.moves.e[:, 0] > 0] == [0, 1]).all()

"""Issue 10: narrow straight islands (a machined box's 2.4 mm walls) laid as ``Thin wall``
lines along them by pairs of nozzles (``planner/strips.py``), read back from written programs."""

from __future__ import annotations

import manifold3d as m3d
import numpy as np
import pytest
import shapely
import trimesh

from mnslice.analysis.check import deposition_check
from mnslice.analysis.simulate import bead_widths, simulate
from mnslice.analysis.timing import estimate
from mnslice.config import load_config
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text
from mnslice.planner.strips import strip_angle

from _paths import CONFIGS
from _progs import plan_program

W = 0.45


def test_strips_are_narrow_straight_islands():
    strip = shapely.box(0.0, 0.0, 60.0, 2.4)
    assert strip_angle(strip, W, 2) == pytest.approx(0.0, abs=1e-6)
    turned = shapely.affinity.rotate(strip, 30.0)
    assert strip_angle(turned, W, 2) == pytest.approx(30.0, abs=1e-6)
    assert strip_angle(shapely.box(0.0, 0.0, 60.0, 5.0), W, 2) is None      # room for infill
    assert strip_angle(shapely.box(0.0, 0.0, 10.0, 2.4), W, 2) is None      # short
    ell = shapely.union_all([strip, shapely.box(0.0, 0.0, 2.4, 30.0)])
    assert strip_angle(ell, W, 2) is None                                    # not straight
    ring = shapely.box(0.0, 0.0, 60.0, 2.4).difference(shapely.box(10.0, 1.0, 20.0, 1.4))
    assert strip_angle(ring, W, 2) is None                                   # a hole


def _walls(tmp_path, height: float = 1.2):
    walls = [m3d.Manifold.cube([60.0, 2.4, height]).translate([-30.0, 18.0, 0.0]),
             m3d.Manifold.cube([60.0, 2.4, height]).translate([-30.0, -20.4, 0.0]),
             m3d.Manifold.cube([2.4, 34.0, height]).translate([-29.0, -17.0, 0.0])]
    mesh = (walls[0] + walls[1] + walls[2]).to_mesh()
    path = tmp_path / "walls.stl"
    trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)).export(path)
    return path


def _read_back(stl, preset: str, strips: bool):
    cfg = load_config(CONFIGS / f"{preset}.toml", {"print": {"strip_walls": strips}})
    text, _, _ = slice_to_text(stl, cfg)
    program = read_program(stl.name + ".gcode", text=text)
    sim = simulate(program)
    return text, program, sim, deposition_check(sim, stl), estimate(program).total


@pytest.mark.parametrize("preset", ["square4"])
def test_strip_walls_are_laid_by_pairs_and_tile_the_walls(tmp_path, preset):
    stl = _walls(tmp_path)
    _, _, _, _, loops_s = _read_back(stl, preset, False)
    _, program, sim, chk, strips_s = _read_back(stl, preset, True)
    assert strips_s < 0.9 * loops_s, (strips_s, loops_s)
    dep = sim.deposits
    thin = dep.feature == program.feature_names.index("Thin wall")
    skirt = dep.feature == program.feature_names.index("Skirt/Brim")
    assert dep.length[thin].sum() > 0.7 * dep.length[~skirt].sum()   # the 34 mm wall keeps its loops
    # two nozzles lay the walls' lines together: both deposit on the same moves
    per_move = np.bincount(dep.move[thin], minlength=len(program.moves))
    together = thin & (per_move[dep.move] == 2)
    # 60 mm lines, the partner 20 mm behind, the fifth line alone: 160 of 300 mm together
    assert dep.length[together].sum() >= 0.45 * dep.length[thin].sum()
    feeds = np.round(program.moves.feed[dep.move[thin & (dep.layer > 0)]] / 60.0)
    assert 30.0 in feeds and set(np.unique(feeds).tolist()) <= {30.0, 40.0}  # edge / inner
    widths = bead_widths(program, dep)[thin]
    # four lines (two pairs) or five tile 2.4 mm
    assert np.allclose(widths, 2.4 / 4, atol=0.01) or np.allclose(widths, 2.4 / 5, atol=0.01)
    for r in chk["per_layer"]:
        assert r["coverage"] >= 0.98, (r["layer"], r["coverage"])
        assert r["overlap"] <= 0.01, (r["layer"], r["overlap"])
    assert chk["outside_share"] <= 0.001 and chk["flow_error_max"] <= 0.01


def test_a_strips_edge_lines_go_together_and_its_inner_lines_faster(tmp_path):
    # four lines: the pair 3 lines apart lays both edge lines at the external perimeter's
    # 30 mm/s, then a pair lays the two inner ones at the perimeters' 40 mm/s (a pair laying an
    # edge line and an inner one would run at 30 mm/s twice)
    stl = _walls(tmp_path)
    _, program, sim, chk, _ = _read_back(stl, "square4", True)
    dep = sim.deposits
    thin = (dep.feature == program.feature_names.index("Thin wall")) & (dep.layer > 0)
    per_move = np.bincount(dep.move[thin], minlength=len(program.moves))
    together = thin & (per_move[dep.move] == 2)
    feeds = np.round(program.moves.feed[dep.move] / 60.0)
    fast = together & (feeds == 40.0)
    assert dep.length[fast].sum() >= 0.3 * dep.length[together].sum()
    # nozzle b of the fast pass 0.6 mm beside a: the inner lines; the edge pair 1.8 mm apart
    assert chk["coverage_min"] >= 0.98 and chk["overlap_max"] <= 0.01
    assert chk["outside_share"] <= 0.001 and chk["flow_error_max"] <= 0.01


@pytest.mark.parametrize("preset", ["single", "linear2"])
def test_strip_walls_never_cost_time(tmp_path, preset):
    # one nozzle, or linear2 whose loops pair their own opposite sides (planner.pairs): the
    # lines are kept only where they save time, and the walls stay covered
    stl = _walls(tmp_path)
    _, _, _, _, loops_s = _read_back(stl, preset, False)
    _, program, sim, chk, strips_s = _read_back(stl, preset, True)
    assert strips_s <= loops_s + 1e-6
    thin = sim.deposits.feature == program.feature_names.index("Thin wall")
    speeds = program.moves.feed[sim.deposits.move[thin]] / 60.0
    assert set(np.round(np.unique(speeds)).tolist()) <= {20.0, 30.0, 40.0}   # first layer, edge, inner
    assert chk["coverage_min"] >= 0.98 and chk["overlap_max"] <= 0.01
    assert chk["outside_share"] <= 0.001 and chk["flow_error_max"] <= 0.01


def test_strip_line_counts_keep_the_widths_near_the_line_width():
    from mnslice.planner.strips import strip_counts
    assert strip_counts(2.4, W) == [4, 5]        # 0.6 and 0.48 mm lines
    assert strip_counts(2.7, W) == [5, 6]
    for across in (1.2, 1.5, 2.4, 2.7):
        for k in strip_counts(across, W):
            assert 0.9 * W - 1e-9 <= across / k <= 1.35 * W + 1e-9


def _strip_layer_program(cfg, region, in_turn: bool):
    """One layer of ``region`` (strip islands) planned by the planner (``in_turn``: its own
    order of the strips; else the islands' order), written and read back: ``(seconds,
    simulation, the strips' y in the order laid)``."""
    from mnslice.planner.plan import LayerPlanner
    from mnslice.slicer.model import Layer
    from mnslice.slicer.regions import make_regions

    layers = [Layer(index=i, z=0.2 * (i + 1), height=0.2, region=region) for i in range(10)]
    reg = make_regions(layers, cfg.print, 5, 6)[0]
    planner = LayerPlanner(cfg)
    if not in_turn:
        planner._strips_in_turn = lambda strips, after: strips
    plan = planner.plan(reg)
    prog = plan_program(cfg, plan, "strips")
    ys = []
    for p in plan.passes:
        y = round(float(p.origin[1]) / 20.0) * 20
        if not ys or ys[-1] != y:
            ys.append(y)
    return estimate(prog).total, simulate(prog), ys


def test_strip_islands_are_laid_nearest_first():
    """Three 140 mm walls four lines wide, the islands in the order y = -40, 40, 0: the
    planner lays them bottom, middle, top (``LayerPlanner._strips_in_turn``: nearest first,
    each reversed where its end is the nearer; a machined box's walls), faster by the
    estimate of the program read back than in the islands' order, every line laid once."""
    cfg = load_config(CONFIGS / "square4.toml")
    w = 4 * cfg.print.line_width
    region = shapely.MultiPolygon([shapely.box(-70, y, 70, y + w) for y in (-40.0, 40.0, 0.0)])
    t, sim, ys = _strip_layer_program(cfg, region, True)
    t0, sim0, ys0 = _strip_layer_program(cfg, region, False)
    assert ys0 == [-40, 40, 0] and ys == [-40, 0, 40]
    assert t < t0 - 0.2
    assert float(sim.deposited_mm.sum()) == pytest.approx(float(sim0.deposited_mm.sum()), rel=1e-6)
    lines = float(sim.deposited_mm.sum()) / (3 * 140.0)       # lines per wall (their widths
    assert lines == pytest.approx(round(lines), abs=0.05) and 3 <= round(lines) <= 4   # tile it)
    assert not [v for v in sim.violations if v["kind"] != "unbalanced_end"]

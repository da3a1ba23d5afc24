"""Arc infill (planner/arcs.py): a ring round the platform axis filled with arcs that nozzle
pairs lay while the head stands and the platform turns (fixed_top laid flat is such a ring).

The geometry tests judge the arcs against their area; the program test slices a notched ring,
reads the written program back and checks that its infill turns U alone with two nozzles
depositing, that every bead lies in the part (the deposition check), and that it is faster
than the same part planned without arcs (the straight plan the arcs must beat).
"""

from __future__ import annotations

import json
import math

import manifold3d
import numpy as np
import pytest
import shapely
import trimesh

from mnslice.analysis.moves import moving_mask, turning_mask
from mnslice.analysis.timing import estimate
from mnslice.config import load_config
from mnslice.features import Feature
from mnslice.frames import nozzle_part_positions
from mnslice.gcode.reader import read_program
from mnslice.planner import plan as plan_module
from mnslice.planner.arcs import (_covering_turn, around_axis, arc_passes, circle_pieces,
                                  pair_position, sweep_lines)
from mnslice.planner.plan import make_head
from mnslice.cli import main

from test_orient import small_config

W = 0.45


def _annulus(r_in=40.0, r_out=48.0, notches=0, notch_r=2.5):
    """An annulus about the origin, ``notches`` round notches cut into its outer edge."""
    ring = shapely.Point(0, 0).buffer(r_out, 256).difference(shapely.Point(0, 0).buffer(r_in, 256))
    for k in range(notches):
        a = 2 * math.pi * k / max(notches, 1)
        ring = ring.difference(shapely.Point(r_out * math.cos(a), r_out * math.sin(a)).buffer(notch_r, 64))
    return shapely.MultiPolygon([ring]) if ring.geom_type == "Polygon" else ring


def test_around_axis_takes_rings_round_the_axis_only():
    assert around_axis(_annulus()) == pytest.approx((40.0, 48.0), abs=0.01)
    assert around_axis(shapely.Point(0, 0).buffer(30.0)) is None            # a disc: the axis inside
    assert around_axis(shapely.Point(60, 0).buffer(5.0)) is None            # far off the axis
    assert around_axis(_annulus(10.0, 48.0)) is None                        # too wide a ring


def test_circle_pieces_are_the_circle_inside_the_area():
    area = _annulus(notches=8)
    for r in (41.0, 46.5, 47.9):
        pieces = circle_pieces(area, [r])[0]
        t = np.concatenate([np.linspace(lo, hi, 50)[1:-1] for lo, hi in pieces])
        assert shapely.contains_xy(area, r * np.cos(t), r * np.sin(t)).all()
        laid = float((pieces[:, 1] - pieces[:, 0]).sum()) * r
        circle = shapely.LineString(np.column_stack([r * np.cos(np.linspace(0, 2 * math.pi, 4001)),
                                                     r * np.sin(np.linspace(0, 2 * math.pi, 4001))]))
        assert laid == pytest.approx(circle.intersection(area).length, rel=1e-3)
    assert len(circle_pieces(area, [46.5])[0]) == 8                         # one piece between notches
    whole = circle_pieces(area, [41.0])[0]
    assert len(whole) == 1 and whole[0, 1] - whole[0, 0] == pytest.approx(2 * math.pi)


def test_covering_turn_is_the_circle_less_its_largest_free_stretch():
    tau = 2 * math.pi
    lo, hi = np.array([0.1, 0.5, 3.0]), np.array([0.2, 0.6, 3.5])
    assert _covering_turn(lo, hi) == pytest.approx((0.1, 3.5))             # free: 3.5 .. 0.1 + turn
    # a piece past a whole turn covers the first ones (and the free stretch between them)
    lo, hi = np.array([0.1, 0.5, 6.0]), np.array([0.2, 0.6, 6.9])
    assert _covering_turn(lo, hi) == pytest.approx((6.0, 6.9))
    lo, hi = np.array([0.1, 0.5, 6.0]), np.array([0.2, 0.6, 6.5])
    assert _covering_turn(lo, hi) == pytest.approx((6.0, 0.6 + tau))
    lo, hi = np.array([0.0, 3.0]), np.array([3.2, 6.5])
    u0, u1 = _covering_turn(lo, hi)
    assert u1 - u0 == pytest.approx(tau)


def test_pair_position_puts_both_nozzles_on_their_radii():
    o = load_config("square4").head.offset_array()
    for a, b, ra, rb in ((0, 1, 45.0, 47.25), (0, 3, 47.25, 42.75), (0, 2, 44.0, 50.0)):
        p = pair_position(o, a, b, ra, rb)
        assert np.hypot(*(p + o[a])) == pytest.approx(ra) and np.hypot(*(p + o[b])) == pytest.approx(rb)
    assert pair_position(o, 0, 1, 40.0, 70.0) is None                     # 30 mm apart: no 20 mm pair


def test_arc_passes_lay_the_ring_in_pairs_inside_it():
    cfg = load_config("square4")
    head = make_head(cfg)
    area = _annulus(notches=12)
    spacing = W / 0.2
    passes = arc_passes(area, Feature.INTERNAL_INFILL, spacing, False, head, cfg, 60.0, 0.0)
    assert passes and all(len(p.nozzles) == 2 for p in passes)
    for p in passes:
        assert np.ptp(p.xy, axis=0).max() == 0.0                            # the head stands
        assert np.all(np.diff(p.u_path) > 0) or np.all(np.diff(p.u_path) < 0)
        assert abs(p.u_path[-1] - p.u_path[0]) <= 360.0 + 1e-9
    lines = [ln for p in passes for ln in sweep_lines(p, head.offsets)]
    laid = shapely.multilinestrings([shapely.linestrings(ln) for ln in lines])
    inside = shapely.buffer(area, 1e-3)
    assert shapely.length(shapely.difference(laid, inside)) < 1e-6          # nothing outside
    # every arc once: the centre lines' length is the E each nozzle gets, on the grid radii
    assert sum(p.e_mm.sum() for p in passes) == pytest.approx(shapely.length(laid), rel=2e-3)
    radii = np.unique(np.round(np.hypot(*np.vstack(lines).T), 2))
    assert np.allclose(radii / spacing, np.round(radii / spacing), atol=1e-2)
    # the solid arcs tile the ring: no two closer than the line width
    solid = arc_passes(area, Feature.SOLID_INFILL, W, True, head, cfg, 40.0, 0.0)
    r = np.unique(np.round([np.hypot(*ln[0]) for p in solid for ln in sweep_lines(p, head.offsets)], 3))
    assert np.diff(r).min() == pytest.approx(W, abs=2e-3) and np.diff(r).max() == pytest.approx(W, abs=2e-3)
    assert r[0] - W / 2 - 40.0 == pytest.approx(48.0 - (r[-1] + W / 2), abs=0.03)   # centred
    assert 40.0 < r[0] - W / 2 + 1e-3 and r[-1] + W / 2 < 48.0 + 1e-3


def _ring_stl(tmp_path):
    """A 96 mm ring with 8 mm walls and 12 notches, 1.2 mm tall (manifold3d)."""
    outer = manifold3d.Manifold.cylinder(1.2, 48.0, 48.0, 256)
    inner = manifold3d.Manifold.cylinder(1.2, 40.0, 40.0, 256)
    ring = outer - inner
    for k in range(12):
        a = 2 * math.pi * k / 12
        ring = ring - manifold3d.Manifold.cylinder(1.2, 2.5, 2.5, 48).translate(
            [48.0 * math.cos(a), 48.0 * math.sin(a), 0.0])
    m = ring.to_mesh()
    path = tmp_path / "notched_ring.stl"
    trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts)).export(path)
    return path


@pytest.mark.slow
def test_notched_ring_infill_in_arcs_is_faster_and_inside(tmp_path, capsys, monkeypatch):
    mesh = _ring_stl(tmp_path)
    cfg = small_config(tmp_path, layer_height=0.4, first_layer_height=0.4, top_solid_layers=1,
                       bottom_solid_layers=1)
    arcs, straight = tmp_path / "arcs.gcode", tmp_path / "straight.gcode"
    assert main(["slice", str(mesh), "-c", str(cfg), "-o", str(arcs), "-j", "1", "-q"]) == 0
    (tmp_path / "off").mkdir()
    off = small_config(tmp_path / "off", layer_height=0.4, first_layer_height=0.4,
                       top_solid_layers=1, bottom_solid_layers=1, arc_infill=False)
    assert main(["slice", str(mesh), "-c", str(off), "-o", str(straight), "-j", "1", "-q"]) == 0
    monkeypatch.setattr(plan_module, "arc_passes", lambda *a, **k: [])
    assert main(["slice", str(mesh), "-c", str(cfg), "-o", str(tmp_path / "no_arcs.gcode"),
                 "-j", "1", "-q"]) == 0   # arc_infill = false is the plan without arcs
    assert (tmp_path / "no_arcs.gcode").read_text().split("\n")[40:] == \
        straight.read_text().split("\n")[40:]
    machine = load_config(cfg).machine
    prog = read_program(arcs)
    mv = prog.moves
    infill = np.isin(mv.feature, [prog.feature_names.index(n) for n in ("Internal infill", "Solid infill",
                                                                        "Top solid infill")
                                  if n in prog.feature_names])
    dep = (mv.e > 0) & moving_mask(mv)[:, None]
    sweeps = infill & turning_mask(mv) & dep.any(axis=1)
    assert sweeps.any()
    # U alone turns (the head stands) and two nozzles deposit at once on some sweeps
    assert np.abs(mv.end[sweeps, :2] - mv.start[sweeps, :2]).max() == 0.0
    assert (dep[sweeps].sum(axis=1) == 2).any()
    # each depositing nozzle stays on one circle about the axis through a sweep move
    pts = nozzle_part_positions(mv.start[sweeps, :2], mv.start[sweeps, 3], prog.header.offsets)
    ends = nozzle_part_positions(mv.end[sweeps, :2], mv.end[sweeps, 3], prog.header.offsets)
    assert np.allclose(np.hypot(*pts.T), np.hypot(*ends.T), atol=1e-6)
    t_arcs = estimate(prog, machine).total
    t_straight = estimate(read_program(straight), machine).total
    assert t_arcs < 0.95 * t_straight
    capsys.readouterr()
    assert main(["simulate", str(arcs), "--mesh", str(mesh), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert sim["outside_share"] == 0.0 and sim["overlap_max"] <= 0.03 and sim["flow_error_max"] <= 0.01
    assert sim["violations"] == {"deposit_retracted": 0, "over_prime": 0, "unbalanced_end": 0}
    capsys.readouterr()
    assert main(["simulate", str(straight), "--mesh", str(mesh), "--json"]) == 0
    before = json.loads(capsys.readouterr().out)
    assert sim["coverage_min"] >= before["coverage_min"] - 0.005

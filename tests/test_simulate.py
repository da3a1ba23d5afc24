import math

import numpy as np
import pytest

from mnslice.gcode.reader import read_program
from mnslice.analysis.simulate import simulate

from _progs import DATA, header


def rot(u_deg, p):
    a = math.radians(u_deg)
    return np.array([math.cos(a) * p[0] - math.sin(a) * p[1], math.sin(a) * p[0] + math.cos(a) * p[1]])


@pytest.fixture(scope="module")
def sim():
    return simulate(read_program(DATA / "two_nozzle.gcode"))


def test_straight_deposit_in_part_frame(sim):
    d = sim.deposits
    first = d.move == 1
    assert sorted(d.nozzle[first].tolist()) == [0, 1]
    k2 = first & (d.nozzle == 1)
    np.testing.assert_allclose(d.a[k2][0], rot(-30, (10, 5)), atol=1e-12)
    np.testing.assert_allclose(d.b[k2][0], rot(-30, (30, 5)), atol=1e-12)
    np.testing.assert_allclose(d.length[first], [20, 20])
    np.testing.assert_allclose(d.e[first], [0.74841, 0.74841])


def test_curved_deposit_sampled(sim):
    d = sim.deposits
    c2 = (d.move == 5) & (d.nozzle == 1)
    assert c2.sum() == 30                              # |dU| = 30 deg, 1-degree pieces
    np.testing.assert_allclose(d.a[c2][0], rot(-120, (30, 5)), atol=1e-12)
    np.testing.assert_allclose(d.b[c2][-1], rot(-150, (20, 10)), atol=1e-12)
    # t = 1/2: P = (5, 7.5), U = 135
    np.testing.assert_allclose(d.b[c2][14], rot(-135, (25, 7.5)), atol=1e-12)
    assert d.e[c2].sum() == pytest.approx(0.5)
    # pieces chain end to end
    np.testing.assert_allclose(d.a[c2][1:], d.b[c2][:-1], atol=1e-12)
    assert sim.deposited_mm[1] == pytest.approx(20 + d.length[c2].sum())
    assert d.length[c2].sum() > np.hypot(*(rot(-150, (20, 10)) - rot(-120, (30, 5))))


def test_stats(sim):
    np.testing.assert_allclose(sim.filament_mm, [0.74841 + 0.5] * 2)
    np.testing.assert_allclose(sim.filament_total_mm, [0.74841 + 0.5 + 0.8] * 2)
    assert sim.u_travel_deg == pytest.approx(30 + 90 + 30)
    c = sim.deposits
    inf = c.length[c.feature == 2].sum()
    assert sim.rip == pytest.approx(inf / 40.0)
    assert sim.concurrency == pytest.approx(2.0)
    assert sim.retract_balance_ok, sim.violations      # last retraction after final deposit
    np.testing.assert_allclose(sim.final_retraction_mm, [0.8, 0])
    np.testing.assert_allclose(sim.layer_deposited_mm.sum(axis=0), sim.deposited_mm)


def _prog(body):
    return read_program("x", text=header() + body)


def test_concurrency_time_weighted():
    s = simulate(_prog("G1 X10 Y0 E0.3:0.3 F600\nG1 X40 Y0 E0.9:0 F600\n"),
                 times=np.array([1.0, 3.0]))
    assert s.concurrency == pytest.approx((2 * 1 + 1 * 3) / 4)


def test_deposit_while_retracted():
    s = simulate(_prog("G1 X10 Y0 E0.3:0.3 F600\nG1 E-0.8:0\nG1 X20 Y0 E0.3:0.3\n"))
    kinds = [(v["kind"], v["nozzle"], v["line"]) for v in s.violations]
    # never primed back: the deposit and the end are both flagged
    assert kinds == [("deposit_retracted", 0, 17), ("unbalanced_end", 0, 17)]
    assert not s.retract_balance_ok


def test_partial_prime_and_over_prime():
    s = simulate(_prog("G1 E-0.8:-0.8\nG1 E0.5:1.0\nG1 X10 Y0 E0.3:0.3\n"))
    kinds = sorted((v["kind"], v["nozzle"], v["line"]) for v in s.violations)
    assert kinds == [("deposit_retracted", 0, 17), ("over_prime", 1, 16),
                     ("unbalanced_end", 0, 17)]
    amounts = {v["kind"]: v["amount"] for v in s.violations}
    assert amounts["over_prime"] == pytest.approx(0.2)
    assert amounts["deposit_retracted"] == pytest.approx(0.3)


def test_unbalanced_end():
    ok = simulate(_prog("G1 X10 Y0 E0.3:0.3\nG1 E-0.8:-0.8\nG1 E0.8:0.8\nG1 E-0.8:-0.8\n"))
    assert ok.retract_balance_ok
    bad = simulate(_prog("G1 X10 Y0 E0.3:0.3\nG1 E-0.8:-0.8\nG1 E-0.8:0\n"))
    assert [(v["kind"], v["nozzle"]) for v in bad.violations] == [("unbalanced_end", 0)]
    assert bad.violations[0]["amount"] == pytest.approx(1.6)


def _solid_square_program(extra_flow=1.0):
    e_mm = 0.45 * 0.2 / (math.pi * 0.875**2)
    lines = [";LAYER_CHANGE", ";Z:0.2", ";HEIGHT:0.2", ";LAYER:0", ";TYPE:Solid infill"]
    for i in range(22):
        y = 0.225 + 0.45 * i
        f = extra_flow if i == 3 else 1.0
        lines += [f"G0 X0 Y{y:.4f} Z0.2 F6000", f"G1 X10 Y{y:.4f} E{10 * e_mm * f:.6f} F1200"]
    lines += ["G0 X0 Y12", f"G1 X5 Y12 E{5 * e_mm:.6f}"]          # 5 mm outside the part
    return read_program("x", text=header(1, "0,0") + "\n".join(lines) + "\n")


def test_deposition_check_regions():
    import shapely

    from mnslice.analysis.check import deposition_check

    p = _solid_square_program(extra_flow=1.1)
    s = simulate(p)
    res = deposition_check(s, [shapely.MultiPolygon([shapely.box(0, 0, 10, 10)])])
    assert res["outside_mm"] == pytest.approx(5.0, abs=1e-9)
    assert res["outside_share"] == pytest.approx(5 / 225)
    assert res["solid_layers"] == 1
    assert res["coverage_min"] == pytest.approx(0.99, abs=1e-9)       # 22 x 0.45 of 10 mm
    assert res["overlap_max"] == pytest.approx(0.0, abs=1e-9)
    assert res["flow_error_max"] == pytest.approx(0.1, abs=1e-4)


def test_deposition_check_mesh(tmp_path):
    import trimesh

    from mnslice.analysis.check import deposition_check

    box = trimesh.creation.box(extents=(10, 10, 1))
    box.apply_translation((5, 5, 0.5))
    path = tmp_path / "box.stl"
    box.export(path)
    s = simulate(_solid_square_program())
    res = deposition_check(s, path)
    assert res["outside_share"] == pytest.approx(5 / 225, rel=1e-6)
    assert res["coverage_min"] == pytest.approx(0.99, abs=1e-6)
    assert res["flow_error_max"] < 1e-4


def test_beads_that_only_touch_read_no_overlap():
    """fixed_top's top solid patch (linear2, layer 49): GEOS's floating-point union returned
    7.2 mm2 of these touching beads as overlap (3.4 % of the layer); the check unites on a grid."""
    import shapely

    from mnslice.analysis.check import deposition_check

    s = simulate(read_program(DATA / "touching_beads.gcode"))
    region = shapely.box(-50, -10, 50, 10)
    res = deposition_check(s, [shapely.MultiPolygon([region])])
    assert res["overlap_max"] * region.area < 0.01      # mm2: the beads only touch
    assert res["outside_mm"] == 0.0


@pytest.mark.parametrize("gap, groups, expect_polylines", [
    (0.0, [0, 0, 0], 1),       # touching, one group: one polyline
    (5e-7, [0, 0, 0], 1),      # within JOIN_TOL
    (2e-6, [0, 0, 0], 3),      # beyond JOIN_TOL: every piece alone
    (0.0, [0, 1, 1], 2),       # a new group starts a polyline
])
def test_join_pieces(gap, groups, expect_polylines):
    from mnslice.analysis.polylines import join_pieces, polyline_ids

    a = np.array([[0.0, 0.0], [1.0 + gap, 0.0], [1.0 + 2 * gap, 1.0]])
    b = np.array([[1.0, 0.0], [1.0 + gap, 1.0], [2.0, 1.0]])
    v, brk, first = join_pieces(a, b, np.array(groups))
    assert len(first) == expect_polylines == int(brk.sum())
    assert len(v) == 3 + expect_polylines
    ids = polyline_ids(first, len(v))
    for p in range(expect_polylines):   # each polyline: its first a, then its pieces' b
        pts = v[ids == p]
        rows = np.flatnonzero(np.cumsum(brk) - 1 == p)
        np.testing.assert_array_equal(pts, np.vstack([a[rows[:1]], b[rows]]))

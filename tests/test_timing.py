import math

import numpy as np
import pytest

from mnslice.config import MachineConfig
from mnslice.gcode.reader import read_program
from mnslice.analysis.timing import (estimate, estimate_naive, time_by_feature, time_by_layer,
                                  time_by_nozzle)

from _progs import DATA, header

M0 = MachineConfig(accel_xy=1000, jerk_xy=0, jerk_z=0, jerk_u=0, jerk_e=0, max_speed_xy=200,
                   max_speed_u=180, accel_u=720, accel_e=3000, max_speed_e=60)


def _prog(body, n=1, offsets="0,0"):
    return read_program("x", text=header(n, offsets) + body)


def test_single_move_trapezoid_exact():
    p = _prog("G1 X100 Y0 F6000\n")
    t = estimate(p, M0).total
    # 100 mm/s, a = 1000: 0.1 s up, 0.1 s down (5 mm each), 90 mm cruise at 100 mm/s
    assert t == pytest.approx(0.1 + 0.1 + 0.9, rel=1e-12)
    assert estimate_naive(p).total == pytest.approx(1.0, rel=1e-12)


def test_single_move_with_jerk_start():
    p = _prog("G1 X100 Y0 F6000\n")
    t = estimate(p, M0.model_copy(update={"jerk_xy": 8.0})).total
    d = (100**2 - 8**2) / 2000
    assert t == pytest.approx(2 * 92 / 1000 + (100 - 2 * d) / 100, rel=1e-12)


def test_triangle_profile():
    p = _prog("G1 X4 Y0 F6000\n")           # too short to reach 100 mm/s
    assert estimate(p, M0).total == pytest.approx(2 * math.sqrt(2 * 2 / 1000), rel=1e-12)


def test_u_only_rotation():
    p = _prog("G0 U90 F3600\n")             # 60 deg/s, 720 deg/s^2
    assert estimate(p, M0).total == pytest.approx(2 * 60 / 720 + (90 - 5) / 60, rel=1e-12)
    assert estimate_naive(p).total == pytest.approx(1.5)
    fast = _prog("G0 U90 F60000\n")         # capped at 180 deg/s
    assert estimate(fast, M0).total == pytest.approx(2 * 0.25 + 45 / 180, rel=1e-12)


def test_xy_plus_u_slowed_by_u_limit():
    m = M0.model_copy(update={"accel_xy": 1e7, "accel_u": 1e7, "max_speed_u": 45})
    p = _prog("G1 X100 Y0 U90 F6000\n")     # U would need 90 deg/s: the move runs at half speed
    assert estimate(p, m).total == pytest.approx(2.0, rel=1e-4)
    assert estimate_naive(p).total == pytest.approx(1.0)


def test_extruder_only_sum_of_drives():
    p = _prog("G1 E-0.8:-0.8 F2100\n", n=2, offsets="0,0 20,0")
    assert estimate_naive(p).total == pytest.approx(1.6 / 35)
    t = estimate(p, M0).total  # 35 mm/s over 1.6 mm; each drive 17.5 mm/s at 3000 mm/s^2
    assert t == pytest.approx(2 * 35 / 6000 + (1.6 - 35**2 / 6000) / 35, rel=1e-12)


@pytest.mark.parametrize("machine", ["jerk_e only", "every jerk"])
@pytest.mark.parametrize("n", [2, 4])
def test_drives_retracting_together_take_the_time_of_one(n, machine):
    """An extruder-only move of n drives alike at n times the feed (F is over the sum of the
    drives' movements) moves each drive as one drive alone: its acceleration, jerk and
    junctions hold per drive, so it takes the time of the one-drive move."""
    m = M0.model_copy(update={"jerk_e": 5.0}) if machine == "jerk_e only" else MachineConfig()
    travel = "G1 Z0.2 F600\nG0 X10 Y5 F6000\n"  # the junctions into and out of a head move hold per drive too
    one = estimate(_prog(f"G1 E-0.8 F2100\n{travel}G1 E0.8 F2100\n"), m).total
    offsets = " ".join(f"{20 * k},0" for k in range(n))
    e = lambda v: ":".join([v] * n)
    many = _prog(f"G1 E{e('-0.8')} F{2100 * n}\n{travel}G1 E{e('0.8')} F{2100 * n}\n", n=n,
                 offsets=offsets)
    assert estimate(many, m).total == pytest.approx(one, rel=1e-12)
    assert one > 2 * 0.8 / 35  # the test means something: acceleration and jerk count


def test_junction_straight_line_keeps_speed():
    one = estimate(_prog("G1 X100 Y0 F6000\n"), M0).total
    two = estimate(_prog("G1 X50 Y0 F6000\nG1 X100 Y0\n"), M0).total
    corner = estimate(_prog("G1 X50 Y0 F6000\nG1 X50 Y50\n"), M0).total
    assert two == pytest.approx(one, rel=1e-12)
    assert corner == pytest.approx(2 * (0.2 + 0.4), rel=1e-12)    # jerk 0: full stop


def test_slow_block_before_a_faster_one_is_not_charged_a_speed_it_never_runs():
    """Two moves below the jerk (both speeds safe, PrusaSlicer's rule: the speed jumps at the
    junction): the slow one runs at its own speed all along. The estimate charged it the time
    to accelerate to the next one's speed without the distance that takes (a coupled pass whose
    F alternates between two values each move came out 25 % slower than it runs)."""
    m = M0.model_copy(update={"jerk_xy": 8.0, "accel_xy": 30.0})
    slow = estimate(_prog("G1 X0.1 Y0 F120\n"), m)           # 2 mm/s: safe, no ramp
    assert slow.total == pytest.approx(0.05, rel=1e-12)
    pair = estimate(_prog("G1 X0.1 Y0 F120\nG1 X0.2 Y0 F180\n"), m)
    assert pair.time[0] == pytest.approx(0.05, rel=1e-12)     # it was 0.05 + (3 - 2) / 30
    assert pair.time[1] == pytest.approx(0.1 / 3, rel=1e-12)

def test_limits_from_program_override_machine():
    p = _prog("M201 X500 Y500\nM204 P500 T500\nM566 X0 Y0\nG1 X100 Y0 F6000\n")
    assert estimate(p, M0).total == pytest.approx(0.2 + 0.2 + 0.8, rel=1e-12)


def test_dwell_and_sums():
    p = read_program(DATA / "two_nozzle.gcode")
    tm = estimate(p)
    assert tm.time[-1] == pytest.approx(0.5)
    by_f = time_by_feature(p, tm)
    assert sum(by_f.values()) == pytest.approx(tm.total, rel=1e-3)
    assert time_by_layer(p, tm).sum() == pytest.approx(tm.total, rel=1e-3)
    per_noz = time_by_nozzle(p, tm)
    dep_rows = [1, 5]
    np.testing.assert_allclose(per_noz, [tm.time[dep_rows].sum()] * 2)
    assert (tm.time >= 0).all() and tm.total > estimate_naive(p).total * 0.5


@pytest.mark.parametrize("model", ["naive", "trapezoid"])
def test_moves_without_type_counted_once_by_summary_and_view(model):
    """Time before the first ;TYPE: is one 'none' entry, in the summary and on the page."""
    from mnslice.analysis.simulate import simulate
    from mnslice.analysis.timing import NO_FEATURE
    from mnslice.view.data import build_view_data, view_times

    p = _prog(";LAYER_CHANGE\n;Z:0.2\nG1 X30 Y0 F1800\n;TYPE:Perimeter\nG1 X30 Y40 E2 F1200\n")
    tm = estimate(p, M0, model=model)
    by_feature = time_by_feature(p, tm)
    assert set(by_feature) == {NO_FEATURE, "Perimeter"}
    assert sum(by_feature.values()) == pytest.approx(tm.total, rel=1e-12)
    if model == "naive":
        assert by_feature[NO_FEATURE] == pytest.approx(30 / 30.0)
        assert by_feature["Perimeter"] == pytest.approx(40 / 20.0)
    data = build_view_data(p.header, p.moves, simulate(p, times=tm.time).deposits,
                           times=view_times(p.moves, p.feature_names, move_times=tm.time),
                           feature_names=p.feature_names)
    page = dict(zip(data["features"], data["feature_times"]))
    assert page[NO_FEATURE] == pytest.approx(by_feature[NO_FEATURE], abs=1e-3)
    assert page["Perimeter"] == pytest.approx(by_feature["Perimeter"], abs=1e-3)


def test_naive_time_is_one_implementation():
    """The view's naive time is the estimator's (X/Y/Z, else U, else the sum of all drives' E)."""
    from mnslice.view.data import view_times

    p = _prog("G1 X10 Y0 F600\nG0 U90 F5400\nG1 E1:3 F60\nG4 P500\n", n=2, offsets="0,0 20,0")
    t = view_times(p.moves, p.feature_names).move
    np.testing.assert_allclose(t, estimate_naive(p).time, rtol=0, atol=0)
    np.testing.assert_allclose(t, [1.0, 1.0, 4.0, 0.5], rtol=1e-12)

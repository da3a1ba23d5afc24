import numpy as np
import pytest

from mnslice.errors import GcodeError
from mnslice.gcode.reader import FEATURE_NAMES, read_program
from mnslice.features import FEATURE_NAMES as ALL_FEATURES, PLANNED_FEATURES

from _progs import DATA, header


def test_contract_two_nozzles():
    p = read_program(DATA / "two_nozzle.gcode")
    h = p.header
    assert h.contract == 1 and h.nozzles == 2
    np.testing.assert_array_equal(h.offsets, [[0, 0], [20, 0]])
    mv = p.moves
    assert len(mv) == 8                       # 6 motion/extruder rows + retract + G4
    np.testing.assert_allclose(mv.end[0], [-10, 5, 0.2, 30])
    np.testing.assert_allclose(mv.start[1], [-10, 5, 0.2, 30])
    np.testing.assert_allclose(mv.e[1], [0.74841, 0.74841])
    np.testing.assert_allclose(mv.e[2], [-0.8, -0.8])
    assert mv.feed[3] == 3600 and mv.rapid[3] and not mv.rapid[1]
    assert mv.dwell[7] == pytest.approx(0.5)
    assert mv.line[1] == 21 and mv.line[7] == 28
    assert p.layers == [(0, 0.2, 0.2)]
    assert mv.feature.tolist() == [-1, 1, 1, 1, 1, 2, 2, 2]
    assert FEATURE_NAMES[: len(PLANNED_FEATURES)] == PLANNED_FEATURES
    assert FEATURE_NAMES == ALL_FEATURES[: len(FEATURE_NAMES)]   # one index per name everywhere
    assert (mv.layer == 0).all()


def test_wrong_e_count_reports_line():
    text = header() + "G1 X1 Y0 E0.1:0.1\nG1 X2 Y0 E0.1\n"
    with pytest.raises(GcodeError) as err:
        read_program("x", text=text)
    assert err.value.line == 16
    assert "1 value(s) for 2 nozzles" in str(err.value)


def test_bad_number_reports_line():
    text = header() + "G1 X1 Y0\nG1 X1.2.3 Y0\n"
    with pytest.raises(GcodeError) as err:
        read_program("x", text=text)
    assert err.value.line == 16 and "X1.2.3" in str(err.value)


def test_truncated_last_line():
    base = header() + "G1 X1 Y0 E0.1:0.1\nG1 X12.5 Y3"
    p = read_program("x", text=base)              # cut mid-line but parses
    np.testing.assert_allclose(p.moves.end[-1, :2], [12.5, 3])
    with pytest.raises(GcodeError) as err:
        read_program("x", text=header() + "G1 X1 Y0\nG1 X-")
    assert err.value.line == 16


def test_three_axis_absolute_e_with_g92():
    text = "\n".join([
        "M201 X800 Y800 Z100 E5000", "M203 X300 Y300 Z10 E60",
        "M204 P900 R1200 T1100", "M205 X9 Y9 Z0.3 E4",
        "G90", "M82", "G92 E0", ";LAYER_CHANGE", ";Z:0.2", ";HEIGHT:0.2",
        "G1 X0 Y0 Z0.2 F6000", ";TYPE:Gap fill", "G1 X10 Y0 E1.0 F1200", "G1 X10 Y10 E2.0",
        "G92 E0", "G1 X0 Y10 E0.5", "G1 E-1.5", "M104 S0", "G91", "G1 X5", ""])
    p = read_program("x", text=text)
    assert p.header.contract is None and p.header.nozzles == 1
    np.testing.assert_allclose(p.moves.e[:, 0], [0, 1.0, 1.0, 0.5, -2.0, 0])
    np.testing.assert_allclose(p.moves.end[-1, :2], [5, 10])
    assert p.unknown_lines == 1                       # M104
    assert p.moves.feature[1] == FEATURE_NAMES.index("Gap fill")
    lim = p.machine_limits
    assert lim["max_feedrate"]["X"] == 300 and lim["max_acceleration"]["E"] == 5000
    assert lim["acceleration"] == 900 and lim["travel_acceleration"] == 1100
    assert lim["retract_acceleration"] == 1200 and lim["max_jerk"]["Z"] == 0.3


def test_rrf_units_in_contract_program():
    text = header() + "M203 X12000 Y12000 U10800\nM566 X480 U600\nG1 X1 Y0\n"
    lim = read_program("x", text=text).machine_limits
    assert lim["max_feedrate"]["X"] == pytest.approx(200)
    assert lim["max_feedrate"]["U"] == pytest.approx(180)
    assert lim["max_jerk"]["X"] == pytest.approx(8) and lim["max_jerk"]["U"] == pytest.approx(10)


def test_header_offsets_count_checked():
    text = header(n=3, offsets="0,0 20,0") + "G1 X1 Y0\n"
    with pytest.raises(GcodeError, match="offsets"):
        read_program("x", text=text)


@pytest.mark.parametrize("body, start, end, e, dwell, unknown", [
    # G92: the next row starts where it put the axes; E position reset for M82
    ("G1 X5 Y5 F600\nG92 X0 Y0\nG1 X1 Y0\n", [0, 0, 0, 0], [1, 0, 0, 0], [0.0], 0.0, 0),
    # G28 X: X to 0, Y kept
    ("G1 X5 Y5 F600\nG28 X\nG1 X1 Y5\n", [0, 5, 0, 0], [1, 5, 0, 0], [0.0], 0.0, 0),
    # G91 relative moves, G90 back to absolute
    ("G1 X5 Y5 F600\nG91\nG1 X1 Y2\n", [5, 5, 0, 0], [6, 7, 0, 0], [0.0], 0.0, 0),
    # M82 absolute E: the row holds the change
    ("M82\nG1 X5 Y0 E2 F600\nG1 X6 Y0 E2.5\n", [5, 0, 0, 0], [6, 0, 0, 0], [0.5], 0.0, 0),
    # G4 S1: a standing row of one second
    ("G1 X5 Y0 F600\nG4 S1\n", [5, 0, 0, 0], [5, 0, 0, 0], [0.0], 1.0, 0),
    # an unknown command is counted, not a row
    ("G1 X5 Y0 F600\nM999\nG1 X6 Y0\n", [5, 0, 0, 0], [6, 0, 0, 0], [0.0], 0.0, 1),
])
def test_rare_commands_through_their_handlers(body, start, end, e, dwell, unknown):
    """The last row after each rare command (dispatched through the reader's table)."""
    p = read_program("x", text=header(1, "0,0") + body)
    mv = p.moves
    np.testing.assert_allclose(mv.start[-1], start)
    np.testing.assert_allclose(mv.end[-1], end)
    np.testing.assert_allclose(mv.e[-1], e)
    assert mv.dwell[-1] == pytest.approx(dwell)
    assert p.unknown_lines == unknown


def test_machine_limits_from_limit_codes():
    p = read_program("x", text=header(1, "0,0") + "M203 X6000 U600\nM201 U720\nG1 X1 Y0 F600\n")
    assert p.machine_limits["max_feedrate"]["U"] == pytest.approx(10.0)   # deg/min -> deg/s
    assert p.machine_limits["max_acceleration"]["U"] == pytest.approx(720.0)

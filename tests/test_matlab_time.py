"""The thesis' simulator rules (Appendix III) and the thesis strategy's G1 travels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mnslice.analysis.matlab_time import layer_breakdown, line_times, matlab_time, scan_fields
from mnslice.cli import typer_command
from mnslice.config import load_config
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text
from mnslice.shipped import models_dir, presets_dir


def test_rules_line_by_line():
    lines = ["G28", "G1 Z0.2 F600", "G0 X50 Y50 F2400", "G1 U90 X10 Y0 F2400",
             "G1 X10 Y20 E1:0 F1500 ; comment", "G1 E-0.8:0 F2100", "G1 Y5 F1000",
             "G1 U0 F5400", "G1 X3 Y4 F2400", "G1 Z0.1"]
    t, _ = line_times(lines)
    want = [0, 0.2 / 10, 0, 10 / 40, 20 / (1000 / 60), 0, 0,
            math.hypot(10, 20) / 40,      # no X/Y on a G1 U line: the script's zeros, to (0, 0)
            5 / (1000 / 60),              # a travel written G1 X: print speed
            -0.1 / 10]                    # z_dist is signed
    assert t == pytest.approx(want)


def test_sscanf_quirk_number_equal_to_a_letter():
    # char(88) is 'X': the number after a value of 88 is read as X, as the MATLAB loop does
    assert scan_fields("G1 X88 Y10")[:6] == [71.0, 1.0, 88.0, 88.0, 89.0, 10.0]
    t, _ = line_times(["G1 X88 Y10"])
    assert t[0] == pytest.approx(math.hypot(89.0, 10.0) / (1000 / 60))


def test_per_layer_split():
    text = "\n".join(["G1 X10 Y0 F1000", ";LAYER_CHANGE", "G1 Z0.2 F600", "G1 X10 Y30 E1 F1000",
                      ";LAYER_CHANGE", "G1 Z0.4 F600", "G1 U10 X10 Y0 F2400"])
    mt = matlab_time(text)
    assert mt.head_s == pytest.approx(0.6)
    assert mt.by_layer_s == pytest.approx([0.02 + 1.8, 0.02 + 0.75])
    assert mt.total == pytest.approx(0.6 + 1.82 + 0.77)


@pytest.fixture(scope="module")
def square_programs():
    out = {}
    for strategy in ("thesis", "fast"):
        cfg = load_config(str(presets_dir() / "rip" / "linear2.toml"), {"print": {"strategy": strategy}})
        out[strategy] = slice_to_text(models_dir() / "square_25.stl", cfg)[0]
    return out


def test_thesis_writes_every_travel_g1_with_u(square_programs):
    body = square_programs["thesis"].split(";LAYER_CHANGE", 1)[1]
    moves = [ln for ln in body.split("\n") if ln[:2] in ("G0", "G1")]
    assert not [ln for ln in moves if ln.startswith("G0") and " Z" not in ln]
    travels = [ln for ln in moves if ln.startswith("G1 U")]
    assert len(travels) > 20 and all(" X" in ln and " Y" in ln and " E" not in ln for ln in travels)
    # the fast plan keeps its G0 travels (its G1 U lines are coordinated passes, depositing)
    fast = square_programs["fast"].split("\n")
    assert any(ln.startswith("G0 U") for ln in fast)
    assert all(" E" in ln for ln in fast if ln.startswith("G1 U"))


def test_thesis_time_is_the_moves_at_the_scripts_speeds(square_programs):
    """On a thesis program the model is: every XY move at 1000 mm/min, travels at 2400, Z at 600."""
    text = square_programs["thesis"]
    prog = read_program("sq.gcode", text=text)
    mv = prog.moves
    first = text.index(";LAYER_CHANGE")
    # the moves of the layers (the start lines' G28 etc. are not G1 X/U/Z lines)
    in_layers = mv.line > text[:first].count("\n") + 1
    d_xy = np.hypot(*(mv.end[:, :2] - mv.start[:, :2]).T)
    dz = mv.end[:, 2] - mv.start[:, 2]
    travel = ~(mv.e > 0).any(axis=1) & (np.abs(mv.end[:, 3] - mv.start[:, 3]) + d_xy > 0)
    lines = text.split("\n")
    is_u = np.array([lines[i - 1].startswith("G1 U") for i in mv.line])
    is_g1 = np.array([lines[i - 1].startswith("G1") for i in mv.line])
    want = np.where(is_u, d_xy / 40.0, d_xy / (1000 / 60)) + np.where(dz != 0, dz / 10.0, 0.0)
    got = float(matlab_time(text).by_layer_s.sum())
    assert travel[in_layers & is_u].all()
    assert got == pytest.approx(float(want[in_layers & is_g1].sum()), rel=1e-6)


def test_simulate_time_model_matlab_json(tmp_path, square_programs, capsys):
    import json

    p = tmp_path / "sq.gcode"
    p.write_text(square_programs["thesis"])
    rc = typer_command().main(args=["simulate", str(p), "--json", "--time-model", "matlab", "-j", "1"],
                              prog_name="mnslice", standalone_mode=False)
    assert int(rc or 0) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["time_matlab_s"] == pytest.approx(matlab_time(square_programs["thesis"]).total)
    assert len(res["time_matlab_by_layer_s"]) == res["layers"]


def test_layer_breakdown_sums_to_the_layer(square_programs):
    text = square_programs["thesis"]
    parts = layer_breakdown(text, 0)
    assert sum(parts.values()) == pytest.approx(float(matlab_time(text).by_layer_s[0]))
    # travels are charged to the pass they lead to; the infill's travels are most of them
    assert parts["travel to Internal infill"] > parts.get("travel to External perimeter", 0.0) > 0
    assert parts["Internal infill"] > parts["External perimeter"] > 0


@pytest.mark.parametrize("args", [["simulate", "{p}", "--time-model", "fortran"],
                                  ["bench", "rip", "--out", "{d}", "--time-model", "x", "-q"]])
def test_bad_time_model_one_line_exit_2(args, tmp_path, capsys):
    from mnslice.cli import main

    p = tmp_path / "p.gcode"
    p.write_text("G1 X1 Y1 F1000\n")
    rc = main([a.format(p=p, d=tmp_path / "out") for a in args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and err.startswith("error: --time-model")
    assert not (tmp_path / "out").exists()

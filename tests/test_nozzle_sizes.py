"""Nozzles of different sizes (issue 15, thesis 5.2.5): fine nozzles lay the walls, coarse ones
the solid infill at their own width, all the sparse infill; read back from written programs."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from _paths import MNSLICE, MODELS
from mnslice.analysis.check import deposition_check
from mnslice.analysis.simulate import simulate
from mnslice.analysis.timing import estimate
from mnslice.config import load_config
from mnslice.errors import ConfigError
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text

PART = MODELS / "square_50.stl"


@pytest.fixture(scope="module")
def mixed():
    cfg = load_config("mixed4")
    text, _, _ = slice_to_text(PART, cfg)
    prog = read_program("mixed.gcode", text=text)
    return cfg, prog, simulate(prog)


def test_header_states_each_nozzles_size_and_width(mixed):
    cfg, prog, _ = mixed
    assert list(prog.header.nozzle_widths) == pytest.approx([0.45, 0.45, 0.9, 0.9])
    assert list(prog.header.nozzle_diameters) == pytest.approx([0.4, 0.4, 0.8, 0.8])


def test_each_nozzle_lays_its_own_width_and_its_roles(mixed):
    cfg, prog, sim = mixed
    check = deposition_check(sim, PART)
    assert check["outside_share"] == 0.0
    assert check["flow_error_max"] < 0.01        # E from each nozzle's own width
    assert not sim.violations
    dep = sim.deposits
    names = prog.feature_names
    perim = np.isin(dep.feature, [names.index("External perimeter"), names.index("Perimeter")])
    sparse = dep.feature == names.index("Internal infill")
    solid = np.isin(dep.feature, [names.index("Solid infill"), names.index("Top solid infill")])
    assert set(np.unique(dep.nozzle[perim]).tolist()) <= {0, 1}          # walls: fine nozzles
    assert set(np.unique(dep.nozzle[solid]).tolist()) <= {2, 3} and solid.any()  # solid: coarse
    assert {2, 3} & set(np.unique(dep.nozzle[sparse]).tolist())          # sparse: the band
    assert check["coverage_min"] > 0.97


def test_mixed_beats_uniform_nozzles_on_a_small_square(mixed):
    cfg, prog, _ = mixed
    sq = load_config("square4")
    text, _, _ = slice_to_text(PART, sq)
    t_sq = float(estimate(read_program("sq.gcode", text=text), sq.machine).time.sum())
    assert float(estimate(prog, cfg.machine).time.sum()) < t_sq


def test_bad_nozzle_diameters_are_one_line(tmp_path):
    for body, why in (("nozzle_diameters = [0.4, 0.8]", "nozzle_diameters: 2 values given for 4 nozzles"),
                      ("nozzle_diameters = [0.6, 0.4, 0.8, 0.8]", "nozzle 1's 0.6 mm differs"),
                      ("nozzle_diameters = [0.4, 0.4, 0.8, 9.0]", "nozzle_diameters[3]")):
        cfg = tmp_path / "c.toml"
        cfg.write_text(f'[head]\nlayout = "polygon"\nnozzles = 4\n{body}\n')
        r = subprocess.run([str(MNSLICE), str(PART), "--config", str(cfg), "-o", str(tmp_path / "x.gcode")],
                           capture_output=True, text=True)
        assert r.returncode == 2 and r.stderr.startswith("error: ") and why in r.stderr, r.stderr
        assert r.stderr.count("\n") == 1
    with pytest.raises(ConfigError):
        load_config(str(cfg))


@pytest.mark.parametrize("head, printing, why", [
    ("nozzle_diameters = [0.4, 0.4, 0.8, 0.8]", "line_width = 0.5",
     "nozzle 1's width 0.45 mm differs from print.line_width 0.5 mm"),
    ("nozzle_diameters = [0.4, 0.4, 0.8, 0.8]\nline_widths = [0.45, 0.45, 0.5, 0.9]", "",
     "line_widths[2]: 0.5 mm is outside the sane range [0.8, 2.4] mm"),
    ("nozzle_diameters = [0.4, 0.4, 0.8, 0.8]", 'strategy = "thesis"', "need strategy = 'fast'"),
])
def test_widths_that_do_not_fit_their_nozzles_are_refused(head, printing, why):
    from mnslice.config import config_from_dict
    import tomllib

    data = tomllib.loads(f'[head]\nlayout = "polygon"\nnozzles = 4\n{head}\n[print]\n{printing}\n')
    with pytest.raises(ConfigError, match=why.replace("[", r"\[").replace("]", r"\]").replace(".", r"\.")):
        config_from_dict(data)


def test_line_widths_without_nozzle_diameters_must_be_the_laid_width(tmp_path):
    """Without nozzle_diameters every nozzle lays print.line_width: a header stating another
    width would contradict the program, so it is refused in one line; the laid width is taken."""
    cfg = tmp_path / "c.toml"
    cfg.write_text('[head]\nlayout = "polygon"\nnozzles = 4\nline_widths = [0.45, 0.45, 0.9, 0.9]\n')
    out = tmp_path / "x.gcode"
    r = subprocess.run([str(MNSLICE), str(PART), "--config", str(cfg), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("error: ") and "line_widths[2]: 0.9 mm differs from print.line_width" in r.stderr
    assert not out.exists()
    same = load_config(None, {"head": {"layout": "polygon", "nozzles": 4, "line_widths": [0.45] * 4}})
    assert same.head.bead_widths() == [0.45] * 4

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


def _solid_nozzles_and_overlap(path, **print_fields):
    cfg = load_config("mixed4", {"print": print_fields} if print_fields else None)
    text, _, _ = slice_to_text(path, cfg)
    prog = read_program("x.gcode", text=text)
    sim = simulate(prog)
    names = prog.feature_names
    solid = np.isin(sim.deposits.feature, [names.index("Solid infill"), names.index("Top solid infill")])
    return set(np.unique(sim.deposits.nozzle[solid]).tolist()), deposition_check(sim, path)


def test_coarse_solid_infill_keeps_off_a_thin_rings_walls(tmp_path):
    """A 4 mm wide ring: the coarse pair's straight 0.9 mm solid beads would lay 3 % of the
    layer over the walls (their flat ends meet the curved edges at a slant), so the fine pair
    lays the solid infill there (straight lines: ``arc_infill = false``); the coarse pair's arcs
    round the platform axis follow the walls, so with arc infill the coarse pair keeps it; a
    10 mm wide ring keeps the coarse pair."""
    import trimesh

    thin = tmp_path / "thin_ring.stl"
    trimesh.creation.annulus(r_min=16.0, r_max=20.0, height=0.6, sections=128).export(thin)
    nozzles, check = _solid_nozzles_and_overlap(thin, arc_infill=False)
    assert nozzles <= {0, 1} and nozzles
    assert check["overlap_max"] < 0.03 and check["coverage_min"] > 0.96
    nozzles, check = _solid_nozzles_and_overlap(thin)
    assert nozzles <= {2, 3} and nozzles
    assert check["overlap_max"] < 0.01 and check["coverage_min"] > 0.99
    wide, _ = _solid_nozzles_and_overlap(MODELS / "ring.stl")
    assert wide <= {2, 3} and wide


def test_the_mixed_band_lays_the_density_asked(mixed):
    """The mixed band's lines (mean width 0.675 mm) are spaced for 20 % within 2 points: the
    square head's equal-spacing bands give 8.944 / 3 = 2.98 mm (22.6 %), so a tiling band."""
    cfg, prog, sim = mixed
    dep = sim.deposits
    widths = np.asarray(prog.header.nozzle_widths, float)
    sparse = dep.feature == prog.feature_names.index("Internal infill")
    layer = np.bincount(dep.layer[sparse]).argmax()
    sel = sparse & (dep.layer == layer) & (dep.length > 2.0)
    v = dep.b[sel] - dep.a[sel]
    theta = np.median(np.arctan2(v[:, 1], v[:, 0]) % np.pi)
    normal = np.array([-np.sin(theta), np.cos(theta)])
    along = np.abs(np.sin(np.arctan2(v[:, 1], v[:, 0]) - theta)) < 0.02
    pos = np.unique(np.round(((dep.a[sel] + dep.b[sel]) / 2.0)[along] @ normal, 2))
    gaps = np.diff(pos)
    spacing = float(np.median(gaps[gaps > 0.3]))
    length = dep.length[sel]
    mean_width = float((length * widths[dep.nozzle[sel]]).sum() / length.sum())
    assert abs(mean_width / spacing - cfg.print.infill_density) <= 0.02, (spacing, mean_width)

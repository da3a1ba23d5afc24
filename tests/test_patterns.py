"""Honeycomb and gyroid sparse infill (issue 15, thesis 5.2.2): the geometry (density = share of
the area, rows inside the area), the head fit (nozzles on translations of their rows), and
programs of square_100 layers read back: nothing outside, flow within 1 %, sparse coverage
within 2 points of the density, the multi-nozzle infill faster than one nozzle's."""

from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest
import shapely

from mnslice.analysis.check import bead_lines, deposition_check
from mnslice.analysis.simulate import simulate
from mnslice.analysis.timing import estimate
from mnslice.config import load_config
from mnslice.features import Feature
from mnslice.frames import rotate
from mnslice.gcode.reader import read_program
from mnslice.pipeline import program_info, write_toolpaths
from mnslice.planner.choose import LayerChooser
from mnslice.planner.emit import emit_layer
from mnslice.planner.patterns import (FIT_TOL, fit_pattern, layer_classes, nominal_scale,
                                      pattern_density, row_pieces, section_density)
from mnslice.planner.toolpath import MoveKind
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer.regions import make_regions

from _paths import CONFIGS, MNSLICE, MODELS

W = 0.45
PATTERNS = ["honeycomb", "gyroid"]
SQUARE = MODELS / "square_100.stl"
LAYER_SETS = [pytest.param((11,), id="layer11"),   # sparse layers; all three: the honeycomb's three
              pytest.param((10, 11, 12), id="layers10-12", marks=pytest.mark.slow)]   # directions


def _row_lines(area, rc):
    """The clipped rows of a class as part-frame LineStrings."""
    row, ends = row_pieces(area, rc)
    lines = []
    for j, (a, b) in zip(row.tolist(), ends.tolist()):
        u = np.r_[a, rc.u[None, :].ravel(), b]
        k = np.arange(math.floor((a - rc.u[0] - j * rc.shift) / rc.period) - 1,
                      math.ceil((b - rc.u[0] - j * rc.shift) / rc.period) + 2)
        uu = (k[:, None] * rc.period + j * rc.shift + rc.u[None, :]).ravel()
        vv = np.tile(rc.v, len(k)) + j * rc.pitch
        u = np.r_[a, uu[(uu > a) & (uu < b)], b]
        lines.append(shapely.LineString(rotate(np.column_stack([u, np.interp(u, uu, vv)]), rc.alpha_deg)))
    return lines


@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("density", [0.1, 0.2, 0.4])
def test_pattern_covers_its_density_and_stays_inside(pattern, density):
    area = shapely.Polygon([(-25, -25), (25, -25), (25, 25), (-25, 25)]).difference(
        shapely.Point(5, 5).buffer(7.0))
    period, pitch = nominal_scale(pattern, density, W)
    fit = fit_pattern(pattern, np.zeros((1, 2)), density, W)
    assert (fit.period, fit.pitch) == pytest.approx((period, pitch))
    assert pattern_density(pattern, period, pitch, W) == pytest.approx(density, rel=1e-6)
    shares = []
    for index, z in enumerate(np.linspace(0.1, period, 6, endpoint=False)):
        lines = [ln for rc in layer_classes(fit, 0.0, index, z, W) for ln in _row_lines(area, rc)]
        union = shapely.union_all(shapely.buffer(lines, W / 2.0, cap_style="flat", join_style="mitre"))
        shares.append(shapely.intersection(union, area).area / area.area)
        # where the gyroid's branches touch, their beads overlap: up to 6 % of a dense section
        assert abs(shares[-1] - section_density(fit, z, W)) <= max(0.02, 0.06 * density), (index, shares[-1])
        assert all(area.buffer(1e-6).covers(ln) for ln in lines)
    assert abs(np.mean(shares) - density) <= 0.02 * density + 0.005, shares


@pytest.mark.parametrize("pattern, preset, nozzles", [("honeycomb", "square4", 4), ("gyroid", "square4", 4),
                                                       ("honeycomb", "triangle3", 3),
                                                       ("honeycomb", "linear2", 2)])
def test_head_fit_puts_its_nozzles_on_translations_of_their_rows(pattern, preset, nozzles):
    cfg = load_config(CONFIGS / f"{preset}.toml")
    offsets = cfg.head.offset_array()
    fit = fit_pattern(pattern, offsets, 0.2, W)
    assert len(fit.members) >= nozzles
    assert abs(fit.density / 0.2 - 1.0) <= 0.06
    p = rotate(offsets[list(fit.members)], -fit.beta_deg)       # offsets in the pattern frame
    expect = np.column_stack([fit.ahead, np.array(fit.rows) * fit.pitch])
    assert np.abs(p - expect).max() <= FIT_TOL
    along = (np.array(fit.ahead) - np.array(fit.rows) * fit.shift) / fit.period
    assert np.abs(along - np.rint(along)).max() <= 1e-6        # a whole number of periods
    rows = np.array(sorted(set(fit.rows)))   # nozzles on one row share it (equal parts)
    g = int(np.gcd.reduce(np.abs(rows)))
    assert sorted(((rows // g) % len(rows)).tolist()) == list(range(len(rows)))   # rows tile


def _program(cfg, layers):
    part = load_part(SQUARE, units="mm", scale=1.0, rotate_deg=0.0, machine=cfg.machine)
    sliced = slice_part(part, cfg.print)
    chooser = LayerChooser(cfg)
    regions = [make_regions(sliced, cfg.print, i, i + 1)[0] for i in layers]
    toolpaths = [chooser.choose(r).toolpath for r in regions]
    text = write_toolpaths(toolpaths, cfg, program_info(SQUARE, part, "mm", 1.0, 0.0))
    return read_program("square_100.gcode", text=text), regions


def _sparse_coverage(sim, regions, w: float) -> list[float]:
    dep = sim.deposits
    infill = sim.program.feature_names.index("Internal infill")
    out = []
    for li, reg in enumerate(regions):
        lines = bead_lines(dep, (dep.layer == li) & (dep.feature == infill))
        union = shapely.union_all(shapely.buffer(lines, w / 2.0, cap_style="flat", join_style="mitre"))
        out.append(shapely.intersection(union, reg.sparse).area / reg.sparse.area)
    return out


def _infill_seconds(program) -> float:
    t = estimate(program).time
    infill = program.feature_names.index("Internal infill")
    return float(t[program.moves.feature == infill].sum())


@pytest.mark.parametrize("layers", LAYER_SETS)
@pytest.mark.parametrize("pattern", PATTERNS)
def test_square_layers_read_back_inside_at_flow_and_density_and_faster(pattern, layers):
    times = {}
    for preset in ("single", "square4"):
        cfg = load_config(CONFIGS / f"{preset}.toml", {"print": {"infill_pattern": pattern}})
        program, regions = _program(cfg, layers)
        sim = simulate(program)
        check = deposition_check(sim, SQUARE)
        assert check["outside_share"] == 0.0
        assert check["flow_error_max"] <= 0.01
        fit = fit_pattern(pattern, cfg.head.offset_array(), cfg.print.infill_density, W)
        for share, reg in zip(_sparse_coverage(sim, regions, W), regions):
            assert abs(share - cfg.print.infill_density) <= 0.02 or pattern == "gyroid", (preset, share)
            assert abs(share - section_density(fit, reg.layer.z, W)) <= 0.02, (preset, share)
        names = program.feature_names
        assert names.index("Internal infill") in set(program.moves.feature.tolist())
        times[preset] = _infill_seconds(program)
    assert times["square4"] < times["single"], times


def test_unknown_pattern_is_refused_in_one_line(tmp_path):
    out = tmp_path / "x.gcode"
    r = subprocess.run([str(MNSLICE), str(SQUARE), "--config", "square4", "--infill-pattern", "hexagon",
                        "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "infill_pattern" in lines[0], r.stderr
    assert not out.exists()


def test_help_names_the_patterns():
    r = subprocess.run([str(MNSLICE), "slice", "--help"], capture_output=True, text=True,
                       env={"COLUMNS": "200", "PATH": ""})
    assert "honeycomb" in r.stdout and "gyroid" in r.stdout


@pytest.mark.parametrize("pattern", PATTERNS)
def test_one_nozzle_twin_lays_the_heads_rows(pattern):
    """The never-slower choice compares like with like: nozzle 1 alone lays the multi-nozzle
    head's rows (its scale and aspect), every bead of them once."""
    cfg = load_config(CONFIGS / "square4.toml", {"print": {"infill_pattern": pattern}})
    part = load_part(SQUARE, units="mm", scale=1.0, rotate_deg=0.0, machine=cfg.machine)
    reg = make_regions(slice_part(part, cfg.print), cfg.print, 11, 12)[0]
    chooser = LayerChooser(cfg)

    def infill(plan):
        spans = [p.spans for p in plan.passes if p.feature is Feature.INTERNAL_INFILL]
        return np.vstack(spans)

    multi, alone = infill(chooser.planner.plan(reg)), infill(chooser.alone.plan(reg))
    assert set(alone[:, 0].tolist()) == {0} and len(set(multi[:, 0].tolist())) == 4
    assert (multi[:, 2] - multi[:, 1]).sum() == pytest.approx((alone[:, 2] - alone[:, 1]).sum(), rel=1e-9)


def _square_layer_plans(pattern: str, preset: str = "square4", index: int = 11):
    cfg = load_config(CONFIGS / f"{preset}.toml", {"print": {"infill_pattern": pattern}})
    part = load_part(SQUARE, units="mm", scale=1.0, rotate_deg=0.0, machine=cfg.machine)
    reg = make_regions(slice_part(part, cfg.print), cfg.print, index, index + 1)[0]
    chooser = LayerChooser(cfg)
    return cfg, part, chooser.planner.plan(reg), chooser.alone.plan(reg)


def _infill_head_run(tp) -> float:
    """mm nozzle 1 moves while some nozzle lays internal infill."""
    rows = np.flatnonzero((tp.kind == int(MoveKind.DEPOSIT)) & (tp.feature[:, 0] == int(Feature.INTERNAL_INFILL)))
    step = tp.xy[rows] - tp.xy[rows - 1]
    return float(np.hypot(step[:, 0], step[:, 1]).sum())


@pytest.mark.parametrize("pattern", PATTERNS)
def test_a_rows_nozzles_prime_together_at_its_start(pattern):
    """A wavy row is a chain of one-edge passes that nozzles join partway along: all of a
    row's nozzles prime at once before it moves (one standing prime per head row, none while
    the head stands partway along it), and the program reads back without a deposit while
    retracted."""
    cfg, part, plan, _ = _square_layer_plans(pattern)
    infill = [p for p in plan.passes if p.feature is Feature.INTERNAL_INFILL]
    head_rows = sum(not p.chain for p in infill)
    assert sum(len(set(p.spans[:, 0].tolist())) > 1 for p in infill) > head_rows   # rows of several nozzles
    tp = emit_layer(plan, cfg)
    primes = (tp.kind == int(MoveKind.PRIME)) & (tp.feature[:, 0] == int(Feature.INTERNAL_INFILL))
    assert int(primes.sum()) <= head_rows, (int(primes.sum()), head_rows)
    text = write_toolpaths([tp], cfg, program_info(SQUARE, part, "mm", 1.0, 0.0))
    sim = simulate(read_program("layer.gcode", text=text))
    assert sim.violation_counts()["deposit_retracted"] == 0


def test_honeycomb_rows_left_over_by_the_tiling_are_laid_by_the_shared_pair():
    """On the square head the honeycomb's rows tile in blocks of three offsets (0, 5, 10 pitches,
    the two side nozzles sharing the middle one), so a few rows are left to a head row of their
    own: laid by the shared pair (each nozzle a half, at once) that head row is shorter, and
    the head runs at most 0.42 of one nozzle's infill path (three rows a pass would be 0.33)."""
    cfg, _, plan, alone = _square_layer_plans("honeycomb")
    multi_run = _infill_head_run(emit_layer(plan, cfg))
    alone_run = _infill_head_run(emit_layer(alone, cfg))
    assert multi_run <= 0.42 * alone_run, (multi_run, alone_run)

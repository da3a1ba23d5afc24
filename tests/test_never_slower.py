"""Never slower than one nozzle: every multi-nozzle program of the study takes no longer (by the
trapezoidal estimate of the program read back) than its one-nozzle twin, each layer's plan
chosen by the estimate of its rows (``planner.choose``), which equals the read-back estimate."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields, replace

import numpy as np
import pytest

from mnslice.config import load_config, one_nozzle_config
from mnslice.gcode.model import Moves
from mnslice.gcode.reader import read_program
from mnslice.analysis.timing import estimate
from mnslice.gcode.writer import layers_text, program_text
from mnslice.partstudy import MANIFEST, load_manifest, plan_study, run_program
from mnslice.pipeline import program_info, slice_to_text
from mnslice.planner.choose import LayerChooser
from mnslice.planner.crosslayer import unwind
from mnslice.planner.emit import emit_layer
from mnslice.planner.plan import LayerPlanner
from mnslice.planner.rowtime import toolpaths_time
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer.regions import make_regions

from _paths import CONFIGS, MODELS, SHARED_MODELS

PRESETS = ("linear2", "triangle3", "square4")
COARSE = {"print": {"layer_height": 0.4, "first_layer_height": 0.3}}


def _ratios(parts, overrides: dict) -> list[tuple[str, str, float, float | None]]:
    """``(part, preset, time / one-nozzle time, outside share)`` of every study row."""
    presets = [(p, load_config(CONFIGS / f"{p}.toml", overrides)) for p in PRESETS]
    pairs, programs = plan_study(parts, presets)
    with ProcessPoolExecutor(2) as pool:
        results = dict(zip(programs, pool.map(run_program, programs.values())))
    for res in results.values():
        assert "error" not in res, res
    return [(pr.part.entry.name, pr.preset, results[pr.key]["time_s"] / results[pr.single_key]["time_s"],
             results[pr.key]["outside_share"]) for pr in pairs]


@pytest.mark.slow
def test_shipped_models_at_coarse_layers_are_never_slower_than_one_nozzle():
    """24 programs with the deposition check (4 min of the 35 of the suite on a loaded 2-core
    machine); the per-layer choice and the guard are held by the tests below at every run."""
    parts = [p for p in load_manifest(MANIFEST) if p.entry.group == "models"]
    assert {p.entry.name for p in parts} == {"star", "spear", "ring", "two_islands",
                                              "overhang_step", "sphere"}
    rows = _ratios(parts, COARSE)
    assert len(rows) == 6 * len(PRESETS)
    slower = [(part, preset, round(r, 5)) for part, preset, r, _ in rows if r > 1.0]
    assert slower == []
    assert max(out for *_, out in rows) <= 0.001
    assert min(r for _, _, r, _ in rows) < 0.9  # the multi-nozzle plans still win where they can


@pytest.mark.slow
def test_whole_study_is_never_slower_than_one_nozzle():
    """Every cell of the study at most 1.000 as the study prints it (three decimals), and at
    most 1 + 1e-6 unrounded: n drives retracting at once take one drive's time (acceleration
    and jerk per drive) and the whole-program guard compares with the one-nozzle program as
    written (linear2 on the ball was 1.000044)."""
    parts = [p for p in load_manifest(MANIFEST) if p.sha256 is not None]
    if not any(p.entry.group == "shared" for p in parts):
        pytest.skip(f"no shared study mesh found in {SHARED_MODELS}")
    rows = _ratios(parts, {})
    assert len(rows) == len(parts) * len(PRESETS)
    assert [(part, preset, r) for part, preset, r, _ in rows if round(r, 3) > 1.0] == []
    assert max(r for _, _, r, _ in rows) < 1.0 + 1e-6


@pytest.mark.slow
def test_a_part_no_layer_of_which_gains_is_laid_as_by_one_nozzle():
    """linear2 on the 13.8 mm ball: a few layers' plans gain 0.01 s by their own estimate and
    lose it at the next layer's start; the whole program is then no slower than ``single``."""
    mesh = SHARED_MODELS / "ballA.off"
    if not mesh.is_file():
        pytest.skip(f"{mesh} not found")
    cfg = load_config(CONFIGS / "linear2.toml")
    times = [estimate(read_program("b", text=slice_to_text(mesh, c)[0])).total
             for c in (cfg, one_nozzle_config(cfg))]
    assert times[0] <= times[1] * (1.0 + 1e-6)


def _program_moves(prog, a: int, b: int | None) -> Moves:
    return Moves(*(None if getattr(prog.moves, f.name) is None else getattr(prog.moves, f.name)[a:b]
                   for f in fields(Moves)))


@pytest.mark.parametrize("preset,model", [("square4", "star.stl"), ("linear2", "ring.stl"),
                                          ("single", "two_islands.stl")])
def test_rows_are_timed_as_the_program_reads_back(preset, model):
    """Each layer's time from its rows equals the trapezoidal estimate of the same layers in
    the written program read back (the program's start and end lines around them)."""
    cfg = load_config(CONFIGS / f"{preset}.toml", COARSE)
    part = load_part(MODELS / model, machine=cfg.machine)
    layers = slice_part(part, cfg.print)
    chooser = LayerChooser(cfg)
    toolpaths = unwind([chooser.choose(reg).toolpath for reg in make_regions(layers, cfg.print)])
    text = program_text(cfg, program_info(model, part, "mm", 1.0, 0.0), [layers_text(toolpaths)],
                        layers[-1].z)
    assert text == slice_to_text(MODELS / model, cfg, jobs=2)[0]
    prog = read_program(model, text=text)
    per_move = estimate(prog, cfg.machine).time
    first = int(np.flatnonzero(prog.moves.layer >= 0)[0])
    rows = sum(len(tp) for tp in toolpaths)
    expected = np.bincount(prog.moves.layer[first:first + rows], weights=per_move[first:first + rows])
    got = toolpaths_time(toolpaths, cfg, _program_moves(prog, 0, first),
                         _program_moves(prog, first + rows, None))
    assert len(got) == len(layers) > 5
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=0)
    assert got.sum() == pytest.approx(estimate(prog, cfg.machine).total - per_move[:first].sum()
                                      - per_move[first + rows:].sum(), rel=1e-9)


@pytest.mark.parametrize("preset", ["linear2", "square4"])
def test_one_nozzle_candidate_is_the_single_programs_layer_time_for_time(preset):
    """The one-nozzle candidate in the multi-nozzle head is the ``single`` twin's layer: the same
    rows (the other nozzles' E at 0) and so the same time, row by row."""
    cfg = load_config(CONFIGS / f"{preset}.toml", COARSE)
    one = one_nozzle_config(cfg)
    layers = slice_part(load_part(MODELS / "spear.stl", machine=cfg.machine), cfg.print)
    chooser, single = LayerChooser(cfg), LayerPlanner(one)
    regions = make_regions(layers, cfg.print)
    for reg in regions:
        mine = emit_layer(chooser.alone.plan(reg), cfg)
        theirs = emit_layer(single.plan(reg), one)
        assert mine.nozzles == cfg.head.nozzles and theirs.nozzles == 1
        for name in ("kind", "words", "xy", "u", "z", "feed"):
            np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name))
        np.testing.assert_array_equal(mine.e[:, :1], theirs.e)
        assert not mine.e[:, 1:].any()
        np.testing.assert_array_equal(toolpaths_time([mine], cfg), toolpaths_time([theirs], one))


def test_a_layer_goes_to_one_nozzle_where_that_is_faster_and_ties_to_the_simpler_plan():
    """On the ball (smaller than the nozzle pitch) linear2 gains nothing: layers are laid by
    nozzle 1 alone; on the counter-like wide star square4 keeps multi-nozzle layers."""
    cfg = load_config(CONFIGS / "linear2.toml", COARSE)
    layers = slice_part(load_part(MODELS / "sphere_20.stl", machine=cfg.machine), cfg.print)
    chooser = LayerChooser(cfg)
    choices = [chooser.choose(reg) for reg in make_regions(layers, cfg.print)]
    assert all(ch.chosen_s <= ch.single_s for ch in choices)
    assert any(ch.is_single for ch in choices)
    wide = load_config(CONFIGS / "square4.toml", COARSE)
    layers = slice_part(load_part(MODELS / "star.stl", machine=wide.machine), wide.print)
    wide_chooser = LayerChooser(wide)
    picks = [wide_chooser.choose(reg) for reg in make_regions(layers, wide.print)]
    assert sum(not ch.is_single for ch in picks) > len(picks) // 2


def test_guard_lays_the_whole_program_by_nozzle_1_when_the_written_one_is_slower(monkeypatch):
    """Told that nozzle 1 alone would take a millisecond a layer, the pipeline finds its
    written program slower and plans every layer again by nozzle 1 alone (any jobs)."""
    cfg = load_config(CONFIGS / "square4.toml", COARSE)
    real = LayerChooser.choose

    def optimistic(self, reg):
        choice = real(self, reg)
        return choice if self.one_nozzle_only else replace(choice, single_s=1e-3)

    texts = [slice_to_text(MODELS / "star.stl", cfg, jobs=jobs)[0] for jobs in (1, 2)]
    monkeypatch.setattr(LayerChooser, "choose", optimistic)
    fallback = [slice_to_text(MODELS / "star.stl", cfg, jobs=jobs)[0] for jobs in (1, 2)]
    assert fallback[0] == fallback[1] != texts[0] == texts[1]
    prog = read_program("star.gcode", text=fallback[0])
    assert prog.header.nozzles == 4
    assert not (prog.moves.e[:, 1:] > 0).any() and (prog.moves.e[:, 0] > 0).any()
    twin = read_program("twin.gcode", text=slice_to_text(MODELS / "star.stl", one_nozzle_config(cfg))[0])
    np.testing.assert_allclose(estimate(prog, cfg.machine).time[1:], estimate(twin, cfg.machine).time[1:],
                               rtol=0, atol=2e-3)

"""The toolpath between planner and writer: the written program is its rows, the limit check
and the cross-layer step work on it, and one feature enum names every role."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
import shapely

from mnslice.config import load_config
from mnslice.errors import PlanError
from mnslice.features import (FEATURE_COLORS, FEATURE_NAMES, PLANNED_FEATURES, Feature,
                              feature_color)
from mnslice.analysis.crosscheck import toolpath_mismatches
from mnslice.gcode.reader import FEATURE_NAMES as READER_NAMES
from mnslice.gcode.reader import read_program
from mnslice.analysis.simulate import simulate
from mnslice.gcode.writer import layer_text, layers_text, program_text
from mnslice.pipeline import program_info, slice_to_text, write_toolpaths
from mnslice.planner.crosslayer import layer_u_ends, unwind, unwind_shifts, unwound_end
from mnslice.planner.choose import LayerChooser
from mnslice.planner.emit import emit_layers
from mnslice.planner.limits import check_limits, limit_violation
from mnslice.planner.model import LayerPlan, Pass
from mnslice.planner.toolpath import (WORD_E, WORD_F, WORD_U, WORD_XY, WORD_Z, MoveKind,
                                      Toolpath)
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer.model import Layer
from mnslice.slicer.regions import make_regions

from _paths import CONFIGS, MODELS, ROOT

STAR = MODELS / "star.stl"


def _toolpaths(preset: str, strategy: str):
    cfg = load_config(CONFIGS / f"{preset}.toml", {"print": {"strategy": strategy}})
    part = load_part(STAR, machine=cfg.machine)
    layers = slice_part(part, cfg.print)
    chooser = LayerChooser(cfg)   # what the pipeline writes: each layer's chosen toolpath
    toolpaths = unwind([chooser.choose(reg).toolpath for reg in make_regions(layers, cfg.print)])
    return cfg, part, layers, toolpaths


@pytest.mark.parametrize("preset,strategy", [("square4", "fast"), ("square4", "thesis"),
                                             ("linear2", "fast")])
def test_written_program_is_its_toolpaths_move_by_move(preset, strategy):
    cfg, part, layers, toolpaths = _toolpaths(preset, strategy)
    text, n_layers, _ = slice_to_text(STAR, cfg, jobs=2)
    # the toolpaths kept here are exactly what the pipeline (two processes) wrote
    info = program_info(STAR, part, "mm", 1.0, 0.0)
    assert program_text(cfg, info, [layers_text(toolpaths)], layers[-1].z) == text
    prog = read_program("star.gcode", text=text)
    sim = simulate(prog)
    assert n_layers == len(toolpaths) == len(prog.layers)
    assert toolpath_mismatches(prog, toolpaths, sim) == []
    rows = sum(len(tp) for tp in toolpaths)
    first = int(np.flatnonzero(prog.moves.layer == 0)[0])
    assert len(prog.moves) - first - rows == 1            # only the end's lift follows
    e = np.vstack([tp.e for tp in toolpaths])
    np.testing.assert_allclose(e.sum(axis=0), prog.moves.e[first:first + rows].sum(axis=0), rtol=1e-5)
    dep = np.vstack([tp.deposits() for tp in toolpaths])
    assert dep.any(axis=0).all()                           # every nozzle lays beads
    np.testing.assert_allclose(np.where(dep, e, 0).sum(axis=0), sim.filament_mm, rtol=1e-5)
    assert not sim.violations
    # every layer ends with each nozzle retracted, and deposits only primed
    for tp in toolpaths:
        primed = tp.primed()
        assert not primed[-1].any()
        before = np.vstack([np.zeros((1, tp.nozzles), bool), primed[:-1]])
        assert not (tp.deposits() & ~before).any()
    # a cross-check that cannot fail checks nothing: one changed E is found
    bad = list(toolpaths)
    j = int(np.flatnonzero(bad[3].deposits().any(axis=1))[0])
    e3 = bad[3].e.copy()
    e3[j] += 0.01
    bad[3] = replace(bad[3], e=e3)
    assert toolpath_mismatches(prog, bad) == [f"layer 3, move {j} (line "
                                              f"{int(prog.moves.line[np.flatnonzero(prog.moves.layer == 3)[j]])}): E"]


def _pass_plan(cfg, x0: float = -25.0, length: float = 50.0, nozzle: int = 0):
    """One layer: nozzle ``nozzle`` lays y = 0 from ``x0`` for ``length`` mm at U = 0."""
    p = Pass(Feature.SOLID_INFILL, 0.0, np.array([x0, 0.0]), np.array([1.0, 0.0]), length,
             np.array([[float(nozzle), 0.0, length]]), 30.0)
    return [LayerPlan(Layer(0, 0.2, 0.2, shapely.MultiPolygon()), (p,))]


LINEAR2 = {"layout": "linear", "nozzles": 2, "pitch": 20.0}


@pytest.mark.parametrize("limits,message", [
    ((-50.0, 50.0), None),
    ((-30.0, 30.0), "nozzle 2 would leave the travel limits at machine point (45.0, 0.0)"),
    ((-20.0, 80.0), "nozzle 1 would leave the travel limits at machine point (-25.0, 0.0)"),
])
def test_limit_check_refuses_a_nozzle_beyond_the_travel_limits(limits, message):
    cfg = load_config(None, {"head": LINEAR2, "machine": {"x_limits": list(limits)}})
    toolpaths = emit_layers(_pass_plan(cfg), cfg)
    found = limit_violation(toolpaths, cfg.machine, cfg.head.offset_array())
    if message is None:
        assert found is None
        check_limits(toolpaths, cfg.machine, cfg.head.offset_array())
    else:
        assert found.startswith(message)
        with pytest.raises(PlanError, match=re.escape(message)):
            write_toolpaths(toolpaths, cfg, program_info(STAR, load_part(STAR), "mm", 1.0, 0.0))


@pytest.mark.parametrize("radius,nozzle,fails", [
    (30.0, 0, False), (24.0, 0, True),    # nozzle 1 deposits out to 25 mm
    (30.0, 1, True), (46.0, 1, False),    # nozzle 2, 20 mm to its right, out to 45 mm
])
def test_limit_check_refuses_a_deposit_beyond_the_platform(radius, nozzle, fails):
    cfg = load_config(None, {"head": LINEAR2, "machine": {"platform_radius": radius}})
    found = limit_violation(emit_layers(_pass_plan(cfg, nozzle=nozzle), cfg), cfg.machine,
                            cfg.head.offset_array())
    if fails:
        reach = 25.0 if nozzle == 0 else 45.0
        assert found == (f"a nozzle would deposit {reach:.1f} mm from the platform axis, beyond "
                         f"the platform radius {radius:g} mm")
    else:
        assert found is None


def _rows(rows, n: int = 2, index: int = 0, u_shift: float = 0.0) -> Toolpath:
    """A hand-made toolpath: rows ``(kind, words, x, y, u, feed, e (n,))``."""
    m = len(rows)
    kind, words, x, y, u, feed, e = zip(*rows)
    e = np.array(e, float).reshape(m, n)
    return Toolpath(index=index, print_z=0.2, height=0.2, kind=np.array(kind, np.int8),
                    words=np.array(words, np.uint8), xy=np.column_stack([x, y]).astype(float),
                    u=np.array(u, float), z=np.full(m, 0.2), feed=np.array(feed, float), e=e,
                    feature=np.where(np.array(kind)[:, None] == MoveKind.LAYER, -1,
                                     np.full((m, n), int(Feature.GAP_FILL))).astype(np.int16),
                    width=np.where(e > 0, [0.3, 0.6], 0.0), u_shift=u_shift)


NAN = float("nan")


def test_writer_formats_coordinated_moves_and_any_widths():
    """A row turning U while both nozzles deposit (a curved pair), beads of other widths: the
    writer writes the rows as they are."""
    tp = _rows([
        (MoveKind.LAYER, WORD_Z | WORD_F, NAN, NAN, NAN, 600.0, [0, 0]),
        (MoveKind.TRAVEL, WORD_U | WORD_XY | WORD_F, 10.0, 0.0, 0.0, 9000.0, [0, 0]),
        (MoveKind.PRIME, WORD_E | WORD_F, 10.0, 0.0, 0.0, 4800.0, [0.8, 0.8]),
        (MoveKind.DEPOSIT, WORD_U | WORD_XY | WORD_E | WORD_F, 10.0, 5.0, 12.5, 1800.0,
         [0.0312, 0.06241]),
        (MoveKind.RETRACT, WORD_E | WORD_F, 10.0, 5.0, 12.5, 4800.0, [-0.8, -0.8]),
    ], u_shift=720.0)
    assert layer_text(tp).split("\n") == [
        ";LAYER_CHANGE", ";Z:0.2", ";HEIGHT:0.2", ";LAYER:0", "G1 Z0.2 F600",
        ";TYPE:Gap fill", "G0 U720 X10 Y0 F9000", "G1 E0.8:0.8 F4800",
        "G1 U732.5 X10 Y5 E0.0312:0.06241 F1800", "G1 E-0.8:-0.8 F4800"]
    assert tp.deposits().tolist() == [[False, False]] * 3 + [[True, True], [False, False]]
    assert tp.primed()[:, 0].tolist() == [False, False, True, True, False]
    # the platform check holds along a turning move: |R(-U)(P + o_k)| = |P + o_k|, nozzle 2
    # ends at |(30, 5)| = 30.4 mm from the axis
    found = [limit_violation([tp], c.machine, c.head.offset_array()) for c in
             (load_config(None, {"head": LINEAR2, "machine": {"platform_radius": r}}) for r in (30.0, 30.5))]
    assert found == ["a nozzle would deposit 30.4 mm from the platform axis, beyond the platform "
                     "radius 30 mm", None]


def _turns(first: float, last: float, index: int) -> Toolpath:
    return _rows([(MoveKind.LAYER, WORD_Z | WORD_F, NAN, NAN, NAN, 600.0, [0, 0]),
                  (MoveKind.TRAVEL, WORD_U | WORD_F, 0.0, 0.0, first, 9000.0, [0, 0]),
                  (MoveKind.TRAVEL, WORD_U | WORD_F, 0.0, 0.0, last, 9000.0, [0, 0])], index=index)


def _no_moves(index: int) -> Toolpath:
    return _rows([(MoveKind.LAYER, WORD_Z | WORD_F, NAN, NAN, NAN, 600.0, [0, 0])], index=index)


def test_unwinding_turns_the_platform_the_short_way_between_layers():
    layers = [_turns(0.0, 350.0, 0), _no_moves(1), _turns(10.0, -170.0, 2), _turns(170.0, 0.0, 3)]
    assert layer_u_ends(layers) == [(0.0, 350.0, 0.0, 350.0), None, (10.0, -170.0, -170.0, 10.0),
                                    (170.0, 0.0, 0.0, 170.0)]
    # 350 -> 10: +20 degrees (370), not -340; -170 + 360 = 190 -> 170: -20 (no shift)
    assert unwind_shifts(layer_u_ends(layers)) == [0.0, 0.0, 360.0, 0.0]
    assert unwound_end(layer_u_ends(layers)) == 0.0
    assert unwound_end([None, None], u0=720.0) == 720.0
    unwound = unwind(layers)
    assert [tp.u_shift for tp in unwound] == [0.0, 0.0, 360.0, 0.0]
    assert unwound[2].written_u()[1:].tolist() == [370.0, 190.0]
    assert layers[2].u_shift == 0.0                      # the inputs are left as they were
    # runs of layers unwound from where the runs before them end: the same as all at once
    for cut in range(len(layers) + 1):
        head, tail = unwind(layers[:cut]), unwind(layers[cut:], unwound_end(layer_u_ends(layers[:cut])))
        assert [tp.u_shift for tp in head + tail] == [tp.u_shift for tp in unwound]


def test_unwound_star_layers_start_within_half_a_turn_of_the_last():
    _, _, _, toolpaths = _toolpaths("square4", "fast")
    ends = [(tp.written_u()[~np.isnan(tp.u)][[0, -1]]) for tp in toolpaths if tp.u_ends]
    steps = np.array([b[0] - a[1] for a, b in zip(ends[:-1], ends[1:])])
    assert len(steps) > 10 and (np.abs(steps) <= 180.0 + 1e-9).all()
    shifts = np.array([tp.u_shift for tp in toolpaths])
    np.testing.assert_array_equal(shifts % 360.0, 0.0)


def test_one_feature_enum_for_planner_writer_reader_and_viewer():
    contract = ROOT.parent / "shared" / "spec" / "gcode-contract.md"
    if contract.is_file():
        text = contract.read_text()
        listed = text.split("`;TYPE:<name>`")[1].split("\n- ")[0]
        names = re.findall(r"`([^`]+)`", listed)
        assert len(names) >= 12 and set(names) <= set(FEATURE_NAMES), names
    assert [Feature.from_label(f.label) for f in Feature] == list(Feature)
    assert Feature.from_label("no such role") is Feature.OTHER
    assert READER_NAMES == FEATURE_NAMES[: len(READER_NAMES)]      # the reader's indices are these
    assert PLANNED_FEATURES == tuple(f.label for f in list(Feature)[:6])
    assert len(FEATURE_COLORS) == len(FEATURE_NAMES)
    assert feature_color("External perimeter") == Feature.EXTERNAL_PERIMETER.color == "#ff7d38"
    assert feature_color("Skirt/Brim") == "#00876e" and feature_color("nonsense") == "#808080"

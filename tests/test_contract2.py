"""Contract 2 (../shared/spec/gcode-contract.md) in the writer and every reader, read back from
written programs: the version and end lines, ``G92 U`` keeping |U| small, ``;TYPES:`` per-nozzle
features, ``line_widths`` / ``materials``, plate headers, cut-short programs, bad headers."""

from __future__ import annotations

import math
import re
import numpy as np
import pytest

from _paths import CONFIGS, MODELS
from _progs import header
from mnslice.analysis.check import deposition_check
from mnslice.analysis.crosscheck import toolpath_mismatches
from mnslice.analysis.simulate import simulate
from mnslice.analysis.timing import estimate, time_by_feature
from mnslice.cli import main
from mnslice.config import load_config
from mnslice.errors import ConfigError
from mnslice.features import Feature
from mnslice.gcode.reader import read_program
from mnslice.gcode.writer import ProgramInfo, layers_text, program_text
from mnslice.pipeline import slice_to_text
from mnslice.planner import crosslayer
from mnslice.planner.crosslayer import unwind
from mnslice.planner.toolpath import WORD_E, WORD_F, WORD_U, WORD_XY, WORD_Z, MoveKind, Toolpath

LINEAR2 = {"layout": "linear", "nozzles": 2, "pitch": 20.0}
NAN = float("nan")
EXT, PER = int(Feature.EXTERNAL_PERIMETER), int(Feature.PERIMETER)


def _layer(index: int, rows, n: int = 2, features=None) -> Toolpath:
    """A hand-made layer: rows ``(kind, words, x, y, u, feed, e (n,))``, each nozzle laying
    ``features[k]`` (default: gap fill for all)."""
    m = len(rows)
    kind, words, x, y, u, feed, e = zip(*rows)
    e = np.array(e, float).reshape(m, n)
    feats = np.array(features if features is not None else [int(Feature.GAP_FILL)] * n, np.int16)
    feature = np.where(np.array(kind)[:, None] == MoveKind.LAYER, -1, feats[None, :]).astype(np.int16)
    z = 0.2 * (index + 1)
    return Toolpath(index=index, print_z=z, height=0.2, kind=np.array(kind, np.int8),
                    words=np.array(words, np.uint8), xy=np.column_stack([x, y]).astype(float),
                    u=np.array(u, float), z=np.full(m, z), feed=np.array(feed, float), e=e,
                    feature=feature, width=np.where(e > 0, 0.45, 0.0))


def _winding_layer(index: int) -> Toolpath:
    """Travel to U = 0, prime, a coordinated move turning U to 300 while both nozzles deposit,
    retract: unwound layer after layer, the platform winds up 360 degrees a layer."""
    return _layer(index, [
        (MoveKind.LAYER, WORD_Z | WORD_F, NAN, NAN, NAN, 600.0, [0, 0]),
        (MoveKind.TRAVEL, WORD_U | WORD_XY | WORD_F, 10.0, 0.0, 0.0, 9000.0, [0, 0]),
        (MoveKind.PRIME, WORD_E | WORD_F, 10.0, 0.0, 0.0, 4800.0, [0.8, 0.8]),
        (MoveKind.DEPOSIT, WORD_U | WORD_XY | WORD_E | WORD_F, 12.0, 0.0, 300.0, 1800.0, [0.5, 0.6]),
        (MoveKind.RETRACT, WORD_E | WORD_F, 12.0, 0.0, 300.0, 4800.0, [-0.8, -0.8]),
    ])


def _program(cfg, toolpaths, info=None) -> str:
    info = info or ProgramInfo("test.stl", np.eye(3, 4), {})
    return program_text(cfg, info, [layers_text(toolpaths)], toolpaths[-1].print_z)


@pytest.fixture(scope="module")
def cfg2():
    return load_config(None, {"head": LINEAR2})


# ---------------------------------------------------------------- version and end lines
def test_every_program_states_contract_2_and_ends_with_the_end_line(cfg2):
    text = _program(cfg2, unwind([_winding_layer(i) for i in range(3)]))
    lines = text.split("\n")
    assert "; mnslice:contract = 2" in lines[:3]
    assert text.endswith("\n; mnslice:end\n") and lines[-2] == "; mnslice:end"
    prog = read_program("p", text=text)
    assert prog.header.contract == 2 and prog.header.ended is True


# ---------------------------------------------------------------- G92 U
def test_g92_u_keeps_u_below_720_on_a_long_winding_print(cfg2, monkeypatch):
    layers = [_winding_layer(i) for i in range(60)]
    text = _program(cfg2, unwind(layers))
    monkeypatch.setattr(crosslayer, "RENAME_ABOVE", math.inf)
    wound = _program(cfg2, unwind(layers))        # the same plan without renaming
    monkeypatch.undo()
    lines = text.split("\n")
    renames = [i for i, ln in enumerate(lines) if ln.startswith("G92 U")]
    assert len(renames) > 10 and "G92 U" not in wound
    for i in renames:   # only between layers: right after ;LAYER:, before the layer's first move
        assert lines[i - 1].startswith(";LAYER:") and lines[i + 1].startswith("G1 Z")
    prog, plain = read_program("p", text=text), read_program("p", text=wound)
    u = np.r_[prog.moves.start[:, 3], prog.moves.end[:, 3]]
    assert np.abs(u).max() < 720.0
    assert np.abs(plain.moves.end[:, 3]).max() > 60 * 300.0  # it did wind up
    # each rename is the current U plus whole turns, and renames without moving
    before = [float(re.search(r"U(-?[\d.]+)", next(ln for ln in reversed(lines[:i])
                                                     if re.match(r"G[01] .*U", ln))).group(1))
              for i in renames]
    after = [float(lines[i][5:]) for i in renames]
    turns = (np.array(before) - np.array(after)) / 360.0
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-6)
    assert (np.round(turns) != 0).all()
    # no time, no motion: the same moves (U by whole turns), times, deposits and platform turning
    assert len(prog.moves) == len(plain.moves)
    du = prog.moves.end[:, 3] - prog.moves.start[:, 3]
    np.testing.assert_allclose(du, plain.moves.end[:, 3] - plain.moves.start[:, 3], atol=1e-9)
    np.testing.assert_allclose(estimate(prog).time, estimate(plain).time, rtol=1e-12, atol=1e-12)
    a, b = simulate(prog), simulate(plain)
    assert a.u_travel_deg == pytest.approx(b.u_travel_deg)
    np.testing.assert_allclose(a.deposits.a, b.deposits.a, atol=2e-3)
    np.testing.assert_allclose(a.deposits.b, b.deposits.b, atol=2e-3)
    assert a.retract_balance_ok
    # the planner's row times (never-slower guard) see the renames as the read-back does
    from mnslice.analysis.timing import time_by_layer
    from mnslice.planner.rowtime import toolpaths_time
    row_s = toolpaths_time(unwind(layers), cfg2)
    np.testing.assert_allclose(row_s[1:-1], time_by_layer(prog, estimate(prog))[1:-1], rtol=1e-9)
    # the written rows are the toolpaths (U and all), and a parallel read gives the same
    assert toolpath_mismatches(prog, unwind(layers), simulate(prog)) == []
    from mnslice.gcode import reader as reader_mod
    monkeypatch.setattr(reader_mod, "PARALLEL_MIN_BYTES", 0)
    par = reader_mod._read_parallel("p", text, 2)
    assert par is not None, "a G92 U between layers sent the read back to one process"
    np.testing.assert_array_equal(par.moves.start, prog.moves.start)
    np.testing.assert_array_equal(par.moves.end, prog.moves.end)


def test_renames_do_not_depend_on_where_the_layers_are_cut():
    layers = [_winding_layer(i) for i in range(12)]
    whole = unwind(layers)
    for cut in (1, 5, 11):
        head = unwind(layers[:cut])
        u0 = crosslayer.unwound_end(crosslayer.layer_u_ends(layers[:cut]))
        tail = unwind(layers[cut:], u0)
        assert [(tp.u_shift, tp.u_rename) for tp in head + tail] == \
               [(tp.u_shift, tp.u_rename) for tp in whole]


# ---------------------------------------------------------------- ;TYPES:
def _pair_layer(index: int, features) -> Toolpath:
    """Both nozzles deposit along X for 10 mm, nozzle k laying ``features[k]``."""
    return _layer(index, [
        (MoveKind.LAYER, WORD_Z | WORD_F, NAN, NAN, NAN, 600.0, [0, 0]),
        (MoveKind.TRAVEL, WORD_U | WORD_XY | WORD_F, 0.0, 5.0, 0.0, 9000.0, [0, 0]),
        (MoveKind.PRIME, WORD_E | WORD_F, 0.0, 5.0, 0.0, 4800.0, [0.8, 0.8]),
        (MoveKind.DEPOSIT, WORD_XY | WORD_E | WORD_F, 10.0, 5.0, 0.0, 1800.0, [0.3, 0.3]),
        (MoveKind.RETRACT, WORD_E | WORD_F, 10.0, 5.0, 0.0, 4800.0, [-0.8, -0.8]),
    ], features=features)


def test_types_line_gives_each_nozzle_its_feature(cfg2):
    tps = unwind([_pair_layer(0, [EXT, PER]), _pair_layer(1, [EXT, EXT])])
    text = _program(cfg2, tps)
    assert text.count(";TYPES:") == 1
    assert ";TYPE:External perimeter\n;TYPES:External perimeter|Perimeter\n" in text
    prog = read_program("p", text=text)
    sim = simulate(prog)
    dep = sim.deposits
    got = sorted(zip(dep.layer.tolist(), dep.nozzle.tolist(), dep.feature.tolist()))
    assert got == [(0, 0, EXT), (0, 1, PER), (1, 0, EXT), (1, 1, EXT)]
    # time by feature: the mixed move's time shared between its two nozzles' features
    tm = estimate(prog)
    by = time_by_feature(prog, tm)
    assert sum(by.values()) == pytest.approx(tm.total)
    mv = prog.moves
    row0 = int(np.flatnonzero((mv.layer == 0) & sim.depositing.any(axis=1))[0])
    row1 = int(np.flatnonzero((mv.layer == 1) & sim.depositing.any(axis=1))[0])
    assert by["Perimeter"] == pytest.approx(tm.time[row0] / 2)
    # version 1 readers' view: ;TYPE: alone still names nozzle 1's feature
    assert mv.feature[row0] == EXT and mv.feature[row1] == EXT


def test_types_line_names_the_first_depositing_nozzle_and_leaves_idle_ones_empty():
    cfg4 = load_config(CONFIGS / "square4.toml")
    tp = _layer(0, [
        (MoveKind.LAYER, WORD_Z | WORD_F, NAN, NAN, NAN, 600.0, [0, 0, 0, 0]),
        (MoveKind.TRAVEL, WORD_U | WORD_XY | WORD_F, 0.0, 5.0, 0.0, 9000.0, [0, 0, 0, 0]),
        (MoveKind.PRIME, WORD_E | WORD_F, 0.0, 5.0, 0.0, 4800.0, [0, 0.8, 0, 0.8]),
        (MoveKind.DEPOSIT, WORD_XY | WORD_E | WORD_F, 10.0, 5.0, 0.0, 1800.0, [0, 0.3, 0, 0.3]),
        (MoveKind.RETRACT, WORD_E | WORD_F, 10.0, 5.0, 0.0, 4800.0, [0, -0.8, 0, -0.8]),
    ], n=4, features=[EXT, PER, EXT, EXT])
    text = _program(cfg4, unwind([tp]))
    assert ";TYPE:Perimeter\n;TYPES:|Perimeter||External perimeter\n" in text
    dep = simulate(read_program("p", text=text)).deposits
    assert sorted(zip(dep.nozzle.tolist(), dep.feature.tolist())) == [(1, PER), (3, EXT)]


@pytest.fixture(scope="module")
def pair_program():
    """The 25 mm square by a linear 2-nozzle head, thesis: perimeter pairs."""
    cfg = load_config(CONFIGS / "linear2.toml", {"print": {"strategy": "thesis"}})
    return slice_to_text(MODELS / "square_25.stl", cfg, jobs=2)[0]


def test_pair_passes_type_their_inner_loop_as_perimeter(pair_program):
    assert ";TYPES:External perimeter|Perimeter" in pair_program
    prog = read_program("p", text=pair_program)
    dep = simulate(prog).deposits
    mid = 0.5 * (dep.a + dep.b)
    r = np.abs(mid).max(axis=1)   # the square's outline is |x| or |y| = 12.5
    for f, lo, hi in ((EXT, 12.5 - 0.45, 12.5), (PER, 12.5 - 2 * 0.45, 12.5 - 0.45)):
        sel = dep.feature == f
        assert sel.sum() > 100
        share = np.mean((r[sel] > lo - 0.05) & (r[sel] < hi + 0.05))
        assert share > 0.99, (f, share)
    # nozzle 2 lays the inner loop on pair passes: some of its deposits are Perimeter
    assert np.any((dep.nozzle == 1) & (dep.feature == PER))


# ---------------------------------------------------------------- line_widths / materials
def test_line_widths_and_materials_reach_the_header_and_the_check(cfg2, tmp_path):
    cfg = load_config(None, {"head": {**LINEAR2, "line_widths": [0.45, 0.9],
                                      "nozzle_diameters": [0.4, 0.8], "materials": ["PLA", "TPU"]}})
    text = _program(cfg, unwind([_pair_layer(0, [EXT, EXT])]))
    assert "; mnslice:line_widths = 0.45 0.9\n" in text
    assert "; mnslice:materials = PLA TPU\n" in text
    prog = read_program("p", text=text)
    assert prog.header.line_widths.tolist() == [0.45, 0.9]
    assert prog.header.materials == ("PLA", "TPU")
    assert "line_widths" not in prog.header.extra
    # both nozzles laid the same E per mm: nozzle 2's bead (0.9 stated) is half as thick
    import shapely
    region = shapely.box(-1, 0, 30, 10)
    chk = deposition_check(simulate(prog), [region])
    ratio = 0.3 / 10.0 / cfg.e_per_mm(0.2)     # E per mm laid / E per mm of a 0.45 bead
    assert chk["flow_error_by_nozzle"][0] == pytest.approx(abs(ratio - 1), abs=1e-3)
    assert chk["flow_error_by_nozzle"][1] == pytest.approx(abs(ratio / 2 - 1), abs=1e-3)
    plain = read_program("p", text=_program(cfg2, unwind([_pair_layer(0, [EXT, EXT])])))
    assert plain.header.line_widths is None and plain.header.materials == ()
    assert plain.header.nozzle_widths.tolist() == [0.45, 0.45]


@pytest.mark.parametrize("head,words", [
    ({"line_widths": [0.45]}, "line_widths: 1 values given for 2 nozzles"),
    ({"materials": ["PLA", "PLA", "PLA"]}, "materials: 3 values given for 2 nozzles"),
    ({"materials": ["P LA", "PLA"]}, "materials"),
    ({"line_widths": [0.45, -1.0]}, "line_widths"),
])
def test_per_nozzle_config_lists_are_checked(head, words, tmp_path, capsys):
    with pytest.raises(ConfigError) as err:
        load_config(None, {"head": {**LINEAR2, **head}})
    assert words in str(err.value) and "\n" not in str(err.value)
    path = tmp_path / "c.toml"
    path.write_text("[head]\nnozzles = 2\nline_widths = [0.45]\n")
    capsys.readouterr()
    assert main(["slice", str(MODELS / "cube_10.stl"), "--config", str(path),
                 "-o", str(tmp_path / "o.gcode")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "line_widths" in err[0]
    assert not (tmp_path / "o.gcode").exists()


# ---------------------------------------------------------------- plates
def test_plate_header_is_read_back_part_by_part(cfg2):
    t1 = np.hstack([np.eye(3), [[10.0], [0.0], [0.0]]])
    t2 = np.hstack([np.eye(3), [[-10.0], [5.0], [0.0]]])
    info = ProgramInfo("", np.eye(3, 4), {}, parts=(("bolt.stl", t1), ("bolt.stl", t2)))
    text = _program(cfg2, unwind([_pair_layer(0, [EXT, EXT])]), info)
    prog = read_program("p", text=text)
    h = prog.header
    assert [name for name, _ in h.parts] == ["bolt.stl", "bolt.stl"]
    np.testing.assert_array_equal(h.parts[0][1], t1)
    np.testing.assert_array_equal(h.parts[1][1], t2)
    assert h.source == "bolt.stl"
    np.testing.assert_array_equal(h.transform, t1)
    one = read_program("p", text=_program(cfg2, unwind([_pair_layer(0, [EXT, EXT])])))
    assert one.header.parts == () and one.header.source == "test.stl"


# ---------------------------------------------------------------- cut short
def _written(tmp_path, cfg2, layers: int = 6) -> tuple:
    text = _program(cfg2, unwind([_pair_layer(i, [EXT, PER]) for i in range(layers)]))
    return text, tmp_path / "p.gcode"


@pytest.mark.parametrize("cut", ["layer", "mid-line", "end-line"])
def test_a_program_cut_short_is_refused_unless_allowed(cut, cfg2, tmp_path, capsys):
    text, path = _written(tmp_path, cfg2)
    if cut == "layer":     # cut after layer 3's moves: whether it was whole is not known
        short = text[:text.index(";LAYER_CHANGE\n;Z:1\n")]
        last = 2
    elif cut == "mid-line":  # in the middle of layer 4's deposit line
        at = text.index("G1 X10 Y5", text.index(";LAYER:4\n"))
        short = text[:at + 6]
        last = 3
    else:                  # only the end line is missing (the end G-code was written)
        short = text[:text.index("; mnslice:end")]
        last = 5
    path.write_text(short)
    capsys.readouterr()
    assert main(["simulate", str(path)]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert err == [f"error: {path} is cut short after layer {last} (no '; mnslice:end' line); "
                   f"--allow-partial reads what is there"] and cap.out == ""
    assert main(["simulate", str(path), "--allow-partial"]) == 0
    out = capsys.readouterr().out
    assert "partial:" in out and f"cut short after layer {last}" in out
    assert main(["simulate", str(path), "--allow-partial", "--json"]) == 0
    import json
    res = json.loads(capsys.readouterr().out)
    assert res["partial"].startswith(f"{path} is cut short after layer {last}")
    assert res["layers"] == {"layer": 4, "mid-line": 5, "end-line": 6}[cut]
    # the whole program is fine; a version-1 program has no end line and is not cut short
    path.write_text(text)
    assert main(["simulate", str(path), "--json"]) == 0
    v1 = header() + ";LAYER_CHANGE\n;Z:0.2\n;HEIGHT:0.2\n;LAYER:0\n;TYPE:Perimeter\n" \
        "G0 X0 Y0 Z0.2 F7200\nG1 X10 Y0 E0.5:0.5 F1800\n"
    path.write_text(v1)
    capsys.readouterr()
    assert main(["simulate", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["contract"] == 1
    assert read_program(path).header.ended is None


# ---------------------------------------------------------------- bad headers
BAD_HEADERS = [
    ("offsets-count", "; mnslice:offsets = 0,0 20,0", "; mnslice:offsets = 0,0 20,0 40,0",
     "header offsets: 3 pairs for 2 nozzles"),
    ("diameters-count", "; mnslice:nozzle_diameters = 0.4 0.4",
     "; mnslice:nozzle_diameters = 0.4 0.4 0.4", "header nozzle_diameters: 3 values for 2 nozzles"),
    ("line-widths-count", "; mnslice:line_width = 0.45",
     "; mnslice:line_width = 0.45\n; mnslice:line_widths = 0.45", "header line_widths: 1 values for 2"),
    ("line-widths-zero", "; mnslice:line_width = 0.45",
     "; mnslice:line_width = 0.45\n; mnslice:line_widths = 0.45 0", "header line_widths: each"),
    ("materials-count", "; mnslice:line_width = 0.45",
     "; mnslice:line_width = 0.45\n; mnslice:materials = PLA", "header materials: 1 names for 2"),
    ("transform-short", "; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0",
     "; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1", "header transform: expected 12 numbers"),
    ("transform-word", "; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0",
     "; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 x", "header transform: not a list"),
    ("parts-count", "; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0\n; mnslice:source = test.stl",
     "; mnslice:parts = 3\n; mnslice:part = 1 a.stl 1 0 0 0 0 1 0 0 0 0 1 0\n"
     "; mnslice:part = 2 a.stl 1 0 0 0 0 1 0 0 0 0 1 0", "header parts: 3 parts but 2"),
    ("part-transform", "; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0\n; mnslice:source = test.stl",
     "; mnslice:parts = 1\n; mnslice:part = 1 a.stl 1 0 0 0 0 1 0 0 0", "header part: expected"),
    ("part-number", "; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0\n; mnslice:source = test.stl",
     "; mnslice:parts = 1\n; mnslice:part = 2 a.stl 1 0 0 0 0 1 0 0 0 0 1 0", "header part: expected"),
    ("parts-and-transform", "; mnslice:source = test.stl",
     "; mnslice:source = test.stl\n; mnslice:parts = 1\n"
     "; mnslice:part = 1 a.stl 1 0 0 0 0 1 0 0 0 0 1 0", "header has both"),
    ("part-without-parts", "; mnslice:source = test.stl",
     "; mnslice:source = test.stl\n; mnslice:part = 1 a.stl 1 0 0 0 0 1 0 0 0 0 1 0",
     "'; mnslice:part' lines but no"),
]


@pytest.mark.parametrize("old,new,words", [c[1:] for c in BAD_HEADERS], ids=[c[0] for c in BAD_HEADERS])
def test_a_header_that_contradicts_itself_is_one_error_line(old, new, words, cfg2, tmp_path, capsys):
    text = _program(cfg2, unwind([_pair_layer(0, [EXT, EXT])]))
    assert old in text
    path = tmp_path / "bad.gcode"
    path.write_text(text.replace(old, new, 1))
    for cmd in (["simulate", str(path), "--json"], ["view", str(path), "--png", str(tmp_path / "v.png")]):
        capsys.readouterr()
        assert main(cmd) == 2
        cap = capsys.readouterr()
        err = cap.err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: line ") and words in err[0], err
        assert "Traceback" not in cap.err and cap.out == ""
    assert not (tmp_path / "v.png").exists()


def test_types_line_with_the_wrong_count_is_one_error_line(cfg2, tmp_path, capsys):
    text = _program(cfg2, unwind([_pair_layer(0, [EXT, PER])]))
    path = tmp_path / "bad.gcode"
    path.write_text(text.replace(";TYPES:External perimeter|Perimeter", ";TYPES:Perimeter"))
    capsys.readouterr()
    assert main(["simulate", str(path), "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ";TYPES: line has 1 names for 2 nozzles" in err[0]


"""Reading a program back (``simulate``, ``view``, the reader): bad values and sizes are user errors.

Every bad word is one line ``error: line N: ...`` on stderr with the word's own line N and exit
status 2, never a traceback, an internal error or a silent NaN; a header that declares absurd
sizes is refused before anything is allocated for them; ``view``'s layer options are checked;
``simulate --json`` is strict JSON (no NaN / Infinity). The parallel read (``jobs=2``) refuses
the same words at the same lines as the one-process read.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pytest

from _paths import MODELS
from _progs import header
from mnslice.cli import main
from mnslice.cli.view_cmd import parse_layers
from mnslice.errors import GcodeError
from mnslice.gcode import reader as reader_mod
from mnslice.gcode.reader import read_program

OFFSETS = {1: "0,0", 2: "0,0 20,0", 4: "0,0 20,0 40,0 60,0"}
TEN_MILLION_DIGITS = "1" * 10_000_000


def program(bad: str = "", n: int = 2) -> str:
    """A one-layer ``n``-nozzle program; ``bad`` (if given) is the line after its second move."""
    e = ":".join(["0.5"] * n)
    lines = [";LAYER_CHANGE", ";Z:0.2", ";HEIGHT:0.2", ";LAYER:0", ";TYPE:Perimeter",
             "G0 X0 Y0 Z0.2 F7200", f"G1 X10 Y0 E{e} F1800", bad, f"G1 X0 Y10 E{e}"]
    return header(n, OFFSETS[n]) + "\n".join(ln for ln in lines if ln) + "\n"


def line_of(text: str, line: str) -> int:
    """1-based number of the first line of ``text`` that is ``line``."""
    return text.split("\n").index(line) + 1


def run_inproc(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def run_sub(*args, cwd) -> tuple[int, str, str]:
    env = dict(os.environ, COLUMNS="80")
    env.pop("MNSLICE_DEBUG", None)
    r = subprocess.run([sys.executable, "-m", "mnslice.cli", *map(str, args)], capture_output=True,
                       text=True, cwd=cwd, env=env, timeout=120)
    return r.returncode, r.stdout, r.stderr


def one_error_line(rc: int, out: str, err: str, starts: str = "error: ") -> str:
    """The single ``error:`` line of a refused run (exit 2, no traceback, nothing on stdout)."""
    assert "Traceback" not in out + err, err
    assert rc == 2, f"exit status {rc}, stderr {err[:500]!r}"
    lines = err.splitlines()
    assert len(lines) == 1, f"stderr is not one line: {err[:500]!r}"
    assert lines[0].startswith(starts), lines[0][:300]
    assert "internal error" not in lines[0] and len(lines[0]) < 300, lines[0][:300]
    assert out == ""
    return lines[0]


def strict_json(text: str) -> dict:
    """``json.loads`` that refuses NaN, Infinity and -Infinity."""
    def refuse(name):
        raise AssertionError(f"{name} in JSON output")
    return json.loads(text, parse_constant=refuse)


# ---------------------------------------------------------------- bad words in a move line
#: (id, bad line, nozzles, words the message names)
BAD_WORDS = [
    ("Xnan", "G1 Xnan Y0 E0.5:0.5", 2, ["'Xnan'", "not a finite number"]),
    ("Xinf", "G1 Xinf Y0 E0.5:0.5", 2, ["'Xinf'", "not a finite number"]),
    ("X1e308", "G1 X1e308 Y0 E0.5:0.5", 2, ["X1e+308", "out of range"]),
    ("Unan", "G1 Unan", 2, ["'Unan'", "not a finite number"]),
    ("Znan", "G1 Znan", 2, ["'Znan'", "not a finite number"]),
    ("G0-Xnan-Z", "G0 Xnan Y0 Z0.2", 2, ["'Xnan'"]),
    ("E1:inf:0:0", "G1 E1:inf:0:0", 4, ["'E1:inf:0:0'", "not a finite number"]),
    ("XY-E1:inf:0:0", "G1 X5 Y5 E1:inf:0:0", 4, ["'E1:inf:0:0'", "not a finite number"]),
    ("E1:nan:2:3", "G1 X5 Y5 E1:nan:2:3", 4, ["'E1:nan:2:3'", "not a finite number"]),
    ("E-nan-one-nozzle", "G1 X5 Y5 Enan", 1, ["'Enan'"]),
    ("F-100", "G1 X5 Y5 E0.5:0.5 F-100", 2, ["'F-100'", "negative"]),
    ("F-100-alone", "G1 F-100", 2, ["'F-100'", "negative"]),
    ("Fnan", "G1 X5 Y5 E0.5:0.5 Fnan", 2, ["'Fnan'", "not a finite number"]),
    ("G92-Xnan", "G92 Xnan", 2, ["'Xnan'"]),
    ("G4-Pnan", "G4 Pnan", 2, ["'Pnan'"]),
    ("M203-Xinf", "M203 Xinf", 2, ["'Xinf'"]),
    ("Z-comment-nan", ";Z:nan", 2, ["not a finite number"]),
    ("ten-million-digits", f"G1 X{TEN_MILLION_DIGITS} Y0 E0.5:0.5", 2, ["line longer than"]),
    ("long-zero", "G1 X0." + "0" * 100 + " Y0 E0.5:0.5", 2, ["102 characters"]),
]


@pytest.mark.parametrize("bad,n,words", [c[1:] for c in BAD_WORDS], ids=[c[0] for c in BAD_WORDS])
def test_bad_word_is_refused_with_its_line(bad, n, words, tmp_path, capsys):
    text = program(bad, n)
    path = tmp_path / "bad.gcode"
    path.write_text(text)
    line = one_error_line(*run_inproc(capsys, "simulate", path, "--json"),
                          starts=f"error: line {line_of(text, bad)}: ")
    for w in words:
        assert w in line, line


@pytest.mark.parametrize("case", ["Xnan", "XY-E1:inf:0:0", "ten-million-digits"])
def test_bad_word_in_a_subprocess_and_in_view(case, tmp_path, capsys):
    bad, n = next((c[1], c[2]) for c in BAD_WORDS if c[0] == case)
    text = program(bad, n)
    path = tmp_path / "bad.gcode"
    path.write_text(text)
    starts = f"error: line {line_of(text, bad)}: "
    one_error_line(*run_sub("simulate", path, "--json", cwd=tmp_path), starts=starts)
    one_error_line(*run_inproc(capsys, "view", path, "--png", tmp_path / "v.png"), starts=starts)
    assert not (tmp_path / "v.png").exists()


def test_good_numbers_still_read():
    """Large but sane values, F0 and exponents are accepted as before."""
    p = read_program("x", text=program("G1 X1.5e2 Y-0.25 U720000 E0.5:0.5 F0"))
    np.testing.assert_allclose(p.moves.end[2], [150.0, -0.25, 0.2, 720000.0])
    assert p.moves.feed[2] == 0.0 and np.isfinite(p.moves.e).all()


# ---------------------------------------------------------------- the parallel read
def layered_program(layers: int = 40, n: int = 2) -> str:
    """``layers`` layers whose moves are fast-path ``G1 X Y E`` lines (no G0, no F, no Z after
    the first layer), so every later run of layers starts with Z, U and F unknown."""
    e = ":".join(["0.3"] * n)
    out = [header(n, OFFSETS[n]), "G1 Z0.2 U5 F1800\n"]
    for L in range(layers):
        out.append(f";LAYER_CHANGE\n;Z:{0.2 * (L + 1):.1f}\n;HEIGHT:0.2\n;LAYER:{L}\n")
        out.append("".join(f"G1 X{(j * 7 + L) % 50}.5 Y{(j * 3) % 40}.25 E{e}\n" for j in range(60)))
    return "".join(out)


def test_parallel_read_fills_unknown_position_like_one_process(monkeypatch):
    monkeypatch.setattr(reader_mod, "PARALLEL_MIN_BYTES", 0)
    text = layered_program()
    one = read_program("p", text=text)
    par = reader_mod._read_parallel("p", text, 2)
    assert par is not None, "the parallel scan was not taken"
    for name in ("start", "end", "e", "feed", "line", "layer"):
        assert np.array_equal(getattr(one.moves, name), getattr(par.moves, name)), name
    assert np.isfinite(par.moves.end).all() and (par.moves.feed == 1800).all()
    assert (par.moves.end[:, 2:] == [0.2, 5.0]).all()


@pytest.mark.parametrize("bad", ["G1 Xnan Y5 E0.3:0.3", "G1 X5 Y5 E0.3:inf", "G1 X5 Y5 E0.3:0.3 Fnan",
                                 "G1 X1e308 Y5 E0.3:0.3", "G1 Unan", "G1 X5 Y5 E0.3:0.3 F-100"])
@pytest.mark.parametrize("where", ["first move of a late layer", "middle of a late layer"])
def test_parallel_read_refuses_the_same_word_at_the_same_line(bad, where, monkeypatch):
    monkeypatch.setattr(reader_mod, "PARALLEL_MIN_BYTES", 0)
    lines = layered_program().split("\n")
    at = [i for i, ln in enumerate(lines) if ln == ";LAYER:30"][0] + 1
    at += 0 if where.startswith("first") else 20
    text = "\n".join(lines[:at] + [bad] + lines[at:])
    errors = []
    for jobs in (1, 2):
        with pytest.raises(GcodeError) as err:
            read_program("p", text=text, jobs=jobs)
        errors.append((err.value.line, str(err.value)))
    assert errors[0] == errors[1]
    assert errors[0][0] == at + 1


# ---------------------------------------------------------------- header sizes
HEADERS = [
    ("nozzles-1e9", "; mnslice:nozzles = 2", "; mnslice:nozzles = 1000000000", "nozzles"),
    ("nozzles-0", "; mnslice:nozzles = 2", "; mnslice:nozzles = 0", "nozzles"),
    ("nozzles-minus-1", "; mnslice:nozzles = 2", "; mnslice:nozzles = -1", "nozzles"),
    ("nozzles-2.5", "; mnslice:nozzles = 2", "; mnslice:nozzles = 2.5", "nozzles"),
    ("nozzles-nan", "; mnslice:nozzles = 2", "; mnslice:nozzles = nan", "nozzles"),
    ("nozzles-inf", "; mnslice:nozzles = 2", "; mnslice:nozzles = inf", "nozzles"),
    ("offsets-nan", "; mnslice:offsets = 0,0 20,0", "; mnslice:offsets = 0,0 nan,0", "offsets"),
    ("offsets-inf", "; mnslice:offsets = 0,0 20,0", "; mnslice:offsets = inf,0 20,0", "offsets"),
    ("filament-0", "; mnslice:filament_diameter = 1.75", "; mnslice:filament_diameter = 0",
     "filament_diameter"),
    ("line-width-nan", "; mnslice:line_width = 0.45", "; mnslice:line_width = nan", "line_width"),
    ("contract-inf", "; mnslice:contract = 1", "; mnslice:contract = inf", "contract"),
]


@pytest.fixture(scope="module")
def warm_cli(tmp_path_factory):
    """Run one good ``simulate`` first, so imports do not count in the allocation budget."""
    path = tmp_path_factory.mktemp("warm") / "good.gcode"
    path.write_text(program())
    assert main(["simulate", str(path), "--json"]) == 0


@pytest.mark.parametrize("mesh", [False, True], ids=["", "mesh"])
@pytest.mark.parametrize("old,new,key", [c[1:] for c in HEADERS], ids=[c[0] for c in HEADERS])
def test_bad_header_size_is_refused_quickly(old, new, key, mesh, warm_cli, tmp_path, capsys):
    text = program().replace(old, new)
    assert new in text
    path = tmp_path / "bad.gcode"
    path.write_text(text)
    args = ["simulate", path, "--json"] + (["--mesh", MODELS / "cube_10.stl"] if mesh else [])
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        res = run_inproc(capsys, *args)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 5.0
    assert peak < 20e6, f"{peak / 1e6:.0f} MB allocated"
    line = one_error_line(*res, starts=f"error: line {line_of(text, new)}: header {key}")
    assert "bad number in word" not in line


def test_huge_nozzle_count_in_a_subprocess(tmp_path):
    path = tmp_path / "bad.gcode"
    path.write_text(program().replace("nozzles = 2", "nozzles = 1000000000"))
    t0 = time.perf_counter()
    line = one_error_line(*run_sub("simulate", path, cwd=tmp_path), starts="error: line 2: ")
    assert time.perf_counter() - t0 < 20 and "from 1 to 64" in line


# ---------------------------------------------------------------- view options
@pytest.fixture(scope="module")
def three_layers(tmp_path_factory):
    e = "0.5:0.5"
    body = "".join(f";LAYER_CHANGE\n;Z:{0.2 * (L + 1):.1f}\n;HEIGHT:0.2\n;LAYER:{L}\n;TYPE:Perimeter\n"
                   f"G0 X0 Y0 Z{0.2 * (L + 1):.1f} F7200\nG1 X10 Y0 E{e} F1800\nG1 X10 Y10 E{e}\n"
                   for L in range(3))
    path = tmp_path_factory.mktemp("view") / "three.gcode"
    path.write_text(header() + body)
    return path


@pytest.mark.parametrize("args,words", [
    (["--layers", "1,,2"], ["--layers", "'1,,2'"]),
    (["--layers", "2-1"], ["--layers"]),
    (["--layers", "0-2:0"], ["--layers"]),
    (["--layers", "-5"], ["--layers"]),
    (["--layers", "5-10000000000"], ["no layers in 5-10000000000", "3 layers"]),
    (["--layers", "99999999999999999999999"], ["layer 99999999999999999999999 out of range"]),
    (["--layers", "0-2", "--max-layers", "0"], ["--max-layers 0", "at least 1"]),
    (["--layers", "0-2", "--max-layers", "-3"], ["--max-layers -3"]),
    (["--head-at", "-5"], ["--head-at -5"]),
    (["--head-at", "0"], ["--head-at 0"]),
], ids=lambda v: " ".join(v) if isinstance(v, list) and v[0].startswith("-") else "")
def test_view_option_refused(args, words, three_layers, tmp_path, capsys):
    png = tmp_path / "v.png"
    line = one_error_line(*run_inproc(capsys, "view", three_layers, "--png", png, *args))
    for w in words:
        assert w in line, line
    assert not png.exists()


def test_view_huge_range_is_bounded_by_the_program(three_layers, tmp_path, capsys):
    png = tmp_path / "v.png"
    t0 = time.perf_counter()
    rc, out, err = run_inproc(capsys, "view", three_layers, "--layers", "0-10000000000:1", "--png", png)
    assert rc == 0, err
    assert time.perf_counter() - t0 < 30 and png.stat().st_size > 1000


@pytest.mark.parametrize("text,available,expected", [
    ("0-10000000000:1", [0, 1, 2], [0, 1, 2]),
    ("1-10000000000:2", list(range(8)), [1, 3, 5, 7]),
    ("0-99999999999999999999999:99999999999999999999", [0, 1, 2], [0]),
    ("3-5", [0, 2, 4, 6], [4]),
    ("5, 0-1", list(range(8)), [0, 1, 5]),
    ("all", [2, 3], [2, 3]),
])
def test_parse_layers(text, available, expected):
    assert parse_layers(text, available) == expected


# ---------------------------------------------------------------- no layer markers
def test_program_without_layer_markers(tmp_path, capsys):
    text = header() + "G0 X0 Y0 Z0.2 F6000\nG1 X10 Y0 E0.5:0.5 F1800\nG1 X10 Y10 E0.5:0.5\n"
    path = tmp_path / "flat.gcode"
    path.write_text(text)
    line = one_error_line(*run_inproc(capsys, "view", path, "--png", tmp_path / "v.png"))
    assert "no layer markers" in line and "4 deposits" in line and "no deposits" not in line
    rc, out, err = run_inproc(capsys, "simulate", path, "--json")
    res = strict_json(out)
    assert rc == 0 and res["layers"] == 0 and res["deposited_mm"] == pytest.approx(40.0)


# ---------------------------------------------------------------- strict JSON
@pytest.mark.parametrize("body,rip,concurrency", [
    ("", None, None),                                                    # no moves at all
    (";LAYER_CHANGE\n;Z:0.2\nG0 X10 Y10 F6000\nG1 E-0.5:-0.5\n", None, None),    # travel only
    (";LAYER_CHANGE\n;Z:0.2\n;TYPE:Perimeter\nG1 X10 Y0 Z0.2 E0.5:0 F1800\n", 0.0, 1.0),
    (";LAYER_CHANGE\n;Z:0.2\n;TYPE:Internal infill\nG1 X10 Y0 Z0.2 E0.5:0.5 F1800\n", None, 2.0),
])
@pytest.mark.parametrize("mesh", [False, True], ids=["", "mesh"])
def test_json_has_no_nan_or_infinity(body, rip, concurrency, mesh, tmp_path, capsys):
    path = tmp_path / "p.gcode"
    path.write_text(header() + body)
    args = ["simulate", path, "--json"] + (["--mesh", MODELS / "cube_10.stl"] if mesh else [])
    rc, out, err = run_inproc(capsys, *args)
    assert rc == 0, err
    res = strict_json(out)
    assert res["rip"] == rip and res["concurrency"] == concurrency
    assert res["time_s"] >= 0 and all(np.isfinite(res["filament_mm"]))

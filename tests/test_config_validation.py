"""Configuration and command-line validation (issue 17): every mistake is one ``error:`` line.

Config files are written into ``tmp_path``; usage errors and the standard-output cases run the
CLI in a subprocess (``python -m mnslice.cli``), the rest in process. Every failing case: exit
status 2, exactly one stderr line starting ``error: ``, no traceback, and the message names the
key and, for a value out of range, the sane range.
"""

from __future__ import annotations

import errno
import io
import math
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import BaseModel

from _paths import CONFIGS, MODELS
from test_bad_input import assert_user_error, run_inproc

from mnslice.cli import main, one_line
from mnslice.cli.slice_cmd import parse_density
from mnslice.config import Config, _bounds, config_from_dict, load_config
from mnslice.errors import ConfigError

CLI = (sys.executable, "-m", "mnslice.cli")
CUBE = MODELS / "cube_10.stl"
PRESET = CONFIGS / "square4.toml"
FAST = ["--layer-height", "0.4"]


def run_cli(args, cwd: Path, **popen) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("MNSLICE_DEBUG", None)
    return subprocess.run([*CLI, *map(str, args)], capture_output="stdout" not in popen,
                          stderr=subprocess.PIPE if "stdout" in popen else None, text=True,
                          cwd=cwd, env=env, timeout=120, **popen)


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------ config files
# (id, TOML text, keywords the one error line must contain)
CONFIG_CASES = [
    ("layer_height_tiny", "[print]\nlayer_height = 0.0001\n", ["print.layer_height", "[0.02, 2] mm"]),
    ("layer_height_above_nozzle", "[print]\nlayer_height = 0.5\n",
     ["print.layer_height", "[0.02, 0.4] mm", "nozzle_diameter = 0.4"]),
    ("first_layer_height_tiny", "[print]\nfirst_layer_height = 0.0001\n",
     ["print.first_layer_height", "[0.02, 2] mm"]),
    ("first_layer_height_above_nozzle", '[print]\nfirst_layer_height = 0.6\nline_width = 0.7\n',
     ["print.first_layer_height", "[0.02, 0.4] mm"]),
    ("line_width_below_nozzle", "[print]\nline_width = 0.3\nlayer_height = 0.2\n",
     ["print.line_width", "[0.4, 1.2] mm"]),
    ("line_width_over_3_nozzles", "[print]\nline_width = 1.5\n", ["print.line_width", "[0.4, 1.2] mm"]),
    ("filament_diameter_tiny", "[head]\nfilament_diameter = 1e-9\n", ["head.filament_diameter", "[1, 3.5] mm"]),
    ("temperature_huge", "[head]\ntemperature = 1e9\n", ["head.temperature", "[0, 500] degC"]),
    ("nozzle_diameter_zero", "[head]\nnozzle_diameter = 0\n", ["head.nozzle_diameter", "[0.05, 2] mm"]),
    ("infill_angle_nan", "[print]\ninfill_angle = nan\n", ["print.infill_angle", "finite", "nan"]),
    ("infill_angle_inf", "[print]\ninfill_angle = inf\n", ["print.infill_angle", "finite", "inf"]),
    ("infill_angle_1e308", "[print]\ninfill_angle = 1e308\n", ["print.infill_angle", "[-360, 360] deg"]),
    ("offsets_nan", '[head]\nlayout = "custom"\nnozzles = 2\noffsets = [[0, 0], [nan, 0]]\n',
     ["head.offsets[1][0]", "finite"]),
    ("offsets_inf", '[head]\nlayout = "custom"\nnozzles = 2\noffsets = [[0, 0], [20, -inf]]\n',
     ["head.offsets[1][1]", "finite"]),
    ("x_limits_nan", "[machine]\nx_limits = [nan, 150]\n", ["machine.x_limits[0]", "finite"]),
    ("layer_height_string", '[print]\nlayer_height = "0.2"\n', ["print.layer_height", "valid number", "'0.2'"]),
    ("perimeters_bool", "[print]\nperimeters = true\n", ["print.perimeters", "valid integer", "true"]),
    ("perimeters_float", "[print]\nperimeters = 2.0\n", ["print.perimeters", "valid integer"]),
    ("temperature_string", '[head]\ntemperature = "210"\n', ["head.temperature", "valid number"]),
    ("print_array_of_tables", "[[print]]\nlayer_height = 0.2\n", ["[[print]]", "array of tables"]),
    ("head_not_a_table", "head = 3\n", ["head", "must be a table"]),
]


@pytest.mark.parametrize("text,keys", [c[1:] for c in CONFIG_CASES], ids=[c[0] for c in CONFIG_CASES])
def test_bad_config(text, keys, tmp_path, capsys):
    out = tmp_path / "part.gcode"
    rc, so, se = run_inproc(capsys, [CUBE, "-c", write(tmp_path, text), "-q", "-o", out])
    assert_user_error(rc, so, se, *keys)
    assert not out.exists()


@pytest.mark.parametrize("option,value,keys", [
    ("--layer-height", "0.0001", ["print.layer_height", "[0.02, 2] mm"]),
    ("--layer-height", "0.5", ["print.layer_height", "[0.02, 0.4] mm"]),
    ("--layer-height", "nan", ["print.layer_height", "finite"]),
    ("--rotate", "inf", ["--rotate", "[-360, 360]"]),
    ("--rotate", "nan", ["--rotate", "nan", "[-360, 360]"]),
    ("--scale", "nan", ["--scale", "(0, 1000]"]),
    ("--scale", "inf", ["--scale", "(0, 1000]"]),
    ("--scale", "-1", ["--scale", "-1", "(0, 1000]"]),
    ("--jobs", "-1", ["--jobs", "-1"]),
    ("--infill-density", "1.5", ["--infill-density", "1.5%", "0.015"]),
    ("--infill-density", "20", ["--infill-density", "20%", "0.2"]),
    ("--infill-density", "120%", ["--infill-density", "0%..100%"]),
    ("--infill-density", "-0.1", ["--infill-density", "0..1"]),
    ("--infill-density", "nan", ["--infill-density", "0..1"]),
    ("--infill-density", "lots", ["--infill-density", "not a number"]),
])
def test_bad_slice_option(option, value, keys, tmp_path, capsys):
    """Checked before anything is read or written: ``--rotate nan`` used to write a 0-layer program."""
    out = tmp_path / "part.gcode"
    args = [CUBE, *([] if option == "--layer-height" else FAST), option, value, "-q", "-o", out]
    rc, so, se = run_inproc(capsys, args)
    assert_user_error(rc, so, se, *keys)
    assert list(tmp_path.iterdir()) == []


def _float_fields() -> list[tuple[str, str]]:
    return [(section, key) for section, sf in Config.model_fields.items()
            for key, f in sf.annotation.model_fields.items() if f.annotation is float]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("section,key", _float_fields())
def test_every_float_field_is_finite(section, key, value):
    with pytest.raises(ConfigError) as exc:
        config_from_dict({section: {key: value}})
    assert f"{section}.{key}: " in str(exc.value)
    assert "finite" in str(exc.value) or "sane range" in str(exc.value)


@pytest.mark.parametrize("section,key", _float_fields())
def test_every_float_field_has_a_finite_range(section, key):
    """The sane ranges are declared with the fields; none is left open-ended."""
    lo, hi, _, _ = _bounds(Config.model_fields[section].annotation.model_fields[key])
    assert math.isfinite(lo) and math.isfinite(hi) and lo < hi
    default = getattr(Config(), section).__getattribute__(key)
    assert lo <= default <= hi


@pytest.mark.parametrize("preset", sorted(CONFIGS.rglob("*.toml")), ids=lambda p: p.stem)
def test_presets_are_valid(preset):
    cfg = load_config(preset)
    assert isinstance(cfg.print, BaseModel)
    assert cfg.print.line_width >= cfg.head.nozzle_diameter >= cfg.print.layer_height


def test_integers_are_accepted_for_floats(tmp_path):
    """Strict mode still reads a TOML integer as a float (``max_z = 150``) and arrays as tuples."""
    cfg = load_config(write(tmp_path, "[machine]\nmax_z = 150\nx_limits = [-100, 100]\n", "ok.toml"))
    assert cfg.machine.max_z == 150.0 and cfg.machine.x_limits == (-100.0, 100.0)


# ------------------------------------------------------------------ what the config path is
def _fake_char_device(monkeypatch, path: Path) -> None:
    """Make ``path`` stat as a character device (``/dev/null``) without touching /dev."""
    real = Path.stat

    def fake(self, *a, **kw):
        if self == path:
            return os.stat_result((stat.S_IFCHR | 0o666, 0, 0, 1, 0, 0, 0, 0, 0, 0))
        return real(self, *a, **kw)

    monkeypatch.setattr(Path, "stat", fake)


def _config_path(kind: str, tmp_path: Path, monkeypatch) -> Path:
    p = tmp_path / f"{kind}.toml"
    if kind == "directory":
        p.mkdir()
    elif kind == "fifo":
        os.mkfifo(p)
    elif kind == "symlink_loop":
        p.symlink_to(p.name)
    elif kind == "char_device":
        p.write_text("")
        _fake_char_device(monkeypatch, p)
    elif kind == "name_too_long":
        p = tmp_path / ("c" * 300 + ".toml")
    return p


@pytest.mark.parametrize("kind,keys", [
    ("missing", ["config file not found"]),
    ("directory", ["is a directory"]),
    ("fifo", ["is a fifo"]),
    ("symlink_loop", ["symbolic links"]),
    ("char_device", ["is a character device"]),
    ("name_too_long", ["name too long"]),
])
def test_config_path_says_what_it_is(kind, keys, tmp_path, monkeypatch, capsys):
    path = _config_path(kind, tmp_path, monkeypatch)
    rc, so, se = run_inproc(capsys, ["firmware", "-c", path])
    assert_user_error(rc, so, se, *keys)


# ------------------------------------------------------------------ usage errors (subprocess)
@pytest.mark.parametrize("args,keys", [
    ([CUBE, "--units", "cm"], ["--units", "'cm'", "mnslice slice --help"]),
    ([CUBE, "--perimeters", "2.5"], ["--perimeters", "integer"]),
    ([CUBE, "--no-such-option"], ["no such option", "--no-such-option"]),
    ([CUBE, CUBE], ["unexpected extra argument"]),
    (["batch", CUBE, "-c", PRESET, "-o", "out", "-j", "0"], ["--jobs", "1", "mnslice batch --help"]),
    (["batch", CUBE, "-c", PRESET, "-o", "out", "-j", "-2"], ["--jobs", "1"]),
    (["batch", CUBE, "-c", PRESET, "-o", "out", "--scale", "nan"], ["--scale", "(0, 1000]"]),
    (["firmware"], ["missing option", "--config"]),
], ids=["units_cm", "perimeters_float", "unknown_option", "two_parts", "batch_jobs_0",
        "batch_jobs_negative", "batch_scale_nan", "firmware_no_config"])
def test_usage_error_is_one_line(args, keys, tmp_path):
    r = run_cli(args, tmp_path)
    assert_user_error(r.returncode, r.stdout, r.stderr, *keys)
    assert r.stdout == ""
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ names and messages
@pytest.mark.parametrize("command", ["slice_part", "slice_output", "slice_config", "simulate",
                                     "view", "firmware"])
def test_path_over_255_characters(command, tmp_path, capsys):
    long = tmp_path / ("a" * 300)
    args = {"slice_part": [long.with_suffix(".stl"), *FAST, "-q", "-o", tmp_path / "o.gcode"],
            "slice_output": [CUBE, *FAST, "-q", "-o", long.with_suffix(".gcode")],
            "slice_config": [CUBE, "-c", long.with_suffix(".toml"), "-q", "-o", tmp_path / "o.gcode"],
            "simulate": ["simulate", long.with_suffix(".gcode")],
            "view": ["view", long.with_suffix(".gcode"), "--png", tmp_path / "o.png"],
            "firmware": ["firmware", "-c", long.with_suffix(".toml")]}[command]
    rc, so, se = run_inproc(capsys, args)
    assert_user_error(rc, so, se, "too long")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["new\nline.toml", "tab\tand\rcr.toml", "esc\x1b[31mred.toml",
                                  "sep\u2028line.toml"])
def test_control_characters_in_a_name_stay_on_one_line(name, tmp_path, capsys):
    rc, so, se = run_inproc(capsys, ["firmware", "-c", tmp_path / name])
    line = assert_user_error(rc, so, se, "not found")
    assert one_line(name) in line and "\x1b" not in line and "\u2028" not in line


def test_one_line_escapes_like_repr():
    assert one_line("a\nb\tc\x00d\u2028é") == "a\\nb\\tc\\x00d\\u2028é"


def test_mesh_name_with_a_newline(tmp_path):
    part = tmp_path / "two\nlines.stl"
    part.write_text("this is not a mesh\n")
    r = run_cli([part, *FAST, "-q", "-o", tmp_path / "o.gcode"], tmp_path)
    line = assert_user_error(r.returncode, r.stdout, r.stderr)
    assert "two\\nlines.stl" in line


WARN_THEN_FAIL = """
import logging, sys, numpy as np
import mnslice.cli.firmware_cmd as fw
from mnslice.errors import ConfigError
def load_config(path):
    np.float64(1e308) * np.float64(10.0)              # RuntimeWarning: overflow
    logging.getLogger("trimesh.util").warning("face normals did not match")
    raise ConfigError("the real problem")
fw.load_config = load_config
from mnslice.cli import main
sys.exit(main(["firmware", "-c", "x.toml"]))
"""


def test_library_warnings_do_not_precede_the_error(tmp_path):
    env = dict(os.environ)
    env.pop("MNSLICE_DEBUG", None)
    r = subprocess.run([sys.executable, "-c", WARN_THEN_FAIL], capture_output=True, text=True,
                       cwd=tmp_path, env=env, timeout=60)
    assert_user_error(r.returncode, r.stdout, r.stderr, "the real problem")


# ------------------------------------------------------------------ standard output
def test_closed_stdout(tmp_path):
    """``mnslice firmware >&-``: one line, exit 2 (was an AttributeError traceback)."""
    r = run_cli(["firmware", "-c", PRESET], tmp_path, stdout=None, preexec_fn=lambda: os.close(1))
    assert_user_error(r.returncode, "", r.stderr, "standard output", "closed")


def test_closed_stdout_quiet_slice_still_works(tmp_path):
    """Nothing to print: ``-q`` with stdout closed slices (exit 0) and descriptor 1 stays unused."""
    out = tmp_path / "cube.gcode"
    r = run_cli([CUBE, *FAST, "-q", "-o", out], tmp_path, stdout=None, preexec_fn=lambda: os.close(1))
    assert r.returncode == 0 and r.stderr == ""
    assert out.read_text().startswith(";") and "layers:" not in out.read_text()


def test_pipe_closed_early(tmp_path):
    """``mnslice firmware | head -c 0``: the reader is gone before the first write (EPIPE)."""
    env = dict(os.environ)
    env.pop("MNSLICE_DEBUG", None)
    p = subprocess.Popen([*CLI, "firmware", "-c", str(PRESET)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
    p.stdout.close()
    err = p.stderr.read()
    rc = p.wait(timeout=60)
    assert_user_error(rc, "", err, "standard output", "broken pipe")


class FullStdout(io.TextIOBase):
    """A standard output on a full disk: every write fails with ENOSPC (as ``>/dev/full``)."""

    encoding = "utf-8"

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("args", [["firmware", "-c", PRESET], ["--version"], ["firmware", "--help"]],
                         ids=["firmware", "version", "help"])
def test_full_stdout(args, monkeypatch, capsys):
    capsys.readouterr()
    monkeypatch.setattr(sys, "stdout", FullStdout())
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert_user_error(rc, "", err, "standard output", "no space left on device")


def test_full_stdout_after_slicing(tmp_path, monkeypatch, capsys):
    """The summary cannot be printed: one line, exit 2 (the program itself is complete)."""
    out = tmp_path / "cube.gcode"
    capsys.readouterr()
    monkeypatch.setattr(sys, "stdout", FullStdout())
    rc = main([str(CUBE), *FAST, "-o", str(out)])
    assert_user_error(rc, "", capsys.readouterr().err, "standard output", "no space left")


# ------------------------------------------------------------------ infill density and firmware
@pytest.mark.parametrize("text,value", [("20%", 0.2), ("0.2", 0.2), (" 15 % ", 0.15),
                                        ("1", 1.0), ("0", 0.0), ("100%", 1.0), ("0%", 0.0),
                                        ("0.5%", 0.005)])
def test_parse_density(text, value):
    assert parse_density(text) == pytest.approx(value, abs=1e-12)


@pytest.mark.parametrize("text,read", [("20%", "20 %"), ("0.2", "20 %"), ("1", "100 %")])
def test_summary_states_the_density_read(text, read, tmp_path, capsys):
    out = tmp_path / "cube.gcode"
    rc, so, se = run_inproc(capsys, [CUBE, *FAST, "--infill-density", text, "-o", out])
    assert rc == 0, se
    assert f"infill density: {read}\n" in so


def test_density_percent_and_fraction_write_the_same_program(tmp_path, capsys):
    a, b = tmp_path / "a.gcode", tmp_path / "b.gcode"
    assert run_inproc(capsys, [CUBE, *FAST, "--infill-density", "35%", "-q", "-o", a])[0] == 0
    assert run_inproc(capsys, [CUBE, *FAST, "--infill-density", "0.35", "-q", "-o", b])[0] == 0
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize("preset", sorted(CONFIGS.rglob("*.toml")), ids=lambda p: p.stem)
def test_firmware_prints_only_finite_numbers(preset, capsys):
    rc, so, se = run_inproc(capsys, ["firmware", "-c", preset])
    assert rc == 0 and se == ""
    assert "M584" in so or "M563" in so
    assert not re.search(r"\b(nan|inf)\b", so, re.IGNORECASE), so

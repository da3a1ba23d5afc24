"""Bad input end to end: every user mistake is one ``error:`` line on stderr and exit status 2.

Each case runs the CLI in process (``mnslice.cli.main``) and a selection also in a subprocess
(``python -m mnslice.cli``; the ``mnslice`` console script when that is not runnable). For every failing case: no traceback, nothing written (no output
file, no temporary left over), and an output file that existed before is byte-identical after.
Bad inputs are generated in ``tmp_path``; the real-world ones come from ``../shared/models``.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from mnslice.cli import main

from _paths import CONFIGS, MNSLICE, SHARED_MODELS as SHARED

FAST = ["--layer-height", "0.4"]          # line width 0.45: 0.5 would be a config error itself
ORIGINAL = b"; an earlier program that a failing run must not touch\nG1 X1 Y1\n"


# ------------------------------------------------------------------ helpers
def shared(name: str) -> Path:
    p = SHARED / name
    if not p.is_file():
        pytest.skip(f"shared test mesh {name} not found at {p} (expected ../shared/models)")
    return p


def run_inproc(capsys, args: list[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@functools.lru_cache(maxsize=1)
def _cli_command() -> tuple[str, ...]:
    probe = subprocess.run([sys.executable, "-m", "mnslice.cli", "--help"], capture_output=True)
    if probe.returncode == 0:
        return (sys.executable, "-m", "mnslice.cli")
    if not MNSLICE.exists():
        pytest.skip(f"neither `python -m mnslice.cli` nor the console script {MNSLICE} runs")
    return (str(MNSLICE),)


def run_sub(args: list[str], cwd: Path) -> tuple[int, str, str]:
    env = dict(os.environ, COLUMNS="80")
    env.pop("MNSLICE_DEBUG", None)
    r = subprocess.run([*_cli_command(), *map(str, args)], capture_output=True, text=True,
                       cwd=cwd, env=env, timeout=120)
    return r.returncode, r.stdout, r.stderr


def assert_user_error(rc: int, out: str, err: str, *keywords: str) -> str:
    assert "Traceback" not in out + err, err
    assert rc == 2, f"exit status {rc}, stderr: {err!r}"
    lines = err.splitlines()
    assert len(lines) == 1, f"stderr is not exactly one line: {err!r}"
    line = lines[0]
    assert line.startswith("error: "), line
    assert "internal error" not in line, line
    low = line.lower()
    for k in keywords:
        assert k.lower() in low, f"{k!r} not named in {line!r}"
    return line


def box(path: Path, extents, z0: float = 0.0) -> Path:
    m = trimesh.creation.box(extents)
    m.apply_translation((0, 0, extents[2] / 2 + z0))
    m.export(path)
    return path


@pytest.fixture(scope="module")
def meshes(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad_meshes")
    out = {"small": box(d / "small.stl", (20, 20, 1.2)),
           "tall": box(d / "tall.stl", (10, 10, 200)),
           "tiny": box(d / "tiny.stl", (3, 2, 1.2))}     # 'looks like inches'
    (d / "empty.stl").write_bytes(b"")
    out["empty"] = d / "empty.stl"
    rng = np.random.default_rng(7)
    (d / "random.stl").write_bytes(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    out["random"] = d / "random.stl"
    (d / "text.stl").write_text("this is not a mesh\njust some text\n")
    out["text"] = d / "text.stl"
    # a cube with two adjacent faces removed: a 6-edge hole (fill_holes does triangles/quads only)
    b = trimesh.creation.box((10, 10, 10))
    n = b.face_normals
    keep = ~((n[:, 0] > 0.9) | (n[:, 1] > 0.9))
    trimesh.Trimesh(b.vertices, b.faces[keep], process=False).export(d / "open_cube.stl")
    out["open"] = d / "open_cube.stl"
    # a sphere without its cap: a 16-edge hole
    s = trimesh.creation.icosphere(2, radius=10)
    trimesh.Trimesh(s.vertices, s.faces[s.triangles_center[:, 2] < 7], process=False).export(
        d / "open_sphere.stl")
    out["open_sphere"] = d / "open_sphere.stl"
    return out


def toml(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def folder_snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


# ------------------------------------------------------------------ slice: cases
# (id, function(tmp_path, meshes) -> argv before -o, keywords the message must name)
SLICE_CASES = [
    ("empty_shared", lambda t, m: [shared("empty.stl")], ["empty"]),
    ("empty_tmp", lambda t, m: [m["empty"]], ["empty"]),
    ("random_bytes", lambda t, m: [m["random"]], ["not a mesh"]),
    ("text_as_stl", lambda t, m: [m["text"]], ["not a mesh"]),
    ("missing_file", lambda t, m: [t / "nope.stl"], ["not found"]),
    ("soup", lambda t, m: [shared("soup.stl")], ["soup", "closed volume"]),
    ("open_cube", lambda t, m: [m["open"]], ["closed volume", "boundary edges"]),
    ("open_sphere", lambda t, m: [m["open_sphere"]], ["closed volume", "boundary edges"]),
    ("too_wide", lambda t, m: [shared("plate_holes.STL")], ["platform"]),
    ("too_tall", lambda t, m: [m["tall"]], ["too tall", "150"]),
    ("unknown_key", lambda t, m: [m["small"], "-c", toml(t, "[print]\nlayer_hieght = 0.2\n")],
     ["layer_hieght", "unknown key"]),
    ("unknown_section", lambda t, m: [m["small"], "-c", toml(t, "[printer]\nx = 1\n")],
     ["printer", "unknown key"]),
    ("wrong_type", lambda t, m: [m["small"], "-c", toml(t, '[print]\nperimeters = "two"\n')],
     ["perimeters", "integer"]),
    ("not_toml", lambda t, m: [m["small"], "-c", toml(t, "this is = not toml [\n")], ["toml"]),
    ("missing_config", lambda t, m: [m["small"], "-c", t / "nope.toml"], ["config", "not found"]),
    ("negative_layer_height",
     lambda t, m: [m["small"], "-c", toml(t, "[print]\nlayer_height = -0.2\n")],
     ["layer_height", "sane range [0.02, 2] mm"]),
    ("zero_line_width", lambda t, m: [m["small"], "-c", toml(t, "[print]\nline_width = 0\n")],
     ["line_width", "sane range (0, 6] mm"]),
    ("negative_cli_layer_height", lambda t, m: [m["small"], "--layer-height", "-0.2"],
     ["layer_height"]),
    ("zero_scale", lambda t, m: [m["small"], "--scale", "0"], ["scale"]),
    ("pitch_below_line_width",
     lambda t, m: [m["small"], "-c", toml(t, '[head]\nlayout = "linear"\nnozzles = 2\npitch = 0.3\n')],
     ["pitch", "line width"]),
    ("offsets_fewer_than_nozzles",
     lambda t, m: [m["small"], "-c", toml(
         t, '[head]\nlayout = "custom"\nnozzles = 4\noffsets = [[0, 0], [20, 0], [0, 20]]\n')],
     ["offsets", "3", "4 nozzles"]),
    ("over_travel",
     lambda t, m: [m["small"], "-c", toml(
         t, "[machine]\nx_limits = [-120, 120]\ny_limits = [-120, 120]\n"
            '[head]\nlayout = "linear"\nnozzles = 4\npitch = 60\n')],
     ["travel limits", "would leave", "machine point"]),
]
SUBPROCESS = {"empty_shared", "random_bytes", "soup", "open_cube", "too_tall", "unknown_key",
              "over_travel"}


NO_FAST = {"negative_layer_height", "negative_cli_layer_height"}  # the CLI option would override


def _argv(case, tmp_path, meshes, out):
    name, build, _ = case
    return [*build(tmp_path, meshes), *([] if name in NO_FAST else FAST), "-q", "-o", out]


@pytest.mark.parametrize("case", SLICE_CASES, ids=[c[0] for c in SLICE_CASES])
def test_slice_bad_input_in_process(case, tmp_path, meshes, capsys):
    out = tmp_path / "out" / "part.gcode"
    out.parent.mkdir()
    rc, so, se = run_inproc(capsys, _argv(case, tmp_path, meshes, out))
    assert_user_error(rc, so, se, *case[2])
    assert not out.exists()
    assert list(out.parent.iterdir()) == [], "a failing run left files behind"


@pytest.mark.parametrize("case", SLICE_CASES, ids=[c[0] for c in SLICE_CASES])
def test_slice_bad_input_keeps_existing_output(case, tmp_path, meshes, capsys):
    out = tmp_path / "out" / "part.gcode"
    out.parent.mkdir()
    out.write_bytes(ORIGINAL)
    rc, so, se = run_inproc(capsys, _argv(case, tmp_path, meshes, out))
    assert_user_error(rc, so, se, *case[2])
    assert out.read_bytes() == ORIGINAL
    assert [p.name for p in out.parent.iterdir()] == ["part.gcode"]


@pytest.mark.parametrize("case", [c for c in SLICE_CASES if c[0] in SUBPROCESS],
                         ids=[c[0] for c in SLICE_CASES if c[0] in SUBPROCESS])
def test_slice_bad_input_subprocess(case, tmp_path, meshes):
    out = tmp_path / "part.gcode"
    out.write_bytes(ORIGINAL)
    rc, so, se = run_sub(_argv(case, tmp_path, meshes, out), tmp_path)
    assert_user_error(rc, so, se, *case[2])
    assert out.read_bytes() == ORIGINAL


def test_opposite_faces_removed_is_repaired(tmp_path, capsys):
    """Two opposite faces of a cube are two quad holes: repairable, so it slices."""
    b = trimesh.creation.box((20, 20, 2))
    b.apply_translation((0, 0, 1))
    keep = np.abs(b.face_normals[:, 0]) < 0.9
    trimesh.Trimesh(b.vertices, b.faces[keep], process=False).export(tmp_path / "holes.stl")
    out = tmp_path / "holes.gcode"
    rc, so, se = run_inproc(capsys, [tmp_path / "holes.stl", *FAST, "-q", "-o", out])
    assert rc == 0, se
    assert out.is_file()


# ------------------------------------------------------------------ slice: without -q
def test_error_is_one_line_without_quiet(tmp_path, meshes):
    out = tmp_path / "part.gcode"
    rc, so, se = run_sub([meshes["open"], *FAST, "-o", out], tmp_path)
    assert_user_error(rc, so, se, "closed volume")
    assert not out.exists()


# ------------------------------------------------------------------ inches
def test_tiny_part_warns_about_inches(tmp_path, meshes, capsys):
    """A part smaller than 10 mm diagonal slices (exit 0) but warns to pass --units inch."""
    out = tmp_path / "tiny.gcode"
    rc, so, se = run_inproc(capsys, [meshes["tiny"], *FAST, "-q", "-o", out])
    assert rc == 0, se
    assert out.is_file()
    assert "Traceback" not in se
    flat = " ".join(se.split())
    assert flat.startswith("warning:"), se
    assert "--units inch" in flat, se


def test_inch_warning_is_one_line(tmp_path, meshes):
    out = tmp_path / "tiny.gcode"
    rc, so, se = run_sub([meshes["tiny"], *FAST, "-q", "-o", out], tmp_path)
    assert rc == 0, se
    lines = se.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning:") and "--units inch" in lines[0], se


@pytest.mark.parametrize("units", ["mm", pytest.param("inch", marks=pytest.mark.slow)])
def test_featuretype_in_inches(units, tmp_path, capsys):
    """featuretype.STL is 5 x 2.5 x 1.4 inches: in mm it warns (exit 0), with --units inch it fits."""
    part = shared("featuretype.STL")
    out = tmp_path / "ft.gcode"
    rc, so, se = run_inproc(capsys, [part, "--units", units, *FAST, "-q", "-o", out])
    assert "internal error" not in se, se
    assert rc == 0, se
    assert out.is_file()
    if units == "mm":
        assert "--units inch" in " ".join(se.split())
    else:   # no warning but the one naming the overhangs that need support
        flat = " ".join(se.split())
        assert flat.count("warning") == flat.count("use --support buildplate"), se


def test_line_segments_empty_piece():
    """Regression: layer 0 of featuretype.STL (--layer-height 0.4) clipped to an EMPTY LineString,
    which made ``line_segments`` raise IndexError (fixed in 8c6c26c)."""
    import shapely

    from mnslice.planner.infill import line_segments

    wkt = ("MULTIPOLYGON (((-1.6 0.0826895049361788, -1.6 -0.0836641116454285, "
           "-1.4764840425666392 -0.0260677142354798, -1.3842243240090684 -0.0013464316504635, "
           "-1.4256484925911947 0.0056911266017256, -1.6 0.0826895049361788)), "
           "((-0.8648005110639206 0, -0.7675159154716911 -0.0260677142354798, "
           "-0.6037807892227209 -0.1024186052245389, -0.5595000202384105 -0.1334243995968623, "
           "-0.5152187136919143 -0.1024182166540873, -0.3514832796283094 -0.0260675070162252, "
           "-0.2592242823490818 -0.0013464259250229, -0.3006479178998371 0.0056910479385823, "
           "-0.5076110825936423 0.0970912825595279, -0.5595000202384105 0.1334243995968623, "
           "-0.6037807892227209 0.1024186052245389, -0.7675159154716911 0.0260677142354798, "
           "-0.8648005110639206 0)), "
           "((0.2601994293314346 0, 0.3574833110698117 -0.0260675229560884, "
           "0.521218635196304 -0.1024181813296863, 0.5654999762773514 -0.133424376289312, "
           "0.6097815191519094 -0.1024180400320477, 0.7735174561680289 -0.0260672041602598, "
           "0.8657757439468973 -0.001346436555353, 0.8243524285425712 0.0056909792175889, "
           "0.6173892055018686 0.0970910693396564, 0.5654999762773514 0.133424376289312, "
           "0.521218635196304 0.1024181813296863, 0.3574833110698117 0.0260675229560884, "
           "0.2601994293314346 0)))")
    segs = line_segments(shapely.from_wkt(wkt), 45.0, 2.25, 0.0)
    for v in segs.values():
        assert v.shape[1] == 2 and np.all(v[:, 1] >= v[:, 0])


# ------------------------------------------------------------------ output path
def test_output_folder_missing(tmp_path, meshes, capsys):
    out = tmp_path / "no" / "such" / "dir" / "part.gcode"
    rc, so, se = run_inproc(capsys, [meshes["small"], *FAST, "-q", "-o", out])
    assert_user_error(rc, so, se, "folder", "does not exist")
    assert not out.parent.exists()


def test_output_folder_missing_subprocess(tmp_path, meshes):
    out = tmp_path / "nodir" / "part.gcode"
    rc, so, se = run_sub([meshes["small"], *FAST, "-q", "-o", out], tmp_path)
    assert_user_error(rc, so, se, "does not exist")


def test_output_folder_not_writable(tmp_path, meshes, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        probe = ro / ".probe"
        try:
            probe.write_bytes(b"")
        except PermissionError:
            pass
        else:
            probe.unlink()
            pytest.skip("running as root: chmod 555 does not stop writing (see the /sys case)")
        out = ro / "part.gcode"
        rc, so, se = run_inproc(capsys, [meshes["small"], *FAST, "-q", "-o", out])
        assert_user_error(rc, so, se, "not writable")
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


def test_output_on_unwritable_filesystem(meshes, capsys):
    """/sys refuses new files even for root: a real 'cannot write' case."""
    if not Path("/sys").is_dir():
        pytest.skip("no /sys")
    rc, so, se = run_inproc(capsys, [meshes["small"], *FAST, "-q", "-o", "/sys/mnslice_test.gcode"])
    assert_user_error(rc, so, se, "/sys")


def test_output_is_a_directory(tmp_path, meshes, capsys):
    out = tmp_path / "dir.gcode"
    out.mkdir()
    rc, so, se = run_inproc(capsys, [meshes["small"], *FAST, "-q", "-o", out])
    assert_user_error(rc, so, se, "directory")
    assert out.is_dir() and list(out.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.gcode"]


# ------------------------------------------------------------------ simulate / view
@pytest.fixture(scope="module")
def good_program(tmp_path_factory, meshes) -> Path:
    d = tmp_path_factory.mktemp("prog")
    out = d / "good.gcode"
    rc = main([str(meshes["small"]), "-c", str(CONFIGS / "square4.toml"), *FAST, "-q",
               "-o", str(out)])
    assert rc == 0 and out.is_file()
    return out


def _first_line(text: str, pred) -> int:
    for i, ln in enumerate(text.split("\n")):
        if pred(ln):
            return i
    raise AssertionError("no such line")


def bad_programs(good: Path, d: Path) -> dict[str, tuple[Path, list[str]]]:
    text = good.read_text()
    lines = text.split("\n")
    out: dict[str, tuple[Path, list[str]]] = {}
    # truncated inside an E word of a depositing move ("E0.0236" for 4 nozzles)
    i = _first_line(text, lambda s: s.startswith("G1 X") and " E" in s)
    cut = lines[i].index(" E") + 5
    p = d / "truncated.gcode"
    p.write_text("\n".join(lines[:i] + [lines[i][:cut]]))
    out["truncated"] = (p, [f"line {i + 1}", "value"])
    # truncated inside the header (offsets list cut short)
    j = _first_line(text, lambda s: s.startswith("; mnslice:offsets"))
    p = d / "truncated_header.gcode"
    p.write_text("\n".join(lines[:j] + [lines[j][:-6]]))
    out["truncated_header"] = (p, [f"line {j + 1}", "offsets"])
    # E word with 3 values for 4 nozzles
    k = _first_line(text, lambda s: s.startswith("G1 X") and s.count(":") == 3)
    words = lines[k].split()
    words = [w.rsplit(":", 1)[0] if w.startswith("E") else w for w in words]
    bad = lines.copy()
    bad[k] = " ".join(words)
    p = d / "e_count.gcode"
    p.write_text("\n".join(bad))
    out["e_count"] = (p, [f"line {k + 1}", "3 value", "4 nozzles"])
    # E word with 5 values
    bad = lines.copy()
    bad[k] = lines[k].replace(" F", ":0 F", 1) if " F" in lines[k] else lines[k] + ":0"
    p = d / "e_count5.gcode"
    p.write_text("\n".join(bad))
    out["e_count5"] = (p, [f"line {k + 1}", "5 value"])
    # a malformed number
    bad = lines.copy()
    bad[k] = lines[k].replace("X", "Xabc", 1)
    p = d / "bad_number.gcode"
    p.write_text("\n".join(bad))
    out["bad_number"] = (p, [f"line {k + 1}"])
    return out


GARBAGE = {"garbage_bytes", "stl_as_program"}


def garbage_programs(d: Path, meshes) -> dict[str, Path]:
    rng = np.random.default_rng(3)
    g = d / "garbage.gcode"
    g.write_bytes(rng.integers(0, 256, 4000, dtype=np.uint8).tobytes())
    return {"garbage_bytes": g, "stl_as_program": meshes["small"]}


@pytest.mark.parametrize("command", ["simulate", "view"])
@pytest.mark.parametrize("name", ["truncated", "truncated_header", "e_count", "e_count5",
                                  "bad_number"])
def test_bad_program(command, name, tmp_path, good_program, capsys):
    path, keys = bad_programs(good_program, tmp_path)[name]
    png = tmp_path / "out.png"
    args = [command, path] + (["--png", png] if command == "view" else [])
    rc, so, se = run_inproc(capsys, args)
    assert_user_error(rc, so, se, *keys)
    assert not png.exists()


@pytest.mark.parametrize("command", ["simulate", "view"])
def test_bad_program_subprocess(command, tmp_path, good_program):
    path, keys = bad_programs(good_program, tmp_path)["e_count"]
    png = tmp_path / "out.png"
    args = [command, path] + (["--png", png] if command == "view" else [])
    rc, so, se = run_sub(args, tmp_path)
    assert_user_error(rc, so, se, *keys)
    assert not png.exists()


def test_view_garbage(tmp_path, meshes, capsys):
    for name, path in garbage_programs(tmp_path, meshes).items():
        png = tmp_path / f"{name}.png"
        rc, so, se = run_inproc(capsys, ["view", path, "--png", png])
        assert_user_error(rc, so, se, "not a G-code program")
        assert not png.exists()


@pytest.mark.parametrize("name", sorted(GARBAGE))
def test_simulate_garbage(name, tmp_path, meshes, capsys):
    path = garbage_programs(tmp_path, meshes)[name]
    rc, so, se = run_inproc(capsys, ["simulate", path, "--json"])
    assert_user_error(rc, so, se)


@pytest.mark.parametrize("command", ["simulate", "view"])
def test_program_missing(command, tmp_path, capsys):
    rc, so, se = run_inproc(capsys, [command, tmp_path / "nope.gcode"])
    assert_user_error(rc, so, se, "nope.gcode")


def test_view_truncated_keeps_existing_png(tmp_path, good_program, capsys):
    path, keys = bad_programs(good_program, tmp_path)["truncated"]
    png = tmp_path / "old.png"
    png.write_bytes(ORIGINAL)
    rc, so, se = run_inproc(capsys, ["view", path, "--png", png])
    assert_user_error(rc, so, se, *keys)
    assert png.read_bytes() == ORIGINAL


def test_good_program_still_reads(good_program, capsys):
    """Control: the unmodified program simulates cleanly (so the failures above are the edits)."""
    rc, so, se = run_inproc(capsys, ["simulate", good_program, "--json"])
    assert rc == 0, se
    import json

    res = json.loads(so)
    assert res["retract_balance_ok"] and res["nozzles"] == 4

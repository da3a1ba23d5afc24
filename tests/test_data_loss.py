"""No run may destroy a file: outputs never overwrite an input, a failing run replaces nothing,
devices and FIFOs are written directly (never replaced by a regular file), and ``batch`` decides
"up to date" by content, not by modification time.

Every failing case: exit status 2, one ``error:`` line, no traceback, and every file in the
folder byte-identical after (no temporary file left either). /dev is never touched: a FIFO in
``tmp_path`` stands for a device, and a full disk is a fake writer raising ``ENOSPC``.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import stat
import threading
from pathlib import Path

import pytest

from _paths import CONFIGS, MODELS
from test_bad_input import FAST, ORIGINAL, assert_user_error, run_inproc, run_sub

from mnslice import files
from mnslice.batch import Job, input_digest, run_batch
from mnslice.config import load_config
from mnslice.errors import MnsliceError

CUBE = MODELS / "cube_10.stl"
RING = MODELS / "ring.stl"
SINGLE = CONFIGS / "single.toml"


# ------------------------------------------------------------------ helpers
def tree(folder: Path) -> dict[str, object]:
    """Everything under ``folder``: file bytes, symlink targets, FIFOs and folders by name."""
    out: dict[str, object] = {}
    for p in sorted(folder.rglob("*")):
        key = str(p.relative_to(folder))
        if p.is_symlink():
            out[key] = ("symlink", os.readlink(p))
        elif stat.S_ISFIFO(p.lstat().st_mode):
            out[key] = "fifo"
        elif p.is_dir():
            out[key] = "folder"
        else:
            out[key] = p.read_bytes()
    return out


def assert_refused(rc: int, so: str, se: str, folder: Path, before: dict, *keywords: str) -> None:
    assert_user_error(rc, so, se, *keywords)
    assert tree(folder) == before, "a refused run changed, added or removed a file"


@pytest.fixture(scope="module")
def program(tmp_path_factory) -> Path:
    """A small real program (cube, 4 nozzles) for the ``view`` cases."""
    out = tmp_path_factory.mktemp("program") / "cube.gcode"
    assert run_sub([CUBE, "-c", CONFIGS / "square4.toml", *FAST, "-q", "-o", out], out.parent)[0] == 0
    return out


@pytest.fixture()
def work(tmp_path: Path, program: Path) -> Path:
    """A folder with a mesh, a config, a program and an earlier output, as a user has them."""
    shutil.copy(CUBE, tmp_path / "inp.stl")
    shutil.copy(SINGLE, tmp_path / "cfg.toml")
    shutil.copy(program, tmp_path / "in.gcode")
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "x.png").write_bytes(ORIGINAL)
    return tmp_path


# ------------------------------------------------------------------ outputs over inputs
# (id, argv in the work folder, words the message names)
SAME_FILE_CASES = [
    ("mesh", ["inp.stl", "-o", "inp.stl"], ["G-code output", "mesh", "same file"]),
    ("mesh_dotdot", ["inp.stl", "-o", "./o/../inp.stl"], ["mesh", "same file"]),
    ("mesh_symlink", ["inp.stl", "-o", "link.stl"], ["mesh", "same file"]),
    ("mesh_hardlink", ["inp.stl", "-o", "hard.stl"], ["mesh", "same file"]),
    ("config", ["inp.stl", "-c", "cfg.toml", "-o", "cfg.toml"], ["config", "same file"]),
    ("preview_over_mesh", ["part.png", "--preview", "-o", "part.gcode"], ["preview", "mesh"]),
    ("preview_over_gcode", ["inp.stl", "--preview", "-o", "o/x.png"], ["preview", "G-code output"]),
    ("view_html", ["view", "in.gcode", "--html", "in.gcode"], ["--html output", "program"]),
    ("view_png", ["view", "in.gcode", "--png", "in.gcode"], ["--png output", "program"]),
    ("view_png_and_html", ["view", "in.gcode", "--png", "o/x.png", "--html", "o/x.png"],
     ["--html output", "--png output"]),
    ("view_out_dir", ["view", "in.gcode", "--out-dir", ".", "--layers", "0", "--png", "layer_0000.png"],
     ["--out-dir file", "--png output"]),
    ("batch_part", ["batch", "inp.stl", "o/inp__single.gcode", "-c", SINGLE, "-o", "o", "-q"],
     ["output", "part", "same file"]),
    ("batch_summary", ["batch", "inp.stl", "-c", SINGLE, "-c", "o/summary.json", "-o", "o", "-q"],
     ["summary", "config"]),
]


@pytest.mark.parametrize("case", SAME_FILE_CASES, ids=[c[0] for c in SAME_FILE_CASES])
def test_output_that_is_an_input_is_refused(case, work):
    _, argv, keywords = case
    (work / "link.stl").symlink_to("inp.stl")
    os.link(work / "inp.stl", work / "hard.stl")
    shutil.copy(CUBE, work / "part.png")  # a mesh where the preview of part.gcode would go
    shutil.copy(CUBE, work / "o" / "inp__single.gcode")  # a part where batch writes an output
    shutil.copy(SINGLE, work / "o" / "summary.json")  # a config where batch writes its summary
    if argv[0] not in ("view", "batch"):
        argv = [*argv, *FAST, "-q"]
    before = tree(work)
    rc, so, se = run_sub(argv, work)
    assert_refused(rc, so, se, work, before, *keywords)


def test_same_file_resolves_paths_and_links(tmp_path):
    a = tmp_path / "a.stl"
    a.write_bytes(b"x")
    (tmp_path / "sub").mkdir()
    (tmp_path / "l").symlink_to(a)
    os.link(a, tmp_path / "h")
    for other in (tmp_path / "sub" / ".." / "a.stl", tmp_path / "l", tmp_path / "h"):
        assert files.same_file(a, other)
    assert not files.same_file(a, tmp_path / "b.stl")
    files.check_outputs([("out", tmp_path / "b.gcode"), ("preview", None)], [("mesh", a), ("config", None)])
    with pytest.raises(MnsliceError, match="the out .*h is the same file as the mesh"):
        files.check_outputs([("out", tmp_path / "h")], [("mesh", a)])


# ------------------------------------------------------------------ nothing replaced on failure
# (id, extra argv, config text or None, words the message names)
PREVIEW_FAILURES = [
    ("layer_too_high", ["--preview-layer", "99999"], None, ["layer 99999"]),
    ("layer_negative", ["--preview-layer", "-5"], None, ["--preview-layer", "-5"]),
    ("start_gcode_refused", [], '[machine]\nstart_gcode = "G1 X1 E1:2"\n', []),
]


@pytest.mark.parametrize("earlier_program", [True, False], ids=["earlier_program", "no_program"])
@pytest.mark.parametrize("case", PREVIEW_FAILURES, ids=[c[0] for c in PREVIEW_FAILURES])
def test_failed_preview_replaces_nothing(case, earlier_program, work):
    _, extra, config, keywords = case
    if earlier_program:
        (work / "o" / "x.gcode").write_bytes(ORIGINAL)
    cfg = ["-c", "cfg.toml"]
    if config is not None:
        (work / "bad.toml").write_text(config)
        cfg = ["-c", "bad.toml"]
    before = tree(work)
    rc, so, se = run_sub(["inp.stl", *cfg, *FAST, "-q", "--preview", "-o", "o/x.gcode", *extra], work)
    assert_refused(rc, so, se, work, before, *keywords)


def test_preview_written_with_the_program(work):
    rc, so, se = run_sub(["inp.stl", *FAST, "--preview", "--preview-layer", "3", "-o", "o/x.gcode"], work)
    assert rc == 0, se
    assert "output: o/x.gcode" in so and "preview: o/x.png" in so
    assert (work / "o" / "x.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (work / "o" / "x.gcode").read_bytes().startswith(b"; generated by mnslice")
    assert sorted(p.name for p in (work / "o").iterdir()) == ["x.gcode", "x.png"]


def test_view_failure_keeps_the_earlier_outputs(work):
    """--png is drawn first; --out-dir then fails: the earlier PNG is not replaced either."""
    (work / "notafolder").write_bytes(ORIGINAL)
    before = tree(work)
    rc, so, se = run_sub(["view", "in.gcode", "--png", "o/x.png", "--out-dir", "notafolder"], work)
    assert_refused(rc, so, se, work, before, "notafolder", "not a folder")


def test_all_or_nothing_replaces_none_when_one_fails(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_bytes(ORIGINAL)
    with pytest.raises(RuntimeError):
        with files.all_or_nothing():
            files.write_text_atomically(a, "new a\n")
            assert a.read_bytes() == ORIGINAL  # written, not yet renamed into place
            files.write_text_atomically(b, "new b\n")
            raise RuntimeError("a later step fails")
    assert tree(tmp_path) == {"a.txt": ORIGINAL}
    with files.all_or_nothing():
        files.write_text_atomically(a, "new a\n")
        files.write_text_atomically(b, "new b\n")
    assert tree(tmp_path) == {"a.txt": b"new a\n", "b.txt": b"new b\n"}


# ------------------------------------------------------------------ devices, FIFOs, symlinks
def _read_fifo(path: Path, into: list) -> threading.Thread:
    def read() -> None:
        with open(path, "rb") as fh:
            into.append(fh.read())

    t = threading.Thread(target=read, daemon=True)
    t.start()
    return t


# (id, argv writing to the FIFO "out" in the work folder, what the reader gets must start with)
FIFO_CASES = [
    ("slice", ["inp.stl", *FAST, "-q", "-o", "out"], b"; generated by mnslice"),
    ("view_png", ["view", "in.gcode", "--png", "out"], b"\x89PNG\r\n\x1a\n"),
    ("view_html", ["view", "in.gcode", "--html", "out"], b"<!DOCTYPE html>"),
]


@pytest.mark.parametrize("case", FIFO_CASES, ids=[c[0] for c in FIFO_CASES])
def test_fifo_output_is_written_directly(case, work):
    _, argv, head = case
    fifo = work / "out"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = _read_fifo(fifo, got)
    rc, so, se = run_sub(argv, work)
    reader.join(timeout=60)
    assert rc == 0, se
    assert stat.S_ISFIFO(fifo.lstat().st_mode), "the FIFO was replaced by a regular file"
    assert got and got[0].startswith(head)
    assert not list(work.glob(".out.*.tmp"))
    if argv[0] == "inp.stl":  # the very bytes a regular output gets
        assert run_sub([*argv[:-1], "regular.gcode"], work)[0] == 0
        assert got[0] == (work / "regular.gcode").read_bytes()


def test_full_device_is_one_error_line(work, capsys, monkeypatch):
    """A device that refuses the bytes (``/dev/full``): a FIFO nobody reads, a writer raising ENOSPC."""
    fifo = work / "full"
    os.mkfifo(fifo)

    class FullDevice:
        def __init__(self, path, *args, **kwargs):
            assert Path(path) == fifo, "a device is written directly, not via a temporary file"

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def write(self, text):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(files, "open", FullDevice, raising=False)
    before = tree(work)
    rc, so, se = run_inproc(capsys, [work / "inp.stl", *FAST, "-q", "-o", fifo])
    assert_refused(rc, so, se, work, before, "cannot write", str(fifo), "no space left on device")


def test_symlink_output_replaces_its_target(work):
    (work / "o" / "real.gcode").write_bytes(ORIGINAL)
    (work / "link.gcode").symlink_to("o/real.gcode")
    rc, so, se = run_sub(["inp.stl", *FAST, "-q", "-o", "link.gcode"], work)
    assert rc == 0, se
    assert (work / "link.gcode").is_symlink() and os.readlink(work / "link.gcode") == "o/real.gcode"
    assert (work / "o" / "real.gcode").read_bytes().startswith(b"; generated by mnslice")
    assert not list(work.rglob("*.tmp"))


# ------------------------------------------------------------------ folders
# (id, argv in the work folder, words the message names)
FOLDER_CASES = [
    ("batch_out_is_a_file", ["batch", "inp.stl", "-c", SINGLE, "-o", "in.gcode", "-q"],
     ["in.gcode", "not a folder"]),
    ("batch_out_below_a_file", ["batch", "inp.stl", "-c", SINGLE, "-o", "in.gcode/sub", "-q"],
     ["in.gcode/sub", "not a directory"]),
    ("batch_out_unwritable_fs", ["batch", "inp.stl", "-c", SINGLE, "-o", "/sys/mnslice_data_loss", "-q"],
     ["/sys/mnslice_data_loss"]),
    ("view_out_dir_is_a_file", ["view", "in.gcode", "--out-dir", "inp.stl"], ["inp.stl", "not a folder"]),
]


@pytest.mark.parametrize("case", FOLDER_CASES, ids=[c[0] for c in FOLDER_CASES])
def test_output_folder_errors_are_one_line(case, work):
    _, argv, keywords = case
    if "/sys/mnslice_data_loss" in argv and not Path("/sys").is_dir():
        pytest.skip("no /sys")
    before = tree(work)
    rc, so, se = run_sub(argv, work)
    assert_refused(rc, so, se, work, before, *keywords)


def test_batch_into_read_only_folder(work):
    ro = work / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as root: chmod 555 does not stop writing (see the /sys case)")
        rc, so, se = run_sub(["batch", "inp.stl", "-c", SINGLE, "-o", "ro", "-q"], work)
        assert_user_error(rc, so, se, "ro", "not writable")
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)


# ------------------------------------------------------------------ batch: up to date by content
def _status(part_dir: Path, out: Path, **kw) -> list[str]:
    return [r["status"] for r in run_batch([str(part_dir)], [str(SINGLE)], out, jobs=1, **kw)]


def test_batch_replaced_part_with_older_time_is_resliced(tmp_path):
    parts, out = tmp_path / "parts", tmp_path / "out"
    parts.mkdir()
    shutil.copy(CUBE, parts / "p.stl")
    assert _status(parts, out) == ["ok"]
    cube_program = (out / "p__single.gcode").read_bytes()
    assert _status(parts, out) == ["skipped"]
    # another mesh, dated long before the output: a modification time would call it up to date
    shutil.copy(RING, parts / "p.stl")
    os.utime(parts / "p.stl", (946684800, 946684800))
    assert (parts / "p.stl").stat().st_mtime < (out / "p__single.gcode").stat().st_mtime
    assert _status(parts, out) == ["ok"]
    ring_program = (out / "p__single.gcode").read_bytes()
    assert ring_program != cube_program
    assert _status(parts, out) == ["skipped"]
    assert (out / "p__single.gcode").read_bytes() == ring_program
    rows = json.loads((out / "summary.json").read_text())["rows"]
    job = Job("p.stl", str(parts / "p.stl"), "single", str(SINGLE), 0, "p__single.gcode", "")
    assert rows[0]["input_sha256"] == input_digest(job, load_config(SINGLE))


def test_batch_resumes_after_an_interruption(tmp_path):
    """Ctrl-C after the first finished job: the next run re-slices only what is left."""
    parts, out = tmp_path / "parts", tmp_path / "out"
    parts.mkdir()
    for name in ("a", "b"):
        shutil.copy(CUBE, parts / f"{name}.stl")

    finished: list[dict] = []

    def interrupt(row: dict) -> None:
        finished.append(row)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batch([str(parts)], [str(SINGLE)], out, jobs=1, on_done=interrupt)
    assert not (out / "summary.json").exists()
    first = Path(finished[0]["output"]).name
    assert (out / first).is_file()
    rows = run_batch([str(parts)], [str(SINGLE)], out, jobs=1)
    status = {Path(r["output"]).name: r["status"] for r in rows}
    assert status == {"a__single.gcode": "ok", "b__single.gcode": "ok", first: "skipped"}
    assert sorted(p.name for p in out.iterdir()) == ["a__single.gcode", "b__single.gcode",
                                                     "summary.csv", "summary.json"]


def _digest(tmp_path: Path, part: bytes = b"solid a\n", config: str = "", version: str | None = None,
            monkeypatch=None, **options) -> str:
    p, c = tmp_path / "p.stl", tmp_path / "c.toml"
    p.write_bytes(part)
    c.write_text(config)
    if version is not None:
        monkeypatch.setattr("mnslice.batch.__version__", version)
    job = Job("p.stl", str(p), "c", str(c), 0, "p__c.gcode", "", **options)
    return input_digest(job, load_config(c))


# (id, what changes, whether the digest changes)
DIGEST_CASES = [
    ("same", {}, False),
    ("config_comment", {"config": "# only a comment\n"}, False),
    ("config_default_spelled_out", {"config": "[print]\nperimeters = 2\n"}, False),
    ("part_bytes", {"part": b"solid b\n"}, True),
    ("config_value", {"config": "[print]\nperimeters = 3\n"}, True),
    ("scale", {"scale": 0.5}, True),
    ("units", {"units": "inch"}, True),
    ("mnslice_version", {"version": "999.0"}, True),
]


@pytest.mark.parametrize("case", DIGEST_CASES, ids=[c[0] for c in DIGEST_CASES])
def test_input_digest_follows_content(case, tmp_path, monkeypatch):
    _, change, differs = case
    assert load_config(None).print.perimeters == 2  # what the default cases rely on
    base = _digest(tmp_path)
    assert (_digest(tmp_path, monkeypatch=monkeypatch, **change) != base) is differs

"""`mnslice bench parts`: the real-part study on two shipped models (coarse layers), resumed."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import pytest

from mnslice.cli import main
from mnslice.gcode.reader import read_program
from mnslice.analysis.simulate import simulate
from mnslice.analysis.stats import perimeter_concurrency
from mnslice.partstudy import COLUMNS, MANIFEST, load_manifest, single_config
from mnslice.config import load_config

from _paths import CONFIGS, MODELS, SHARED_MODELS
from _progs import header

PARTS = ("star", "two_islands")
PRESETS = ("linear2", "square4")


def coarse_preset(folder: Path, name: str) -> Path:
    """``configs/NAME.toml`` with 0.4 mm layers (0.3 mm first): a quick program."""
    text = (CONFIGS / f"{name}.toml").read_text()
    text = text.replace("\nlayer_height = 0.2", "\nlayer_height = 0.4")
    text = text.replace("\nfirst_layer_height = 0.2", "\nfirst_layer_height = 0.3")
    out = folder / f"{name}.toml"
    out.write_text(text)
    return out


def write_manifest(folder: Path) -> Path:
    m = folder / "study" / "parts.toml"
    m.parent.mkdir()
    lines = []
    for name in PARTS:  # paths relative to the manifest's folder
        rel = Path(os.path.relpath(MODELS / f"{name}.stl", m.parent)).as_posix()
        lines += ["[[part]]", f'name = "{name}"', f'path = "{rel}"', 'group = "models"', ""]
    lines += ["[[part]]", 'name = "ghost"', 'path = "no_such_part.stl"', 'note = "not there"', ""]
    m.write_text("\n".join(lines))
    return m


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("parts")
    manifest = write_manifest(tmp)
    args = ["bench", "parts", "--manifest", str(manifest), "--out", str(tmp / "out")]
    for p in PRESETS:
        args += ["--config", str(coarse_preset(tmp, p))]
    assert main(args + ["-q", "--jobs", "2"]) == 0
    return tmp, args


def read_rows(out: Path) -> list[dict]:
    with open(out / "parts.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_csv_has_every_column_and_row_in_order(study):
    tmp, _ = study
    rows = read_rows(tmp / "out")
    assert tuple(rows[0]) == COLUMNS
    assert [(r["part"], r["preset"]) for r in rows] == [(p, c) for p in PARTS for c in PRESETS]
    for r in rows:
        assert all(r[c] != "" for c in COLUMNS), r


def test_ratio_is_time_over_single_time(study):
    tmp, _ = study
    for r in read_rows(tmp / "out"):
        t, ts, ratio = float(r["time_s"]), float(r["single_time_s"]), float(r["ratio"])
        assert ratio == pytest.approx(t / ts, abs=1e-6)
        assert 0.5 < ratio < 1.0                       # more nozzles are faster on these parts
        feature_sum = sum(float(r[c]) for c in COLUMNS if c.startswith("time_") and c != "time_s")
        assert feature_sum == pytest.approx(t, abs=0.01)
        assert float(r["outside_share"]) < 0.01 and float(r["coverage_min"]) > 0.95
    by = {(r["part"], r["preset"]): r for r in read_rows(tmp / "out")}
    for part in PARTS:  # the presets' print settings are equal: one shared single-nozzle program
        assert by[(part, "linear2")]["single_time_s"] == by[(part, "square4")]["single_time_s"]
        assert float(by[(part, "square4")]["time_s"]) < float(by[(part, "linear2")]["time_s"])


def test_markdown_geometric_mean_and_missing_part(study):
    tmp, _ = study
    md = (tmp / "out" / "parts.md").read_text()
    rows = read_rows(tmp / "out")
    assert "- ghost: file not found: no_such_part.stl" in md
    for preset in PRESETS:
        table = md.split(f"## {preset}\n")[1].strip().split("\n\n")[0].splitlines()
        ratios = [float(r["ratio"]) for r in rows if r["preset"] == preset]
        gm = math.exp(sum(map(math.log, ratios)) / len(ratios))
        assert table[-1].startswith("| **geometric mean** |")
        assert f"**{gm:.3f}**" in table[-1]
    assert (tmp / "out" / "parts.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_second_run_resumes_and_changes_nothing(study, capfd):
    tmp, args = study
    out = tmp / "out"
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()}
    assert main(args + ["--jobs", "1"]) == 0          # not quiet: the summary is printed
    after = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()}
    assert after == before
    assert "left out ghost: file not found" in capfd.readouterr().out


@pytest.mark.parametrize("manifest_text, message", [
    (None, "--manifest: file not found"),
    ('[[part]]\nname = "a"\npath = "a.stl"\ncolour = "red"\n', "part.0.colour"),
    ('[[part]]\nname = "a"\npath = "a.stl"\nscale = 0\n', "part.0.scale"),
    ('[[part]]\nname = "a"\npath = "a.stl"\n[[part]]\nname = "a"\npath = "b.stl"\n', "two parts are named 'a'"),
])
def test_bad_manifest_is_one_error_line_and_no_output(tmp_path, capfd, manifest_text, message):
    manifest = tmp_path / "m.toml"
    if manifest_text is not None:
        manifest.write_text(manifest_text)
    assert main(["bench", "parts", "--manifest", str(manifest), "--out", str(tmp_path / "out")]) == 2
    err = capfd.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_shipped_manifest_resolves_beside_itself():
    parts = {p.entry.name: p for p in load_manifest(MANIFEST)}
    assert parts["star"].path == MODELS / "star.stl" and parts["star"].sha256
    assert parts["torus"].path == SHARED_MODELS.resolve() / "torus.STL"
    assert parts["torus"].entry.units == "inch" and parts["counter"].entry.scale == 0.6


def test_single_config_keeps_every_setting_but_the_head():
    cfg = load_config(CONFIGS / "square4.toml")
    one = single_config(cfg)
    assert one.head.nozzles == 1 and one.head.layout == "linear"
    assert one.print == cfg.print and one.machine == cfg.machine
    shipped = load_config(CONFIGS / "single.toml")
    assert one.print == shipped.print and one.head == shipped.head


def test_perimeter_concurrency_counts_laid_length_per_head_length():
    body = "\n".join(["G0 X0 Y0 F6000", ";TYPE:Perimeter",
                      "G1 X10 Y0 E0.3:0.3 F600",            # both nozzles: 20 mm laid, 10 mm moved
                      "G1 X40 Y0 E0.9:0",                   # nozzle 1 alone: 30 / 30
                      "G0 X40 Y20",                         # travel: not counted
                      ";TYPE:Internal infill", "G1 X0 Y20 E1.2:1.2", ""])
    sim = simulate(read_program("x", text=header() + body))
    assert perimeter_concurrency(sim) == pytest.approx((20 + 30) / 40)
    one = simulate(read_program("x", text=header(1, "0,0") + body.replace(":0.3", "").replace(":0", "")
                                .replace(":1.2", "")))
    assert perimeter_concurrency(one) == pytest.approx(1.0)


def test_bad_manifest_from_the_console_script(tmp_path):
    import subprocess
    import sys

    exe = Path(sys.executable).with_name("mnslice")
    res = subprocess.run([str(exe), "bench", "parts", "--manifest", str(tmp_path / "none.toml"),
                          "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and res.stdout == ""
    assert res.stderr == f"error: --manifest: file not found: {tmp_path / 'none.toml'}\n"
    assert not (tmp_path / "out").exists()

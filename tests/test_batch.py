"""`mnslice batch`: parallel jobs, summary, failures, skip/--force, Dask (small parts, fast settings)."""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path

import pytest

from mnslice.batch import COLUMNS, RUN_FIELDS, expand_inputs, plan_jobs, run_batch
from mnslice.cli import typer_command
from mnslice.errors import ConfigError

from _paths import CONFIGS, MODELS

PARTS = [MODELS / "cube_10.stl", MODELS / "ring.stl", MODELS / "square_25.stl"]
FAST = {"layer_height = 0.2": "layer_height = 0.4", "first_layer_height = 0.2": "first_layer_height = 0.4",
        "line_width = 0.45": "line_width = 0.5"}


def fast_config(tmp: Path, preset: str) -> Path:
    text = (CONFIGS / f"{preset}.toml").read_text()
    for a, b in FAST.items():
        text = text.replace(a, b)
    p = tmp / f"{preset}.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def cfgs(tmp_path_factory) -> list[Path]:
    d = tmp_path_factory.mktemp("cfg")
    return [fast_config(d, "single"), fast_config(d, "square4")]


def cli(*args: str) -> int:
    """Exit status of the command (the typer command itself: see the report on cli.main)."""
    rc = typer_command().main(args=list(args), prog_name="mnslice", standalone_mode=False)
    return int(rc or 0)


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def stable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in RUN_FIELDS} for r in rows]


def batch_args(out: Path, cfgs: list[Path], *extra: str) -> list[str]:
    args = ["batch", *map(str, PARTS), "--out", str(out), "-q"]
    for c in cfgs:
        args += ["--config", str(c)]
    return args + list(extra)


@pytest.fixture(scope="module")
def run_j2(tmp_path_factory, cfgs) -> Path:
    out = tmp_path_factory.mktemp("j2")
    assert cli(*batch_args(out, cfgs, "--jobs", "2")) == 0
    return out


def test_summary_rows_and_speedup(run_j2):
    rows = read_csv(run_j2 / "summary.csv")
    assert list(rows[0].keys()) == list(COLUMNS)
    assert [(Path(r["part"]).name, r["config"]) for r in rows] == [
        (p.name, c) for p in PARTS for c in ("single", "square4")]
    assert all(r["status"] == "ok" and r["error"] == "" for r in rows)
    for r in rows:
        assert Path(r["output"]).is_file()
        assert Path(r["output"]).name == f"{Path(r['part']).stem}__{r['config']}.gcode"
        n = int(r["nozzles"])
        assert len(r["filament_mm"].split(";")) == n
        assert float(r["time_s"]) > 0 and float(r["time_naive_s"]) > 0
        if r["config"] == "single":
            assert float(r["speedup"]) == 1.0
    doc = json.loads((run_j2 / "summary.json").read_text())
    assert doc["meta"]["baseline"] == "single"
    assert [r["part"] for r in doc["rows"]] == [r["part"] for r in rows]
    assert isinstance(doc["rows"][1]["filament_mm"], list) and len(doc["rows"][1]["filament_mm"]) == 4
    assert not list(run_j2.glob(".*.tmp"))


def test_jobs1_equals_jobs2_bytes(run_j2, cfgs, tmp_path):
    assert cli(*batch_args(tmp_path, cfgs, "--jobs", "1")) == 0
    for g in sorted(run_j2.glob("*.gcode")):
        assert (tmp_path / g.name).read_bytes() == g.read_bytes(), g.name
    a = stable(read_csv(run_j2 / "summary.csv"))
    b = stable(read_csv(tmp_path / "summary.csv"))
    for ra, rb in zip(a, b):
        ra.pop("output"), rb.pop("output")
    assert a == b


def test_broken_mesh_is_a_failed_row(cfgs, tmp_path):
    bad = tmp_path / "broken.stl"
    bad.write_bytes(b"")
    out = tmp_path / "out"
    rc = cli("batch", str(PARTS[0]), str(bad), "--config", str(cfgs[0]), "--out", str(out), "-q")
    assert rc == 1
    rows = read_csv(out / "summary.csv")
    assert [(Path(r["part"]).name, r["status"]) for r in rows] == [("broken.stl", "failed"), ("cube_10.stl", "ok")]
    err = rows[0]["error"]
    assert err and "\n" not in err and "empty" in err
    assert not (out / "broken__single.gcode").exists()
    assert (out / "cube_10__single.gcode").is_file()


def test_skip_and_force(cfgs, tmp_path):
    parts = [str(PARTS[0])]
    rows1 = run_batch(parts, cfgs[:1], tmp_path, jobs=1)
    assert [r["status"] for r in rows1] == ["ok"]
    g = tmp_path / "cube_10__single.gcode"
    t1 = g.stat().st_mtime_ns
    rows2 = run_batch(parts, cfgs[:1], tmp_path, jobs=1)
    assert [r["status"] for r in rows2] == ["skipped"]
    assert g.stat().st_mtime_ns == t1
    for k in ("layers", "rip", "filament_mm", "time_s", "time_naive_s", "speedup"):
        assert rows2[0][k] == rows1[0][k], k
    rows3 = run_batch(parts, cfgs[:1], tmp_path, jobs=1, force=True)
    assert [r["status"] for r in rows3] == ["ok"]
    assert g.stat().st_mtime_ns > t1
    # another --scale re-slices
    assert [r["status"] for r in run_batch(parts, cfgs[:1], tmp_path, jobs=1, scale=0.9)] == ["ok"]
    assert [r["status"] for r in run_batch(parts, cfgs[:1], tmp_path, jobs=1, scale=0.9)] == ["skipped"]
    # touching the config changes nothing; a config with other values makes the output stale
    time.sleep(0.01)
    os.utime(cfgs[0])
    assert [r["status"] for r in run_batch(parts, cfgs[:1], tmp_path, jobs=1, scale=0.9)] == ["skipped"]
    edited = tmp_path / "cfg" / cfgs[0].name
    edited.parent.mkdir()
    edited.write_text(cfgs[0].read_text().replace("perimeters = 2", "perimeters = 3"))
    assert edited.read_text() != cfgs[0].read_text()
    assert [r["status"] for r in run_batch(parts, [edited], tmp_path, jobs=1, scale=0.9)] == ["ok"]


def test_inputs_folder_glob_and_errors(tmp_path):
    (tmp_path / "b.STL").write_bytes(b"x")
    (tmp_path / "a.obj").write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("x")
    assert [p.name for p in expand_inputs([tmp_path])] == ["a.obj", "b.STL"]
    assert [p.name for p in expand_inputs([str(tmp_path / "*"), str(tmp_path / "b.STL")])] == ["a.obj", "b.STL"]
    with pytest.raises(ConfigError):
        expand_inputs([str(tmp_path / "*.txt")])
    with pytest.raises(ConfigError):
        expand_inputs([str(tmp_path / "missing.stl")])
    with pytest.raises(ConfigError):
        plan_jobs([tmp_path], [tmp_path / "nope.toml"], tmp_path)


@pytest.mark.slow
def test_dask_scheduler_same_summary(run_j2, cfgs, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert cli(*batch_args(tmp_path, cfgs, "--scheduler", cluster.scheduler_address)) == 0
    a = stable(read_csv(run_j2 / "summary.csv"))
    b = stable(read_csv(tmp_path / "summary.csv"))
    for ra, rb in zip(a, b):
        assert Path(ra.pop("output")).name == Path(rb.pop("output")).name
    assert a == b
    for g in sorted(run_j2.glob("*.gcode")):
        assert (tmp_path / g.name).read_bytes() == g.read_bytes(), g.name

"""The Rip study (thesis Table 6) on the 25 and 50 mm squares, first layer only."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from mnslice.cli import typer_command
from mnslice.ripstudy import THESIS, run_study

REQUIRED = ("size_mm", "nozzles", "scope", "strategy", "rip", "time_naive_s", "time_s", "speedup",
            "speedup_naive", "ideal_ratio")


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rip")
    run_study(out, sizes=(25, 50), scopes=("first_layer",), strategies=("thesis", "fast"))
    return out


def test_csv_columns_rip_and_speedup(study):
    with open(study / "rip.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert set(REQUIRED) <= set(rows[0])
    assert len(rows) == 2 * 4 * 2
    for r in rows:
        size = int(r["size_mm"])
        assert float(r["rip"]) == pytest.approx(THESIS[size][0], rel=0.05)
        assert float(r["time_s"]) > 0 and float(r["time_naive_s"]) > 0
        if r["nozzles"] == "1":
            assert float(r["speedup"]) == 1.0 and float(r["speedup_naive"]) == 1.0
            assert float(r["ideal_ratio"]) == 1.0
    # more nozzles pay off on the 50 mm square
    four = [r for r in rows if r["size_mm"] == "50" and r["nozzles"] == "4"]
    assert all(float(r["speedup_naive"]) > 1.2 for r in four)


def test_png_and_markdown(study):
    assert (study / "rip.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (study / "rip.md").read_text()
    assert "| 25 | 2.97 |" in md and "| 50 | 6.15 |" in md


def test_cli_bench_rip(tmp_path):
    rc = typer_command().main(args=["bench", "rip", "--out", str(tmp_path), "--sizes", "25",
                                    "--scope", "first_layer", "--strategy", "fast", "-q"],
                              prog_name="mnslice", standalone_mode=False)
    assert int(rc or 0) == 0
    assert {p.name for p in tmp_path.iterdir()} >= {"rip.csv", "rip.md", "rip.png"}

"""The installed wheel, not the editable checkout: build it, install it into a fresh folder and
run the commands from outside the repository, so presets and models must come from the package.

The wheel is built from a copy of the folders ``pyproject.toml`` maps (nothing is written into
the repository) without build isolation (setuptools from the test extra: no download).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from _paths import ROOT

#: the checkout's presets by name (``rip/square4`` for ``configs/rip/square4.toml``): the wheel
#: ships each once and ``mnslice presets`` lists each
SHIPPED_PRESETS = [p.relative_to(ROOT / "configs").with_suffix("").as_posix()
                   for p in (ROOT / "configs").rglob("*.toml")]

pytestmark = pytest.mark.slow


def _setuptools_new_enough() -> bool:
    try:
        from importlib.metadata import version

        return int(version("setuptools").split(".")[0]) >= 77
    except Exception:  # noqa: BLE001 - not installed
        return False


def _source_copy(dest: Path) -> Path:
    """The project's buildable files (pyproject, readme, every mapped package folder) in ``dest``."""
    dest.mkdir()
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    folders = {Path(d).parts[0] for d in meta["tool"]["setuptools"]["package-dir"].values()}
    for name in ("pyproject.toml", meta["project"]["readme"]):
        shutil.copy2(ROOT / name, dest / name)
    for folder in sorted(folders):
        shutil.copytree(ROOT / folder, dest / folder, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return dest


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    """Build the wheel, ``pip install --no-deps --target`` it; the environment to run it with."""
    if not _setuptools_new_enough():
        pytest.skip("building the wheel offline needs setuptools>=77 (pip install -e '.[test]')")
    base = tmp_path_factory.mktemp("wheel")
    src = _source_copy(base / "src")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", str(src), "--no-deps", "--no-build-isolation", "-w", str(base / "dist")],
                   check=True, capture_output=True, text=True, cwd=base)
    (wheel,) = (base / "dist").glob("mnslice-*.whl")
    target = base / "site"
    subprocess.run([*pip, "install", "--no-deps", "--no-index", "--target", str(target), str(wheel)],
                   check=True, capture_output=True, text=True, cwd=base)
    work = base / "work"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target)}
    env.pop("MNSLICE_DEBUG", None)
    return {"wheel": wheel, "site": target, "work": work, "env": env}


def run(installed: dict, *args: str) -> subprocess.CompletedProcess:
    """``python -m mnslice ARGS`` (or ``python -c`` with ``-c``) with the installed wheel, outside the repo."""
    cmd = [sys.executable, *args] if args[0] == "-c" else [sys.executable, "-m", "mnslice", *args]
    return subprocess.run(cmd, cwd=installed["work"], env=installed["env"], capture_output=True, text=True,
                          timeout=300)


def test_wheel_holds_presets_and_models_once(installed):
    names = zipfile.ZipFile(installed["wheel"]).namelist()
    for want in ("mnslice/presets/square4.toml", "mnslice/presets/rip/square4.toml",
                 "mnslice/models/square_25.stl", "mnslice/models/cube_10.stl", "mnslice/cli/presets_cmd.py"):
        assert want in names
    assert not [n for n in names if n.startswith(("configs/", "models/", "tests/"))]
    assert sum(n.endswith(".toml") for n in names) == len(SHIPPED_PRESETS)


def test_the_wheel_runs_not_the_checkout(installed):
    r = run(installed, "-c", "import mnslice, mnslice.shipped as s; print(mnslice.__file__); "
                             "print(s.presets_dir()); print(s.models_dir())")
    assert r.returncode == 0, r.stderr
    for line in r.stdout.splitlines():
        assert Path(line).is_relative_to(installed["site"]), line


def test_presets_command_lists_them(installed):
    r = run(installed, "presets")
    assert r.returncode == 0, r.stderr
    rows = [line.split()[:3] for line in r.stdout.splitlines()[1:]]
    assert ["square4", "4", "polygon"] in rows and ["rip/single", "1", "linear"] in rows
    assert sorted(r[0] for r in rows) == sorted(SHIPPED_PRESETS)


def test_slice_by_preset_name_then_simulate(installed):
    model = installed["site"] / "mnslice" / "models" / "cube_10.stl"
    out = installed["work"] / "cube.gcode"
    r = run(installed, str(model), "--config", "square4", "-o", str(out), "-q", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    assert "; mnslice:nozzles = 4" in out.read_text()
    r = run(installed, "simulate", str(out), "--json", "--config", "square4", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["nozzles"] == 4 and res["layers"] == 50 and res["retract_balance_ok"]
    assert res["time_s"] > 0


def test_firmware_and_an_unknown_preset(installed):
    r = run(installed, "firmware", "--config", "square4")
    assert r.returncode == 0, r.stderr
    assert "E4:5:6:7" in r.stdout
    r = run(installed, "firmware", "--config", "square5")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.startswith("error: config file not found: square5 (nor a preset: linear2, ")
    assert len(r.stderr.splitlines()) == 1


def test_bench_rip_smallest_case(installed):
    out = installed["work"] / "rip"
    r = run(installed, "bench", "rip", "--sizes", "25", "--scope", "first_layer", "--strategy", "fast",
            "--out", str(out), "--jobs", "1", "-q")
    assert r.returncode == 0, r.stderr
    with open(out / "rip.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r_["nozzles"]) for r_ in rows] == [1, 2, 3, 4]
    assert float(rows[0]["rip"]) == pytest.approx(2.92, abs=0.05)  # README: first-layer Rip of the 25 mm square

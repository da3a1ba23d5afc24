"""The paths every test shares: the repository, its presets and models, and ``../shared/models``.

Import as ``from _paths import ROOT, CONFIGS, MODELS, SHARED_MODELS, MNSLICE, shared_model``
(and ``sliced_and_checked``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
MODELS = ROOT / "models"
SHARED_MODELS = ROOT.parent / "shared" / "models"
MNSLICE = Path(sys.executable).parent / "mnslice"   # the console script of the running venv


def shared_model(name: str) -> Path:
    """``../shared/models/NAME``; skips the calling test (with the reason) when it is absent."""
    path = SHARED_MODELS / name
    if not path.is_file():
        pytest.skip(f"shared test mesh {name} not found at {path} (expected ../shared/models)")
    return path


def sliced_and_checked(mesh: Path, out: Path, preset: str, layer_height: float) -> dict:
    """Slice ``mesh`` with ``configs/PRESET.toml`` at ``layer_height`` to ``out`` by the CLI and
    return ``mnslice simulate --mesh --json``'s summary of the written program."""
    config = str(CONFIGS / f"{preset}.toml")
    subprocess.run([str(MNSLICE), str(mesh), "--config", config, "--layer-height",
                    str(layer_height), "-o", str(out), "-q"], check=True, capture_output=True,
                   text=True)
    run = subprocess.run([str(MNSLICE), "simulate", str(out), "--mesh", str(mesh), "--json",
                          "--config", config], check=True, capture_output=True, text=True)
    return json.loads(run.stdout)


def assert_deposits_right(summary: dict) -> None:
    """A read-back summary (:func:`sliced_and_checked`) of a program that lays every bead
    inside the part (0.1 %) at the right flow (1 %), overlap 3 % at most, coverage 99 %, no
    deposit while retracted, retractions balanced."""
    assert summary["outside_share"] <= 0.001
    assert summary["overlap_max"] <= 0.03
    assert summary["flow_error_max"] <= 0.01
    assert summary["coverage_min"] >= 0.99
    assert summary["violations"] == {"deposit_retracted": 0, "over_prime": 0, "unbalanced_end": 0}
    assert summary["retract_balance_ok"]

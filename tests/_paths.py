"""The paths every test shares: the repository, its presets and models, and ``../shared/models``.

Import as ``from _paths import ROOT, CONFIGS, MODELS, SHARED_MODELS, MNSLICE, shared_model``.
"""

from __future__ import annotations

from pathlib import Path

import sys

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

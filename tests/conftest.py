"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def shared_models() -> Path:
    """``../shared/models`` (real-world meshes, relative to the repo root); skip when absent."""
    path = ROOT.parent / "shared" / "models"
    if not path.is_dir():
        pytest.skip(f"shared test meshes not found at {path} (expected ../shared/models)")
    return path


@pytest.fixture(scope="session")
def models_dir() -> Path:
    """The committed sample models (``models/*.stl``)."""
    return ROOT / "models"

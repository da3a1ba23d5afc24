"""Shared test fixtures and the ``slow`` marker.

Paths come from ``_paths`` (``ROOT``, ``CONFIGS``, ``MODELS``, ``SHARED_MODELS``, ``MNSLICE``).
Tests marked ``@pytest.mark.slow`` (over ~10 s each) are skipped unless pytest runs with
``--slow`` or a ``-m`` expression that names them (``-m slow``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from _paths import MODELS, SHARED_MODELS

SLOW_SKIP_REASON = "slow: run with --slow"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--slow", action="store_true", default=False,
                     help="also run the tests marked slow (skipped by default)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--slow") or "slow" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason=SLOW_SKIP_REASON)
    for item in items:
        if item.get_closest_marker("slow") is not None:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def shared_models() -> Path:
    """``../shared/models`` (real-world meshes, relative to the repo root); skip when absent."""
    if not SHARED_MODELS.is_dir():
        pytest.skip(f"shared test meshes not found at {SHARED_MODELS} (expected ../shared/models)")
    return SHARED_MODELS


@pytest.fixture(scope="session")
def models_dir() -> Path:
    """The committed sample models (``models/*.stl``)."""
    return MODELS

"""The same input gives byte-identical G-code: twice in process, and in a subprocess with a
different ``PYTHONHASHSEED`` (set/dict order must not leak into the output)."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mnslice.cli import main

from _paths import CONFIGS, MNSLICE, MODELS

CASES = [(m, c) for m in ("ring.stl", "star.stl") for c in ("single", "square4")]


def _args(model: str, config: str, out: Path) -> list[str]:
    part = MODELS / model
    if not part.is_file():
        pytest.skip(f"sample model {part} not found")
    return [str(part), "-c", str(CONFIGS / f"{config}.toml"), "-q", "-o", str(out)]


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def first_runs(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("det")
    out = {}
    for model, config in CASES:
        p = d / f"{Path(model).stem}_{config}_a.gcode"
        assert main(_args(model, config, p)) == 0
        out[(model, config)] = p
    return out


@pytest.mark.parametrize("model,config", CASES, ids=[f"{m}-{c}" for m, c in CASES])
def test_in_process_twice(model, config, first_runs, tmp_path):
    p = tmp_path / "b.gcode"
    assert main(_args(model, config, p)) == 0
    a = first_runs[(model, config)]
    assert a.read_bytes() == p.read_bytes(), f"{model} {config}: two in-process runs differ"
    assert a.stat().st_size > 1000


@pytest.mark.parametrize("seed", ["0", pytest.param("12345", marks=pytest.mark.slow)])
def test_subprocess_other_hash_seed(seed, first_runs, tmp_path):
    """All four cases in one subprocess per hash seed (one interpreter start each)."""
    if not MNSLICE.exists():
        pytest.skip(f"console script not found at {MNSLICE}")
    code = ("import sys\nfrom mnslice.cli import main\n"
            "for a in sys.argv[1:]:\n"
            "    rc = main(a.split('\\x1f'))\n"
            "    if rc: sys.exit(rc)\n")
    outs, argv = {}, []
    for model, config in CASES:
        p = tmp_path / f"{Path(model).stem}_{config}_{seed}.gcode"
        outs[(model, config)] = p
        argv.append("\x1f".join(_args(model, config, p)))
    env = dict(os.environ, PYTHONHASHSEED=seed)
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                       env=env, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for key, p in outs.items():
        assert _sha(p) == _sha(first_runs[key]), f"{key}: differs with PYTHONHASHSEED={seed}"


def test_console_script_matches(first_runs, tmp_path):
    """The installed ``mnslice`` script (its own interpreter, random hash seed) agrees too."""
    if not MNSLICE.exists():
        pytest.skip(f"console script not found at {MNSLICE}")
    model, config = "star.stl", "square4"
    p = tmp_path / "script.gcode"
    env = dict(os.environ, PYTHONHASHSEED="random")
    r = subprocess.run([str(MNSLICE), *_args(model, config, p)], capture_output=True, text=True,
                       env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert p.read_bytes() == first_runs[(model, config)].read_bytes()

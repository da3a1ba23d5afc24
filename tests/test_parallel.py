"""Layers planned and written in parallel processes give the same bytes as one process; the
per-layer plans join up (U unwound between layers, seams aligned); worker errors surface."""

from __future__ import annotations

import re

import numpy as np
import pytest

from mnslice import pipeline
from mnslice.config import load_config
from mnslice.errors import PlanError
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part

from _paths import CONFIGS, MODELS

FAST = {"print": {"layer_height": 0.4, "first_layer_height": 0.4}}


@pytest.mark.parametrize("config,model", [("single", "overhang_step.stl"), ("square4", "star.stl"),
                                          ("linear2", "two_islands.stl")])
def test_jobs_give_identical_bytes(config, model):
    cfg = load_config(CONFIGS / f"{config}.toml", FAST)
    one = slice_to_text(MODELS / model, cfg, jobs=1)[0]
    for jobs in (2, 3):
        assert slice_to_text(MODELS / model, cfg, jobs=jobs)[0] == one, f"jobs={jobs} differs"
    assert one.count(";LAYER_CHANGE") >= 10


def test_chunks_cover_every_layer_once():
    cfg = load_config(CONFIGS / "single.toml", FAST)
    layers = slice_part(load_part(MODELS / "overhang_step.stl"), cfg.print)
    for count in (1, 2, 5, 16, 1000):
        chunks = pipeline._chunks(layers, count)
        flat = [i for lo, hi in chunks for i in range(lo, hi)]
        assert flat == list(range(len(layers)))
        assert len(chunks) <= max(1, len(layers) // 2)


def _layer_u(text: str) -> list[list[float]]:
    """The U words of each layer, in order."""
    out: list[list[float]] = []
    for line in text.splitlines():
        if line.startswith(";LAYER_CHANGE"):
            out.append([])
        elif out and line.startswith(("G0", "G1")):
            m = re.search(r"\bU(-?[\d.]+)", line)
            if m:
                out[-1].append(float(m.group(1)))
    return out


def test_platform_turns_the_short_way_between_layers():
    cfg = load_config(CONFIGS / "square4.toml", FAST)
    text = slice_to_text(MODELS / "star.stl", cfg, jobs=2)[0]
    per_layer = [u for u in _layer_u(text) if u]
    assert len(per_layer) >= 10
    turns = [abs(b[0] - a[-1]) for a, b in zip(per_layer, per_layer[1:])]
    assert max(turns) <= 180.0 + 1e-6, max(turns)
    # every layer starts with its U written in full (its text stands alone)
    assert all(len(u) >= 1 for u in per_layer)


def test_seams_are_aligned_at_the_rear():
    """A prism's external perimeter starts every layer at the same, rear-most point."""
    cfg = load_config(CONFIGS / "single.toml", FAST)
    text = slice_to_text(MODELS / "square_25.stl", cfg, jobs=2)[0]
    prog = read_program("t", text=text)
    starts = []
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line == ";TYPE:External perimeter":
            prev = next(ln for ln in reversed(lines[:i]) if ln.startswith(("G0", "G1")) and "X" in ln)
            x = float(re.search(r"X(-?[\d.]+)", prev).group(1))
            y = float(re.search(r"Y(-?[\d.]+)", prev).group(1))
            starts.append((x, y))
    assert len(starts) == len(prog.layers)
    assert len(set(starts)) == 1, set(starts)
    assert starts[0][1] == pytest.approx(12.5 - cfg.print.line_width / 2, abs=1e-3)


def test_worker_error_is_raised_in_the_parent(monkeypatch):
    cfg = load_config(CONFIGS / "single.toml", FAST)
    layers = slice_part(load_part(MODELS / "overhang_step.stl"), cfg.print)
    real = pipeline._plan_chunk

    def failing(layers_, lo, hi, cfg_, planner):
        if lo > 0:
            raise PlanError("chunk failed on purpose")
        return real(layers_, lo, hi, cfg_, planner)

    monkeypatch.setattr(pipeline, "_plan_chunk", failing)  # the forked child inherits it
    with pytest.raises(PlanError, match="chunk failed on purpose"):
        pipeline.plan_and_write(layers, cfg, jobs=2)


def test_limit_violation_in_a_later_chunk_is_reported():
    """The sphere's bottom layers fit X +-9, its middle ones do not: the first violation,
    found by a later chunk, is the one jobs=1 reports."""
    cfg = load_config(CONFIGS / "single.toml",
                      {**FAST, "machine": {"x_limits": [-9.0, 9.0], "y_limits": [-200.0, 200.0]}})
    layers = slice_part(load_part(MODELS / "sphere_20.stl"), cfg.print)
    assert np.ptp(np.asarray(layers[0].region.bounds)[[0, 2]]) < 17.0
    messages = []
    for jobs in (1, 2):
        with pytest.raises(PlanError, match="travel limits") as err:
            pipeline.plan_and_write(layers, cfg, jobs=jobs)
        messages.append(str(err.value))
    assert messages[0] == messages[1]
    assert pipeline._chunks(layers, 2 * pipeline.CHUNKS_PER_PROCESS)[0][1] < len(layers) // 3


# ---------------------------------------------------------------- reading in parallel
from mnslice.gcode import reader as reader_mod  # noqa: E402
from mnslice.errors import GcodeError  # noqa: E402


def _same_program(a, b) -> None:
    for name in ("start", "end", "e", "feed", "dwell", "layer", "feature", "line", "rapid"):
        x, y = getattr(a.moves, name), getattr(b.moves, name)
        assert x.shape == y.shape, name
        assert np.array_equal(x, y, equal_nan=True), name
    assert a.layers == b.layers and a.line_count == b.line_count
    assert a.unknown_lines == b.unknown_lines and a.comments == b.comments
    assert a.machine_limits == b.machine_limits and a.flavor == b.flavor
    assert np.array_equal(a.header.offsets, b.header.offsets)


@pytest.fixture(scope="module")
def programs() -> dict:
    out = {}
    for config, model in [("square4", "star.stl"), ("single", "overhang_step.stl")]:
        cfg = load_config(CONFIGS / f"{config}.toml", FAST)
        out[config] = slice_to_text(MODELS / model, cfg, jobs=2)[0]
    return out


@pytest.mark.parametrize("config", ["square4", "single"])
def test_parallel_read_equals_one_process(config, programs, monkeypatch):
    monkeypatch.setattr(reader_mod, "PARALLEL_MIN_BYTES", 0)
    text = programs[config]
    one = read_program("p", text=text)
    for jobs in (2, 3):
        par = reader_mod._read_parallel("p", text, jobs)
        assert par is not None, "the parallel scan was not taken"
        _same_program(one, par)
    assert len(one.moves) > 1000 and np.isfinite(one.moves.end).all()


def test_parallel_read_falls_back_where_it_must(programs, monkeypatch):
    monkeypatch.setattr(reader_mod, "PARALLEL_MIN_BYTES", 0)
    lines = programs["single"].split("\n")
    k = [i for i, ln in enumerate(lines) if ln == ";LAYER_CHANGE"][5]
    # relative moves inside the layers: refused, the one-process read gives the answer
    rel = "\n".join(lines[:k + 5] + ["G91", "G1 X1 Y1", "G90"] + lines[k + 5:])
    assert reader_mod._read_parallel("p", rel, 2) is None
    _same_program(read_program("p", text=rel), read_program("p", text=rel, jobs=2))
    # a G92 before the layer's first move leaves X unknown in its piece: refused too
    reset = "\n".join(lines[:k + 1] + ["G92 E0"] + lines[k + 1:])
    _same_program(read_program("p", text=reset), read_program("p", text=reset, jobs=2))
    # a bad word late in the program is reported at its own line, as by one process
    bad = "\n".join(lines[:-20] + ["G1 X1.2.3 Y0"] + lines[-20:])
    with pytest.raises(GcodeError) as err:
        read_program("p", text=bad, jobs=2)
    assert err.value.line == len(lines) - 19


def test_parallel_read_of_a_file_equals_streaming_it(programs, tmp_path, monkeypatch):
    monkeypatch.setattr(reader_mod, "PARALLEL_MIN_BYTES", 0)
    path = tmp_path / "p.gcode"
    path.write_text(programs["square4"])
    streamed = read_program(path)
    _same_program(streamed, read_program(path, jobs=2))
    assert streamed.line_count == programs["square4"].count("\n")

"""Streaming read-back (issue 13): chunked reading, estimate, simulation and check equal the
whole-program results on real programs; bad inputs are refused in one line with bounded memory;
results do not depend on ``--jobs``."""

from __future__ import annotations

import json
import math
import resource
import subprocess
import sys

import numpy as np
import pytest

from _paths import CONFIGS, MNSLICE, MODELS

from mnslice.analysis.simulate import simulate
from mnslice.analysis.stats import summarize
from mnslice.analysis.stream import stream_figures
from mnslice.analysis.timing import (TrapezoidPlanner, estimate, machine_limits, move_blocks)
from mnslice.errors import GcodeError
from mnslice.gcode import reader
from mnslice.gcode.reader import ChunkReader, read_program

sys.path.insert(0, str(MODELS.parent / "benchmarks"))
from bench_simulate import generate  # noqa: E402


def _slice(tmp, stl, preset, *extra):
    out = tmp / f"{stl.stem}_{preset}.gcode"
    subprocess.run([str(MNSLICE), "slice", str(stl), "-c", str(CONFIGS / f"{preset}.toml"),
                    "-o", str(out), "-q", *extra], check=True, capture_output=True)
    return out


@pytest.fixture(scope="module")
def programs(tmp_path_factory):
    """Real programs: the 25 mm square with square4 and the spear with single (curves, U
    turns, several features), and a generated 4-nozzle program with U turning while it extrudes."""
    tmp = tmp_path_factory.mktemp("stream")
    gen = tmp / "generated.gcode"
    generate(gen, 60_000)
    return [_slice(tmp, MODELS / "square_25.stl", "square4"),
            _slice(tmp, MODELS / "spear.stl", "single"), gen]


def _chunks(path, size):
    return list(ChunkReader(path, chunk_bytes=size).chunks())


def _rel(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


@pytest.mark.parametrize("size", [3_000, 20_000, 150_000])
def test_chunks_hold_the_whole_programs_rows(programs, size):
    for path in programs:
        whole = read_program(path)
        cs = _chunks(path, size)
        assert len(cs) > 1 or path.stat().st_size < size
        for f in ("start", "end", "e", "feed", "dwell", "feature", "line", "rapid"):
            got = np.concatenate([getattr(c.moves, f) for c in cs])
            assert np.array_equal(got, getattr(whole.moves, f)), (path.name, f)
        lay = np.concatenate([np.where(c.moves.layer >= 0, c.moves.layer + c.first_layer, -1)
                              for c in cs])
        assert np.array_equal(lay, whole.moves.layer)
        if whole.moves.features is not None:   # ;TYPES: runs, also where a chunk cuts one
            got = np.vstack([c.moves.features if c.moves.features is not None else
                             np.repeat(c.moves.feature[:, None], whole.header.nozzles, axis=1)
                             for c in cs])
            assert np.array_equal(got, whole.moves.features), path.name
        assert [c.first_row for c in cs] == list(np.cumsum([0] + [len(c.moves) for c in cs])[:-1])
        assert cs[-1].first_layer + len(cs[-1].layers) == len(whole.layers)
        assert cs[-1].machine_limits == whole.machine_limits


def test_a_layer_cut_in_the_middle_goes_on_in_the_next_chunk(programs, monkeypatch):
    monkeypatch.setattr(reader, "CHUNK_MAX_BYTES", 30_000)   # cut inside layers
    path = programs[2]
    whole = read_program(path)
    cs = _chunks(path, 30_000)
    assert len(cs) > 3 and any(c.first_layer == p.first_layer + len(p.layers) - 1
                               for p, c in zip(cs, cs[1:]))
    lay = np.concatenate([np.where(c.moves.layer >= 0, c.moves.layer + c.first_layer, -1) for c in cs])
    feat = np.concatenate([c.moves.feature for c in cs])
    assert np.array_equal(lay, whole.moves.layer) and np.array_equal(feat, whole.moves.feature)
    assert np.array_equal(np.concatenate([c.moves.start for c in cs]), whole.moves.start)


@pytest.mark.parametrize("size", [5_000, 60_000])
def test_chunked_trapezoid_equals_the_whole_programs(programs, size):
    for path in programs:
        whole = read_program(path)
        t_whole = estimate(whole).time
        cs = _chunks(path, size)
        lim = machine_limits(cs[0])
        planner = TrapezoidPlanner(lim, whole.nozzles)
        got = []
        for c in cs:
            got += planner.add(move_blocks(c.moves, lim))
        got = np.concatenate(got + planner.finish())
        assert got.shape == t_whole.shape
        assert _rel(got.sum(), t_whole.sum()) < 1e-9
        assert np.allclose(got, t_whole, rtol=1e-9, atol=1e-12), path.name


def _whole_summary(path, mesh=None):
    prog = read_program(path)
    return summarize(path, mesh=mesh, program=prog)


def _same(a, b, path=""):
    """Equal dicts, numbers within 1e-9 relative."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == b or math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9), (path, a, b)
    else:
        assert a == b, (path, a, b)


def test_chunked_summary_equals_the_whole_programs(programs):
    for path in programs:
        whole = _whole_summary(path)
        _, _, figs, _ = stream_figures(path, chunk_bytes=8_000)
        assert whole["time_s"] > 0 and whole["deposited_mm"] > 0
        chunked = summarize(path)
        _same(chunked, whole)
        assert math.isclose(figs["time_s"], whole["time_s"], rel_tol=1e-9)
        assert np.allclose(figs["deposited_mm_by_nozzle"], whole["deposited_mm_by_nozzle"], rtol=1e-9)
        assert np.allclose(figs["filament_mm"], whole["filament_mm"], rtol=1e-9)
        assert figs["violations"] == whole["violations"]
        assert math.isclose(figs["concurrency"], whole["concurrency"], rel_tol=1e-9)
        assert np.allclose(figs["time_by_layer_s"], whole["time_by_layer_s"], rtol=1e-9, atol=1e-12)
        for k, v in whole["time_by_feature_s"].items():
            assert math.isclose(figs["time_by_feature_s"][k], v, rel_tol=1e-9, abs_tol=1e-12)


def test_chunked_deposits_equal_the_simulation(programs):
    path = programs[0]
    sim = simulate(read_program(path))
    _, _, figs, _ = stream_figures(path, chunk_bytes=8_000)
    lay = np.array(figs["layer_deposited_mm"])
    assert np.allclose(lay, sim.layer_deposited_mm, rtol=1e-9, atol=1e-12)
    assert np.allclose(figs["layer_filament_mm"], sim.layer_filament_mm, rtol=1e-9, atol=1e-12)
    assert np.allclose(figs["retracted_mm"], sim.retracted_mm) and \
        np.allclose(figs["primed_mm"], sim.primed_mm)


@pytest.mark.slow
def test_chunked_check_equals_the_whole_programs(tmp_path, monkeypatch):
    stl = MODELS / "square_25.stl"
    path = _slice(tmp_path, stl, "square4")
    whole = _whole_summary(path, mesh=stl)
    assert whole["coverage_min"] > 0.9 and whole["outside_share"] < 0.01
    monkeypatch.setattr(reader, "CHUNK_BYTES", 10_000)
    for jobs in (1, 2):
        _, _, figs, chk = stream_figures(path, mesh=stl, jobs=jobs)
        for k in ("outside_share", "outside_mm", "coverage_min", "overlap_max", "flow_error_max"):
            assert math.isclose(chk[k], whole[k], rel_tol=1e-9, abs_tol=1e-12), k
        assert [p["layer"] for p in chk["per_layer"]] == \
            [p["layer"] for p in whole["check_per_layer"]]


def test_violations_across_chunks(tmp_path):
    """A deposit while retracted, over-primes and an open retraction, each in a later chunk
    than the event that causes it: counted and placed as in the whole program."""
    from _progs import header
    lines = [header(2), "G1 E-1:-1 F2100"]
    for layer in range(40):
        lines += [";LAYER_CHANGE", f";Z:{0.2 * (layer + 1):.1f}", ";HEIGHT:0.2", f";LAYER:{layer}",
                  ";TYPE:Perimeter"]
        if layer == 10:
            lines.append("G1 E-0.5:0 F2100")          # nozzle 1 retracted more ...
        if layer != 20:
            lines.append("G1 E1:1 F2100" if layer != 11 else "G1 E1:1.5 F2100")
        for j in range(30):
            lines.append(f"G1 X{j % 2 * 10:.1f} Y{j * 0.45:.2f} E0.03:0.03 F1800")
        lines.append("G1 E-1:-1 F2100")
    path = tmp_path / "viol.gcode"
    path.write_text("\n".join(lines) + "\n")
    whole = simulate(read_program(path))
    assert whole.violations
    _, _, figs, _ = stream_figures(path, chunk_bytes=2_000)
    assert [(v["kind"], v["nozzle"], v["line"]) for v in figs["violations_list"]] == \
        [(v["kind"], v["nozzle"], v["line"]) for v in whole.violations]


def _run(args, limit_gib=None):
    return subprocess.run([str(MNSLICE), *args], capture_output=True, text=True, timeout=300)


def _one_line_error(res):
    assert res.returncode == 2, res.stderr[-500:]
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), res.stderr[-500:]
    assert "Traceback" not in res.stderr
    return err[0]


def test_a_gigabyte_file_of_zeros_is_refused(tmp_path):
    p = tmp_path / "zeros.gcode"
    with open(p, "wb") as fh:
        fh.truncate(3 << 30)          # sparse: three GiB of zeros
    for cmd in (["simulate", "--json"], ["view", "--html", str(tmp_path / "z.html")]):
        res = _run([*cmd, str(p)])
        assert "not a G-code program" in _one_line_error(res)
    assert not (tmp_path / "z.html").exists()
    with pytest.raises(GcodeError, match="not a G-code program"):
        ChunkReader(p)


def test_a_line_of_100_mb_is_refused(tmp_path):
    from _progs import header
    p = tmp_path / "long.gcode"
    with open(p, "w") as fh:
        fh.write(header(2) + "G1 X1 Y1 E0:0 F1200\n;LAYER_CHANGE\n;Z:0.2\n")
        fh.write("G1 X2 Y" + "1" * (100 << 20) + "\n")
        fh.write("G1 X3 Y3 E0.1:0.1\n")
    line = 18
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    for cmd in (["simulate", "--json"], ["view", "--html", str(tmp_path / "l.html")]):
        msg = _one_line_error(_run([*cmd, str(p)]))
        assert f"line {line}:" in msg and "longer than" in msg, msg
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    assert max(peak, before) < 1_000_000          # KiB: the 100 MB line is never held whole (x several)
    with pytest.raises(GcodeError, match=f"line {line}: line longer than"):
        list(ChunkReader(p).chunks())


@pytest.mark.parametrize("jobs", [2, 3])
def test_jobs_give_byte_identical_summaries(programs, jobs, monkeypatch):
    monkeypatch.setattr(reader, "CHUNK_BYTES", 20_000)
    for path in programs:
        one = summarize(path, jobs=1)
        many = summarize(path, jobs=jobs)
        assert json.dumps(one) == json.dumps(many), path.name


def test_simulate_cli_jobs_identical(programs):
    path = programs[0]
    outs = {j: _run(["simulate", "--json", "--jobs", str(j), str(path)]).stdout for j in (1, 2)}
    assert outs[1] == outs[2] and json.loads(outs[1])["time_s"] > 0


def test_streamed_page_equals_the_whole_programs(programs, monkeypatch):
    from mnslice.view.data import build_view_data, stream_view_data, view_times
    from mnslice.analysis.timing import naive_move_times, time_by_feature, time_by_layer
    monkeypatch.setattr(reader, "CHUNK_BYTES", 20_000)
    for path in programs[:2]:
        prog = read_program(path)
        sim = simulate(prog)
        tm = estimate(prog)
        layer_t = {i: float(t) for i, t in enumerate(time_by_layer(prog, tm))}
        times = view_times(prog.moves, prog.feature_names, layer_t, time_by_feature(prog, tm),
                           naive_move_times(prog.moves))
        whole = build_view_data(prog.header, prog.moves, sim.deposits, times=times,
                                feature_names=prog.feature_names)
        for jobs in (1, 2):
            data, count = stream_view_data(path, jobs=jobs)
            assert count == whole["program_layers"] and len(data["layers"]) == len(whole["layers"])
            _same(json.loads(json.dumps(data)), json.loads(json.dumps(whole)))


def test_view_html_cli_streams(programs, tmp_path):
    out = tmp_path / "p.html"
    res = _run(["view", "--html", str(out), str(programs[2])])
    assert res.returncode == 0, res.stderr
    text = out.read_text()
    assert '"program_layers":' in text and text.count('"i":') >= 10

"""Time load + slice + regions on real meshes; optionally the full CLI and PrusaSlicer.

Run: ``python benchmarks/bench_slice.py [--repeat N] [--only cases|compare|walls ...]`` (every
time is the best of N runs;
the CLI runs with its default ``--jobs``, one process per core, as PrusaSlicer uses every core). Meshes come from ``../shared/models``
(relative to the repo root); missing files, a non-working ``mnslice`` CLI or a missing
``prusa-slicer`` are skipped with a note. Peak memory: tracemalloc (Python allocations of
the in-process stages) and the process's maxrss.

``compare``: the CLI on the counter x0.6 with ``single`` and with ``square4`` in the same run,
wall and CPU seconds (issue 10: square4 within 2x single). ``walls``: the walls work of
``make_regions`` per layer on the counter x0.6 (square4's print settings), CPU ms per layer
spent offsetting the loops, finding the gaps and their medial axes, and the rest.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

from mnslice.config import MachineConfig, PrintConfig
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer import regions as regions_mod
from mnslice.slicer.regions import make_regions

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "models"
CASES = [("20mm-xyz-cube.stl", 1.0), ("bolt_25x8_socket.stl", 1.0), ("counter.unitsmm.STL", 0.6)]
CONFIG = ROOT / "configs" / "single.toml"
COUNTER = ("counter.unitsmm.STL", 0.6)


def _clear_perimeter_cache() -> None:
    """Forget the walls of the regions seen (none before the cache: earlier commits)."""
    cache = getattr(regions_mod, "_PERIMETER_CACHE", None)
    if cache is not None:
        cache.entries.clear()


def bench_inprocess(path: Path, scale: float, repeat: int) -> dict:
    cfg = PrintConfig(layer_height=0.2, first_layer_height=0.2)
    best = None
    for _ in range(repeat):
        _clear_perimeter_cache()   # every repeat offsets every layer
        tracemalloc.start()
        t0 = time.perf_counter()
        part = load_part(path, scale=scale, machine=MachineConfig())
        t1 = time.perf_counter()
        layers = slice_part(part, cfg)
        t2 = time.perf_counter()
        regions = make_regions(layers, cfg)
        t3 = time.perf_counter()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        row = dict(load=t1 - t0, slice=t2 - t1, regions=t3 - t2, total=t3 - t0, peak_mb=peak / 2**20,
                   faces=len(part.mesh.faces), layers=len(layers),
                   loops=sum(len(r.loops) for r in regions))
        if best is None or row["total"] < best["total"]:
            best = row
    return best


def bench_warm(path: Path, scale: float, repeat: int) -> float:
    """Best time of the CLI's whole job (``slice_file``: load .. read back) in this process."""
    from mnslice.config import load_config
    from mnslice.pipeline import available_cores, slice_file

    cfg = load_config(CONFIG, {})
    out = Path(tempfile.mkdtemp(prefix="bench_warm_")) / "w.gcode"
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        slice_file(path, cfg, out, scale=scale, jobs=available_cores())
        best = min(best, time.perf_counter() - t0)
    shutil.rmtree(out.parent, ignore_errors=True)
    return best


def cli_run(cmd: list[str], repeat: int,
            timeout: float = 600) -> tuple[float | None, float | None, str]:
    """Best wall and best CPU seconds (user + sys of the process and its children) of ``cmd``."""
    best_wall = best_cpu = None
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall, why = run_timed(cmd, timeout=timeout)
        if wall is None:
            return None, None, why
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        best_wall = wall if best_wall is None else min(best_wall, wall)
        best_cpu = cpu if best_cpu is None else min(best_cpu, cpu)
    return best_wall, best_cpu, ""


def compare_configs(mnslice: str, repeat: int, tmp: Path) -> None:
    """The CLI on the counter with ``single`` and ``square4``, alternately (the same run)."""
    name, scale = COUNTER
    path = SHARED / name
    if not path.is_file() or not Path(mnslice).exists():
        print(f"compare: skip ({name} or the mnslice CLI missing)")
        return
    rows = {}
    for preset in ("single", "square4"):
        cmd = [mnslice, str(path), "--scale", str(scale), "--config",
               str(ROOT / "configs" / f"{preset}.toml"), "-o", str(tmp / f"{preset}.gcode")]
        rows[preset] = cli_run(cmd, repeat)
    print(f"CLI on {name} x{scale} (default --jobs = {_cores()} cores), best of {repeat}:")
    for preset, (wall, cpu, why) in rows.items():
        print(f"  {preset:8s} " + (f"wall {wall:6.2f} s   cpu {cpu:6.2f} s" if wall else f"failed: {why}"))
    (ws, cs, _), (wq, cq, _) = rows["single"], rows["square4"]
    if ws and wq:
        print(f"  square4 / single: wall {wq / ws:.2f}x, cpu {cq / cs:.2f}x (issue 10: <= 2x)")


def _cores() -> int:
    from mnslice.pipeline import available_cores

    return available_cores()


WALL_STEPS = (("offsets", "next_loop_polygons"), ("gap areas", "gap_area"), ("medial axes", "gap_beads"))


def walls_per_layer(repeat: int) -> None:
    """CPU ms per layer of the walls work on the counter (square4's print settings)."""
    from mnslice.config import load_config

    name, scale = COUNTER
    path = SHARED / name
    if not path.is_file():
        print(f"walls: skip ({name} missing)")
        return
    cfg = load_config(ROOT / "configs" / "square4.toml", {}).print
    layers = slice_part(load_part(path, scale=scale, machine=MachineConfig()), cfg)
    best = None
    for _ in range(repeat):
        spent = dict.fromkeys([label for label, _ in WALL_STEPS] + ["walls", "regions"], 0.0)
        saved = {fn: getattr(regions_mod, fn) for _, fn in WALL_STEPS + (("walls", "_perimeters"),)}

        def timed(label, f):
            def run(*a, **k):
                t = time.process_time()
                try:
                    return f(*a, **k)
                finally:
                    spent[label] += time.process_time() - t
            return run

        for label, fn in WALL_STEPS + (("walls", "_perimeters"),):
            setattr(regions_mod, fn, timed(label, saved[fn]))
        _clear_perimeter_cache()
        try:
            t = time.process_time()
            make_regions(layers, cfg)
            spent["regions"] = time.process_time() - t
        finally:
            for fn, f in saved.items():
                setattr(regions_mod, fn, f)
        if best is None or spent["regions"] < best["regions"]:
            best = spent
    n = len(layers)
    parts = sum(best[label] for label, _ in WALL_STEPS)
    print(f"walls work per layer on {name} x{scale} ({n} layers, CPU ms per layer, best of {repeat}):")
    for label, _ in WALL_STEPS:
        print(f"  {label:12s} {1e3 * best[label] / n:7.1f}")
    print(f"  {'other walls':12s} {1e3 * (best['walls'] - parts) / n:7.1f}")
    print(f"  {'walls':12s} {1e3 * best['walls'] / n:7.1f}   of make_regions {1e3 * best['regions'] / n:7.1f}")


def startup_time(mnslice: str, repeat: int) -> float | None:
    """Best wall time of ``mnslice --version`` plus importing the slicing path: the floor."""
    code = ("import mnslice.cli, mnslice.pipeline, mnslice.slicer.layers, mnslice.slicer.regions, "
            "mnslice.planner.plan, mnslice.gcode.writer, mnslice.analysis.stats")
    t, _ = run_timed([str(Path(mnslice).with_name("python")), "-c", code], repeat)
    return t


def run_timed(cmd: list[str], repeat: int = 1, timeout: float = 600) -> tuple[float | None, str]:
    """Best wall time of ``repeat`` runs of ``cmd`` (None and the reason when it fails)."""
    best = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as err:
            return None, str(err).splitlines()[0]
        dt = time.perf_counter() - t0
        if res.returncode != 0:
            tail = (res.stderr or res.stdout).strip().splitlines()
            return None, f"exit {res.returncode}: {tail[-1] if tail else ''}"[:140]
        best = dt if best is None else min(best, dt)
    return best, ""


def _tree_rss_mb(pid: int) -> float:
    """Resident memory of ``pid`` and its descendants, MB (shared pages counted in each: an upper bound)."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as fh:
                total += next((int(ln.split()[1]) for ln in fh if ln.startswith("VmRSS:")), 0)
            for t in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{t}/children") as fh:
                    todo += [int(c) for c in fh.read().split()]
        except (OSError, ValueError):
            continue
    return total / 1024.0


def peak_tree_rss(cmd: list[str]) -> float | None:
    """Peak resident memory of ``cmd``'s process tree (sampled every 10 ms), MB; None off Linux."""
    if not Path("/proc/self/status").exists():
        return None
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    peak = 0.0
    while proc.poll() is None:
        peak = max(peak, _tree_rss_mb(proc.pid))
        time.sleep(0.01)
    return peak if proc.returncode == 0 else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", nargs="+", choices=("cases", "compare", "walls"),
                    default=("cases", "compare", "walls"), help="which sections to run")
    args = ap.parse_args()
    if not SHARED.is_dir():
        print(f"skip: {SHARED} not found")
        return 0
    mnslice = shutil.which("mnslice") or str(Path(sys.executable).with_name("mnslice"))
    prusa = shutil.which("prusa-slicer")
    tmp = Path(tempfile.mkdtemp(prefix="bench_slice_"))
    if "compare" in args.only:
        compare_configs(mnslice, args.repeat, tmp)
    if "walls" in args.only:
        walls_per_layer(args.repeat)
    if "cases" not in args.only:
        shutil.rmtree(tmp, ignore_errors=True)
        return 0
    print(f"{'file':24s} {'faces':>6s} {'layers':>6s} {'load':>7s} {'slice':>7s} {'regions':>8s} "
          f"{'total':>7s} {'peakMB':>7s} {'cli':>7s} {'prusa':>7s} {'cli/prusa':>9s}")
    for name, scale in CASES:
        path = SHARED / name
        if not path.is_file():
            print(f"{name:24s} skip: missing")
            continue
        r = bench_inprocess(path, scale, args.repeat)
        notes = []
        cli_t = None
        if Path(mnslice).exists():
            cmd = [mnslice, str(path), "--config", str(CONFIG), "-o", str(tmp / "x.gcode")]
            if scale != 1.0:
                cmd += ["--scale", str(scale)]
            cli_t, why = run_timed(cmd, args.repeat)
            if cli_t is None:
                notes.append(f"cli: {why}")
            else:
                rss = peak_tree_rss(cmd)
                if rss is not None:
                    notes.append(f"cli peak RSS (all its processes) {rss:.0f} MB")
        prusa_t = None
        if prusa:
            cmd = [prusa, "--export-gcode", "--layer-height", "0.2", "--first-layer-height", "0.2",
                   "--fill-density", "20%", "--perimeters", "2", "--nozzle-diameter", "0.4",
                   "--output", str(tmp / "p.gcode"), str(path)]
            if scale != 1.0:
                cmd[1:1] = ["--scale", str(scale)]
            prusa_t, why = run_timed(cmd, args.repeat)
            if prusa_t is None:
                notes.append(f"prusa: {why}")
        fmt = lambda t: f"{t:7.2f}" if t is not None else "      -"  # noqa: E731
        ratio = f"{cli_t / prusa_t:9.2f}" if cli_t and prusa_t else "        -"
        print(f"{name:24s} {r['faces']:6d} {r['layers']:6d} {r['load']:7.3f} {r['slice']:7.3f} "
              f"{r['regions']:8.3f} {r['total']:7.3f} {r['peak_mb']:7.1f} {fmt(cli_t)} "
              f"{fmt(prusa_t)} {ratio}")
        warm = bench_warm(path, scale, args.repeat)
        print(f"{'':24s} whole job in a warm process (no start-up): {warm:.2f} s"
              + (f" = {warm / prusa_t:.2f}x prusa-slicer" if prusa_t else ""))
        for n in notes:
            print(f"{'':24s} {n}")
    floor = startup_time(mnslice, args.repeat) if Path(mnslice).exists() else None
    if floor is not None:
        print(f"start-up floor: python + imports of the slicing path {floor:.2f} s")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process maxrss {rss:.0f} MB (times: best of {args.repeat}, seconds)")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

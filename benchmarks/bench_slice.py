"""Time load + slice + regions on real meshes; optionally the full CLI and PrusaSlicer.

Run: ``python benchmarks/bench_slice.py [--repeat N]`` (every time is the best of N runs;
the CLI runs with its default ``--jobs``, one process per core, as PrusaSlicer uses every core). Meshes come from ``../shared/models``
(relative to the repo root); missing files, a non-working ``mnslice`` CLI or a missing
``prusa-slicer`` are skipped with a note. Peak memory: tracemalloc (Python allocations of
the in-process stages) and the process's maxrss.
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
from mnslice.slicer.regions import make_regions

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "models"
CASES = [("20mm-xyz-cube.stl", 1.0), ("bolt_25x8_socket.stl", 1.0), ("counter.unitsmm.STL", 0.6)]
CONFIG = ROOT / "configs" / "single.toml"


def bench_inprocess(path: Path, scale: float, repeat: int) -> dict:
    cfg = PrintConfig(layer_height=0.2, first_layer_height=0.2)
    best = None
    for _ in range(repeat):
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
    args = ap.parse_args()
    if not SHARED.is_dir():
        print(f"skip: {SHARED} not found")
        return 0
    mnslice = shutil.which("mnslice") or str(Path(sys.executable).with_name("mnslice"))
    prusa = shutil.which("prusa-slicer")
    tmp = Path(tempfile.mkdtemp(prefix="bench_slice_"))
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

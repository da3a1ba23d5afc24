"""Batch throughput: the 10 shared meshes x (single, square4), with 1 and 2 worker processes.

Run: ``python benchmarks/bench_batch.py [--jobs 1,2] [--out benchmarks/results]``. Meshes come
from ``../shared/models`` (relative to the repo root); ``counter.unitsmm.STL`` is sliced at
scale 0.6 (at 1.0 it does not fit the platform), every other part at 1.0. Parts the slicer
refuses are failed rows and count in the throughput like the others (they cost ~0 s).
Writes ``OUT/bench_batch.json`` and ``OUT/bench_batch.md``; the summaries of each run go to
a temporary folder.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from mnslice.batch import finish_rows, plan_jobs, run_unordered, write_summary

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "models"
CONFIGS = [ROOT / "configs" / "single.toml", ROOT / "configs" / "square4.toml"]
SCALE = {"counter.unitsmm.STL": 0.6}


def run(n_jobs: int, out: Path) -> dict:
    parts = sorted(p for p in SHARED.iterdir() if p.suffix.lower() in (".stl", ".obj", ".3mf"))
    jobs = plan_jobs(parts, CONFIGS, out, force=True)
    jobs = [dataclasses.replace(j, scale=SCALE.get(Path(j.part).name, 1.0)) for j in jobs]
    t0 = time.perf_counter()
    rows = run_unordered(jobs, jobs=n_jobs)
    wall = time.perf_counter() - t0
    rows = finish_rows(rows, "single")
    write_summary(out, rows, {"workers": n_jobs, "wall_s": wall})
    return {"workers": n_jobs, "wall_s": round(wall, 2), "jobs": len(rows), "parts": len(parts),
            "ok": sum(r["status"] == "ok" for r in rows),
            "failed": sum(r["status"] == "failed" for r in rows),
            "jobs_per_min": round(len(rows) / wall * 60, 2),
            "parts_per_min": round(len(parts) / wall * 60, 2),
            "cpu_s": round(sum(r["wall_s"] or 0 for r in rows), 2),
            "rows": [{k: r[k] for k in ("part", "config", "status", "time_s", "speedup", "error", "wall_s")}
                     for r in rows]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", default="1,2", help="worker counts to compare")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    if not SHARED.is_dir():
        print(f"skipped: {SHARED} not found")
        return 0
    results = []
    for n in (int(x) for x in args.jobs.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            r = run(n, Path(tmp))
        results.append(r)
        print(f"--jobs {n}: {r['jobs']} jobs ({r['ok']} ok, {r['failed']} failed) in {r['wall_s']:.1f} s "
              f"= {r['parts_per_min']:.2f} parts/min, {r['jobs_per_min']:.2f} jobs/min", flush=True)
    base = results[0]["wall_s"]
    for r in results:
        r["speedup"] = round(base / r["wall_s"], 3)
    print("speed-up: " + ", ".join(f"{r['workers']} workers {r['speedup']:.2f}x" for r in results))
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {"cpus": os.cpu_count(), "python": sys.version.split()[0], "configs": [c.stem for c in CONFIGS],
           "scale": SCALE, "runs": results}
    (args.out / "bench_batch.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = ["# bench_batch", "", f"{results[0]['parts']} meshes from ../shared/models x (single, square4), "
          f"{os.cpu_count()} CPUs.", "", "| workers | wall (s) | parts/min | jobs/min | ok | failed | speed-up |",
          "|---:|---:|---:|---:|---:|---:|---:|"]
    md += [f"| {r['workers']} | {r['wall_s']:.1f} | {r['parts_per_min']:.2f} | {r['jobs_per_min']:.2f} | "
           f"{r['ok']} | {r['failed']} | {r['speedup']:.2f} |" for r in results]
    md += ["", "| part | config | status | job s | error |", "|---|---|---|---:|---|"]
    md += [f"| {Path(x['part']).name} | {x['config']} | {x['status']} | {x['wall_s']} | {x['error'] or ''} |"
           for x in results[0]["rows"]]
    (args.out / "bench_batch.md").write_text("\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

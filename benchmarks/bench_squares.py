"""Issue 3's report: one-nozzle vs n-nozzle print time on the 25-200 mm squares (same time model).

Usage: python benchmarks/bench_squares.py [--sizes 25,50,100,150,200] [--strategies fast,thesis]
Writes benchmarks/results/squares.csv and prints a Markdown table. The presets are used as they
are, except for a platform of radius 160 mm and travel limits of +-250 mm so that the 200 mm
square fits. Time = trapezoidal estimate of the whole part read back from the written program.
"""

from __future__ import annotations

import argparse
import csv
import tempfile
import time
from pathlib import Path

from mnslice.config import load_config
from mnslice.pipeline import available_cores, slice_file

ROOT = Path(__file__).resolve().parents[1]
PRESETS = ("single", "linear2", "triangle3", "square4")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="25,50,100,150,200")
    ap.add_argument("--strategies", default="fast,thesis")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "squares.csv"))
    args = ap.parse_args()
    rows = []
    big = {"machine": {"platform_radius": 160.0, "x_limits": [-250.0, 250.0],
                       "y_limits": [-250.0, 250.0]}}
    with tempfile.TemporaryDirectory() as tmp:
        for size in [int(s) for s in args.sizes.split(",")]:
            for strategy in args.strategies.split(","):
                single = None
                for preset in PRESETS:
                    cfg = load_config(ROOT / "configs" / f"{preset}.toml",
                                      dict(big, print={"strategy": strategy}))
                    t0 = time.perf_counter()
                    res = slice_file(ROOT / "models" / f"square_{size}.stl", cfg,
                                     Path(tmp) / f"{preset}.gcode", jobs=available_cores())
                    wall = time.perf_counter() - t0
                    s = res.stats
                    if preset == "single":
                        single = s["time_s"]
                    rows.append({"size_mm": size, "strategy": strategy, "preset": preset,
                                 "nozzles": cfg.head.nozzles, "time_min": s["time_s"] / 60,
                                 "ratio_to_single": s["time_s"] / single,
                                 "concurrency": s["concurrency"], "rip": s["rip"],
                                 "slice_wall_s": wall})
                    print(rows[-1], flush=True)
    with open(args.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print("\n| size | strategy | preset | time (min) | vs single | concurrency |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['size_mm']} | {r['strategy']} | {r['preset']} | {r['time_min']:.1f} | "
              f"{r['ratio_to_single']:.2f} | {r['concurrency']:.2f} |")


if __name__ == "__main__":
    main()

"""Benchmark: read + simulate + trapezoidal estimate of a synthetic 5-million-line program.

    python benchmarks/bench_simulate.py [--lines 5000000] [--keep PATH]

A 4-nozzle contract program (offsets 0,0 20,0 40,0 60,0): per layer, runs of extruding G1
lines with 1..4 nozzles active, travel G0s with retract / prime lines, U rotations, some moves
that turn U while extruding, ;TYPE: changes. Target: <= 30 s on a 2-core machine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HEADER = """; mnslice:contract = 1
; mnslice:nozzles = 4
; mnslice:offsets = 0,0 20,0 40,0 60,0
; mnslice:nozzle_diameters = 0.4 0.4 0.4 0.4
; mnslice:filament_diameter = 1.75
; mnslice:line_width = 0.45
; mnslice:layer_height = 0.2
; mnslice:first_layer_height = 0.2
; mnslice:platform_radius = 100
; mnslice:travel_limits = -150,150 -150,150
; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0
; mnslice:source = synthetic.stl
M201 X1000 Y1000 Z200 U720 E3000
M203 X12000 Y12000 Z720 U10800 E3600
M204 P1000 T1000
M566 X480 Y480 Z24 U600 E300
G90
M83
G1 E-0.8:-0.8:-0.8:-0.8 F2100
"""
TYPES = ("External perimeter", "Perimeter", "Internal infill", "Solid infill")


def generate(path: Path, n_lines: int, seed: int = 1) -> int:
    rng = np.random.default_rng(seed)
    out = [HEADER]
    count = HEADER.count("\n")
    layer = 0
    u = 0.0
    e_mm = 0.45 * 0.2 / (np.pi * 0.875**2)
    per_layer = 50_000
    while count < n_lines:
        z = 0.2 * (layer + 1)
        out.append(f";LAYER_CHANGE\n;Z:{z:.3f}\n;HEIGHT:0.2\n;LAYER:{layer}\n")
        count += 4
        done = 0
        while done < per_layer and count < n_lines:
            # a run: travel, prime, ~200 extruding moves, retract, sometimes rotate
            t = TYPES[int(rng.integers(len(TYPES)))]
            active = rng.random(4) < 0.7
            active[0] = True
            k = 200
            xy = rng.uniform(-40, 40, size=(k + 1, 2))
            step = rng.uniform(0.3, 8.0, size=k)
            ang = np.cumsum(rng.normal(0, 0.6, size=k))
            xy[1:, 0] = xy[0, 0] + np.cumsum(step * np.cos(ang))
            xy[1:, 1] = xy[0, 1] + np.cumsum(step * np.sin(ang))
            xy = np.clip(xy, -60, 60)
            d = np.hypot(*np.diff(xy, axis=0).T)
            lines = [f";TYPE:{t}", f"G0 X{xy[0, 0]:.3f} Y{xy[0, 1]:.3f} Z{z:.3f} F7200",
                     "G1 E" + ":".join("0.8" if a else "0" for a in active) + " F2100"]
            for j in range(k):
                if d[j] < 0.01 and j:   # clipping repeated a point: E there would be a prime
                    continue
                ev = ":".join(f"{d[j] * e_mm:.5f}" if a else "0" for a in active)
                if j % 50 == 49:      # a curved piece: U turns while extruding
                    u += 3.0
                    lines.append(f"G1 X{xy[j + 1, 0]:.3f} Y{xy[j + 1, 1]:.3f} U{u:.3f} E{ev}")
                elif j == 0:
                    lines.append(f"G1 X{xy[1, 0]:.3f} Y{xy[1, 1]:.3f} E{ev} F{2400 + 600 * (layer % 3)}")
                else:
                    lines.append(f"G1 X{xy[j + 1, 0]:.3f} Y{xy[j + 1, 1]:.3f} E{ev}")
            lines.append("G1 E" + ":".join("-0.8" if a else "0" for a in active) + " F2100")
            if rng.random() < 0.3:
                u += float(rng.uniform(-90, 90))
                lines.append(f"G0 U{u:.3f} F10800")
            out.append("\n".join(lines) + "\n")
            count += len(lines) + 1
            done += len(lines) + 1
        layer += 1
    out.append("M104 S0\nM84\n")
    path.write_text("".join(out))
    return count + 2


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lines", type=int, default=5_000_000)
    ap.add_argument("--keep", type=Path, default=None)
    ap.add_argument("--jobs", type=int, default=0, help="processes for reading (0: one per core)")
    args = ap.parse_args(argv)
    from mnslice.gcode.reader import read_program
    from mnslice.analysis.stats import time_and_simulate
    from mnslice.pipeline import available_cores

    jobs = args.jobs or available_cores()

    with tempfile.TemporaryDirectory() as tmp:
        path = args.keep or Path(tmp) / "bench.gcode"
        if not path.exists():
            t0 = time.perf_counter()
            n = generate(path, args.lines)
            print(f"generated {n} lines ({path.stat().st_size / 1e6:.0f} MB) in "
                  f"{time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        prog = read_program(path, jobs=jobs)
        t1 = time.perf_counter()
        tm, sim = time_and_simulate(prog)   # estimate and simulation side by side
        t2 = t3 = time.perf_counter()
        print(f"lines {prog.line_count}, moves {len(prog.moves)}, deposits {len(sim.deposits.move)}")
        print(f"read ({jobs} processes) {t1 - t0:.2f} s, estimate + simulate {t2 - t1:.2f} s, "
              f"total {t3 - t0:.2f} s  (print time {tm.total / 3600:.1f} h, "
              f"concurrency {sim.concurrency:.2f}, balance ok {sim.retract_balance_ok})")
        return 0 if t3 - t0 <= 30 else 1


if __name__ == "__main__":
    sys.exit(main())

"""Table 6 the thesis' way: Slic3r 1.3's one-nozzle program of each square, converted with
``--strategy thesis`` (and ``fast``), first layer's Rip and times beside the thesis' minutes.

Run: ``python benchmarks/bench_convert_rip.py [--sizes 25,50,100] [--nozzles 2,3,4]``.
Slic3r slices ``models/square_<size>.stl`` with the ``rip/<preset>`` print settings
(``mnslice.convert.reference``); the program is cut after its first layer (the study is of
layer 1) and converted; Rip = infill / perimeter length of the converted first layer, times
are its naive (distance / feed, the thesis' simulator) and trapezoidal seconds, as
``mnslice bench rip`` reports them (``mnslice bench rip --source slic3r`` runs the same
study inside the Rip study's tables). Writes ``benchmarks/results/bench_convert_rip.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    from mnslice.analysis.timing import estimate_naive, time_by_layer
    from mnslice.config import load_config
    from mnslice.convert import convert_program
    from mnslice.convert.reference import slicer_binary, slicer_command
    from mnslice.gcode.reader import read_program
    from mnslice.analysis.simulate import infill_perimeter_length
    from mnslice.analysis.stats import time_and_simulate
    from mnslice.ripstudy import PRESETS, THESIS, slic3r_first_layer

    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="25,50,100")
    ap.add_argument("--nozzles", default="2,3,4")
    ap.add_argument("--strategies", default="thesis,fast")
    args = ap.parse_args()
    if slicer_binary("slic3r") is None:
        print("slic3r is not installed")
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in map(int, args.sizes.split(",")):
            for n in map(int, args.nozzles.split(",")):
                cfg = load_config(f"rip/{PRESETS[n]}")
                src = Path(tmp) / f"square_{size}_{n}.gcode"
                subprocess.run(slicer_command("slic3r", ROOT / "models" / f"square_{size}.stl", src, cfg),
                               check=True, capture_output=True)
                src.write_text(slic3r_first_layer(src.read_text()))
                for strategy in args.strategies.split(","):
                    res = convert_program(src, cfg, strategy=strategy, jobs=2)
                    prog = read_program("c.gcode", text=res.text)
                    tm, sim = time_and_simulate(prog, res.cfg.machine)
                    inf, per = infill_perimeter_length(prog, sim.deposits, 0)
                    row = {"size_mm": size, "nozzles": n, "strategy": strategy,
                           "rip": round(inf / per, 3) if per else None,
                           "rip_thesis": THESIS[size][0],
                           "time_naive_min": round(float(time_by_layer(prog, estimate_naive(prog))[0]) / 60, 3),
                           "time_min": round(float(time_by_layer(prog, tm)[0]) / 60, 3),
                           "thesis_min": THESIS[size][1].get(n),
                           "source_time_min": round(res.source.time_s / 60, 3)}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    out = ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_convert_rip.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

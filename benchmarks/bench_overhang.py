"""Overhangs (issue 14): air share, outside share, support concurrency and slicing time.

    .venv/bin/python benchmarks/bench_overhang.py [--shapes t,bridge] [--presets single,square4]
        [--supports none,buildplate] [--cap 60]

Per shape (built with manifold3d, ``tests/_overhang_shapes.py``), preset and support mode:
slicing wall time (one process), air share and outside share read back from the program
(``simulate --mesh``), the time-weighted concurrency of the support moves, the print time,
and the support warning. ``--cap`` adds the T with a cap that wide (the concurrency target).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _overhang_shapes import SHAPES, t_shape, write_stl  # noqa: E402

from mnslice.analysis.stats import time_and_simulate  # noqa: E402
from mnslice.analysis.check import deposition_check  # noqa: E402
from mnslice.config import load_config  # noqa: E402
from mnslice.gcode.reader import read_program  # noqa: E402
from mnslice.pipeline import slice_file  # noqa: E402

SUPPORT = ("Support material", "Support material interface")


def support_concurrency(prog, sim, tm) -> float:
    """Time-weighted mean count of depositing nozzles over the moves laying support."""
    ids = [prog.feature_names.index(f) for f in SUPPORT]
    on = np.isin(prog.moves.feature, ids) & sim.depositing.any(axis=1)
    t = np.where(on, tm.time, 0.0)
    return float((t * sim.depositing.sum(axis=1)).sum() / t.sum()) if t.sum() > 0 else float("nan")


def run(name, solid, preset, support, out_dir: Path) -> dict:
    stl = write_stl(solid, out_dir / f"{name}.stl")
    cfg = load_config(preset, {"print": {"support": support}})
    t0 = time.perf_counter()
    res = slice_file(stl, cfg, out_dir / f"{name}-{preset}-{support}.gcode", with_stats=False, jobs=1)
    wall = time.perf_counter() - t0
    prog = read_program(res.output)
    tm, sim = time_and_simulate(prog, cfg.machine)
    chk = deposition_check(sim, stl)
    return {"shape": name, "preset": preset, "support": support, "slice_s": wall,
            "air_share": chk["air_share"], "outside_share": chk["outside_share"],
            "support_concurrency": support_concurrency(prog, sim, tm), "print_s": tm.total,
            "warned": bool(res.warnings)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shapes", default=",".join(SHAPES))
    ap.add_argument("--presets", default="single,square4")
    ap.add_argument("--supports", default="none,buildplate")
    ap.add_argument("--cap", type=float, default=0.0)
    a = ap.parse_args()
    shapes = {n: SHAPES[n]() for n in a.shapes.split(",") if n}
    if a.cap:
        shapes[f"t{a.cap:g}"] = t_shape(a.cap)
    print(f"{'shape':9s} {'preset':8s} {'support':10s} {'slice s':>8s} {'air %':>7s} {'outside %':>9s} "
          f"{'supp conc':>9s} {'print s':>8s} warned")
    with tempfile.TemporaryDirectory() as tmp:
        for name, solid in shapes.items():
            for preset in a.presets.split(","):
                for support in a.supports.split(","):
                    r = run(name, solid, preset, support, Path(tmp))
                    print(f"{name:9s} {preset:8s} {support:10s} {r['slice_s']:8.2f} "
                          f"{100 * r['air_share']:7.2f} {100 * r['outside_share']:9.3f} "
                          f"{r['support_concurrency']:9.2f} {r['print_s']:8.0f} {r['warned']}", flush=True)


if __name__ == "__main__":
    main()

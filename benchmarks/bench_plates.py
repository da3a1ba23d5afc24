"""Plates (issue 11): copies at the nozzle offsets and a plate of different parts, each against
the same parts printed one after another with ``single`` at identical print settings
(``one_nozzle_config`` of the preset). Times are the trapezoidal estimate read back from the
written programs; every plate is checked against its meshes (``analysis.platecheck``).

Run: ``python benchmarks/bench_plates.py [--quick] [--out benchmarks/results/plates]``
(``--quick``: ballA and bolt copies only). Writes ``OUT/plates.json`` and ``OUT/plates.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "models"


def single_time(source, cfg, tmp: Path) -> tuple[float, dict]:
    """Seconds of one part alone with nozzle 1 (the normal pipeline), and its check."""
    from mnslice.analysis.check import deposition_check
    from mnslice.analysis.simulate import simulate
    from mnslice.analysis.timing import estimate
    from mnslice.config import one_nozzle_config
    from mnslice.gcode.reader import read_program
    from mnslice.gcode.writer import program_text
    from mnslice.pipeline import plan_and_write, program_info
    from mnslice.slicer.layers import slice_part

    one = one_nozzle_config(cfg)
    layers = slice_part(source.part, one.print)
    info = program_info(source.name, source.part, "mm", 1.0, 0.0)
    text = program_text(one, info, plan_and_write(layers, one, 2), layers[-1].z)
    prog = read_program(tmp / "single.gcode", text=text)
    chk = deposition_check(simulate(prog), source.part)
    return float(estimate(prog, one.machine).time.sum()), chk


def plate_figures(result, cfg, meshes, tmp: Path) -> dict:
    from mnslice.analysis.platecheck import plate_check
    from mnslice.analysis.simulate import simulate
    from mnslice.analysis.timing import estimate
    from mnslice.gcode.reader import read_program

    prog = read_program(tmp / "plate.gcode", text=result.text)
    sim = simulate(prog)
    chk = plate_check(sim, meshes)
    return {"time_s": float(estimate(prog, cfg.machine).time.sum()), "concurrency": sim.concurrency,
            "outside_share": chk["outside_share"], "overlap_max": chk["overlap_max"],
            "coverage_min_by_part": [p["coverage_min"] for p in chk["parts"]],
            "touching": chk["touching"], "min_distance_mm": chk["min_distance_mm"]}


def copies_case(name, mesh: Path, preset: str, k: int, target: float, tmp: Path) -> dict:
    from mnslice.config import load_config
    from mnslice.plates import copies_program, load_sources

    cfg = load_config(preset)
    src = load_sources(mesh, machine=cfg.machine)[0]
    t0 = time.perf_counter()
    res = copies_program(src, cfg, k)
    wall = time.perf_counter() - t0
    fig = plate_figures(res, cfg, [mesh], tmp)
    t1, chk1 = single_time(src, cfg, tmp)
    ratio = fig["time_s"] / (k * t1)
    return {"case": name, "preset": preset, "parts": k, "layout": res.report, **fig,
            "single_s": t1, "single_coverage_min": chk1["coverage_min"],
            "sequential_single_s": k * t1, "ratio": ratio, "target": target,
            "met": ratio <= target, "plan_wall_s": wall}


def pyramids_case(tmp: Path, target: float = 0.75) -> dict:
    """The five distinct pyramid objects of pyramids.3mf at scale 0.5 as one square4 plate."""
    from mnslice.config import load_config
    from mnslice.plates import distinct_objects, load_sources, plate_program

    cfg = load_config("square4")
    mesh = SHARED / "pyramids.3mf"
    five = distinct_objects(load_sources(mesh, scale=0.5, machine=cfg.machine), "Pyramid")
    t0 = time.perf_counter()
    res = plate_program(five, cfg, jobs=2)
    wall = time.perf_counter() - t0
    fig = plate_figures(res, cfg, [mesh], tmp)
    singles = [single_time(s, cfg, tmp) for s in five]
    seq = sum(t for t, _ in singles)
    return {"case": "pyramids x0.5, 5 objects", "preset": "square4", "parts": len(five),
            "layout": res.report, **fig, "single_coverage_min": [c["coverage_min"] for _, c in singles],
            "sequential_single_s": seq, "ratio": fig["time_s"] / seq, "target": target,
            "met": fig["time_s"] / seq <= target, "plan_wall_s": wall}


def batch_case(cases: dict, tmp: Path, target: float = 0.40) -> dict:
    """``batch --plates`` of 8 bolts, 4 balls, 2 cubes with square4 (:func:`run_plate_batch`:
    2 plates of 4 bolts, 1 of 4 balls, 1 of 2 cubes), against each part alone with single
    (the copy cases' single times)."""
    from mnslice.config import load_config
    from mnslice.plates import run_plate_batch

    specs = [f"{SHARED / 'bolt_25x8_socket.stl'}:8", f"{SHARED / 'ballA.off'}:4",
             f"{SHARED / '20mm-xyz-cube.stl'}:2"]
    rows = run_plate_batch(specs, load_config("square4"), tmp / "batch")
    total = sum(r["time_s"] for r in rows)
    alone = 8 * cases["bolt"]["single_s"] + 4 * cases["ballA"]["single_s"] + 2 * cases["cube"]["single_s"]
    return {"case": "batch --plates: 8 bolts, 4 balls, 2 cubes", "preset": "square4", "parts": 14,
            "plates": [f"{r['part']} x{r['copies']}: {r['time_s']:.1f} s" for r in rows],
            "time_s": total, "sequential_single_s": alone, "ratio": total / alone, "target": target,
            "met": total / alone <= target}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "plates")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    rows, by = [], {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        specs = [("ballA", SHARED / "ballA.off", "square4", 4, 0.26),
                 ("bolt", SHARED / "bolt_25x8_socket.stl", "square4", 4, 0.27),
                 ("bolt linear2", SHARED / "bolt_25x8_socket.stl", "linear2", 2, 0.52)]
        if not a.quick:
            specs.append(("cube", SHARED / "20mm-xyz-cube.stl", "square4", 2, 0.53))
        for name, mesh, preset, k, target in specs:
            row = copies_case(name, mesh, preset, k, target, tmp)
            by[name] = row
            rows.append(row)
            print(json.dumps(row), flush=True)
        if not a.quick:
            rows.append(batch_case(by, tmp))
            print(json.dumps(rows[-1]), flush=True)
            rows.append(pyramids_case(tmp))
            print(json.dumps(rows[-1]), flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "plates.json").write_text(json.dumps(rows, indent=1) + "\n")
    lines = ["| case | preset | parts | plate s | one after another with single s | ratio | target | met |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['preset']} | {r['parts']} | {r['time_s']:.1f} | "
                     f"{r['sequential_single_s']:.1f} | {r['ratio']:.3f} | {r['target']} | "
                     f"{'yes' if r['met'] else 'no'} |")
    (a.out / "plates.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

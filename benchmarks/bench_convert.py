"""`mnslice convert` against the source program and against mnslice's own program of the part.

Run: ``python benchmarks/bench_convert.py [--cases square_100:square4:prusaslicer,...] [--out DIR]``.
Per case: the slicer (prusa-slicer or slic3r, with the preset's print settings,
``mnslice.convert.reference``) makes the source program; ``convert`` re-plans it (wall time);
mnslice slices the mesh itself with the conversion's settings (the source's line width, layer
heights and infill density; wall time); all three are read back (trapezoidal time; the
converted one with the deposition check against the mesh, placed as ``slice`` places it).
Writes ``OUT/bench_convert.json`` and prints one line per case.

``--big``: the speed target instead (a PrusaSlicer program of about 200k lines converts in at
most twice the time mnslice takes to slice the part itself): prusa-slicer slices the torus
(inch) scaled by ``--big-scale`` with square4's print settings, then, one after the other on
the same machine, ``mnslice convert PROGRAM --config square4`` and ``mnslice TORUS --units inch
--scale S --config square4`` run as command lines (wall time, ``--repeat`` times each,
alternating; the medians). Writes ``OUT/bench_convert_big.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MODELS = {"square_100": (ROOT / "models" / "square_100.stl", 1.0, "mm"),
          "bolt": (ROOT.parent / "shared" / "models" / "bolt_25x8_socket.stl", 1.0, "mm"),
          "torus": (ROOT.parent / "shared" / "models" / "torus.STL", 25.4, "inch")}
DEFAULT = ("square_100:square4:prusaslicer,bolt:square4:prusaslicer,torus:linear2:prusaslicer,"
           "square_100:triangle3:slic3r")


def flow_within(program, tol: float = 0.01) -> dict:
    """Share of deposited length (nozzles 2.., and all) whose flow is within ``tol`` of the
    header's bead (the re-planned moves; kept ones keep the source's widths)."""
    from mnslice.analysis.simulate import simulate

    sim = simulate(program)
    dep, h = sim.deposits, program.header
    area = np.pi * (h.filament_diameter / 2) ** 2
    heights = np.array([L[2] for L in program.layers])
    ok = dep.length > 0.05
    ratio = dep.e[ok] / dep.length[ok] / (h.line_width * heights[dep.layer[ok]] / area)
    good = np.abs(ratio - 1) <= tol
    others = dep.nozzle[ok] > 0
    return {"within_1pct_share": float(dep.length[ok][good].sum() / dep.length[ok].sum()),
            "nozzles_2plus_flow_error_max": float(np.abs(ratio[others] - 1).max()) if others.any() else None}


def source_coverage(path: Path, src, part, centre, layers) -> dict:
    """``{layer: coverage}`` of the source program itself on ``layers``, read as ``simulate
    --mesh`` reads a foreign program (every depositing move but skirt and support a bead of the
    program's nominal extrusion width, flat ends) against ``part`` (part frame; the source's
    frame is it moved by ``centre``), from the converter's own reading of the program (its
    layers: Slic3r 1.3 has no layer markers the reader knows)."""
    import shapely

    from mnslice.features import Feature
    from mnslice.gcode.reader import read_program
    from mnslice.slicer.layers import section_polygons

    w = read_program(path).header.line_width
    skip = [int(Feature.SKIRT_BRIM), int(Feature.SUPPORT_MATERIAL),
            int(Feature.SUPPORT_MATERIAL_INTERFACE), int(Feature.WIPE_TOWER)]
    layers = sorted(layers)
    heights = [src.layers[k][1] - src.layers[k][2] / 2.0 for k in layers]
    out = {}
    for k, region in zip(layers, section_polygons(part, np.asarray(heights))):
        sel = (src.layer == k) & ~np.isin(src.feature, skip)
        if region.is_empty or not sel.any():
            continue
        segs = shapely.linestrings(np.stack([src.a[sel] - centre, src.b[sel] - centre], axis=1))
        beads = shapely.union_all(shapely.buffer(segs, w / 2.0, cap_style="flat"))
        out[k] = float(shapely.intersection(beads, region).area / region.area)
    return out


def run_case(name: str, preset: str, flavor: str, tmp: Path) -> dict:
    from mnslice.analysis.stats import summarize
    from mnslice.config import load_config
    from mnslice.convert import convert_program
    from mnslice.convert.reference import slicer_binary, slicer_command
    from mnslice.gcode.reader import read_program
    from mnslice.pipeline import slice_to_text
    from mnslice.slicer.mesh import load_part

    mesh, scale, units = MODELS[name]
    if slicer_binary(flavor) is None:
        return {"case": f"{name}:{preset}:{flavor}", "skipped": f"{flavor} not installed"}
    cfg = load_config(preset)
    src = tmp / f"{name}_{flavor}.gcode"
    subprocess.run(slicer_command(flavor, mesh, src, cfg, scale), check=True, capture_output=True)
    t0 = time.perf_counter()
    res = convert_program(src, cfg, jobs=2)
    t_convert = time.perf_counter() - t0
    t0 = time.perf_counter()
    own_text, _, _ = slice_to_text(mesh, res.cfg, units=units, jobs=2)
    t_own = time.perf_counter() - t0
    part = load_part(mesh, units=units)
    conv = read_program("converted.gcode", text=res.text)
    s_conv = summarize("converted.gcode", mesh=part, machine=res.cfg.machine, program=conv)
    s_own = summarize("own.gcode", machine=res.cfg.machine,
                      program=read_program("own.gcode", text=own_text))
    import trimesh

    centre = -res.transform[:2, 3]   # the source frame: the part frame moved back
    at_source = trimesh.Trimesh(part.vertices + [centre[0], centre[1], 0.0], part.faces, process=False)
    s_src = summarize(src, mesh=at_source)
    cov_conv = {r["layer"]: r["coverage"] for r in s_conv["check_per_layer"] if r["solid"]}
    cov_src = source_coverage(src, res.source, part, centre, cov_conv)
    drops = [cov_src[k] - cov_conv[k] for k in cov_src if k in cov_conv
             and cov_src[k] is not None and cov_conv[k] is not None]
    # the source as `simulate --mesh` reads it (its own layers: Slic3r 1.3's too)
    cov_sim = {r["layer"]: r["coverage"] for r in s_src["check_per_layer"]}
    sim_drops = {k: cov_sim[k] - c for k, c in cov_conv.items()
                 if cov_sim.get(k) is not None and c is not None}
    return {"case": f"{name}:{preset}:{flavor}", "source_lines": src.read_text().count("\n"),
            "time_source_s": s_src["time_s"], "time_converted_s": s_conv["time_s"],
            "time_own_s": s_own["time_s"],
            "ratio_to_own": s_conv["time_s"] / s_own["time_s"],
            "ratio_to_source": s_conv["time_s"] / s_src["time_s"],
            "outside_share": s_conv["outside_share"], "source_outside_share": s_src["outside_share"],
            "coverage_drop_max_points": 100 * max(drops) if drops else None,
            "simulate_source_layers": len(cov_sim),
            "simulate_coverage_drop_max_points": 100 * max(sim_drops.values()) if sim_drops else None,
            "coverage_per_solid_layer": {k: [cov_sim.get(k), c] for k, c in sorted(cov_conv.items())},
            "retract_balance_ok": s_conv["retract_balance_ok"], **flow_within(conv),
            "convert_wall_s": t_convert, "own_slice_wall_s": t_own,
            "convert_over_slice": t_convert / t_own}


def _wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def run_big(scale: float, repeat: int, tmp: Path) -> dict:
    """The 200k-line case: CLI wall times of ``convert`` and of mnslice's own slice."""
    from mnslice.config import load_config
    from mnslice.convert.reference import slicer_binary, slicer_command

    mesh = MODELS["torus"][0]
    if slicer_binary("prusaslicer") is None:
        return {"case": "torus big", "skipped": "prusa-slicer not installed"}
    src = tmp / "torus_big.gcode"
    subprocess.run(slicer_command("prusaslicer", mesh, src, load_config("square4"), 25.4 * scale),
                   check=True, capture_output=True)
    exe = str(Path(sys.executable).with_name("mnslice"))
    convert = [exe, "convert", str(src), "--config", "square4", "-o", str(tmp / "c.gcode")]
    own = [exe, str(mesh), "--units", "inch", "--scale", f"{scale:g}", "--config", "square4",
           "-o", str(tmp / "own.gcode")]
    t_convert, t_own = [], []
    for _ in range(repeat):
        t_convert.append(_wall(convert))
        t_own.append(_wall(own))
    tc, to = float(np.median(t_convert)), float(np.median(t_own))
    return {"case": f"torus x{scale:g} square4 prusaslicer", "source_lines": src.read_text().count("\n"),
            "convert_wall_s": t_convert, "own_slice_wall_s": t_own,
            "convert_over_slice": tc / to}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default=DEFAULT)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--big", action="store_true", help="the 200k-line speed case only")
    ap.add_argument("--big-scale", type=float, default=1.55, help="the torus' scale (--big)")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each command (--big)")
    args = ap.parse_args()
    if args.big:
        with tempfile.TemporaryDirectory() as tmp:
            row = run_big(args.big_scale, args.repeat, Path(tmp))
        print(json.dumps(row), flush=True)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_convert_big.json").write_text(json.dumps(row, indent=1) + "\n")
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases.split(","):
            row = run_case(*case.split(":"), Path(tmp))
            rows.append(row)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}),
                  flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_convert.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

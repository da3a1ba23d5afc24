"""Scale benchmark: peak memory and wall time of slicing a ~330k-face mesh.

    .venv/bin/python benchmarks/bench_memory.py [--subdivisions 7] [--diameter 150]
        [--config configs/single.toml] [--layer-height 0.3] [--limit-mib 1024] [--keep DIR]

An icosphere (subdivision 7: 327,680 faces) scaled to ``--diameter`` mm is written as binary STL
and sliced by the ``mnslice`` CLI (load, repair, slice, regions, plan, write, read back for the
summary) in a child process; its peak RSS is ``getrusage(RUSAGE_CHILDREN).ru_maxrss`` (the only
child). Prints one human line and one JSON line; exits 1 when the peak exceeds ``--limit-mib``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def make_sphere(path: Path, subdivisions: int, diameter: float) -> int:
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=diameter / 2.0)
    m.export(path)
    return len(m.faces)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subdivisions", type=int, default=7)
    ap.add_argument("--diameter", type=float, default=150.0)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "single.toml")
    ap.add_argument("--layer-height", type=float, default=0.3)
    ap.add_argument("--limit-mib", type=float, default=1024.0)
    ap.add_argument("--keep", type=Path, default=None, help="keep mesh and G-code in this folder")
    a = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="mnslice_bench_mem_") as tmp:
        d = a.keep or Path(tmp)
        d.mkdir(parents=True, exist_ok=True)
        mesh = d / f"icosphere{a.subdivisions}_{a.diameter:g}mm.stl"
        t0 = time.perf_counter()
        faces = make_sphere(mesh, a.subdivisions, a.diameter)
        t_mesh = time.perf_counter() - t0
        out = d / "icosphere.gcode"
        exe = Path(sys.executable).parent / "mnslice"
        cmd = ([str(exe)] if exe.exists() else
               [sys.executable, "-c", "import sys; from mnslice.cli import main; sys.exit(main())"])
        cmd += [str(mesh), "-c", str(a.config), "--layer-height", str(a.layer_height), "-q",
                "-o", str(out)]
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # Linux: KiB
        if r.returncode != 0:
            print(r.stderr, file=sys.stderr)
            return 2
        size = out.stat().st_size
        res = {"faces": faces, "diameter_mm": a.diameter, "layer_height": a.layer_height,
               "config": a.config.name, "peak_rss_mib": round(peak_kib / 1024.0, 1),
               "peak_rss_before_mib": round(before / 1024.0, 1),
               "wall_s": round(wall, 2), "mesh_gen_s": round(t_mesh, 2),
               "gcode_mib": round(size / 2 ** 20, 2), "limit_mib": a.limit_mib}
        ok = res["peak_rss_mib"] <= a.limit_mib
        print(f"{faces} faces, {a.diameter:g} mm sphere, {a.config.name}, layer {a.layer_height} mm: "
              f"peak RSS {res['peak_rss_mib']:.0f} MiB (limit {a.limit_mib:.0f}), "
              f"wall {wall:.1f} s, G-code {res['gcode_mib']:.1f} MiB -> {'OK' if ok else 'OVER'}")
        print(json.dumps(res))
        return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

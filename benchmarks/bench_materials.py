"""Several materials (issue 15): two part sets, each material on its own nozzle group, timed
and checked by read-back (``mnslice simulate --mesh``: outside share per nozzle against its own
volumes, coverage, flow).

- ``inlay``: a 60 mm disc with an inlaid 30 mm star (3 mm), disc @1, star @3;
- ``side``: two 40 mm squares 20 mm apart in x (3 mm), left @1, right @3;
each with square4 and ``[head] materials = [PLA, PLA, TPU, TPU]``, against the same head with
each material on one nozzle (``[PLA, X1, TPU, X2]``), and with ``[print] joint_materials``
off (the groups one after another in each layer).

Run: ``python benchmarks/bench_materials.py [--copies N] [--only inlay|side]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MNSLICE = Path(sys.executable).parent / "mnslice"
CASES = {"groups": ["PLA", "PLA", "TPU", "TPU"], "one_each": ["PLA", "X1", "TPU", "X2"]}


def _export(man, path: Path) -> Path:
    import trimesh

    mesh = man.to_mesh()
    trimesh.Trimesh(mesh.vert_properties[:, :3], mesh.tri_verts).export(path)
    return path


def inlay(tmp: Path, height: float = 3.0) -> list[Path]:
    import manifold3d as m3

    a = np.pi / 2 + np.arange(10) * np.pi / 5
    r = np.where(np.arange(10) % 2 == 0, 15.0, 6.0)
    star = m3.Manifold.extrude(m3.CrossSection([np.column_stack([r * np.cos(a), r * np.sin(a)])]), height)
    disc = m3.Manifold.cylinder(height, 30.0, 30.0, 128) - star
    return [_export(disc, tmp / "disc.stl"), _export(star, tmp / "star.stl")]


def side(tmp: Path, height: float = 3.0) -> list[Path]:
    import manifold3d as m3

    box = m3.Manifold.cube((40.0, 40.0, height), center=False)
    return [_export(box.translate((-50.0, -20.0, 0.0)), tmp / "left.stl"),
            _export(box.translate((10.0, -20.0, 0.0)), tmp / "right.stl")]


def run(paths: list[Path], materials: list[str], joint: bool, tmp: Path, copies: int) -> dict:
    cfg = tmp / "m.toml"
    base = (ROOT / "configs" / "square4.toml").read_text()
    base = base.replace("[head]\n", f"[head]\nmaterials = {json.dumps(materials)}\n")
    base = base.replace("[print]\n", f"[print]\njoint_materials = {'true' if joint else 'false'}\n")
    cfg.write_text(base)
    out = tmp / "m.gcode"
    cmd = [str(MNSLICE), "plate", f"{paths[0]}@1", f"{paths[1]}@3", "--config", str(cfg), "-o",
           str(out), "-q"] + (["--copies", str(copies)] if copies > 1 else [])
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(r.stderr)
    meshes = [a for p in paths for a in ("--mesh", str(p))]
    r = subprocess.run([str(MNSLICE), "simulate", str(out), *meshes, "--json"], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(r.stderr)
    got = json.loads(r.stdout)
    keys = ("time_s", "outside_share", "outside_by_nozzle", "coverage_min", "flow_error_max",
            "violations")
    return {k: got.get(k) for k in keys if k in got} | {"_all": got}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=["inlay", "side"], default=None)
    ap.add_argument("--copies", type=int, default=1)
    ap.add_argument("--keys", action="store_true", help="print every key of simulate --json")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for name, make in (("inlay", inlay), ("side", side)):
            if args.only and name != args.only:
                continue
            paths = make(tmp)
            rows = {"sequential": run(paths, CASES["groups"], False, tmp, args.copies),
                    "joint": run(paths, CASES["groups"], True, tmp, args.copies),
                    "one_each": run(paths, CASES["one_each"], False, tmp, args.copies)}
            for key, row in rows.items():
                allk = row.pop("_all")
                if args.keys:
                    print(sorted(allk))
                print(f"{name:6s} {key:10s} " + json.dumps(row))
            t = {k: v["time_s"] for k, v in rows.items()}
            print(f"{name:6s} joint/sequential {t['joint'] / t['sequential']:.3f}  "
                  f"joint/one_each {t['joint'] / t['one_each']:.3f}  "
                  f"sequential/one_each {t['sequential'] / t['one_each']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Thin walls, gap fill and walls of varying thickness (issue 14): coverage and overlap per
shape and preset, read back from the written programs.

    .venv/bin/python benchmarks/bench_walls.py [--bolt] [--only NAME]

Shapes (made with manifold3d): 1.2 mm and 0.7 mm strips (20 mm long, 2 mm high), a 6 mm tube
with a 3.2 mm hole 0.8 mm off centre and a 24 mm tube with a 20 mm hole 1.2 mm off (2 mm high).
Prints per shape and preset the lowest coverage and the highest overlap over the solid layers,
the outside share and the one-nozzle time ratio.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import manifold3d as m3d
import numpy as np
import trimesh

from mnslice.analysis.check import deposition_check
from mnslice.analysis.simulate import simulate
from mnslice.analysis.timing import estimate
from mnslice.config import load_config
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


def strip(width: float, length: float = 20.0, height: float = 2.0) -> m3d.Manifold:
    return m3d.Manifold.cube([length, width, height], center=False)


def tube(outer: float, hole: float, off: float, height: float = 2.0) -> m3d.Manifold:
    body = m3d.Manifold.cylinder(height, outer / 2.0, outer / 2.0, 128)
    cut = m3d.Manifold.cylinder(height + 2.0, hole / 2.0, hole / 2.0, 128).translate([off, 0.0, -1.0])
    return body - cut


SHAPES = {
    "strip_1.2": lambda: strip(1.2),
    "strip_0.7": lambda: strip(0.7),
    "tube_6": lambda: tube(6.0, 3.2, 0.8),
    "tube_24": lambda: tube(24.0, 20.0, 1.2),
}


def write_stl(solid: m3d.Manifold, path: Path) -> Path:
    mesh = solid.to_mesh()
    trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)).export(path)
    return path


def measure(stl: Path, preset: str, overrides: dict | None = None) -> dict:
    cfg = load_config(CONFIGS / f"{preset}.toml", overrides or {})
    text, _, _ = slice_to_text(stl, cfg)
    program = read_program(stl.name + ".gcode", text=text)
    sim = simulate(program)
    chk = deposition_check(sim, stl)
    chk["time"] = float(estimate(program, cfg.machine).time.sum())
    return chk


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        items = [(name, write_stl(make(), Path(tmp) / f"{name}.stl")) for name, make in SHAPES.items()]
        if "--bolt" in sys.argv:
            items.append(("bolt", ROOT.parent / "shared" / "models" / "bolt_25x8_socket.stl"))
        if "--only" in sys.argv:
            only = sys.argv[sys.argv.index("--only") + 1]
            items = [it for it in items if it[0] == only]
        print(f"{'shape':10} {'preset':8} {'cov_min':>8} {'ovl_max':>8} {'outside':>8} {'solid':>5}")
        for name, stl in items:
            for preset in ("single", "square4"):
                c = measure(stl, preset)
                print(f"{name:10} {preset:8} {c['coverage_min']:8.4f} {c['overlap_max']:8.4f} "
                      f"{c['outside_share']:8.5f} {c['solid_layers']:5d}", flush=True)


if __name__ == "__main__":
    main()

"""Benchmark: render one 200 mm solid layer (4 nozzles x 450 lines x 20 pieces) to PNG.

    /work/main/.venv/bin/python benchmarks/bench_view.py [--html]

Synthetic data built directly as ``Moves``/``Deposits`` (no reader/simulator needed).
Target: ``render_layer`` <= 2 s.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mnslice.frames import head_offsets, nozzle_part_positions
from mnslice.features import Feature
from mnslice.gcode.model import Deposits, Moves, ProgramHeader


def synthetic(nozzles: int = 4, lines: int = 450, size: float = 200.0, pieces: int = 20,
              layers: int = 1, z0: float = 0.2, h: float = 0.2):
    """A raster: nozzle k covers its own band; the head moves along X at U = 0 (serpentine)."""
    offs = head_offsets("linear", nozzles, pitch=size / nozzles)  # bands side by side along X
    w = size / lines
    header = ProgramHeader(
        nozzles=nozzles, offsets=offs, nozzle_diameters=np.full(nozzles, 0.4), filament_diameter=1.75,
        line_width=0.45, layer_height=h, first_layer_height=z0, platform_radius=150.0,
        travel_limits=((-300.0, 300.0), (-300.0, 300.0)), transform=np.hstack([np.eye(3), np.zeros((3, 1))]),
        source="synthetic", contract=1)
    band = size / nozzles
    starts, ends, layer_of = [], [], []
    for L in range(layers):
        z = z0 + L * h
        for i in range(lines):
            y = -size / 2 + (i + 0.5) * w
            x0, x1 = (-size / 2, -size / 2 + band) if i % 2 == 0 else (-size / 2 + band, -size / 2)
            starts.append([x0, y, z, 0.0]); ends.append([x1, y, z, 0.0]); layer_of.append(L)
            if i + 1 < lines:  # travel to the next line
                starts.append([x1, y, z, 0.0]); ends.append([x1, y + w, z, 0.0]); layer_of.append(L)
    s, e = np.array(starts), np.array(ends)
    m = len(s)
    dep = np.abs(s[:, 1] - e[:, 1]) < 1e-12
    ee = np.where(dep[:, None], 0.03, 0.0) * np.ones((1, nozzles))
    moves = Moves(start=s, end=e, e=ee, feed=np.full(m, 3000.0), dwell=np.zeros(m),
                  layer=np.array(layer_of), feature=np.where(dep, int(Feature.SOLID_INFILL), -1),
                  line=np.arange(1, m + 1), rapid=~dep)
    rows = np.flatnonzero(dep)
    t = np.linspace(0, 1, pieces + 1)
    p = s[rows, None, :2] + t[None, :, None] * (e[rows, None, :2] - s[rows, None, :2])  # (r, pieces+1, 2)
    q = nozzle_part_positions(p.reshape(-1, 2), 0.0, offs).reshape(len(rows), pieces + 1, nozzles, 2)
    a = q[:, :-1].transpose(0, 2, 1, 3).reshape(-1, 2)
    b = q[:, 1:].transpose(0, 2, 1, 3).reshape(-1, 2)
    d = len(a)
    mv = np.repeat(rows, nozzles * pieces)
    noz = np.tile(np.repeat(np.arange(nozzles), pieces), len(rows))
    deposits = Deposits(a=a, b=b, z=s[mv, 2], nozzle=noz, move=mv, layer=moves.layer[mv],
                        feature=moves.feature[mv], e=np.full(d, 0.03 / pieces))
    return header, moves, deposits


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--html", action="store_true", help="also time write_html on 10 such layers")
    args = ap.parse_args(argv)
    from mnslice.view.png import render_layer

    header, moves, deposits = synthetic()
    print(f"segments: {len(deposits.a)} deposits, {len(moves)} moves")
    with tempfile.TemporaryDirectory() as tmp:
        times = []
        for i in range(3):
            t0 = time.perf_counter()
            render_layer(header, moves, deposits, 0, Path(tmp) / f"l{i}.png")
            times.append(time.perf_counter() - t0)
        print(f"render_layer: first {times[0]:.3f} s, best {min(times):.3f} s "
              f"(target <= 2 s) -> {'OK' if max(times) <= 2.0 else 'SLOW'}")
        if args.html:
            from mnslice.view.html import write_html
            h, m, d = synthetic(layers=10)
            t0 = time.perf_counter()
            out = write_html(h, m, d, Path(tmp) / "v.html")
            print(f"write_html 10 layers ({len(d.a)} deposits): {time.perf_counter() - t0:.3f} s, "
                  f"{out.stat().st_size / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())

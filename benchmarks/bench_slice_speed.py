"""Slicing time of ``square4`` against ``single`` (issue 10: square4 within 2x single on the
counter x0.6, CLI wall, the same run), and square4's slicing time on the study's slow parts.

Run: ``python benchmarks/bench_slice_speed.py [--jobs 0 1] [--repeat N] [--parts counter box ...]
[--mnslice PATH]``. For each ``--jobs`` value (0: the CLI's default, one process per core) the
counter x0.6 is sliced with ``single`` and ``square4`` alternately (best of ``--repeat``), wall and
CPU seconds (user + sys of the CLI and its children) and their ratios; then every other part of
``--parts`` with ``square4`` alone. ``--mnslice`` times another checkout's CLI (its own
``configs/``), e.g. the branch point, for before / after figures on one machine. Meshes come
from ``../shared/models``; a missing one is skipped with a note.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_slice import SHARED, cli_run  # noqa: E402  (the one CLI timer)

ROOT = Path(__file__).resolve().parents[1]
#: name -> (mesh under ../shared/models, CLI flags) as benchmarks/parts.toml has them
PARTS = {
    "counter": ("counter.unitsmm.STL", ["--scale", "0.6"]),
    "box": ("box.STL", ["--units", "inch", "--scale", "0.8"]),
    "pyramids": ("pyramids.3mf", ["--scale", "0.5"]),
    "xyz_cube": ("20mm-xyz-cube.stl", []),
}
TARGET = 2.0   # issue 10: square4 / single slicing wall on the counter
TIMEOUT = 3600.0   # s: one slice (the box takes minutes on a loaded machine)


def _command(mnslice: Path, part: str, preset: str, jobs: int, out: Path) -> list[str]:
    name, flags = PARTS[part]
    configs = mnslice.resolve().parents[2] / "configs"   # CHECKOUT/.venv/bin/mnslice
    config = configs / f"{preset}.toml"
    return [str(mnslice), str(SHARED / name), *flags, "--config",
            str(config if config.is_file() else ROOT / "configs" / f"{preset}.toml"),
            "-o", str(out), "-j", str(jobs), "-q"]


def _cell(wall: float | None, cpu: float | None, why: str) -> str:
    return f"wall {wall:7.2f} s   cpu {cpu:7.2f} s" if wall is not None else f"failed: {why}"


def compare(mnslice: Path, jobs: int, repeat: int, tmp: Path) -> float | None:
    """Print single and square4 on the counter with ``-j jobs``; the wall ratio."""
    rows = {p: cli_run(_command(mnslice, "counter", p, jobs, tmp / f"{p}.gcode"), repeat, TIMEOUT)
            for p in ("single", "square4")}
    label = "default (one per core)" if jobs == 0 else str(jobs)
    print(f"counter x0.6, -j {jobs} ({label}), best of {repeat}:")
    for preset, row in rows.items():
        print(f"  {preset:8s} {_cell(*row)}")
    (ws, cs, _), (wq, cq, _) = rows["single"], rows["square4"]
    if not (ws and wq):
        return None
    verdict = "ok" if wq / ws <= TARGET else "over"
    print(f"  square4 / single: wall {wq / ws:.2f}x, cpu {cq / cs:.2f}x "
          f"(issue 10: <= {TARGET:g}x: {verdict})")
    return wq / ws


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, nargs="+", default=[0, 1],
                    help="CLI --jobs values to compare at (0: one process per core)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--parts", nargs="+", choices=sorted(PARTS), default=["counter"],
                    help="parts to time; the counter is compared with single, the rest square4 alone")
    ap.add_argument("--mnslice", type=Path,
                    default=Path(shutil.which("mnslice") or Path(sys.executable).with_name("mnslice")),
                    help="the CLI to time (CHECKOUT/.venv/bin/mnslice)")
    args = ap.parse_args()
    missing = [p for p in args.parts if not (SHARED / PARTS[p][0]).is_file()]
    for p in missing:
        print(f"{p}: skip ({SHARED / PARTS[p][0]} missing)")
    if not args.mnslice.exists():
        print(f"skip: no mnslice CLI at {args.mnslice}")
        return 0
    tmp = Path(tempfile.mkdtemp(prefix="bench_slice_speed_"))
    try:
        print(f"CLI {args.mnslice}")
        if "counter" in args.parts and "counter" not in missing:
            for jobs in args.jobs:
                compare(args.mnslice, jobs, args.repeat, tmp)
        for part in args.parts:
            if part == "counter" or part in missing:
                continue
            for jobs in args.jobs:
                row = cli_run(_command(args.mnslice, part, "square4", jobs, tmp / f"{part}.gcode"),
                              args.repeat, TIMEOUT)
                print(f"{part:9s} square4 -j {jobs}: {_cell(*row)}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

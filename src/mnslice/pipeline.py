"""The whole job, STL -> G-code file, as one function the CLI, batch and benchmarks share."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .config import Config


@dataclass
class SliceResult:
    output: Path
    layers: int
    nozzles: int
    warnings: list[str] = field(default_factory=list)
    stats: dict = field(default_factory=dict)   # from reading the written program back


def slice_to_text(mesh_path: str | Path, cfg: Config, *, units: str = "mm", scale: float = 1.0,
                  rotate_deg: float = 0.0, progress: Callable[[str, int, int], None] | None = None):
    """Load, slice, plan and write; returns ``(gcode_text, layers, warnings)``."""
    from mnslice.gcode.writer import ProgramInfo, write_program
    from mnslice.planner.plan import plan_layers
    from mnslice.slicer.layers import slice_part
    from mnslice.slicer.mesh import load_part
    from mnslice.slicer.regions import make_regions

    part = load_part(mesh_path, units=units, scale=scale, rotate_deg=rotate_deg, machine=cfg.machine)
    layers = slice_part(part, cfg.print)
    if progress:
        progress("sliced", len(layers), len(layers))
    regions = make_regions(layers, cfg.print)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress:
            progress("planning", done[0], len(regions))

    plans = plan_layers(regions, cfg, progress=tick)
    info = ProgramInfo(source=Path(mesh_path).name, transform=part.transform,
                       extra={"units": units, "scale": f"{scale:g}", "rotate": f"{rotate_deg:g}"})
    text = write_program(plans, cfg, cfg.head.offset_array(), info)
    return text, len(layers), list(getattr(part, "warnings", ()))


def slice_file(mesh_path: str | Path, cfg: Config, out_path: str | Path, *, units: str = "mm",
               scale: float = 1.0, rotate_deg: float = 0.0, with_stats: bool = True,
               progress: Callable[[str, int, int], None] | None = None) -> SliceResult:
    """Slice ``mesh_path`` into ``out_path`` (written atomically: nothing is left on failure)."""
    from mnslice.gcode.writer import write_atomically

    text, n_layers, warnings = slice_to_text(mesh_path, cfg, units=units, scale=scale,
                                             rotate_deg=rotate_deg, progress=progress)
    out = write_atomically(out_path, text)
    stats: dict = {}
    if with_stats:
        from mnslice.gcode.stats import summarize

        stats = summarize(out, machine=cfg.machine)
    return SliceResult(out, n_layers, cfg.head.nozzles, warnings, stats)

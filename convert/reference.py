"""Command lines that make another slicer's one-nozzle program of a mesh with a config's print
settings (layer heights, line width, perimeters, skins, infill density, one skirt loop):
the source programs of the tests and ``benchmarks/bench_convert.py``."""

from __future__ import annotations

import shutil
from pathlib import Path

from mnslice.config import Config

SLICERS = {"prusaslicer": "prusa-slicer", "slic3r": "slic3r"}


def slicer_binary(flavor: str) -> str | None:
    """The installed binary of ``flavor`` (None when it is not installed)."""
    return shutil.which(SLICERS[flavor])


def slicer_command(flavor: str, mesh: str | Path, out: str | Path, cfg: Config,
                   scale: float = 1.0, extra: tuple[str, ...] = ()) -> list[str]:
    """The command that slices ``mesh`` into ``out`` with ``cfg``'s print settings."""
    p = cfg.print
    args = [slicer_binary(flavor) or SLICERS[flavor], "--export-gcode" if flavor == "prusaslicer" else "",
            str(mesh), "-o", str(out),
            "--layer-height", f"{p.layer_height:g}", "--first-layer-height", f"{p.first_layer_height:g}",
            "--extrusion-width", f"{p.line_width:g}", "--first-layer-extrusion-width", f"{p.line_width:g}",
            "--perimeters", str(p.perimeters), "--top-solid-layers", str(p.top_solid_layers),
            "--bottom-solid-layers", str(p.bottom_solid_layers),
            "--fill-density", f"{100 * p.infill_density:g}%", "--skirts", "1",
            "--solid-infill-below-area", "0",   # small areas sparse too, as mnslice lays them
            "--nozzle-diameter", f"{cfg.head.nozzle_diameter:g}",
            "--filament-diameter", f"{cfg.head.filament_diameter:g}"]
    if scale != 1.0:
        args += ["--scale", f"{scale:g}"]
    if flavor == "slic3r":
        args += ["--gcode-comments"]
    return [a for a in args if a] + list(extra)

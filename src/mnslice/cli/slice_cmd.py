"""`mnslice slice PART --config C.toml` (also `mnslice PART ...`)."""

from __future__ import annotations

import math
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from ..config import load_config
from ..errors import ConfigError
from ..files import check_outputs
from .app import app


class Units(str, Enum):
    mm = "mm"
    inch = "inch"


def parse_density(text: str | None) -> float | None:
    """``20%`` or ``0.2`` -> 0.2; a plain number is a fraction ``0..1``, anything above is refused."""
    if text is None:
        return None
    s = text.strip()
    percent = s.endswith("%")
    try:
        v = float(s.removesuffix("%"))
    except ValueError:
        raise ConfigError(f"--infill-density: not a number: {text!r} (write e.g. 20% or 0.2)") from None
    if percent and 0.0 <= v <= 100.0:
        return v / 100.0
    if not percent and 0.0 <= v <= 1.0:
        return v
    if not percent and 1.0 < v <= 100.0:
        raise ConfigError(f"--infill-density: {text} is not a fraction 0..1: write {v:g}% or {v / 100:g}")
    raise ConfigError(f"--infill-density: {text} is outside 0..1 (or 0%..100%)")


def check_transform(scale: float, rotate: float) -> None:
    """``--scale`` in (0, 1000], ``--rotate`` in [-360, 360] degrees; nan and inf refused."""
    if not 0.0 < scale <= 1000.0:    # false for nan as well
        raise ConfigError(f"--scale: {scale:g} is outside (0, 1000]")
    if not -360.0 <= rotate <= 360.0:
        raise ConfigError(f"--rotate: {rotate:g} is outside [-360, 360] degrees")


ORIENT_MODES = ("keep", "auto", "flat")
ORIENT_HELP = ("keep | auto | flat: keep the file's orientation, lay the part on its largest "
               "resting face, or time the file's own and the best few resting faces and keep "
               "the fastest (config: print.orient)")


def check_orient(text: str | None) -> str | None:
    """``--orient``: one of :data:`ORIENT_MODES` (None: the config's)."""
    if text is not None and text not in ORIENT_MODES:
        raise ConfigError(f"--orient: {text!r} is not one of {', '.join(ORIENT_MODES)}")
    return text


def _figure(value: float | None, factor: float = 1.0, spec: str = ".2f") -> str:
    """A summary number, or ``-`` when there is none (never ``nan``)."""
    if value is None or not math.isfinite(value):
        return "-"
    return format(value * factor, spec)


@app.command("slice")
def slice_command(
    part: Path = typer.Argument(..., help="mesh file: STL (ASCII/binary), OBJ or 3MF"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML config or preset name (mnslice presets)"),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="G-code file (default: PART.gcode)"),
    scale: float = typer.Option(1.0, "--scale", help="uniform scale factor"),
    rotate: float = typer.Option(0.0, "--rotate", help="rotation about Z, degrees"),
    units: Units = typer.Option(Units.mm, "--units", help="units of the mesh file"),
    layer_height: Optional[float] = typer.Option(None, "--layer-height"),
    infill_density: Optional[str] = typer.Option(None, "--infill-density", help="e.g. 20% or 0.2"),
    infill_pattern: Optional[str] = typer.Option(None, "--infill-pattern", help="rectilinear | concentric | honeycomb | gyroid (sparse infill; solid stays rectilinear)"),
    perimeters: Optional[int] = typer.Option(None, "--perimeters"),
    strategy: Optional[str] = typer.Option(None, "--strategy", help="thesis | fast"),
    brim_width: Optional[float] = typer.Option(None, "--brim-width", help="mm of brim around the first layer"),
    support: Optional[str] = typer.Option(None, "--support", help="none | buildplate | everywhere"),
    orient: Optional[str] = typer.Option(None, "--orient", help=ORIENT_HELP),
    preview: bool = typer.Option(False, "--preview", help="also write PART.png of one layer"),
    preview_layer: Optional[int] = typer.Option(None, "--preview-layer"),
    jobs: int = typer.Option(0, "--jobs", "-j", help="processes for planning and writing (0: one per core)"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
    copies: Optional[str] = typer.Option(None, "--copies", help="N or auto: copies at the nozzle offsets (mnslice plate)"),
) -> None:
    """Slice one part into 4-axis multi-nozzle G-code."""
    from ..pipeline import slice_file

    from ..pipeline import available_cores

    check_transform(scale, rotate)
    check_orient(orient)
    if jobs < 0:
        raise ConfigError(f"--jobs: {jobs} is negative (0: one process per core)")
    if preview_layer is not None and preview_layer < 0:
        raise ConfigError(f"--preview-layer: must be >= 0, got {preview_layer}")
    jobs = jobs or available_cores()
    overrides = {"print": {"layer_height": layer_height, "infill_density": parse_density(infill_density),
                           "infill_pattern": infill_pattern, "perimeters": perimeters,
                           "strategy": strategy, "brim_width": brim_width,
                           "support": support, "orient": orient}}
    cfg = load_config(config, overrides)
    out = output if output is not None else part.with_suffix(".gcode")
    png = out.with_suffix(".png") if preview else None
    check_outputs([("G-code output", out), ("preview", png)], [("mesh", part), ("config", config)])
    if copies is not None:  # copies at the nozzle offsets: mnslice.plates
        from .plate_cmd import parse_copies, report, run_plate

        if preview or rotate:
            raise ConfigError("--copies: takes no --preview or --rotate")
        if cfg.print.orient != "keep":
            raise ConfigError("--copies: takes no --orient auto|flat (copies keep the file's orientation)")
        result, stats = run_plate([part], cfg, out, parse_copies(copies), keep_placement=False,
                                  units=units.value, scale=scale, jobs=jobs)
        report(result, stats, out, quiet)
        return
    orient_lines: list[str] = []
    if quiet or not sys.stderr.isatty():
        result = slice_file(part, cfg, out, units=units.value, scale=scale, rotate_deg=rotate, jobs=jobs,
                            preview=png, preview_layer=preview_layer, report=orient_lines.append)
    else:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn

        err = Console(stderr=True)
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      console=err, transient=True) as bar:
            task = bar.add_task("slicing", total=None)

            def progress(stage: str, done: int, total: int) -> None:
                bar.update(task, description=stage, completed=done, total=total)

            result = slice_file(part, cfg, out, units=units.value, scale=scale, rotate_deg=rotate,
                                progress=progress, jobs=jobs, preview=png, preview_layer=preview_layer,
                                report=orient_lines.append)
    for w in result.warnings:
        typer.echo(f"warning: {w}", err=True)
    if not quiet:
        for line in orient_lines:
            typer.echo(line)
        s = result.stats
        fil = ", ".join(f"{v:.1f}" for v in s.get("filament_mm", []))
        typer.echo(f"layers: {result.layers}   nozzles: {result.nozzles}   "
                   f"filament per nozzle (mm): {fil}")
        typer.echo(f"infill density: {100 * cfg.print.infill_density:g} %")
        typer.echo(f"estimated time: {_figure(s.get('time_s'), 1 / 60, '.1f')} min   "
                   f"Rip: {_figure(s.get('rip'))}   concurrency: {_figure(s.get('concurrency'))}")
        typer.echo(f"output: {result.output}")
        if result.preview is not None:
            typer.echo(f"preview: {result.preview}")

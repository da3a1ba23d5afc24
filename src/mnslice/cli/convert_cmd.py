"""`mnslice convert PROGRAM.gcode --config C.toml [-o OUT.gcode] [--mesh PART.stl]`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from ..config import load_config
from ..errors import ConfigError
from ..files import check_outputs
from .app import app


@app.command("convert")
def convert_command(
    program: Path = typer.Argument(..., help="one-nozzle program of PrusaSlicer/SuperSlicer, Slic3r 1.3 (--gcode-comments) or Cura"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML config or preset name (mnslice presets)"),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="G-code file (default: PROGRAM.mn.gcode)"),
    mesh: Optional[Path] = typer.Option(None, "--mesh", help="the part's mesh: run the deposition check on the result"),
    flavor: Optional[str] = typer.Option(None, "--flavor", help="prusaslicer | slic3r | cura (default: detected)"),
    strategy: Optional[str] = typer.Option(None, "--strategy", help="fast (default) | thesis"),
    units: str = typer.Option("mm", "--units", help="units of --mesh (mm | inch)"),
    scale: float = typer.Option(1.0, "--scale", help="scale of --mesh"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object"),
    jobs: int = typer.Option(0, "--jobs", "-j", help="processes for planning (0: one per core)"),
) -> None:
    """Re-plan another slicer's one-nozzle program for the multi-nozzle head."""
    from ..convert import convert_program
    from ..files import all_or_nothing
    from ..gcode.writer import write_atomically
    from ..pipeline import available_cores

    if jobs < 0:
        raise ConfigError(f"--jobs: {jobs} is negative (0: one process per core)")
    if strategy not in (None, "fast", "thesis"):
        raise ConfigError(f"--strategy must be fast or thesis, not {strategy!r}")
    cfg = load_config(config)
    out = output if output is not None else program.with_name(program.stem + ".mn.gcode")
    check_outputs([("G-code output", out)], [("program", program), ("config", config), ("mesh", mesh)])
    if not program.is_file():
        from ..errors import GcodeError
        raise GcodeError(f"program not found: {program}")
    res = convert_program(program, cfg, flavor=flavor, strategy=strategy,
                          jobs=jobs or available_cores())
    report = {}
    with all_or_nothing():
        written = write_atomically(out, res.text)
        report = _summary(written, res, mesh, units, scale, jobs or available_cores())
    if as_json:
        typer.echo(json.dumps(report, allow_nan=False, default=lambda v: None))
        return
    typer.echo(f"converted {program.name} ({report['flavor']}, {report['layers']} layers) "
               f"for {res.cfg.head.nozzles} nozzles: {written}")
    typer.echo(f"time: {report['time_s']:.1f} s (source {report['source_time_s']:.1f} s, "
               f"ratio {report['time_ratio']:.3f})   Rip: {_fig(report.get('rip'))}   "
               f"concurrency: {_fig(report.get('concurrency'))}")
    typer.echo(f"retract/prime: {'ok' if report['retract_balance_ok'] else report['violations']}")
    if mesh is not None:
        typer.echo(f"outside share: {100 * report['outside_share']:.3f} %   coverage min (solid): "
                   f"{_pct(report['coverage_min'])}   flow error max: {_pct(report['flow_error_max'])}")


def _fig(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def _pct(v) -> str:
    import math

    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.2f} %"


def _summary(path: Path, res, mesh: Path | None, units: str, scale: float, jobs: int) -> dict:
    """The result read back (``simulate``'s summary; with ``mesh`` its deposition check, the
    mesh placed as ``mnslice slice`` places it: the part frame the conversion recentred on)."""
    from ..analysis.stats import summarize
    from ..slicer.mesh import load_part

    part = load_part(mesh, units=units, scale=scale) if mesh is not None else None
    from ..gcode.reader import read_program

    program = read_program(path, text=res.text, jobs=jobs)   # the text just written
    s = summarize(path, mesh=part, machine=res.cfg.machine, program=program, jobs=jobs)
    keep = ("time_s", "time_naive_s", "rip", "concurrency", "retract_balance_ok", "violations",
            "outside_share", "outside_mm", "coverage_min", "overlap_max", "flow_error_max",
            "filament_mm")
    out = {k: s[k] for k in keep if k in s}
    out.update(flavor=res.source.flavor, layers=res.layers, source_time_s=res.source.time_s,
               time_ratio=s["time_s"] / res.source.time_s if res.source.time_s else None,
               output=str(path))
    if "check_per_layer" in s:
        out["check_per_layer"] = s["check_per_layer"]
    return out

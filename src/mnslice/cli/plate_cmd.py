"""`mnslice plate A.stl B.stl ... --config C.toml [--copies N|auto] [--keep-placement]` and the
`--copies` of `mnslice slice` (arrangement in :mod:`mnslice.plates`)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from ..errors import ConfigError
from .app import app
from .slice_cmd import Units, _figure, check_transform


def parse_copies(text: str | None) -> int | None | str:
    """``auto`` -> None, ``N`` -> N (>= 1); absent -> ``"absent"``."""
    if text is None:
        return "absent"
    if text.strip().lower() == "auto":
        return None
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(f"--copies: {text!r} is not a number of copies (write e.g. 4 or auto)") from None
    if n < 1:
        raise ConfigError(f"--copies: {n} is not a number of copies (1 or more, or auto)")
    return n


def _missing(parts: list[Path]) -> None:
    for p in parts:
        if not p.is_file():
            raise ConfigError(f"part not found: {p}" + ("" if p.exists() else " (no such file)"))


def run_materials(specs: list, cfg, out: Path, copies: int | None | str, *, keep_placement: bool,
                  units: str, scale: float, jobs: int):
    """Parts that name their nozzles (``A.stl@1``): :mod:`mnslice.materials`."""
    from .. import materials, plates

    if keep_placement:
        raise ConfigError("--keep-placement: not with parts that name their nozzle (A.stl@1): "
                          "those keep their placement")
    if copies is None:
        raise ConfigError("--copies auto: not with parts that name their nozzle (A.stl@1); "
                          "give a number of copies of the set")
    sources = materials.load_material_sources(specs, cfg, units=units, scale=scale)
    result = materials.copies_program(sources, cfg, 1 if copies == "absent" else copies, jobs=jobs,
                                      extra={"units": units, "scale": f"{scale:g}"})
    return result, plates.write_plate(result, out, cfg)


def run_plate(parts: list[Path], cfg, out: Path, copies: int | None | str, *, keep_placement: bool,
              units: str, scale: float, jobs: int):
    """Load, arrange, plan, write and read back; returns ``(PlateResult, stats)``. Parts
    named ``A.stl@N`` are laid by nozzle N's material group (:func:`run_materials`)."""
    from .. import materials, plates

    specs = [materials.parse_part_spec(str(p)) for p in parts]
    if any(k is not None for _, k in specs) or any(
            path.suffix.lower() == ".3mf" and len({e for *_, e in materials.threemf_volumes(path)}) > 1
            for path, _ in specs):
        return run_materials(specs, cfg, out, copies, keep_placement=keep_placement, units=units,
                             scale=scale, jobs=jobs)
    sources = []
    for p in parts:
        sources += plates.load_sources(p, units=units, scale=scale, machine=cfg.machine,
                                       keep_placement=keep_placement)
    if keep_placement and (len(parts) != 1 or len(sources) == 1):
        raise ConfigError("--keep-placement: keeps the placement of one 3MF's several objects")
    if len(sources) == 1 and copies != "absent":
        result = plates.copies_program(sources[0], cfg, copies, extra={"units": units, "scale": f"{scale:g}"})
    else:
        if copies is None:
            raise ConfigError("--copies auto: only for one part (a plate of several parts takes a number)")
        n = 1 if copies == "absent" else copies
        if keep_placement and n > 1:
            raise ConfigError("--keep-placement: takes no --copies")
        result = plates.plate_program([s for s in sources for _ in range(n)], cfg,
                                      keep_placement=keep_placement, jobs=jobs,
                                      extra={"units": units, "scale": f"{scale:g}"})
    return result, plates.write_plate(result, out, cfg)


def report(result, stats: dict, out: Path, quiet: bool) -> None:
    for w in result.warnings:
        typer.echo(f"warning: {w}", err=True)
    if quiet:
        return
    typer.echo(result.report)
    typer.echo(f"layers: {result.layers}   parts: {len(result.parts)}   "
               f"estimated time: {_figure(stats.get('time_s'), 1 / 60, '.1f')} min   "
               f"concurrency: {_figure(stats.get('concurrency'))}")
    typer.echo(f"output: {out}")


@app.command("plate")
def plate_command(
    parts: List[Path] = typer.Argument(..., help="mesh files (a 3MF of several objects is a plate of them); "
                                       "PART@N: nozzle N's material lays PART (several materials)"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="TOML config or preset name"),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="G-code file (default: FIRST.plate.gcode)"),
    copies: Optional[str] = typer.Option(None, "--copies", help="copies of each part: N, or auto (one part); "
                                          "with PART@N parts: N copies of the whole set"),
    keep_placement: bool = typer.Option(False, "--keep-placement", help="a 3MF's objects where the file puts them"),
    scale: float = typer.Option(1.0, "--scale", help="uniform scale factor"),
    units: Units = typer.Option(Units.mm, "--units", help="units of the mesh files"),
    jobs: int = typer.Option(0, "--jobs", "-j", help="processes for planning (0: one per core)"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Several parts, or copies of one, on one platform: copies at the nozzle offsets print at
    once; other sets are packed and planned together. Parts named PART@N (several materials)
    keep their placement and each is laid only by nozzle N and the nozzles of its [head]
    materials name."""
    from ..config import load_config
    from ..files import check_outputs
    from ..materials import parse_part_spec
    from ..pipeline import available_cores

    check_transform(scale, 0.0)
    if jobs < 0:
        raise ConfigError(f"--jobs: {jobs} is negative (0: one process per core)")
    n = parse_copies(copies)
    files = [parse_part_spec(str(p))[0] for p in parts]
    _missing(files)
    cfg = load_config(config)
    out = output if output is not None else files[0].with_suffix(".plate.gcode")
    check_outputs([("G-code output", out)], [*(("mesh", p) for p in files), ("config", config)])
    result, stats = run_plate(list(parts), cfg, out, n, keep_placement=keep_placement,
                              units=units.value, scale=scale, jobs=jobs or available_cores())
    report(result, stats, out, quiet)

"""`mnslice batch INPUTS... --config A.toml [--config B.toml] --out DIR`: many parts x configs."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .app import app
from .slice_cmd import ORIENT_HELP, Units, check_orient, check_transform


@app.command("batch")
def batch_command(
    inputs: List[str] = typer.Argument(..., help="mesh files, folders (their .stl/.obj/.3mf) or globs"),
    config: List[Path] = typer.Option(..., "--config", "-c", help="TOML config or preset name; repeat for several"),
    out: Path = typer.Option(..., "--out", "-o", help="output folder (created)"),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1, help="worker processes (default: CPUs)"),
    force: bool = typer.Option(False, "--force", help="re-slice parts whose output is up to date"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler",
                                            help="Dask scheduler address (tcp://host:8786) instead of local workers"),
    baseline: Optional[Path] = typer.Option(None, "--baseline",
                                            help="config the speed-up is measured against (default: the 1-nozzle one)"),
    scale: float = typer.Option(1.0, "--scale", help="uniform scale factor for every part"),
    units: Units = typer.Option(Units.mm, "--units", help="units of the mesh files"),
    orient: Optional[str] = typer.Option(None, "--orient", help=ORIENT_HELP),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
    plates: bool = typer.Option(False, "--plates", help="pack counted parts (bolt.stl:8) on plates of copies (mnslice.plates)"),
) -> None:
    """Slice every part with every config in parallel; writes OUT/summary.csv and summary.json.

    Exit status 1 when any part failed (its one-line error is in the summary), 0 otherwise.
    """
    from ..batch import run_batch
    from ..config import config_path

    check_orient(orient)
    if plates:  # one config: every counted part on as few plates as print at once
        from ..config import load_config
        from ..errors import ConfigError
        from ..plates import run_plate_batch

        if len(config) != 1:
            raise ConfigError("--plates: takes one --config")
        if orient not in (None, "keep"):
            raise ConfigError("--plates: takes no --orient auto|flat (plates keep each file's orientation)")
        check_transform(scale, 0.0)
        rows = run_plate_batch(inputs, load_config(config[0]), out, units=units.value, scale=scale)
        if not quiet:
            total = sum(r["time_s"] for r in rows)
            typer.echo(f"{len(rows)} plates, {sum(r['copies'] for r in rows)} parts, estimated "
                       f"{total / 60:.1f} min; summary: {out / 'summary.csv'}")
        return

    config = [config_path(c) for c in config]   # a preset name becomes its file
    baseline = config_path(baseline) if baseline is not None else None

    check_transform(scale, 0.0)

    from rich.console import Console  # imported here: rich costs every other command start-up time
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    err = Console(stderr=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=err, transient=True, disable=quiet,
                  auto_refresh=False) as bar:  # no refresh thread: workers can fork
        task = bar.add_task("batch", total=None)

        def on_start(n: int) -> None:
            bar.update(task, total=n)
            bar.refresh()

        def on_done(row: dict) -> None:
            bar.update(task, advance=1, description=f"{row['part']} x {row['config']}: {row['status']}")
            bar.refresh()

        rows = run_batch(inputs, config, out, jobs=jobs, force=force, scheduler=scheduler,
                         baseline=baseline, scale=scale, units=units.value, orient=orient,
                         on_start=on_start, on_done=on_done)
    failed = [r for r in rows if r["status"] == "failed"]
    for r in failed:
        err.print(f"failed: {r['part']} x {r['config']}: {r['error']}", highlight=False, markup=False)
    if not quiet:
        n_ok = sum(r["status"] == "ok" for r in rows)
        n_skip = sum(r["status"] == "skipped" for r in rows)
        Console().print(f"{len(rows)} jobs: {n_ok} sliced, {n_skip} up to date, {len(failed)} failed; "
                        f"summary: {out / 'summary.csv'}", highlight=False, markup=False)
    if failed:
        raise typer.Exit(1)

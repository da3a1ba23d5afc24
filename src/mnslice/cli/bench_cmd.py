"""`mnslice bench rip` (the thesis' Rip study, Table 6 / Fig. 41) and `mnslice bench parts` (real parts)."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, List, Optional

import typer

from ..errors import ConfigError
from .app import app

bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks and studies.")
app.add_typer(bench_app, name="bench")


@contextmanager
def progress_bar(description: str, quiet: bool) -> Iterator[tuple]:
    """A rich progress bar on stderr; yields the study's ``(on_start(total), on_done(result))``."""
    from rich.console import Console  # imported here: rich costs every other command start-up time
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  console=Console(stderr=True), transient=True, disable=quiet,
                  auto_refresh=False) as bar:
        task = bar.add_task(description, total=None)

        def on_start(n: int) -> None:
            bar.update(task, total=n)
            bar.refresh()

        def on_done(_result) -> None:
            bar.update(task, advance=1)
            bar.refresh()

        yield on_start, on_done


def _choices(text: str, allowed: tuple[str, ...], option: str) -> tuple[str, ...]:
    if text == "both":
        return allowed
    if text not in allowed:
        raise ConfigError(f"{option}: {text!r} is not one of {', '.join(allowed)}, both")
    return (text,)


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--sizes: not a comma-separated list of integers: {text!r}") from None
    if not sizes:
        raise ConfigError("--sizes: empty")
    return sizes


@bench_app.command("rip")
def rip_command(
    out: Path = typer.Option(Path("rip-study"), "--out", "-o", help="output folder"),
    sizes: str = typer.Option("25,50,100,150,200", "--sizes", help="square sizes (mm)"),
    scope: str = typer.Option("first_layer", "--scope", help="first_layer | part | both"),
    strategy: str = typer.Option("both", "--strategy", help="thesis | fast | both"),
    layer_height: Optional[float] = typer.Option(None, "--layer-height",
                                                 help="override the study configs' layer height"),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1, help="worker processes"),
    time_model: str = typer.Option("trapezoid", "--time-model",
                                   help="trapezoid | naive | matlab (thesis App. III): the plot's and lines' time"),
    source: str = typer.Option("mnslice", "--source",
                               help="mnslice | slic3r | both: mnslice slices the squares, or Slic3r 1.3 does and mnslice convert re-plans its program (the thesis' path)"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Slice 25-200 mm squares with 1-4 nozzles; writes OUT/rip.csv, rip.md and rip.png."""
    from ..ripstudy import SCOPES, SOURCES, STRATEGIES, TIME_MODELS, run_study

    if time_model not in TIME_MODELS:
        raise ConfigError(f"--time-model: {time_model!r} is not one of {', '.join(TIME_MODELS)}")
    key = TIME_MODELS[time_model]
    scopes = _choices(scope, SCOPES, "--scope")
    strategies = _choices(strategy, STRATEGIES, "--strategy")
    sources = _choices(source, SOURCES, "--source")
    overrides = None
    if layer_height is not None:
        overrides = {"print": {"layer_height": layer_height}}
    with progress_bar("rip study", quiet) as (on_start, on_done):
        rows = run_study(out, sizes=_sizes(sizes), scopes=scopes, strategies=strategies, jobs=jobs,
                         overrides=overrides, on_start=on_start, on_done=on_done,
                         time_model=time_model, sources=sources)
    if not quiet:
        from rich.console import Console

        con = Console()
        for r in rows:
            if r["nozzles"] == 4:
                via = "" if r["source"] == "mnslice" else f" {r['source']}"
                con.print(f"{r['scope']:>11} {r['strategy']:>6}{via} {r['size_mm']:>4} mm  Rip {r['rip']:6.2f}  "
                          f"4 nozzles: {r[key] / 60:7.2f} min {time_model}"
                          + (f" (Table 6 {r['thesis_min']:.2f})" if r["thesis_min"] else "")
                          + f", speed-up naive {r['speedup_naive']:.2f} (trap. {r['speedup']:.2f})",
                          highlight=False)
        con.print(f"wrote {out / 'rip.csv'}, {out / 'rip.md'}, {out / 'rip.png'}", highlight=False)


@bench_app.command("parts")
def parts_command(
    out: Path = typer.Option(..., "--out", "-o", help="output folder"),
    manifest: Optional[Path] = typer.Option(None, "--manifest",
                                            help="parts manifest (default benchmarks/parts.toml)"),
    config: Optional[List[Path]] = typer.Option(None, "--config",
                                                help="preset (repeatable; default linear2, triangle3, square4)"),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1, help="worker processes"),
    force: bool = typer.Option(False, "--force", help="recompute every program (ignore parts.json)"),
    orient: Optional[str] = typer.Option(None, "--orient",
                                         help="keep | auto | flat for every part whose manifest entry names no orient"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Slice every manifest part with every preset and one nozzle; writes OUT/parts.csv, .md, .png."""
    from ..partstudy import MANIFEST, PRESETS, geometric_mean, prepare_study, run_plan
    from .slice_cmd import check_orient

    plan = prepare_study(manifest or MANIFEST, config or PRESETS, check_orient(orient))
    with progress_bar("parts study", quiet) as (on_start, on_done):
        rows, notes = run_plan(plan, out, jobs=jobs, force=force, on_start=on_start, on_done=on_done)
    if not quiet:
        from rich.console import Console

        con = Console()
        for preset in dict.fromkeys(r["preset"] for r in rows):
            gm = geometric_mean([r["ratio"] for r in rows if r["preset"] == preset])
            con.print(f"{preset:>10}: time / one nozzle, geometric mean {gm:.3f}", highlight=False)
        for name, note in notes:
            con.print(f"left out {name}: {note}", highlight=False)
        con.print(f"wrote {out / 'parts.csv'}, {out / 'parts.md'}, {out / 'parts.png'}", highlight=False)

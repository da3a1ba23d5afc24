"""`mnslice bench rip`: the thesis' Rip study (Table 6 / Fig. 41) with our slicer."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import ConfigError
from .app import app

bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks and studies.")
app.add_typer(bench_app, name="bench")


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
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Slice 25-200 mm squares with 1-4 nozzles; writes OUT/rip.csv, rip.md and rip.png."""
    from ..ripstudy import SCOPES, STRATEGIES, run_study

    scopes = _choices(scope, SCOPES, "--scope")
    strategies = _choices(strategy, STRATEGIES, "--strategy")
    overrides = None
    if layer_height is not None:
        overrides = {"print": {"layer_height": layer_height}}
    from rich.console import Console  # imported here: rich costs every other command start-up time
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    err = Console(stderr=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=err,
                  transient=True, disable=quiet, auto_refresh=False) as bar:
        task = bar.add_task("rip study", total=None)

        def on_start(n: int) -> None:
            bar.update(task, total=n)
            bar.refresh()

        def on_done(_rows) -> None:
            bar.update(task, advance=1)
            bar.refresh()

        rows = run_study(out, sizes=_sizes(sizes), scopes=scopes, strategies=strategies, jobs=jobs,
                         overrides=overrides, on_start=on_start, on_done=on_done)
    if not quiet:
        con = Console()
        for r in rows:
            if r["nozzles"] == 4:
                con.print(f"{r['scope']:>11} {r['strategy']:>6} {r['size_mm']:>4} mm  Rip {r['rip']:6.2f}  "
                          f"4 nozzles: {r['time_naive_s'] / 60:7.2f} min naive, speed-up "
                          f"{r['speedup_naive']:.2f} (trap. {r['speedup']:.2f})", highlight=False)
        con.print(f"wrote {out / 'rip.csv'}, {out / 'rip.md'}, {out / 'rip.png'}", highlight=False)

"""`mnslice simulate PROGRAM.gcode [--mesh PART.stl] [--json] [--config C.toml]`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

from .app import app


def _fmt_time(s: float) -> str:
    s = int(round(s))
    h, r = divmod(s, 3600)
    m, sec = divmod(r, 60)
    return f"{h}h {m:02d}m {sec:02d}s" if h else f"{m}m {sec:02d}s"


@app.command("simulate")
def simulate_command(
    program: Path = typer.Argument(..., help="G-code program (mnslice contract or 3-axis)."),
    mesh: Optional[List[Path]] = typer.Option(None, "--mesh", help="Part mesh for the deposition check (a plate: one per distinct part; repeat)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML config or preset name ([machine] limits)."),
    jobs: int = typer.Option(0, "--jobs", "-j", help="processes for reading (0: one per core)"),
    allow_partial: bool = typer.Option(False, "--allow-partial",
                                       help="Read a program cut short (no '; mnslice:end' line) as far as it goes."),
    time_model: str = typer.Option("trapezoid", "--time-model",
                                   help="trapezoid | naive | matlab (the thesis' simulator, App. III)"),
) -> None:
    """Simulate a program: time, filament, deposits per nozzle, Rip, concurrency, checks."""
    from mnslice.config import load_config
    from mnslice.errors import GcodeError
    from mnslice.analysis.stats import summarize
    from mnslice.pipeline import available_cores

    if jobs < 0:
        raise GcodeError("--jobs: must be >= 0")
    if time_model not in ("trapezoid", "naive", "matlab"):
        raise GcodeError(f"--time-model: {time_model!r} is not one of trapezoid, naive, matlab")
    machine = load_config(config).machine if config is not None else None
    if not program.is_file():
        raise GcodeError(f"program not found: {program}")
    res = summarize(program, mesh=list(mesh) if mesh else None,
                    machine=machine, jobs=jobs or available_cores(), allow_partial=allow_partial,
                    time_model=time_model)
    if as_json:
        typer.echo(json.dumps(res, allow_nan=False))
        return
    from rich.console import Console
    from rich.table import Table

    con = Console()
    if "partial" in res:
        con.print(f"partial: {res['partial']}")
    t = Table(title=f"{program.name}", show_header=False)
    t.add_row("nozzles", str(res["nozzles"]))
    t.add_row("moves / layers", f"{res['moves']} / {res['layers']}")
    t.add_row("time (trapezoid)", f"{_fmt_time(res['time_s'])} ({res['time_s']:.1f} s)")
    t.add_row("time (naive)", f"{_fmt_time(res['time_naive_s'])} ({res['time_naive_s']:.1f} s)")
    if "time_matlab_s" in res:
        t.add_row("time (thesis MATLAB)", f"{_fmt_time(res['time_matlab_s'])} ({res['time_matlab_s']:.1f} s)")
    t.add_row("deposited", f"{res['deposited_mm'] / 1000:.2f} m")
    t.add_row("filament per nozzle", " ".join(f"{v:.1f}" for v in res["filament_mm"]) + " mm")
    t.add_row("Rip (infill/perimeter)", "-" if res["rip"] is None else f"{res['rip']:.3f}")
    t.add_row("concurrency", "-" if res["concurrency"] is None else f"{res['concurrency']:.3f}")
    t.add_row("U travel", f"{res['u_travel_deg']:.0f} deg")
    v = res["violations"]
    t.add_row("retract/prime", "ok" if res["retract_balance_ok"] else
              f"VIOLATIONS {v}")
    if "outside_share" in res:
        def pct(x):
            return "-" if x is None else f"{100 * x:.2f} %"
        t.add_row("outside share", f"{pct(res['outside_share'])} ({res['outside_mm']:.1f} mm)")
        t.add_row("coverage min (solid)", pct(res["coverage_min"]))
        t.add_row("overlap max (solid)", pct(res["overlap_max"]))
        t.add_row("flow error max", pct(res["flow_error_max"]))
        for i, r in enumerate(res.get("parts_check", []), start=1):
            t.add_row(f"part {i} {r['source']}", f"coverage min {pct(r['coverage_min'])}, "
                      f"overlap max {pct(r['overlap_max'])}")
        if "touching" in res:
            t.add_row("parts touching", ", ".join(f"{a}-{b}" for a, b in res["touching"]) or "none")
        t.add_row("air share", f"{pct(res['air_share'])} ({res['air_mm']:.1f} mm)")
    con.print(t)
    ft = Table(title="time per feature")
    ft.add_column("feature")
    ft.add_column("time", justify="right")
    ft.add_column("share", justify="right")
    tot = res["time_s"] or 1.0
    for k, s in sorted(res["time_by_feature_s"].items(), key=lambda kv: -kv[1]):
        ft.add_row(k, _fmt_time(s), f"{100 * s / tot:.1f} %")
    con.print(ft)
    nt = Table(title="per nozzle")
    for c in ("nozzle", "depositing time", "deposited mm", "filament mm"):
        nt.add_column(c, justify="right")
    for k in range(res["nozzles"]):
        nt.add_row(str(k + 1), _fmt_time(res["time_by_nozzle_s"][k]),
                   f"{res['deposited_mm_by_nozzle'][k]:.1f}", f"{res['filament_mm'][k]:.1f}")
    con.print(nt)
    lt = res.get(f"time_{time_model}_by_layer_s", res["time_by_layer_s"])
    if lt:
        arr = sorted(lt)
        con.print(f"per layer ({time_model}): {len(lt)} layers, min {arr[0]:.1f} s, median "
                  f"{arr[len(arr) // 2]:.1f} s, max {arr[-1]:.1f} s")

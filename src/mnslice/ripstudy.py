"""The thesis' Rip study (Mhatre 2019, section 4.1-4.2, Table 6 and Fig. 41), reproduced.

Squares of 25-200 mm (``models/square_<size>.stl``, 10 mm tall) are sliced with 1, 2, 3 and 4
nozzles (the presets ``rip/{single,linear2,triangle3,square4}``: 20 mm pitch, a 160 mm
platform, the thesis simulator's speeds: 1000 mm/min printing, 2400 mm/min travel,
600 mm/min Z) with both planner strategies. Each (size, nozzles, strategy) is sliced once; the
``first_layer`` scope takes layer 0 of that program (its deposits and per-layer times), the
``part`` scope the whole program. A first-layer-only run slices the part cut just above the
first layer (the same layer-0 G-code, as the study configs have no top skin).

``rip_head`` = infill length / perimeter length of the deposits in the scope for that head;
``rip`` = the part's Rip, i.e. ``rip_head`` of the 1-nozzle program (same size, scope and
strategy): the thesis takes Rip from the 3-axis toolpath of the first layer, a property of the
part. Multi-nozzle heads lay the infill on a grid compatible with their pitch, so their
``rip_head`` differs by a few percent. Times: ``time_naive_s`` (distance / feed),
``time_s`` (trapezoidal, look-ahead) and ``time_matlab_s`` (the rules of the thesis' own MATLAB
simulator, Appendix III: :mod:`mnslice.analysis.matlab_time`), which Table 6's minutes come
from; ``thesis_diff`` = ``time_matlab_s`` / Table 6 - 1. ``speedup`` = t(1 nozzle) / t(n nozzles) for the
same size, scope, strategy and time model; ``ideal_ratio`` = t(n) / (t(1) / n) (1 = ideal,
larger = further from ideal; trapezoidal; ``ideal_ratio_naive`` for the naive model).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from .files import all_or_nothing, check_outputs, make_folder
from .shipped import models_dir, presets_dir

MODELS = models_dir()
CONFIGS = presets_dir() / "rip"
PRESETS = {1: "single", 2: "linear2", 3: "triangle3", 4: "square4"}
SIZES = (25, 50, 100, 150, 200)
SCOPES = ("first_layer", "part")
STRATEGIES = ("thesis", "fast")
#: where a job's program comes from: mnslice slices the square, or Slic3r 1.3 does
#: (``--gcode-comments``, the job's print settings) and ``mnslice convert`` re-plans it, as the
#: thesis' post-processor did (:func:`slic3r_converted_text`)
SOURCES = ("mnslice", "slic3r")

#: Table 6: size -> (Rip, {nozzles: minutes}) for the first layer, 20 mm pitch
THESIS = {
    25: (2.97, {2: 1.74, 3: 1.77, 4: 1.79}),
    50: (6.15, {2: 4.85, 3: 4.44, 4: 4.23}),
    100: (12.52, {2: 15.39, 3: 12.65, 4: 11.28}),
    150: (18.88, {2: 31.78, 3: 24.75, 4: 21.28}),
    200: (25.45, {2: 53.96, 3: 40.76, 4: 34.24}),
}

COLUMNS = ("size_mm", "nozzles", "scope", "strategy", "source", "rip", "rip_thesis", "rip_error", "rip_head",
           "layers", "time_naive_s", "time_s", "speedup", "speedup_naive", "ideal_ratio",
           "ideal_ratio_naive", "thesis_min", "time_matlab_s", "thesis_diff", "matlab_infill_s",
           "matlab_rest_s", "infill_factor", "infill_mm",
           "perimeter_mm", "slice_s")
#: the :func:`~mnslice.analysis.matlab_time.layer_breakdown` keys whose time is ``matlab_infill_s``
INFILL_TIME = ("Internal infill", "Solid infill", "travel to Internal infill", "travel to Solid infill")
#: ``--time-model`` of ``bench rip``: the time column its console lines and plot use
TIME_MODELS = {"trapezoid": "time_s", "naive": "time_naive_s", "matlab": "time_matlab_s"}
OUTPUTS = ("rip.csv", "rip.md", "rip.png")



@dataclass(frozen=True)
class RipJob:
    size: int
    nozzles: int
    strategy: str
    scopes: tuple[str, ...]
    model: str
    config: str
    overrides: tuple[tuple[str, str, object], ...] = ()   # (section, key, value)
    source: str = "mnslice"   # one of SOURCES


def run_rip_job(job: RipJob) -> list[dict]:
    """Slice one square with one head and strategy; one row per scope."""
    import time

    from mnslice.config import load_config
    from mnslice.gcode.reader import read_program
    from mnslice.analysis.simulate import infill_perimeter_length
    from mnslice.analysis.stats import time_and_simulate
    from mnslice.analysis.matlab_time import layer_breakdown, matlab_time
    from mnslice.analysis.timing import estimate_naive, time_by_layer
    from mnslice.pipeline import slice_to_text

    over: dict = {}
    for sec, key, val in job.overrides:
        over.setdefault(sec, {})[key] = val
    over.setdefault("print", {})["strategy"] = job.strategy
    cfg = load_config(job.config, over)
    t0 = time.perf_counter()
    if job.source == "slic3r":
        text, n_layers = slic3r_converted_text(job.model, cfg, tuple(job.scopes) == ("first_layer",))
    elif tuple(job.scopes) == ("first_layer",) and cfg.print.top_solid_layers == 0:
        text, n_layers = first_layer_text(job.model, cfg), 1
    else:
        text, n_layers, _ = slice_to_text(job.model, cfg)
    prog = read_program(f"square_{job.size}.gcode", text=text)
    tm, sim = time_and_simulate(prog, cfg.machine)
    tn = estimate_naive(prog)
    tmat = matlab_time(text)
    slice_s = time.perf_counter() - t0
    rows = []
    for scope in job.scopes:
        if scope == "first_layer":
            inf, per = infill_perimeter_length(prog, sim.deposits, 0)
            t_s = float(time_by_layer(prog, tm)[0])
            t_n = float(time_by_layer(prog, tn)[0])
            t_m = float(tmat.by_layer_s[0])
            parts = layer_breakdown(text, 0)
            t_fill = sum(v for k, v in parts.items() if k in INFILL_TIME)
            layers = 1
        else:
            inf, per = infill_perimeter_length(prog, sim.deposits)
            t_s, t_n, t_m, layers = float(tm.total), float(tn.total), tmat.total, n_layers
            t_fill = None
        rip = inf / per if per > 0 else math.nan
        rip_t = THESIS.get(job.size, (math.nan, {}))[0]
        rows.append({
            "size_mm": job.size, "nozzles": job.nozzles, "scope": scope, "strategy": job.strategy,
            "source": job.source,
            "rip_head": round(rip, 4), "rip_thesis": rip_t if scope == "first_layer" else None,
            "layers": layers, "time_naive_s": round(t_n, 3), "time_s": round(t_s, 3),
            "thesis_min": THESIS.get(job.size, (0, {}))[1].get(job.nozzles) if scope == "first_layer" else None,
            "time_matlab_s": round(t_m, 3),
            "matlab_infill_s": None if t_fill is None else round(t_fill, 3),
            "matlab_rest_s": None if t_fill is None else round(t_m - t_fill, 3),
            "infill_mm": round(inf, 2), "perimeter_mm": round(per, 2), "slice_s": round(slice_s, 2),
        })
    return rows


def first_layer_text(model: str | Path, cfg) -> str:
    """The program of ``model`` cut at 1.5 first-layer heights: its layer 0 is the whole part's
    layer 0 where there is no top skin (the study configs; checked), 10-25x faster."""
    import tempfile

    import trimesh

    from mnslice.pipeline import slice_to_text

    mesh = trimesh.load(model, force="mesh")
    z_cut = float(mesh.bounds[0][2]) + 1.5 * cfg.print.first_layer_height
    cut = trimesh.intersections.slice_mesh_plane(mesh, [0.0, 0.0, -1.0], [0.0, 0.0, z_cut], cap=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(model).name
        cut.export(path)
        return slice_to_text(path, cfg)[0]


def slic3r_first_layer(text: str) -> str:
    """A Slic3r 1.3 program cut after its first layer (its end and config block kept)."""
    marks = [m.start() for m in re.finditer(r"^.*; move to next layer \(", text, re.M)]
    tail = re.search(r"^; filament used", text, re.M)
    return text[:marks[1]] + text[tail.start():] if len(marks) > 1 and tail else text


def slic3r_converted_text(model: str | Path, cfg, first_layer: bool) -> tuple[str, int]:
    """``(program, layers)``: Slic3r 1.3's program of ``model`` with ``cfg``'s print settings
    (``mnslice.convert.reference``; only its first layer when ``first_layer``), converted by
    ``mnslice convert`` with ``cfg`` (its strategy)."""
    import subprocess
    import tempfile

    from mnslice.convert import convert_program
    from mnslice.convert.reference import slicer_command

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / Path(model).with_suffix(".gcode").name
        subprocess.run(slicer_command("slic3r", model, src, cfg), check=True, capture_output=True)
        if first_layer:
            src.write_text(slic3r_first_layer(src.read_text()))
        res = convert_program(src, cfg, strategy=cfg.print.strategy, jobs=1)
    return res.text, res.layers


def plan_study(sizes: Sequence[int] = SIZES, scopes: Sequence[str] = SCOPES,
               strategies: Sequence[str] = STRATEGIES, nozzles: Sequence[int] = (1, 2, 3, 4),
               config_dir: Path = CONFIGS, models_dir: Path = MODELS,
               overrides: dict | None = None, sources: Sequence[str] = ("mnslice",)) -> list[RipJob]:
    from .errors import ConfigError

    for s in scopes:
        if s not in SCOPES:
            raise ConfigError(f"--scope: unknown scope {s!r} (first_layer | part | both)")
    for s in strategies:
        if s not in STRATEGIES:
            raise ConfigError(f"--strategy: unknown strategy {s!r} (thesis | fast | both)")
    for s in sources:
        if s not in SOURCES:
            raise ConfigError(f"--source: unknown source {s!r} (mnslice | slic3r | both)")
    if "slic3r" in sources:
        from mnslice.convert.reference import slicer_binary

        if slicer_binary("slic3r") is None:
            raise ConfigError("--source slic3r: slic3r is not installed (apt-get install slic3r)")
    over = tuple((sec, k, v) for sec, kv in sorted((overrides or {}).items()) for k, v in sorted(kv.items()))
    jobs = []
    for size in sizes:
        model = Path(models_dir) / f"square_{size}.stl"
        if not model.is_file():
            raise ConfigError(f"--sizes: no model {model} (sizes with a models/square_<size>.stl)")
        for source in sources:
            for strat in strategies:
                for n in nozzles:
                    cfg = Path(config_dir) / f"{PRESETS[n]}.toml"
                    jobs.append(RipJob(int(size), n, strat, tuple(scopes), str(model), str(cfg), over,
                                       source))
    return jobs


def finish(rows: list[dict]) -> list[dict]:
    """Sort; add the part's Rip, speed-ups against 1 nozzle (same size, scope, strategy), ideal ratios."""
    rows = sorted(rows, key=lambda r: (SOURCES.index(r.get("source", "mnslice")), SCOPES.index(r["scope"]),
                                       STRATEGIES.index(r["strategy"]), r["size_mm"], r["nozzles"]))
    one = {(r["size_mm"], r["scope"], r["strategy"], r.get("source")): r for r in rows if r["nozzles"] == 1}
    for r in rows:
        b = one.get((r["size_mm"], r["scope"], r["strategy"], r.get("source")))
        r["rip"] = b["rip_head"] if b is not None else None
        r["rip_error"] = (round(r["rip"] / r["rip_thesis"] - 1.0, 4)
                          if r["rip"] is not None and r.get("rip_thesis") else None)
        r["thesis_diff"] = (round(r["time_matlab_s"] / 60.0 / r["thesis_min"] - 1.0, 4)
                            if r.get("thesis_min") else None)
        r["infill_factor"] = (round((r["thesis_min"] * 60.0 - r["matlab_rest_s"]) / r["matlab_infill_s"], 3)
                              if r.get("thesis_min") and r.get("matlab_infill_s") else None)
        for key, sp, ir in (("time_s", "speedup", "ideal_ratio"),
                            ("time_naive_s", "speedup_naive", "ideal_ratio_naive")):
            if b is None or not r[key]:
                r[sp] = r[ir] = None
                continue
            r[sp] = round(b[key] / r[key], 4)
            r[ir] = round(r[key] / (b[key] / r["nozzles"]), 4)
    return [{c: r.get(c) for c in COLUMNS} for r in rows]


def run_study(out_dir: str | Path, *, sizes: Sequence[int] = SIZES, scopes: Sequence[str] = SCOPES,
              strategies: Sequence[str] = STRATEGIES, jobs: int | None = None,
              config_dir: Path = CONFIGS, models_dir: Path = MODELS, overrides: dict | None = None,
              on_start: Callable[[int], None] | None = None,
              on_done: Callable[[object], None] | None = None,
              time_model: str = "trapezoid", sources: Sequence[str] = ("mnslice",)) -> list[dict]:
    """Run the study in worker processes; writes ``rip.csv``, ``rip.md``, ``rip.png`` in ``out_dir``
    (the plot in ``time_model``, a key of :data:`TIME_MODELS`)."""
    from .batch import run_local

    plan = plan_study(sizes, scopes, strategies, config_dir=config_dir, models_dir=models_dir,
                      overrides=overrides, sources=sources)
    out = Path(out_dir)
    check_outputs([("study output", out / name) for name in OUTPUTS],
                  [("study input", p) for job in plan for p in (job.model, job.config)])
    make_folder(out)
    # biggest first: better load balance
    order = sorted(range(len(plan)), key=lambda i: (-plan[i].size, -plan[i].nozzles))
    if on_start:
        on_start(len(plan))
    res = run_local([plan[i] for i in order], jobs, on_done=on_done, func=run_rip_job)
    rows = finish([r for rr in res for r in rr])
    csv_path, md_path, png_path = (out / name for name in OUTPUTS)
    with all_or_nothing():
        write_csv(csv_path, rows)
        write_markdown(md_path, rows)
        write_plot(png_path, [r for r in rows if r["source"] == sources[0]], time_model)
    return rows


def write_csv(path: Path, rows: list[dict]) -> Path:
    from .studyio import write_csv as write_rows

    return write_rows(path, rows, COLUMNS)


def _m(v) -> str:
    return "" if v is None else f"{v / 60.0:.2f}"


def markdown(rows: list[dict]) -> str:
    """Table 6 layout: per size, Rip (thesis / ours) and minutes for 1-4 nozzles."""
    lines = ["# Rip study (thesis Table 6 reproduced)", "",
             "Squares 10 mm tall, 20 mm nozzle pitch/side; 1000 mm/min printing, 2400 mm/min travel, "
             "600 mm/min Z (`configs/rip/*.toml`). Rip = infill / perimeter length. The first layer is "
             "sparse (`bottom_solid_layers = 0`) with 2 perimeters and `infill_density = 0.47` "
             "(line spacing 0.45 / 0.47 = 0.957 mm): that reproduces the thesis' Rip (Rip ~ size / "
             "(4 perimeters-count x spacing)). Times in minutes: naive = distance / feed (the thesis' "
             "simulator), trap. = trapezoidal with acceleration. Speed-up = t(1) / t(n); "
             "ideal ratio = t(n) / (t(1) / n), 1 = ideal.", ""]
    lines += matlab_table([r for r in rows if r.get("source", "mnslice") == "mnslice"])
    lines += source_table(rows)
    groups = {}
    for r in rows:
        groups.setdefault((r["scope"], r["strategy"], r.get("source", "mnslice")), []).append(r)
    for (scope, strat, source), rs in groups.items():
        via = "" if source == "mnslice" else ", Slic3r 1.3's program converted"
        lines += [f"## scope `{scope}`, strategy `{strat}`{via}", ""]
        head = "| size (mm) | Rip thesis | Rip ours |"
        sep = "|---:|---:|---:|"
        for n in (2, 3, 4):
            if scope == "first_layer":
                head += f" {n} noz. thesis |"
                sep += "---:|"
            head += f" {n} noz. naive | {n} noz. trap. | {n} speed-up naive / trap. |"
            sep += "---:|---:|---:|"
        head += " 1 noz. naive | 1 noz. trap. |"
        sep += "---:|---:|"
        lines += [head, sep]
        by = {(r["size_mm"], r["nozzles"]): r for r in rs}
        for size in sorted({r["size_mm"] for r in rs}):
            any_r = next(by[(size, n)] for n in (1, 2, 3, 4) if (size, n) in by)
            rip_ours = "" if any_r["rip"] is None else f"{any_r['rip']:.2f}"
            rip_t = THESIS.get(size, (math.nan,))[0]
            cells = [str(size), f"{rip_t:.2f}" if scope == "first_layer" else "", rip_ours]
            for n in (2, 3, 4):
                r = by.get((size, n))
                if scope == "first_layer":
                    t = THESIS.get(size, (0, {}))[1].get(n)
                    cells.append("" if t is None else f"{t:.2f}")
                if r is None:
                    cells += ["", "", ""]
                    continue
                cells += [_m(r["time_naive_s"]), _m(r["time_s"]),
                          f"{r['speedup_naive']:.2f} / {r['speedup']:.2f}"]
            r1 = by.get((size, 1))
            cells += [_m(r1["time_naive_s"]) if r1 else "", _m(r1["time_s"]) if r1 else ""]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    heads = [r["rip_head"] / r["rip"] - 1.0 for r in rows if r["rip"] and r["rip_head"]]
    spread = f"{min(heads) * 100:+.1f}% .. {max(heads) * 100:+.1f}%" if heads else "n/a"
    lines += ["Rip ours: the part's Rip, from the 1-nozzle program (as the thesis takes it from the "
              "3-axis toolpath); the multi-nozzle programs' own Rip (`rip_head` in rip.csv) differs "
              f"by {spread} because their infill lines sit on a grid that fits the nozzle pitch. "
              "Thesis minutes: Table 6 (first layer, MATLAB simulator, 2-4 nozzles only).", ""]
    return "\n".join(lines)


def source_table(rows: list[dict]) -> list[str]:
    """Where the study ran on Slic3r 1.3's programs converted (``--source slic3r``): first
    layer, per size and nozzle count, Rip and minutes (naive / trapezoidal) of the converted
    program beside mnslice's own (when run) and Table 6."""
    conv = [r for r in rows if r.get("source") == "slic3r" and r["scope"] == "first_layer"]
    if not conv:
        return []
    own = {(r["strategy"], r["size_mm"], r["nozzles"]): r for r in rows
           if r.get("source", "mnslice") == "mnslice" and r["scope"] == "first_layer"}
    lines = ["## Slic3r 1.3's programs converted (`--source slic3r`, first layer)", "",
             "Slic3r 1.3 slices each square with the preset's print settings (`--gcode-comments`, "
             "`mnslice.convert.reference`), the program is cut after its first layer and "
             "`mnslice convert --strategy S` re-plans it, as the thesis' post-processor did. "
             "Minutes naive / trapezoidal; mnslice = `bench rip`'s own program (`--source both`).", "",
             "| size (mm) | nozzles | strategy | Rip thesis | Rip converted | Rip mnslice | Table 6 | "
             "converted naive / trap. | mnslice naive / trap. |",
             "|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    for r in conv:
        o = own.get((r["strategy"], r["size_mm"], r["nozzles"]))
        t6 = THESIS.get(r["size_mm"], (0, {}))[1].get(r["nozzles"])
        cells = [str(r["size_mm"]), str(r["nozzles"]), r["strategy"],
                 f"{THESIS[r['size_mm']][0]:.2f}" if r["size_mm"] in THESIS else "",
                 "" if r["rip"] is None else f"{r['rip']:.2f}",
                 "" if o is None or o["rip"] is None else f"{o['rip']:.2f}",
                 "" if t6 is None else f"{t6:.2f}",
                 f"{_m(r['time_naive_s'])} / {_m(r['time_s'])}",
                 "" if o is None else f"{_m(o['time_naive_s'])} / {_m(o['time_s'])}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def _pct(v) -> str:
    return "" if v is None else f"{v * 100:+.1f} %"


def matlab_table(rows: list[dict]) -> list[str]:
    """Table 6 beside ours, both under the thesis' own time model (first layer): per size and
    nozzle count the thesis' minutes, the ``thesis`` plan's, their difference and the ``fast``
    plan's; then :data:`MATLAB_NOTES` (why cells still differ)."""
    first = [r for r in rows if r["scope"] == "first_layer" and r["nozzles"] > 1]
    if not first:
        return []
    by = {(r["strategy"], r["size_mm"], r["nozzles"]): r for r in first}
    lines = ["## Table 6 under the thesis' time model (first layer)", "",
             "Minutes by the rules of the thesis' MATLAB simulator (Appendix III, "
             "`mnslice.analysis.matlab_time`): `G1 U` lines at 2400 mm/min and `G1 X` lines at "
             "1000 mm/min over their X/Y distance, `G1 Z` at 600 mm/min, nothing else timed. "
             "diff = thesis plan / Table 6 - 1. infill factor = (Table 6 - our time outside the "
             "infill) / our infill time (its lines and the `G1 U` travels between its passes): the "
             "multiple of our infill that Table 6 implies.", ""]
    head, sep = "| size (mm) |", "|---:|"
    for n in (2, 3, 4):
        head += f" {n} noz. Table 6 | {n} thesis plan | {n} diff | {n} infill factor | {n} fast plan |"
        sep += "---:|---:|---:|---:|---:|"
    lines += [head, sep]
    for size in sorted({r["size_mm"] for r in first}):
        cells = [str(size)]
        for n in (2, 3, 4):
            t6 = THESIS.get(size, (0, {}))[1].get(n)
            th, fa = by.get(("thesis", size, n)), by.get(("fast", size, n))
            cells += ["" if t6 is None else f"{t6:.2f}",
                      _m(th["time_matlab_s"]) if th else "", _pct(th["thesis_diff"]) if th else "",
                      f"{th['infill_factor']:.2f}" if th and th["infill_factor"] else "",
                      _m(fa["time_matlab_s"]) if fa else ""]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + ["", MATLAB_NOTES, ""]


#: why cells of the MATLAB table still differ from Table 6 (see ``benchmarks/results/rip/rip.md``)
MATLAB_NOTES = """\
Why the cells differ (read against Appendix II, the Perl post-processor; no constant tuned):

- Where our `thesis` plan is the script's: every pass starts with one `G1 U.. X.. Y..` line (the
  script's `"\\nG1 U%.2f X%.2f Y%.2f F%.2f ;"` before each perimeter edge and each infill group,
  2400 mm/min in the simulator); the pass is `G1 X.. Y.. E..` lines between the sorted actuation
  points (`for(my $k=0; $k<(2*$act_nozzles-1); $k++)`, 1000 mm/min whether a nozzle extrudes or
  not); a perimeter edge is laid by nozzle 1 and one pair nozzle (`$act_nozzles = 2`) with the
  over-travel of eq. 23 (`$current_three = $Projected4 + (($k+1)*$o/tan(asin($o/$d)))*...`;
  per 25 mm edge the head runs 19.54 mm past the edge, as the script for rings 0.45 mm apart);
  the platform turns at every vertex; primes and retractions stand still (`G1 E.. F6000`, which
  the simulator does not time). Our travels were `G0` lines, which the simulator skips; as it
  moves `xp, yp` on `G1` lines only, each skipped travel's distance was timed at 1000 mm/min in
  the next `G1 X` line (before: -19 % .. -68 %, an accident of the parser). They are now
  written as the script wrote them, `G1 U X Y`, and timed at 2400 mm/min as in the thesis.
- What is left is in the infill, not in the per-vertex steps: the gap grows with the square of
  the size (an area), while rotations and eq. 23's over-travel grow with the perimeter; Table 6
  implies an about constant multiple of our infill time per head (`infill factor`: 1.55-1.56
  for the linear pair at every size, 1.73-2.07 for the polygon heads).
- The script does not lay Slic3r's infill. It drops it (`if($configuration =~ /polygon/ and
  $coords[1][0] =~ /infill/){ return; }elsif($parameters{"fill_pattern "} =~ /rectilinear/ and
  $coords[1][0] =~ /infill/){ return; }`) and makes its own inside *every* perimeter loop it
  processes (the `rectilinear ... perimeter` branch of `process_printing_move`: `my @infill` per
  call, `$layer++` per call), at `$o = $i_offset/$density - $i_offset*$i_overlap` with
  `$i_offset = 0.72;` fixed in `init` (polygon heads: `$o_d = $o_infill/round($o_infill/$o)`).
  Its infill time therefore depends on Slic3r's perimeter count, `fill_density` and
  `infill_overlap`, which the thesis does not state, and Rip (taken from Slic3r's own toolpath at
  Slic3r's width) does not fix them: 2 loops lay the infill twice (factor 2 at equal spacing),
  and 0.72 mm against Slic3r's width changes the spacing. The linear pair's 1.56 fits e.g. 2
  loops at 1.23 mm (`$density` 0.44 with 55 % overlap: 0.72 / 0.44 - 0.72 x 0.55), but the same
  `$o` gives the polygon heads about 1.6 (square: `$par = round(8.944 / 1.23) = 7`, 2 x 0.994 /
  1.278), short of their 1.73-2.07. This is an ambiguity of the thesis we cannot resolve from
  its text: our `thesis` plan keeps one infill per layer at the spacing that reproduces Rip
  (0.957 mm; polygon heads at pitch / m nearest to it, the script's `$o_d` rule).
- The `fast` plan under the same model: its travels are `G0` lines, which the simulator skips,
  so their distance lands in the next `G1 X` line at 1000 mm/min instead of 2400: its figures
  overstate its travel time (they are an upper bound beside the `thesis` plan's); the
  trapezoidal times in the tables below compare the plans like for like."""


def write_markdown(path: Path, rows: list[dict]) -> Path:
    from mnslice.files import write_text_atomically as write_atomically

    return write_atomically(path, markdown(rows))


def write_plot(path: Path, rows: list[dict], time_model: str = "trapezoid") -> Path:
    """Print time (min, ``time_model``) against Rip, one line per nozzle count and strategy (Fig. 41)."""
    key = TIME_MODELS[time_model]
    from .studyio import new_figure, write_png

    scopes = [s for s in SCOPES if any(r["scope"] == s for r in rows)]
    fig = new_figure(6.5 * len(scopes), 4.8)
    colors = {1: "tab:gray", 2: "tab:blue", 3: "tab:orange", 4: "tab:green"}
    styles = {"thesis": "-", "fast": "--"}
    for i, scope in enumerate(scopes):
        ax = fig.add_subplot(1, len(scopes), i + 1)
        for strat in STRATEGIES:
            for n in (1, 2, 3, 4):
                rs = sorted((r for r in rows if r["scope"] == scope and r["strategy"] == strat
                             and r["nozzles"] == n), key=lambda r: r["size_mm"])
                if rs:
                    ax.plot([r["rip_head"] for r in rs], [r[key] / 60 for r in rs],
                            styles[strat], marker="o", ms=3, color=colors[n],
                            label=f"{n} nozzle{'s' if n > 1 else ''}, {strat}")
        if scope == "first_layer":
            for n, mk in ((2, "s"), (3, "^"), (4, "D")):
                xs = [THESIS[s][0] for s in sorted(THESIS)]
                ys = [THESIS[s][1][n] for s in sorted(THESIS)]
                sizes = {r["size_mm"] for r in rows if r["scope"] == scope}
                pts = [(x, y) for s, x, y in zip(sorted(THESIS), xs, ys) if s in sizes]
                if pts:
                    ax.plot(*zip(*pts), ":", marker=mk, ms=4, color=colors[n], alpha=0.7,
                            label=f"{n} nozzles, thesis Table 6")
        ax.set_xlabel("Rip (infill / perimeter length)")
        ax.set_ylabel(f"print time, {time_model} model (min)")
        ax.set_title(f"Rip vs print time ({scope.replace('_', ' ')})")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return write_png(path, fig)

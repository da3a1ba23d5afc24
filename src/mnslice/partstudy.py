"""The real-part study (``mnslice bench parts``): every part x every preset against one nozzle.

A manifest (``benchmarks/parts.toml``, :func:`load_manifest`) lists the parts: ``[[part]]``
tables with ``name``, ``path`` (relative to the manifest's folder), ``units``, ``scale``,
``rotate`` (degrees about Z), ``orient`` (``keep | auto | flat``; default ``bench parts
--orient``, else keep), ``group`` (e.g. ``shared`` / ``models``) and a ``note``. A part
whose file is missing is skipped with a note. Each part is sliced with every preset and with
that preset's one-nozzle twin (:func:`single_config`: the same config, the head replaced by
one nozzle, so the print settings are identical; presets with equal settings share one
single-nozzle program). Every program is read back (:func:`mnslice.analysis.stats.summarize`, the
preset's programs with the part's mesh for the deposition check, as ``mnslice simulate --mesh``).

Rows (:data:`COLUMNS`, manifest order then preset order): ``time_s`` (trapezoidal),
``single_time_s``, ``ratio`` = ``time_s / single_time_s``, ``concurrency`` (nozzles depositing,
time-weighted), ``perimeter_concurrency`` (:func:`~mnslice.analysis.stats.perimeter_concurrency`),
``time_<feature>_s`` per :data:`~mnslice.features.PLANNED_FEATURES` name (``time_other_s``: moves
of no feature, e.g. the start G-code), the deposition figures ``outside_share``,
``coverage_min``, ``overlap_max``, ``flow_error_max`` and ``slice_s`` (seconds to slice, plan
and write the preset's program: the only figure that depends on the run).

Resume: each program's result is kept in ``parts.json`` under a content hash of the part
file's bytes, the manifest entry's slicing fields, the validated config and the mnslice
version (:func:`program_key`); a run computes only the programs whose hash is not there.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal, Sequence

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import ConfigError, MnsliceError

ROOT = Path(__file__).resolve().parents[2]
MANIFEST = ROOT / "benchmarks" / "parts.toml"
PRESETS = tuple(ROOT / "configs" / f"{p}.toml" for p in ("linear2", "triangle3", "square4"))
CACHE_NAME = "parts.json"
OUTPUTS = ("parts.csv", "parts.md", "parts.png")
DEPOSITION = ("outside_share", "coverage_min", "overlap_max", "flow_error_max")


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def _feature_columns() -> dict[str, str]:
    from mnslice.features import PLANNED_FEATURES

    cols = {f: f"time_{_slug(f)}_s" for f in PLANNED_FEATURES}
    cols["none"] = "time_other_s"
    return cols


FEATURE_COLUMNS = _feature_columns()
COLUMNS = ("part", "preset", "time_s", "single_time_s", "ratio", "concurrency", "perimeter_concurrency",
           *FEATURE_COLUMNS.values(), *DEPOSITION, "slice_s")


class PartEntry(BaseModel):
    """One ``[[part]]`` of the manifest."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1)
    path: str = Field(min_length=1)
    units: Literal["mm", "inch"] = "mm"
    scale: float = Field(default=1.0, gt=0)
    rotate: float = 0.0
    orient: Literal["keep", "auto", "flat"] | None = None   # None: the study's (--orient, else keep)
    group: str = ""
    note: str = ""

    def slicing_fields(self) -> dict:
        """What the program depends on (not the name, group or note)."""
        return {"units": self.units, "scale": self.scale, "rotate": self.rotate}


class _Manifest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    part: list[PartEntry] = Field(min_length=1)


@dataclass(frozen=True)
class Part:
    entry: PartEntry
    path: Path           # resolved against the manifest's folder
    sha256: str | None   # of the file's bytes; None: the file is missing


def load_manifest(path: str | Path) -> list[Part]:
    """The manifest's parts in order; each ``path`` is taken relative to the manifest's folder."""
    import tomllib

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--manifest: file not found: {p}")
    try:
        doc = _Manifest.model_validate(tomllib.loads(p.read_text(encoding="utf-8")))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"invalid manifest {p}: not valid TOML ({err})") from None
    except ValidationError as err:
        e = err.errors()[0]
        where = ".".join(str(x) for x in e["loc"])
        raise ConfigError(f"invalid manifest {p}: {where}: {e['msg']}") from None
    names = [e.name for e in doc.part]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"invalid manifest {p}: two parts are named {dup[0]!r}")
    parts = []
    for e in doc.part:
        f = (p.parent / e.path).resolve()
        digest = hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else None
        parts.append(Part(e, f, digest))
    return parts


def single_config(cfg):
    """``cfg`` with its head replaced by one nozzle: machine and print settings identical."""
    from .config import one_nozzle_config

    return one_nozzle_config(cfg)


def _config_text(cfg) -> str:
    return json.dumps(cfg.model_dump(mode="json"), sort_keys=True)


def program_key(part: Part, config_text: str, mesh_check: bool) -> str:
    """Content hash of one program's inputs: part bytes, entry, config, check, mnslice version."""
    from . import __version__

    doc = {"part": part.sha256, "entry": part.entry.slicing_fields(), "config": config_text,
           "mesh_check": mesh_check, "version": __version__}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class ProgramJob:
    """One program to slice and read back (picklable: runs in a worker process)."""

    key: str
    part_path: str
    units: str
    scale: float
    rotate: float
    config_text: str     # JSON of the validated config
    mesh_check: bool     # run the deposition check (the presets' programs)


def run_program(job: ProgramJob) -> dict:
    """Slice, read back and summarise one program; never raises (a failure is ``error``)."""
    from .batch import one_line
    from .config import config_from_dict
    from .gcode.reader import read_program
    from .analysis.stats import summarize
    from .pipeline import slice_to_text

    res: dict = {"key": job.key}
    try:
        cfg = config_from_dict(json.loads(job.config_text))
        t0 = time.perf_counter()
        text, layers, _ = slice_to_text(job.part_path, cfg, units=job.units, scale=job.scale,
                                        rotate_deg=job.rotate)
        slice_s = time.perf_counter() - t0
        prog = read_program(Path(job.part_path).stem + ".gcode", text=text)
        stats = summarize(prog.header.source, mesh=job.part_path if job.mesh_check else None,
                          machine=cfg.machine, program=prog)
    except Exception as err:  # noqa: BLE001  a failing part is a note, the study goes on
        res.update(error=one_line(err), cache=isinstance(err, MnsliceError))
        return res
    res.update({k: stats.get(k) for k in ("time_s", "concurrency", "perimeter_concurrency", *DEPOSITION)})
    res.update(layers=layers, time_by_feature_s=stats["time_by_feature_s"], slice_s=round(slice_s, 2),
               cache=True)
    return res


@dataclass(frozen=True)
class Pair:
    """One row to be: a part with a preset, its program's key and its single-nozzle twin's."""

    part: Part
    preset: str
    key: str
    single_key: str


def oriented_config(cfg, orient: str | None):
    """``cfg`` with ``[print] orient`` set (unchanged for None)."""
    if orient is None:
        return cfg
    return cfg.model_copy(update={"print": cfg.print.model_copy(update={"orient": orient})})


def plan_study(parts: Sequence[Part], presets: Sequence[tuple[str, object]],
               orient: str | None = None) -> tuple[list[Pair], dict[str, ProgramJob]]:
    """The rows to fill and the distinct programs they need (by key, first use first).
    ``orient``: every part's orientation mode unless its entry names one (both programs of a
    row, so each head prints the part the way that is fastest for it under ``auto``)."""
    pairs, programs = [], {}
    for part in parts:
        if part.sha256 is None:
            continue
        e = part.entry
        for name, preset in presets:
            cfg = oriented_config(preset, e.orient or orient)
            keys = []
            for c, check in ((cfg, True), (single_config(cfg), False)):
                text = _config_text(c)
                k = program_key(part, text, check)
                programs.setdefault(k, ProgramJob(k, str(part.path), e.units, e.scale, e.rotate, text, check))
                keys.append(k)
            pairs.append(Pair(part, name, *keys))
    return pairs, programs


def _r(v, nd: int):
    return None if v is None else round(float(v), nd)


def make_row(pair: Pair, res: dict, single: dict) -> dict:
    t, ts = _r(res["time_s"], 3), _r(single["time_s"], 3)
    row = {"part": pair.part.entry.name, "preset": pair.preset, "time_s": t, "single_time_s": ts,
           "ratio": round(t / ts, 6) if ts else None,
           "concurrency": _r(res["concurrency"], 4),
           "perimeter_concurrency": _r(res["perimeter_concurrency"], 4),
           "slice_s": res["slice_s"]}
    row.update({c: 0.0 for c in FEATURE_COLUMNS.values()})
    for feature, s in res["time_by_feature_s"].items():
        col = FEATURE_COLUMNS.get(feature, "time_other_s")
        row[col] = round(row[col] + s, 3)
    row.update({k: _r(res[k], 6) for k in DEPOSITION})
    return row


def collect_rows(parts: Sequence[Part], pairs: Sequence[Pair], results: dict) -> tuple[list[dict], list[tuple[str, str]]]:
    """Rows in manifest then preset order, and ``(part, note)`` for everything left out."""
    notes = [(p.entry.name, f"file not found: {p.entry.path}") for p in parts if p.sha256 is None]
    rows = []
    for pair in pairs:
        res, single = results[pair.key], results[pair.single_key]
        err = res.get("error") or single.get("error")
        if err:
            notes.append((pair.part.entry.name, f"{pair.preset}: failed: {err}"))
        else:
            rows.append(make_row(pair, res, single))
    order = {p.entry.name: i for i, p in enumerate(parts)}
    notes.sort(key=lambda n: order[n[0]])
    return rows, notes


def geometric_mean(values: Sequence[float]) -> float:
    vals = [v for v in values if v is not None and v > 0]
    return math.exp(sum(math.log(v) for v in vals) / len(vals)) if vals else math.nan


def _pct(v) -> str:
    return "" if v is None else f"{100 * v:.2f}"


def _f(v, fmt: str = ".3f") -> str:
    return "" if v is None else format(v, fmt)


def markdown(parts: Sequence[Part], presets: Sequence[str], rows: Sequence[dict],
             notes: Sequence[tuple[str, str]]) -> str:
    """The parts, then a table per preset (geometric mean of the ratios last), then the notes."""
    lines = ["# Real-part study (`mnslice bench parts`)", "",
             "Each part sliced with the preset and with its one-nozzle twin (same config, one "
             "nozzle: identical print settings); times trapezoidal, read back from the programs. "
             "ratio = time / one-nozzle time (below 1: faster). Concurrency: nozzles depositing, "
             "time-weighted; perimeter concurrency: length laid by all nozzles on perimeter moves / "
             "length the head travels on them. Deposition check against the part's mesh "
             "(`mnslice simulate --mesh`), in %.", "",
             "| part | group | file | units | scale | rotate | note |", "|---|---|---|---|---:|---:|---|"]
    for p in parts:
        e = p.entry
        lines.append(f"| {e.name} | {e.group} | `{Path(e.path).name}` | {e.units} | {e.scale:g} | "
                     f"{e.rotate:g} | {e.note} |")
    groups = sorted({p.entry.group for p in parts})
    group_of = {p.entry.name: p.entry.group for p in parts}
    for preset in presets:
        rs = [r for r in rows if r["preset"] == preset]
        lines += ["", f"## {preset}", "",
                  "| part | time (min) | single (min) | ratio | concurrency | perimeter conc. | "
                  "outside | coverage min | overlap max | flow error max |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rs:
            lines.append(f"| {r['part']} | {r['time_s'] / 60:.2f} | {r['single_time_s'] / 60:.2f} | "
                         f"{_f(r['ratio'])} | {_f(r['concurrency'])} | {_f(r['perimeter_concurrency'])} | "
                         f"{_pct(r['outside_share'])} | {_pct(r['coverage_min'])} | "
                         f"{_pct(r['overlap_max'])} | {_pct(r['flow_error_max'])} |")
        if len(groups) > 1:
            for g in groups:
                gm = geometric_mean([r["ratio"] for r in rs if group_of[r["part"]] == g])
                lines.append(f"| geometric mean, {g or 'no group'} |  |  | {gm:.3f} |  |  |  |  |  |  |")
        gm = geometric_mean([r["ratio"] for r in rs])
        lines.append(f"| **geometric mean** |  |  | **{gm:.3f}** |  |  |  |  |  |  |")
    if notes:
        lines += ["", "## Left out", ""] + [f"- {name}: {note}" for name, note in notes]
    return "\n".join(lines) + "\n"


def write_plot(path: Path, presets: Sequence[str], rows: Sequence[dict]) -> Path:
    """Ratio per part (bars, one colour per preset), each preset's geometric mean dashed."""
    from .studyio import new_figure, write_png

    parts = list(dict.fromkeys(r["part"] for r in rows))
    fig = new_figure(max(6.0, 0.6 * len(parts) + 2.0), 4.8)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(len(presets), 1)
    for i, preset in enumerate(presets):
        by = {r["part"]: r["ratio"] for r in rows if r["preset"] == preset}
        xs = [j + (i - (len(presets) - 1) / 2) * width for j, p in enumerate(parts) if p in by]
        bars = ax.bar(xs, [by[p] for p in parts if p in by], width, label=preset)
        gm = geometric_mean(list(by.values()))
        if not math.isnan(gm):
            ax.axhline(gm, ls="--", lw=1, color=bars.patches[0].get_facecolor(), alpha=0.8)
    ax.axhline(1.0, color="black", lw=0.8)
    ax.set_xticks(range(len(parts)), parts, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("print time / one-nozzle time")
    ax.set_title("Real parts: time ratio to one nozzle (dashed: geometric mean)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return write_png(path, fig)


def read_cache(path: Path) -> dict:
    """``{key: result}`` from ``parts.json`` (empty when absent or unreadable)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return dict(doc["programs"])
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def write_cache(path: Path, results: dict, keys: Sequence[str]) -> None:
    from .studyio import write_if_changed

    kept = {k: results[k] for k in sorted(keys) if k in results and results[k].get("cache")}
    write_if_changed(path, json.dumps({"programs": kept}, indent=1, sort_keys=True) + "\n")


def load_presets(configs: Sequence[str | Path]) -> list[tuple[str, object]]:
    from .config import load_config

    presets = [(Path(c).stem, load_config(c)) for c in configs]
    stems = [s for s, _ in presets]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise ConfigError(f"--config: two presets share the name {dup[0]!r}")
    return presets


def _cost(job: ProgramJob) -> float:
    try:
        return Path(job.part_path).stat().st_size * job.scale ** 2
    except OSError:
        return 0.0


@dataclass(frozen=True)
class StudyPlan:
    parts: list[Part]
    presets: list[tuple[str, object]]   # (name, Config)
    pairs: list[Pair]
    programs: dict[str, ProgramJob]     # by key


def prepare_study(manifest: str | Path = MANIFEST, configs: Sequence[str | Path] = PRESETS,
                  orient: str | None = None) -> StudyPlan:
    """Read the manifest and the presets (every input error is raised here, before any work);
    ``orient``: see :func:`plan_study`."""
    parts = load_manifest(manifest)
    presets = load_presets(configs)
    return StudyPlan(parts, presets, *plan_study(parts, presets, orient))


def run_plan(plan: StudyPlan, out_dir: str | Path, *, jobs: int | None = None, force: bool = False,
             on_start: Callable[[int], None] | None = None,
             on_done: Callable[[dict], None] | None = None) -> tuple[list[dict], list[tuple[str, str]]]:
    """Run (or resume) the study; writes ``parts.csv``, ``parts.md``, ``parts.png`` and ``parts.json``.

    Returns the rows and the ``(part, note)`` of everything left out.
    """
    from .batch import run_local
    from .studyio import write_csv, write_if_changed

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache_path = out / CACHE_NAME
    results = {} if force else {k: v for k, v in read_cache(cache_path).items() if k in plan.programs}
    todo = sorted((j for k, j in plan.programs.items() if k not in results), key=lambda j: -_cost(j))
    if on_start:
        on_start(len(todo))

    def done(res: dict) -> None:
        results[res["key"]] = res
        write_cache(cache_path, results, list(plan.programs))
        if on_done:
            on_done(res)

    run_local(todo, jobs, on_done=done, func=run_program)
    write_cache(cache_path, results, list(plan.programs))
    rows, notes = collect_rows(plan.parts, plan.pairs, results)
    names = [s for s, _ in plan.presets]
    write_csv(out / "parts.csv", rows, COLUMNS)
    write_if_changed(out / "parts.md", markdown(plan.parts, names, rows, notes))
    write_plot(out / "parts.png", names, rows)
    return rows, notes


def run_study(out_dir: str | Path, *, manifest: str | Path = MANIFEST,
              configs: Sequence[str | Path] = PRESETS, **options) -> tuple[list[dict], list[tuple[str, str]]]:
    """:func:`prepare_study` then :func:`run_plan` (``options``: ``jobs``, ``force``, callbacks)."""
    return run_plan(prepare_study(manifest, configs), out_dir, **options)


__all__ = ["COLUMNS", "MANIFEST", "PRESETS", "load_manifest", "single_config", "program_key",
           "run_program", "prepare_study", "run_plan", "run_study", "geometric_mean", "markdown"]

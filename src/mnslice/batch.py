"""Batch slicing: every part x every config, in worker processes or on a Dask cluster.

:func:`plan_jobs` expands the inputs (files, folders, globs) into :class:`Job` s,
:func:`run_job` is the one picklable job function (local pool and Dask run the same code; it
never raises: failures become rows), :func:`run_jobs` runs them and :func:`finish_rows`
orders the rows and adds the speed-up against the single-nozzle baseline.
:func:`write_summary` writes ``summary.csv`` and ``summary.json``.

Row keys (:data:`COLUMNS`): ``part, config, status`` (``ok`` / ``failed`` / ``skipped``),
``nozzles, layers, rip, filament_mm`` (per nozzle; ``a;b;c`` in the CSV, a list in the JSON),
``time_s`` (trapezoidal), ``time_naive_s`` (distance / feed), ``speedup`` and
``speedup_naive`` (baseline time / this time, same part), ``output``, ``error`` (one line),
``input_sha256`` (:func:`input_digest`: what the output is made from) and ``wall_s`` (seconds
the job took: the only field that depends on the run).

An output is up to date (``skipped``) when it exists and the summary of the batch that wrote it
(or, after an interrupted batch, its progress log) records the digest its inputs have now: a
part replaced by another mesh is re-sliced whatever the files' modification times.
"""

from __future__ import annotations

import glob
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

from . import __version__
from .config import Config, load_config
from .errors import ConfigError, MnsliceError
from .files import all_or_nothing, check_outputs, make_folder, write_text_atomically
from .studyio import csv_text

MESH_SUFFIXES = (".stl", ".obj", ".3mf")
COLUMNS = ("part", "config", "status", "nozzles", "layers", "rip", "filament_mm", "time_s",
           "time_naive_s", "speedup", "speedup_naive", "output", "error", "input_sha256", "wall_s")
#: fields that depend on the run (timing of the batch itself), not on the G-code
RUN_FIELDS = ("wall_s",)
SUMMARY_FILES = ("summary.csv", "summary.json")
#: one JSON row per finished job, appended as they finish; removed once the summary is written
PROGRESS_LOG = ".summary.progress.jsonl"


@dataclass(frozen=True)
class Job:
    part: str            # as the user named it (shown in the summary)
    part_path: str       # absolute
    config: str          # config stem (shown in the summary)
    config_path: str     # absolute
    config_index: int    # position among the --config options (row order)
    output: str          # as shown in the summary
    output_path: str     # absolute
    scale: float = 1.0
    units: str = "mm"
    force: bool = False
    orient: str | None = None   # --orient: overrides the config's [print] orient
    recorded_sha256: str = ""   # input digest recorded for the existing output ("" = none)


def one_line(err: BaseException) -> str:
    """The message of ``err`` on one line (internal errors name their type)."""
    text = str(err) if isinstance(err, MnsliceError) else f"internal error ({type(err).__name__}: {err})"
    return " ".join(text.split()) or type(err).__name__


def _is_mesh(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in MESH_SUFFIXES


def expand_inputs(inputs: Iterable[str | Path]) -> list[Path]:
    """Files as given, meshes inside folders (sorted), glob matches; duplicates dropped.

    Raises :class:`ConfigError` for an input that is neither a file, a folder nor a glob with
    a match, and when nothing at all is found.
    """
    found: list[Path] = []
    for item in inputs:
        s = str(item)
        p = Path(s)
        if p.is_dir():
            found.extend(sorted((q for q in p.iterdir() if _is_mesh(q)), key=lambda q: (q.name.lower(), q.name)))
        elif p.is_file():
            found.append(p)
        elif glob.has_magic(s):
            hits = sorted(Path(h) for h in glob.glob(s, recursive=True))
            hits = [h for h in hits if _is_mesh(h)]
            if not hits:
                raise ConfigError(f"no mesh matches {s!r}")
            found.extend(hits)
        else:
            raise ConfigError(f"input not found: {s}")
    seen: set[str] = set()
    out: list[Path] = []
    for p in found:
        key = str(p.resolve())
        if key not in seen:
            seen.add(key)
            out.append(p)
    if not out:
        raise ConfigError("no mesh files found in the inputs")
    return out


def plan_jobs(inputs: Iterable[str | Path], configs: Sequence[str | Path], out_dir: str | Path, *,
              scale: float = 1.0, units: str = "mm", force: bool = False,
              recorded: dict[str, str] | None = None, orient: str | None = None) -> list[Job]:
    """One job per part and config, sorted by part (name, then path) then config order.

    Every config is loaded here so that a bad one is an error before any work starts, and no
    output (or summary) may be the same file as a part or a config. ``recorded``: output file
    name -> the input digest recorded for it (:func:`recorded_digests`).
    """
    if not configs:
        raise ConfigError("--config: at least one config is needed")
    if scale <= 0:
        raise ConfigError("--scale: must be > 0")
    out_dir = Path(out_dir)
    cfg_paths = [Path(c) for c in configs]
    for c in cfg_paths:
        load_config(c)
    stems = [c.stem for c in cfg_paths]
    if len(set(stems)) != len(stems):
        raise ConfigError("--config: two configs have the same file name stem "
                          f"({', '.join(stems)}); output names would collide")
    parts = sorted(expand_inputs(inputs), key=lambda p: (p.name.lower(), str(p)))
    pstems = [p.stem for p in parts]
    dup = sorted({s for s in pstems if pstems.count(s) > 1})
    if dup:
        raise ConfigError(f"two parts share the name {dup[0]!r}; output names would collide")
    jobs = []
    for p in parts:
        for i, c in enumerate(cfg_paths):
            name = f"{p.stem}__{c.stem}.gcode"
            jobs.append(Job(part=str(p), part_path=str(p.resolve()), config=c.stem,
                            config_path=str(c.resolve()), config_index=i,
                            output=str(out_dir / name), output_path=str((out_dir / name).resolve()),
                            scale=float(scale), units=units, force=force, orient=orient,
                            recorded_sha256=(recorded or {}).get(name, "")))
    check_outputs([*(("output", j.output) for j in jobs), *(("summary", out_dir / f) for f in SUMMARY_FILES)],
                  [*(("part", p) for p in parts), *(("config", c) for c in cfg_paths)])
    return jobs


def input_digest(job: Job, cfg: Config) -> str:
    """sha256 of what ``job``'s output is made from: the part file's bytes and name, the config's
    canonical content (every value, defaults included), ``--scale``/``--units`` and the mnslice
    version."""
    try:
        with open(job.part_path, "rb") as fh:
            digest = hashlib.file_digest(fh, "sha256")
    except OSError as err:
        raise MnsliceError(f"cannot read {job.part}: {err.strerror or err}") from None
    recipe = {"part": Path(job.part_path).name, "config": cfg.model_dump(mode="json"),
              "scale": job.scale, "units": job.units, "mnslice": __version__}
    digest.update(json.dumps(recipe, sort_keys=True).encode())
    return digest.hexdigest()


def _up_to_date(job: Job, digest: str) -> bool:
    return not job.force and digest == job.recorded_sha256 and Path(job.output_path).is_file()


def _text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return ""


def _json(text: str):
    try:
        return json.loads(text)
    except ValueError:  # missing, edited by hand, or the torn last line of an interrupted batch
        return None


def recorded_digests(out_dir: str | Path) -> dict[str, str]:
    """Output file name -> input digest, for the outputs that ``summary.json`` in ``out_dir``
    and then the progress log of an interrupted batch record as sliced or up to date."""
    out_dir = Path(out_dir)
    summary = _json(_text(out_dir / "summary.json"))
    rows = summary.get("rows") if isinstance(summary, dict) else None
    rows = (rows if isinstance(rows, list) else []) + [_json(line) for line in
                                                        _text(out_dir / PROGRESS_LOG).splitlines()]
    return {Path(r["output"]).name: r["input_sha256"] for r in rows
            if isinstance(r, dict) and r.get("status") in ("ok", "skipped")
            and isinstance(r.get("output"), str) and isinstance(r.get("input_sha256"), str)}


def _stats_fields(stats: dict) -> dict:
    return {
        "nozzles": stats.get("nozzles"),
        "layers": stats.get("layers"),
        "rip": stats.get("rip"),
        "filament_mm": [round(float(v), 4) for v in stats.get("filament_mm", [])],
        "time_s": stats.get("time_s"),
        "time_naive_s": stats.get("time_naive_s"),
    }


def empty_row(job: Job) -> dict:
    row = {k: None for k in COLUMNS}
    row.update(part=job.part, config=job.config, output=job.output, filament_mm=[], error="")
    return row


def run_job(job: Job) -> dict:
    """Slice one part with one config (or re-read an up-to-date output); never raises."""
    from mnslice.analysis.stats import summarize

    t0 = time.perf_counter()
    row = empty_row(job)
    try:
        cfg = load_config(job.config_path, {"print": {"orient": job.orient}})
        row["input_sha256"] = digest = input_digest(job, cfg)
        if _up_to_date(job, digest):
            stats = summarize(job.output_path, machine=cfg.machine)
            row["status"] = "skipped"
        else:
            from .pipeline import slice_file

            res = slice_file(job.part_path, cfg, job.output_path, units=job.units, scale=job.scale)
            stats = res.stats
            row["status"] = "ok"
        row.update(_stats_fields(stats))
    except Exception as err:  # noqa: BLE001  a failing part is a row, the batch goes on
        row.update(status="failed", error=one_line(err))
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row


def _temp_files(jobs: Sequence[Job]) -> list[Path]:
    out = []
    for j in jobs:
        p = Path(j.output_path)
        out.extend(p.parent.glob(f".{glob.escape(p.name)}.*.tmp"))
    return out


def remove_temp_files(jobs: Sequence[Job]) -> int:
    """Delete left-over atomic-write temp files of ``jobs``; returns how many."""
    n = 0
    for t in _temp_files(jobs):
        try:
            t.unlink()
            n += 1
        except FileNotFoundError:
            pass
    return n


def _mp_context():
    import multiprocessing as mp
    import threading

    # fork is cheapest (workers inherit the imported modules) but unsafe once threads run
    if threading.active_count() == 1 and "fork" in mp.get_all_start_methods():
        return mp.get_context("fork")
    ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
    if ctx.get_start_method() == "forkserver":
        ctx.set_forkserver_preload(["mnslice.pipeline", "mnslice.batch", "mnslice.analysis.stats"])
    return ctx


def run_local(jobs: Sequence[Job], workers: int | None = None,
              on_done: Callable[[dict], None] | None = None, func: Callable = run_job) -> list:
    """Run ``func`` over ``jobs`` in a process pool; results in job order.

    On any interruption (Ctrl-C) the workers are terminated, pending jobs cancelled and the
    temp files of half-written outputs deleted before the exception propagates.
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed

    if not jobs:
        return []
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context())
    results: list = [None] * len(jobs)
    try:
        futs = {pool.submit(func, j): i for i, j in enumerate(jobs)}
        for fut in as_completed(futs):
            res = fut.result()
            results[futs[fut]] = res
            if on_done:
                on_done(res)
    except BaseException:
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)
        if func is run_job:
            remove_temp_files(jobs)
        raise
    pool.shutdown(wait=True)
    return results


def run_dask(jobs: Sequence[Job], address: str, on_done: Callable[[dict], None] | None = None,
             func: Callable = run_job) -> list:
    """Run ``func`` over ``jobs`` on the Dask cluster at ``address``; results in job order."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError:  # pragma: no cover
        raise ConfigError("--scheduler needs dask[distributed] (pip install 'mnslice[dask]')") from None
    if not jobs:
        return []
    try:
        client = Client(address, timeout="20s")
    except Exception as err:  # noqa: BLE001
        raise MnsliceError(f"--scheduler: cannot connect to {address}: {one_line(err)}") from None
    results: list = [None] * len(jobs)
    futs = []
    try:
        futs = client.map(func, list(jobs), pure=False)
        index = {f.key: i for i, f in enumerate(futs)}
        for fut in as_completed(futs):
            res = fut.result()
            results[index[fut.key]] = res
            if on_done:
                on_done(res)
    except BaseException:
        client.cancel(futs)
        if func is run_job:
            remove_temp_files(jobs)
        raise
    finally:
        client.close()
    return results


def finish_rows(rows: Sequence[dict], baseline: str | None) -> list[dict]:
    """Copies of ``rows`` (job order: part, then config) with ``speedup`` vs config ``baseline``."""
    rows = [dict(r) for r in rows]
    base = {}
    if baseline is not None:
        for r in rows:
            if r["config"] == baseline and r["status"] in ("ok", "skipped"):
                base[r["part"]] = r
    for r in rows:
        b = base.get(r["part"])
        for key, col in (("time_s", "speedup"), ("time_naive_s", "speedup_naive")):
            r[col] = None
            if b is not None and r["status"] != "failed" and r.get(key) and b.get(key):
                r[col] = round(b[key] / r[key], 4)
    return rows


def _csv_value(v) -> str:
    if v is None:
        return ""
    if isinstance(v, list):
        return ";".join(f"{x:.4f}" for x in v)
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(round(v, 6))
    return str(v)


def rows_to_csv(rows: Sequence[dict]) -> str:
    return csv_text(rows, COLUMNS, _csv_value)


def write_summary(out_dir: str | Path, rows: Sequence[dict], meta: dict | None = None) -> tuple[Path, Path]:
    """``summary.csv`` and ``summary.json`` (``{"meta": ..., "rows": [...]}``), written atomically
    (both or neither); the progress log is removed after."""
    out_dir = Path(out_dir)
    doc = {"meta": meta or {}, "columns": list(COLUMNS), "rows": list(rows)}
    with all_or_nothing():
        c = write_text_atomically(out_dir / "summary.csv", rows_to_csv(rows))
        j = write_text_atomically(out_dir / "summary.json", json.dumps(doc, indent=1) + "\n")
    (out_dir / PROGRESS_LOG).unlink(missing_ok=True)
    return c, j


def _log_progress(out_dir: Path, row: dict) -> None:
    """Append a finished job's row to the progress log (what an interrupted batch resumes from)."""
    with open(out_dir / PROGRESS_LOG, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(row) + "\n")


def choose_baseline(configs: Sequence[str | Path], baseline: str | Path | None) -> tuple[list[Path], str | None]:
    """The config list (``baseline`` appended when not among them) and the baseline stem.

    Without ``baseline`` the first config whose head has one nozzle is the baseline (or none).
    """
    cfgs = [Path(c) for c in configs]
    if baseline is not None:
        b = Path(baseline)
        load_config(b)
        if b.resolve() not in [c.resolve() for c in cfgs]:
            cfgs.append(b)
        return cfgs, b.stem
    for c in cfgs:
        if load_config(c).head.nozzles == 1:
            return cfgs, c.stem
    return cfgs, None


def job_cost(job: Job) -> float:
    """A rough cost estimate to start the big jobs first (mesh file size x scale^2)."""
    try:
        size = Path(job.part_path).stat().st_size
    except OSError:
        size = 0
    return size * job.scale ** 2


def run_unordered(job_list: Sequence[Job], *, jobs: int | None = None, scheduler: str | None = None,
                  on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Run the jobs biggest first (better load balance); rows come back in ``job_list`` order."""
    order = sorted(range(len(job_list)), key=lambda i: (-job_cost(job_list[i]), i))
    todo = [job_list[i] for i in order]
    if scheduler:
        res = run_dask(todo, scheduler, on_done=on_done)
    else:
        res = run_local(todo, jobs, on_done=on_done)
    rows: list = [None] * len(job_list)
    for k, i in enumerate(order):
        rows[i] = res[k]
    return rows


def run_batch(inputs, configs, out_dir, *, jobs: int | None = None, force: bool = False,
              scheduler: str | None = None, baseline=None, scale: float = 1.0, units: str = "mm",
              orient: str | None = None, on_start: Callable[[int], None] | None = None,
              on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Plan, run, order and summarise a batch; returns the rows (also in ``out_dir``)."""
    out_dir = Path(out_dir)
    cfgs, base = choose_baseline(configs, baseline)
    job_list = plan_jobs(inputs, cfgs, out_dir, scale=scale, units=units, force=force,
                         recorded=recorded_digests(out_dir), orient=orient)
    make_folder(out_dir)
    if on_start:
        on_start(len(job_list))

    def done(row: dict) -> None:
        _log_progress(out_dir, row)
        if on_done:
            on_done(row)

    t0 = time.perf_counter()
    rows = run_unordered(job_list, jobs=jobs, scheduler=scheduler, on_done=done)
    wall = time.perf_counter() - t0
    rows = finish_rows(rows, base)
    meta = {"baseline": base, "configs": [c.stem for c in cfgs], "jobs": len(job_list),
            "workers": None if scheduler else max(1, min(jobs or os.cpu_count() or 1, len(job_list))),
            "scheduler": scheduler, "wall_s": round(wall, 3),
            "failed": sum(r["status"] == "failed" for r in rows),
            "skipped": sum(r["status"] == "skipped" for r in rows)}
    write_summary(out_dir, rows, meta)
    return rows


__all__ = ["Job", "COLUMNS", "RUN_FIELDS", "expand_inputs", "plan_jobs", "run_job", "run_local",
           "run_dask", "run_unordered", "finish_rows", "write_summary", "run_batch", "choose_baseline"]

"""The whole job, STL -> G-code file, as one function the CLI, batch and benchmarks share.

mesh -> layers (slicer) -> per layer: regions -> passes (planner) -> toolpath (``planner.emit``)
-> the cross-layer step (``planner.crosslayer.unwind``) -> the limit checks (``planner.limits``)
-> text (``gcode.writer``). Layers are planned and written in chunks of consecutive layers by
``jobs`` processes: this one and forked children that inherit the sliced layers (nothing is
pickled on the way in). Each process takes the next unplanned chunk until none is left,
reports its layers' first and last U, gets back where each of its chunks starts, unwinds,
checks and writes them and sends back the text. A layer's toolpath depends only on its
regions and its text only on its toolpath and the platform angle the previous layers leave,
so the program is byte-identical for any ``jobs``.
"""

from __future__ import annotations

import gc
import math
import multiprocessing
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from .config import Config
from .errors import MnsliceError, PlanError


@dataclass
class SliceResult:
    output: Path
    layers: int
    nozzles: int
    warnings: list[str] = field(default_factory=list)
    stats: dict = field(default_factory=dict)   # from reading the written program back
    preview: Path | None = None                  # the preview PNG, when one was asked for


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


CHUNKS_PER_PROCESS = 24  # taken in turn by whichever process is free: costly stretches are shared


def _chunks(layers, count: int) -> list[tuple[int, int]]:
    """``count`` contiguous ``[lo, hi)`` layer ranges of about equal section size."""
    import numpy as np
    import shapely

    n = len(layers)
    count = max(1, min(count, n // 2))
    if count == 1:
        return [(0, n)]
    cost = np.array([shapely.get_num_coordinates(la.region) for la in layers], float) + 200.0
    cum = np.cumsum(cost)
    cuts = np.searchsorted(cum, cum[-1] * np.arange(1, count) / count)
    bounds = np.unique(np.r_[0, np.clip(cuts, 1, n - 1), n])
    return list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))


def _plan_chunk(layers, lo: int, hi: int, cfg: Config, chooser):
    """The chosen plan of each layer ``lo..hi-1`` (``planner.choose.LayerChoice``)."""
    from mnslice.slicer.regions import make_regions

    own = getattr(layers, "choose_chunk", None)
    if own is not None:  # layers recovered from another slicer's program (mnslice.convert)
        return own(lo, hi, chooser)
    return [chooser.choose(reg) for reg in make_regions(layers, cfg.print, lo, hi)]


def _write_chunk(toolpaths, cfg: Config) -> tuple[str, str | None]:
    """Consecutive, already unwound layers' text, and their first limit violation (then no
    text)."""
    from mnslice.gcode.writer import layers_text
    from mnslice.planner.limits import limit_violation

    violation = limit_violation(toolpaths, cfg.machine, cfg.head.offset_array())
    return ("" if violation else layers_text(toolpaths)), violation


def _end_point(toolpaths) -> tuple[float, float, float]:
    """Nozzle 1's X, Y, Z after the last of these layers (own frame; NaN where unknown)."""
    import numpy as np

    for tp in reversed(toolpaths):
        if len(tp) and not np.isnan(tp.xy[-1]).any():
            return float(tp.xy[-1, 0]), float(tp.xy[-1, 1]), float(tp.print_z)
    return (float("nan"),) * 3


def _written_times(toolpaths, cfg: Config, u0: float, before: tuple[float, float, float]) -> list[float]:
    """Seconds of each of these consecutive, already unwound layers in the program, from the
    platform at ``u0`` and the head at ``before`` (X, Y, Z), each layer its own look-ahead
    segment (so a layer's time does not depend on where the program's chunks are cut)."""
    import numpy as np

    from mnslice.planner.rowtime import moves_time, toolpath_moves, written_limits

    start = np.array([*before, u0], float)
    mv = toolpath_moves(toolpaths, np.round(start, 3), 0.0, stops=True)
    t = moves_time(mv, written_limits(cfg)) - mv.dwell  # the stops between layers are not written
    return np.bincount(mv.layer, weights=t, minlength=len(toolpaths)).tolist()


class _Share:
    """The chunks one process plans and writes: it takes the next unplanned chunk from the
    shared ``counter`` until none is left (the text does not depend on who writes a chunk)."""

    def __init__(self, layers, chunks: list[tuple[int, int]], counter, cfg: Config,
                 progress: Callable[[str, int, int], None] | None = None,
                 one_nozzle_only: bool = False):
        from mnslice.planner.choose import LayerChooser
        from mnslice.planner.crosslayer import layer_u_ends

        chooser = LayerChooser(cfg, one_nozzle_only)  # one per process: its planners cache
        self.cfg = cfg
        self.timed = chooser.choosing and not one_nozzle_only
        self.toolpaths: dict[int, list] = {}
        self.single_s: dict[int, list[float]] = {}
        self.singles: dict[int, list] = {}
        self.pruned: dict[int, list[bool]] = {}
        while True:
            with counter.get_lock():
                c = counter.value
                counter.value += 1
            if c >= len(chunks):
                break
            choices = _plan_chunk(layers, *chunks[c], cfg, chooser)
            self.toolpaths[c] = [ch.toolpath for ch in choices]
            self.single_s[c] = [ch.single_s for ch in choices]
            if self.timed:  # the one-nozzle program, as written (a pruned layer: the chosen)
                self.singles[c] = [ch.toolpath if ch.single is None else ch.single for ch in choices]
                self.pruned[c] = [ch.single is None for ch in choices]
            if progress:  # chunks taken so far, by every process: a fair measure of the whole
                progress("planning", min(counter.value, len(chunks)), len(chunks))
        self.ids = sorted(self.toolpaths)
        self.ends = {c: (layer_u_ends(self.toolpaths[c]), _end_point(self.toolpaths[c]),
                         *((layer_u_ends(self.singles[c]), _end_point(self.singles[c]))
                           if self.timed else ((), (float("nan"),) * 3)))
                     for c in self.ids}

    def write(self, starts: dict[int, tuple]) -> dict[int, tuple[str, str | None, list, list]]:
        """Each chunk's text, first limit violation, and per layer its written time and its
        one-nozzle time (empty when not chosen among), from the U and head position it
        starts at."""
        from mnslice.planner.crosslayer import unwind

        out = {}
        for c in self.ids:
            u0, before, u0_single, before_single = starts[c]
            unwound = unwind(self.toolpaths[c], u0)
            text, violation = _write_chunk(unwound, self.cfg)
            timed = self.timed and not violation
            out[c] = (text, violation,
                      _written_times(unwound, self.cfg, u0, before) if timed else [],
                      self._single_times(c, u0_single, before_single) if timed else [])
        return out

    def _single_times(self, c: int, u0: float, before: tuple[float, float, float]) -> list[float]:
        """Per layer of chunk ``c``, its time in the one-nozzle program as written (from where
        that program's previous layer ends); a layer whose one-nozzle plan was pruned: its
        estimate (``LayerChoice.single_s``)."""
        from mnslice.planner.crosslayer import unwind

        written = _written_times(unwind(self.singles[c], u0), self.cfg, u0, before)
        return [s if pruned else w
                for pruned, w, s in zip(self.pruned[c], written, self.single_s[c])]


def _child(conn, layers, chunks, counter, cfg: Config, one_nozzle_only: bool) -> None:
    """Plan a share, report its layers' U ends, wait for the starting Us, send back the texts."""
    try:
        share = _Share(layers, chunks, counter, cfg, one_nozzle_only=one_nozzle_only)
        conn.send(("ends", share.ends))
        starts = conn.recv()
        conn.send(("text", share.write(starts)))
    except BaseException as err:  # noqa: BLE001 - everything goes back to the parent
        try:
            conn.send(("error", err))
        except Exception:  # noqa: BLE001 - an unpicklable error
            conn.send(("error", MnsliceError(f"internal error in a worker: {err!r}"[:300])))
    finally:
        conn.close()


def _receive(conn, expect: str):
    try:
        msg = conn.recv()
    except EOFError:
        raise MnsliceError("internal error: a slicing worker process died") from None
    if msg[0] == "error":
        raise msg[1]
    assert msg[0] == expect, msg[0]
    return msg[1]


def plan_and_write(layers, cfg: Config, jobs: int = 1,
                   progress: Callable[[str, int, int], None] | None = None) -> list[str]:
    """Regions, plans, toolpaths and G-code lines of every layer, in ``jobs`` processes (fork).

    Returns the layers' text as a list of line groups (join with newlines). Raises
    :class:`PlanError` for the first move (in program order) that breaks a machine limit.

    The whole-program guard (``fast`` multi-nozzle heads): each layer's plan was chosen by its
    own time (:mod:`mnslice.planner.choose`); when the written program, the layer changes
    included, still takes longer than the layers laid by nozzle 1 alone, every layer is
    planned again by nozzle 1 alone.
    """
    texts = _plan_and_write_once(layers, cfg, jobs, progress, one_nozzle_only=False)
    order = range(len(texts))  # exactly rounded sums in layer order: the same for any chunks
    written = math.fsum(t for c in order for t in texts[c][2])
    if written > math.fsum(t for c in order for t in texts[c][3]) > 0.0:
        texts = _plan_and_write_once(layers, cfg, jobs, progress, one_nozzle_only=True)
    first_violation = next((texts[c][1] for c in range(len(texts)) if texts[c][1]), None)
    if first_violation:
        raise PlanError(first_violation)
    return [texts[c][0] for c in range(len(texts))]


def _plan_and_write_once(layers, cfg: Config, jobs: int, progress, one_nozzle_only: bool) -> dict:
    """``{chunk: (text, violation, [written s], [one-nozzle s])}`` of every chunk."""
    import numpy as np

    from mnslice.planner.crosslayer import unwound_end

    if jobs > 1 and "fork" not in multiprocessing.get_all_start_methods():
        jobs = 1  # pragma: no cover - no fork on this platform
    chunks = _chunks(layers, jobs * CHUNKS_PER_PROCESS if jobs > 1 else 1)
    jobs = min(jobs, len(chunks))
    children = []
    ctx = multiprocessing.get_context("fork" if jobs > 1 else None)
    counter = ctx.Value("i", 0)
    if jobs > 1:
        gc.freeze()  # the children's collector leaves the inherited objects (and their pages) alone
    try:
        for _ in range(1, jobs):
            mine, theirs = ctx.Pipe()
            proc = ctx.Process(target=_child, daemon=True,
                               args=(theirs, layers, chunks, counter, cfg, one_nozzle_only))
            proc.start()
            theirs.close()
            children.append((proc, mine))
        share = _Share(layers, chunks, counter, cfg, progress, one_nozzle_only)
        ends = dict(share.ends)
        for _, conn in children:
            ends.update(_receive(conn, "ends"))
        if progress:
            progress("writing", len(chunks), len(chunks))
        starts, u, at, u_single, at_single = {}, 0.0, (float("nan"),) * 3, 0.0, (float("nan"),) * 3
        for c in range(len(chunks)):  # where each chunk starts: where the last one ends
            starts[c] = (u, at, u_single, at_single)
            u = unwound_end(ends[c][0], u)
            at = at if np.isnan(ends[c][1][0]) else ends[c][1]
            u_single = unwound_end(ends[c][2], u_single)
            at_single = at_single if np.isnan(ends[c][3][0]) else ends[c][3]
        for _, conn in children:
            conn.send(starts)
        gc.unfreeze()
        texts = share.write(starts)
        for _, conn in children:
            texts.update(_receive(conn, "text"))
    finally:
        gc.unfreeze()
        for proc, _ in children:
            proc.join(timeout=5)
            if proc.is_alive():  # pragma: no cover - only after an error
                proc.terminate()
    return texts


def write_toolpaths(toolpaths, cfg: Config, info) -> str:
    """The program of these layers' toolpaths (the platform starting at U = 0), ``info`` a
    :class:`mnslice.gcode.writer.ProgramInfo`; raises :class:`PlanError` on a limit."""
    from mnslice.gcode.writer import program_text
    from mnslice.planner.crosslayer import unwind

    text, violation = _write_chunk(unwind(toolpaths, 0.0), cfg)
    if violation:
        raise PlanError(violation)
    return program_text(cfg, info, [text] if toolpaths else [],
                        toolpaths[-1].print_z if toolpaths else 0.0)


def program_info(mesh_path: str | Path, part, units: str, scale: float, rotate_deg: float,
                 orient: str | None = None):
    """The header's description of the part (``ProgramInfo``); ``orient``: the orientation
    chosen by ``--orient auto|flat`` (an ``; mnslice:orient`` line; none for ``keep``)."""
    from mnslice.gcode.writer import ProgramInfo

    extra = {"units": units, "scale": f"{scale:g}", "rotate": f"{rotate_deg:g}"}
    if orient:
        extra["orient"] = orient
    return ProgramInfo(source=Path(mesh_path).name, transform=part.transform, extra=extra)


def part_to_text(part, mesh_path: str | Path, cfg: Config, *, units: str, scale: float,
                 rotate_deg: float, progress: Callable[[str, int, int], None] | None = None,
                 jobs: int = 1, orient: str | None = None):
    """Slice, plan and write a loaded part; returns ``(gcode_text, layers, warnings)``."""
    from mnslice.gcode.writer import program_text
    from mnslice.slicer.layers import slice_part
    from mnslice.slicer.regions import thin_feature_warning
    from mnslice.slicer.support import support_warning

    layers = slice_part(part, cfg.print)
    thin = thin_feature_warning(layers, cfg.print, Path(mesh_path).name)
    unsupported = support_warning(layers, cfg.print, Path(mesh_path).name)
    if progress:
        progress("sliced", len(layers), len(layers))
    from mnslice.planner.sizes import sized_layers  # nozzles of different sizes: their roles

    body = plan_and_write(sized_layers(layers, cfg), cfg, jobs, progress)
    info = program_info(mesh_path, part, units, scale, rotate_deg, orient)
    text = program_text(cfg, info, body, layers[-1].z if layers else 0.0)
    return text, len(layers), (list(part.warnings) + ([thin] if thin else [])
                               + ([unsupported] if unsupported else []))


def program_seconds(text: str, cfg: Config) -> float:
    """The trapezoidal estimate of a program's text (what ``simulate`` reports as its time)."""
    from mnslice.analysis.timing import estimate
    from mnslice.gcode.reader import read_program

    return estimate(read_program("<orient>", text=text), cfg.machine).total


def oriented_text(mesh_path: str | Path, cfg: Config, *, units: str, scale: float,
                  rotate_deg: float, progress: Callable[[str, int, int], None] | None = None,
                  jobs: int = 1, report: Callable[[str], None] | None = None):
    """``orient = flat | auto`` (:mod:`mnslice.slicer.orient`): the chosen orientation's
    ``(gcode_text, layers, warnings)``; ``report`` gets one line per candidate laid."""
    from mnslice.errors import MeshError
    from mnslice.slicer import orient
    from mnslice.slicer.mesh import load_part, reoriented

    mode = cfg.print.orient
    keep = load_part(mesh_path, units=units, scale=scale, rotate_deg=rotate_deg)
    candidates = orient.orientations(keep, cfg, rotate_deg, scale)
    chosen = (orient.flattest(candidates) if mode == "flat"
              else orient.to_time(candidates, cfg.print.orient_candidates))
    if not chosen:
        raise MeshError(orient.no_fit_message(Path(mesh_path).name, candidates))
    say = report or (lambda line: None)
    if candidates[0].problem:
        say(f"orient: keep: {candidates[0].problem}")

    def lay(c):
        part = keep if c.is_keep else reoriented(keep, c.rotation)
        return part_to_text(part, mesh_path, cfg, units=units, scale=scale, rotate_deg=rotate_deg,
                            progress=progress, jobs=jobs, orient=f"{mode}: {c.label}")

    if mode == "flat":
        text, n, warnings = lay(chosen)
        say(f"orient: {chosen.label} {n} layers contact {chosen.contact:.0f} mm2 <- chosen")
        return text, n, warnings
    best, timed, first_error = None, [], None
    for c in chosen:  # only the best text so far is held
        try:
            laid = lay(c)
        except PlanError as err:
            first_error = first_error or err
            say(f"orient: {c.label}: {err}")
            continue
        timed.append((c, program_seconds(laid[0], cfg), laid[1]))
        if orient.fastest([t[:2] for t in timed]) == len(timed) - 1:
            best = laid
    if best is None:
        raise first_error
    pick = orient.fastest([t[:2] for t in timed])
    for i, (c, seconds, n) in enumerate(timed):
        say(f"orient: {c.label} {n} layers {seconds / 60:.1f} min" + (" <- chosen" if i == pick else ""))
    return best


def slice_to_text(mesh_path: str | Path, cfg: Config, *, units: str = "mm", scale: float = 1.0,
                  rotate_deg: float = 0.0, progress: Callable[[str, int, int], None] | None = None,
                  jobs: int = 1, report: Callable[[str], None] | None = None):
    """Load (turned as ``cfg.print.orient`` says), slice, plan and write; returns
    ``(gcode_text, layers, warnings)``."""
    from mnslice.slicer.mesh import load_part

    if cfg.print.orient != "keep":
        return oriented_text(mesh_path, cfg, units=units, scale=scale, rotate_deg=rotate_deg,
                             progress=progress, jobs=jobs, report=report)
    part = load_part(mesh_path, units=units, scale=scale, rotate_deg=rotate_deg, machine=cfg.machine)
    return part_to_text(part, mesh_path, cfg, units=units, scale=scale, rotate_deg=rotate_deg,
                        progress=progress, jobs=jobs)


def slice_file(mesh_path: str | Path, cfg: Config, out_path: str | Path, *, units: str = "mm",
               scale: float = 1.0, rotate_deg: float = 0.0, with_stats: bool = True,
               progress: Callable[[str, int, int], None] | None = None, jobs: int = 1,
               preview: str | Path | None = None, preview_layer: int | None = None,
               report: Callable[[str], None] | None = None) -> SliceResult:
    """Slice ``mesh_path`` into ``out_path``; with ``preview`` also draw one layer to that PNG
    (``preview_layer``, default :func:`~mnslice.view.data.preview_layer`); ``report`` gets
    the orientation lines of ``orient = auto | flat``.

    All or nothing: the program is read back and the preview drawn before either file is
    renamed into place, so a failure anywhere leaves every existing file as it was."""
    from mnslice.files import all_or_nothing
    from mnslice.gcode.writer import write_atomically

    text, n_layers, warnings = slice_to_text(mesh_path, cfg, units=units, scale=scale,
                                             rotate_deg=rotate_deg, progress=progress, jobs=jobs,
                                             report=report)
    stats: dict = {}
    with all_or_nothing():
        out = write_atomically(out_path, text)
        if with_stats or preview is not None:  # read back exactly the text just written
            from mnslice.gcode.reader import read_program
            from mnslice.analysis.stats import summarize

            program = read_program(out, text=text, jobs=jobs)
            stats = summarize(out, machine=cfg.machine, program=program) if with_stats else {}
        if preview is not None:
            from mnslice.view.png import render_preview

            preview = render_preview(program, preview, layer=preview_layer)
    return SliceResult(out, n_layers, cfg.head.nozzles, warnings, stats, preview)

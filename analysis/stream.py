"""Reading programs back at scale: simulation, estimate and check chunk by chunk.

A program file is read as runs of layers (:class:`mnslice.gcode.reader.ChunkReader`); each
chunk is analysed on its own (:func:`analyse_chunk`: deposits, sums per nozzle and layer, the
rows the retract / prime state machine needs, the estimate's blocks, the deposition check of
its layers) and only these small figures reach :class:`Accumulator`, which carries what spans
chunks: the trapezoidal look-ahead (:class:`~mnslice.analysis.timing.TrapezoidPlanner`, exact
across chunk boundaries), the nozzles' retraction state (:class:`~mnslice.analysis.simulate.RetractState`)
and the per-layer and per-feature times. No step holds more than a few chunks' moves.

``jobs > 1``: chunks are scanned and analysed in that many forked processes, a few chunks
ahead, and their figures combined in file order, so the result does not depend on ``jobs``.
The chunks are cut by the file's bytes alone (``chunk_bytes``, default
:data:`mnslice.gcode.reader.CHUNK_BYTES`).
"""

from __future__ import annotations

import math
import multiprocessing
from pathlib import Path
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from mnslice.features import INFILL_NAMES, PERIMETER_NAMES
from mnslice.gcode.reader import ChunkReader, last_complete_layer

from .moves import moving_mask
from .simulate import RetractState, deposits_of
from .timing import (Blocks, TrapezoidPlanner, feature_shares, machine_limits, move_blocks,
                     naive_move_times, sum_by)

#: the mesh of ``--mesh`` (part frame), set before the worker processes are forked
_MESH: list = []


@dataclass
class ChunkFigures:
    """What :func:`analyse_chunk` keeps of one chunk (``m`` rows, ``n`` nozzles, ``L`` layers)."""

    rows: int
    first_layer: int
    layer_count: int
    blocks: Blocks
    layer: np.ndarray            # (m,) int32 the whole program's layer index, -1 outside
    feature: np.ndarray          # (k,) int64, with ``feature_rows`` / ``feature_share`` (k,):
    feature_rows: np.ndarray     # how each row's time goes to features (timing.feature_shares)
    feature_share: np.ndarray
    dep: np.ndarray              # (m, n) bool
    sums: dict                   # per nozzle: deposited, filament, filament_total; lengths
    lay_dep: np.ndarray          # (L, n)
    lay_fil: np.ndarray          # (L, n)
    retract: SimpleNamespace     # the rows the state machine needs
    check: dict | None = None
    view: dict | None = None     # per layer deposit / move counts, extent, features (the page)


def _ids(names, wanted) -> list[int]:
    names = list(names)
    return [names.index(f) for f in wanted if f in names]


def retract_rows(e: np.ndarray, dep: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """The rows (sorted) that decide :class:`RetractState`'s outcome: every retract / prime
    event and, per nozzle, the first deposit after each event, the first and the last deposit."""
    ev = (e < 0) | ((e > 0) & ~moving[:, None])
    keep = ev.any(axis=1)
    for k in range(e.shape[1]):
        d = np.flatnonzero(dep[:, k])
        if not len(d):
            continue
        run = np.cumsum(ev[:, k])[d]
        first = np.ones(len(d), bool)
        first[1:] = run[1:] != run[:-1]
        keep[d[first]] = True
        keep[d[-1]] = True
    return np.flatnonzero(keep)


def analyse_chunk(prog, lim: dict, step_deg: float = 1.0, mesh=None) -> ChunkFigures:
    """The figures of one chunk (a :class:`~mnslice.gcode.reader.Program`) under limits
    ``lim``; with ``mesh`` (or the forked ``_MESH``) also its deposition check."""
    mv = prog.moves
    n = mv.e.shape[1]
    moving = moving_mask(mv)
    dep = (mv.e > 0) & moving[:, None]
    deposits = deposits_of(prog, dep, step_deg)
    length = deposits.length
    names = prog.feature_names
    infill, perim = _ids(names, INFILL_NAMES), _ids(names, PERIMETER_NAMES)
    on_perim = np.isin(deposits.feature, perim)
    nl = len(prog.layers)
    lay_dep, lay_fil = np.zeros((nl, n)), np.zeros((nl, n))
    ok = deposits.layer >= 0
    if nl:
        key = deposits.layer[ok] * n + deposits.nozzle[ok]
        lay_dep = np.bincount(key, weights=length[ok], minlength=nl * n)[:nl * n].reshape(nl, n)
        lay_fil = np.bincount(key, weights=deposits.e[ok], minlength=nl * n)[:nl * n].reshape(nl, n)
    from .stats import perimeter_lengths

    laid, head = perimeter_lengths(prog, SimpleNamespace(program=prog, depositing=dep,
                                                         deposits=deposits))
    sums = {
        "deposited": np.bincount(deposits.nozzle, weights=length, minlength=n)[:n],
        "filament": np.where(dep, mv.e, 0.0).sum(axis=0),
        "filament_total": np.where(mv.e > 0, mv.e, 0.0).sum(axis=0),
        "infill_mm": float(length[np.isin(deposits.feature, infill)].sum()),
        "perimeter_mm": float(length[on_perim].sum()),
        "perimeter_laid": laid, "perimeter_head": head,
        "u_travel": float(np.abs(mv.end[:, 3] - mv.start[:, 3]).sum()),
        "unknown": int(prog.unknown_lines),
        "last_line": int(mv.line[-1]) if len(mv) else 0,
        "naive": float(naive_move_times(mv).sum()),
        "deposit_count": len(deposits.move),
    }
    rr = retract_rows(mv.e, dep, moving)
    sub = SimpleNamespace(e=mv.e[rr], line=mv.line[rr])
    retract = SimpleNamespace(moves=sub, dep=dep[rr], moving=moving[rr], rows=rr + prog.first_row)
    layer = np.where(mv.layer >= 0, mv.layer + prog.first_layer, -1).astype(np.int32)
    check = None
    mesh = mesh if mesh is not None else (_MESH[0] if _MESH else None)
    if mesh is not None:
        from .check import chunk_check

        check = chunk_check(SimpleNamespace(program=prog, deposits=deposits), mesh)
    pts = np.concatenate([deposits.a, deposits.b])
    pts = pts[np.isfinite(pts).all(axis=1)]
    view = {"deposits": np.bincount(deposits.layer[ok], minlength=nl)[:nl],
            "moves": np.bincount(mv.layer[mv.layer >= 0], minlength=nl)[:nl],
            "lo": pts.min(axis=0) if len(pts) else None, "hi": pts.max(axis=0) if len(pts) else None,
            "r2": float(np.einsum("ij,ij->i", pts, pts).max()) if len(pts) else None,
            "features": np.unique(deposits.feature).tolist()}
    feature_rows, feature, feature_share = feature_shares(mv)
    return ChunkFigures(rows=len(mv), first_layer=prog.first_layer, layer_count=nl, view=view,
                        blocks=move_blocks(mv, lim), layer=layer, feature=feature,
                        feature_rows=feature_rows, feature_share=feature_share, dep=dep, sums=sums,
                        lay_dep=lay_dep, lay_fil=lay_fil, retract=retract, check=check)


def _analyse_job(args) -> ChunkFigures:
    prog, lim, step_deg = args
    return analyse_chunk(prog, lim, step_deg)


@dataclass
class Accumulator:
    """Figures of consecutive chunks combined in file order (see the module)."""

    header: object
    lim: dict
    names: tuple
    planner: TrapezoidPlanner = None
    retract: RetractState = None
    waiting: list = field(default_factory=list)      # figures whose times are not settled
    rows: int = 0
    layers: int = 0
    totals: dict = field(default_factory=dict)
    layer_time: dict = field(default_factory=dict)   # layer -> seconds
    feature_time: dict = field(default_factory=dict)
    nozzle_time: np.ndarray = None
    conc: list = field(default_factory=lambda: [0.0, 0.0])
    lay_dep: dict = field(default_factory=dict)
    lay_fil: dict = field(default_factory=dict)
    checks: list = field(default_factory=list)
    time_s: float = 0.0
    layer_counts: dict = field(default_factory=dict)  # layer -> [deposits, moves]
    extent: list = field(default_factory=lambda: [None, None, None])  # lo, hi, r^2
    features: set = field(default_factory=set)

    def __post_init__(self):
        n = int(self.header.nozzles)
        self.planner = TrapezoidPlanner(self.lim, n)
        self.retract = RetractState(n)
        self.nozzle_time = np.zeros(n)

    def add(self, f: ChunkFigures) -> None:
        n = int(self.header.nozzles)
        self.rows += f.rows
        self.layers = max(self.layers, f.first_layer + f.layer_count)
        for k, v in f.sums.items():
            if k == "last_line":
                self.totals[k] = v if f.rows else self.totals.get(k, 0)
            else:
                self.totals[k] = self.totals.get(k, 0.0) + v
        for i in range(f.layer_count):
            L = f.first_layer + i
            self.lay_dep[L] = self.lay_dep.get(L, np.zeros(n)) + f.lay_dep[i]
            self.lay_fil[L] = self.lay_fil.get(L, np.zeros(n)) + f.lay_fil[i]
        r = f.retract
        self.retract.feed(r.moves, r.dep, r.moving, rows=r.rows)
        if f.check is not None:
            self.checks.append(f.check)
        self._view(f)
        self.waiting.append(f)
        self._times(self.planner.add(f.blocks))

    def _view(self, f: ChunkFigures) -> None:
        v = f.view
        for i in range(f.layer_count):
            c = self.layer_counts.setdefault(f.first_layer + i, [0, 0])
            c[0] += int(v["deposits"][i])
            c[1] += int(v["moves"][i])
        if v["lo"] is not None:
            lo, hi, r2 = self.extent
            self.extent = [v["lo"] if lo is None else np.minimum(lo, v["lo"]),
                           v["hi"] if hi is None else np.maximum(hi, v["hi"]),
                           v["r2"] if r2 is None else max(r2, v["r2"])]
        self.features.update(v["features"])

    def _times(self, settled: list) -> None:
        for t in settled:
            f = self.waiting.pop(0)
            f.blocks = None
            self.time_s += float(t.sum())
            ok = f.layer >= 0
            if ok.any():
                u, inv = np.unique(f.layer[ok], return_inverse=True)
                for L, v in zip(u.tolist(), np.bincount(inv, weights=t[ok]).tolist()):
                    self.layer_time[L] = self.layer_time.get(L, 0.0) + v
            for k, s in sum_by(t[f.feature_rows] * f.feature_share, f.feature, self.names).items():
                self.feature_time[k] = self.feature_time.get(k, 0.0) + s
            self.nozzle_time += (f.dep * t[:, None]).sum(axis=0)
            ndep = f.dep.sum(axis=1)
            w = np.where(ndep > 0, t, 0.0)
            self.conc[0] += float((w * ndep).sum())
            self.conc[1] += float(w.sum())

    def finish(self) -> dict:
        """The summary's figures (the keys of :func:`mnslice.analysis.stats.summarize`)."""
        self._times(self.planner.finish())
        self.retract.last_line = int(self.totals.get("last_line", 0))
        viol, retracted, primed, final = self.retract.finish()
        n = int(self.header.nozzles)
        tt = self.totals
        inf_len, per_len = tt.get("infill_mm", 0.0), tt.get("perimeter_mm", 0.0)
        rip = float(inf_len / per_len) if per_len > 0 else (math.inf if inf_len > 0 else math.nan)
        head = tt.get("perimeter_head", 0.0)
        counts = {"deposit_retracted": 0, "over_prime": 0, "unbalanced_end": 0}
        for v in viol:
            counts[v["kind"]] += 1
        zeros = np.zeros(n)
        return {
            "moves": self.rows, "time_s": self.time_s, "time_naive_s": tt.get("naive", 0.0),
            "layers": self.layers,
            "filament_mm": tt.get("filament", zeros), "filament_total_mm": tt.get("filament_total", zeros),
            "deposited_mm_by_nozzle": tt.get("deposited", zeros), "rip": rip,
            "concurrency": self.conc[0] / self.conc[1] if self.conc[1] > 0 else math.nan,
            "perimeter_concurrency": tt.get("perimeter_laid", 0.0) / head if head > 0 else math.nan,
            "time_by_feature_s": self.feature_time, "time_by_nozzle_s": self.nozzle_time,
            "time_by_layer_s": [self.layer_time.get(L, 0.0) for L in range(self.layers)],
            "u_travel_deg": tt.get("u_travel", 0.0), "violations_list": viol,
            "violations": counts, "unknown_lines": int(tt.get("unknown", 0)),
            "layer_deposited_mm": [self.lay_dep.get(L, zeros) for L in range(self.layers)],
            "layer_filament_mm": [self.lay_fil.get(L, zeros) for L in range(self.layers)],
            "retracted_mm": retracted, "primed_mm": primed, "final_retraction_mm": final,
            "layer_counts": self.layer_counts, "extent": self.extent,
            "features_present": sorted(self.features),
            "deposit_count": int(tt.get("deposit_count", 0)),
        }


def stream_figures(path, *, machine=None, mesh=None, jobs: int = 1, step_deg: float = 1.0,
                   chunk_bytes: int | None = None, program=None, reader=None):
    """``(header, figures dict of Accumulator.finish, merged check or None)`` of a program
    file read chunk by chunk (``program``: an already read program, as one chunk; ``reader``:
    the file's :class:`ChunkReader` when the caller has opened it already)."""
    if program is not None:
        header, chunks, first = program.header, None, program
    else:
        reader = reader if reader is not None else ChunkReader(path, chunk_bytes)
        header = reader.header
    mesh_obj = None
    if isinstance(mesh, (str, Path)):
        from .check import load_part_mesh

        mesh_obj = load_part_mesh(mesh, header.transform)
    elif mesh is not None:
        mesh_obj = mesh
    pool = None
    _MESH[:] = [mesh_obj] if mesh_obj is not None else []
    try:
        if program is None and jobs > 1 and "fork" in multiprocessing.get_all_start_methods():
            pool = multiprocessing.get_context("fork").Pool(jobs)
        if program is None:
            chunks = reader.chunks(pool, window=jobs)
            first = next(chunks, None)
        lim = machine_limits(first, machine)
        acc = Accumulator(header, lim, tuple(first.feature_names) if first is not None else ())
        add = acc.add

        last = first
        if first is not None:
            if pool is None:
                add(analyse_chunk(first, lim, step_deg))
                for prog in (chunks or ()):
                    add(analyse_chunk(prog, lim, step_deg))
                    last = prog
            else:
                pending = [pool.apply_async(_analyse_job, ((first, lim, step_deg),))]
                for prog in chunks:
                    pending.append(pool.apply_async(_analyse_job, ((prog, lim, step_deg),)))
                    last = prog
                    while len(pending) > jobs:
                        add(pending.pop(0).get())
                for p in pending:
                    add(p.get())
        figs = acc.finish()
        # a cut-short program (contract 2, no end line): the last layer it holds whole
        figs["last_complete_layer"] = last_complete_layer(last) if last is not None else None
    finally:
        _MESH[:] = []
        if pool is not None:
            pool.terminate()
            pool.join()
    chk = None
    if mesh_obj is not None:
        from .check import merge_checks

        chk = merge_checks(acc.checks, int(header.nozzles))
    return header, first, figs, chk

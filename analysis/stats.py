"""One summary dict for a program file: what ``mnslice simulate --json`` prints."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from mnslice.config import MachineConfig

from mnslice.gcode.reader import read_program
from .simulate import _PERIM, curve_pieces, simulate
from .timing import estimate, estimate_naive, time_by_feature, time_by_layer, time_by_nozzle


def _num(v):
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return None if math.isnan(v) or math.isinf(v) else v
    return v


def time_and_simulate(prog, machine: MachineConfig | None = None):
    """``(Timing, Simulation)``: the estimate runs in a second thread beside the simulation
    (both are numpy-bound and release the GIL), so the two share the machine's cores."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        fut = pool.submit(estimate, prog, machine)
        sim = simulate(prog, times=fut)
        return fut.result(), sim


def perimeter_concurrency(sim) -> float:
    """Length laid by all nozzles on perimeter moves / length the head travels on them.

    Perimeter moves are the moves of the ``External perimeter`` and ``Perimeter`` features on
    which at least one nozzle deposits; the head's length is the machine-frame XY distance of
    those moves, the laid length the part-frame length of their deposits (every nozzle). On a
    move that turns the platform the head's length is taken relative to the part, as the
    longest part-frame path of the nozzles depositing on it (at fixed U every nozzle's path
    is the XY move).
    A one-nozzle program gives 1.0 (its beads are laid at fixed U); ``nan`` without perimeters.
    """
    prog = sim.program
    names = list(prog.feature_names)
    ids = [names.index(f) for f in _PERIM if f in names]
    mv = prog.moves
    on = np.isin(mv.feature, ids) & sim.depositing.any(axis=1)
    head_mm = np.hypot(*(mv.end[:, :2] - mv.start[:, :2]).T)
    turning = np.flatnonzero(on & (mv.end[:, 3] != mv.start[:, 3]))
    if len(turning):   # relative to the part: the longest depositing nozzle's path
        lens = curve_pieces(mv.start, mv.end, turning, np.asarray(prog.header.offsets, float))[-1]
        head_mm[turning] = np.where(sim.depositing[turning], lens, 0.0).max(axis=1)
    head = float(head_mm[on].sum())
    dep = sim.deposits
    laid = float(dep.length[np.isin(dep.feature, ids)].sum())
    return laid / head if head > 0 else math.nan


def summarize(program_path: str | Path, mesh=None, machine: MachineConfig | None = None,
              *, program=None, jobs: int = 1) -> dict:
    """Read, simulate, time (and with ``mesh`` check) a program: a JSON-ready dict.

    Keys: ``time_s`` (trapezoidal), ``time_naive_s``, ``layers``, ``filament_mm`` (per nozzle),
    ``filament_total_mm``, ``deposited_mm`` (total) and ``deposited_mm_by_nozzle``, ``rip``,
    ``concurrency``, ``perimeter_concurrency`` (:func:`perimeter_concurrency`), ``time_by_feature_s``, ``time_by_nozzle_s``, ``time_by_layer_s``,
    ``u_travel_deg``, ``retract_balance_ok``, ``violations`` (counts), ``nozzles``; with
    ``mesh``: ``outside_share``, ``outside_mm``, ``coverage_min``, ``overlap_max``,
    ``flow_error_max``, ``air_share``, ``air_mm``. NaN/inf become ``None``. ``jobs``: processes for reading (see
    :func:`~mnslice.gcode.reader.read_program`).
    """
    prog = program if program is not None else read_program(program_path, jobs=jobs)
    tm, sim = time_and_simulate(prog, machine)
    naive = estimate_naive(prog)
    out = {
        "program": str(program_path),
        "nozzles": int(prog.header.nozzles),
        "contract": prog.header.contract,
        "moves": int(len(prog.moves)),
        "time_s": tm.total,
        "time_naive_s": naive.total,
        "layers": len(prog.layers),
        "filament_mm": [float(v) for v in sim.filament_mm],
        "filament_total_mm": [float(v) for v in sim.filament_total_mm],
        "deposited_mm": float(sim.deposited_mm.sum()),
        "deposited_mm_by_nozzle": [float(v) for v in sim.deposited_mm],
        "rip": _num(sim.rip),
        "concurrency": _num(sim.concurrency),
        "perimeter_concurrency": _num(perimeter_concurrency(sim)),
        "time_by_feature_s": {str(k): float(v) for k, v in time_by_feature(prog, tm).items()},
        "time_by_nozzle_s": [float(v) for v in time_by_nozzle(prog, tm)],
        "time_by_layer_s": [float(v) for v in time_by_layer(prog, tm)],
        "u_travel_deg": sim.u_travel_deg,
        "retract_balance_ok": bool(sim.retract_balance_ok),
        "violations": sim.violation_counts(),
        "unknown_lines": int(prog.unknown_lines),
    }
    if mesh is not None:
        from .check import deposition_check

        chk = deposition_check(sim, mesh)
        for k in ("outside_share", "outside_mm", "coverage_min", "overlap_max", "flow_error_max",
                  "air_share", "air_mm"):
            out[k] = _num(chk[k])
        out["flow_error_by_nozzle"] = [_num(v) for v in chk["flow_error_by_nozzle"]]
        out["solid_layers"] = chk["solid_layers"]
        out["check_per_layer"] = [{k: _num(v) for k, v in r.items()} for r in chk["per_layer"]]
    return out

"""One summary dict for a program file: what ``mnslice simulate --json`` prints."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from mnslice.config import MachineConfig

from mnslice.errors import GcodeError
from mnslice.features import PERIMETER_NAMES
from mnslice.gcode.reader import ChunkReader, cut_short_text, read_program
from .simulate import curve_pieces, simulate
from .timing import estimate, estimate_naive, time_by_layer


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


def perimeter_lengths(program, sim) -> tuple[float, float]:
    """``(laid, head)`` of :func:`perimeter_concurrency` (``sim``: ``depositing``, ``deposits``)."""
    prog = program
    names = list(prog.feature_names)
    ids = [names.index(f) for f in PERIMETER_NAMES if f in names]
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
    return laid, head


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
    laid, head = perimeter_lengths(sim.program, sim)
    return laid / head if head > 0 else math.nan


def summarize(program_path: str | Path, mesh=None, machine: MachineConfig | None = None,
              *, program=None, jobs: int = 1, allow_partial: bool = False,
              time_model: str = "trapezoid") -> dict:
    """Read, simulate, time (and with ``mesh`` check) a program: a JSON-ready dict.

    Keys: ``time_s`` (trapezoidal), ``time_naive_s``, ``layers``, ``filament_mm`` (per nozzle),
    ``filament_total_mm``, ``deposited_mm`` (total) and ``deposited_mm_by_nozzle``, ``rip``,
    ``concurrency``, ``perimeter_concurrency`` (:func:`perimeter_concurrency`), ``time_by_feature_s``, ``time_by_nozzle_s``, ``time_by_layer_s``,
    ``u_travel_deg``, ``retract_balance_ok``, ``violations`` (counts), ``nozzles``; with
    ``mesh``: ``outside_share``, ``outside_mm``, ``coverage_min``, ``overlap_max``,
    ``flow_error_max``, ``air_share``, ``air_mm``. NaN/inf become ``None``. The file is read and analysed chunk by chunk
    (:func:`mnslice.analysis.stream.stream_figures`, in ``jobs`` processes); a given ``program``
    is one chunk. A plate (``; mnslice:parts``) checked against ``mesh`` (one mesh per distinct
    source) is read whole (:mod:`mnslice.analysis.platecheck`). A contract-2 program without its
    end line is refused as cut short (:class:`GcodeError`) unless ``allow_partial``: then
    ``partial`` says what it is. ``time_model``
    ``naive`` adds ``time_naive_by_layer_s`` (the program read whole); ``matlab`` adds
    ``time_matlab_s`` and ``time_matlab_by_layer_s`` (the thesis' simulator,
    :mod:`.matlab_time`, on the program's text).
    """
    from .stream import stream_figures

    meshes = list(mesh) if isinstance(mesh, (list, tuple)) else None
    reader = ChunkReader(program_path) if program is None else None
    plate = meshes is not None and bool((program or reader).header.parts)
    if meshes is not None and not plate:
        mesh = meshes[0]
    header, _, f, chk = stream_figures(program_path, machine=machine,
                                       mesh=None if plate else mesh, jobs=jobs, program=program,
                                       reader=reader)
    partial = (cut_short_text(str(program_path), f["last_complete_layer"])
               if header.ended is False else None)
    if partial and not allow_partial:
        raise GcodeError(f"{partial}; --allow-partial reads what is there")
    out = {
        "program": str(program_path),
        "nozzles": int(header.nozzles),
        "contract": header.contract,
        "moves": int(f["moves"]),
        "time_s": f["time_s"],
        "time_naive_s": f["time_naive_s"],
        "layers": int(f["layers"]),
        "filament_mm": [float(v) for v in f["filament_mm"]],
        "filament_total_mm": [float(v) for v in f["filament_total_mm"]],
        "deposited_mm": float(np.sum(f["deposited_mm_by_nozzle"])),
        "deposited_mm_by_nozzle": [float(v) for v in f["deposited_mm_by_nozzle"]],
        "rip": _num(f["rip"]),
        "concurrency": _num(f["concurrency"]),
        "perimeter_concurrency": _num(f["perimeter_concurrency"]),
        "time_by_feature_s": {str(k): float(v) for k, v in f["time_by_feature_s"].items()},
        "time_by_nozzle_s": [float(v) for v in f["time_by_nozzle_s"]],
        "time_by_layer_s": [float(v) for v in f["time_by_layer_s"]],
        "u_travel_deg": float(f["u_travel_deg"]),
        "retract_balance_ok": not f["violations_list"],
        "violations": f["violations"],
        "unknown_lines": int(f["unknown_lines"]),
    }
    if partial:
        out["partial"] = f"{partial}: read as far as it goes"
    out["time_model"] = time_model
    if time_model == "naive":
        prog = program if program is not None else read_program(program_path, jobs=jobs)
        out["time_naive_by_layer_s"] = [float(v) for v in time_by_layer(prog, estimate_naive(prog))]
    elif time_model == "matlab":
        from .matlab_time import matlab_time_file

        mt = matlab_time_file(program_path)
        out["time_matlab_s"] = mt.total
        out["time_matlab_by_layer_s"] = [float(v) for v in mt.by_layer_s]
    if plate:  # a plate: each part's mesh (analysis.platecheck), the program read whole
        chk = _plate_figures(out, program_path, program, meshes, jobs)
    if chk is not None:
        for k in ("outside_share", "outside_mm", "coverage_min", "overlap_max", "flow_error_max",
                  "air_share", "air_mm"):
            out[k] = _num(chk[k])
        out["flow_error_by_nozzle"] = [_num(v) for v in chk["flow_error_by_nozzle"]]
        out["solid_layers"] = chk["solid_layers"]
        out["check_per_layer"] = [{k: _num(v) for k, v in r.items()} for r in chk["per_layer"]]
    return out


def _plate_figures(out: dict, program_path, program, meshes: list, jobs: int) -> dict:
    """The plate check (:func:`mnslice.analysis.platecheck.plate_check`) of a whole program:
    its per-part figures go into ``out``; the whole plate's check is returned."""
    from .platecheck import plate_check

    prog = program if program is not None else read_program(program_path, jobs=jobs)
    chk = plate_check(simulate(prog), meshes)
    out["parts_check"] = [{k: (_num(v) if isinstance(v, float) else v) for k, v in r.items()}
                          for r in chk["parts"]]
    out["touching"] = chk["touching"]
    out["min_part_distance_mm"] = _num(chk["min_distance_mm"])
    if "outside_by_nozzle" in chk:   # several materials: each nozzle against its own volume
        out["outside_by_nozzle"] = [_num(v) for v in chk["outside_by_nozzle"]]
    return chk

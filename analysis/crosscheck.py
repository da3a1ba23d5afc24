"""A program read back against the toolpaths it was written from, move by move.

The writer only formats toolpath rows, so a program and its toolpaths must agree row for row:
the move's kind (G0 or not), where it ends (X, Y, Z, U), its feed, every nozzle's E, the
feature in force and, from the simulator, which nozzles deposit. Differences are reported,
not raised, so a test (or a tool) can show them.
"""

from __future__ import annotations

import numpy as np


POS_TOL = 1.5e-3   # mm / degrees: written to 1e-3 (a turn on the spot may leave the head < 5e-4 off)
E_TOL = 6e-6       # mm of filament: written to 1e-5


def toolpath_mismatches(program, toolpaths, simulation=None, most: int = 10) -> list[str]:
    """Where ``program`` (a :class:`mnslice.gcode.reader.Program`) differs from ``toolpaths``
    (one per ``;LAYER:`` of it, in order); ``simulation`` (of the program) adds the depositing
    nozzles. Empty when they agree; at most ``most`` lines."""
    mv = program.moves
    out: list[str] = []
    if len(program.layers) != len(toolpaths):
        return [f"{len(program.layers)} layers written, {len(toolpaths)} toolpaths"]
    for i, tp in enumerate(toolpaths):
        rows = np.flatnonzero(mv.layer == i)[: len(tp)]
        if len(rows) < len(tp):
            out.append(f"layer {tp.index}: {len(rows)} moves written, {len(tp)} in its toolpath")
            continue
        out += [f"layer {tp.index}, move {int(j)} (line {int(mv.line[rows[j]])}): {what}"
                for j, what in _row_mismatches(mv, rows, tp, simulation)]
        if len(out) >= most:
            break
    return out[:most]


def _row_mismatches(mv, rows: np.ndarray, tp, simulation):
    """``(row of tp, what)`` for every disagreeing row, row by row."""
    end = mv.end[rows]
    checks = [
        ("G0 / G1", mv.rapid[rows] != tp.rapid()),
        ("X, Y", _off(end[:, :2], tp.xy, POS_TOL).any(axis=1)),
        ("Z", _off(end[:, 2], tp.z, POS_TOL)),
        ("U", _off(end[:, 3], tp.written_u(), POS_TOL)),
        ("F", _off(mv.feed[rows], tp.feed, 0.5)),
        ("E", _off(mv.e[rows], tp.e, E_TOL).any(axis=1)),
        ("feature", _feature_off(mv, rows, tp)),
    ]
    if simulation is not None:
        checks.append(("depositing nozzles",
                       (simulation.depositing[rows] != tp.deposits()).any(axis=1)))
    bad = sorted((int(j), name) for name, mask in checks for j in np.flatnonzero(mask))
    return [(j, name) for j, name in bad]


def _feature_off(mv, rows: np.ndarray, tp) -> np.ndarray:
    """Rows whose written feature differs: the ``;TYPE:`` in force where every nozzle's is the
    same, each depositing nozzle's own (``;TYPES:``) where they differ."""
    feat = tp.feature
    uniform = (feat == feat[:, :1]).all(axis=1)
    off = uniform & (feat[:, 0] >= 0) & (mv.feature[rows] != feat[:, 0])
    written = mv.features[rows] if mv.features is not None else mv.feature[rows][:, None]
    return off | (~uniform & (tp.deposits() & (written != feat)).any(axis=1))


def _off(written: np.ndarray, meant: np.ndarray, tol: float) -> np.ndarray:
    """Written values more than ``tol`` from the meant ones (NaN meant: not checked)."""
    with np.errstate(invalid="ignore"):
        return ~np.isnan(meant) & ~(np.abs(written - meant) <= tol)

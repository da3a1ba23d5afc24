"""What each move does and where it belongs: moving / travel masks and the rows per layer.

A move *moves* when X, Y or U changes by more than :data:`mnslice.tolerances.MOVE_TOL`
(a nozzle deposits on a moving move with a positive E); *travel* moves and no nozzle has a
positive E.
"""

from __future__ import annotations

import numpy as np

from mnslice.errors import MnsliceError
from mnslice.gcode.model import Deposits, Moves
from mnslice.tolerances import MOVE_TOL


def moving_mask(moves: Moves) -> np.ndarray:
    """``(m,) bool``: the move changes X, Y or U."""
    d = np.abs(np.asarray(moves.end, float) - np.asarray(moves.start, float))
    return (d[:, 0] > MOVE_TOL) | (d[:, 1] > MOVE_TOL) | (d[:, 3] > MOVE_TOL)


def turning_mask(moves: Moves) -> np.ndarray:
    """``(m,) bool``: the move turns U (a curve in the part frame)."""
    return np.abs(np.asarray(moves.end, float)[:, 3] - np.asarray(moves.start, float)[:, 3]) > MOVE_TOL


def travel_mask(moves: Moves) -> np.ndarray:
    """``(m,) bool``: travel = changes X, Y or U and no nozzle has a positive E."""
    e = np.asarray(moves.e, float).reshape(len(moves), -1)
    return moving_mask(moves) & ~np.any(e > 0, axis=1)


def no_layers_message(deposits: Deposits) -> str:
    """Why a program has no layer to draw: no layer marker before any of its moves."""
    d = len(deposits.move)
    if d == 0:
        return "program has no layers (no ;LAYER_CHANGE or ;LAYER: markers and no deposits)"
    return (f"program has no layer markers (;LAYER_CHANGE or ;LAYER:) before its moves, "
            f"so none of its {d} deposits belongs to a layer")


class LayerIndex:
    """Rows of ``Moves`` and ``Deposits`` per layer (built once: sort by layer, stable)."""

    def __init__(self, moves: Moves, deposits: Deposits):
        self.moves = moves
        self.deposits = deposits
        ml = np.asarray(moves.layer, dtype=np.int64)
        dl = np.asarray(deposits.layer, dtype=np.int64)
        self.layers = np.unique(np.concatenate([ml[ml >= 0], dl[dl >= 0]])).astype(int)
        self._m_order = np.argsort(ml, kind="stable")
        self._m_sorted = ml[self._m_order]
        self._d_order = np.argsort(dl, kind="stable")
        self._d_sorted = dl[self._d_order]

    def __len__(self) -> int:
        return len(self.layers)

    def move_rows(self, layer: int) -> np.ndarray:
        lo, hi = np.searchsorted(self._m_sorted, [layer, layer + 1])
        return self._m_order[lo:hi]

    def deposit_rows(self, layer: int) -> np.ndarray:
        lo, hi = np.searchsorted(self._d_sorted, [layer, layer + 1])
        return self._d_order[lo:hi]

    def z(self, layer: int) -> float:
        """Print Z of a layer: median deposit Z, else the highest move end Z of the layer."""
        d = self.deposit_rows(layer)
        if len(d):
            return float(np.median(self.deposits.z[d]))
        m = self.move_rows(layer)
        return float(np.max(self.moves.end[m, 2])) if len(m) else float("nan")

    def check(self, layer: int) -> None:
        """Raise a one-line :class:`MnsliceError` unless ``layer`` is in the program."""
        if len(self.layers) == 0:
            raise MnsliceError(no_layers_message(self.deposits))
        if layer not in set(self.layers.tolist()):
            n = len(self.layers)
            if self.layers[0] == 0 and self.layers[-1] == n - 1:
                raise MnsliceError(f"layer {layer} out of range (program has {n} layers)")
            raise MnsliceError(f"layer {layer} not in program (layers {self.layers[0]}.."
                               f"{self.layers[-1]}, {n} in all)")

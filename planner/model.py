"""Data type handed from the planner to the G-code writer: ordered passes per layer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mnslice.slicer.model import Layer

FEATURES = (
    "External perimeter",
    "Perimeter",
    "Internal infill",
    "Solid infill",
    "Top solid infill",
    "Skirt/Brim",
)


@dataclass(frozen=True)
class Pass:
    """One straight head move at a fixed platform angle ``u`` (degrees).

    Nozzle 1 runs in the part frame from ``origin`` along the unit vector ``direction`` for
    ``s`` in ``[0, length]``. Nozzle k deposits while nozzle 1 is within ``[on[k], off[k]]``
    (``nan`` when nozzle k is idle for the whole pass). Arrays are ``(n,) float``.
    Consecutive passes with the same ``u`` whose ends meet keep their nozzles primed.
    """

    feature: str
    u: float
    origin: np.ndarray
    direction: np.ndarray
    length: float
    on: np.ndarray
    off: np.ndarray
    speed: float  # mm/s of the reference nozzle

    def point(self, s: float | np.ndarray) -> np.ndarray:
        """Nozzle-1 part-frame point(s) at track position(s) ``s``: ``(2,)`` or ``(m, 2)``."""
        s = np.asarray(s, dtype=float)
        return self.origin + s[..., None] * self.direction

    @property
    def end(self) -> np.ndarray:
        return self.point(self.length)

    @property
    def active(self) -> np.ndarray:
        """``(n,) bool``: nozzles that deposit in this pass."""
        return ~np.isnan(self.on)


@dataclass(frozen=True)
class LayerPlan:
    layer: Layer
    passes: tuple[Pass, ...]

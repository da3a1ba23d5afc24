"""Data types of a program read back: header, moves (struct of arrays) and deposits."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ProgramHeader:
    """The contract header (``; mnslice:KEY = VALUE``); a foreign 3-axis program gets one nozzle."""

    nozzles: int
    offsets: np.ndarray            # (n, 2) float, machine frame, nozzle 1 at 0,0
    nozzle_diameters: np.ndarray   # (n,) float
    filament_diameter: float
    line_width: float
    layer_height: float
    first_layer_height: float
    platform_radius: float
    travel_limits: tuple[tuple[float, float], tuple[float, float]]
    transform: np.ndarray          # (3, 4) float
    source: str
    contract: int | None           # None: not an mnslice program
    extra: dict = field(default_factory=dict)
    parts: tuple = ()              # a plate: ((source, (3, 4) transform), ...) per part, in order


@dataclass(frozen=True)
class Moves:
    """One row per motion, extruder-only or dwell line, in file order (m rows, n nozzles).

    ``start``/``end`` are ``(m, 4)`` X, Y, Z, U (machine frame, nozzle 1), ``e`` is ``(m, n)``
    relative filament per nozzle, ``feed`` ``(m,)`` the F in force (mm/min, deg/min for U-only),
    ``dwell`` ``(m,)`` seconds (G4), ``layer``/``feature`` ``(m,)`` int (-1 = none; feature
    indexes ``mnslice.features.FEATURE_NAMES``), ``line`` ``(m,)`` 1-based source line, ``rapid`` ``(m,)`` bool (G0).
    """

    start: np.ndarray
    end: np.ndarray
    e: np.ndarray
    feed: np.ndarray
    dwell: np.ndarray
    layer: np.ndarray
    feature: np.ndarray
    line: np.ndarray
    rapid: np.ndarray

    def __len__(self) -> int:
        return len(self.line)


@dataclass(frozen=True)
class Deposits:
    """One row per straight deposited piece of one nozzle, part frame (d rows).

    A move that turns U while extruding is sampled into several pieces.
    ``a``/``b`` ``(d, 2)`` ends, ``z`` ``(d,)``, ``nozzle`` ``(d,)`` 0-based, ``move`` ``(d,)``
    row in ``Moves``, ``layer``/``feature`` ``(d,)`` int, ``e`` ``(d,)`` filament mm.
    """

    a: np.ndarray
    b: np.ndarray
    z: np.ndarray
    nozzle: np.ndarray
    move: np.ndarray
    layer: np.ndarray
    feature: np.ndarray
    e: np.ndarray

    @property
    def length(self) -> np.ndarray:
        return np.linalg.norm(self.b - self.a, axis=1)

"""Data types of a program read back: header, moves (struct of arrays) and deposits."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ProgramHeader:
    """The contract header (``; mnslice:KEY = VALUE``); a foreign 3-axis program gets one nozzle.

    Contract 2's optional lines: ``line_widths`` ``(n,)`` (None where the header has none:
    every nozzle lays ``line_width``; :attr:`nozzle_widths` gives the widths either way),
    ``materials`` (one name per nozzle, or empty) and ``parts``, the plate's
    ``(source name, (3, 4) transform)`` in part order (empty for a one-part program, whose
    ``transform`` and ``source`` say it; for a plate ``transform`` and ``source`` are the first
    part's). ``ended``: the program has contract 2's end line (None: not an mnslice program
    or version 1, which has none).
    """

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
    line_widths: np.ndarray | None = None          # (n,) float
    materials: tuple[str, ...] = ()
    parts: tuple[tuple[str, np.ndarray], ...] = ()
    ended: bool | None = None

    @property
    def nozzle_widths(self) -> np.ndarray:
        """``(n,)`` each nozzle's bead width: ``line_widths``, else ``line_width`` for all."""
        if self.line_widths is not None:
            return np.asarray(self.line_widths, float)
        return np.full(self.nozzles, float(self.line_width))


@dataclass(frozen=True)
class Moves:
    """One row per motion, extruder-only or dwell line, in file order (m rows, n nozzles).

    ``start``/``end`` are ``(m, 4)`` X, Y, Z, U (machine frame, nozzle 1), ``e`` is ``(m, n)``
    relative filament per nozzle, ``feed`` ``(m,)`` the F in force (mm/min, deg/min for U-only),
    ``dwell`` ``(m,)`` seconds (G4), ``layer``/``feature`` ``(m,)`` int (-1 = none; feature
    indexes ``mnslice.features.FEATURE_NAMES``), ``line`` ``(m,)`` 1-based source line, ``rapid`` ``(m,)`` bool (G0).
    ``features`` ``(m, n)`` int16 is each nozzle's feature where a ``;TYPES:`` line gave the
    run's nozzles different ones (None when the program has no such line: every nozzle's
    feature is then ``feature``); see :meth:`nozzle_feature`.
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
    features: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.line)

    def nozzle_feature(self, rows: np.ndarray, nozzles: np.ndarray) -> np.ndarray:
        """The feature nozzle ``nozzles[i]`` lays on move ``rows[i]`` (same shapes)."""
        if self.features is None:
            return np.asarray(self.feature)[rows]
        return self.features[rows, nozzles].astype(np.int64)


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

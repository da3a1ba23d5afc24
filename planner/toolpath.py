"""The toolpath: one layer's G-code moves as arrays, the hand-off from planner to writer.

The planner's passes become a :class:`Toolpath` (:mod:`.emit`), what spans layers is set on the
list of them (:mod:`.crosslayer`), the limit and platform checks run on it (:mod:`.limits`),
and the writer (:mod:`mnslice.gcode.writer`) only formats its rows. Every decision (where
to prime and retract, which nozzles stay primed, which words a move writes) is in the rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class MoveKind(IntEnum):
    LAYER = 0      # G1 Z: to the layer's height
    TRAVEL = 1     # G0: head and/or platform, nothing extruded
    RETRACT = 2    # G1 E, head standing: the E values are negative
    PRIME = 3      # G1 E, head standing: the E values are positive
    DEPOSIT = 4    # G1 with E while the head moves: nozzles deposit (E > 0) or retract (E < 0)


# bits of ``Toolpath.words``: the words a row writes (in this order: Z U X Y E F)
WORD_Z, WORD_U, WORD_XY, WORD_E, WORD_F = 1, 2, 4, 8, 16
#: a ``TRAVEL`` row written ``G1`` (else ``G0``): the ``thesis`` strategy writes its travels as
#: the thesis' post-processor did (``G1 U.. X.. Y..``, Appendix II), which its simulator times
WORD_G1 = 32


@dataclass(frozen=True, eq=False)
class Toolpath:
    """One layer's moves, one row per G-code move line (``m`` rows, ``n`` nozzles).

    Per row, the state once the move is done:
    ``kind`` ``(m,)`` int8 :class:`MoveKind`; ``words`` ``(m,)`` uint8, the ``WORD_*`` bits
    the line writes (a coordinated move that turns the platform while it deposits is a
    ``DEPOSIT`` row with ``WORD_U | WORD_XY | WORD_E``); ``xy`` ``(m, 2)`` machine X, Y of
    nozzle 1 (NaN before the layer's first travel: carried over from the previous layer);
    ``u`` ``(m,)`` platform angle, degrees, in the layer's own frame (the program's U is
    ``u + u_shift``; NaN before the first travel); ``z`` ``(m,)`` mm; ``feed`` ``(m,)`` the
    F word (mm/min; deg/min on a platform-only move; the sum of the drives on an E-only move);
    ``e`` ``(m, n)`` relative filament per nozzle (mm); ``feature`` ``(m, n)`` int16
    :class:`mnslice.features.Feature` of each nozzle's bead, the run's feature for a nozzle
    laying nothing (``NO_FEATURE`` = -1 before the layer's first run; ``;TYPE:`` names nozzle
    1's); ``width`` ``(m, n)`` bead width per nozzle (0 where it lays nothing).

    X, Y and U are the values as meant; the writer rounds them to 3 decimals (and E to 5).
    Per layer: ``index``, ``print_z``, ``height`` (the ``;LAYER:``, ``;Z:``, ``;HEIGHT:``
    lines) and ``u_shift``, the whole turns the cross-layer step adds to this layer's U so the
    platform turns the short way between layers, and ``u_rename``, set by the same step: the
    value a ``G92 U`` line gives the platform's angle before the layer's first move (contract
    2: the current U plus whole turns, so |U| stays small on long prints; None: no such line).
    """

    index: int
    print_z: float
    height: float
    kind: np.ndarray
    words: np.ndarray
    xy: np.ndarray
    u: np.ndarray
    z: np.ndarray
    feed: np.ndarray
    e: np.ndarray
    feature: np.ndarray
    width: np.ndarray
    u_shift: float = 0.0
    u_rename: float | None = None

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def nozzles(self) -> int:
        return self.e.shape[1]

    @property
    def u_ends(self) -> tuple[float, float, float, float] | None:
        """The platform angle (own frame) at the layer's first travel, at its end, and the
        lowest and highest; None when the layer never moves the head or the platform."""
        known = np.flatnonzero(~np.isnan(self.u))
        if not len(known):
            return None
        u = self.u[known]
        return float(u[0]), float(self.u[-1]), float(u.min()), float(u.max())

    def written_u(self) -> np.ndarray:
        """``(m,)`` the U values as the program states them (``u + u_shift``)."""
        return self.u + self.u_shift

    def feed_digits(self) -> np.ndarray:
        """``(m,)`` int: decimals of the row's F word as written — 3 on coordinated depositing
        rows (U turning while nozzles deposit may need a few mm/min), else 0."""
        coordinated = ((self.words & (WORD_U | WORD_E)) == (WORD_U | WORD_E)) \
            & (self.kind == MoveKind.DEPOSIT)
        return np.where(coordinated, 3, 0)

    def written_feed(self) -> np.ndarray:
        """``(m,)`` F (mm/min) rounded as the program states it."""
        digits = self.feed_digits()
        return np.where(digits == 3, np.round(self.feed, 3), np.round(self.feed, 0))

    def rapid(self) -> np.ndarray:
        """``(m,)`` bool: the row is written ``G0`` (a travel without :data:`WORD_G1`)."""
        return written_rapid(self.kind, self.words)

    def moving(self) -> np.ndarray:
        """``(m,)`` bool: the row moves the head or turns the platform."""
        return (self.words & (WORD_XY | WORD_U)) != 0

    def deposits(self) -> np.ndarray:
        """``(m, n)`` bool: the nozzle lays a bead on the row (E > 0 on a moving row)."""
        return (self.e > 0) & self.moving()[:, None]

    def primed(self) -> np.ndarray:
        """``(m, n)`` bool: the nozzle is primed after the row (every layer starts retracted;
        a negative E retracts, a positive E on a standing row primes)."""
        ev = np.where(self.e < 0, -1, np.where((self.e > 0) & ~self.moving()[:, None], 1, 0))
        rows = np.where(ev != 0, np.arange(len(self))[:, None], -1)
        last = np.maximum.accumulate(rows, axis=0)
        state = np.take_along_axis(ev, np.maximum(last, 0), axis=0)
        return (last >= 0) & (state > 0)


def written_rapid(kind: np.ndarray, words: np.ndarray) -> np.ndarray:
    """``(m,)`` bool: rows of ``kind`` / ``words`` written ``G0`` (travels not marked ``WORD_G1``)."""
    return (kind == MoveKind.TRAVEL) & ((words & WORD_G1) == 0)

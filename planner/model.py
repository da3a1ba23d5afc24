"""The planner's data types: passes, ordered per layer (``planner.emit`` turns a layer's
passes into its toolpath, the hand-off to the writer)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mnslice.features import Feature
from mnslice.slicer.model import Layer


@dataclass(slots=True)
class Pass:
    """One straight head move at a fixed platform angle ``u`` (degrees). Treated as immutable;
    not ``frozen`` only because a part has ~10^5 of them and frozen construction is 5x slower.

    Nozzle 1 runs in the part frame from ``origin`` along the unit vector ``direction`` for
    track positions ``s`` in ``[0, length]``. ``spans`` is ``(j, 3) float``, rows
    ``(nozzle, s_on, s_off)`` (0-based nozzle): that nozzle deposits while nozzle 1 is within
    ``[s_on, s_off]``. A nozzle may have several spans (a line crossing a hole).
    ``chain`` marks a pass that continues the previous one (same ``u``, ends meet, the same
    nozzle depositing on both sides): its nozzles stay primed across the joint.
    ``nozzle_features`` ``((nozzle, Feature), ...)``: nozzles that lay another feature than
    ``feature`` (a group pass's inner rings; the writer's ``;TYPES:`` line).
    ``width`` is the bead width where it is not the line width (0: the line width), for
    ``Gap fill`` and ``Thin wall`` (contract 2: E from that width).
    """

    feature: Feature
    u: float
    origin: np.ndarray
    direction: np.ndarray
    length: float
    spans: np.ndarray
    speed: float  # mm/s of the reference nozzle
    chain: bool = False
    nozzle_features: tuple = ()
    width: float = 0.0

    def point(self, s: float | np.ndarray) -> np.ndarray:
        """Nozzle-1 part-frame point(s) at track position(s) ``s``: ``(2,)`` or ``(m, 2)``."""
        s = np.asarray(s, dtype=float)
        return self.origin + s[..., None] * self.direction

    @property
    def end(self) -> np.ndarray:
        return self.point(self.length)

    @property
    def nozzles(self) -> np.ndarray:
        """Sorted 0-based indices of the nozzles that deposit in this pass."""
        return np.unique(self.spans[:, 0].astype(int))


def reversed_passes(passes: list[Pass]) -> list[Pass]:
    """``passes`` laid backwards: last first, each from its end to its origin (every nozzle's
    spans mirrored), none chained (each primes and retracts on its own)."""
    out = []
    for p in reversed(passes):
        spans = p.spans.copy()
        spans[:, 1], spans[:, 2] = p.length - p.spans[:, 2], p.length - p.spans[:, 1]
        out.append(replace(p, origin=p.end, direction=-p.direction, spans=spans[::-1], chain=False))
    return out


@dataclass(frozen=True, eq=False)
class CoupledPass:
    """A coordinated pass: the head moves and the platform turns together so that two nozzles
    lay two loops (or stretches of loops) at once (:mod:`.coupled`, :mod:`.pairs`).

    ``k + 1`` machine states: ``u (k + 1,)`` platform angle (degrees, continuous) and
    ``xy (k + 1, 2)`` nozzle 1's machine position, as written; per move ``e_mm (k, 2)`` the
    path length of nozzles ``nozzles`` (0-based; their E) and ``feed (k,)`` the F word. The pass
    carries the outer loop's ``feature``; ``nozzle_features`` as :class:`Pass`'s (the inner
    loop's nozzle, where its feature differs).
    ``origin``/``end`` are nozzle 1's part-frame points at its ends, ``length`` the reference
    nozzle's run at ``speed`` for the same time (what rough plan costs read), ``u`` the platform
    angle it ends at (where the next item starts from), ``chain`` always False.
    """

    feature: Feature
    nozzles: tuple[int, int]
    u_path: np.ndarray
    xy: np.ndarray
    e_mm: np.ndarray
    feed: np.ndarray
    origin: np.ndarray
    end: np.ndarray
    length: float
    speed: float
    chain: bool = False
    nozzle_features: tuple = ()

    @property
    def u(self) -> float:
        return float(self.u_path[-1])


@dataclass(frozen=True)
class LayerPlan:
    layer: Layer
    passes: tuple  # of Pass and CoupledPass

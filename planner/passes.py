"""The pass: project every nozzle's track onto nozzle 1's path (thesis 3.2.2-3.2.3).

One routine builds every pass — perimeter pairs, infill bands, concentric rings, skirt.
"""

from __future__ import annotations

import numpy as np

from mnslice.features import Feature
from mnslice.frames import track_offsets

from .model import Pass

MIN_SPAN = 1e-3  # mm: shorter pieces are dropped (they would round to no motion)


def build_pass(feature: Feature, u: float, t: np.ndarray, base: np.ndarray, segments: np.ndarray,
               offsets: np.ndarray, speed: float, chain: bool = False,
               nozzle_features: tuple = ()) -> Pass | None:
    """A pass at platform angle ``u`` along part-frame unit direction ``t (2,)``.

    ``base (2,)`` is a point on nozzle 1's track line; ``segments (j, 3)`` rows
    ``(nozzle, a, b)`` give the piece ``[a, b]`` (``a < b``) that nozzle lays on its OWN line,
    as positions along ``t`` measured from ``base``. Nozzle k runs ``l_k`` ahead of nozzle 1,
    so it is at ``a`` when nozzle 1 is at ``a - l_k``; the pass spans all such on/off points.
    Returns ``None`` when no piece is long enough.
    """
    seg = np.asarray(segments, dtype=float).reshape(-1, 3)
    seg = seg[seg[:, 2] - seg[:, 1] > MIN_SPAN]
    if len(seg) == 0:
        return None
    t = np.asarray(t, dtype=float)
    _, ahead = track_offsets(offsets, u, t)
    k = seg[:, 0].astype(int)
    s_on = seg[:, 1] - ahead[k]
    s_off = seg[:, 2] - ahead[k]
    s0, s1 = float(s_on.min()), float(s_off.max())
    order = np.lexsort((k, s_on))
    spans = np.column_stack([k, s_on - s0, s_off - s0])[order]
    return Pass(feature=feature, u=float(u), origin=np.asarray(base, float) + s0 * t,
                direction=t, length=s1 - s0, spans=spans, speed=float(speed), chain=chain,
                nozzle_features=nozzle_features)


def pass_time(p: Pass, stop_penalty_s: float = 0.12, stops_per_span: bool = True) -> float:
    """Rough cost of a pass for planning choices: run time plus a penalty per stop.

    With ``stops_per_span`` every nozzle's prime and retraction stops the head (thesis); else
    only the pass's start and end do (primes at the pass start, retractions on the move)."""
    stops = 2 * len(p.spans) if stops_per_span else 2
    return p.length / p.speed + stop_penalty_s * stops

"""Coupled pairs in a layer's perimeter plan: two nozzles lay two loops (or two stretches of
one loop) at once while the platform turns (:mod:`.coupled`), the rest of each loop by nozzle 1.

For a group of perimeter loops (an island's outer and inner loop, or a loop alone) the outer
loop is coupled with the inner one and with itself (opposite walls) at each distinct nozzle
distance of the head; the longest coupling becomes one :class:`~.model.CoupledPass`, and what
it leaves of each loop is laid by nozzle 1 at the platform angle it ends at. That plan replaces
the group's straight plan only where the project's estimator
(:func:`mnslice.analysis.timing.estimate`) times its toolpath faster and it keeps the machine's
travel limits. Every bead is still laid exactly once.
"""

from __future__ import annotations

import numpy as np

from mnslice.config import Config
from mnslice.features import Feature
from mnslice.frames import nozzle_part_positions
from mnslice.analysis.timing import estimate
from mnslice.slicer.model import Layer

from .coupled import CoupledMoves, Ring, _program, coupled_moves, find_couplings
from .emit import emit_layer
from .head import Head
from .limits import limit_violation
from .loops import polyline_passes
from .model import CoupledPass, LayerPlan, Pass
from .toolpath import MoveKind, Toolpath

#: couplings shorter than this many nozzle distances (on loop a) are not worth a coupled pass
MIN_COUPLED = 1.0
#: mm: samples of loop a while couplings are followed (the moves end at the loops' vertices)
STEP = 2.0
#: the longest couplings of a group (of those that leave some of its loops) built and timed
CANDIDATES = 2
#: loop groups whose choice a planner keeps
CACHE_SIZE = 256
#: mm: pieces of a loop left over shorter than this are dropped (they round to no motion)
MIN_PIECE = 1e-3


def toolpath_seconds(tp: Toolpath, cfg: Config) -> float:
    """Estimated seconds of a toolpath's rows after its first travel (trapezoidal estimate)."""
    first = np.flatnonzero(tp.kind == MoveKind.TRAVEL)
    if not len(first):
        return 0.0
    i = int(first[0])
    rows = slice(i + 1, len(tp))
    pts, u = tp.xy[i:], tp.u[i:]
    prog = _program(pts, u, tp.e[rows], tp.feed[rows], tp.kind[rows] == MoveKind.TRAVEL,
                    float(tp.z[-1]))
    return estimate(prog, cfg.machine).total


def nozzle_pairs(head: Head) -> list[tuple[int, int]]:
    """One nozzle pair per distinct nozzle distance of the head (the lowest indices first),
    the perimeter pair's distance first."""
    o = head.offsets
    first = tuple(head.perimeter_pair)
    out, seen = [first], [float(np.hypot(*(o[first[1]] - o[first[0]])))]
    for a in range(head.n):
        for b in range(a + 1, head.n):
            dist = float(np.hypot(*(o[b] - o[a])))
            if all(abs(dist - s) > 1e-6 for s in seen):
                out.append((a, b))
                seen.append(dist)
    return out


def _coupled_pass(moves: CoupledMoves, features: tuple[Feature, Feature], speed: float,
                  offsets: np.ndarray, u_now: float) -> CoupledPass:
    """``moves`` as a plan item: U shifted by whole turns to start near ``u_now``, moves that
    round to no motion merged into the next one; ``features`` are the two nozzles' (the
    pass carries the first's, the second's where it differs)."""
    u = moves.u + 360.0 * round((u_now - float(moves.u[0])) / 360.0)
    xy = moves.xy
    moved = (np.diff(u) != 0) | np.any(np.diff(xy, axis=0) != 0, axis=1)
    keep = np.flatnonzero(moved)
    group = np.minimum(np.searchsorted(keep, np.arange(len(moved))), len(keep) - 1)
    e_mm = np.stack([np.bincount(group, weights=moves.lengths[:, j], minlength=len(keep))
                     for j in range(2)], axis=1)
    states = np.r_[0, keep + 1]
    ends = nozzle_part_positions(xy[states[[0, -1]]], u[states[[0, -1]]], offsets[:1])[:, 0]
    nozzles = tuple(int(k) for k in moves.nozzles)
    other = ((nozzles[1], features[1]),) if features[1] != features[0] else ()
    return CoupledPass(feature=features[0], nozzles=nozzles, nozzle_features=other,
                       u_path=u[states], xy=xy[states], e_mm=e_mm, feed=moves.feed[keep],
                       origin=ends[0], end=ends[1], length=float(moves.duration.sum()) * speed,
                       speed=speed)


def _rest(ring: Ring, laid: list[tuple[float, float]]) -> list[np.ndarray]:
    """Polylines of ``ring`` not covered by the arcs ``laid`` ``[(lo, hi)]`` (unwrapped),
    in the ring's order from the end of the first arc."""
    L = ring.length
    arcs = sorted((lo % L, lo % L + (hi - lo)) for lo, hi in laid)
    out = []
    for k, (lo, hi) in enumerate(arcs):
        nxt = arcs[(k + 1) % len(arcs)][0] + (L if k + 1 == len(arcs) else 0.0)
        if nxt - hi > MIN_PIECE:
            out.append(ring.piece(hi, nxt))
    return out


def _couplings(rings, pairs: list[tuple[int, int]], head: Head, most: int):
    """Couplings ``(coupling, ia, ib, pair)`` of the group's rings to try, best first (ring
    ``ia`` by nozzle ``pair[0]``, ring ``ib`` by ``pair[1]``): the outer ring with the inner
    one and with itself (``ia == ib``: opposite stretches of one loop). A coupling that lays
    both loops whole comes as soon as it is found (the perimeter pair's distance first; that
    distance then tries no more), the ``most`` longest of the others at the end."""
    o = head.offsets
    found = []
    for pair in pairs:
        d = o[pair[1]] - o[pair[0]]
        D = float(np.hypot(*d))
        for ia, ib in ((0, 1), (0, 0))[2 - len(rings):]:
            cs = find_couplings(rings[ia], rings[ib], d, step=STEP, min_length=MIN_COUPLED * D)
            if cs and cs[0].closed and ia != ib:
                yield cs[0], ia, ib, pair
                break
            if cs:
                found.append((-(cs[0].length_a + cs[0].length_b), len(found), cs[0], ia, ib, pair))
    yield from (row[2:] for row in sorted(found, key=lambda r: r[:2])[:most])


def _candidate(rings, feats, speeds, c, ia: int, ib: int, pair: tuple[int, int], head: Head,
               cfg: Config, u_now: float):
    """The group's plan with coupling ``c`` of ``rings[ia]`` (nozzle ``pair[0]``) and
    ``rings[ib]`` (nozzle ``pair[1]``), or None where its moves miss ``w / 20``."""
    o = head.offsets
    speed = min(speeds[ia], speeds[ib])
    w = cfg.print.line_width
    moves = coupled_moves(rings[ia], rings[ib], c, o, pair, line_width=w, speed=speed,
                          machine=cfg.machine)
    if moves.deviation.max() > w / 20.0:
        return None
    cp = _coupled_pass(moves, (feats[ia], feats[ib]), speed, o, u_now)
    laid = {ia: [(float(moves.s[0]), float(moves.s[-1]))]}
    t0, t1 = sorted((float(moves.t[0]), float(moves.t[-1])))
    laid.setdefault(ib, []).append((t0, t1))
    passes: list = [cp]
    if not c.closed:
        for k in sorted(laid):
            for piece in _rest(Ring(rings[k]), laid[k]):
                passes += polyline_passes(piece, 0, cp.u, o, feats[k], speeds[k], closed=False)
    for k in range(len(rings)):
        if k not in laid:
            passes += polyline_passes(rings[k], 0, cp.u, o, feats[k], speeds[k], closed=True)
    return passes


def _seconds(passes: list, layer: Layer, cfg: Config) -> float:
    """Estimated seconds of ``passes`` as emitted (``inf`` where they break a machine limit)."""
    tp = emit_layer(LayerPlan(layer, tuple(passes)), cfg)
    if limit_violation([tp], cfg.machine, cfg.head.offset_array()):
        return float("inf")
    return toolpath_seconds(tp, cfg)


def with_coupled_pairs(passes: list[Pass], rings: list[np.ndarray], feats: list[Feature],
                       speeds: list[float], head: Head, cfg: Config, layer: Layer,
                       u_now: float, cache: dict | None = None) -> list:
    """``passes`` (the group's straight plan) or, where the estimate says it is faster, the
    plan with a coupled pass (see the module docstring). ``cache`` (one per planner: its
    ``cfg`` and head) keeps the choice for loops met again (prismatic parts repeat layers)."""
    if head.n < 2 or cfg.print.strategy != "fast" or not passes:
        return passes
    key = (tuple(r.tobytes() for r in rings), tuple(map(int, feats)), tuple(speeds),
           float(u_now), float(layer.height))
    if cache is not None and key in cache:
        return cache[key] or passes
    best, best_time = None, None
    for c, ia, ib, pair in _couplings(rings, nozzle_pairs(head), head, CANDIDATES):
        cand = _candidate(rings, feats, speeds, c, ia, ib, pair, head, cfg, u_now)
        if cand is None:
            continue
        if best_time is None:
            best_time = _seconds(passes, layer, cfg)
        t = _seconds(cand, layer, cfg)
        if t < best_time - 1e-6:
            best, best_time = cand, t
            if c.closed and ia != ib:   # both loops whole and faster: nothing lays more
                break
    if cache is not None:
        if len(cache) >= CACHE_SIZE:
            cache.clear()
        cache[key] = best
    return best or passes

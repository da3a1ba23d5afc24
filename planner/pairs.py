"""Coupled pairs in a layer's perimeter plan: two nozzles lay two loops (or two stretches of
one loop) at once while the platform turns (:mod:`.coupled`), the rest of each loop by nozzle 1.

For a group of perimeter loops (an island's outer and inner loop, or a loop alone) the outer
loop is coupled with the inner one and with itself (opposite walls) at each distinct nozzle
distance of the head; the longest coupling becomes one :class:`~.model.CoupledPass`, and what
it leaves of each loop is laid by nozzle 1 at the platform angle it ends at; where no coupling
lays both loops whole, several disjoint ones may go together (:func:`_greedy`: opposite walls
of a cube, one after the other, each kept where it pays). That plan replaces
the group's straight plan only where the project's estimator
(:func:`mnslice.analysis.timing.estimate`) times its toolpath faster and it keeps the machine's
travel limits. Every bead is still laid exactly once.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mnslice.config import Config
from mnslice.features import Feature
from mnslice.frames import nozzle_part_positions, part_to_machine
from mnslice.analysis.simulate import curve_pieces
from mnslice.analysis.timing import estimate
from mnslice.slicer.model import Layer

from .coupled import (Chain, Coupling, CoupledMoves, Ring, chained_moves, chord_swings,
                      coupled_moves, estimator_program, find_couplings, move_deviations,
                      reach_matrix, ring_of)
from .emit import emit_layer
from .head import Head
from .layercache import RecentCache
from .limits import limit_violation
from .loops import polyline_passes, rotate_to_start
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
#: several couplings in one plan (:func:`_greedy`): each at least this many nozzle distances
#: long on loop a (a cube's opposite walls: the wall less nozzle b's stagger behind nozzle a),
#: at most this many tried, and none after this many in a row that did not pay
MIN_GREEDY, GREEDY_TRIES, GREEDY_FAILS = 0.4, 6, 3
#: a coupling whose plan is at most this share slower than the best so far stays on trial
#: (two pyramids: one coupling pays for the turn to it only with the next); the plan
#: returned is always the fastest one timed
GREEDY_SLACK = 0.05
#: groups of more vertices than this (curved outlines: the one coupling above, or none)
#: are not searched for several (the search would cost more than it finds)
GREEDY_MAX_VERTICES = 256
#: nozzle b's speed over nozzle a's allowed in a coupling (``find_couplings``' ``ratio``): wide,
#: so a coupling of an outer and an inner loop goes round their corners (nozzle b all but
#: stands while nozzle a turns a corner D ahead of it, then runs to its own corner), and the
#: platform turns with them instead of between straight passes; each nozzle's E is its own
#: path's, and the estimate decides whether it pays
RATIO = (0.05, 20.0)
#: mm: a leftover piece that ends this near where a coupled pass starts (or starts where it
#: ends) is laid on from it by nozzle 1
JOIN = 0.02
#: groups of more vertices than ``GREEDY_MAX_VERTICES`` (curved outlines) are searched for
#: several couplings too, but only among those whose chord turns at most this many degrees
#: (walls a nozzle distance apart along one outline: featuretype's top and bottom walls
#: between its lobes): the nozzles lay them at about one platform angle, so one coupling
#: after another costs no turning; up to ``LARGE_TRIES`` of them, none after
#: ``LARGE_FAILS`` in a row that did not pay
SWING_MAX, LARGE_TRIES, LARGE_FAILS = 10.0, 20, 3
#: chained couplings (:class:`~.coupled.Chain`, :func:`_chains`): two couplings of one loop
#: with another, each at least this many nozzle distances long on loop a, laid as one pass
#: with nozzle a laying its loop on alone between them while the platform turns (two round
#: holes a little more than a nozzle distance apart: each coupling folds near the line of
#: centres, so each is half a loop, too short to pay for its leftovers' travels alone)
CHAIN_MIN = 0.25
#: nozzle b's speed over nozzle a's in a chain's couplings: narrower than ``RATIO``, so each
#: link stops before its fold (where one nozzle all but stands while the other sweeps, and
#: the platform turns back), and nozzle a goes on alone at its speed
CHAIN_RATIO = (0.5, 2.0)
#: chains tried in one group at most, none after this many in a row that did not pay (each
#: costs two coupled passes' moves and a timing: most do not pay)
CHAIN_TRIES, CHAIN_FAILS = 3, 2


def toolpath_seconds(tp: Toolpath, cfg: Config) -> float:
    """Estimated seconds of a toolpath's rows after its first travel (trapezoidal estimate)."""
    first = np.flatnonzero(tp.kind == MoveKind.TRAVEL)
    if not len(first):
        return 0.0
    i = int(first[0])
    rows = slice(i + 1, len(tp))
    pts, u = tp.xy[i:], tp.u[i:]
    prog = estimator_program(pts, u, tp.e[rows], tp.feed[rows], tp.kind[rows] == MoveKind.TRAVEL,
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
    e_mm = np.where(e_mm > 0.0, _read_back_lengths(xy[states], u[states],
                                                   np.asarray(offsets, float)[list(nozzles)]), 0.0)
    other = ((nozzles[1], features[1]),) if features[1] != features[0] else ()
    return CoupledPass(feature=features[0], nozzles=nozzles, nozzle_features=other,
                       u_path=u[states], xy=xy[states], e_mm=e_mm, feed=moves.feed[keep],
                       origin=ends[0], end=ends[1], length=float(moves.duration.sum()) * speed,
                       speed=speed)


def _read_back_lengths(xy: np.ndarray, u: np.ndarray, offs: np.ndarray) -> np.ndarray:
    """Each nozzle's path length ``(k, 2)`` over the moves between states ``xy (k + 1, 2)``,
    ``u (k + 1,)`` (as written) as the deposition check reads it back
    (:func:`mnslice.analysis.simulate.curve_pieces`: a turning move in straight pieces): a
    nozzle that all but stands while the platform turns (round a corner) bends within a
    move, and the pass's E is each nozzle's length as read, so its flow reads right."""
    z = np.zeros(len(xy) - 1)
    start, end = np.column_stack([xy[:-1], z, u[:-1]]), np.column_stack([xy[1:], z, u[1:]])
    out = np.repeat(np.hypot(*(end[:, :2] - start[:, :2]).T)[:, None], len(offs), axis=1)
    rows = np.flatnonzero(end[:, 3] != start[:, 3])
    if len(rows):
        out[rows] = curve_pieces(start, end, rows, offs)[-1]
    return out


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


#: ring pairs whose couplings :func:`_found` keeps (per process)
FOUND_CACHE_SIZE = 4096
_FOUND = RecentCache()


def _found(loop_a: np.ndarray, loop_b: np.ndarray, d: np.ndarray, min_length: float,
           ratio: tuple[float, float] | None = None,
           shortest: float | None = None) -> list[Coupling]:
    """``find_couplings(loop_a, loop_b, d, step=STEP, ratio=ratio, min_length=min_length)``
    (``ratio``: ``RATIO`` unless given),
    remembered: the same rings recur (in a group alone and joined with a neighbour, in the one-
    coupling search and the greedy one, up a prismatic part at other platform angles), and
    offsets of one length (a square head's sides) find the same couplings: kept by ``|d|``. Found
    once down to ``shortest`` nozzle distances (the shorter of the two searches' lengths;
    chains: ``CHAIN_MIN``), longer ones kept by the same test (``find_couplings`` only drops
    the short at the end)."""
    ratio = RATIO if ratio is None else ratio            # (read when called: tests patch them)
    shortest = MIN_GREEDY if shortest is None else shortest
    a, b = np.asarray(loop_a, float), np.asarray(loop_b, float)
    D = float(np.hypot(*np.asarray(d, float)))   # (all find_couplings takes of d)
    key = (a.shape, a.tobytes(), b.shape, b.tobytes(), D, ratio, shortest)
    least, cs = _FOUND.kept(key, lambda: (shortest * D, find_couplings(
        loop_a, loop_b, d, step=STEP, ratio=ratio, min_length=shortest * D)), FOUND_CACHE_SIZE)
    if min_length < least:
        return find_couplings(loop_a, loop_b, d, step=STEP, ratio=ratio, min_length=min_length)
    return [c for c in cs if c.s[-1] - c.s[0] >= min_length]


def _couplings(rings, pairs: list[tuple[int, int]], head: Head, most: int):
    """Couplings ``(coupling, ia, ib, pair)`` of the group's rings to try, best first (ring
    ``ia`` by nozzle ``pair[0]``, ring ``ib`` by ``pair[1]``): the outer ring with the inner
    one, the inner with the outer (sampled on the inner ring: round corners the two orders
    meet nozzle b's speed ratio at other samples) and the outer with itself (``ia == ib``:
    opposite stretches of one loop). A coupling that lays
    both loops whole comes as soon as it is found (the perimeter pair's distance first; that
    distance then tries no more), the ``most`` longest of the others at the end."""
    o = head.offsets
    found = []
    for pair in pairs:
        d = o[pair[1]] - o[pair[0]]
        D = float(np.hypot(*d))
        for ia, ib in ((0, 1), (1, 0), (0, 0)) if len(rings) > 1 else ((0, 0),):
            cs = _found(rings[ia], rings[ib], d, MIN_COUPLED * D)
            if cs and cs[0].closed and ia != ib:
                yield cs[0], ia, ib, pair
                break
            if cs:
                found.append((-(cs[0].length_a + cs[0].length_b), len(found), cs[0], ia, ib, pair))
    yield from (row[2:] for row in sorted(found, key=lambda r: r[:2])[:most])


def _coupled_moves(rings, feats, speeds, c, ia: int, ib: int, pair: tuple[int, int],
                   head: Head, cfg: Config, u_now: float):
    """Coupling ``c`` of ``rings[ia]`` (nozzle ``pair[0]``) and ``rings[ib]`` (``pair[1]``) as a
    :class:`~.model.CoupledPass` starting near ``u_now``, with the arcs it lays
    ``{ring: [(lo, hi)]}``; None where its moves miss ``w / 20``. A :class:`~.coupled.Chain`:
    its links' moves joined by nozzle a's solo arcs (:func:`~.coupled.chained_moves`)."""
    o = head.offsets
    speed = min(speeds[ia], speeds[ib])
    w = cfg.print.line_width
    links = [_link_moves(rings[ia], rings[ib], link, pair, o, w, speed, cfg)
             for link in (c.links if isinstance(c, Chain) else (c,))]
    if any(m is None for m in links):
        return None
    moves = links[0]
    if len(links) > 1:
        moves = chained_moves(rings[ia], links, o, line_width=w, speed=speed, machine=cfg.machine)
        if moves.deviation.max() > w / 20.0:
            return None
    cp = _coupled_pass(moves, (feats[ia], feats[ib]), speed, o, u_now)
    laid = {ia: [(float(links[0].s[0]), float(links[-1].s[-1]))]}
    for m in links:
        t0, t1 = sorted((float(m.t[0]), float(m.t[-1])))
        laid.setdefault(ib, []).append((t0, t1))
    return cp, laid


#: coupled moves :func:`_link_moves` keeps (per process): a chain's links recur in other
#: chains of the same two loops (each pair of couplings both ways round)
MOVES_CACHE_SIZE = 512
_MOVES = RecentCache()


def _link_moves(loop_a, loop_b, c: Coupling, pair: tuple[int, int], o: np.ndarray, w: float,
                speed: float, cfg: Config) -> CoupledMoves | None:
    """:func:`~.coupled.coupled_moves` of coupling ``c``, or of its longest stretch within
    ``w / 20`` where its moves leave that (:func:`_within_tolerance`); None where none keeps it.
    Remembered by the loops, the coupling, the nozzles, their offsets, width, speed and machine."""
    key = (np.asarray(loop_a).tobytes(), np.asarray(loop_b).tobytes(), c.s.tobytes(),
           c.t.tobytes(), tuple(pair), o.tobytes(), w, speed, cfg.machine.model_dump_json())
    return _MOVES.kept(key, lambda: _link_moves_planned(loop_a, loop_b, c, pair, o, w, speed, cfg),
                       MOVES_CACHE_SIZE)


def _link_moves_planned(loop_a, loop_b, c: Coupling, pair: tuple[int, int], o: np.ndarray,
                        w: float, speed: float, cfg: Config) -> CoupledMoves | None:
    """:func:`_link_moves`, planned."""
    moves = coupled_moves(loop_a, loop_b, c, o, pair, line_width=w, speed=speed,
                          machine=cfg.machine)
    if moves.deviation.max() > w / 20.0:   # the longest stretch of it that keeps w / 20
        c = _within_tolerance(loop_a, loop_b, c, moves, o[list(pair)], w / 20.0)
        if c is None:
            return None
        moves = coupled_moves(loop_a, loop_b, c, o, pair, line_width=w, speed=speed,
                              machine=cfg.machine)
        if moves.deviation.max() > w / 20.0:
            return None
    return moves


def _within_tolerance(loop_a, loop_b, c: Coupling, moves: CoupledMoves, o: np.ndarray,
                      tol: float) -> Coupling | None:
    """The longest part of coupling ``c`` between the moves of ``moves`` whose nozzles leave
    their loops by more than ``tol`` (a coupling that jumps from one branch to another where
    nozzle b sweeps loop b, near a tangency, breaks there; the rest is laid by nozzle 1), or
    None where none is ``MIN_GREEDY`` nozzle distances long (``o (2, 2)``: the pair's offsets)."""
    ring_a, ring_b = Ring(loop_a), Ring(loop_b)
    dev, _ = move_deviations(ring_a, ring_b, moves.s, moves.t, moves.u, moves.xy, o)
    bad = np.flatnonzero(dev.max(axis=1) > tol)
    cut = np.zeros(len(c.s), bool)        # a sample of c inside a bad move
    for i in bad:
        cut |= (c.s > moves.s[i] - 1e-9) & (c.s < moves.s[i + 1] + 1e-9)
    runs = np.split(np.arange(len(c.s)), np.flatnonzero(np.diff(cut.astype(int)) != 0) + 1)
    runs = [r for r in runs if not cut[r[0]] and len(r) >= 2]
    if not runs:
        return None
    best = max(runs, key=lambda r: c.s[r[-1]] - c.s[r[0]])
    D = float(np.hypot(*(o[1] - o[0])))
    if c.s[best[-1]] - c.s[best[0]] < MIN_GREEDY * D:
        return None
    return Coupling(c.s[best], c.t[best], False)


def _with_rest(coupled: list[CoupledPass], laid: dict, rings, feats, speeds, head: Head,
               closed: bool = False, tour: bool = False, chained: bool = False) -> list:
    """The coupled passes and what they leave of each ring, by nozzle 1: the pass first, then
    the leftovers; with ``tour`` (:func:`_greedy`) in runs that nozzle 1 lays on round its
    loops (:func:`_tour`). ``closed``: they lay their rings whole. ``chained`` (a plan of
    :class:`~.coupled.Chain` passes): the rings left whole go into the tour too, each run's
    piece after its pass first, a piece before a pass laid at the pass's first platform
    angle (so nozzle 1 runs on into it)."""
    o = head.offsets
    pieces = [] if closed else [(k, piece) for k in sorted(laid)
                                for piece in _rest(Ring(rings[k]), laid[k])]
    whole = [(k, np.asarray(rings[k], float)) for k in range(len(rings))
             if k not in laid] if chained else []
    if not tour:
        runs = [[coupled[0]] + [(k, piece) for k, piece in pieces]]
    else:
        runs = _tour(coupled, pieces, np.asarray(rings[0][0], float), whole)
    passes: list = []
    u = float(coupled[0].u)
    for run in runs:
        cps = [item for item in run if isinstance(item, CoupledPass)]
        u = float(cps[0].u_path[0] if chained else cps[0].u) if cps else u
        for item in run:
            if isinstance(item, CoupledPass):
                passes.append(item)
                u = float(item.u)
                continue
            k, piece = item[:2]
            laid_piece = polyline_passes(piece, 0, u, o, feats[k], speeds[k],
                                         closed=len(item) > 2)
            if tour and laid_piece and passes and isinstance(passes[-1], CoupledPass) \
                    and np.hypot(*(passes[-1].end - piece[0])) < JOIN:
                laid_piece[0] = replace(laid_piece[0], chain=True)   # nozzle 1 runs on
            passes += laid_piece
    for k in range(len(rings)):
        if k not in laid and not chained:
            ring = rotate_to_start(rings[k], passes[-1].end) if tour else rings[k]
            passes += polyline_passes(ring, 0, u, o, feats[k], speeds[k], closed=True)
    return passes


def _tour(coupled: list[CoupledPass], pieces: list[tuple[int, np.ndarray]],
          start: np.ndarray, whole: list[tuple[int, np.ndarray]] = ()) -> list[list]:
    """Runs that nozzle 1 lays without a travel: each coupled pass with the leftover pieces
    ``(ring, (m, 2) polyline)`` that end where it starts (before it) and start where it ends
    (after it), each turned round as needed; two passes that one piece joins are one run.
    The runs and the pieces left over in nearest-neighbour order from ``start`` (each next the
    one whose start, or a lone piece's either end, is nearest where nozzle 1 stands). With
    ``whole`` (rings ``(ring, (m, 2))`` laid whole, :func:`_with_rest`'s ``chained``): each
    run's piece after its pass is looked for first, and the whole rings join the order (from
    their vertex nearest where nozzle 1 stands, as ``(ring, points, True)``)."""
    free = list(range(len(pieces)))

    def take(point: np.ndarray, at_end: bool):
        """A free piece with an end at ``point``, turned to end there (``at_end``) or to start
        there; None when there is none."""
        for i in free:
            k, piece = pieces[i]
            for flip in (False, True):
                p = piece[::-1] if flip else piece
                if np.hypot(*((p[-1] if at_end else p[0]) - point)) < JOIN:
                    free.remove(i)
                    return (k, p)
        return None

    runs: list[list] = []
    for cp in coupled:
        run = [cp]
        after = take(cp.end, at_end=False) if whole else None
        before = take(cp.origin, at_end=True)
        if before is not None:
            run.insert(0, before)
        after = after if whole else take(cp.end, at_end=False)
        if after is not None:
            run.append(after)
        runs.append(run)
    # a run that ends where another starts: one run
    joined = True
    while joined and len(runs) > 1:
        joined = False
        for i, r in enumerate(runs):
            for j, q in enumerate(runs):
                if i != j and np.hypot(*(_run_end(r) - _run_start(q))) < JOIN \
                        and not (isinstance(r[-1], tuple) and isinstance(q[0], tuple)):
                    runs[i] = r + q
                    del runs[j]
                    joined = True
                    break
            if joined:
                break
    items = runs + [[pieces[i]] for i in free] + [[(k, ring, True)] for k, ring in whole]
    out: list[list] = []
    at = start
    while items:
        best = None
        for i, run in enumerate(items):
            if _whole(run[0]):            # a whole ring: from its nearest vertex
                d = float(np.hypot(*(run[0][1] - at).T).min())
                if best is None or d < best[0] - 1e-9:
                    best = (d, i, False)
                continue
            lone = len(run) == 1 and isinstance(run[0], tuple)
            for flip in ((False, True) if lone else (False,)):
                d = float(np.hypot(*((run[0][1][-1] if flip else _run_start(run)) - at)))
                if best is None or d < best[0] - 1e-9:
                    best = (d, i, flip)
        _, i, flip = best
        run = items.pop(i)
        if _whole(run[0]):
            k, ring, _ = run[0]
            run = [(k, rotate_to_start(ring, at), True)]
        elif flip:
            run = [(run[0][0], run[0][1][::-1])]
        out.append(run)
        at = _run_end(run)
    return out


def _whole(item) -> bool:
    """Whether a tour item is a ring laid whole (``(ring, points, True)``, :func:`_tour`)."""
    return isinstance(item, tuple) and len(item) == 3


def _run_start(run: list) -> np.ndarray:
    first = run[0]
    return first.origin if isinstance(first, CoupledPass) else first[1][0]


def _run_end(run: list) -> np.ndarray:
    last = run[-1]
    if isinstance(last, CoupledPass):
        return last.end
    return last[1][0] if _whole(last) else last[1][-1]   # (a whole ring ends where it starts)


def _candidate(rings, feats, speeds, c, ia: int, ib: int, pair: tuple[int, int], head: Head,
               cfg: Config, u_now: float):
    """The group's plan with coupling ``c`` of ``rings[ia]`` (nozzle ``pair[0]``) and
    ``rings[ib]`` (nozzle ``pair[1]``), or None where its moves miss ``w / 20``."""
    built = _coupled_moves(rings, feats, speeds, c, ia, ib, pair, head, cfg, u_now)
    if built is None:
        return None
    cp, laid = built
    lo, hi = laid[ia][0]
    whole = c.closed and hi - lo >= c.length_a - 1e-9   # not cut to a stretch within w / 20
    return _with_rest([cp], laid, rings, feats, speeds, head, closed=whole)


def _overlaps(arcs: list[tuple[float, float]], lo: float, hi: float, length: float) -> bool:
    """Whether arc ``(lo, hi)`` (unwrapped, ``hi >= lo``) shares more than a point with any of
    ``arcs`` on a ring of ``length``."""
    for a, b in arcs:
        # the two arcs as offsets from a: [0, b - a] and [lo - a mod L, + (hi - lo)]
        start = (lo - a) % length
        if start < (b - a) - MIN_PIECE or start + (hi - lo) > length + MIN_PIECE:
            return True
    return False


def pairs_by_distance(head: Head) -> list[list[tuple[int, int]]]:
    """:func:`_pairs_by_distance` once per head."""
    key = head.offsets.tobytes()
    if key not in _PAIRS:
        _PAIRS[key] = _pairs_by_distance(head)
    return _PAIRS[key]


_PAIRS: dict = {}


def _pairs_by_distance(head: Head) -> list[list[tuple[int, int]]]:
    """Every ordered nozzle pair ``(a, b)`` with nozzle 1 in it, grouped by their distance
    (the perimeter pair's first): a coupling at one distance can be laid by any pair of the
    group, each at its own platform angle (:func:`_nearest_pair`); nozzle 1 lays the rest of
    the loops, on from where it leaves the pass."""
    o = head.offsets
    groups: list[list[tuple[int, int]]] = []
    dists: list[float] = []
    for a, b in nozzle_pairs(head):
        dists.append(float(np.hypot(*(o[b] - o[a]))))
        groups.append([])
    for a in range(head.n):
        for b in range(head.n):
            if a == b or 0 not in (a, b):
                continue
            dist = float(np.hypot(*(o[b] - o[a])))
            k = int(np.argmin(np.abs(np.array(dists) - dist)))
            groups[k].append((a, b))
    return groups


def _nearest_pair(c, ring_a: Ring, ring_b: Ring, group: list[tuple[int, int]], head: Head,
                  u_now: float) -> tuple[int, int]:
    """The pair of ``group`` whose platform angle at the coupling's start is nearest ``u_now``
    (the least turning before the pass)."""
    o = head.offsets
    chord = ring_b.at(c.t[:1])[0] - ring_a.at(c.s[:1])[0]
    d = o[[b for _, b in group]] - o[[a for a, _ in group]]
    return group[int(np.argmin(_turns_along(d, chord, u_now)))]


def _all_couplings(rings, groups: list[list[tuple[int, int]]], head: Head,
                   swing_max: float | None = None, chains: bool = False, hopeless=None):
    """Every coupling ``(coupling, ia, ib, pairs)`` of two of the group's rings or of one
    with itself (opposite walls; an outer loop with the inner one round its corners, a hole's
    loop with another hole's), at each nozzle distance (``pairs``: the ordered nozzle pairs
    at it; both orders, sampled on ring ``ia``: a corner's extreme speed ratio is met
    at other samples), longest first; with ``swing_max`` only those whose chord turns at
    most that many degrees (:func:`~.coupled.chord_swings`); with ``chains`` instead the
    :func:`_chains` of every two distinct rings (their length on ring ``ia`` with the solo
    arcs between) but those ``hopeless(ia, ib, pairs)`` says cannot pay."""
    o = head.offsets
    found = []
    loops = [Ring(r) for r in rings] if swing_max is not None else None
    for group in groups:
        a, b = group[0]
        d = o[b] - o[a]
        D = float(np.hypot(*d))
        reach = reach_matrix(rings, D)
        for ia in range(len(rings)):
            for ib in range(len(rings)):
                if chains:
                    cs = _chains(_found(rings[ia], rings[ib], d, CHAIN_MIN * D, CHAIN_RATIO,
                                        CHAIN_MIN),
                                 ring_of(rings[ia]), ring_of(rings[ib])) \
                        if reach[ia, ib] and ia != ib \
                        and not (hopeless and hopeless(ia, ib, group)) else []
                    found += [(-c.length_a, len(found), c, ia, ib, group) for c in cs]
                    continue
                cs = _found(rings[ia], rings[ib], d, MIN_GREEDY * D) if reach[ia, ib] else []
                if swing_max is not None:
                    level = chord_swings(cs, loops[ia], loops[ib]) <= swing_max
                    cs = [c for c, ok in zip(cs, level) if ok]
                for c in cs:
                    found.append((-c.length_a, len(found), c, ia, ib, group))
    return [row[2:] for row in sorted(found, key=lambda r: r[:2])]


def _chains(couplings: list[Coupling], ring_a: Ring, ring_b: Ring) -> list[Chain]:
    """Every two ``couplings`` of loop a with another loop b that one pass can lay one after
    the other (:class:`~.coupled.Chain`): the second starts on loop a where the first ends or
    after it (its ``s`` moved on by whole laps) and ends within a lap of the first's start,
    their stretches of loop b apart."""
    out = []
    for first in couplings:
        for second in couplings:
            if second is first:
                continue
            shift = ring_a.length * math.ceil((first.s[-1] - second.s[0] - 1e-9) / ring_a.length)
            if second.s[-1] + shift - first.s[0] > ring_a.length + 1e-9:
                continue
            lo, hi = sorted((float(first.t[0]), float(first.t[-1])))
            t0, t1 = sorted((float(second.t[0]), float(second.t[-1])))
            if _overlaps([(lo, hi)], t0, t1, ring_b.length):
                continue
            out.append(Chain((first, Coupling(second.s + shift, second.t, False))))
    return out


def _nearer_first(found: list, rings, head: Head, u_now: float) -> tuple[list, list]:
    """Chains ``(chain, ia, ib, pairs)`` (:func:`_all_couplings`) whose platform angle at the
    start (nozzle 1 as nozzle a) lies within 90 degrees of ``u_now`` first, each part in its
    order (a chain and the same two loops the other way round lie half a turn apart), and
    each one's turn (:func:`_chain_turns`) in that order."""
    turns = _chain_turns(found, rings, head, u_now)
    order = sorted(range(len(found)), key=lambda k: turns[k] > 90.0)     # (stable)
    return [found[k] for k in order], [float(turns[k]) for k in order]


def _chain_turns(found: list, rings, head: Head, u_now: float) -> np.ndarray:
    """Degrees ``(k,)`` the platform turns from ``u_now`` (the short way) to where each chain
    ``(chain, ia, ib, pairs)`` of ``found`` starts, nozzle 1 as its nozzle a (:func:`_turns_along`
    for all at once: a group's rings have a few hundred chains)."""
    if not found:
        return np.zeros(0)
    o = head.offsets
    ia, ib = (np.array([row[k] for row in found]) for k in (1, 2))
    s0 = np.array([float(row[0].s[0]) for row in found])
    t0 = np.array([float(row[0].t[0]) for row in found])
    qa, qb = np.empty((len(found), 2)), np.empty((len(found), 2))
    for k in np.unique(np.r_[ia, ib]).tolist():       # each ring's points in one call
        for q, which, at in ((qa, ia, s0), (qb, ib, t0)):
            if (which == k).any():
                q[which == k] = ring_of(rings[k]).at(at[which == k])
    chord = qb - qa
    d = np.array([o[_first_partner(group)] - o[0] for *_, group in found])
    return _turns_along(d, chord, u_now)


def _first_partner(group: list[tuple[int, int]]) -> int:
    """Nozzle b of the pair of ``group`` whose nozzle a is nozzle 1 (else of its first pair)."""
    return next((q for p, q in group if p == 0), group[0][1])


def _turns_along(d: np.ndarray, chord: np.ndarray, u_now: float) -> np.ndarray:
    """Degrees ``(k,)`` the platform turns from ``u_now`` (the short way) to the angles that
    lay machine offsets ``d (k, 2)`` along part-frame chords ``chord`` (``(k, 2)``, or one
    ``(2,)`` for all)."""
    u = np.degrees(np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(chord[..., 1], chord[..., 0]))
    return np.abs((u - u_now + 180.0) % 360.0 - 180.0)


def _far_turn(rings, speeds, head: Head, cfg: Config, u_now: float):
    """``hopeless(ia, ib, pairs)``: whether every chain of rings ``ia`` (nozzle 1) and ``ib``
    at that nozzle distance lies so far in platform angle from ``u_now`` that the turn there
    costs more than nozzle 1 laying ring ``ib`` whole (the most a chain saves): the
    chord between them turns at most by the rings' radii over its length from the one
    between their centres (a cheap test before their couplings are found; rings nearer than
    their radii are always searched)."""
    o = head.offsets
    lo = np.array([r.min(axis=0) for r in rings])
    hi = np.array([r.max(axis=0) for r in rings])
    centre, radius = 0.5 * (lo + hi), 0.5 * np.hypot(*(hi - lo).T)

    def hopeless(ia: int, ib: int, group) -> bool:
        chord = centre[ib] - centre[ia]
        apart = float(np.hypot(*chord))
        if apart <= radius[ia] + radius[ib]:
            return False
        swing = math.degrees(math.asin((radius[ia] + radius[ib]) / apart))
        turn = max(0.0, float(_turns_along((o[_first_partner(group)] - o[0])[None], chord,
                                           u_now)[0]) - swing)
        return ring_of(rings[ib]).length / speeds[ib] <= _turn_seconds(turn, cfg)

    return hopeless


def _turn_seconds(degrees: float, cfg: Config) -> float:
    """Seconds the platform needs at least to turn ``degrees`` on its own (from and to its
    jerk speed, at its acceleration, up to its top speed): the least a turn costs each way."""
    m = cfg.machine
    v, a, j = m.max_speed_u, m.accel_u, min(m.jerk_u, m.max_speed_u)
    ramp = (v * v - j * j) / a                      # degrees to reach the top speed and back
    if degrees >= ramp:
        return (degrees - ramp) / v + 2.0 * (v - j) / a
    return 2.0 * (math.sqrt(degrees * a + j * j) - j) / a


def _arcs(c, ia: int, ib: int) -> dict[int, list[tuple[float, float]]]:
    """The stretches ``{ring: [(lo, hi)]}`` (unwrapped) that coupling or chain ``c`` of rings
    ``ia`` and ``ib`` lays (a chain: ring ``ia`` whole from its first link to its last)."""
    links = c.links if isinstance(c, Chain) else (c,)
    out = {ia: [(float(links[0].s[0]), float(links[-1].s[-1]))]}
    for link in links:
        out.setdefault(ib, []).append(tuple(sorted((float(link.t[0]), float(link.t[-1])))))
    return out


def _greedy(passes: list[Pass], rings, feats, speeds, head: Head, cfg: Config, layer: Layer,
            u_now: float, straight_s, swing_max: float | None = None,
            limits: tuple[int, int] = (GREEDY_TRIES, GREEDY_FAILS), chains: bool = False,
            cursor: np.ndarray | None = None):
    """Several disjoint couplings in one plan (each of a cube's loops, its opposite walls in
    turn): the longest first, each kept only where the plan with it is faster by the
    estimate than without it (``straight_s``: the straight plan's seconds, or a callable that
    times it, called once a coupling is built); ``swing_max``: of the couplings whose chord
    turns at most this much (:func:`_all_couplings`); ``limits``: at most so many tried, none
    after so many in a row that did not pay; ``chains``: of the chained couplings
    (:func:`_chains`) instead, the nearer platform angles first (:func:`_nearer_first`), each
    plan timed with the platform's turn to it from ``cursor`` (:func:`entry_seconds`), none
    built whose loop-b stretches cannot pay for that turn. ``(plan or None, its seconds)``."""
    coupled: list[CoupledPass] = []
    laid: dict[int, list[tuple[float, float]]] = {}
    best = best_time = None
    tries = fails = 0
    seen: set = set()
    lengths = [Ring(r).length for r in rings]
    most_tries, most_fails = limits
    found = _all_couplings(rings, pairs_by_distance(head), head, swing_max, chains,
                           _far_turn(rings, speeds, head, cfg, u_now) if chains else None)
    turns = [0.0] * len(found)
    if chains:
        found, turns = _nearer_first(found, rings, head, u_now)
    for (c, ia, ib, group), turn in zip(found, turns):
        if tries >= most_tries or fails >= most_fails:
            break
        if chains and not coupled and sum(link.length_b for link in c.links) / speeds[ib] \
                <= _turn_seconds(turn, cfg):
            continue   # (nozzle 1 saves at most loop b's coupled stretches: not the turn)
        wanted = _arcs(c, ia, ib)
        if any(_overlaps(laid.get(k, []), lo, hi, lengths[k])
               for k, v in wanted.items() for lo, hi in v):
            continue
        arcs_key = tuple(sorted((k, round(lo % lengths[k], 1), round(hi - lo, 1))
                                for k, v in wanted.items() for lo, hi in v))
        if arcs_key in seen:   # the same two stretches, nozzles a and b swapped
            continue
        seen.add(arcs_key)
        u = float(coupled[-1].u) if coupled else u_now
        if chains:   # nozzle 1 lays loop a whole and goes on round it
            group = [p for p in group if p[0] == 0]
        pair = _nearest_pair(c, Ring(rings[ia]), Ring(rings[ib]), group, head, u)
        built = _coupled_moves(rings, feats, speeds, c, ia, ib, pair, head, cfg, u)
        if built is None:
            continue
        cp, arcs = built
        if any(_overlaps(laid.get(k, []), lo, hi, lengths[k])
               for k, v in arcs.items() for lo, hi in v):
            continue
        tries += 1
        trial = {k: laid.get(k, []) + arcs.get(k, []) for k in set(laid) | set(arcs)}
        cand = _with_rest(coupled + [cp], trial, rings, feats, speeds, head, tour=True,
                          chained=chains)
        t = passes_seconds(cand, layer, cfg)
        if best_time is None:
            best_time = straight_s() if callable(straight_s) else straight_s
        if chains:   # (a chain's platform angle is its geometry's: the turn counts)
            t += entry_seconds(cand, passes, cfg, cursor, u_now)
        if t < best_time - 1e-6:
            coupled, laid, best, best_time = coupled + [cp], trial, cand, t
            fails = 0
        else:   # kept on trial where not much slower: the next coupling may make it pay
            if t < best_time * (1.0 + GREEDY_SLACK):
                coupled, laid = coupled + [cp], trial
            fails += 1
    return best, best_time


def _start_state(item, offsets: np.ndarray) -> tuple[np.ndarray, float]:
    """Nozzle 1's machine position ``(2,)`` and the platform angle where a plan item starts."""
    if isinstance(item, CoupledPass):
        return np.asarray(item.xy[0], float), float(item.u_path[0])
    return part_to_machine(np.asarray(item.origin, float), item.u) - offsets[0], float(item.u)


def entry_seconds(plan: list, passes: list, cfg: Config, cursor: np.ndarray | None = None,
                  u_now: float = 0.0) -> float:
    """Estimated seconds that getting to ``plan`` costs beyond getting to ``passes`` (a plan
    from ``u_now``; :func:`passes_seconds` times plans from their first travel on): the travel
    (the platform turning with it) from nozzle 1's part-frame point ``cursor`` at ``u_now`` to
    where each starts (without ``cursor``: from where ``passes`` starts). A chain's platform
    angle is its geometry's; the turn on from where it ends is not charged to it (the next
    group's travel turns with it, or the next chain is laid at about the same angle: the
    holes of featuretype's rows; charging the turn back too was slower over the program)."""
    o = cfg.head.offset_array()
    here = _start_state(passes[0], o)
    if cursor is not None:
        here = (part_to_machine(np.asarray(cursor, float), u_now) - o[0], float(u_now))

    def travel(a, b) -> float:
        (p0, u0), (p1, u1) = a, b
        u1 = u1 + 360.0 * round((u0 - u1) / 360.0)   # (the short way: U is unwound so)
        prog = estimator_program(np.stack([p0, p1]), np.array([u0, u1]), np.zeros((1, len(o))),
                                 np.array([60.0 * cfg.machine.travel_speed]), np.ones(1, bool),
                                 0.0)
        return estimate(prog, cfg.machine).total

    return travel(here, _start_state(plan[0], o)) - travel(here, _start_state(passes[0], o))


def passes_seconds(passes: list, layer: Layer, cfg: Config) -> float:
    """Estimated seconds of ``passes`` as emitted (``inf`` where they break a machine limit)."""
    tp = emit_layer(LayerPlan(layer, tuple(passes)), cfg)
    if limit_violation([tp], cfg.machine, cfg.head.offset_array()):
        return float("inf")
    return toolpath_seconds(tp, cfg)


def neighbour_groups(groups: list[list], head: Head, strategy: str = "fast") -> list[list[list]]:
    """The loop groups ``[[Loop, ...], ...]`` in runs of one or two: two groups of few
    vertices (their boxes' diagonals below twice the head's largest nozzle distance: a hole,
    a peg, one of a plate's small parts) whose centres lie about a nozzle distance apart go
    together, so that :func:`with_coupled_pairs` may lay one's loops with the other's (two
    pyramids 25 mm apart by nozzles 28.3 mm apart). Pairs by the least
    ``|centre distance - D|`` over the groups' sizes, each group in one run, at the first
    one's place; the rest alone."""
    if head.n < 2 or strategy != "fast" or len(groups) < 2:
        return [[g] for g in groups]
    o = head.offsets
    dists = np.unique(np.round(np.hypot(*(o[:, None] - o[None]).reshape(-1, 2).T), 6))[1:]
    lo = np.array([np.min([lp.points.min(axis=0) for lp in g], axis=0) for g in groups])
    hi = np.array([np.max([lp.points.max(axis=0) for lp in g], axis=0) for g in groups])
    size = np.hypot(*(hi - lo).T)                                     # (g,) box diagonals
    verts = np.array([sum(len(lp.points) for lp in g) for g in groups])
    small = np.flatnonzero((size < 2.0 * dists.max()) & (verts <= GREEDY_MAX_VERTICES // 2))
    partner: dict[int, int] = {}
    if len(small) > 1:
        c = 0.5 * (lo + hi)[small]
        gap = np.hypot(*(c[:, None] - c[None]).reshape(-1, 2).T).reshape(len(small), len(small))
        miss = np.abs(gap[..., None] - dists).min(axis=-1)              # (k, k)
        reach = 0.5 * (size[small][:, None] + size[small][None])
        score = np.where(np.triu(miss < 0.5 * reach, 1), miss / np.maximum(reach, 1e-9), np.inf)
        for flat in np.argsort(score, axis=None, kind="stable"):
            i, j = np.unravel_index(int(flat), score.shape)
            if not np.isfinite(score[i, j]):
                break
            a, b = int(small[i]), int(small[j])
            if a not in partner and b not in partner:
                partner[a], partner[b] = b, a
        _augment(partner, small, np.isfinite(score) | np.isfinite(score.T))
    runs, done = [], set()
    for k, g in enumerate(groups):
        if k not in done:
            runs.append([g] + ([groups[partner[k]]] if k in partner else []))
            done.update([k, partner.get(k, k)])
    return runs


def _augment(partner: dict[int, int], small: np.ndarray, near: np.ndarray) -> None:
    """More pairs in ``partner`` (group -> group, both ways) where a pair ``a - b`` has an
    unpaired neighbour on each side (``near (k, k) bool`` over ``small``): ``x - a`` and
    ``b - y`` instead (a row of four holes a nozzle distance apart: the outer two with the
    inner two, not the inner two alone), until there is none."""
    index = {int(g): i for i, g in enumerate(small)}
    changed = True
    while changed:
        changed = False
        for a in sorted(partner):
            b = partner[a]
            free = [int(g) for g in small if int(g) not in partner]
            x = [g for g in free if near[index[g], index[a]]]
            y = [g for g in free if near[index[g], index[b]]]
            pick = next(((p, q) for p in x for q in y if p != q), None)
            if pick is not None:
                partner.update({pick[0]: a, a: pick[0], b: pick[1], pick[1]: b})
                changed = True
                break


def with_coupled_pairs(passes: list[Pass], rings: list[np.ndarray], feats: list[Feature],
                       speeds: list[float], head: Head, cfg: Config, layer: Layer,
                       u_now: float, cache: dict | None = None,
                       cursor: np.ndarray | None = None) -> list:
    """``passes`` (the group's straight plan) or, where the estimate says it is faster, the
    plan with a coupled pass (see the module docstring). ``cache`` (one per planner: its
    ``cfg`` and head) keeps the choice for loops met again (prismatic parts repeat layers).
    Chained couplings (:func:`_chains`, groups of at most ``GREEDY_MAX_VERTICES``) are timed
    with the platform's turn to them from ``cursor`` (nozzle 1's part-frame point before the
    group) at ``u_now`` (:func:`entry_seconds`)."""
    if head.n < 2 or cfg.print.strategy != "fast" or not passes:
        return passes
    chains = sum(len(r) for r in rings) <= GREEDY_MAX_VERTICES and len(rings) > 1
    key = (tuple(r.tobytes() for r in rings), tuple(map(int, feats)), tuple(speeds),
           float(u_now), float(layer.height))
    if chains:   # (where the chains' turns are timed from)
        key += (None if cursor is None else np.asarray(cursor, float).tobytes(),)
    if cache is not None and key in cache:
        return cache[key] or passes
    best, best_time, closed = None, None, False
    for c, ia, ib, pair in _couplings(rings, nozzle_pairs(head), head, CANDIDATES):
        cand = _candidate(rings, feats, speeds, c, ia, ib, pair, head, cfg, u_now)
        if cand is None:
            continue
        if best_time is None:
            best_time = passes_seconds(passes, layer, cfg)
        t = passes_seconds(cand, layer, cfg)
        if t < best_time - 1e-6:
            best, best_time = cand, t
            if len(cand) == 1 and ia != ib and len(rings) == 2:   # one pass lays both whole
                closed = True
                break
    if not closed:
        # several open couplings together, each where it pays (walls: few vertices; on
        # curved outlines walls along them at about one platform angle)
        large = sum(len(r) for r in rings) > GREEDY_MAX_VERTICES
        straight_s = best_time if best is None and best_time is not None else None
        many, t = _greedy(passes, rings, feats, speeds, head, cfg, layer, u_now,
                          straight_s if straight_s is not None
                          else (lambda: passes_seconds(passes, layer, cfg)),
                          swing_max=SWING_MAX if large else None,
                          limits=(LARGE_TRIES, LARGE_FAILS) if large
                          else (GREEDY_TRIES, GREEDY_FAILS))
        if many is not None and (best is None or t < best_time - 1e-6):
            best, best_time = many, t
        if chains:   # round holes a little more than a nozzle distance apart
            straight_s = best_time if best is None and best_time is not None else None
            chained, t = _greedy(passes, rings, feats, speeds, head, cfg, layer, u_now,
                                 straight_s if straight_s is not None
                                 else (lambda: passes_seconds(passes, layer, cfg)),
                                 limits=(CHAIN_TRIES, CHAIN_FAILS), chains=True,
                                 cursor=cursor)
            if chained is not None and (best is None or t < best_time - 1e-6):
                best, best_time = chained, t
    if cache is not None:
        if len(cache) >= CACHE_SIZE:
            cache.clear()
        cache[key] = best
    return best or passes

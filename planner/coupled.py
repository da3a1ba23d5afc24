"""Coupled passes: two nozzles lay two loops (or stretches of loops) at once while the
platform turns (``../shared/design/coupled-pairs.md``).

Nozzle a at machine offset ``o_a`` and nozzle b at ``o_b`` (``d = o_b - o_a``, ``|d| = D``)
lay part points ``A(s)`` and ``B(t)`` at the same moment exactly when ``|B(t) - A(s)| = D``;
the platform angle is then ``U = angle(d) - angle(B - A)`` and nozzle 1's machine position
``P = R(U) A - o_a``. A *coupling* is a monotone ``t(s)`` along which that holds, with nozzle
b's speed ``|dt/ds|`` times nozzle a's within bounds.

- :func:`find_couplings` finds the couplings of two closed polylines (all circle-segment
  intersections at samples of A, vectorised, then each branch followed from sample to sample).
- :func:`coupled_moves` turns one into machine states ``(U, X, Y)`` whose linear interpolation
  (as the firmware moves) keeps both nozzles within ``w / 20`` of their loops, with per-move
  path lengths (for E) and feeds that keep U within ``max_speed_u`` / ``accel_u``.
- :func:`coupled_vs_single` times the coupled pass and the same two stretches laid one after the
  other by one nozzle, with the project's estimator (:func:`mnslice.analysis.timing.estimate`).

Arc lengths ``s`` (on A) and ``t`` (on B) are unwrapped: a position ``s`` means ``A(s mod L_A)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from mnslice.config import Config, MachineConfig
from mnslice.frames import machine_to_part, nozzle_part_positions, part_to_machine
from mnslice.gcode.model import Moves
from mnslice.analysis.timing import estimate

from .layercache import RecentCache

#: samples of every move in the dense check of the interpolated motion (16 missed a lobe's
#: move 0.0007 mm beyond w / 20 that a 64-sample read back found)
CHECK_SAMPLES = 32
#: on one loop, a partner less than this many D of arc away is the same wall or gentle curve
#: (nozzle b in line behind nozzle a), not another stretch of the loop: not a partner
SAME_LOOP_ARC = 1.1
#: mm: a circle this near a segment touches it (:func:`circle_segment_roots`' ``slack``)
TANGENT_SLACK = 1e-4
#: mm: hits of one circle nearer than this along the ring are one (a root at a vertex)
HIT_MERGE = 1e-6
#: mm: a run of samples with hits this much shorter than a coupling's least length may still
#: hold one (:func:`_in_long_runs` sums arc positions in another order than the coupling)
RUN_SLACK = 1e-6
#: fractions of a branch's step at which :func:`_continuous` looks for a partner on loop a
#: (eighths: a lobe's fold of 0.1 mm fits between quarters)
CONTINUITY = tuple(np.arange(1, 8) / 8.0)
#: mm: a gap in reach, or a fold that turns nozzle a back, narrower than this is none (a pass
#: bridges it well within ``w / 20``)
GAP_SLACK = 0.01
_CHUNK = 1 << 20   # (samples x segments) pairs per block of the circle-segment test


class Ring:
    """A closed polyline ``(m, 2)`` (no closing repeat) with its arc-length parametrisation."""

    def __init__(self, points: np.ndarray):
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        step = np.roll(pts, -1, axis=0) - pts
        keep = np.hypot(step[:, 0], step[:, 1]) > 1e-12
        self.points = pts[keep]
        self.delta = np.roll(self.points, -1, axis=0) - self.points      # (m, 2) segment vectors
        self.seg_len = np.hypot(self.delta[:, 0], self.delta[:, 1])       # (m,)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])     # (m + 1,)
        self.length = float(self.cum[-1])

    def segment(self, s: np.ndarray) -> np.ndarray:
        """Index ``(k,)`` of the segment that holds arc positions ``s (k,)`` (unwrapped)."""
        f = np.mod(s, self.length)
        return np.clip(np.searchsorted(self.cum, f, side="right") - 1, 0, len(self.seg_len) - 1)

    def at(self, s) -> np.ndarray:
        """Points ``(k, 2)`` at arc positions ``s (k,)`` (unwrapped)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        j = self.segment(s)
        lam = (np.mod(s, self.length) - self.cum[j]) / self.seg_len[j]
        return self.points[j] + lam[:, None] * self.delta[j]

    def vertices_within(self, lo: float, hi: float) -> np.ndarray:
        """Unwrapped arc positions ``(k,)`` of the vertices strictly inside ``(lo, hi)``, sorted."""
        laps = np.arange(math.floor(lo / self.length), math.floor(hi / self.length) + 1)
        v = (self.cum[:-1][None, :] + self.length * laps[:, None]).ravel()
        return np.sort(v[(v > lo + 1e-9) & (v < hi - 1e-9)])

    def piece(self, a: float, b: float) -> np.ndarray:
        """The polyline ``(k, 2)`` from arc position ``a`` to ``b`` (either way), vertices included."""
        inner = self.vertices_within(min(a, b), max(a, b))
        return self.at(np.concatenate([[a], inner if b > a else inner[::-1], [b]]))

    def wrap_diff(self, t: np.ndarray) -> np.ndarray:
        """``t`` taken into ``[-L/2, L/2)`` (the short way round the ring)."""
        return np.mod(t + 0.5 * self.length, self.length) - 0.5 * self.length


def circle_segment_roots(centre: np.ndarray, radius: float, p0: np.ndarray,
                         p1: np.ndarray, slack: float = 0.0) -> np.ndarray:
    """Where circles meet segments: ``lambda`` of ``p0 + lambda (p1 - p0)`` at distance ``radius``
    from ``centre``; all arrays broadcast over their leading axes (``(..., 2)``). A line that
    misses the circle by less than ``slack`` (mm) touches it (a double root: a tangency that
    rounding would otherwise lose).

    Returns ``(..., 2)``, the two roots in increasing order (``nan`` where the line misses)."""
    e = p1 - p0
    f = p0 - centre
    a = np.einsum("...i,...i->...", e, e)
    b = np.einsum("...i,...i->...", f, e)
    c = np.einsum("...i,...i->...", f, f) - radius * radius
    disc = b * b - a * c
    disc = np.where((disc < 0.0) & (disc >= -2.0 * radius * slack * a), 0.0, disc)
    with np.errstate(invalid="ignore", divide="ignore"):   # a segment of no length: nan
        root = np.sqrt(disc)
        return np.stack([(-b - root) / a, (-b + root) / a], axis=-1)


def _hits(ring: Ring, centres: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The arc positions on ``ring`` at distance ``radius`` from centres ``(n, 2)``: ``rows (p,)``
    (the centre of each, increasing) and ``ts (p,)`` (sorted within a centre).

    Candidates first (a segment meets the circle only if its midpoint lies within half its
    length of it: one matrix product per block), then the roots of those pairs alone."""
    n, k = len(centres), len(ring.seg_len)
    mid = ring.points + 0.5 * ring.delta
    half = 0.5 * ring.seg_len
    lo2 = np.maximum(radius - half, 0.0) ** 2
    hi2 = (radius + half) ** 2
    rows_per = max(1, _CHUNK // max(k, 1))
    rows, segs = [], []
    for r0 in range(0, n, rows_per):
        c = centres[r0:r0 + rows_per]
        d2 = (c * c).sum(axis=1)[:, None] + (mid * mid).sum(axis=1)[None, :] - 2.0 * c @ mid.T
        i, j = np.nonzero((d2 >= lo2 - 1e-9) & (d2 <= hi2 + 1e-9))
        rows.append(i + r0)
        segs.append(j)
    rows, segs = np.concatenate(rows), np.concatenate(segs)
    lam = circle_segment_roots(centres[rows], radius, ring.points[segs],
                               ring.points[segs] + ring.delta[segs], TANGENT_SLACK)  # (p, 2)
    ok = (lam >= 0.0) & (lam < 1.0)                                         # half-open: a vertex once
    pair, _ = np.nonzero(ok)
    rows = rows[pair]
    ts = ring.cum[segs[pair]] + lam[ok] * ring.seg_len[segs[pair]]
    ts = np.where(ts >= ring.length - HIT_MERGE, 0.0, ts)
    order = np.lexsort((ts, rows))
    rows, ts = rows[order], ts[order]
    again = np.r_[np.zeros(min(len(ts), 1), bool), (rows[1:] == rows[:-1]) & (np.diff(ts) < HIT_MERGE)]
    return rows[~again], ts[~again]


@dataclass(frozen=True)
class Coupling:
    """One stretch of a coupling: samples ``s (m,)`` on loop a (increasing) and ``t (m,)`` on
    loop b (monotone, either way), unwrapped, with ``|B(t_i) - A(s_i)| = D`` at every sample.
    ``closed``: both loops are laid whole (the stretch ends where it began)."""

    s: np.ndarray
    t: np.ndarray
    closed: bool = False

    @property
    def direction(self) -> int:
        """+1 when nozzle b runs along loop b's own orientation, -1 against it."""
        return 1 if self.t[-1] >= self.t[0] else -1

    @property
    def length_a(self) -> float:
        return float(self.s[-1] - self.s[0])

    @property
    def length_b(self) -> float:
        return float(abs(self.t[-1] - self.t[0]))


def chord_swings(couplings: list[Coupling], ring_a: Ring, ring_b: Ring) -> np.ndarray:
    """Degrees ``(k,)`` the chord from nozzle a's point to nozzle b's turns along each of the
    ``couplings`` of ``ring_a`` and ``ring_b`` (the platform's swing through it, its samples'
    extremes; each sample's angle taken from the coupling's first within half a turn, so a
    chord that turns further reads at least about a whole turn). One pass over all samples."""
    if not couplings:
        return np.zeros(0)
    s = np.concatenate([c.s for c in couplings])
    t = np.concatenate([c.t for c in couplings])
    start = np.cumsum([0] + [len(c.s) for c in couplings[:-1]])
    chord = ring_b.at(t) - ring_a.at(s)
    angle = np.arctan2(chord[:, 1], chord[:, 0])
    first = np.repeat(angle[start], np.diff(np.append(start, len(s))))
    rel = np.mod(angle - first + np.pi, 2.0 * np.pi) - np.pi
    return np.degrees(np.maximum.reduceat(rel, start) - np.minimum.reduceat(rel, start))


def _samples(ring: Ring, step: float) -> np.ndarray:
    """Arc positions ``(n,)`` in ``[0, L)``: every vertex, and between them at most ``step`` apart."""
    pieces = np.maximum(1, np.ceil(ring.seg_len / step).astype(int))
    j = np.repeat(np.arange(len(pieces)), pieces)
    k = np.arange(len(j)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    return ring.cum[j] + k / pieces[j] * ring.seg_len[j]


def _slopes(ring_a: Ring, ring_b: Ring, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``dt/ds (k,)`` along ``|B(t) - A(s)| = D`` at sample pairs ``(s, t)`` (the implicit
    function's derivative, ``(B - A).A' / (B - A).B'``, tangents of the segments that start there)."""
    ja, jb = ring_a.segment(s), ring_b.segment(t)
    ta = ring_a.delta[ja] / ring_a.seg_len[ja, None]
    tb = ring_b.delta[jb] / ring_b.seg_len[jb, None]
    chord = ring_b.at(t) - ring_a.at(s)
    num = np.einsum("ij,ij->i", chord, ta)
    den = np.einsum("ij,ij->i", chord, tb)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(den) > 1e-12, num / den, np.inf)


def _follow(s: np.ndarray, ts: np.ndarray, slopes: np.ndarray, starts: np.ndarray,
            period: float, ratio: tuple[float, float]):
    """Branches through the hits: ``[(first sample index, t list unwrapped)]``.

    ``s (n + 1,)`` ends with the wrap sample (``L_A``; its hits are sample 0's); sample ``i``'s
    hits on loop b (length ``period``) are ``ts[starts[i]:starts[i + 1]]`` (``starts (n + 1,)``),
    ``slopes`` holds ``dt/ds`` at every hit. Each branch goes on to the next sample's hit
    nearest its prediction (``t + dt/ds ds``; the best predicted pairs first, ties by branch
    then hit) whose step keeps ``|dt/ds|`` within ``ratio`` and its sign; hits that no branch
    takes start new branches. Python floats: a sample holds a few hits and branches, where
    numpy's per-call cost is most of the time."""
    lo, hi = ratio
    n = len(s) - 1
    count = np.diff(starts)
    with_hits = np.flatnonzero(count).tolist() + ([n] if count[0] else [])   # (n: sample 0's)
    s, ts, slopes, starts = s.tolist(), ts.tolist(), slopes.tolist(), starts.tolist()
    half = 0.5 * period
    done, active = [], []                # branch: [i0, t list, slope at last hit, step sign]
    last = -2
    for i in with_hits:
        if i != last + 1:                # samples without hits since: every branch ended
            done += active
            active = []
        last = i
        here = range(starts[i % n], starts[i % n + 1])
        if not active:                   # every hit starts a branch
            active = [[i, [ts[j]], slopes[j], 0.0] for j in here] if i < n else []
            continue
        ds = s[i] - s[i - 1]
        allowed = []                     # (cost, branch, hit, step) of the allowed steps
        for k, (_, t, slope, sign) in enumerate(active):
            for j in here:
                step = (ts[j] - t[-1] + half) % period - half     # the short way round
                r = abs(step) / ds
                if lo <= r <= hi and step * sign >= 0:
                    cost = abs(step - slope * ds)
                    if cost < math.inf:
                        allowed.append((cost, k, j, step))
        allowed.sort()
        moved, taken, keep = set(), set(), []
        for _, k, j, step in allowed:
            if k in moved or j in taken:
                continue
            br = active[k]
            br[1].append(br[1][-1] + step)
            br[2], br[3] = slopes[j], math.copysign(1.0, step)
            keep.append(br)
            moved.add(k)
            taken.add(j)
        done += [br for k, br in enumerate(active) if k not in moved]
        if i < n:
            keep += [[i, [ts[j]], slopes[j], 0.0] for j in here if j not in taken]
        active = keep
    return [(br[0], br[1]) for br in done + active]


def _join_at_wrap(branches, n: int, ring_b: Ring):
    """Join each branch that reaches the wrap sample ``n`` to the one leaving sample 0 from the
    same hit: ``[(sample indices (unwrapped past n), t, closed)]``; ``closed`` where a branch
    comes back to its own start."""
    branches = [(np.arange(i0, i0 + len(t)), np.asarray(t)) for i0, t in branches]
    starts = [k for k, (idx, _) in enumerate(branches) if idx[0] == 0]
    joined: dict[int, int] = {}                       # end branch -> start branch

    def way(t):
        return np.sign(t[-1] - t[0]) if len(t) > 1 else 0.0

    for k, (idx, t) in enumerate(branches):
        if idx[-1] != n:
            continue
        for j in starts:
            t2 = branches[j][1]
            if abs(float(ring_b.wrap_diff(t[-1] - t2[0]))) < 1e-6 and j not in joined.values() \
                    and way(t) * way(t2) >= 0:
                joined[k] = j
                break
    out = []
    for k, (idx, t) in enumerate(branches):
        j = joined.get(k)
        if j == k:
            out.append((idx, t, True))
        elif j is not None:
            t2 = branches[j][1]
            out.append((np.concatenate([idx, branches[j][0][1:] + n]),
                        np.concatenate([t, t2[1:] - t2[0] + t[-1]]), False))
        elif k not in joined.values():
            out.append((idx, t, False))
    return out


def _in_long_runs(s: np.ndarray, rows: np.ndarray, length: float,
                  min_length: float) -> np.ndarray:
    """``(p,) bool`` of the hits ``rows (p,)`` (their samples' indices into ``s (n,)``, arc
    positions on a loop of ``length``): the hit's sample lies in a run of consecutive samples
    with hits (round the loop) at least ``min_length`` long (less ``RUN_SLACK``). A branch of
    :func:`_follow` holds a hit at each of its samples, so every coupling lies within one such
    run: hits outside them start branches too short to keep (a cheap exact test first)."""
    n = len(s)
    has = np.zeros(n, bool)
    has[rows] = True
    if has.all():
        return np.ones(len(rows), bool)
    gap = int(np.flatnonzero(~has)[0])
    order = (np.arange(n) + gap + 1) % n                   # from a sample without hits: no
    pos = s[order] + np.where(order <= gap, length, 0.0)   # run wraps round in this order
    on = has[order]
    first = on & ~np.r_[False, on[:-1]]
    last = on & ~np.r_[on[1:], False]
    long = pos[last] - pos[first] >= min_length - RUN_SLACK                # (runs,)
    keep = np.zeros(n, bool)
    keep[order] = on & long[np.maximum(np.cumsum(first) - 1, 0)]
    return keep[rows]


def _lays_once(s: np.ndarray, t: np.ndarray, ring_a: Ring, ring_b: Ring, same: bool) -> int:
    """Samples of the longest prefix in which no piece of a loop is laid twice (nozzle b within
    one lap of loop b; on one loop, the arcs laid by a and by b apart)."""
    span_b = np.abs(t - t[0])
    bad = span_b > ring_b.length + 1e-6
    if same:
        L = ring_a.length
        a0, len_a = s[0], s - s[0]
        b0, len_b = np.minimum(t, t[0]), span_b
        bad |= (np.mod(b0 - a0, L) < len_a) | (np.mod(a0 - b0, L) < len_b)
    first = np.flatnonzero(bad)
    return int(first[0]) if len(first) else len(s)


def _continuous(ring_a: Ring, ring_b: Ring, s0: np.ndarray, s1: np.ndarray, t0: np.ndarray,
                t1: np.ndarray, D: float) -> np.ndarray:
    """``(k,) bool``: the step from sample ``(s0, t0)`` to ``(s1, t1)`` of a branch (``(k,)``
    each: every step of every branch at once) is one stretch of the curve
    ``|B(t) - A(s)| = D``: points of loop b between ``t0`` and ``t1`` (at ``CONTINUITY`` of
    the way) each have a partner on loop a's straight piece between ``s0`` and ``s1`` (samples
    hold every vertex of loop a), and those partners go
    on along it as nozzle b goes on, within ``GAP_SLACK``. Where nozzle b sweeps fast, near a
    tangency, :func:`_follow` may join a hit before a gap in which loop b is out of reach to
    one after it (two holes a diagonal apart: no point of loop b between is ``D`` from loop
    a), or step over a fold of the curve where nozzle a would have to turn back while nozzle
    b goes on (round lobes); every step of a true stretch keeps both."""
    f = np.asarray(CONTINUITY)
    tq = t0[:, None] + (t1 - t0)[:, None] * f                                 # (k, q)
    p0, p1 = ring_a.at(s0), ring_a.at(s1)
    lam = circle_segment_roots(ring_b.at(tq.ravel()).reshape(*tq.shape, 2), D,
                               p0[:, None, :], p1[:, None, :], GAP_SLACK)      # (k, q, 2)
    with np.errstate(invalid="ignore"):
        on = (lam >= -1e-6) & (lam <= 1.0 + 1e-6)
    miss = np.where(on, np.abs(lam - f[None, :, None]), np.inf)
    pick = np.take_along_axis(lam, np.argmin(miss, axis=-1)[..., None], axis=-1)[..., 0]
    # nozzle a goes on along its piece as nozzle b does (no fold of s(t) that turns it back)
    slack = GAP_SLACK / np.maximum(np.hypot(*(p1 - p0).T), 1e-12)
    way = np.diff(np.column_stack([np.zeros(len(pick)), pick, np.ones(len(pick))]), axis=1)
    with np.errstate(invalid="ignore"):
        onward = (way >= -slack[:, None]).all(axis=1)
    return np.isfinite(miss.min(axis=-1)).all(axis=1) & onward


def within_reach(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray,
                 D: float) -> np.ndarray:
    """Whether some point of a box ``lo_a .. hi_a`` and some point of a box ``lo_b .. hi_b``
    (``(..., 2)`` each, broadcast) can be ``D`` apart: ``(...) bool`` (a loop's bounding box:
    a cheap test before the circle-segment test)."""
    gap = np.maximum(0.0, np.maximum(lo_a - hi_b, lo_b - hi_a))
    span = np.maximum(hi_a, hi_b) - np.minimum(lo_a, lo_b)
    return (np.hypot(gap[..., 0], gap[..., 1]) <= D) & (D <= np.hypot(span[..., 0], span[..., 1]))


def reach_matrix(loops: list[np.ndarray], D: float) -> np.ndarray:
    """``(m, m) bool``: :func:`within_reach` of every two of ``loops`` (each ``(k, 2)``) at once
    (where it is False, :func:`find_couplings` finds none)."""
    lo = np.array([np.asarray(lp, float).min(axis=0) for lp in loops]).reshape(-1, 2)
    hi = np.array([np.asarray(lp, float).max(axis=0) for lp in loops]).reshape(-1, 2)
    return within_reach(lo[:, None], hi[:, None], lo[None], hi[None], D)


#: rings :func:`find_couplings` keeps (per process): one loop meets many partners and offsets
RING_CACHE_SIZE = 1024
_RINGS = RecentCache()


def ring_of(points: np.ndarray) -> Ring:
    """``Ring(points)``, remembered by the points' bytes."""
    return _RINGS.kept((points.shape, points.tobytes()), lambda: Ring(points), RING_CACHE_SIZE)


def find_couplings(loop_a: np.ndarray, loop_b: np.ndarray, d: np.ndarray, *,
                   ratio: tuple[float, float] = (0.5, 2.0), step: float = 0.5,
                   min_length: float = 1.0) -> list[Coupling]:
    """Stretches where nozzle a can lay closed polyline ``loop_a (m, 2)`` while nozzle b lays
    ``loop_b (k, 2)`` (part frame; the same array for two stretches of one loop), for the
    machine-frame offset ``d (2,) = o_b - o_a``.

    Loop a is sampled at its vertices and at most ``step`` mm apart; nozzle b's speed stays
    within ``ratio`` times nozzle a's. Stretches shorter than ``min_length`` (on loop a) are
    dropped. Sorted longest first."""
    D = float(np.hypot(*np.asarray(d, float)))
    a, b = np.asarray(loop_a, float), np.asarray(loop_b, float)
    if not within_reach(a.min(axis=0), a.max(axis=0), b.min(axis=0), b.max(axis=0), D):
        return []
    ring_a, ring_b = ring_of(a), ring_of(b)
    same = loop_a is loop_b or (np.shape(loop_a) == np.shape(loop_b)
                                and np.array_equal(loop_a, loop_b))
    s = _samples(ring_a, step)
    rows, ts = _hits(ring_b, ring_a.at(s), D)
    if same:
        far = np.abs(ring_a.wrap_diff(ts - s[rows])) >= SAME_LOOP_ARC * D
        rows, ts = rows[far], ts[far]
    if len(ts):
        long = _in_long_runs(s, rows, ring_a.length, min_length)
        rows, ts = rows[long], ts[long]
    if not len(ts):
        return []
    n = len(s)
    s_wrap = np.append(s, ring_a.length)
    slopes = _slopes(ring_a, ring_b, s[rows], ts)
    branches = _follow(s_wrap, ts, slopes, np.searchsorted(rows, np.arange(n + 1)),
                       ring_b.length, ratio)
    joined = [(np.where(idx <= n, s_wrap[np.minimum(idx, n)],
                        s[np.clip(idx - n, 0, n - 1)] + ring_a.length), t, closed)
              for idx, t, closed in _join_at_wrap(branches, n, ring_b)]
    joined = [(sv, t, closed) for sv, t, closed in joined if sv[-1] - sv[0] >= min_length]
    if not joined:   # (the stretches below are pieces of these)
        return []
    steps = [np.concatenate(col) for col in zip(*((sv[:-1], sv[1:], t[:-1], t[1:])
                                                  for sv, t, _ in joined))]
    onward = np.split(_continuous(ring_a, ring_b, *steps, D),
                      np.cumsum([len(sv) - 1 for sv, _, _ in joined])[:-1])
    out = []
    for (sv, t, closed), ok in zip(joined, onward):
        gaps = np.flatnonzero(~ok) + 1
        for sv, t in zip(np.split(sv, gaps), np.split(t, gaps)):
            m = _lays_once(sv, t, ring_a, ring_b, same)
            whole = closed and not len(gaps) and m == len(sv)
            sv, t = sv[:m], t[:m]
            if len(sv) >= 2 and sv[-1] - sv[0] >= min_length:
                out.append(Coupling(sv, t, whole))
    return sorted(out, key=lambda c: (-c.length_a, c.s[0]))


@dataclass(frozen=True)
class CoupledMoves:
    """Machine states of a coupled pass, ``m`` samples, ``m - 1`` moves between them.

    ``s``, ``t`` ``(m,)``: the samples on loops a and b; ``u`` ``(m,)`` platform angle (degrees,
    unwrapped, continuous) and ``xy`` ``(m, 2)`` nozzle 1's machine position, rounded to the
    written precision. Per move: ``lengths`` ``(m - 1, 2)`` each nozzle's part-frame path length
    (nozzle a, nozzle b: its E), ``feed`` ``(m - 1,)`` the F word (mm/min of nozzle 1, or deg/min
    where only U moves), ``duration`` ``(m - 1,)`` the planned seconds. ``deviation`` ``(2,)``:
    the largest distance of each nozzle's interpolated path from its loop found by the dense
    check; ``nozzles``: the 0-based indices of nozzles a and b."""

    s: np.ndarray
    t: np.ndarray
    u: np.ndarray
    xy: np.ndarray
    lengths: np.ndarray
    feed: np.ndarray
    duration: np.ndarray
    deviation: np.ndarray
    nozzles: tuple[int, int]

    @property
    def u_rate(self) -> np.ndarray:
        """Platform speed per move ``(m - 1,)``, deg/s."""
        return np.abs(np.diff(self.u)) / self.duration

    def u_accel(self, jerk_u: float) -> np.ndarray:
        """Platform acceleration between consecutive moves ``(m - 2,)``, deg/s^2: the change of
        its speed beyond the firmware's instant allowance ``jerk_u`` (deg/s) over the moves' time."""
        return _u_accel(np.diff(self.u), self.duration, jerk_u)


def _states(ring_a: Ring, ring_b: Ring, s: np.ndarray, t: np.ndarray,
            o: np.ndarray) -> np.ndarray:
    """``(m, 3)`` rows ``(U, X, Y)``: the platform angle (degrees, continuous) and nozzle 1's
    position that put nozzle a (offset ``o[0]``) over ``A(s)`` and nozzle b (``o[1]``) over ``B(t)``."""
    qa, qb = ring_a.at(s), ring_b.at(t)
    d, chord = o[1] - o[0], qb - qa
    u = np.unwrap(math.atan2(d[1], d[0]) - np.arctan2(chord[:, 1], chord[:, 0]))
    u = np.degrees(u - 2.0 * math.pi * round(u[0] / (2.0 * math.pi)))
    return np.column_stack([u, part_to_machine(qa, u) - o[0]])


def _local_quadratic(x: np.ndarray, y: np.ndarray, half: int = 3) -> np.ndarray:
    """``y (m, c)`` replaced by its local quadratic fit in ``x (m,)`` (the ``2 half + 1``
    nearest samples, tricube weights): smooth curves keep their shape, jitter goes."""
    m = len(x)
    idx = np.clip(np.arange(m)[:, None] + np.arange(-half, half + 1), 0, m - 1)
    dx = x[idx] - x[:, None]
    w = (1.0 - (np.abs(dx) / (np.abs(dx).max(axis=1, keepdims=True) * 1.001 + 1e-12)) ** 3) ** 3
    v = np.stack([np.ones_like(dx), dx, dx * dx], axis=-1)                  # (m, k, 3)
    lhs = np.einsum("mk,mki,mkj->mij", w, v, v) + 1e-12 * np.eye(3)
    rhs = np.einsum("mk,mki,mkc->mic", w, v, y[idx])
    return np.linalg.solve(lhs, rhs)[:, 0, :]


def _distance_to_segments(q: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Distance of points ``q (k, j, 2)`` from segment ``p0 (k, 2) -> p1 (k, 2)``: ``(k, j)``."""
    e = (p1 - p0)[:, None, :]
    f = q - p0[:, None, :]
    ee = np.maximum(np.einsum("kji,kji->kj", e, e), 1e-300)
    lam = np.clip(np.einsum("kji,kji->kj", f, e) / ee, 0.0, 1.0)
    return np.hypot(*np.moveaxis(f - lam[..., None] * e, -1, 0))


def _interpolated(u: np.ndarray, xy: np.ndarray, o: np.ndarray) -> np.ndarray:
    """Part-frame points ``(m - 1, CHECK_SAMPLES + 1, j, 2)`` of the nozzles at offsets
    ``o (j, 2)`` along each move, with X, Y and U linear in the move as the firmware moves them."""
    tau = np.linspace(0.0, 1.0, CHECK_SAMPLES + 1)
    uu = u[:-1, None] + np.diff(u)[:, None] * tau
    pp = xy[:-1, None, :] + np.diff(xy, axis=0)[:, None, :] * tau[:, None]
    q = nozzle_part_positions(pp.reshape(-1, 2), uu.ravel(), o)
    return q.reshape(len(u) - 1, len(tau), len(o), 2)


def _bending(ring: Ring, v: np.ndarray) -> np.ndarray:
    """Indices of the moves between samples ``v (m,)`` (unwrapped arc positions) whose piece
    of ``ring`` holds a vertex strictly inside (not one straight segment)."""
    lo, hi = np.minimum(v[:-1], v[1:]), np.maximum(v[:-1], v[1:])
    eps = 1e-9 * max(1.0, ring.length)

    def index(x):                      # segment index, unwrapped by laps
        return ring.segment(x) + len(ring.seg_len) * np.floor(x / ring.length)

    return np.flatnonzero((hi - lo > eps) & (index(hi - eps) > index(lo + eps)))


def move_deviations(ring_a: Ring, ring_b: Ring, s, t, u, xy, o) -> tuple[np.ndarray, np.ndarray]:
    """Per move: each nozzle's largest distance from its loop ``(m - 1, 2)`` (the nearest of
    the move's own straight piece and its neighbours') and its path length ``(m - 1, 2)``,
    by dense sampling of the interpolated motion; a move over a vertex of its loop (where no
    sample could be put there) from that piece of the loop itself."""
    q = _interpolated(u, xy, o)
    dev = np.column_stack([_nozzle_deviation(ring, v, q[:, :, j])
                           for j, (ring, v) in enumerate(((ring_a, s), (ring_b, t)))])
    step = np.diff(q, axis=1)
    lengths = np.hypot(step[..., 0], step[..., 1]).sum(axis=1)
    return dev, lengths


def _nozzle_deviation(ring: Ring, v: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Per move ``(k,)``: the largest distance of one nozzle's interpolated points ``q (k, j,
    2)`` from ``ring`` between its samples ``v (k + 1,)`` (the nearest of the move's own
    straight piece and its neighbours'; a move over a vertex: that piece of the loop itself)."""
    k = len(v) - 1
    ends = ring.at(v)
    near = [_distance_to_segments(q, ends[i], ends[i + 1])
            for i in (np.clip(np.arange(k) + step, 0, k - 1) for step in (-1, 0, 1))]
    dev = np.minimum.reduce(near).max(axis=1)
    for i in _bending(ring, v):     # a move over a vertex: its own piece of the loop
        piece = ring.piece(v[i], v[i + 1])
        qi = np.broadcast_to(q[i], (len(piece) - 1, *q.shape[1:]))
        dev[i] = _distance_to_segments(qi, piece[:-1], piece[1:]).min(axis=0).max()
    return dev


def _segment_partner(centre: np.ndarray, radius: float, p0: np.ndarray, p1: np.ndarray,
                     guess: np.ndarray, anywhere: bool = False) -> np.ndarray:
    """Per row, ``lambda (k,)`` on segment ``p0 -> p1`` at ``radius`` from ``centre (k, 2)``:
    of the roots on the segment the one nearest ``guess (k,)`` (where the partner would be
    were it linear in the other loop's position), ``nan`` where neither root is on it. Near a
    tangency both roots lie on the segment and they are near each other; the one whose side of
    the tangency the move's ends are on is the one nearer the linear guess. ``anywhere``: the
    nearest root on the segment's line, clipped to the segment (``nan`` where the line misses)."""
    lam = circle_segment_roots(centre, radius, p0, p1)                       # (k, 2)
    on = np.isfinite(lam) if anywhere else (lam >= -1e-9) & (lam <= 1.0 + 1e-9)
    miss = np.where(on, np.abs(lam - np.asarray(guess, float)[:, None]), np.inf)
    best = np.argmin(miss, axis=1)
    out = lam[np.arange(len(lam)), best]
    return np.where(np.isfinite(miss.min(axis=1)), np.clip(out, 0.0, 1.0), np.nan)


def _at_vertices(ring: Ring, s: np.ndarray) -> np.ndarray:
    """``(m,) bool``: sample ``s`` is a vertex of ``ring`` (or the stretch's first or last)."""
    f = np.mod(s, ring.length)
    j = np.clip(np.searchsorted(ring.cum, f), 1, len(ring.cum) - 1)
    near = np.minimum(np.abs(f - ring.cum[j - 1]), np.abs(f - ring.cum[j])) < 1e-9 * max(1.0, ring.length)
    near[[0, -1]] = True
    return near


def _with_b_vertices(ring_a: Ring, ring_b: Ring, c: Coupling, s: np.ndarray, t: np.ndarray,
                     D: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples ``(s, t)`` with one added where ``t`` passes each vertex of loop b, so that every
    move lays a straight piece of both loops (``s`` already holds loop a's vertices). A vertex
    whose partner on loop a lies back behind nozzle a (a small fold of the curve, round a lobe)
    gets nozzle a standing where it is: the check judges how far nozzle b then is from it."""
    v = ring_b.vertices_within(min(t[0], t[-1]), max(t[0], t[-1]))
    if not len(v):
        return s, t
    sign = c.direction
    i = np.clip(np.searchsorted(sign * t, sign * v) - 1, 0, len(t) - 2)
    lam = _segment_partner(ring_b.at(v), D, ring_a.at(s[i]), ring_a.at(s[i + 1]),
                           (v - t[i]) / (t[i + 1] - t[i]), anywhere=True)
    s_new = s[i] + lam * (s[i + 1] - s[i])
    ok = np.isfinite(lam)
    ss, tt = np.concatenate([s, s_new[ok]]), np.concatenate([t, v[ok]])
    order = np.argsort(sign * tt, kind="stable")            # along loop b, as nozzle b goes
    ss, tt = np.maximum.accumulate(ss[order]), tt[order]
    keep = np.r_[True, (np.diff(ss) > 1e-12) | (np.abs(np.diff(tt)) > 1e-12)]
    return ss[keep], tt[keep]


def _split(ring_a: Ring, ring_b: Ring, s, t, bad: np.ndarray, D: float):
    """Samples with the moves ``bad (m - 1,) bool`` halved along the loop whose nozzle goes
    the farther in them, the partner solved on the other loop's straight piece of that move
    (the root nearest halfway; by the other loop where that piece has none). Where nozzle b
    sweeps its loop while nozzle a all but stands (near a tangency, round a corner) a half
    step of ``s`` moves ``t`` by far more than half, and its root is the ill-conditioned one."""
    i = np.flatnonzero(bad)
    by_b = np.abs(t[i + 1] - t[i]) > s[i + 1] - s[i]
    half = np.full(len(i), 0.5)
    s_new, t_new = np.full(len(i), np.nan), np.full(len(i), np.nan)
    for first in (True, False):           # the loop that moves more, else the other one
        todo = np.isnan(s_new) & (by_b == first)
        k = i[todo]
        t_mid = 0.5 * (t[k] + t[k + 1])
        lam = _segment_partner(ring_b.at(t_mid), D, ring_a.at(s[k]), ring_a.at(s[k + 1]),
                               half[todo])
        s_new[todo], t_new[todo] = s[k] + lam * (s[k + 1] - s[k]), np.where(np.isfinite(lam), t_mid, np.nan)
        todo = np.isnan(s_new) & (by_b != first)
        k = i[todo]
        s_mid = 0.5 * (s[k] + s[k + 1])
        lam = _segment_partner(ring_a.at(s_mid), D, ring_b.at(t[k]), ring_b.at(t[k + 1]),
                               half[todo])
        t_new[todo], s_new[todo] = t[k] + lam * (t[k + 1] - t[k]), np.where(np.isfinite(lam), s_mid, np.nan)
    ok = np.isfinite(s_new) & np.isfinite(t_new)
    return np.insert(s, i[ok] + 1, s_new[ok]), np.insert(t, i[ok] + 1, t_new[ok])


def _u_accel(du: np.ndarray, T: np.ndarray, jerk_u: float) -> np.ndarray:
    """``(k - 1,)`` deg/s^2 between moves turning U by ``du (k,)`` in ``T (k,)`` seconds: the
    speed change beyond ``jerk_u`` (which the firmware takes at once) over the mean move time."""
    jump = np.abs(np.diff(du / T))
    return np.maximum(jump - jerk_u, 0.0) / (0.5 * (T[:-1] + T[1:]))


def _durations(lengths: np.ndarray, du: np.ndarray, dxy: np.ndarray, speed: float,
               machine: MachineConfig) -> np.ndarray:
    """Seconds per move ``(k,)``: the faster nozzle at ``speed``, slowed where U (speed or
    acceleration between moves) or the head's X/Y speed would exceed the machine's limits."""
    T = np.maximum.reduce([lengths.max(axis=1) / speed, np.abs(du) / machine.max_speed_u,
                           np.hypot(dxy[:, 0], dxy[:, 1]) / machine.max_speed_xy,
                           np.full(len(du), 1e-9)])
    for _ in range(200):
        alpha = _u_accel(du, T, machine.jerk_u)
        over = np.flatnonzero(alpha > machine.accel_u * (1.0 + 1e-6))
        if not len(over):
            break
        grow = np.ones(len(T))
        f = np.sqrt(alpha[over] / machine.accel_u) * (1.0 + 1e-6)
        np.maximum.at(grow, over, f)
        np.maximum.at(grow, over + 1, f)
        T = T * grow
    return T


def _exact(ring_a: Ring, ring_b: Ring, s, t, o, tol: float, D: float, digits: int,
           max_rounds: int):
    """Samples refined until the exact states (rounded as written) keep both nozzles within
    ``tol``: ``s, t, states (m, 3), dev (m - 1, 2), lengths (m - 1, 2)``."""
    for rounds in range(max_rounds + 1):
        st = np.round(_states(ring_a, ring_b, s, t, o), digits)
        dev, lengths = move_deviations(ring_a, ring_b, s, t, st[:, 0], st[:, 1:], o)
        bad = (dev.max(axis=1) > tol) & (np.maximum(np.diff(s), np.abs(np.diff(t))) > 1e-4)
        if not bad.any() or rounds == max_rounds:     # the states of these samples
            break
        s, t = _split(ring_a, ring_b, s, t, bad, D)
    return s, t, st, dev, lengths


#: runs of moves with the head standing still tried for a loop about the platform axis
#: (:func:`_standing`): the whole pass, else it in a few runs with a move of the head between
STANDING_PIECES = (1, 2, 3, 4, 6)


def _smoothed(ring_a: Ring, ring_b: Ring, s, t, o, exact: np.ndarray, checked: tuple,
              tol: float, digits: int):
    """States ``(m, 3)`` smoothed where that keeps both nozzles within ``tol`` (the exact ones
    elsewhere): on polygonal loops the exact head position jitters by a fraction of ``tol``
    from vertex to vertex, and the firmware plans by the X/Y speed of each move. With their
    :func:`move_deviations` ``(dev, lengths)`` (``checked``: the exact states')."""
    if len(s) < 4:
        return exact, checked
    smooth = _local_quadratic(s, _states(ring_a, ring_b, s, t, o))
    use = np.ones(len(s), bool)
    use[[0, -1]] = False                       # the stretch starts and ends exactly
    while True:
        st = np.round(np.where(use[:, None], smooth, exact), digits)
        dev, lengths = move_deviations(ring_a, ring_b, s, t, st[:, 0], st[:, 1:], o)
        ends = np.union1d(*[np.flatnonzero(dev.max(axis=1) > tol) + k for k in (0, 1)])
        if not use[ends].any():                # within tol, or as exact as it gets
            return st, (dev, lengths)
        use[ends] = False


def _held(states: np.ndarray, within: float) -> np.ndarray:
    """``states (m, 3)`` with the head kept where it is while it would move less than
    ``within`` from there: near the platform axis it all but stands while U turns, and moves
    of a few microns with U (rounding) make the firmware plan by a jittering X/Y speed."""
    out = states.copy()
    here = out[0, 1:]
    for i in range(1, len(out)):
        if np.hypot(*(states[i, 1:] - here)) > within:
            here = states[i, 1:]
        out[i, 1:] = here
    return out


def _standing(ring_a: Ring, ring_b: Ring, s: np.ndarray, t: np.ndarray, states: np.ndarray,
              o: np.ndarray, digits: int, pieces: int = 1) -> np.ndarray | None:
    """``states (m, 3)`` with the head standing still, U as it is, through each of ``pieces``
    runs of moves (one move of the head between two), or None where there are too few moves
    or no standing point: a loop about the platform axis laid by turning U alone. The moves then turn
    U only: the firmware plans a U-only move in degrees and a move with X/Y in millimetres of
    X/Y, and slows to a near stop where they meet (a head that creeps a few microns now and
    then, or one whose exact path zigzags by the section's facets). In each run the head stands
    where the nozzles stray least from their loops (:func:`_standing_point`)."""
    m = len(s)
    if m < 2 * pieces + 1:
        return None
    ends = np.linspace(0, m - 1, pieces + 1).round().astype(int)
    out = states.copy()
    for p in range(pieces):
        lo, hi = ends[p] + (p > 0), ends[p + 1]          # samples lo..hi; the move before lo jumps
        h = _standing_point(ring_a, ring_b, s[lo:hi + 1], t[lo:hi + 1], states[lo:hi + 1, 0], o)
        if h is None:
            return None
        out[lo:hi + 1, 1:] = np.round(h, digits)
    return out


def _standing_within(ring_a: Ring, ring_b: Ring, s, t, exact: np.ndarray, o: np.ndarray,
                     tol: float, digits: int) -> tuple:
    """``(states, (dev, lengths))`` of the fewest runs of ``STANDING_PIECES`` with the head
    standing (:func:`_standing`) that keep both nozzles within ``tol``, or ``(None, None)``
    (a head that already stands, or moves more than ``4 tol`` in all)."""
    span = np.ptp(exact[:, 1:], axis=0).max()
    if span == 0.0 or span > 4.0 * tol:
        return None, None
    for k in STANDING_PIECES:
        st = _standing(ring_a, ring_b, s, t, exact, o, digits, k)
        if st is None:
            return None, None
        checked = move_deviations(ring_a, ring_b, s, t, st[:, 0], st[:, 1:], o)
        if checked[0].max() <= tol:
            return st, checked
    return None, None


def _standing_point(ring_a: Ring, ring_b: Ring, s: np.ndarray, t: np.ndarray, u_deg: np.ndarray,
                    o: np.ndarray) -> np.ndarray | None:
    """The head position ``(2,)`` at which the nozzles, turned through ``u_deg (m,)`` from
    sample to sample, stray least from the lines of their loops' segments (each nozzle's part
    point ``R(-U) (H + o)`` is linear in ``H``; five points a move): a linear programme in
    ``(H, stray)``; None where it has no solution."""
    tau = np.linspace(0.0, 1.0, 5)
    u = (u_deg[:-1, None] + np.diff(u_deg)[:, None] * tau).ravel()           # (k,)
    rows, rhs = [], []
    for ring, v, off in ((ring_a, s, o[0]), (ring_b, t, o[1])):
        seg = np.repeat(ring.segment(0.5 * (v[:-1] + v[1:])), len(tau))
        d = ring.delta[seg] / ring.seg_len[seg][:, None]
        n = np.column_stack([-d[:, 1], d[:, 0]])                                # part frame
        row = part_to_machine(n, u)                       # n . R(-U) H = (R(U) n) . H
        gap = np.einsum("ij,ij->i", n, ring.points[seg] - machine_to_part(off, u))
        rows += [np.column_stack([row, -np.ones(len(u))]), np.column_stack([-row, -np.ones(len(u))])]
        rhs += [gap, -gap]
    from scipy.optimize import linprog    # (0.4 s to import: only where a loop is about the axis)

    best = linprog([0.0, 0.0, 1.0], A_ub=np.vstack(rows), b_ub=np.concatenate(rhs),
                   bounds=[(None, None), (None, None), (0.0, None)], method="highs")
    return best.x[:2] if best.status == 0 else None


def _timed(st: np.ndarray, lengths: np.ndarray, speed: float, machine: MachineConfig):
    """Durations ``(k,)`` and F words ``(k,)`` for the moves between states ``st (k + 1, 3)``
    (mm/min of nozzle 1, or deg/min where only U moves)."""
    dxy, du = np.diff(st[:, 1:], axis=0), np.diff(st[:, 0])
    T = _durations(lengths, du, dxy, speed, machine)
    head = np.hypot(dxy[:, 0], dxy[:, 1])
    return T, 60.0 * np.where(head > 0, head, np.abs(du)) / T


def coupled_moves(loop_a: np.ndarray, loop_b: np.ndarray, coupling: Coupling,
                  offsets: np.ndarray, nozzles: tuple[int, int], *, line_width: float,
                  speed: float, machine: MachineConfig, digits: int = 3,
                  max_rounds: int = 30) -> CoupledMoves:
    """Machine states for ``coupling`` of ``loop_a`` (nozzle ``nozzles[0]``) and ``loop_b``
    (``nozzles[1]``), head ``offsets (n, 2)``, laid at ``speed`` mm/s (the faster nozzle).

    Moves end at every vertex of both loops; moves where a nozzle's interpolated path leaves its
    loop by more than ``line_width / 20`` are halved until none does (at most ``max_rounds``
    times; ``deviation`` says if that was not enough). Of these exact states, the states
    smoothed where that stays within the bound, and those with the head held still through
    motions below ``tol / 4`` or ``tol / 2``, and with the head standing still through the
    whole pass or a few runs of it (:func:`_standing_within`) (each where within the bound),
    the one the project's
    estimator times fastest is kept. States are rounded to ``digits`` decimals (as written)
    before they are checked. Feeds: the faster nozzle at ``speed``, slower where the platform's
    ``max_speed_u`` / ``accel_u`` (beyond ``jerk_u`` between moves) or ``max_speed_xy`` need it."""
    ring_a, ring_b = Ring(loop_a), Ring(loop_b)
    o = np.asarray(offsets, float)[list(nozzles)]
    D = float(np.hypot(*(o[1] - o[0])))
    keep = _at_vertices(ring_a, coupling.s)
    s, t = _with_b_vertices(ring_a, ring_b, coupling, coupling.s[keep], coupling.t[keep], D)
    tol = line_width / 20.0
    s, t, exact, dev, lengths = _exact(ring_a, ring_b, s, t, o, tol, D, digits, max_rounds)
    smooth, checked = _smoothed(ring_a, ring_b, s, t, o, exact, (dev, lengths), tol, digits)
    tried = [(exact, (dev, lengths)), (smooth, checked),
             (_held(smooth, 0.25 * tol), None), (_held(smooth, 0.5 * tol), None),
             _standing_within(ring_a, ring_b, s, t, exact, o, tol, digits)]
    best, seen = None, []
    for st, checked in tried:
        if st is None:
            continue
        if any(np.array_equal(st, other) for other in seen):   # the same states: no faster
            continue
        seen.append(st)
        dev, lengths = checked or move_deviations(ring_a, ring_b, s, t, st[:, 0], st[:, 1:], o)
        if st is not exact and dev.max() > tol:
            continue
        T, feed = _timed(st, lengths, speed, machine)
        moves = CoupledMoves(s, t, st[:, 0], st[:, 1:], lengths, feed, T, dev.max(axis=0),
                             tuple(nozzles))
        cost = estimate(estimator_program(moves.xy, moves.u, np.zeros((len(T), 1)), feed,
                                 np.zeros(len(T), bool), 0.0), machine).total
        if best is None or cost < best[0] - 1e-9:
            best = (cost, moves)
    return best[1]


@dataclass(frozen=True)
class Chain:
    """Couplings of one loop a with one loop b laid as one pass (:func:`chained_moves`):
    ``links`` in order along loop a (``s`` unwrapped, increasing from link to link, within one
    lap), their stretches of loop b apart. Between two links nozzle a lays loop a on alone
    while the platform turns, so nozzle 1's bead runs on round loop a (two round holes a
    little more than a nozzle distance apart: the two halves that fold near the line of
    centres). ``s``, ``t``: the links' samples one after the other (``t`` jumps between them)."""

    links: tuple[Coupling, ...]
    closed: bool = False      # (as :class:`Coupling`'s: a chain never lays loop b whole)

    @property
    def s(self) -> np.ndarray:
        return np.concatenate([c.s for c in self.links])

    @property
    def t(self) -> np.ndarray:
        return np.concatenate([c.t for c in self.links])

    @property
    def direction(self) -> int:
        return self.links[0].direction

    @property
    def length_a(self) -> float:
        return float(self.links[-1].s[-1] - self.links[0].s[0])

    @property
    def length_b(self) -> float:
        return float(sum(c.length_b for c in self.links))


def solo_arc(ring: Ring, s0: float, s1: float, start: np.ndarray, end: np.ndarray,
             o_a: np.ndarray, tol: float, digits: int = 3, max_rounds: int = 30):
    """Machine states from ``start`` to ``end`` (rows ``(U, X, Y)``, as written) along which
    the nozzle at offset ``o_a (2,)`` lays ``ring`` from arc position ``s0`` to ``s1 >= s0``
    while the platform turns from ``start``'s U to ``end``'s, U linear in arc length; moves
    are halved until the interpolated motion keeps that nozzle within ``tol`` of the ring (at
    most ``max_rounds`` times). ``(s (m,), states (m, 3), deviation (m - 1,), lengths (m - 1,))``."""
    s = np.concatenate([[s0], ring.vertices_within(s0, s1), [s1]])
    span = max(s1 - s0, 1e-12)
    o = np.asarray(o_a, float).reshape(1, 2)
    for rounds in range(max_rounds + 1):
        u = start[0] + (end[0] - start[0]) * (s - s0) / span
        st = np.round(np.column_stack([u, part_to_machine(ring.at(s), u) - o[0]]), digits)
        st[0], st[-1] = start, end
        q = _interpolated(st[:, 0], st[:, 1:], o)
        dev = _nozzle_deviation(ring, s, q[:, :, 0])
        bad = (dev > tol) & (np.diff(s) > 1e-4)
        if not bad.any() or rounds == max_rounds:
            break
        s = np.insert(s, np.flatnonzero(bad) + 1, 0.5 * (s[:-1] + s[1:])[bad])
    step = np.diff(q[:, :, 0], axis=1)
    return s, st, dev, np.hypot(step[..., 0], step[..., 1]).sum(axis=1)


def chained_moves(loop_a: np.ndarray, links: list[CoupledMoves], offsets: np.ndarray, *,
                  line_width: float, speed: float, machine: MachineConfig,
                  digits: int = 3) -> CoupledMoves:
    """The coupled moves ``links`` (of one :class:`Chain`: loop a by nozzle ``nozzles[0]``,
    in order along it, ``s`` increasing) as one pass: from each link's last state to the
    next's first, nozzle a lays loop a on alone (:func:`solo_arc`: within ``line_width / 20``)
    while U turns, nozzle b laying nothing (path length 0: it stays primed, E 0). The feeds are
    planned again over the whole pass (:func:`_timed`: U's speed and acceleration across the
    joints). ``t`` is nan on the solo moves' inner samples; ``deviation`` the largest of all."""
    ring = Ring(loop_a)
    nozzles = links[0].nozzles
    o_a = np.asarray(offsets, float)[nozzles[0]]
    first = links[0]
    s, t = [first.s], [first.t]
    states, lengths = [np.column_stack([first.u, first.xy])], [first.lengths]
    dev = [first.deviation]
    for nxt in links[1:]:
        start = states[-1][-1]
        u = nxt.u + 360.0 * round((float(start[0]) - float(nxt.u[0])) / 360.0)
        st_next = np.column_stack([u, nxt.xy])
        arc_s, arc_st, arc_dev, arc_len = solo_arc(ring, float(s[-1][-1]), float(nxt.s[0]),
                                                   start, st_next[0], o_a, line_width / 20.0,
                                                   digits)
        s += [arc_s[1:], nxt.s[1:]]
        t += [np.r_[np.full(len(arc_s) - 2, np.nan), nxt.t[0]], nxt.t[1:]]
        states += [arc_st[1:], st_next[1:]]
        lengths += [np.column_stack([arc_len, np.zeros(len(arc_len))]), nxt.lengths]
        dev += [np.array([arc_dev.max(), 0.0]), nxt.deviation]
    st, lengths = np.vstack(states), np.vstack(lengths)
    T, feed = _timed(st, lengths, speed, machine)
    return CoupledMoves(np.concatenate(s), np.concatenate(t), st[:, 0], st[:, 1:], lengths,
                        feed, T, np.max(dev, axis=0), nozzles)


@dataclass(frozen=True)
class StretchTimes:
    """Estimated seconds (trapezoidal, the project's estimator) to lay a coupled stretch with
    both nozzles at once (``coupled``) and with nozzle 1 alone, loop a's stretch, a travel,
    then loop b's (``single``), the platform standing."""

    coupled: float
    single: float


def estimator_program(points: np.ndarray, u: np.ndarray, e: np.ndarray, feed: np.ndarray,
             rapid: np.ndarray, z: float) -> SimpleNamespace:
    """A program of ``k`` moves through machine states ``points (k + 1, 2)``, ``u (k + 1,)``:
    per move ``e (k, n)``, ``feed (k,)`` (F), ``rapid (k,)`` — what the estimator reads."""
    k = len(feed)
    xyzu = np.column_stack([points, np.full(len(points), z), u])
    zeros = np.zeros(k, dtype=np.int64)
    moves = Moves(start=xyzu[:-1], end=xyzu[1:], e=e, feed=feed, dwell=np.zeros(k),
                  layer=zeros, feature=zeros, line=np.arange(1, k + 1), rapid=rapid)
    return SimpleNamespace(moves=moves, machine_limits={})


def coupled_vs_single(loop_a: np.ndarray, loop_b: np.ndarray, moves: CoupledMoves,
                      offsets: np.ndarray, cfg: Config, speed: float,
                      height: float | None = None) -> StretchTimes:
    """Time the coupled pass ``moves`` and the same two stretches by nozzle 1 alone at the
    pass's first platform angle (``speed`` mm/s, a ``travel_speed`` hop between), both with
    :func:`mnslice.analysis.timing.estimate` for ``cfg.machine``. Primes and retractions, the same
    for both, are left out."""
    h = cfg.print.layer_height if height is None else height
    e_mm = cfg.e_per_mm(h)
    n = len(offsets)
    e = np.zeros((len(moves.feed), n))
    e[:, list(moves.nozzles)] = moves.lengths * e_mm
    coupled = estimator_program(moves.xy, moves.u, e, moves.feed, np.zeros(len(moves.feed), bool), h)
    u0 = float(moves.u[0])
    pa = Ring(loop_a).piece(moves.s[0], moves.s[-1])
    pb = Ring(loop_b).piece(moves.t[0], moves.t[-1])
    path = part_to_machine(np.vstack([pa, pb]), u0) - np.asarray(offsets, float)[0]
    step = np.hypot(*np.diff(path, axis=0).T)
    hop = np.zeros(len(step), bool)
    hop[len(pa) - 1] = True
    e1 = np.zeros((len(step), n))
    e1[:, 0] = np.where(hop, 0.0, step * e_mm)
    feed = 60.0 * np.where(hop, cfg.machine.travel_speed, speed)
    single = estimator_program(path, np.full(len(path), u0), e1, feed, hop, h)
    return StretchTimes(estimate(coupled, cfg.machine).total, estimate(single, cfg.machine).total)

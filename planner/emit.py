"""A layer's passes -> its :class:`~.toolpath.Toolpath` (every move, prime and retraction).

Each pass becomes one move per interval between consecutive on/off events, every nozzle's E
its own length on that interval times ``w h / A_filament`` (0 when off). Priming follows the
strategy: ``thesis`` primes each nozzle at its start and retracts it at its stop with the head
standing (thesis 3.2.4); ``fast`` primes a pass's nozzles together before it moves and
retracts each on the move right after its stop (after its last one, so a nozzle that stops and
starts again within the pass stays primed between). A chain of passes at one U that several
nozzles lay (a honeycomb or gyroid row, one pass per edge) is one such pass: all its nozzles
prime at its start, each retracts on the move after its last deposit in the chain, and it is
emitted in bulk. Between passes the platform turns and the head
travels with every nozzle retracted, except where a pass continues the last one (chained) or
a one-nozzle pass follows a short hop. Runs of one-nozzle edges at one U (loops, polylines,
one-nozzle zig-zags) are emitted in bulk.
"""

from __future__ import annotations

import numpy as np

from mnslice.config import Config
from mnslice.features import NO_FEATURE
from mnslice.frames import part_to_machine

from .model import CoupledPass, LayerPlan, Pass
from .toolpath import WORD_E, WORD_F, WORD_G1, WORD_U, WORD_XY, WORD_Z, MoveKind, Toolpath

EPS = 5e-4  # mm: events closer than this merge (positions are written to 1e-3)

_LAYER, _TRAVEL, _RETRACT, _PRIME, _DEPOSIT = (int(k) for k in MoveKind)
_W_MOVE = WORD_XY | WORD_E | WORD_F
_W_GAP = WORD_XY | WORD_F


def _pass_moves(passes, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The moves of straight passes, one per interval between consecutive on/off events of a
    pass (events closer than ``EPS`` merge; a one-nozzle pass over its whole length is one move):
    ``pass_of (R,)`` the pass of each move (index into ``passes``), track positions ``s0, s1
    (R,)`` of its ends and ``dep (R, n)`` the nozzles depositing on it."""
    P = len(passes)
    length = np.array([p.length for p in passes], dtype=float)
    counts = np.array([len(p.spans) for p in passes])
    spans = np.concatenate([p.spans for p in passes]).reshape(-1, 3)
    owner = np.repeat(np.arange(P), counts)
    simple = (counts == 1) & (spans[np.cumsum(counts) - 1, 1] <= EPS) & \
        (spans[np.cumsum(counts) - 1, 2] >= length - EPS)
    timed = ~simple[owner]                                   # spans whose ends are events
    values = np.concatenate([np.zeros(P), length, spans[timed, 1], spans[timed, 2]])
    who = np.concatenate([np.arange(P), np.arange(P), owner[timed], owner[timed]])
    g = np.round(values / EPS)
    keep = (g * EPS >= -EPS) & (g * EPS <= length[who] + EPS)
    g = g.astype(np.int64)
    g_max = int(g[keep].max())
    base = g_max + 4                  # keys of pass p: (p + 1) * base + g, g in [-1, g_max]
    key = np.unique((who[keep] + 1) * base + g[keep])        # sorted by pass, then position
    ev_pass = key // base - 1
    ev = (key - (ev_pass + 1) * base).astype(float) * EPS
    last = np.r_[np.flatnonzero(np.diff(ev_pass)), len(key) - 1]
    exact = simple[ev_pass[last]]
    ev[last[exact]] = length[ev_pass[last[exact]]]           # a simple pass: [0, length] exactly
    span_g = np.clip(np.round(spans[:, 1:] / EPS), -2, g_max + 1).astype(np.int64)
    span_g[simple[owner]] = (-2, g_max + 1)                  # from first to last event
    on = np.searchsorted(key, (owner + 1) * base + span_g[:, 0])
    off = np.searchsorted(key, (owner + 1) * base + span_g[:, 1])
    count = np.zeros((len(key) + 1, n), np.int32)
    k = spans[:, 0].astype(int)
    np.add.at(count, (on, k), 1)
    np.add.at(count, (off, k), -1)
    dep = np.cumsum(count, axis=0)[:-1] > 0
    inner = np.ones(len(key), bool)
    inner[last] = False                                      # no move from one pass to the next
    t = np.flatnonzero(inner)
    return ev_pass[t], ev[t], ev[t + 1], dep[t]


class _LayerPasses:
    """One layer's passes as arrays (``P`` passes), for grouping in bulk.

    ``start``/``end``: machine points of nozzle 1 at each pass's ends, rounded as written
    ``(P, 2)`` (``start_raw`` unrounded); ``simple``: one nozzle over the whole pass;
    ``nozzle``: its first span's nozzle; ``hop``: pass p starts a short one-nozzle hop after
    pass p - 1 (``hop[0]`` False); ``e``: each edge's E as if it starts where the last one
    ended (chained) or at its own start (``nominal_start``; a run fixes its first).
    """

    def __init__(self, passes: tuple[Pass, ...], min_hop: float, hops_allowed: bool, e_per_mm: float,
                 line_width: float):
        P = len(passes)
        self.passes = passes
        origin = np.array([p.origin for p in passes], dtype=float).reshape(P, 2)
        direction = np.array([p.direction for p in passes], dtype=float).reshape(P, 2)
        self.length = np.array([p.length for p in passes], dtype=float)
        self.u = np.array([p.u for p in passes], dtype=float)
        self.chain = np.array([p.chain for p in passes], dtype=bool)
        self.feature = np.array([int(p.feature) for p in passes], dtype=int)
        self.speed = np.array([p.speed for p in passes], dtype=float)
        width = np.array([p.width for p in passes], dtype=float)
        self.scale = np.where(width > 0, width / line_width, 1.0)   # bead width / line width
        n_spans = np.array([len(p.spans) for p in passes])
        first = np.array([p.spans[0] for p in passes], dtype=float).reshape(P, 3)
        self.nozzle = first[:, 0].astype(int)
        self.k_min = np.array([p.spans[:, 0].min() for p in passes], dtype=int)
        self.k_max = np.array([p.spans[:, 0].max() for p in passes], dtype=int)
        end = origin + self.length[:, None] * direction
        self.simple = (n_spans == 1) & (first[:, 1] <= EPS) & (first[:, 2] >= self.length - EPS)
        single = n_spans == 1
        for i in np.flatnonzero(~single):
            k = passes[i].spans[:, 0]
            single[i] = k.min() == k.max()
        self.start_raw = part_to_machine(origin, self.u)
        self.start = np.round(self.start_raw, 3)
        self.end = np.round(part_to_machine(end, self.u), 3)
        hop = np.zeros(P, bool)
        if hops_allowed and P > 1:
            gap = origin[1:] - end[:-1]
            hop[1:] = (single[1:] & single[:-1] & (self.nozzle[1:] == self.nozzle[:-1])
                       & (self.u[1:] == self.u[:-1])
                       & (gap[:, 0] * gap[:, 0] + gap[:, 1] * gap[:, 1] < min_hop * min_hop))
        self.hop = hop
        nominal = self.start.copy()
        chained = self.chain.copy()
        chained[0] = False
        nominal[1:][chained[1:]] = self.end[:-1][chained[1:]]
        self.nominal_start = nominal
        self.e = np.hypot(*(self.end - nominal).T) * e_per_mm * self.scale

    def groups(self, chains: bool) -> list[tuple[int, int, bool]]:
        """``[i, j)`` ranges and whether they are a chained run of several nozzles (with
        ``chains``: passes at one U and feature, each chained to the previous one, that more
        than one nozzle lays), else runs of simple passes (same U, feature and nozzle, each
        chained to or a short hop after the previous one) and every other pass on its own."""
        P = len(self.passes)
        joins = np.zeros(P, bool)
        if P > 1:
            joins[1:] = (self.simple[1:] & self.simple[:-1] & (self.u[1:] == self.u[:-1])
                         & (self.feature[1:] == self.feature[:-1])
                         & (self.nozzle[1:] == self.nozzle[:-1])
                         & (self.chain[1:] | self.hop[1:]))
        if chains and P > 1:
            same = self._continues()
            multi = self._in_multi_chain(same)
            joins[1:] &= ~multi[1:] & ~multi[:-1]
            joins[1:] |= multi[1:] & same[1:]
        else:
            multi = np.zeros(P, bool)
        starts = np.flatnonzero(~joins)
        ends = np.r_[starts[1:], P]
        return list(zip(starts.tolist(), ends.tolist(), multi[starts].tolist()))

    def _continues(self) -> np.ndarray:
        """``(P,)`` pass p is chained to p - 1 at the same U, feature and nozzle features."""
        same = np.zeros(len(self.passes), bool)
        same[1:] = (self.chain[1:] & (self.u[1:] == self.u[:-1])
                    & (self.feature[1:] == self.feature[:-1])
                    & np.array([a.nozzle_features == b.nozzle_features
                                for a, b in zip(self.passes[:-1], self.passes[1:])], bool))
        return same

    def _in_multi_chain(self, same: np.ndarray) -> np.ndarray:
        """``(P,)`` the passes in runs of two or more continuing passes (``same``) that more
        than one nozzle lays."""
        starts = np.flatnonzero(~same)
        size = np.diff(np.r_[starts, len(same)])
        several = np.minimum.reduceat(self.k_min, starts) != np.maximum.reduceat(self.k_max, starts)
        return np.repeat(several & (size > 1), size)


class _Emitter:
    """Collects one layer's rows (flat lists, turned into arrays once by :meth:`toolpath`).

    The state is the head position ``pos`` (rounded as written), the platform angle ``u``, the
    nozzles' primed state and the feature in force."""

    def __init__(self, cfg: Config, n: int, plan: LayerPlan):
        m = cfg.machine
        self.n = n
        self.layer = plan.layer
        self.thesis = cfg.print.strategy == "thesis"
        self.r = m.retract_length
        self.f_retract = m.retract_speed * 60.0
        self.f_travel = m.travel_speed * 60.0
        self.f_rotate = m.rotation_speed * 60.0
        self.e_per_mm = cfg.e_per_mm(plan.layer.height)
        self.kind: list[int] = []
        self.words: list[int] = []
        self.x: list[float] = []
        self.y: list[float] = []
        self.u_col: list[float] = []
        self.feed: list[float] = []
        self.feat: list[int] = []
        self.e_row: list[int] = []    # the nonzero E values: row, nozzle, value
        self.e_col: list[int] = []
        self.e_val: list[float] = []
        self.w_rows: list[int] = []   # deposit rows whose bead is not the line width, and
        self.w_scale: list[float] = []   # their width over the line width
        self.pos = (float("nan"), float("nan"))
        self.u = float("nan")
        self.primed = [False] * n
        self.fresh = True   # the next travel is the layer's first: written in full
        self.feature = NO_FEATURE
        self.nozzle_features: tuple = ()   # (nozzle, feature) of nozzles laying another one
        self.feature_marks: list[tuple[int, tuple]] = []   # (first row, nozzle_features)

    # ------------------------------------------------------------ rows
    def _row(self, kind: int, words: int, x: float, y: float, feed: float) -> int:
        self.kind.append(kind)
        self.words.append(words)
        self.x.append(x)
        self.y.append(y)
        self.u_col.append(self.u)
        self.feed.append(feed)
        self.feat.append(self.feature)
        return len(self.kind) - 1

    def _set_feature(self, p) -> None:
        """Pass ``p``'s feature (and its nozzles' own, ``p.nozzle_features``) in force."""
        self.feature = int(p.feature)
        if p.nozzle_features != self.nozzle_features:
            self.feature_marks.append((len(self.kind), p.nozzle_features))
            self.nozzle_features = p.nozzle_features

    def _e(self, row: int, nozzles, value: float) -> None:
        for k in nozzles:
            self.e_row.append(row)
            self.e_col.append(k)
            self.e_val.append(value)

    def _standing(self, kind: int, nozzles: list[int], value: float) -> None:
        """An E-only row moving ``nozzles`` by ``value`` each (none when nothing retracts)."""
        if nozzles and self.r > 0:
            row = self._row(kind, WORD_E | WORD_F, *self.pos, self.f_retract * len(nozzles))
            self._e(row, nozzles, value)

    def retract(self, mask) -> None:
        ks = [k for k, (want, p) in enumerate(zip(mask, self.primed)) if want and p]
        self._standing(_RETRACT, ks, -self.r)
        for k in ks:
            self.primed[k] = False

    def prime(self, mask) -> None:
        ks = [k for k, (want, p) in enumerate(zip(mask, self.primed)) if want and not p]
        self._standing(_PRIME, ks, self.r)
        for k in ks:
            self.primed[k] = True

    def retract_all_but(self, keep) -> None:
        self.retract([not k for k in keep])

    def travel(self, xy: np.ndarray, u: float) -> None:
        """Head to machine ``xy`` (unrounded), platform to ``u``. The first travel of a layer
        is written in full, so a layer's text depends on nothing before it."""
        x, y = float(xy[0]), float(xy[1])
        dx, dy = x - self.pos[0], y - self.pos[1]
        moved = self.fresh or dx * dx + dy * dy > EPS * EPS
        turned = self.fresh or abs(u - self.u) > 1e-6
        self.fresh = False
        if not (moved or turned):
            return
        self.u = u
        self.pos = tuple(np.round(xy, 3).tolist())
        if self.thesis:  # as the thesis' post-processor: G1 U.. X.. Y.. (Appendix II)
            self._row(_TRAVEL, WORD_G1 | WORD_U | WORD_XY | WORD_F, x, y,
                      self.f_travel if moved else self.f_rotate)
            return
        words = (WORD_U if turned else 0) | WORD_F
        if moved:
            self._row(_TRAVEL, words | WORD_XY, x, y, self.f_travel)
        else:  # a turn on the spot (the head within EPS of the target)
            self._row(_TRAVEL, words, *self.pos, self.f_rotate)

    # ------------------------------------------------------------ passes
    def _enter(self, lp: _LayerPasses, i: int, short_hop: bool) -> None:
        """Get to the start of pass ``i``: unless it continues the last one, retract (not
        after a short one-nozzle hop), turn and travel; then its feature is in force."""
        p = lp.passes[i]
        if not p.chain:
            if not short_hop and any(self.primed):
                self.retract([True] * self.n)
            self.travel(lp.start_raw[i], p.u)
        self._set_feature(p)

    def write_pass(self, lp: _LayerPasses, i: int, keep_primed_at_end: list[bool], short_hop: bool) -> None:
        """One pass, priming by the strategy (see the module docstring)."""
        p = lp.passes[i]
        self._enter(lp, i, short_hop)
        spans = p.spans
        k = spans[:, 0].astype(int)
        n = self.n
        fast = not self.thesis
        if fast:
            members = [False] * n
            for kc in k.tolist():
                members[kc] = True
            self.prime(members)
        _, s0, s1, dep = _pass_moves((p,), n)
        events = np.r_[s0[:1], s1]
        mid = 0.5 * (s0 + s1)
        starts_later = spans[None, :, 1] >= mid[:, None]
        later = np.zeros((len(mid), n), bool)
        for c, kc in enumerate(k):
            later[:, kc] |= starts_later[:, c]
        pts = np.round(part_to_machine(p.origin + events[:, None] * p.direction, p.u), 3)
        pts[0] = self.pos  # the head stands at the written start
        run = np.hypot(*np.diff(pts, axis=0).T)   # E from the written geometry
        scale = float(lp.scale[i])
        e_dep = (run * self.e_per_mm * scale).tolist()
        xs, ys = pts[:, 0].tolist(), pts[:, 1].tolist()
        any_dep = dep.any(axis=1).tolist()
        f, f_travel, u, feature = p.speed * 60.0, self.f_travel, self.u, self.feature
        w_gap = _W_GAP | (WORD_G1 if self.thesis else 0)   # thesis: every in-pass move G1 X Y
        r = self.r
        kinds, words, x_col, y_col, u_col, feed, feat = (self.kind, self.words, self.x, self.y,
                                                         self.u_col, self.feed, self.feat)
        e_row, e_col, e_val = self.e_row, self.e_col, self.e_val
        nozzles = range(n)
        retracting = False
        for row, (d_row, l_row) in enumerate(zip(dep.tolist(), later.tolist())):
            if fast:
                pr = self.primed
                done = [a and not d and not la for a, d, la in zip(pr, d_row, l_row)]
                if True in done:
                    for kc in nozzles:
                        if done[kc]:
                            pr[kc] = False
                    retracting = r > 0
                else:
                    retracting = False
                if not all(a or not d for a, d in zip(pr, d_row)):
                    self.pos = (xs[row], ys[row])
                    self.prime(d_row)  # a chained nozzle outside the start set
            else:
                self.pos = (xs[row], ys[row])
                self.retract([not d for d in d_row])
                self.prime(d_row)
            at = len(kinds)
            kinds.append(_DEPOSIT if any_dep[row] or retracting else _TRAVEL)
            words.append(_W_MOVE if any_dep[row] or retracting else w_gap)
            x_col.append(xs[row + 1])
            y_col.append(ys[row + 1])
            u_col.append(u)
            feed.append(f if any_dep[row] or retracting else f_travel)
            feat.append(feature)
            if any_dep[row] or retracting:
                e = e_dep[row]
                if scale != 1.0 and any_dep[row]:
                    self.w_rows.append(at)
                    self.w_scale.append(scale)
                for kc in nozzles:
                    if d_row[kc]:
                        e_row.append(at)
                        e_col.append(kc)
                        e_val.append(e)
                    elif retracting and done[kc]:
                        e_row.append(at)
                        e_col.append(kc)
                        e_val.append(-r)
        self.pos = (xs[-1], ys[-1])
        self.retract_all_but(keep_primed_at_end)

    def write_run(self, lp: _LayerPasses, i: int, j: int, keep_end: list[bool], short_hop: bool) -> None:
        """Passes ``i..j-1``: one-nozzle edges at a fixed U, each chained to the previous one
        or a short hop away (a loop, a polyline, a one-nozzle infill zig-zag), in one go."""
        self._enter(lp, i, short_hop)
        k = int(lp.nozzle[i])
        mask = [False] * self.n
        mask[k] = True
        self.retract([not v for v in mask])
        self.prime(mask)
        m = j - i
        starts = lp.start[i:j].copy()
        ends = lp.end[i:j]
        chained = lp.chain[i:j].copy()
        chained[0] = True
        starts[0] = self.pos
        starts[1:][chained[1:]] = ends[:-1][chained[1:]]   # a chained edge starts where the last ended
        es = lp.e[i:j].copy()
        if starts[0, 0] != lp.nominal_start[i, 0] or starts[0, 1] != lp.nominal_start[i, 1]:
            es[0] = float(np.hypot(*(ends[0] - starts[0]))) * self.e_per_mm * float(lp.scale[i])
        feeds = (lp.speed[i:j] * 60.0).tolist()
        es = es.tolist()
        xe, ye = ends[:, 0].tolist(), ends[:, 1].tolist()
        u, feature = self.u, self.feature
        scale = lp.scale[i:j]
        odd = np.flatnonzero(scale != 1.0)
        if chained[1:].all():   # a loop or polyline: one row per edge
            base = len(self.kind)
            self.w_rows += (base + odd).tolist()
            self.w_scale += scale[odd].tolist()
            self.kind += [_DEPOSIT] * m
            self.words += [_W_MOVE] * m
            self.x += xe
            self.y += ye
            self.u_col += [u] * m
            self.feed += feeds
            self.feat += [feature] * m
            self.e_row += range(base, base + m)
            self.e_col += [k] * m
            self.e_val += es
        else:                   # a hop before every edge that does not continue the last
            xs, ys = starts[:, 0].tolist(), starts[:, 1].tolist()
            for q, ch in enumerate(chained.tolist()):
                if not ch:
                    self._row(_TRAVEL, _W_GAP | (WORD_G1 if self.thesis else 0), xs[q], ys[q],
                              self.f_travel)
                row = self._row(_DEPOSIT, _W_MOVE, xe[q], ye[q], feeds[q])
                if scale[q] != 1.0:
                    self.w_rows.append(row)
                    self.w_scale.append(float(scale[q]))
                self.e_row.append(row)
                self.e_col.append(k)
                self.e_val.append(es[q])
        self.pos = (float(ends[-1, 0]), float(ends[-1, 1]))
        self.retract_all_but(keep_end)

    def write_chain(self, lp: _LayerPasses, i: int, j: int, keep_end: list[bool], short_hop: bool) -> None:
        """Passes ``i..j-1`` (fast strategy): several nozzles along one chain of passes at a
        fixed U (a honeycomb or gyroid row), in one go. Every nozzle the run lays is primed at
        its start, together, and stays primed until its last deposit in the run, retracting on
        the move after it (as a rectilinear band's nozzles within its pass): no nozzle that
        starts partway along the chain stops the head."""
        self._enter(lp, i, short_hop)
        passes = lp.passes[i:j]
        q, _, s1, dep = _pass_moves(passes, self.n)
        R = len(q)
        if R == 0:   # nothing longer than EPS
            self.retract_all_but(keep_end)
            return
        origin = np.array([p.origin for p in passes], dtype=float)
        direction = np.array([p.direction for p in passes], dtype=float)
        u = self.u
        ends = np.round(part_to_machine(origin[q] + s1[:, None] * direction[q], u), 3)   # (R, 2)
        starts = np.vstack([np.array(self.pos, dtype=float)[None, :], ends[:-1]])
        scale = lp.scale[i:j][q]
        e_dep = np.hypot(*(ends - starts).T) * self.e_per_mm * scale
        self.prime(dep.any(axis=0).tolist())
        primed = np.array(self.primed, bool)
        last = np.where(dep.any(axis=0), R - 1 - np.argmax(dep[::-1], axis=0), -1)   # (n,)
        stop = np.flatnonzero(primed & (last + 1 < R))    # retracted on the move after the last
        stop_row = last[stop] + 1
        retracting = np.zeros(R, bool)
        retracting[stop_row] = self.r > 0
        for kc in stop.tolist():
            self.primed[kc] = False
        busy = dep.any(axis=1) | retracting
        base = len(self.kind)
        self.kind += np.where(busy, _DEPOSIT, _TRAVEL).tolist()
        self.words += np.where(busy, _W_MOVE, _W_GAP).tolist()
        self.x += ends[:, 0].tolist()
        self.y += ends[:, 1].tolist()
        self.u_col += [u] * R
        self.feed += np.where(busy, lp.speed[i:j][q] * 60.0, self.f_travel).tolist()
        self.feat += [self.feature] * R
        odd = np.flatnonzero(dep.any(axis=1) & (scale != 1.0))
        self.w_rows += (base + odd).tolist()
        self.w_scale += scale[odd].tolist()
        rows, cols = np.nonzero(dep)
        self.e_row += (base + rows).tolist()
        self.e_col += cols.tolist()
        self.e_val += e_dep[rows].tolist()
        if self.r > 0:
            self.e_row += (base + stop_row).tolist()
            self.e_col += stop.tolist()
            self.e_val += [-self.r] * len(stop)
        self.pos = (float(ends[-1, 0]), float(ends[-1, 1]))
        self.retract_all_but(keep_end)

    def _keep_at_end(self, lp: _LayerPasses, i: int) -> list[bool]:
        """Which nozzles stay primed after pass ``i``: those the chained next pass continues;
        all after a one-nozzle pass followed by a short hop (as single-nozzle slicers)."""
        keep = [False] * self.n
        if i + 1 >= len(lp.passes):
            return keep
        if lp.chain[i + 1]:
            p, nxt = lp.passes[i], lp.passes[i + 1]
            ending = p.spans[p.spans[:, 2] >= p.length - EPS, 0].astype(int)
            starting = nxt.spans[nxt.spans[:, 1] <= EPS, 0].astype(int)
            for kc in np.intersect1d(ending, starting).tolist():
                keep[kc] = True
        elif lp.hop[i + 1]:
            keep = [True] * self.n
        return keep

    def write_coupled(self, p: CoupledPass, keep_end: list[bool] | None = None) -> None:
        """A coordinated pass: retract, travel to its first state, prime its two nozzles, one
        ``G1 U X Y E`` row per move (each nozzle's E from its own path length), retract (but
        ``keep_end``: the nozzles the next pass continues with). A pass that starts where the
        head stands keeps its primed nozzles primed."""
        here = (abs(float(p.xy[0, 0]) - self.pos[0]) <= EPS and abs(float(p.xy[0, 1]) - self.pos[1]) <= EPS
                and abs(float(p.u_path[0]) - self.u) <= 1e-6 and not self.fresh)
        self.retract([not (here and k in p.nozzles) for k in range(self.n)])
        self.travel(p.xy[0], float(p.u_path[0]))
        self._set_feature(p)
        self.prime([k in p.nozzles for k in range(self.n)])
        k = len(p.feed)
        base = len(self.kind)
        self.kind += [_DEPOSIT] * k
        self.words += [WORD_U | _W_MOVE] * k
        self.x += p.xy[1:, 0].tolist()
        self.y += p.xy[1:, 1].tolist()
        self.u_col += p.u_path[1:].tolist()
        self.feed += p.feed.tolist()
        self.feat += [self.feature] * k
        for j, kc in enumerate(p.nozzles):
            self.e_row += range(base, base + k)
            self.e_col += [kc] * k
            self.e_val += (p.e_mm[:, j] * self.e_per_mm).tolist()
        self.u = p.u
        self.pos = (float(p.xy[-1, 0]), float(p.xy[-1, 1]))
        self.retract([not (keep_end and keep_end[k]) for k in range(self.n)])

    def emit(self, plan: LayerPlan, cfg: Config) -> None:
        self._row(_LAYER, WORD_Z | WORD_F, *self.pos, cfg.machine.z_speed * 60.0)
        coupled = [i for i, p in enumerate(plan.passes) if isinstance(p, CoupledPass)]
        bounds = [-1, *coupled, len(plan.passes)]
        for a, b in zip(bounds[:-1], bounds[1:]):
            if a >= 0:
                self.write_coupled(plan.passes[a], _continued(plan.passes, a, self.n))
            if b > a + 1:
                self.emit_passes(plan.passes[a + 1:b], cfg,
                                 _continued(plan.passes, b - 1, self.n))

    def emit_passes(self, passes: tuple[Pass, ...], cfg: Config,
                    keep_last: list[bool] | None = None) -> None:
        """Straight passes (between coordinated ones): grouped into runs and written;
        ``keep_last``: the nozzles primed after the last (a coupled pass goes on with them)."""
        hops_allowed = not (self.n > 1 and self.thesis)
        lp = _LayerPasses(passes, cfg.machine.retract_min_travel, hops_allowed, self.e_per_mm,
                          cfg.print.line_width)
        for i, j, chained in lp.groups(chains=not self.thesis and self.n > 1):
            short_hop = bool(lp.hop[i] and not lp.chain[i])
            keep = self._keep_at_end(lp, j - 1)
            if j == len(passes) and keep_last:
                keep = keep_last
            if chained:
                self.write_chain(lp, i, j, keep, short_hop)
                continue
            others_primed = any(p for kc, p in enumerate(self.primed) if kc != lp.nozzle[i])
            if j - i > 1 or (lp.simple[i] and not (short_hop and others_primed)):
                self.write_run(lp, i, j, keep, short_hop)
            else:
                self.write_pass(lp, i, keep, short_hop)

    def toolpath(self, line_width: float) -> Toolpath:
        m, n = len(self.kind), self.n
        e = np.zeros((m, n))
        e[self.e_row, self.e_col] = self.e_val
        kind = np.array(self.kind, np.int8)
        moving = (np.array(self.words, np.uint8) & (WORD_XY | WORD_U)) != 0
        feature = np.repeat(np.array(self.feat, np.int16)[:, None], n, axis=1)
        ends = [r for r, _ in self.feature_marks[1:]] + [m]
        for (row, others), end in zip(self.feature_marks, ends):
            for k, f in others:
                feature[row:end, k] = int(f)
        layer = self.layer
        width = np.where((e > 0) & moving[:, None], line_width, 0.0)
        width[self.w_rows] *= np.asarray(self.w_scale)[:, None]
        return Toolpath(index=layer.index, print_z=layer.z, height=layer.height, kind=kind,
                        words=np.array(self.words, np.uint8),
                        xy=np.column_stack([self.x, self.y]).reshape(m, 2),
                        u=np.array(self.u_col, float), z=np.full(m, layer.z),
                        feed=np.array(self.feed, float), e=e, feature=feature,
                        width=width)


def _continued(passes, i: int, n: int) -> list[bool] | None:
    """Which nozzles pass ``i`` leaves primed for pass ``i + 1`` where one of them is coupled
    (:class:`CoupledPass`) and nozzle 1 goes on from where it stands (a one-nozzle pass of
    nozzle 1 chained to a coupled pass; a coupled pass of nozzle 1 starting where a one-nozzle
    pass of it ends, at the same U); None otherwise."""
    if i + 1 >= len(passes) or i < 0:
        return None
    p, q = passes[i], passes[i + 1]
    if isinstance(p, CoupledPass) and isinstance(q, Pass):
        go_on = q.chain and 0 in p.nozzles and len(q.spans) and int(q.spans[0, 0]) == 0 \
            and abs(float(q.u) - float(p.u)) <= 1e-6
    elif isinstance(q, CoupledPass) and isinstance(p, Pass):
        go_on = 0 in q.nozzles and len(p.spans) and bool((p.spans[:, 0] == 0).all()) \
            and abs(float(q.u_path[0]) - float(p.u)) <= 1e-6 \
            and float(np.hypot(*(q.origin - p.end))) <= EPS
    else:
        return None
    return [k == 0 for k in range(n)] if go_on else None


def emit_layer(plan: LayerPlan, cfg: Config) -> Toolpath:
    """The toolpath of one layer; it starts and ends with every nozzle retracted."""
    em = _Emitter(cfg, cfg.head.nozzles, plan)
    em.emit(plan, cfg)
    return em.toolpath(cfg.print.line_width)


def emit_layers(plans: list[LayerPlan], cfg: Config) -> list[Toolpath]:
    return [emit_layer(p, cfg) for p in plans]

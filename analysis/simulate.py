"""Rebuild every nozzle's deposits in the part frame and check the nozzle state machine.

Nozzle ``k`` deposits on a move when its E value is positive and the move changes X, Y or U;
its path is ``q_k(t) = R(-U(t)) (P(t) + o_k)`` with X, Y, U linear in ``t``
(:func:`mnslice.frames.nozzle_part_positions`). A move that turns U while extruding is sampled
into straight pieces, at most ``step_deg`` of U each and within ``CURVE_TOL`` of the curve
(:func:`_curve_pieces`); E is shared by piece length.

State machine (contract): a negative E retracts; a positive E on a move that changes neither
X, Y nor U primes. Violations: a deposit while (partly) retracted, a prime larger than the
retraction outstanding, and at the end a retraction that is not primed back (allowed only when
all of it happened after the nozzle's final deposit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mnslice.features import INFILL_NAMES, PERIMETER_NAMES
from mnslice.frames import machine_to_part, nozzle_part_positions

from mnslice.gcode.model import Deposits
from mnslice.tolerances import CURVE_TOL, E_TOL

from .moves import moving_mask, turning_mask

#: the features whose beads may be other than the line width (contract 2: ``w / 4`` to ``2 w``)
VARIABLE_WIDTH = ("Gap fill", "Thin wall")


@dataclass(frozen=True)
class Simulation:
    """What the program does, nozzle by nozzle (n nozzles, L layers).

    ``violations`` is a list of dicts ``{kind, nozzle (0-based), line, amount}`` with kind
    ``'deposit_retracted'``, ``'over_prime'`` or ``'unbalanced_end'``.
    """

    program: object
    deposits: Deposits
    deposited_mm: np.ndarray          # (n,) centreline length per nozzle
    filament_mm: np.ndarray           # (n,) positive E on depositing moves
    filament_total_mm: np.ndarray     # (n,) all positive E (deposits + primes)
    retracted_mm: np.ndarray          # (n,) sum of retractions
    primed_mm: np.ndarray             # (n,) sum of primes
    final_retraction_mm: np.ndarray   # (n,) outstanding at the end
    violations: list = field(default_factory=list)
    rip: float = math.nan
    concurrency: float = math.nan
    u_travel_deg: float = 0.0
    layer_deposited_mm: np.ndarray = None   # (L, n)
    layer_filament_mm: np.ndarray = None    # (L, n)
    depositing: np.ndarray = None           # (m, n) bool: nozzle deposits on move

    @property
    def retract_balance_ok(self) -> bool:
        return not self.violations

    def violation_counts(self) -> dict:
        out = {"deposit_retracted": 0, "over_prime": 0, "unbalanced_end": 0}
        for v in self.violations:
            out[v["kind"]] += 1
        return out


def _curve_pieces(start: np.ndarray, end: np.ndarray, offs: np.ndarray, step_deg: float,
                  tol: float = CURVE_TOL) -> np.ndarray:
    """Straight pieces ``(k,)`` per move turning U (``start``/``end`` ``(k, 4)`` X Y Z U):
    at most ``step_deg`` of U each, and few enough that every nozzle's sampled path stays
    within ``tol`` of its curve. A nozzle at ``q(tau) = R(-U) (P + o)`` bends by at most
    ``theta^2 r + 2 theta L`` (``theta`` the turn in radians, ``r`` its largest distance from
    the axis, ``L`` the head's move), so ``N`` pieces stray by at most that over ``8 N^2``."""
    theta = np.radians(np.abs(end[:, 3] - start[:, 3]))
    head = np.hypot(*(end[:, :2] - start[:, :2]).T)
    r = np.maximum(np.hypot(*np.moveaxis(start[:, None, :2] + offs, -1, 0)).max(axis=1),
                   np.hypot(*np.moveaxis(end[:, None, :2] + offs, -1, 0)).max(axis=1))
    by_bend = np.sqrt((theta * theta * r + 2.0 * theta * head) / (8.0 * tol))
    return np.maximum.reduce([np.full(len(theta), 2), np.ceil(np.degrees(theta) / step_deg),
                              np.ceil(by_bend)]).astype(np.int64)


def curve_pieces(start: np.ndarray, end: np.ndarray, rows: np.ndarray, offs: np.ndarray,
                 step_deg: float = 1.0):
    """The moves ``rows (r,)`` (sorted) of ``start``/``end`` ``(m, 4)`` that turn U, cut into
    straight pieces (:func:`_curve_pieces`), ``tot`` in all: ``rid (tot,)`` each piece's move,
    ``pc (tot,)`` its move's piece count, ``p1 (tot, 4)`` its end state, ``qa``/``qb``
    ``(tot, n, 2)`` every nozzle's part-frame ends, ``seg (tot, n)`` their lengths and
    ``lens (r, n)`` every nozzle's path length per move."""
    n = len(offs)
    pieces = _curve_pieces(start[rows], end[rows], offs, step_deg)
    tot = int(pieces.sum())
    rid = np.repeat(rows, pieces)                      # (tot,) row of each piece
    first = np.repeat(np.cumsum(pieces) - pieces, pieces)
    j = np.arange(tot) - first                         # piece index within its move
    pc = pieces[np.searchsorted(rows, rid)]
    s, en = start[rid], end[rid]
    p0 = s + (en - s) * (j / pc)[:, None]
    p1 = s + (en - s) * ((j + 1) / pc)[:, None]
    qa = nozzle_part_positions(p0[:, :2], p0[:, 3], offs)     # (tot, n, 2)
    qb = nozzle_part_positions(p1[:, :2], p1[:, 3], offs)
    seg = np.linalg.norm(qb - qa, axis=2)                     # (tot, n)
    lens = np.stack([np.bincount(np.searchsorted(rows, rid), weights=seg[:, q],
                                 minlength=len(rows)) for q in range(n)], axis=1)
    return rid, pc, p1, qa, qb, seg, lens


def deposits_of(program, dep: np.ndarray, step_deg: float) -> Deposits:
    mv = program.moves
    offs = np.asarray(program.header.offsets, float)
    n = offs.shape[0]
    rows, noz = np.nonzero(dep)
    if len(rows) == 0:
        z = np.zeros((0, 2))
        e0 = np.zeros(0)
        i0 = np.zeros(0, dtype=np.int64)
        return Deposits(a=z, b=z.copy(), z=e0, nozzle=i0, move=i0, layer=i0, feature=i0, e=e0)
    du = mv.end[:, 3] - mv.start[:, 3]
    curved = turning_mask(mv)
    # straight rows: one piece per (row, nozzle)
    s_mask = ~curved[rows]
    A, B, Z, NZ, MV, E = [], [], [], [], [], []
    if s_mask.any():
        r, k = rows[s_mask], noz[s_mask]
        # one (row, nozzle) pair at a time: q_k = R(-U) (P + o_k), U constant on the move
        u = mv.start[r, 3]
        A.append(machine_to_part(mv.start[r, :2] + offs[k], u))
        B.append(machine_to_part(mv.end[r, :2] + offs[k], u))
        Z.append(mv.end[r, 2])
        NZ.append(k)
        MV.append(r)
        E.append(mv.e[r, k])
    c_mask = ~s_mask
    if c_mask.any():
        ur = np.unique(rows[c_mask])
        rid, pc, p1, qa, qb, seg, lens = curve_pieces(mv.start, mv.end, ur, offs, step_deg)
        dsel = dep[rid]                                           # (tot, n)
        pr, pk = np.nonzero(dsel)
        urow = np.searchsorted(ur, rid[pr])
        ltot = lens[urow, pk]
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(ltot > 0, seg[pr, pk] / ltot, 1.0 / pc[pr])
        A.append(qa[pr, pk])
        B.append(qb[pr, pk])
        Z.append(p1[pr, 2])
        NZ.append(pk)
        MV.append(rid[pr])
        E.append(mv.e[rid[pr], pk] * share)
    a = np.concatenate(A)
    b = np.concatenate(B)
    mvr = np.concatenate(MV)
    nz = np.concatenate(NZ)
    # each part is already in (row, nozzle) order: a stable sort by row merges them
    order = np.argsort(mvr, kind="stable") if len(MV) > 1 else np.arange(len(mvr))
    mvr = mvr[order]
    return Deposits(a=a[order], b=b[order], z=np.concatenate(Z)[order], nozzle=nz[order],
                    move=mvr, layer=mv.layer[mvr], feature=mv.nozzle_feature(mvr, nz[order]),
                    e=np.concatenate(E)[order])


class RetractState:
    """The retract / prime state machine of every nozzle, fed run after run of rows
    (:meth:`feed`; a whole program is one run) and closed by :meth:`finish`: walks the
    retract / prime events only (few) and tests deposits against them."""

    def __init__(self, n: int):
        self.r = np.zeros(n)                 # retraction outstanding
        self.retracted = np.zeros(n)
        self.primed = np.zeros(n)
        self.run_deposited = np.zeros(n, bool)   # a deposit since the last event
        self.last_dep = np.full(n, -1)           # row of the last deposit
        self.last_neg = np.full(n, -1)           # row of the last retraction ...
        self.last_neg_e = np.zeros(n)            # ... and its E
        self.viol: list = []
        self.rows = 0
        self.last_line = 0

    def feed(self, moves, dep: np.ndarray, moves_xyu: np.ndarray, rows=None) -> None:
        """The rows ``moves`` (``e``, ``line``; ``dep (m, n)`` deposits, ``moves_xyu (m,)``
        moving) after those fed; ``rows (m,)`` their row numbers (default: the next ``m``)."""
        e = moves.e
        rows = self.rows + np.arange(len(e)) if rows is None else np.asarray(rows)
        viol = self.viol
        for k in range(e.shape[1]):
            ek = e[:, k]
            ev_rows = np.flatnonzero((ek < 0) | ((ek > 0) & ~moves_xyu))
            r0 = r = float(self.r[k])
            after = np.empty(len(ev_rows))
            for idx, (row, val) in enumerate(zip(ev_rows.tolist(), ek[ev_rows].tolist())):
                if val < 0:
                    r -= val
                    self.retracted[k] -= val
                else:
                    self.primed[k] += val
                    r -= val
                    if r < -E_TOL:
                        viol.append({"kind": "over_prime", "nozzle": k,
                                     "line": int(moves.line[row]), "amount": -r})
                        r = 0.0
                after[idx] = r
            self.r[k] = r
            drows = np.flatnonzero(dep[:, k])
            if len(drows):
                pos = np.searchsorted(ev_rows, drows, side="left") - 1
                state = np.where(pos >= 0, after[np.maximum(pos, 0)], r0) if len(ev_rows) else \
                    np.full(len(drows), r0)
                bad = np.flatnonzero(state > E_TOL)
                # report each retracted run once (the first deposit after an event)
                if len(bad):
                    keep = np.ones(len(bad), dtype=bool)
                    keep[1:] = pos[bad[1:]] != pos[bad[:-1]]
                    if pos[bad[0]] < 0 and self.run_deposited[k]:
                        keep[0] = False     # the run began in rows fed before
                    for bi in bad[keep].tolist():
                        viol.append({"kind": "deposit_retracted", "nozzle": k,
                                     "line": int(moves.line[drows[bi]]), "amount": float(state[bi])})
                self.last_dep[k] = int(rows[drows[-1]])
            if len(ev_rows):
                self.run_deposited[k] = bool(len(drows)) and drows[-1] > ev_rows[-1]
                neg = ev_rows[ek[ev_rows] < 0]
                if len(neg):
                    self.last_neg[k] = int(rows[neg[-1]])
                    self.last_neg_e[k] = float(ek[neg[-1]])
            elif len(drows):
                self.run_deposited[k] = True
        if len(e):
            self.rows = int(rows[-1]) + 1
            self.last_line = int(moves.line[-1])

    def finish(self):
        """``(violations sorted by line and nozzle, retracted, primed, outstanding)``."""
        for k in range(len(self.r)):
            r = float(self.r[k])
            if r > E_TOL:
                # allowed: exactly one retraction left open, made after the final deposit
                ok = self.last_neg[k] >= 0 and self.last_neg[k] > self.last_dep[k] and \
                    abs(r + self.last_neg_e[k]) <= E_TOL
                if not ok:
                    self.viol.append({"kind": "unbalanced_end", "nozzle": k,
                                      "line": self.last_line, "amount": r})
        self.viol.sort(key=lambda v: (v["line"], v["nozzle"]))
        return self.viol, self.retracted, self.primed, self.r


def _state_machine(program, dep: np.ndarray, moves_xyu: np.ndarray):
    """The whole program through :class:`RetractState`."""
    st = RetractState(program.moves.e.shape[1])
    st.feed(program.moves, dep, moves_xyu)
    return st.finish()


def infill_perimeter_length(program, deposits: Deposits, layer: int | None = None) -> tuple[float, float]:
    """Deposited centreline length of infill and of perimeters (Rip's terms, thesis eq. 22),
    over all layers or one ``layer``."""
    names = list(program.feature_names)
    infill_ids = [names.index(f) for f in INFILL_NAMES if f in names]
    perim_ids = [names.index(f) for f in PERIMETER_NAMES if f in names]
    length = deposits.length
    mask = np.ones(len(length), bool) if layer is None else deposits.layer == layer
    return (float(length[mask & np.isin(deposits.feature, infill_ids)].sum()),
            float(length[mask & np.isin(deposits.feature, perim_ids)].sum()))


def variable_width_mask(program, feature: np.ndarray) -> np.ndarray:
    """``feature (d,)`` -> bool: the rows of a :data:`VARIABLE_WIDTH` feature."""
    names = list(program.feature_names)
    return np.isin(feature, [names.index(f) for f in VARIABLE_WIDTH if f in names])


def bead_widths(program, deposits: Deposits) -> np.ndarray:
    """``(d,)`` bead width of each deposit: its nozzle's line width (``line_widths``, else
    ``line_width``), except ``Gap fill`` / ``Thin wall`` beads, whose width is
    ``E * A_f / (L * h)`` (contract 2)."""
    hdr = program.header
    w = hdr.nozzle_widths[deposits.nozzle].astype(float)
    var = variable_width_mask(program, deposits.feature)
    if var.any():
        heights = np.array([h for _, _, h in program.layers] + [hdr.layer_height], float)
        lay = deposits.layer[var]
        h = heights[np.where(lay >= 0, lay, len(heights) - 1)]
        area_f = math.pi * (hdr.filament_diameter / 2.0) ** 2
        w[var] = deposits.e[var] * area_f / (np.maximum(deposits.length[var], 1e-12) * h)
    return w


def simulate(program, times: np.ndarray | None = None, step_deg: float = 1.0) -> Simulation:
    """Simulate ``program`` (a :class:`~mnslice.gcode.reader.Program`).

    ``times`` ``(m,)`` per-move seconds for the concurrency figure (default: the trapezoidal
    estimate of :func:`mnslice.analysis.timing.estimate`), or a Future of a ``Timing``.
    """
    mv = program.moves
    n = mv.e.shape[1]
    delta = mv.end - mv.start
    moves_xyu = moving_mask(mv)
    dep = (mv.e > 0) & moves_xyu[:, None]
    deposits = deposits_of(program, dep, step_deg)
    viol, retracted, primed, final = _state_machine(program, dep, moves_xyu)
    length = deposits.length
    deposited = np.bincount(deposits.nozzle, weights=length, minlength=n)[:n]
    filament = np.where(dep, mv.e, 0.0).sum(axis=0)
    fil_total = np.where(mv.e > 0, mv.e, 0.0).sum(axis=0)
    inf_len, per_len = infill_perimeter_length(program, deposits)
    rip = float(inf_len / per_len) if per_len > 0 else (math.inf if inf_len > 0 else math.nan)
    if times is None:
        from .timing import estimate

        times = estimate(program).time
    elif hasattr(times, "result"):  # a Future of a Timing, computed beside us
        times = times.result().time
    ndep = dep.sum(axis=1)
    w = np.where(ndep > 0, times, 0.0)
    concurrency = float((w * ndep).sum() / w.sum()) if w.sum() > 0 else math.nan
    u_travel = float(np.abs(delta[:, 3]).sum())
    nl = len(program.layers)
    lay_dep = np.zeros((nl, n))
    lay_fil = np.zeros((nl, n))
    ok = deposits.layer >= 0
    if nl:
        key = deposits.layer[ok] * n + deposits.nozzle[ok]
        lay_dep = np.bincount(key, weights=length[ok], minlength=nl * n)[:nl * n].reshape(nl, n)
        lay_fil = np.bincount(key, weights=deposits.e[ok], minlength=nl * n)[:nl * n].reshape(nl, n)
    return Simulation(program=program, deposits=deposits, deposited_mm=deposited,
                      filament_mm=filament, filament_total_mm=fil_total,
                      retracted_mm=retracted, primed_mm=primed, final_retraction_mm=final,
                      violations=viol, rip=rip, concurrency=concurrency, u_travel_deg=u_travel,
                      layer_deposited_mm=lay_dep, layer_filament_mm=lay_fil, depositing=dep)


__all__ = ["Simulation", "simulate", "bead_widths", "variable_width_mask"]

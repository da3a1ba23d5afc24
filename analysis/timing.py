"""Print-time estimate per move: trapezoidal look-ahead (PrusaSlicer GCodeProcessor style) and naive.

Axes are X, Y, Z, U and one E drive per nozzle. The feed rule is the contract's (RepRapFirmware,
NIST rule A): a move that changes X/Y/Z runs at ``F`` along XYZ (its "length" is the XYZ
distance); a U-only move at ``F`` deg/min (length ``|dU|``); an extruder-only move at ``F``
over the sum of all drives' movements (its retract acceleration and jerk hold per drive, so n
drives retracting alike take one drive's time). On every move the per-axis rates and accelerations are
capped (``M203``/``M201``); when the U (or E) part would exceed its limit the whole move is
slowed. Junction speeds follow PrusaSlicer's jerk rule (``M205 X..`` / ``M566``), entry speeds
are planned with a reverse and a forward pass over the whole program, and each move is a
trapezoid (or triangle). Dwells (``G4``) stop the machine: the move before exits and the move
after enters at its jerk-safe speed.

Both look-ahead passes are min-plus recurrences in ``v^2``
(``s_i = min(M_i, s_{i+1} + 2 a_i L_i)``), so they are solved in closed form with prefix sums and
``np.minimum.accumulate`` (no Python loop over moves).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mnslice.tolerances import MOVE_TOL

from .moves import moving_mask

if TYPE_CHECKING:  # the view imports this module: pydantic only when limits are asked for
    from mnslice.config import MachineConfig

_AXES = ("X", "Y", "Z", "U")
#: the label of the time of moves outside any ``;TYPE:`` run (before the first one)
NO_FEATURE = "none"


@dataclass(frozen=True)
class Timing:
    """``time (m,)`` seconds per move row (including dwells); ``model`` 'trapezoid' or 'naive'."""

    time: np.ndarray
    model: str

    @property
    def total(self) -> float:
        return float(self.time.sum())


def machine_limits(program=None, machine: MachineConfig | None = None) -> dict:
    """Effective limits: the program's M-codes over ``machine`` over ``MachineConfig()``.

    Returns ``{'max_feedrate': {axis: v}, 'max_acceleration': {...}, 'max_jerk': {...},
    'acceleration', 'travel_acceleration', 'retract_acceleration', 'min_feedrate',
    'min_travel_feedrate'}`` in mm/s, mm/s^2 (U: deg/s, deg/s^2); axes X Y Z U E.
    """
    from mnslice.config import MachineConfig

    mc = machine or MachineConfig()
    lim = {
        "max_feedrate": {"X": mc.max_speed_xy, "Y": mc.max_speed_xy, "Z": mc.max_speed_z,
                         "U": mc.max_speed_u, "E": mc.max_speed_e},
        "max_acceleration": {"X": mc.accel_xy, "Y": mc.accel_xy, "Z": mc.accel_z,
                             "U": mc.accel_u, "E": mc.accel_e},
        "max_jerk": {"X": mc.jerk_xy, "Y": mc.jerk_xy, "Z": mc.jerk_z, "U": mc.jerk_u,
                     "E": mc.jerk_e},
        "acceleration": mc.accel_xy,
        "travel_acceleration": mc.accel_xy,
        "retract_acceleration": mc.accel_e,
        "min_feedrate": 0.0,
        "min_travel_feedrate": 0.0,
    }
    got = getattr(program, "machine_limits", None) or {}
    for k, v in got.items():
        if isinstance(v, dict):
            lim[k] = {**lim[k], **v}
        else:
            lim[k] = v
    return lim


def _geometry(moves):
    """Per move: deltas ``(m, 4 + n)``, length ``L`` in F's unit, class masks."""
    d = np.concatenate([moves.end - moves.start, moves.e], axis=1)
    xyz = np.sqrt(np.einsum("ij,ij->i", d[:, :3], d[:, :3]))
    du = np.abs(d[:, 3])
    esum = np.abs(moves.e).sum(axis=1)
    is_xyz = xyz > MOVE_TOL
    is_u = ~is_xyz & (du > MOVE_TOL)
    is_e = ~is_xyz & ~is_u & (esum > 0)
    length = np.where(is_xyz, xyz, np.where(is_u, du, np.where(is_e, esum, 0.0)))
    return d, length, is_xyz, is_u, is_e


def naive_move_times(moves) -> np.ndarray:
    """Per-move seconds ``(m,)`` without acceleration (the contract's F rule), plus dwells:
    the move's length (XYZ distance, else degrees of U, else the sum of all drives' |E|) / F."""
    _, length, *_ = _geometry(moves)
    v = np.asarray(moves.feed, float) / 60.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where((length > 0) & (v > 0), length / v, 0.0)
    return t + moves.dwell


def estimate_naive(program) -> Timing:
    """Distance / feed (the thesis' simulator): no acceleration; dwells added."""
    return Timing(time=naive_move_times(program.moves), model="naive")

_CHUNK = 1 << 18


def _block_speeds(mv, idx, d, length, is_xyz, is_u, lim, vmax, amax, jerk):
    """Cruise speed, acceleration, safe speed ``(q,)`` of blocks ``idx``, their signed axis
    rates ``(q, A)``, the junction speeds ``(q-1,)`` between consecutive ones and the blocks'
    lengths ``(q,)`` in the units of their speeds."""
    D = d[idx]
    extruding = (mv.e[idx] > 0).any(axis=1)
    bx, bu = is_xyz[idx], is_u[idx]
    travel = bx & ~extruding
    # an extruder-only move is planned in one drive's units: its F runs over the sum of the
    # drives' movements, so k drives moving alike each go e_share = 1/k of it, at 1/k of F;
    # its acceleration, jerk and junctions then hold per drive, as for one drive alone
    with np.errstate(divide="ignore", invalid="ignore"):
        e_share = np.where(bx | bu, 1.0, (np.abs(D[:, 4:]).max(axis=1, initial=0.0)
                                          / length[idx]))
    e_share = np.where(e_share > 0, e_share, 1.0)
    L = length[idx] * e_share
    # nominal speed (units of L per s), with the firmware minimum feed rates
    v = mv.feed[idx] / 60.0
    vmin = np.where(travel, lim.get("min_travel_feedrate", 0.0), lim.get("min_feedrate", 0.0))
    v = np.maximum(v, vmin)
    v = np.where(v > 0, v, np.where(bu, lim["max_feedrate"].get("U", 1.0), 1.0)) * e_share
    ratio = np.abs(D) / L[:, None]                    # axis units per unit of L
    with np.errstate(divide="ignore", invalid="ignore"):
        cap_v = np.where(ratio > 0, vmax[None, :] / ratio, np.inf).min(axis=1)
        base = np.where(bx, np.where(extruding, lim["acceleration"], lim["travel_acceleration"]),
                        np.where(bu, np.inf, lim["retract_acceleration"]))
        cap_a = np.where(ratio > 0, amax[None, :] / ratio, np.inf).min(axis=1)
    v = np.minimum(v, cap_v)
    acc = np.minimum(base, cap_a)
    acc = np.where(np.isfinite(acc) & (acc > 0), acc, 1e9)

    axis_v = D / L[:, None] * v[:, None]              # signed axis rates (k, A)
    abs_v = np.abs(axis_v)
    # PrusaSlicer's "safe" speed: min(cruise, jerk of any axis whose rate exceeds its jerk)
    over = abs_v > jerk[None, :]
    per_drive = ~(bx | bu)[:, None] & (np.arange(abs_v.shape[1]) >= 4)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        axis_jerk = np.where(per_drive, jerk[None, :] / ratio, jerk[None, :])
    safe = np.minimum(v, np.where(over, axis_jerk, np.inf).min(axis=1))
    return v, acc, safe, axis_v, _junctions(v, axis_v, safe, jerk), L


def _junctions(v, axis_v, safe, jerk) -> np.ndarray:
    """Junction (entry) speed limits ``(k-1,)`` between consecutive blocks of cruise speeds
    ``v (k,)``, axis rates ``axis_v (k, A)`` and safe speeds ``safe (k,)``: PrusaSlicer's jerk rule."""
    k = len(v)
    if k < 2:
        return np.zeros(0)
    vp, vc = v[:-1], v[1:]
    prev_larger = vp > vc
    sf = np.where(prev_larger, vc / vp, vp / vc)
    vj = np.where(prev_larger, vc, vp)
    fac = np.ones(k - 1)
    for a in range(axis_v.shape[1]):
        ve = axis_v[:-1, a] * np.where(prev_larger, sf, 1.0) * fac
        vn = axis_v[1:, a] * fac
        coast1 = (vn > 0) | (ve < 0)
        coast2 = (vn < 0) | (ve > 0)
        j = np.where(ve > vn, np.where(coast1, ve - vn, np.maximum(ve, -vn)),
                     np.where(coast2, vn - ve, np.maximum(-ve, vn)))
        with np.errstate(divide="ignore", invalid="ignore"):
            lim_a = j > jerk[a]
            fac = np.where(lim_a, fac * jerk[a] / j, fac)
    vj = vj * fac
    thr = vj * 0.99
    vj = np.where((safe[:-1] > thr) & (safe[1:] > thr), safe[1:], vj)
    return np.where(vp > 1e-4, vj, safe[1:])


@dataclass
class Blocks:
    """The moves of one run of rows (a program or a chunk) that take time at a speed:
    ``rows (k,)`` their rows, ``v``/``acc``/``safe``/``L`` ``(k,)`` cruise speed, acceleration,
    safe speed and length, ``vmj (k,)`` the junction limit from the block before (the first
    block's from the run before is set by :class:`TrapezoidPlanner`), ``seg_start (k,)`` a
    stop (dwell) before the block, ``first_v``/``last_v`` ``(A,)`` the first and last
    block's axis rates, ``dwell (m,)`` the run's dwells and whether the run ends in one."""

    rows: np.ndarray
    v: np.ndarray
    acc: np.ndarray
    safe: np.ndarray
    L: np.ndarray
    vmj: np.ndarray
    seg_start: np.ndarray
    first_v: np.ndarray
    last_v: np.ndarray
    dwell: np.ndarray
    ends_in_dwell: bool


def _limit_arrays(lim: dict, n: int):
    axes = _AXES + ("E",) * n
    vmax = np.array([lim["max_feedrate"].get(a, np.inf) or np.inf for a in axes])
    amax = np.array([lim["max_acceleration"].get(a, np.inf) or np.inf for a in axes])
    jerk = np.array([lim["max_jerk"].get(a, 0.0) for a in axes])
    return vmax, amax, jerk


def speed_bound(lim: dict, n: int) -> float:
    """An upper bound of any block's squared cruise speed under ``lim`` (``inf`` when some axis
    has no rate limit): on an XYZ move ``v^2 <= sum of vmax^2`` of X, Y, Z; a U-only move
    ``vmax_U``; an extruder-only move ``n vmax_E``. A look-ahead that has this much ``2 a L``
    ahead of a block no longer changes the block's speeds."""
    vmax = _limit_arrays(lim, n)[0]
    return float(max((vmax[:3] ** 2).sum(), vmax[3] ** 2, (n * vmax[4:].max()) ** 2 if n else 0.0))


def move_blocks(moves, lim: dict) -> Blocks:
    """The :class:`Blocks` of ``moves`` under limits ``lim`` (:func:`machine_limits`)."""
    n = moves.e.shape[1]
    d, length, is_xyz, is_u, is_e = _geometry(moves)
    blk = np.flatnonzero(length > 0)
    k = len(blk)
    dwell = np.asarray(moves.dwell, float)
    nA = 4 + n
    if k == 0:
        z = np.zeros(0)
        return Blocks(blk, z, z, z, z, z, np.zeros(0, bool), np.zeros(nA), np.zeros(nA), dwell,
                      bool(dwell.any()))
    vmax, amax, jerk = _limit_arrays(lim, n)
    v, acc, safe, vmj, block_length = (np.empty(k) for _ in range(5))
    first_v = last_v = None
    # the per-axis work in chunks (one row of overlap for the junctions): a 5-million-move
    # program never holds more than a chunk of (moves x axes) temporaries
    for c0 in range(0, k, _CHUNK):
        c1 = min(k, c0 + _CHUNK)
        lo = max(0, c0 - 1)
        vv, aa, ss, av, jj, ll = _block_speeds(moves, blk[lo:c1], d, length, is_xyz, is_u, lim,
                                               vmax, amax, jerk)
        v[c0:c1], acc[c0:c1], safe[c0:c1] = vv[c0 - lo:], aa[c0 - lo:], ss[c0 - lo:]
        block_length[c0:c1] = ll[c0 - lo:]
        vmj[c0:c1] = ss[c0 - lo:]
        if len(jj):
            vmj[lo + 1:c1] = jj
        first_v = av[0] if first_v is None else first_v
        last_v = av[-1]
    seg_start = np.zeros(k, dtype=bool)
    cd = np.concatenate([[0.0], np.cumsum(dwell > 0)])
    seg_start[0] = cd[blk[0]] > 0              # a dwell before the first block
    if k > 1 and cd[-1] > 0:
        seg_start[1:] = (cd[blk[1:]] - cd[blk[:-1] + 1]) > 0   # dwell rows between blocks
    vmj = np.where(seg_start, safe, vmj)
    return Blocks(blk, v, acc, safe, block_length, vmj, seg_start, first_v, last_v, dwell,
                  bool(cd[-1] - cd[blk[-1] + 1] > 0))


def _trapezoid(v, acc, L, entry2, exit2) -> np.ndarray:
    """Seconds per block: accelerate from ``sqrt(entry2)``, cruise at ``v``, decelerate to
    ``sqrt(exit2)`` (a triangle when the block is too short to reach ``v``). A block never
    runs faster than its own ``v``: where the next one may start faster (both speeds safe,
    PrusaSlicer's jerk rule), the speed jumps at the junction, and this block exits at ``v``."""
    c = 2.0 * acc * L
    vc2 = v * v
    v0 = np.sqrt(entry2)
    v1 = np.sqrt(np.minimum.reduce([exit2, entry2 + c, vc2]))
    d_acc = np.maximum((vc2 - entry2) / (2 * acc), 0.0)
    d_dec = np.maximum((vc2 - v1 * v1) / (2 * acc), 0.0)
    cruise = L - d_acc - d_dec
    tri = cruise < 0
    peak2 = np.where(tri, (2 * acc * L + entry2 + v1 * v1) / 2.0, vc2)
    peak = np.sqrt(np.maximum(peak2, np.maximum(entry2, v1 * v1)))
    return (peak - v0) / acc + (peak - v1) / acc + np.where(tri, 0.0, cruise / v)


def _plan(M, c, safe, seg_start, closed: bool, cap: float | None):
    """Entry and exit ``v^2`` of blocks with entry limits ``M`` and ``c = 2 a L``: the reverse
    and forward look-ahead passes, min-plus recurrences solved with prefix sums per stop-free
    segment. ``closed``: the last block ends the look-ahead (it exits at its safe speed);
    else the blocks after it are far enough not to matter. ``cap``: the entry the blocks
    before allow the first block (None: it starts a segment)."""
    k = len(M)
    entry2, exit2 = np.empty(k), np.empty(k)
    starts = np.flatnonzero(seg_start)
    if not len(starts) or starts[0] != 0:
        starts = np.concatenate([[0], starts])
    stops = np.append(starts[1:], k)
    for s0, s1 in zip(starts, stops):
        Ms, cs = M[s0:s1], c[s0:s1]
        end = closed or s1 < k
        # reverse pass: e_i = min(M_i, e_{i+1} + c_i), exit of the last = safe^2
        # with candidates j = i..last (M_j + C_j - C_i) and (safe_last^2 + C_end - C_i)
        C = np.concatenate([[0.0], np.cumsum(cs)])    # C[i] = sum c[:i]
        cand = Ms + C[:-1]
        if end:
            cand[-1] = min(cand[-1], safe[s1 - 1] ** 2 + C[-1])
        rev = np.minimum.accumulate(cand[::-1])[::-1] - C[:-1]
        rev = np.maximum(rev, 0.0)
        if s0 == 0 and cap is not None and not seg_start[0]:
            rev[0] = min(rev[0], cap)
        # forward pass: e_{i+1} = min(e_{i+1}, e_i + c_i)
        fwd = np.minimum.accumulate(rev - C[:-1]) + C[:-1]
        fwd = np.maximum(fwd, 0.0)
        entry2[s0:s1] = fwd
        ex = np.empty(s1 - s0)
        ex[:-1] = fwd[1:]
        ex[-1] = min(safe[s1 - 1] ** 2, fwd[-1] + cs[-1]) if end else np.nan
        exit2[s0:s1] = ex
    return entry2, exit2


class TrapezoidPlanner:
    """The trapezoidal look-ahead over consecutive runs of rows (:class:`Blocks`), exact
    across their boundaries: a run's times are settled once the blocks after it hold
    :func:`speed_bound` of ``2 a L`` (or a stop, or the end), and the forward pass carries the
    entry speed over. ``add`` returns the per-row seconds ``(m,)`` of the runs it settles,
    in order, ``finish`` the rest."""

    def __init__(self, lim: dict, n: int):
        self.jerk = _limit_arrays(lim, n)[2]
        self.bound = speed_bound(lim, n)
        self.pending: list[Blocks] = []
        self.last = None            # (v, axis rates, safe) of the last block so far
        self.stopped = True         # a stop (start, dwell) since the last block
        self.cap = None             # entry v^2 the blocks before allow the next block

    def add(self, b: Blocks) -> list[np.ndarray]:
        if len(b.rows):
            if self.last is None or self.stopped or b.seg_start[0]:
                b.seg_start[0] = True
                b.vmj[0] = b.safe[0]
            else:
                v0, av0, s0 = self.last
                b.vmj[0] = _junctions(np.array([v0, b.v[0]]), np.stack([av0, b.first_v]),
                                      np.array([s0, b.safe[0]]), self.jerk)[0]
            self.last = (b.v[-1], b.last_v, b.safe[-1])
            self.stopped = b.ends_in_dwell
        elif b.ends_in_dwell:
            self.stopped = True
        self.pending.append(b)
        return self._settle(False)

    def finish(self) -> list[np.ndarray]:
        return self._settle(True)

    def _settle(self, final: bool) -> list[np.ndarray]:
        out = []
        while self.pending:
            head = self.pending[0]
            if not len(head.rows):
                out.append(head.dwell.copy())
                self.pending.pop(0)
                continue
            ahead, got, closed = [], 0.0, final
            for b in self.pending[1:]:
                if b.ends_in_dwell and not len(b.rows):
                    closed = True
                    break
                if len(b.rows) and b.seg_start[0]:
                    closed = True
                    break
                cut = np.flatnonzero(b.seg_start)
                take = int(cut[0]) if len(cut) else len(b.rows)
                ahead.append(slice_blocks(b, take))
                got += float((2.0 * b.acc[:take] * b.L[:take]).sum())
                if take < len(b.rows) or b.ends_in_dwell:
                    closed = True
                    break
                if got >= self.bound:
                    break
            if head.ends_in_dwell:
                closed, ahead = True, []
            if not (closed or got >= self.bound):
                break
            k = len(head.rows)
            parts = [head] + ahead
            M = np.concatenate([np.minimum(p.vmj, p.v) ** 2 for p in parts])
            c = np.concatenate([2.0 * p.acc * p.L for p in parts])
            safe = np.concatenate([p.safe for p in parts])
            seg = np.concatenate([p.seg_start for p in parts])
            entry2, exit2 = _plan(M, c, safe, seg, closed, self.cap)
            self.cap = float(entry2[k - 1] + c[k - 1])
            t = head.dwell.copy()
            t[head.rows] += _trapezoid(head.v, head.acc, head.L, entry2[:k], exit2[:k])
            out.append(t)
            self.pending.pop(0)
        return out


def slice_blocks(b: Blocks, k: int) -> Blocks:
    """The first ``k`` blocks of ``b`` (for look-ahead only: rows, dwell and ends as in ``b``)."""
    return Blocks(b.rows[:k], b.v[:k], b.acc[:k], b.safe[:k], b.L[:k], b.vmj[:k],
                  b.seg_start[:k], b.first_v, b.last_v, b.dwell, b.ends_in_dwell)


def estimate(program, machine: MachineConfig | None = None, model: str = "trapezoid") -> Timing:
    """Per-move times for ``program`` (a :class:`~mnslice.gcode.reader.Program`)."""
    if model == "naive":
        return estimate_naive(program)
    if model != "trapezoid":
        raise ValueError(f"unknown time model {model!r}")
    lim = machine_limits(program, machine)
    planner = TrapezoidPlanner(lim, program.moves.e.shape[1])
    times = planner.add(move_blocks(program.moves, lim)) + planner.finish()
    return Timing(time=times[0], model="trapezoid")


def sum_by(values: np.ndarray, keys: np.ndarray, names=None) -> dict:
    """Sum per-move ``values`` by integer ``keys`` (``-1`` -> :data:`NO_FEATURE`); names map
    keys to labels."""
    out: dict = {}
    keys = np.asarray(keys)
    if len(keys) == 0:
        return out
    u, inv = np.unique(keys, return_inverse=True)
    sums = np.bincount(inv, weights=values, minlength=len(u))
    for kk, s in zip(u.tolist(), sums.tolist()):
        label = NO_FEATURE if kk < 0 else (names[kk] if names is not None and kk < len(names) else kk)
        out[label] = out.get(label, 0.0) + s
    return out


def feature_seconds(moves, times: np.ndarray, names) -> dict:
    """Seconds per ``;TYPE:`` name of ``names`` (moves outside any ``;TYPE:`` run under
    :data:`NO_FEATURE`); sums to the total. Where a ``;TYPES:`` line gave a move's depositing
    nozzles different features (``Moves.features``), its time is shared among them equally
    per depositing nozzle (a pair pass laying an external and an inner perimeter: half each)."""
    rows, keys, share = feature_shares(moves)
    return sum_by(np.asarray(times, float)[rows] * share, keys, names)


def feature_shares(moves) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How :func:`feature_seconds` shares each move's time: ``rows``, ``keys`` (feature
    index) and ``share`` ``(k,)``, so a feature's seconds are the sum of ``times[rows] *
    share`` over its keys (every move once, a move of mixed features once per depositing
    nozzle at ``1 / count``)."""
    feature = np.asarray(moves.feature).astype(np.int64)
    every = np.arange(len(feature))
    features = getattr(moves, "features", None)
    if features is None:
        return every, feature, np.ones(len(feature))
    dep = (moves.e > 0) & moving_mask(moves)[:, None]
    count = dep.sum(axis=1)
    mixed = (count > 0) & np.any(dep & (features != feature[:, None]), axis=1)
    rows, noz = np.nonzero(dep & mixed[:, None])
    return (np.r_[every[~mixed], rows], np.r_[feature[~mixed], features[rows, noz].astype(np.int64)],
            np.r_[np.ones(int((~mixed).sum())), 1.0 / count[rows]])


def layer_seconds(moves, times: np.ndarray, count: int | None = None) -> np.ndarray:
    """Seconds per layer index ``(count,)`` (default: up to the last layer of ``moves``);
    moves outside layers are not included."""
    lay = np.asarray(moves.layer, dtype=np.int64)
    ok = lay >= 0
    if count is None:
        count = int(lay[ok].max()) + 1 if ok.any() else 0
    return np.bincount(lay[ok], weights=np.asarray(times, float)[ok], minlength=count)[:count]


def time_by_feature(program, timing: Timing) -> dict:
    """Seconds per ``;TYPE:`` name of a read program (see :func:`feature_seconds`)."""
    return feature_seconds(program.moves, timing.time, program.feature_names)


def time_by_layer(program, timing: Timing) -> np.ndarray:
    """Seconds per layer (``len(program.layers)``,); moves outside layers are not included."""
    return layer_seconds(program.moves, timing.time, len(program.layers))


def time_by_nozzle(program, timing: Timing) -> np.ndarray:
    """Seconds each nozzle deposits ``(n,)``: moves with its E > 0 that change X, Y or U."""
    mv = program.moves
    dep = (mv.e > 0) & moving_mask(mv)[:, None]
    return (dep * timing.time[:, None]).sum(axis=0)

"""Couplings remembered per ring pair (planner/pairs.py ``_found``): the same couplings as
``find_couplings`` at either search's length, found once for both."""

from __future__ import annotations

import numpy as np

from mnslice.planner import coupled, pairs
from mnslice.planner.layercache import RecentCache


def _rect(w: float, h: float, inset: float = 0.0) -> np.ndarray:
    return np.array([[inset, inset], [w - inset, inset], [w - inset, h - inset], [inset, h - inset]])


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.s, y.s) and np.array_equal(x.t, y.t) and x.closed == y.closed
        for x, y in zip(a, b))


def test_remembered_couplings_are_find_couplings_at_both_lengths(monkeypatch):
    outer, inner = _rect(40.0, 18.0), _rect(40.0, 18.0, 0.45)
    d = np.array([20.0, 0.0])
    calls = []
    real = coupled.find_couplings
    monkeypatch.setattr(pairs, "find_couplings", lambda *a, **k: calls.append(k) or real(*a, **k))
    monkeypatch.setattr(pairs, "_FOUND", RecentCache())
    for loop_a, loop_b in ((outer, outer), (outer, inner), (inner, outer)):
        for share in (pairs.MIN_GREEDY, pairs.MIN_COUPLED):
            want = real(loop_a, loop_b, d, step=pairs.STEP, ratio=pairs.RATIO, min_length=share * 20.0)
            assert _same(pairs._found(loop_a.copy(), loop_b.copy(), d, share * 20.0), want)
    # opposite walls 18 mm apart: couplings at 20 mm (nozzle b 8.7 mm behind)
    assert pairs._found(outer, outer, d, pairs.MIN_GREEDY * 20.0)
    assert len(calls) == 3    # each ring pair searched once, at the shorter length
    assert all(k["min_length"] == pairs.MIN_GREEDY * 20.0 for k in calls)


def test_offsets_of_one_length_share_their_couplings(monkeypatch):
    """A square head's sides (20 mm along X and along -Y) find the same couplings: searched once."""
    outer = _rect(40.0, 18.0)
    calls = []
    real = coupled.find_couplings
    monkeypatch.setattr(pairs, "find_couplings", lambda *a, **k: calls.append(k) or real(*a, **k))
    monkeypatch.setattr(pairs, "_FOUND", RecentCache())
    side, other = np.array([20.0, 0.0]), np.array([0.0, -20.0])
    want = real(outer, outer, other, step=pairs.STEP, ratio=pairs.RATIO,
                min_length=pairs.MIN_GREEDY * 20.0)
    assert want    # opposite walls 18 mm apart
    assert _same(pairs._found(outer, outer, side, pairs.MIN_GREEDY * 20.0), want)
    assert _same(pairs._found(outer, outer, other, pairs.MIN_GREEDY * 20.0), want)
    assert len(calls) == 1


def _disc(x: float, y: float, r: float, k: int = 48) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    return np.column_stack([x + r * np.cos(a), y + r * np.sin(a)])


LOOPS = [_rect(40.0, 18.0), _rect(40.0, 18.0, 0.45), _disc(10.0, 30.0, 6.0), _disc(60.0, 9.0, 12.0),
         _disc(200.0, 0.0, 3.0)]


def test_short_searches_cut_nothing_long():
    """The search's early exits (hits in runs too short, branches too short) drop only what the
    final length test drops: the couplings at 0.4 D are those at 0.01 mm that long."""
    for d in (np.array([20.0, 0.0]), np.array([-20.0, 20.0])):
        D = float(np.hypot(*d))
        for a in LOOPS:
            for b in LOOPS:
                long = coupled.find_couplings(a, b, d, step=pairs.STEP, ratio=pairs.RATIO,
                                              min_length=pairs.MIN_GREEDY * D)
                short = coupled.find_couplings(a, b, d, step=pairs.STEP, ratio=pairs.RATIO,
                                               min_length=0.01)
                assert _same(long, [c for c in short if c.s[-1] - c.s[0] >= pairs.MIN_GREEDY * D])
    assert any(coupled.find_couplings(a, b, [20.0, 0.0], step=pairs.STEP, ratio=pairs.RATIO,
                                      min_length=8.0) for a in LOOPS for b in LOOPS)


def test_reach_matrix_is_each_pairs_box_test():
    """Every two loops' box test at once; far loops (the disc at x = 200) reach none, and find
    no couplings."""
    reach = coupled.reach_matrix(LOOPS, 20.0)
    for i, a in enumerate(LOOPS):
        for j, b in enumerate(LOOPS):
            assert reach[i, j] == coupled.within_reach(a.min(axis=0), a.max(axis=0),
                                                       b.min(axis=0), b.max(axis=0), 20.0)
            if not reach[i, j]:
                assert not coupled.find_couplings(a, b, [20.0, 0.0], min_length=0.01)
    assert not reach[4].any() and reach[0, 0] and reach[0, 1]

"""Couplings remembered per ring pair (planner/pairs.py ``_found``): the same couplings as
``find_couplings`` at either search's length, found once for both."""

from __future__ import annotations

import numpy as np

from mnslice.planner import coupled, pairs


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
    monkeypatch.setattr(pairs, "_FOUND", {})
    for loop_a, loop_b in ((outer, outer), (outer, inner), (inner, outer)):
        for share in (pairs.MIN_GREEDY, pairs.MIN_COUPLED):
            want = real(loop_a, loop_b, d, step=pairs.STEP, ratio=pairs.RATIO, min_length=share * 20.0)
            assert _same(pairs._found(loop_a.copy(), loop_b.copy(), d, share * 20.0), want)
    # opposite walls 18 mm apart: couplings at 20 mm (nozzle b 8.7 mm behind)
    assert pairs._found(outer, outer, d, pairs.MIN_GREEDY * 20.0)
    assert len(calls) == 3    # each ring pair searched once, at the shorter length
    assert all(k["min_length"] == pairs.MIN_GREEDY * 20.0 for k in calls)

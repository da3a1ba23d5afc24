"""Couplings near a tangency (planner/coupled.py): two holes a little more than a nozzle
distance apart (featuretype's eight holes are 28.5 mm apart, the square head's diagonal is
28.28 mm). The circle of radius D round a point of one hole meets the other hole nearly
tangentially, and nozzle b sweeps its hole fast, then runs out of reach: a branch followed
from sample to sample must stop there, not jump over the stretch of loop b that is out of
reach (its moves would cut across the hole by a tenth of a millimetre).

Read back independently: the machine states as written (rounded) interpolated linearly in X,
Y and U, 64 points a move, each nozzle's part-frame point measured against its whole loop
with shapely.
"""

from __future__ import annotations

import numpy as np
import pytest

from mnslice.config import load_config
from mnslice.planner.coupled import Coupling, Ring, coupled_moves, find_couplings
from mnslice.planner import pairs

from _paths import CONFIGS
from test_coupled import _deviation

#: square4's diagonal pair (nozzles 1 and 3): 28.28 mm
DIAGONAL = (0, 2)


def _hole(centre: tuple[float, float], r: float = 4.056, n: int = 36) -> np.ndarray:
    """A hole as featuretype's are sliced: a 36-gon from 180 degrees, clockwise."""
    a = np.radians(180.0 - 360.0 / n * np.arange(n))
    return np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)])


@pytest.fixture(scope="module")
def holes():
    cfg = load_config(CONFIGS / "square4.toml")
    return cfg, cfg.head.offset_array(), _hole((-28.499, -25.4)), _hole((0.076, -25.4))


def test_holes_a_diagonal_apart_every_coupling_within_tolerance_read_back(holes):
    """Every coupling of the two holes, either way and either nozzle first, laid within
    w / 20 as written; each is a stretch on one side of the tangency (at most half of loop a,
    where a branch that jumped the gap ran 21 of its 25 mm) and both sides are found."""
    cfg, offsets, a, b = holes
    w = cfg.print.line_width
    found = 0
    for pair in (DIAGONAL, DIAGONAL[::-1]):
        d = offsets[pair[1]] - offsets[pair[0]]
        for loop_a, loop_b in ((a, b), (b, a)):
            cs = find_couplings(loop_a, loop_b, d, step=pairs.STEP, ratio=pairs.RATIO,
                                min_length=2.0)
            assert len(cs) >= 4
            for c in cs:
                assert c.length_a <= 0.5 * Ring(loop_a).length
                mv = coupled_moves(loop_a, loop_b, c, offsets, pair, line_width=w, speed=30.0,
                                   machine=cfg.machine)
                dev = _deviation(mv, offsets, loop_a, loop_b)
                assert np.all(dev <= w / 20.0), f"deviation {dev / w} w"
                assert np.all(mv.deviation <= w / 20.0)
                found += 1
    assert found >= 16


def test_a_coupling_that_jumps_the_gap_is_judged_as_written():
    """The two stretches of a hole (r 4.06) and the other hole's inner loop (r 3.60) joined
    over the gap (what sample-to-sample following made of them): nozzle b's moves over it
    run along chords across several vertices of its loop, 0.1 mm and more inside it. The
    module's check measures those moves against the loop itself, as the read back does, not
    against their chords (which kept it at 0.021 mm, within w / 20)."""
    cfg = load_config(CONFIGS / "square4.toml")
    offsets, w = cfg.head.offset_array(), cfg.print.line_width
    a, b = _hole((0.076, -25.4), 3.604), _hole((-28.499, -25.4))
    d = offsets[DIAGONAL[1]] - offsets[DIAGONAL[0]]
    cs = find_couplings(a, b, d, step=pairs.STEP, ratio=pairs.RATIO, min_length=2.0)
    for first in cs:
        after = [c for c in cs if c.direction == first.direction and c.s[0] > first.s[-1]]
        if after:
            break
    second = after[0]
    jump = Coupling(np.r_[first.s, second.s], np.r_[first.t, second.t])
    mv = coupled_moves(a, b, jump, offsets, DIAGONAL, line_width=w, speed=30.0,
                       machine=cfg.machine, max_rounds=2)
    dev = _deviation(mv, offsets, a, b)
    assert dev[1] > 0.1
    assert mv.deviation[1] >= 0.9 * dev[1]


def test_lobed_outline_couplings_stop_at_folds_and_keep_tolerance_read_back():
    """featuretype.STL (inches), layer 100: the outer loop (its holes merged into the wall as
    round lobes) with its inner loop, square4's side pair. Round a lobe the curve folds:
    nozzle a would have to turn back while nozzle b goes on. The longest couplings stop
    there and are laid within w / 20 as written (one that stepped over a fold left its loops
    by 11 mm)."""
    from mnslice.slicer.layers import slice_part
    from mnslice.slicer.mesh import load_part
    from mnslice.slicer.regions import perimeter_loops
    from _paths import shared_model

    cfg = load_config(CONFIGS / "square4.toml")
    offsets, w = cfg.head.offset_array(), cfg.print.line_width
    layers = slice_part(load_part(shared_model("featuretype.STL"), units="inch"), cfg.print)
    loops = sorted((lp.points for lp in perimeter_loops(layers[100].region, cfg.print)),
                   key=len, reverse=True)[:2]
    assert len(loops[0]) > 300
    pair = (0, 3)
    d = offsets[pair[1]] - offsets[pair[0]]
    for loop_a, loop_b in (loops, loops[::-1]):
        cs = find_couplings(loop_a, loop_b, d, step=pairs.STEP, ratio=pairs.RATIO,
                            min_length=10.0)
        assert len(cs) >= 8
        for c in cs[:8]:
            assert np.all(np.diff(c.s) > 0) and np.all(np.diff(c.t) * c.direction > 0)
            mv = coupled_moves(loop_a, loop_b, c, offsets, pair, line_width=w, speed=30.0,
                               machine=cfg.machine)
            dev = _deviation(mv, offsets, loop_a, loop_b)
            assert np.all(dev <= w / 20.0), f"{c.length_a:.1f} mm: deviation {dev / w} w"

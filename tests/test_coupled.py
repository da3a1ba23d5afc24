"""Coupled passes (planner/coupled.py): two nozzles on two loops while the platform turns.

Every check of the written motion here is independent of the module's own: the machine states
are interpolated linearly (X, Y, U, as the firmware moves), 64 points a move, and each
nozzle's part-frame point is measured against its whole loop with shapely.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from mnslice.config import load_config
from mnslice.frames import nozzle_part_positions
from mnslice.planner.coupled import Ring, coupled_moves, coupled_vs_single, find_couplings
from mnslice.planner.head import Head
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer.regions import perimeter_loops

from _paths import CONFIGS, shared_model

SPEED = 40.0


def _cfg(name: str):
    return load_config(CONFIGS / f"{name}.toml")


def _pair(cfg, pair=None) -> tuple[np.ndarray, tuple[int, int]]:
    offsets = cfg.head.offset_array()
    return offsets, pair or Head(offsets, cfg.head.layout).perimeter_pair


def _loops(cfg, *polys):
    return perimeter_loops(shapely.MultiPolygon(list(polys)), cfg.print)


def _disc(x: float, y: float, r: float):
    return shapely.Point(x, y).buffer(r, quad_segs=32)


def _deviation(mv, offsets, loop_a, loop_b, k: int = 64) -> np.ndarray:
    """Largest distance ``(2,)`` of nozzles a and b from their loops along the interpolated motion."""
    tau = np.linspace(0.0, 1.0, k + 1)
    u = (mv.u[:-1, None] + np.diff(mv.u)[:, None] * tau).ravel()
    xy = (mv.xy[:-1, None, :] + np.diff(mv.xy, axis=0)[:, None, :] * tau[:, None]).reshape(-1, 2)
    q = nozzle_part_positions(xy, u, offsets[list(mv.nozzles)])
    return np.array([shapely.distance(shapely.points(q[:, j]), shapely.LinearRing(loop)).max()
                     for j, loop in enumerate((loop_a, loop_b))])


def _plan(cfg, loop_a, loop_b, pair=None, machine=None):
    """The longest coupling of ``loop_a`` with ``loop_b`` and its moves."""
    offsets, pair = _pair(cfg, pair)
    couplings = find_couplings(loop_a, loop_b, offsets[pair[1]] - offsets[pair[0]])
    assert couplings, "no coupling found"
    c = couplings[0]
    mv = coupled_moves(loop_a, loop_b, c, offsets, pair, line_width=cfg.print.line_width,
                       speed=SPEED, machine=machine or cfg.machine)
    return offsets, c, mv


def _assert_written_within_tolerance(cfg, offsets, mv, loop_a, loop_b):
    w = cfg.print.line_width
    dev = _deviation(mv, offsets, loop_a, loop_b)
    assert np.all(dev <= w / 20.0), f"deviation {dev / w} w"
    assert np.all(mv.deviation <= w / 20.0)
    assert mv.u_rate.max() <= cfg.machine.max_speed_u * (1 + 1e-9)
    assert mv.u_accel(cfg.machine.jerk_u).max(initial=0.0) <= cfg.machine.accel_u * (1 + 1e-5)
    return dev


@pytest.mark.parametrize("centre", [(0.0, 0.0), (25.0, -10.0)], ids=["on-axis", "off-axis"])
@pytest.mark.parametrize("preset,pair", [("linear2", None), ("square4", None),
                                         ("square4", (0, 2))],
                         ids=["linear2", "square4", "square4-diagonal"])
def test_circle_pair_curved_coupled_pass(preset, pair, centre):
    cfg = _cfg(preset)
    outer, inner = (lp.points for lp in _loops(cfg, _disc(*centre, 20.0)))
    offsets, c, mv = _plan(cfg, outer, inner, pair)
    la, lb = Ring(outer).length, Ring(inner).length
    assert c.closed and c.direction == 1
    assert c.length_a / la >= 0.9 and c.length_b / lb >= 0.9
    dev = _assert_written_within_tolerance(cfg, offsets, mv, outer, inner)
    # each nozzle's E is its own path: both loops whole, nozzle b slower by the radii
    assert mv.lengths.sum(axis=0) == pytest.approx([la, lb], rel=2e-3)
    assert 0.9 < mv.lengths[:, 1].sum() / mv.lengths[:, 0].sum() < 1.0
    # every vertex of both loops is a sample: moves lay straight pieces of the loops
    for ring, v in ((Ring(outer), mv.s), (Ring(inner), mv.t)):
        f = np.mod(v, ring.length)
        assert np.min(np.abs(f[:, None] - ring.cum[None, :-1]), axis=0).max() < 1e-6
    # the platform turns once round with the pass (the chord between the nozzles turns once)
    assert abs(mv.u[-1] - mv.u[0]) == pytest.approx(360.0, abs=1e-3)
    # the fastest nozzle is at the print speed where nothing limits it
    assert (mv.lengths.max(axis=1) / mv.duration).max() == pytest.approx(SPEED, rel=1e-9)
    times = coupled_vs_single(outer, inner, mv, offsets, cfg, SPEED)
    assert times.coupled < 0.6 * times.single
    assert times.single > (la + lb) / SPEED
    assert dev.max() > 0.0


def test_platform_limits_slow_the_pass():
    cfg = _cfg("linear2")
    outer, inner = (lp.points for lp in _loops(cfg, _disc(25.0, -10.0, 20.0)))
    tight = cfg.machine.model_copy(update={"max_speed_u": 45.0, "accel_u": 90.0})
    offsets, _, free = _plan(cfg, outer, inner)
    _, _, slow = _plan(cfg, outer, inner, machine=tight)
    # about 116 deg/s at 40 mm/s on this circle: the limit sets the pace
    assert free.u_rate.max() > 100.0
    assert slow.u_rate.max() <= 45.0 * (1 + 1e-9)
    assert slow.u_accel(tight.jerk_u).max() <= 90.0 * (1 + 1e-5)
    assert slow.duration.sum() > 2.4 * free.duration.sum()
    t_free = coupled_vs_single(outer, inner, free, offsets, cfg, SPEED).coupled
    t_slow = coupled_vs_single(outer, inner, slow, offsets,
                               cfg.model_copy(update={"machine": tight}), SPEED).coupled
    assert t_slow > 2.0 * t_free


def test_square_opposite_walls_go_together():
    cfg = _cfg("linear2")                     # D = 20; the walls' centrelines 19.55 apart
    loop = _loops(cfg, shapely.box(-10.0, -10.0, 10.0, 10.0))[0].points
    offsets, pair = _pair(cfg)
    ring = Ring(loop)
    across = []
    for c in find_couplings(loop, loop, offsets[1] - offsets[0]):
        a, b = ring.at(c.s), ring.at(c.t)
        if (np.abs(np.abs(b - a) - 19.55) < 1e-6).any(axis=1).mean() > 0.9:
            across.append(c)
    # each wall with the one opposite, nozzle b ahead or behind: 4 walls x 2
    assert len(across) == 8
    shift = math.sqrt(20.0**2 - 19.55**2)     # nozzle b 4.2 mm along the other wall
    for c in across:
        assert c.length_a == pytest.approx(19.55 - shift, abs=0.3)
        assert c.direction == -1              # the opposite wall is laid the other way round
        mv = coupled_moves(loop, loop, c, offsets, pair, line_width=cfg.print.line_width,
                           speed=SPEED, machine=cfg.machine)
        # along the walls one straight move at fixed U (a partner round a corner turns it)
        straight = (mv.lengths > 5.0).all(axis=1)
        assert straight.sum() == 1 and np.diff(mv.u)[straight] == 0.0
        assert mv.lengths[straight].min() > 19.55 - shift - 1.5
        assert len(mv.s) <= 12
        _assert_written_within_tolerance(cfg, offsets, mv, loop, loop)


@pytest.mark.parametrize("diameter", [15.0, 19.0])
def test_circle_smaller_than_the_nozzle_distance_has_no_coupling(diameter):
    cfg = _cfg("linear2")
    loops = [lp.points for lp in _loops(cfg, _disc(0.0, 0.0, diameter / 2.0))]
    d = cfg.head.offset_array()[1]
    assert all(not find_couplings(a, b, d) for a in loops for b in loops)


def test_hole_and_outer_wall():
    cfg = _cfg("linear2")
    ring_region = _disc(0.0, 0.0, 26.0).difference(_disc(0.0, 0.0, 14.0))
    loops = _loops(cfg, ring_region)
    outer = next(lp.points for lp in loops if lp.depth == 0 and not lp.is_hole)
    hole = next(lp.points for lp in loops if lp.depth == 0 and lp.is_hole)
    offsets, c, mv = _plan(cfg, outer, hole)
    # across the wall (11.55 mm): the whole outer wall with the whole hole, the hole (CW) laid
    # against its own direction, nozzle b at 14.2/25.8 of nozzle a's speed
    assert c.closed and c.direction == -1
    assert mv.lengths[:, 1].sum() / mv.lengths[:, 0].sum() == pytest.approx(14.225 / 25.775,
                                                                              rel=1e-2)
    _assert_written_within_tolerance(cfg, offsets, mv, outer, hole)
    # with nozzle b at least 0.6 x nozzle a's speed there is none
    assert not find_couplings(outer, hole, offsets[1], ratio=(0.6, 2.0))


def test_two_islands():
    cfg = _cfg("square4")
    loops = _loops(cfg, _disc(-14.0, 3.0, 8.0), _disc(14.0, -3.0, 8.0))
    first, second = (lp.points for lp in loops if lp.depth == 0)
    offsets, c, mv = _plan(cfg, first, second)
    # the facing sides only (the far sides are more than 20 mm apart)
    assert 0.05 < c.length_a / Ring(first).length < 0.9
    assert not c.closed
    assert np.ptp(mv.u) > 5.0
    _assert_written_within_tolerance(cfg, offsets, mv, first, second)


@pytest.fixture(scope="module")
def torus_layer():
    cfg = _cfg("linear2")
    part = load_part(shared_model("torus.STL"), units="inch")
    layer = slice_part(part, cfg.print)[10]   # z = 2.2 mm: walls 13.5 mm apart
    return cfg, perimeter_loops(layer.region, cfg.print)


@pytest.mark.parametrize("hole", [False, True], ids=["outer", "hole"])
def test_torus_layer_perimeter_pairs(torus_layer, hole):
    cfg, loops = torus_layer
    ext, inner = (next(lp.points for lp in loops if lp.depth == k and lp.is_hole == hole)
                  for k in (0, 1))
    offsets, c, mv = _plan(cfg, ext, inner)
    assert c.length_a / Ring(ext).length >= 0.9 and c.length_b / Ring(inner).length >= 0.9
    _assert_written_within_tolerance(cfg, offsets, mv, ext, inner)
    times = coupled_vs_single(ext, inner, mv, offsets, cfg, SPEED)
    # one lap instead of two: the planned time is about half, and so is the estimate. The part
    # is centred on the axis: the exact head follows the section's facets (+-0.02 mm) by
    # microns per move, X/Y-to-U ratios that jump from move to move (the firmware plans each
    # move in its own X/Y millimetres: 0.66 of the one-nozzle time); the head stands still
    # through a few runs of moves instead (planner.coupled._standing)
    assert mv.duration.sum() < 0.55 * times.single
    assert times.coupled < 0.6 * times.single


def test_torus_layer_outer_wall_with_the_hole(torus_layer):
    cfg, loops = torus_layer
    outer, hole = (next(lp.points for lp in loops if lp.depth == 0 and lp.is_hole == h)
                   for h in (False, True))
    offsets, c, mv = _plan(cfg, outer, hole)
    assert c.closed and c.direction == -1
    _assert_written_within_tolerance(cfg, offsets, mv, outer, hole)


@pytest.mark.parametrize("centre", [(0.0, 0.0), (25.0, -10.0)], ids=["U only", "X, Y and U"])
def test_feeds_give_the_planned_times(centre):
    """F is nozzle 1's X/Y speed on moves of the head, deg/min on moves of U alone (the
    contract's rule): with accelerations out of the way the estimator times each move as planned."""
    cfg = _cfg("linear2")
    outer, inner = (lp.points for lp in _loops(cfg, _disc(*centre, 20.0)))
    offsets, _, mv = _plan(cfg, outer, inner)
    head_still = not np.diff(mv.xy, axis=0).any()
    assert head_still == (centre == (0.0, 0.0))
    free = cfg.machine.model_copy(update={"accel_xy": 1e9, "accel_u": 1e9, "accel_e": 1e9,
                                          "jerk_xy": 1e6, "jerk_u": 1e6, "jerk_e": 1e6})
    t = coupled_vs_single(outer, inner, mv, offsets, cfg.model_copy(update={"machine": free}),
                          SPEED)
    assert t.coupled == pytest.approx(mv.duration.sum(), rel=1e-4)
    # the one-nozzle baseline: both loops at the print speed and a hop at travel speed
    hop = np.hypot(*(Ring(outer).at(mv.s[-1]) - Ring(inner).at(mv.t[0]))[0])
    expected = (Ring(outer).length + Ring(inner).length) / SPEED + hop / cfg.machine.travel_speed
    assert t.single == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("off", [0.004, 0.012])
def test_loop_all_but_on_the_axis_is_laid_by_turning_u_alone(off):
    """A hole a few microns off the platform axis (the torus'): the exact head creeps by
    rounding steps, and each move of X/Y among moves of U alone makes the firmware plan in other
    units and all but stop. The head stands still instead, the nozzles within w / 20 (judged on
    the interpolated motion), and the pass takes the time a centred one takes."""
    cfg = _cfg("square4")
    outer, inner = (lp.points for lp in _loops(cfg, _disc(off, 0.0, 13.0)))
    offsets, _, mv = _plan(cfg, outer, inner)
    assert not np.diff(mv.xy, axis=0).any()
    _assert_written_within_tolerance(cfg, offsets, mv, outer, inner)
    t = coupled_vs_single(outer, inner, mv, offsets, cfg, SPEED)
    centred = _loops(cfg, _disc(0.0, 0.0, 13.0))
    offsets, _, mv0 = _plan(cfg, centred[0].points, centred[1].points)
    t0 = coupled_vs_single(centred[0].points, centred[1].points, mv0, offsets, cfg, SPEED)
    assert t.coupled < 1.01 * t0.coupled
    assert t.coupled < 0.6 * t.single


@pytest.mark.parametrize("line_width", [0.45, 0.2, 0.1])
def test_tighter_tolerance_gives_more_moves(line_width):
    cfg = _cfg("linear2")
    outer, inner = (lp.points for lp in _loops(cfg, _disc(25.0, -10.0, 20.0)))
    offsets, pair = _pair(cfg)
    c = find_couplings(outer, inner, offsets[1])[0]
    mv = coupled_moves(outer, inner, c, offsets, pair, line_width=line_width, speed=SPEED,
                       machine=cfg.machine)
    assert np.all(_deviation(mv, offsets, outer, inner) <= line_width / 20.0)
    # 256 moves end at the loops' vertices; w / 20 below the polygon's own bow needs more
    assert (len(mv.s) - 1 == 256) == (line_width == 0.45)


def test_polygonal_outline():
    """A pentagon's walls with each other and with the inner perimeter: nozzle b's speed
    within the ratio everywhere, and the written motion within w / 20 round the corners."""
    cfg = _cfg("square4")
    loops = [lp.points for lp in
             _loops(cfg, shapely.Polygon([(0, 0), (40, 0), (40, 8), (15, 30), (0, 30)]))]
    offsets, pair = _pair(cfg)
    d = offsets[pair[1]] - offsets[pair[0]]
    found = [(a, b, c) for a in loops for b in loops for c in find_couplings(a, b, d)]
    assert len(found) > 10
    for a, b, c in found:
        r = np.abs(np.diff(c.t) / np.diff(c.s))
        assert r.min() >= 0.5 - 1e-9 and r.max() <= 2.0 + 1e-9
        assert np.all(np.diff(c.s) > 0) and np.all(np.diff(c.t) * c.direction > 0)
    turning = 0
    for a, b, c in found[::3]:
        mv = coupled_moves(a, b, c, offsets, pair, line_width=cfg.print.line_width, speed=SPEED,
                           machine=cfg.machine)
        _assert_written_within_tolerance(cfg, offsets, mv, a, b)
        turning += np.ptp(mv.u) > 5.0
    assert turning > 0


def test_machined_part_layer_every_coupling_monotone_and_within_tolerance():
    """featuretype.STL (inches), a layer of a plate with holes: every coupling of every pair of
    loops is monotone with nozzle b's speed within the ratio, also those that run through loop
    a's start (joined there, branches going the same way only), and laid within w / 20."""
    cfg = _cfg("linear2")
    part = load_part(shared_model("featuretype.STL"), units="inch")
    layers = slice_part(part, cfg.print)
    loops = [lp.points for lp in perimeter_loops(layers[174].region, cfg.print)]
    offsets, pair = _pair(cfg)
    through_start = 0
    for a in loops:
        for b in loops:
            for c in find_couplings(a, b, offsets[1]):
                r = np.diff(c.t) / np.diff(c.s) * c.direction
                assert r.min() >= 0.5 - 1e-9 and r.max() <= 2.0 + 1e-9
                if c.s[-1] > Ring(a).length and not c.closed:
                    through_start += 1
                    mv = coupled_moves(a, b, c, offsets, pair, line_width=cfg.print.line_width,
                                       speed=SPEED, machine=cfg.machine)
                    assert mv.deviation.max() <= cfg.print.line_width / 20.0
    assert through_start >= 3

"""Chained couplings (planner/pairs.py ``_chains``, planner/coupled.py ``Chain``,
``chained_moves``): two round holes a little more than the square head's diagonal apart
(featuretype's: r 3.4 mm, centres 28.575 mm apart, the diagonal 28.28 mm). Each coupling of
one hole's loop with the other's folds near the line of centres, so each is half a loop; one
pass lays both halves, nozzle 1 laying its loop on alone between them while the platform
turns (nozzle b primed, E 0), so nozzle 1's bead runs on round its loop and only the other
loop's two short leftovers need travels.

Read back from a written program: nozzle 1 lays its loop in one bead within w / 20 of it
(the motion as the firmware interpolates X, Y and U), nozzle b its halves within w / 20,
every bead inside the part at the right flow, each loop's length laid once, and the plan is
faster by the trapezoidal estimate than nozzle 1 laying both loops at the chain's platform
angle (from another angle the planner counts the turn to it: ``entry_seconds``).
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from mnslice.analysis.check import deposition_check
from mnslice.analysis.simulate import simulate
from mnslice.config import load_config
from mnslice.features import Feature
from mnslice.planner import pairs
from mnslice.planner.coupled import Chain, Ring
from mnslice.planner.model import CoupledPass, LayerPlan
from mnslice.planner.plan import LayerPlanner
from mnslice.slicer.model import Layer

from _paths import CONFIGS
from _progs import plan_program

#: featuretype's small holes: radius, centre distance (x)
RADIUS, APART = 3.4, 28.575


def _circle(r: float, centre, n: int = 72) -> np.ndarray:
    """A counter-clockwise ``n``-gon ``(n, 2)`` of radius ``r`` round ``centre``."""
    a = 2.0 * np.pi * np.arange(n) / n
    return np.column_stack([np.cos(a), np.sin(a)]) * r + np.asarray(centre, float)


@pytest.fixture(scope="module")
def holes():
    """The two holes' outer loops (bead centres w / 2 from the hole), the plate round them
    (``region``), the config, head and layer."""
    cfg = load_config(CONFIGS / "square4.toml")
    w = cfg.print.line_width
    centres = [(-APART / 2.0, 0.0), (APART / 2.0, 0.0)]
    rings = [_circle(RADIUS + w / 2.0, c) for c in centres]
    region = shapely.box(-30.0, -12.0, 30.0, 12.0).difference(
        shapely.union_all([shapely.Polygon(_circle(RADIUS, c, 360)) for c in centres]))
    layer = Layer(index=5, z=1.2, height=0.2, region=shapely.MultiPolygon([region]))
    return cfg, LayerPlanner(cfg).head, rings, region, layer


def _chain_plan(cfg, head, rings, layer):
    """The straight plan (nozzle 1 lays each loop) and the planner's plan with the platform
    already at the chain's angle (no turn to it), and that angle."""
    feats = [Feature.EXTERNAL_PERIMETER] * 2
    speeds = [cfg.print.external_perimeter_speed] * 2
    o = head.offsets
    d = o[2] - o[0]
    found = pairs._found(rings[0], rings[1], d, pairs.CHAIN_MIN * np.hypot(*d),
                         pairs.CHAIN_RATIO, pairs.CHAIN_MIN)
    chains = pairs._chains(found, Ring(rings[0]), Ring(rings[1]))
    assert chains and all(isinstance(c, Chain) and len(c.links) == 2 for c in chains)
    built = pairs._coupled_moves(rings, feats, speeds, chains[0], 0, 1, (0, 2), head, cfg, 0.0)
    assert built is not None
    u0 = float(built[0].u_path[0])

    def straight_at(u):
        out = []
        for ring, f, v in zip(rings, feats, speeds):
            out += pairs.polyline_passes(ring, 0, u, o, f, v)
        return out

    straight = straight_at(u0)
    plan = pairs.with_coupled_pairs(straight, rings, feats, speeds, head, cfg, layer, u0,
                                    cursor=rings[0][0])
    return straight, plan, u0


def test_two_holes_couplings_fold_into_halves_that_one_pass_chains(holes):
    """Each coupling of the two loops at the diagonal is about half a loop (it folds near the
    line of centres); a chain of two lays nozzle 1's loop nearly whole in one pass, nozzle b's
    E zero while nozzle 1 goes on alone, both nozzles within w / 20 of their loops along the
    interpolated motion where they deposit."""
    from mnslice.frames import nozzle_part_positions

    cfg, head, rings, _, layer = holes
    w = cfg.print.line_width
    straight, plan, _ = _chain_plan(cfg, head, rings, layer)
    chained = [p for p in plan if isinstance(p, CoupledPass)]
    assert len(chained) == 1
    p = chained[0]
    length = Ring(rings[0]).length
    assert float(p.e_mm[:, 0].sum()) >= 0.85 * length          # nozzle 1: nearly all its loop
    assert 0.5 * length <= float(p.e_mm[:, 1].sum()) <= 0.9 * length   # nozzle b: its halves
    solo = p.e_mm[:, 1] == 0.0
    assert solo.any() and not solo[:3].any() and not solo[-3:].any()  # off in the middle only
    tau = np.linspace(0.0, 1.0, 33)
    u = p.u_path[:-1, None] + np.diff(p.u_path)[:, None] * tau
    xy = p.xy[:-1, None, :] + np.diff(p.xy, axis=0)[:, None, :] * tau[:, None]
    q = nozzle_part_positions(xy.reshape(-1, 2), u.ravel(), head.offsets[list(p.nozzles)])
    q = q.reshape(len(p.feed), len(tau), 2, 2)
    for j in range(2):
        laying = p.e_mm[:, j] > 0.0
        pts = shapely.points(q[laying, :, j].reshape(-1, 2))
        dev = shapely.distance(pts, shapely.LinearRing(rings[j])).max()
        assert dev <= w / 20.0 + 1e-3, f"nozzle {p.nozzles[j]}: {dev / w:.3f} w"


def test_a_chained_plan_of_two_holes_reads_back_inside_at_the_right_flow_and_faster(holes):
    """The plan written and read back: every bead inside the plate, at the right flow, no
    deposit while retracted, each loop's length laid once; faster than the straight plan at
    the chain's angle (from the layer's angle the turn there costs more)."""
    cfg, head, rings, region, layer = holes
    straight, plan, u0 = _chain_plan(cfg, head, rings, layer)
    assert any(isinstance(p, CoupledPass) for p in plan)
    at_zero = []
    for ring in rings:
        at_zero += pairs.polyline_passes(ring, 0, 0.0, head.offsets, Feature.EXTERNAL_PERIMETER,
                                         cfg.print.external_perimeter_speed)
    turn = pairs.entry_seconds(plan, at_zero, cfg, rings[0][0], 0.0)
    assert turn > 0.0
    assert pairs.passes_seconds(plan, layer, cfg) < pairs.passes_seconds(straight, layer, cfg) - 0.1
    prog = plan_program(cfg, LayerPlan(layer, tuple(plan)), "holes")
    sim = simulate(prog)
    assert not [v for v in sim.violations if v["kind"] != "unbalanced_end"]
    check = deposition_check(sim, [shapely.MultiPolygon([region])])
    assert check["outside_share"] <= 1e-3
    assert check["flow_error_max"] <= 0.01
    assert check["overlap_max"] <= 0.03
    assert float(sim.deposited_mm.sum()) == pytest.approx(sum(Ring(r).length for r in rings),
                                                          rel=5e-3)
    assert sim.deposited_mm[2] > 0.5 * Ring(rings[1]).length    # nozzle 3 lays half a loop


def test_a_row_of_four_holes_goes_in_two_pairs(holes):
    """Four holes' loop groups in a row, 28.575 mm apart (featuretype's): the first with the
    second and the third with the fourth go together (the greedy pairing alone took the
    middle two, the outer two then had no partner)."""
    from mnslice.slicer.model import Loop

    cfg, head, _, _, _ = holes
    w = cfg.print.line_width
    # the middle two a hair nearer the diagonal, so the least-miss pairing takes them first
    xs = [-1.5 * APART, -0.5 * APART + 0.01, 0.5 * APART - 0.01, 1.5 * APART]
    groups = [[Loop(_circle(RADIUS + (k + 0.5) * w, (x, 0.0), 36), k, True, 0) for k in range(2)]
              for x in xs]
    runs = pairs.neighbour_groups(groups, head)
    centres = [sorted(round(float(g[0].points[:, 0].mean()), 2) for g in run) for run in runs]
    assert len(runs) == 2
    assert centres == [[round(xs[0], 2), round(xs[1], 2)], [round(xs[2], 2), round(xs[3], 2)]]

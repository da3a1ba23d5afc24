"""Couplings on curved outlines at about one platform angle (planner/pairs.py, ``SWING_MAX``):
a plate whose long walls are broken by round lobes 28.5 mm apart (featuretype's layers
85-130: one loop of ~390 vertices, eight lobes). Too many vertices for the search of several
couplings on straight outlines, it was laid by one coupling that swung the platform round
the part (or none); the stretches of wall between two lobes lie a diagonal (28.28 mm) from
the next ones along the same wall, so nozzles 1 and 3 lay one while nozzle 1's partner lays
the next, the platform all but standing, one such pair after another.

Read back from a written program: coupled passes lay the walls two at a time (perimeter
concurrency up from the old plan's), inside the part, at the right flow, and the program is
faster than with the search kept to straight outlines.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from mnslice.analysis.stats import summarize
from mnslice.config import load_config
from mnslice.pipeline import slice_to_text
from mnslice.planner import pairs
from mnslice.planner.coupled import Ring, chord_swings, find_couplings

from _paths import CONFIGS, assert_deposits_right, shared_model, sliced_and_checked

LAYER = 0.4
#: featuretype's lobes: 28.5 mm apart along the wall, radius 6, centres 5.8 mm inside it (a 3 mm mouth)
PITCH, RADIUS, INSET = 28.5, 6.0, 5.8


def _lobed_plate() -> shapely.Polygon:
    """A 126 x 63 mm plate with four round lobes cut into each long wall (C-shaped notches
    that break through it), 64-gons: a loop of about 500 vertices."""
    plate = shapely.box(-63.0, -31.5, 63.0, 31.5)
    xs = PITCH * (np.arange(4) - 1.5)
    lobes = [shapely.Point(x, y).buffer(RADIUS, quad_segs=16)
             for x in xs for y in (31.5 - INSET, -31.5 + INSET)]
    return plate.difference(shapely.union_all(lobes))


def test_a_lobed_wall_couples_with_itself_a_diagonal_along_at_one_angle():
    """Along the wall, stretches between lobes have partners a diagonal (28.28 mm) further on
    whose chord turns less than SWING_MAX: the couplings the search of a large loop keeps."""
    cfg = load_config(CONFIGS / "square4.toml")
    o = cfg.head.offset_array()
    ring = np.asarray(_lobed_plate().exterior.coords)[:-1]
    assert len(ring) > pairs.GREEDY_MAX_VERTICES
    cs = find_couplings(ring, ring, o[2] - o[0], step=pairs.STEP, ratio=pairs.RATIO,
                        min_length=pairs.MIN_GREEDY * 28.28)
    swing = chord_swings(cs, Ring(ring), Ring(ring))
    level = [c for c, sw in zip(cs, swing) if sw <= pairs.SWING_MAX]
    assert len(level) >= 6
    assert max(c.length_a for c in level) >= 15.0
    assert max(swing) > 30.0            # others turn the platform round the part


@pytest.fixture(scope="module")
def featuretype_layer():
    """featuretype's layer 100 (inches; 127 x 64 mm): its regions, as the pipeline makes them."""
    from mnslice.slicer.layers import slice_part
    from mnslice.slicer.mesh import load_part
    from mnslice.slicer.regions import make_regions

    cfg = load_config(CONFIGS / "square4.toml")
    part = load_part(shared_model("featuretype.STL"), units="inch", machine=cfg.machine)
    return make_regions(slice_part(part, cfg.print), cfg.print, 100, 101)[0]


def _planned(cfg, reg, swing_max: float):
    """The layer's outer and inner loop planned as the layer planner plans them, with the
    search of large loops kept to couplings turning at most ``swing_max``: ``(plan, straight
    plan, rings, layer)``."""
    from mnslice.planner.plan import SEAM_HINT, LayerPlanner

    layer = reg.layer
    planner = LayerPlanner(cfg)
    planner.u, planner.cursor, planner.layer = 0.0, SEAM_HINT, layer
    group = planner._pair_loops(reg.loops)[0]
    rings, feats, speeds, straight = planner._straight_group(group, layer.index)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pairs, "SWING_MAX", swing_max)
        plan = pairs.with_coupled_pairs(straight, rings, feats, speeds, planner.head, cfg,
                                        layer, 0.0)
    return plan, straight, rings, layer


def test_featuretype_s_lobed_walls_go_in_pairs_at_one_angle_within_tolerance(featuretype_layer):
    """featuretype's layer 100 (one loop of 389 vertices, eight lobes, and its inner loop):
    several coupled passes, each turning the platform by under SWING_MAX, each nozzle
    within w / 20 of its loop along the motion as written (X, Y, U interpolated linearly),
    every loop's length laid once; the estimate times the plan faster than the plan found
    without them (one long coupling round the part, or none) and than the straight plan."""
    from mnslice.frames import nozzle_part_positions
    from mnslice.planner.model import CoupledPass

    cfg = load_config(CONFIGS / "square4.toml")
    w, o = cfg.print.line_width, cfg.head.offset_array()
    plan, straight, rings, layer = _planned(cfg, featuretype_layer, pairs.SWING_MAX)
    old, _, _, _ = _planned(cfg, featuretype_layer, -1.0)
    assert sum(len(r) for r in rings) > pairs.GREEDY_MAX_VERTICES
    coupled = [p for p in plan if isinstance(p, CoupledPass)]
    assert len(coupled) >= 5
    loops = [shapely.LinearRing(r) for r in rings]
    tau = np.linspace(0.0, 1.0, 33)
    for p in coupled:
        assert np.ptp(p.u_path) <= pairs.SWING_MAX
        u = (p.u_path[:-1, None] + np.diff(p.u_path)[:, None] * tau).ravel()
        xy = (p.xy[:-1, None, :] + np.diff(p.xy, axis=0)[:, None, :] * tau[:, None]).reshape(-1, 2)
        q = nozzle_part_positions(xy, u, o[list(p.nozzles)])
        for j in range(2):   # the nearer loop: a pass of the inner loop lies w from the outer
            dev = min(shapely.distance(shapely.points(q[:, j]), lp).max() for lp in loops)
            assert dev <= w / 20.0 + 1e-3, f"deviation {dev / w} w"
    laid = sum(float(p.e_mm.sum()) if isinstance(p, CoupledPass)
               else float((p.spans[:, 2] - p.spans[:, 1]).sum()) for p in plan)
    assert laid == pytest.approx(sum(shapely.LinearRing(r).length for r in rings), rel=2e-3)
    assert pairs.passes_seconds(plan, layer, cfg) < pairs.passes_seconds(old, layer, cfg) - 1.0
    assert pairs.passes_seconds(plan, layer, cfg) < pairs.passes_seconds(straight, layer, cfg) - 1.0


@pytest.fixture(scope="module")
def lobed_programs(tmp_path_factory):
    """The plate 0.8 mm high: square4's program read back with the mesh, and the estimate
    of the same plate with the search of several couplings kept to straight outlines."""
    import trimesh

    folder = tmp_path_factory.mktemp("lobed")
    mesh = folder / "lobed.stl"
    trimesh.creation.extrude_polygon(_lobed_plate(), 2 * LAYER).export(mesh)
    out = folder / "lobed.gcode"
    summary = sliced_and_checked(mesh, out, "square4", LAYER)
    cfg = load_config(CONFIGS / "square4.toml", {"print": {"layer_height": LAYER}})
    with pytest.MonkeyPatch.context() as mp:     # as before: no coupling passes the swing
        mp.setattr(pairs, "SWING_MAX", -1.0)
        old_text, _, _ = slice_to_text(mesh, cfg)
    old = folder / "old.gcode"
    old.write_text(old_text)
    return summary, summarize(old, machine=cfg.machine)


@pytest.mark.slow
def test_lobed_walls_are_laid_in_pairs_inside_the_part_at_the_right_flow(lobed_programs):
    """The written program read back with the mesh: every bead inside the part at the right
    flow; perimeters laid more nearly two at a time than by the old plan, and faster."""
    summary, old = lobed_programs
    assert_deposits_right(summary)
    # more of the walls laid two at a time than the old plan did, and faster
    assert summary["perimeter_concurrency"] >= old["perimeter_concurrency"] + 0.05
    assert summary["time_s"] < old["time_s"] - 2.0

"""Thin solid bands along sloping walls (a torus' skins as PrusaSlicer grows them, which
``convert`` keeps): a solid area of several rings round the platform axis is laid in arcs on
each ring's own radii, and a solid area's edge towards the sparse infill beside it gets no gap
fill (there is no perimeter bead there to close up to).

Figures come from the planner's own plan: the arcs' centre lines (``arcs.sweep_lines``), their
beads against the area, and the trapezoidal estimate of the plans (``LayerPlanner._from_cursor``).
"""

from __future__ import annotations

import numpy as np
import shapely

from mnslice.config import load_config
from mnslice.features import Feature
from mnslice.planner.arcs import arc_alignments, arc_passes, sweep_lines
from mnslice.planner.model import CoupledPass
from mnslice.planner.plan import LayerPlanner, _radial_groups
from mnslice.slicer.model import Layer, LayerRegions

INNER, OUTER = (18.55, 20.28), (30.53, 32.24)     # the torus' thin skins (layer 12, square4)


def _annulus(r_in: float, r_out: float):
    return shapely.Point(0, 0).buffer(r_out, 256).difference(shapely.Point(0, 0).buffer(r_in, 256))


def _band_layer():
    solid = shapely.MultiPolygon([_annulus(*INNER), _annulus(*OUTER)])
    sparse = shapely.MultiPolygon([_annulus(INNER[1], OUTER[0])])
    layer = Layer(12, 2.6, 0.2, shapely.MultiPolygon([_annulus(INNER[0], OUTER[1])]))
    return LayerRegions(layer=layer, loops=(), solid=solid, top=shapely.MultiPolygon(),
                        sparse=sparse)


def _beads(passes, offsets, w):
    lines = [ln for p in passes if isinstance(p, CoupledPass) for ln in sweep_lines(p, offsets)]
    return shapely.union_all(shapely.buffer([shapely.linestrings(ln) for ln in lines], w / 2.0,
                                            cap_style="flat"))


def test_radial_groups_are_the_rings_outermost_first():
    reg = _band_layer()
    rings = _radial_groups(reg.solid)
    assert [round(r.area) for r in rings] == [round(_annulus(*OUTER).area), round(_annulus(*INNER).area)]
    # pieces whose radial extents overlap stay one group (a ring cut in two)
    halves = _annulus(*OUTER).difference(shapely.box(-1, -40, 1, 40))
    assert len(_radial_groups(halves)) == 1


def test_thin_rings_laid_in_arcs_on_their_own_radii_without_gap_fill():
    cfg = load_config("square4")
    w = cfg.print.line_width
    planner = LayerPlanner(cfg)
    passes = list(planner.plan(_band_layer()).passes)
    solid = [p for p in passes if p.feature is Feature.SOLID_INFILL]
    assert solid and all(isinstance(p, CoupledPass) for p in solid)
    assert not [p for p in passes if p.feature is Feature.GAP_FILL]
    radii = np.unique(np.round([np.hypot(*ln[0]) for p in solid
                                for ln in sweep_lines(p, planner.head.offsets)], 3))
    for (r_in, r_out), towards_sparse in ((INNER, 1), (OUTER, 0)):
        mine = radii[(radii > r_in) & (radii < r_out)]
        # each ring's beads tile it, a line width apart, flush with its edge away from the
        # sparse infill: the width left over (under a line) lies along the sparse infill
        assert np.allclose(np.diff(mine), w, atol=2e-3)
        edge = (r_in, r_out)[1 - towards_sparse]
        assert abs(abs(edge - (mine[0], mine[-1])[1 - towards_sparse]) - w / 2) < 2e-3
        assert r_out - r_in - (mine[-1] - mine[0] + w) < w
        ring = _annulus(r_in, r_out)
        cover = shapely.intersection(_beads(solid, planner.head.offsets, w), ring).area / ring.area
        assert cover > (mine[-1] - mine[0] + w) / (r_out - r_in) - 0.01   # the span they lay, whole


def test_rings_on_their_own_radii_beat_one_set_of_radii_by_the_estimate():
    cfg = load_config("square4")
    reg = _band_layer()
    planner = LayerPlanner(cfg)
    planner.plan(reg)                     # the layer's state (its sparse area) as when it is planned
    planner.u, planner.cursor = 0.0, None
    spacing = cfg.print.line_width
    whole = arc_passes(reg.solid, Feature.SOLID_INFILL, spacing, True, planner.head, cfg, 40.0, 0.0,
                       arc_alignments(reg.solid, spacing, True, spacing)[0])
    own = list(planner._arc_candidates(reg.solid, Feature.SOLID_INFILL, spacing, True, 40.0))[-1]

    def seconds(ps):
        return planner._from_cursor(ps + planner._solid_gaps_after(reg.solid, ps, 12))
    assert seconds(own) < 0.9 * seconds(whole)


def _two_layer_source(below_sparse: bool):
    """A made-up source: layer 0 sparse infill lines 2 mm apart over x, y in [0, 20] (or none:
    a void), layer 1 bridge lines over x, y in [2, 18]."""
    from mnslice.convert.source import SourceProgram

    ys0 = np.arange(0.0, 20.01, 2.0) if below_sparse else np.zeros(0)
    ys1 = np.arange(2.0, 18.01, 0.45)
    a = np.vstack([np.column_stack([np.zeros_like(ys0), ys0]), np.column_stack([np.full_like(ys1, 2.0), ys1])])
    b = np.vstack([np.column_stack([np.full_like(ys0, 20.0), ys0]), np.column_stack([np.full_like(ys1, 18.0), ys1])])
    layer = np.r_[np.zeros(len(ys0), int), np.ones(len(ys1), int)]
    feature = np.r_[np.full(len(ys0), int(Feature.INTERNAL_INFILL)), np.full(len(ys1), int(Feature.BRIDGE_INFILL))]
    k = len(a)
    src = SourceProgram("s.gcode", "prusaslicer", a, b, layer, feature, np.ones(k), np.full(k, 1800.0),
                        np.full(k, 0.45), 2 * np.arange(k), [(0, 0.2, 0.2), (1, 0.4, 0.2)], 1.75, {})
    return src, np.flatnonzero(layer == 1)


def test_bridges_that_bridge_nothing_below_are_solid_infill_over_a_void_bridges():
    from mnslice.convert.recover import _bridges_nothing

    section = shapely.MultiPolygon([shapely.box(0.0, 0.0, 20.0, 20.0)])
    src, bridge = _two_layer_source(below_sparse=True)
    assert _bridges_nothing(bridge, src, 1, 0.45, 2.0, section)        # PrusaSlicer's internal bridge
    assert not _bridges_nothing(bridge, src, 1, 0.45, 0.0, section)    # (its sparse gaps not closed)
    void, bridge = _two_layer_source(below_sparse=False)
    assert not _bridges_nothing(bridge, void, 1, 0.45, 2.0, section)   # nothing below: a bridge
    # sparse lines only either side of a 12 mm cavity: the bridge across it stays one
    src, bridge = _two_layer_source(below_sparse=True)
    mid = 0.5 * (src.a + src.b)
    src.feature[(src.layer == 0) & (np.abs(mid[:, 1] - 10.0) < 6.5)] = int(Feature.GAP_FILL)
    src.layer[(src.layer == 0) & (np.abs(mid[:, 1] - 10.0) < 6.5)] = 2   # (not below any more)
    assert not _bridges_nothing(bridge, src, 1, 0.45, 2.0, section)
    # a skin over a ledge held on one side only (a torus' first layers): solid infill
    src, bridge = _two_layer_source(below_sparse=True)
    src.layer[(src.layer == 0) & (mid[:, 1] > 12.0)] = 2
    assert _bridges_nothing(bridge, src, 1, 0.45, 2.0, section)

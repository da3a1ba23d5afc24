"""make_regions: perimeter loops, fill areas, solid/top/sparse, skirt."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from mnslice.config import PrintConfig
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer.model import Layer
from mnslice.slicer.regions import make_regions, perimeter_loops

CFG = PrintConfig()  # w = 0.45, 2 perimeters, 3 top / 3 bottom
W = CFG.line_width


def _regions(models_dir, name, cfg=CFG):
    return make_regions(slice_part(load_part(models_dir / f"{name}.stl"), cfg), cfg)


def _ring(loop):
    return shapely.LinearRing(loop.points)


def test_cube_loops_exact(models_dir):
    regs = _regions(models_dir, "cube_10")
    assert len(regs) == 50
    r = regs[20]
    assert [(lp.depth, lp.is_hole, lp.island) for lp in r.loops] == [(0, False, 0), (1, False, 0)]
    for lp in r.loops:
        half = 5.0 - (lp.depth + 0.5) * W
        assert lp.points.shape == (4, 2)
        assert np.abs(lp.points).max(axis=0) == pytest.approx([half, half], abs=1e-9)
        assert np.abs(lp.points) == pytest.approx(np.full((4, 2), half), abs=1e-9)
        assert _ring(lp).is_ccw
    side = 10.0 - 2 * CFG.perimeters * W
    fill = shapely.union(r.solid, r.sparse)
    assert fill.area == pytest.approx(side * side, rel=1e-9)


@pytest.mark.parametrize("name", ["star", "spear", "ring"])
def test_loop_offsets_hausdorff(models_dir, name):
    regs = _regions(models_dir, name)
    region = regs[5].layer.region
    poly = region.geoms[0]
    boundary = shapely.boundary(poly)
    # each loop polygon is the last one inset and opened by w / 2 (tips narrower than a bead
    # are left to thin walls / gap fill), mitred as the slicer (limit 3)
    refs, prev = [], poly
    for d in range(CFG.perimeters):
        prev = prev.buffer(-(W if d else W / 2) - W / 2, join_style="mitre", mitre_limit=3.0) \
            .buffer(W / 2, join_style="mitre", mitre_limit=3.0)
        refs.append(prev)
    for lp in regs[5].loops:
        ring = _ring(lp)
        ref = refs[lp.depth]
        rings = [ref.exterior] + list(ref.interiors)
        target = rings[1] if lp.is_hole else rings[0]
        assert shapely.hausdorff_distance(ring, target) < W / 20   # the contract's track tolerance
        # every loop vertex lies (d + 1/2) w from the boundary (mitre corners: at least that)
        dist = shapely.distance(shapely.points(lp.points), boundary)
        assert dist.min() == pytest.approx((lp.depth + 0.5) * W, abs=1e-3)
        assert ring.is_ccw != lp.is_hole
    if name == "ring":
        assert [(lp.depth, lp.is_hole) for lp in regs[5].loops] == [
            (0, False), (0, True), (1, False), (1, True)]


def test_vanishing_and_splitting_loops():
    # a dumbbell: two 6 mm squares joined by a 1.2 mm neck; with w = 0.45 the depth-1 loop
    # (0.675 mm inside) splits into two, and a 0.5 mm wide strip gets no loop at all (its
    # depth-0 loop would be 0.05 mm wide: beads laid twice) but one 0.5 mm thin wall
    a = shapely.box(0, 0, 6, 6)
    b = shapely.box(10, 0, 16, 6)
    neck = shapely.box(6, 2.4, 10, 3.6)
    strip = shapely.box(0, 10, 20, 10.5)
    region = shapely.MultiPolygon([shapely.union_all([a, b, neck]), strip])
    loops = perimeter_loops(region, CFG)
    by = [(lp.island, lp.depth) for lp in loops]
    assert by == [(0, 0), (0, 1), (0, 1)]
    regions = make_regions([Layer(index=0, z=0.2, height=0.2, region=region)], CFG)
    thin = [t for t in regions[0].thin_walls if t.points[:, 1].min() > 9.0]
    assert len(thin) == 1 and thin[0].widths == pytest.approx(0.5, abs=0.01)
    assert thin[0].points[:, 0].min() == pytest.approx(0.0, abs=0.02)
    assert thin[0].points[:, 0].max() == pytest.approx(20.0, abs=0.02)
    assert thin[0].points[:, 1] == pytest.approx(10.25, abs=0.01)
    d1 = [lp for lp in loops if lp.island == 0 and lp.depth == 1]
    xs = sorted(lp.points[:, 0].mean() for lp in d1)
    assert xs == pytest.approx([3.0, 13.0], abs=0.01)


def test_cube_solid_layers(models_dir):
    regs = _regions(models_dir, "cube_10")
    for r in regs:
        fill = shapely.union(r.solid, r.sparse)
        assert shapely.intersection(r.solid, r.sparse).area < 1e-9
        if r.layer.index < 3 or r.layer.index >= 47:
            assert r.solid.area == pytest.approx(fill.area, rel=1e-9) and r.sparse.is_empty
            assert r.top.area == pytest.approx(r.solid.area if r.layer.index >= 47 else 0.0)
        else:
            assert r.solid.is_empty and r.top.is_empty
            assert r.sparse.area == pytest.approx((10 - 4 * W) ** 2, rel=1e-9)


def test_overhang_step_top_on_open_half(models_dir):
    regs = _regions(models_dir, "overhang_step")
    inner = 30 - 4 * W
    for r in regs[22:25]:  # the last three base layers: top skin where nothing is above (y < 0)
        assert r.top.area == pytest.approx(inner * (15 - 2 * W), rel=1e-6)
        assert r.top.bounds[3] == pytest.approx(0.0, abs=1e-6)  # only the open half
        assert r.solid.area == pytest.approx(r.top.area)
        assert r.sparse.area == pytest.approx(inner * inner - r.top.area, rel=1e-6)
    assert regs[21].solid.is_empty
    # the first three layers of the upper block are bottom skin only where they overhang:
    # nothing, since the base is underneath -> sparse
    assert regs[25].solid.is_empty
    assert regs[-1].top.area == pytest.approx(inner * (15 - 4 * W), rel=1e-6)


def test_density_one_and_zero_perimeters(models_dir):
    cfg = PrintConfig(infill_density=1.0, perimeters=0)
    regs = _regions(models_dir, "cube_10", cfg)
    assert all(r.sparse.is_empty and r.solid.area == pytest.approx(100.0) for r in regs)
    assert all(not r.loops for r in regs)
    assert regs[20].top.is_empty and regs[-1].top.area == pytest.approx(100.0)


def test_skirt(models_dir):
    cfg = PrintConfig(skirt_loops=2, skirt_distance=3.0)
    regs = _regions(models_dir, "two_islands", cfg)
    assert len(regs[0].skirt) == 2 and all(not r.skirt for r in regs[1:])
    hull = shapely.convex_hull(regs[0].layer.region)
    for j, pts in enumerate(regs[0].skirt):
        ring = shapely.LinearRing(pts)
        assert ring.is_ccw
        d = shapely.distance(shapely.points(pts), hull)
        assert d == pytest.approx(np.full(len(pts), 3.0 + W / 2 + j * W), abs=0.01)


def test_empty_middle_layer_and_determinism(models_dir):
    layers = slice_part(load_part(models_dir / "star.stl"), CFG)
    empty = Layer(index=5, z=layers[5].z, height=0.2, region=shapely.MultiPolygon())
    layers = layers[:5] + [empty] + layers[6:]
    regs = make_regions(layers, CFG)
    assert regs[5].loops == () and regs[5].solid.is_empty and regs[5].sparse.is_empty
    # layers next to a gap get skin: 2..4 top, 6..8 bottom
    for i in (2, 3, 4, 6, 7, 8):
        assert regs[i].sparse.is_empty and not regs[i].solid.is_empty
    assert regs[4].top.area > 0 and regs[6].top.is_empty
    again = make_regions(layers, CFG)
    for a, b in zip(regs, again):
        assert len(a.loops) == len(b.loops)
        for la, lb in zip(a.loops, b.loops):
            assert np.array_equal(la.points, lb.points)


@pytest.mark.parametrize("name", ["20mm-xyz-cube.stl", "bolt_25x8_socket.stl"])
def test_real_meshes_invariants(shared_models, name):
    regs = make_regions(slice_part(load_part(shared_models / name), CFG), CFG)
    for r in regs:
        region = r.layer.region
        fill_max = region.buffer(-CFG.perimeters * W + 0.01, join_style="mitre")
        assert shapely.intersection(r.solid, r.sparse).area < 1e-6
        assert shapely.difference(shapely.union(r.solid, r.sparse), fill_max).area < 1e-4
        assert shapely.difference(r.top, r.solid).area < 1e-6
        for lp in r.loops:
            assert shapely.LinearRing(lp.points).is_ccw != lp.is_hole
            d = shapely.distance(shapely.points(lp.points), region.boundary)
            assert d.min() > (lp.depth + 0.5) * W - 0.01
            assert 0 <= lp.island < len(region.geoms)
    if name == "20mm-xyz-cube.stl":
        # the engraved letter on top: the layer under it gets top skin exactly there
        assert [len(g.interiors) for g in regs[-1].layer.region.geoms] == [1]
        assert regs[-4].top.area == pytest.approx(22.0, abs=1.0)
        assert regs[-3].top.area == pytest.approx(regs[-3].solid.area)
        assert all(r.sparse.is_empty for r in regs[:3] + regs[-3:])

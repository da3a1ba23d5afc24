"""slice_part / section_polygons: layer heights, section areas, hole nesting."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import trimesh

from mnslice.config import PrintConfig
from mnslice.slicer import layers as layers_mod
from mnslice.slicer.layers import layer_heights, rings_to_multipolygon, section_polygons, slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer.model import Part

CFG = PrintConfig()


def _part(mesh: trimesh.Trimesh) -> Part:
    lo, hi = mesh.bounds
    mesh = mesh.copy()
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return Part.from_trimesh(mesh, np.hstack([np.eye(3), np.zeros((3, 1))]), "test")


def test_cube_layers(models_dir):
    part = load_part(models_dir / "cube_10.stl")
    layers = slice_part(part, CFG)
    assert len(layers) == 50
    assert [la.index for la in layers] == list(range(50))
    assert np.array([la.z for la in layers]) == pytest.approx(0.2 * np.arange(1, 51), abs=1e-9)
    assert all(la.height == pytest.approx(0.2) for la in layers)
    for la in layers:
        assert isinstance(la.region, shapely.MultiPolygon)
        assert la.region.area == pytest.approx(100.0, rel=0.005)
        assert la.region.geoms[0].exterior.is_ccw


def test_first_layer_height():
    cfg = PrintConfig(first_layer_height=0.3, layer_height=0.2)
    z, h = layer_heights(10.0, cfg)
    assert z[:3] == pytest.approx([0.3, 0.5, 0.7])
    assert h[:2] == pytest.approx([0.3, 0.2])
    # a layer exists while its mid-plane is below the top: 10.1 would be sectioned at 10.0
    assert z[-1] == pytest.approx(9.9)
    assert len(z) == 49
    part = _part(trimesh.creation.box((10, 10, 10)))
    layers = slice_part(part, cfg)
    assert len(layers) == len(z)
    assert layers[0].z == pytest.approx(0.3) and layers[0].height == pytest.approx(0.3)


def test_ring_has_one_hole(models_dir):
    layers = slice_part(load_part(models_dir / "ring.stl"), CFG)
    assert len(layers) == 25
    analytic = math.pi * (20.0**2 - 10.0**2)
    for la in layers:
        assert len(la.region.geoms) == 1
        poly = la.region.geoms[0]
        assert len(poly.interiors) == 1
        assert poly.exterior.is_ccw and not poly.interiors[0].is_ccw
        assert la.region.area == pytest.approx(analytic, rel=0.005)
        assert shapely.Polygon(poly.interiors[0]).area == pytest.approx(math.pi * 100, rel=0.005)


def test_sphere_sections():
    r = 10.0
    fine = _part(trimesh.creation.icosphere(subdivisions=6, radius=r))
    layers = slice_part(fine, CFG)
    assert len(layers) == 100
    for la in layers:
        zs = la.z - la.height / 2
        # analytic section of the ideal sphere (part frame: centre at z = r' = height / 2)
        rc = fine.mesh.bounds[1, 2] / 2
        analytic = math.pi * (r**2 - (zs - rc) ** 2)
        if r**2 - (zs - rc) ** 2 > 4.0:  # away from the poles (section radius > 2 mm)
            assert la.region.area == pytest.approx(analytic, rel=0.005), la.index
    # the coarse sample model against the polygonal mesh's exact section (trimesh's slow path)
    coarse = _part(trimesh.creation.icosphere(subdivisions=4, radius=r))
    layers = slice_part(coarse, CFG)
    for la in layers[::9]:
        zs = la.z - la.height / 2
        exact = coarse.mesh.section(plane_origin=[0, 0, zs], plane_normal=[0, 0, 1])
        area = exact.to_2D()[0].area
        assert la.region.area == pytest.approx(area, rel=1e-6)


def test_star_and_spear_areas(models_dir):
    star = slice_part(load_part(models_dir / "star.stl"), CFG)
    # 5-point star, R = 25, r = 10: area = 5 R r sin(36 deg)
    assert star[10].region.area == pytest.approx(5 * 25 * 10 * math.sin(math.radians(36)), rel=1e-6)
    spear = slice_part(load_part(models_dir / "spear.stl"), CFG)
    assert spear[10].region.area == pytest.approx(2380.0 / 5.0, rel=1e-6)


def test_two_islands_and_step(models_dir):
    layers = slice_part(load_part(models_dir / "two_islands.stl"), CFG)
    for la in layers:
        assert len(la.region.geoms) == 2
        assert [g.area for g in la.region.geoms] == pytest.approx([400.0, 400.0])
        assert la.region.geoms[0].centroid.x == pytest.approx(-15.0)  # deterministic order
    step = slice_part(load_part(models_dir / "overhang_step.stl"), CFG)
    assert len(step) == 50
    assert [la.region.area for la in step] == pytest.approx([900.0] * 25 + [450.0] * 25)


def test_section_polygons_nesting():
    # box with a through-hole containing an island: outer, hole, island-in-hole
    outer = trimesh.creation.box((40, 40, 5))
    hole = trimesh.creation.box((20, 20, 7))
    core = trimesh.creation.box((6, 6, 5))
    mesh = outer.difference(hole, engine="manifold").union(core, engine="manifold")
    mesh.apply_translation([0, 0, 2.5])
    (mp,) = section_polygons(mesh, np.array([1.0]))
    assert len(mp.geoms) == 2
    areas = sorted(g.area for g in mp.geoms)
    assert areas == pytest.approx([36.0, 1600.0 - 400.0])
    assert sorted(len(g.interiors) for g in mp.geoms) == [0, 1]
    empty = section_polygons(mesh, np.array([-1.0, 6.0]))
    assert all(e.is_empty for e in empty)


def test_rings_even_odd():
    sq = lambda s: np.array([[-s, -s], [s, -s], [s, s], [-s, s]], float)  # noqa: E731
    mp = rings_to_multipolygon([sq(10), sq(8)[::-1], sq(5), sq(3)])
    assert mp.area == pytest.approx(400 - 256 + 100 - 36)
    assert len(mp.geoms) == 2


def test_trimesh_fallback_matches_manifold(models_dir, monkeypatch):
    mesh = load_part(models_dir / "ring.stl").mesh
    heights = np.array([0.1, 2.5, 4.9])
    fast = section_polygons(mesh, heights)
    monkeypatch.setattr(layers_mod, "closed_manifold", lambda v, f: None)
    slow = section_polygons(mesh, heights)
    for a, b in zip(fast, slow):
        assert b.area == pytest.approx(a.area, rel=1e-6)
        assert shapely.symmetric_difference(a, b).area < 1e-4
        assert len(b.geoms[0].interiors) == 1

"""Layers that repeat are planned once (planner.layercache), and areas that repeat
(plan._fill_area_passes): the program is byte-identical to one planned layer by layer and area
by area, each layer keeps its own index and Z, and a prism's layers hit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import shapely
import trimesh

from mnslice.analysis.check import deposition_check
from mnslice.analysis.simulate import simulate
from mnslice.config import load_config
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text
from mnslice.planner import choose, layercache, plan
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer.regions import make_regions

from _paths import CONFIGS

FAST = {"print": {"layer_height": 0.3, "first_layer_height": 0.3}}


def _frame_stl(tmp_path):
    """A 30 x 24 x 6 mm frame (a box with a 10 x 6 mm window): its walls' triangles cross
    every layer at other points along the walls."""
    outer = trimesh.creation.box((30.0, 24.0, 6.0))
    window = trimesh.creation.box((10.0, 6.0, 12.0))
    mesh = outer.difference(window)
    path = tmp_path / "frame.stl"
    mesh.export(path)
    return path


def _counting(monkeypatch) -> tuple[list[int], list[int]]:
    """The layers planned (not taken from the layer cache), and a count of the area plans made
    (not taken from :data:`plan._FILL_CACHE`)."""
    planned: list[int] = []
    areas: list[int] = []
    real, real_area = choose.LayerChooser._choose, plan._fill_area_plan

    def spy(self, reg):
        planned.append(reg.layer.index)
        return real(self, reg)

    def area_spy(*args, **kw):
        areas.append(1)
        return real_area(*args, **kw)

    monkeypatch.setattr(choose.LayerChooser, "_choose", spy)
    monkeypatch.setattr(plan, "_fill_area_plan", area_spy)
    monkeypatch.setattr(plan, "_FILL_CACHE", layercache.RecentCache())
    return planned, areas


def test_a_prisms_layers_are_planned_once_and_written_as_planned_one_by_one(tmp_path, monkeypatch):
    path = _frame_stl(tmp_path)
    cfg = load_config(CONFIGS / "square4.toml", FAST)
    planned, areas = _counting(monkeypatch)
    cached = slice_to_text(path, cfg, jobs=1)[0]
    with_cache, areas_cached = list(planned), len(areas)
    planned.clear()
    areas.clear()
    monkeypatch.setattr(layercache, "CACHE_SIZE", 0)
    monkeypatch.setattr(plan, "FILL_CACHE_SIZE", 0)
    monkeypatch.setattr(plan, "_FILL_CACHE", layercache.RecentCache())
    one_by_one = slice_to_text(path, cfg, jobs=1)[0]
    assert areas_cached < len(areas)                          # area plans remembered too
    layers = one_by_one.count(";LAYER_CHANGE")
    assert layers == 20 and len(planned) >= layers          # every layer planned (and timed)
    # layer 0 (first-layer speeds), the bottom and top skins and each parity of the sparse
    # layers between them: far fewer than every layer
    assert len(set(with_cache)) < layers // 2 + 2, with_cache
    assert cached == one_by_one
    prog = read_program(tmp_path / "frame.gcode", text=cached)
    index = [int(ln[7:]) for ln in cached.splitlines() if ln.startswith(";LAYER:")]
    z = [float(ln[3:]) for ln in cached.splitlines() if ln.startswith(";Z:")]
    assert index == list(range(layers))                     # each layer its own index and Z
    assert np.allclose(np.diff(z), 0.3) and abs(z[0] - 0.3) < 1e-9
    mv = prog.moves
    laid = mv.e.sum(axis=1) > 0
    for k in range(layers):                                  # its beads at its own height
        assert np.allclose(mv.end[laid & (mv.layer == k), 2], z[k])
    # the restamped layers deposit inside the part, fill its solid layers, at the right flow
    dep = deposition_check(simulate(prog), path)
    assert dep["outside_share"] <= 0.001
    assert dep["coverage_min"] >= 0.97 and dep["overlap_max"] <= 0.03
    assert dep["flow_error_max"] <= 0.01

def test_the_key_sees_a_changed_section_and_ignores_vertices_along_a_wall(tmp_path):
    cfg = load_config(CONFIGS / "square4.toml", FAST)
    layers = slice_part(load_part(_frame_stl(tmp_path)), cfg.print)
    regs = make_regions(layers, cfg.print)
    keys = [layercache.layer_key(r, "rectilinear") for r in regs]
    # two sparse layers of one parity: the mesh's sections put other vertices along the walls
    # (one region as a point set), the keys are equal
    a, b = (shapely.get_coordinates(layers[k].region) for k in (8, 10))
    assert a.shape != b.shape or not np.array_equal(a, b)
    assert shapely.equals(layers[8].region, layers[10].region)
    assert keys[8] == keys[10] == keys[12]
    assert keys[8] != keys[9]                        # the infill turns every other layer
    honeycomb = {k: layercache.layer_key(regs[k], "honeycomb") for k in (8, 12, 14)}
    assert honeycomb[8] != honeycomb[12] and honeycomb[8] == honeycomb[14]   # every third too
    assert layercache.layer_key(regs[8], "gyroid") != layercache.layer_key(regs[10], "gyroid")
    assert keys[0] != keys[2]                        # first-layer speeds
    changed = replace(regs[8], sparse=shapely.MultiPolygon())
    assert layercache.layer_key(changed, "rectilinear") != keys[8]

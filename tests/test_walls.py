"""Issue 14: thin walls, gap fill, walls of varying thickness and the brim, read back from the
written programs of shapes made here with manifold3d (``benchmarks/bench_walls.py`` measures
the same shapes 2 mm high).

- a 1.2 mm strip (two external beads and a 0.3 mm gap fill between them) and a 0.7 mm strip
  (no loop fits: one 0.7 mm thin wall): coverage >= 97 %;
- tubes with off-centre holes (6 mm with a 3.2 mm hole 0.8 mm off, 24 mm with a 20 mm hole 1.2 mm
  off): loops end where they do not fit, so overlap <= 3 % and coverage >= 95 % on every solid
  layer (every layer of the 6 mm tube);
- for ``single`` and ``square4``; the brim lies around the first layer's outline, outside the part.
"""

from __future__ import annotations

import math

import manifold3d as m3d
import numpy as np
import pytest
import shapely
import trimesh

from mnslice.analysis.check import deposition_check
from mnslice.analysis.simulate import bead_widths, simulate
from mnslice.config import load_config
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text
from mnslice.slicer.medial import thick_lines

from _paths import CONFIGS

W = 0.45
HEIGHT = 1.2   # six layers: all solid (3 bottom, 3 top)


def _strip(width: float) -> m3d.Manifold:
    return m3d.Manifold.cube([20.0, width, HEIGHT])


def _tube(outer: float, hole: float, off: float) -> m3d.Manifold:
    body = m3d.Manifold.cylinder(HEIGHT, outer / 2.0, outer / 2.0, 128)
    cut = m3d.Manifold.cylinder(HEIGHT + 2.0, hole / 2.0, hole / 2.0, 128).translate([off, 0.0, -1.0])
    return body - cut


SHAPES = {"strip_1.2": lambda: _strip(1.2), "strip_0.7": lambda: _strip(0.7),
          "tube_6": lambda: _tube(6.0, 3.2, 0.8), "tube_24": lambda: _tube(24.0, 20.0, 1.2)}


def _stl(tmp_path_factory, name: str):
    path = tmp_path_factory.mktemp("walls") / f"{name}.stl"
    mesh = SHAPES[name]().to_mesh()
    trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)).export(path)
    return path


def _read_back(stl, preset: str, overrides: dict | None = None):
    cfg = load_config(CONFIGS / f"{preset}.toml", overrides or {})
    text, _, _ = slice_to_text(stl, cfg)
    program = read_program(stl.name + ".gcode", text=text)
    sim = simulate(program)
    return program, sim, deposition_check(sim, stl)


@pytest.fixture(scope="module", params=["single", "square4"])
def programs(request, tmp_path_factory):
    return {name: _read_back(_stl(tmp_path_factory, name), request.param) for name in SHAPES}


def _feature_widths(program, sim, name: str) -> np.ndarray:
    names = list(program.feature_names)
    if name not in names:
        return np.zeros(0)
    sel = sim.deposits.feature == names.index(name)
    return bead_widths(program, sim.deposits)[sel & (sim.deposits.length > 0.05)]


@pytest.mark.parametrize("name", ["strip_1.2", "strip_0.7"])
def test_thin_strips_are_covered(programs, name):
    program, sim, chk = programs[name]
    assert chk["solid_layers"] == len(program.layers)
    assert chk["coverage_min"] >= 0.97, chk["coverage_min"]
    assert chk["overlap_max"] <= 0.03, chk["overlap_max"]
    assert chk["outside_share"] <= 0.001
    assert chk["flow_error_max"] <= 0.01


def test_the_strips_get_their_gap_widths(programs):
    program, sim, _ = programs["strip_1.2"]
    gap = _feature_widths(program, sim, "Gap fill")      # 1.2 - 4 * w / 2 between the two beads
    assert len(gap) and np.median(gap) == pytest.approx(0.3, abs=0.01)
    program, sim, _ = programs["strip_0.7"]
    thin = _feature_widths(program, sim, "Thin wall")    # no loop fits: one bead the strip's width
    assert len(thin) and np.median(thin) == pytest.approx(0.7, abs=0.01)
    assert thin.min() >= W / 4 - 1e-3 and thin.max() <= 2 * W + 1e-3
    assert "External perimeter" not in program.feature_names or not np.any(
        sim.deposits.feature == list(program.feature_names).index("External perimeter"))


@pytest.mark.parametrize("name", ["tube_6", "tube_24"])
def test_tubes_with_off_centre_holes_lay_nothing_twice(programs, name):
    program, sim, chk = programs[name]
    solid = [r for r in chk["per_layer"] if r["solid"]]
    if name == "tube_6":
        assert len(solid) == len(program.layers)
    assert solid
    for r in solid:
        assert r["overlap"] <= 0.03, (r["layer"], r["overlap"])
        assert r["coverage"] >= 0.95, (r["layer"], r["coverage"])
    assert chk["outside_share"] <= 0.001
    assert chk["flow_error_max"] <= 0.01


def test_medial_axis_of_a_wedge_gives_the_local_width():
    # a wedge 0.2 mm wide at x = 0, 0.8 mm at x = 10: one line along y = 0, widths growing
    wedge = shapely.Polygon([(0, -0.1), (10, -0.4), (10, 0.4), (0, 0.1)])
    lines = thick_lines(wedge, W / 4, 2 * W)
    assert len(lines) == 1
    pts, widths = lines[0].points, lines[0].widths
    assert np.abs(pts[:, 1]).max() < 0.01
    mid = 0.5 * (pts[:-1, 0] + pts[1:, 0])
    expect = (0.2 + 0.06 * mid) * math.cos(math.atan(0.03))
    inner = (mid > 1.0) & (mid < 9.0)
    assert np.abs(widths[inner] - expect[inner]).max() < 0.02


def test_brim_surrounds_the_first_layer_outside_the_part(tmp_path_factory):
    stl = _stl(tmp_path_factory, "tube_6")
    program, sim, chk = _read_back(stl, "single", {"print": {"brim_width": 2.0}})
    names = list(program.feature_names)
    dep = sim.deposits
    brim = (dep.feature == names.index("Skirt/Brim")) & (dep.layer == 0)
    a = dep.a[brim]
    r = np.hypot(a[:, 0], a[:, 1])
    # ceil(2 / 0.45) = 5 loops from w/2 to 4.5 w outside the 3 mm outline, and the skirt 3 mm
    # beyond the brim
    near = r[r < 3.0 + 2.0 + 1.0]
    assert near.min() == pytest.approx(3.0 + W / 2, abs=0.02)
    assert near.max() == pytest.approx(3.0 + 4.5 * W, abs=0.02)
    assert r.max() == pytest.approx(3.0 + 2.0 + 3.0 + W / 2, abs=0.05)
    assert chk["outside_share"] <= 0.001
    assert not np.any((dep.feature == names.index("Skirt/Brim")) & (dep.layer > 0))


@pytest.mark.parametrize("preset", ["single", "square4"])
def test_sparse_lines_do_not_lie_on_the_inner_perimeter(tmp_path, preset):
    # a 6.3 x 9.5 mm island, centred: the sparse grid's lines at x = +-2.25 lie on the inner
    # edge of the inner perimeter's bead (3.15 - 0.9); laid, they put 5.8 % of the layer twice
    mesh = m3d.Manifold.cube([6.3, 9.5, 3.0]).translate([-3.15, -4.75, 0.0]).to_mesh()
    path = tmp_path / "island.stl"
    trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts)).export(path)
    program, sim, chk = _read_back(path, preset)
    sparse = [r for r in chk["per_layer"] if not r["solid"]]
    assert len(sparse) >= 5
    assert max(r["overlap"] for r in sparse) <= 0.01
    names = program.feature_names
    infill = sim.deposits.feature == names.index("Internal infill")
    assert infill.any()                        # the grid's middle line is still laid
    assert chk["outside_share"] <= 0.001 and chk["flow_error_max"] <= 0.01


def test_a_round_gap_gets_a_bead_that_stays_inside_it():
    # the round gap 0.94 mm across inside the sphere's last loop at its pole (the loop's points
    # as written): the medial axis runs out to the rim; a full-width flat cap there stuck out of
    # the gap into the loop's bead (28 % of the gap's area, 3.2 % of the layer laid twice)
    q = [(0.0, 0.707), (-0.354, 0.604), (-0.457, 0.515), (-0.57, 0.379), (-0.709, 0.0)]
    q = q + [(x, -y) for x, y in q[-2::-1]]
    q = q + [(-x, y) for x, y in q[-2:0:-1]]
    gap = shapely.Polygon(q).buffer(-W / 2.0, join_style="mitre")
    lines = thick_lines(gap, W / 4, 2 * W)
    assert lines
    beads = shapely.union_all([shapely.buffer(shapely.LineString(ln.points[i:i + 2]), w / 2.0,
                                              cap_style="flat")
                               for ln in lines for i, w in enumerate(ln.widths)])
    assert beads.difference(gap).area <= 0.05 * gap.area
    assert beads.intersection(gap).area >= 0.7 * gap.area


def test_a_strip_square_at_its_ends_is_filled_to_its_ends():
    # a 20 x 0.3 mm strip: the bead keeps its width up to the end walls (the cap fits there)
    strip = shapely.box(0.0, 0.0, 20.0, 0.3)
    lines = thick_lines(strip, W / 4, 2 * W)
    assert len(lines) == 1
    xs = lines[0].points[:, 0]
    assert xs.min() <= 0.02 and xs.max() >= 19.98
    assert np.abs(lines[0].widths - 0.3).max() <= 0.02

"""Overhangs (issue 14): air, bridges, overhang perimeters, supports, the air share figure.

Shapes are built with manifold3d (``_overhang_shapes``), sliced, written, read back and
judged from the program: air share, outside share, where the support beads lie against
the part's sections, bridge directions and feeds.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from _overhang_shapes import SHAPES, write_stl
from mnslice.analysis.air import air_share
from mnslice.analysis.check import deposition_check, layer_regions
from mnslice.analysis.simulate import simulate
from mnslice.cli import main
from mnslice.config import load_config
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_file
from mnslice.slicer.model import Layer
from mnslice.slicer.overhang import bridges, unheld
from mnslice.slicer.support import support_areas

W = 0.45
SUPPORT = ("Support material", "Support material interface")
_cache: dict = {}


def sliced(tmp_path_factory, shape: str, preset: str = "single", support: str = "none"):
    """``(stl, result, program, sim, check)`` of one shape, sliced once per session."""
    key = (shape, preset, support)
    if key not in _cache:
        d = tmp_path_factory.mktemp(f"{shape}-{preset}-{support}")
        stl = write_stl(SHAPES[shape](), d / f"{shape}.stl")
        cfg = load_config(preset, {"print": {"support": support}})
        res = slice_file(stl, cfg, d / "out.gcode", with_stats=False, jobs=2)
        prog = read_program(res.output)
        sim = simulate(prog)
        _cache[key] = (stl, res, prog, sim, deposition_check(sim, stl))
    return _cache[key]


def _ids(prog, names) -> list[int]:
    return [prog.feature_names.index(n) for n in names]


def _square(x0, y0, x1, y1):
    return shapely.MultiPolygon([shapely.box(x0, y0, x1, y1)])


# ------------------------------------------------------------------ geometry units
def test_unheld_is_what_reaches_beyond_half_a_bead():
    below = _square(0, 0, 10, 10)
    assert unheld(_square(0, 0, 10.2, 10), below, W / 2).is_empty          # 0.2 mm step: held
    out = unheld(_square(0, 0, 12, 10), below, W / 2)
    assert out.area == pytest.approx((12 - 10 - W / 2) * 10, rel=1e-6)


def test_a_deck_between_pillars_bridges_across_and_a_cap_does_not():
    pillars = shapely.MultiPolygon([shapely.box(-15, 0, -10, 10), shapely.box(10, 0, 15, 10)])
    deck = _square(-15, 0, 15, 10)
    air = unheld(deck, pillars, W / 2)
    found = bridges(air, deck, pillars, W)
    assert len(found) == 1 and found[0][1] == 0.0                          # lines along X
    assert found[0][0].bounds[0] < -10 - W and found[0][0].bounds[2] > 10 + W  # into both anchors
    post = _square(-3, -3, 3, 3)
    cap = _square(-10, -10, 10, 10)
    assert bridges(unheld(cap, post, W / 2), cap, post, W) == []           # held on one side only


def test_support_areas_stand_clear_of_the_part_and_reach_the_platform():
    cfg = load_config("single", {"print": {"support": "buildplate"}}).print
    post, cap = _square(-3, -3, 3, 3), _square(-10, -10, 10, 10)
    layers = [Layer(i, 0.2 * (i + 1), 0.2, post if i < 10 else cap) for i in range(12)]
    areas = support_areas(layers, cfg)
    base0, top0 = areas[0]
    assert not base0.is_empty
    assert areas[9] == areas[10] == areas[11] == (areas[9][0], areas[9][1])
    assert areas[9][0].is_empty and areas[9][1].is_empty                   # the z gap, under the cap
    assert not areas[8][1].is_empty                                        # the interface under it
    gap = shapely.distance(shapely.union(base0, top0), post)
    assert gap >= cfg.support_xy_gap + W / 2 - 1e-6
    assert shapely.union(base0, top0).area > 0.9 * (20 * 20 - (6 + 2 * (0.6 + W / 2)) ** 2)


def test_everywhere_stands_on_the_part_and_buildplate_does_not():
    """A C lying open to the side: the upper arm over the lower one."""
    slab, wall = _square(0, 0, 10, 10), _square(0, 0, 2, 10)
    layers = [Layer(i, 0.2 * (i + 1), 0.2, slab if i < 5 or i >= 10 else wall) for i in range(12)]
    areas = {mode: support_areas(layers, load_config("single", {"print": {"support": mode}}).print)
             for mode in ("buildplate", "everywhere")}
    assert all(a.is_empty and b.is_empty for a, b in areas["buildplate"])
    every = areas["everywhere"]
    assert all(every[k][0].is_empty and every[k][1].is_empty for k in (*range(5), 9, 10, 11))
    for k in (5, 6, 7, 8):                                   # on the lower arm, under the upper
        area = shapely.union(*every[k])
        assert area.area > 0.8 * (10 - 2 - 0.6 - W / 2) * 10 - 1e-6
        assert shapely.distance(area, wall) >= 0.6 + W / 2 - 1e-6
    assert not every[8][1].is_empty and every[6][1].is_empty     # the interface on top


def test_supports_do_not_depend_on_jobs(tmp_path):
    stl = write_stl(SHAPES["t"](), tmp_path / "t.stl")
    cfg = load_config("single", {"print": {"support": "buildplate"}})
    texts = [slice_file(stl, cfg, tmp_path / f"t{j}.gcode", with_stats=False, jobs=j).output.read_bytes()
             for j in (1, 2)]
    assert texts[0] == texts[1]


# ------------------------------------------------------------------ programs
def _support_checks(prog, sim, stl):
    """Support beads: none inside the part, none within support_xy_gap - 0.1 of its outline,
    and all standing on the platform's support (layer 0)."""
    dep = sim.deposits
    sup = np.isin(dep.feature, _ids(prog, SUPPORT))
    assert sup.any()
    regions = layer_regions(prog, stl)
    for li in np.unique(dep.layer[sup]).tolist():
        sel = sup & (dep.layer == li)
        beads = shapely.buffer(shapely.linestrings(np.stack([dep.a[sel], dep.b[sel]], axis=1)),
                               W / 2, cap_style="flat")
        region = regions[li]
        if region.is_empty:
            continue
        d = shapely.distance(beads, region).min()
        assert d >= 0.6 - 0.1, (li, d)
    base = sup & (dep.layer == 0)
    assert base.any(), "no support on the first layer"
    ground = shapely.buffer(shapely.union_all(shapely.buffer(shapely.linestrings(
        np.stack([dep.a[base], dep.b[base]], axis=1)), 1.5)), -1.5 + W)
    above = sup & (dep.layer > 0)
    mid = (dep.a[above] + dep.b[above]) / 2
    assert shapely.contains_xy(ground, mid[:, 0], mid[:, 1]).mean() > 0.99


@pytest.mark.parametrize("shape", ["t", "shelf", "bridge"])
def test_with_buildplate_supports_nothing_is_laid_on_air(tmp_path_factory, shape):
    stl, res, prog, sim, chk = sliced(tmp_path_factory, shape, support="buildplate")
    assert chk["air_share"] <= 0.005, chk["air_share"]
    assert chk["outside_share"] == 0.0
    assert not res.warnings
    if shape != "bridge":          # the bridge needs no support at all
        _support_checks(prog, sim, stl)
    else:
        assert not np.isin(sim.deposits.feature, _ids(prog, SUPPORT)).any()


def test_a_rings_support_keeps_its_edge_lines_and_stands_on_its_base(tmp_path_factory):
    """The ring on its side (single, build-plate support): the support's lines along its edges
    are laid (a sparse support area has no perimeter bead to leave them to), so what stands on
    layer 0 is support; with them dropped, half of the support above read as standing on air."""
    stl, res, prog, sim, chk = sliced(tmp_path_factory, "ring", "single", "buildplate")
    assert chk["outside_share"] == 0.0
    _support_checks(prog, sim, stl)


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["single", "square4"])
@pytest.mark.parametrize("shape", ["t", "shelf", "ramp30", "ramp60", "bridge", "ring", "mushroom"])
def test_every_shape_with_buildplate_supports(tmp_path_factory, shape, preset):
    stl, res, prog, sim, chk = sliced(tmp_path_factory, shape, preset, "buildplate")
    assert chk["air_share"] <= 0.005, chk["air_share"]
    assert chk["outside_share"] == 0.0
    if np.isin(sim.deposits.feature, _ids(prog, SUPPORT)).any():
        _support_checks(prog, sim, stl)


@pytest.mark.parametrize("shape", ["ramp60", "bridge"])
def test_shapes_that_need_no_support_print_without_air(tmp_path_factory, shape):
    stl, res, prog, sim, chk = sliced(tmp_path_factory, shape)
    assert chk["air_share"] <= 0.005, chk["air_share"]
    assert not res.warnings


def test_a_t_without_support_reports_its_air_and_warns_once(tmp_path_factory):
    stl, res, prog, sim, chk = sliced(tmp_path_factory, "t")
    assert chk["air_share"] > 0.02                           # the cap's first layer over air
    warned = [w for w in res.warnings if "support" in w]
    assert len(warned) == 1 and "z = 10.2 mm" in warned[0], res.warnings
    per = [r["air_mm"] for r in chk["per_layer"]]
    assert int(np.argmax(per)) == 50                         # z = 10.2: the cap's first layer


def test_the_bridge_is_laid_across_at_bridge_speed(tmp_path_factory):
    stl, res, prog, sim, chk = sliced(tmp_path_factory, "bridge")
    cfg = load_config("single")
    dep = sim.deposits
    br = dep.feature == prog.feature_names.index("Bridge infill")
    assert br.any()
    assert set(np.unique(dep.layer[br]).tolist()) == {50}    # the deck's first layer only
    d = dep.b[br] - dep.a[br]
    long = np.hypot(*d.T) > 5
    assert long.sum() >= 15 and (np.abs(d[long, 1]) < 1e-3).all()   # straight across, along X
    ends_x = np.abs(np.concatenate([dep.a[br][long, 0], dep.b[br][long, 0]]))
    assert ends_x.min() >= 10.0 + W and ends_x.max() < 15.0        # each end a bead onto a pillar
    mv = prog.moves
    feeds = mv.feed[np.unique(dep.move[br])]
    assert np.allclose(feeds, cfg.print.bridge_speed * 60.0)
    # the span of the deck's first layer is covered: bridge + perimeters fill it
    on = dep.layer == 50
    beads = shapely.union_all(shapely.buffer(shapely.linestrings(
        np.stack([dep.a[on], dep.b[on]], axis=1)), W / 2, cap_style="flat"))
    span = shapely.box(-10, -5, 10, 5)                       # the part is centred on the axis
    assert shapely.intersection(beads, span).area / span.area > 0.97


def test_perimeters_over_air_are_overhang_perimeters_at_overhang_speed(tmp_path_factory):
    stl, res, prog, sim, chk = sliced(tmp_path_factory, "t")
    cfg = load_config("single")
    dep = sim.deposits
    oh = dep.feature == prog.feature_names.index("Overhang perimeter")
    assert set(np.unique(dep.layer[oh]).tolist()) == {50}
    # they lie over the cap's rim (outside the post's outline grown by half a bead) ...
    mid = (dep.a[oh] + dep.b[oh]) / 2
    assert (np.abs(mid).max(axis=1) > 3 + W / 2).all()
    # ... and make up the cap's loops except where they cross nothing (the loops are wholly over air)
    perim = np.isin(dep.feature, _ids(prog, ("External perimeter", "Perimeter"))) & (dep.layer == 50)
    assert dep.length[oh].sum() > 10 * dep.length[perim].sum()
    assert np.allclose(prog.moves.feed[np.unique(dep.move[oh])], cfg.print.overhang_speed * 60.0)


def test_air_share_counts_the_layer_below_not_the_part(tmp_path_factory):
    """The figure is the program's: a program laid over nothing it laid below has air."""
    stl, res, prog, sim, chk = sliced(tmp_path_factory, "t", support="buildplate")
    assert air_share(sim)["air_share"] == chk["air_share"]
    stl0, res0, prog0, sim0, chk0 = sliced(tmp_path_factory, "t")
    assert chk0["air_share"] > 10 * chk["air_share"]
    a = air_share(sim0)
    assert a["air_mm"] == pytest.approx(sum(a["air_mm_per_layer"]))
    assert sum(a["air_mm_per_layer"][:50]) == 0.0              # the post is held all the way up


def test_support_in_simulate_and_the_viewer(tmp_path_factory):
    from mnslice.analysis.stats import summarize
    from mnslice.view.data import build_view_data
    from mnslice.view.html import render_html

    stl, res, prog, sim, chk = sliced(tmp_path_factory, "t", support="buildplate")
    s = summarize(res.output, mesh=stl)
    for f in ("Support material", "Support material interface", "Overhang perimeter"):
        assert s["time_by_feature_s"][f] > 0
    assert s["air_share"] == pytest.approx(chk["air_share"])
    data = build_view_data(prog.header, prog.moves, sim.deposits)
    present = {data["features"][i]: data["feature_colors"][i] for i in data["features_present"]}
    for f, colour in (("Support material", "#00c000"), ("Support material interface", "#008000"),
                      ("Overhang perimeter", "#0000ff")):
        assert present[f] == colour                          # PrusaSlicer's colours, in the legend
    assert "Support material interface" in render_html(data)


def test_cli_support_option(tmp_path, capsys):
    stl = write_stl(SHAPES["t"](), tmp_path / "t.stl")
    out = tmp_path / "t.gcode"
    assert main(["slice", str(stl), "-o", str(out), "--support", "buildplate", "-q"]) in (0, None)
    assert ";TYPE:Support material\n" in out.read_text()
    bad = tmp_path / "bad.gcode"
    assert main(["slice", str(stl), "-o", str(bad), "--support", "sometimes", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "support" in err and not bad.exists()


def test_cli_simulate_reports_air_share(tmp_path_factory, capsys):
    stl, res, prog, sim, chk = sliced(tmp_path_factory, "t")
    assert main(["simulate", str(res.output), "--mesh", str(stl)]) in (0, None)
    out = capsys.readouterr().out
    assert f"{100 * chk['air_share']:.2f} %" in out and "air share" in out


@pytest.mark.slow
def test_square4_support_layers_print_concurrently(tmp_path):
    """The 60 mm T cap's support is laid by n-nozzle bands: concurrency >= 2 on its moves."""
    from _overhang_shapes import t_shape

    from mnslice.analysis.stats import time_and_simulate

    stl = write_stl(t_shape(60.0), tmp_path / "t60.stl")
    cfg = load_config("square4", {"print": {"support": "buildplate"}})
    res = slice_file(stl, cfg, tmp_path / "t60.gcode", with_stats=False, jobs=2)
    prog = read_program(res.output)
    tm, sim = time_and_simulate(prog, cfg.machine)
    on = np.isin(prog.moves.feature, _ids(prog, SUPPORT)) & sim.depositing.any(axis=1)
    t = np.where(on, tm.time, 0.0)
    assert (t * sim.depositing.sum(axis=1)).sum() / t.sum() >= 2.0
    assert deposition_check(sim, stl)["air_share"] <= 0.005


def test_air_intervals_skip_empty_pieces(monkeypatch):
    """GEOS may return an empty LineString among a perimeter pass's pieces over the air (the
    shared box's layer 331 with square4 did: `ValueError: zero-size array` in every
    multi-nozzle program); such a piece is no interval."""
    import shapely

    from mnslice.planner import bridges

    line = shapely.LineString([(0, 0), (10, 0)])
    hit = shapely.GeometryCollection([shapely.LineString([(2, 0), (4, 0)]), shapely.LineString()])
    monkeypatch.setattr(bridges.shapely, "intersection", lambda a, b: hit)
    assert [tuple(iv) for iv in bridges._air_intervals(line, shapely.box(2, -1, 4, 1))] == [(2.0, 4.0)]

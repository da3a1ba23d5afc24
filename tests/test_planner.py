"""The multi-nozzle planner, verified by reading the written program back (contract frames)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
import shapely

from mnslice.config import load_config
from mnslice.frames import nozzle_part_positions, polygon_offsets, track_offsets
from mnslice.analysis.check import deposition_check, load_part_mesh
from mnslice.gcode.reader import read_program
from mnslice.analysis.simulate import simulate
from mnslice.analysis.timing import estimate
from mnslice.pipeline import slice_to_text
from mnslice.planner.head import Head, thesis_polygon_angles
from mnslice.features import Feature
from mnslice.slicer.layers import section_polygons

from _paths import CONFIGS, MODELS
from _progs import plan_program

W = 0.45
FAST = {"layer_height": 0.4, "first_layer_height": 0.4, "bottom_solid_layers": 2,
        "top_solid_layers": 2}


# ------------------------------------------------------------------ head geometry (eq. 3-9)
@pytest.mark.parametrize("n", [3, 4])
def test_polygon_equal_spacing_matches_thesis(n):
    head = Head(polygon_offsets(n, 20.0), "polygon")
    a, p, dp = thesis_polygon_angles(n, 20.0)
    bands = head.equal_spacing_bands
    assert bands, "no equal-spacing direction found"
    for b in bands:
        assert b.pitch == pytest.approx(dp, abs=1e-6)
        gaps = np.diff(np.sort(b.lateral))
        assert np.allclose(gaps, dp, atol=1e-6)
    ours = np.array([b.phi_deg for b in bands])
    for m in range(n):  # eq. 5: sigma = p + m (pi - a) is among our directions
        sigma = math.degrees(p + m * (math.pi - a)) % 360.0
        assert np.min(np.abs((ours - sigma + 180) % 360 - 180)) < 1e-3
    if n == 4:
        assert dp == pytest.approx(20 / math.sqrt(5), abs=1e-9)  # Kraken: 8.944 mm


@pytest.mark.parametrize("spacing", [0.45, 2.25, 10.0, 19.0])
def test_linear_spacing_angle_is_eq7(spacing):
    head = Head(np.array([[0, 0], [20, 0], [40, 0]], float), "linear")
    band = head.linear_band(spacing)
    # eq. 7: the head runs at T_d = pi/2 - acos(do/dx) to the nozzle line
    assert abs(math.sin(math.radians(band.phi_deg))) == pytest.approx(spacing / 20.0, abs=1e-12)
    assert np.allclose(np.sort(band.lateral), [0, spacing, 2 * spacing], atol=1e-9)


def test_track_offsets_frame_free():
    offs = np.array([[0, 0], [0, 20], [-20, 20], [-20, 0]], float)
    c, l = track_offsets(offs, 30.0, np.array([1.0, 0.0]))
    r = nozzle_part_positions(np.zeros((1, 2)), 30.0, offs)[0]
    assert np.allclose(c, r[:, 1]) and np.allclose(l, r[:, 0])


# ------------------------------------------------------------------ programs read back
@lru_cache(maxsize=None)
def _program(preset: str, model: str, strategy: str = "fast"):
    cfg = load_config(CONFIGS / f"{preset}.toml", {"print": dict(FAST, strategy=strategy)})
    # two processes, as the CLI's default: the checks below see the parallel-written program
    text, _, _ = slice_to_text(MODELS / f"{model}.stl", cfg, jobs=2)
    return cfg, text


def _read(tmp_path_factory, preset, model, strategy="fast"):
    cfg, text = _program(preset, model, strategy)
    path = tmp_path_factory.mktemp("g") / f"{preset}_{model}.gcode"
    path.write_text(text)
    prog = read_program(path)
    tm = estimate(prog, cfg.machine)
    return cfg, text, prog, simulate(prog, times=tm.time), tm


CASES = [(p, m) for p in ("linear2", "triangle3", "square4")
         for m in ("square_25", "square_50", "square_100", "spear", "star", "ring")]


@pytest.mark.parametrize("preset,model", CASES)
def test_deposits_inside_and_solid_covered(tmp_path_factory, preset, model):
    cfg, text, prog, sim, _ = _read(tmp_path_factory, preset, model)
    mesh = load_part_mesh(MODELS / f"{model}.stl", prog.header.transform)
    chk = deposition_check(sim, mesh)
    assert chk["outside_share"] < 1e-4, chk["outside_mm"]
    assert chk["coverage_min"] >= 0.97
    assert chk["overlap_max"] <= 0.03
    assert chk["flow_error_max"] <= 0.01
    assert sim.retract_balance_ok
    assert sim.violation_counts()["deposit_retracted"] == 0
    # every nozzle position on every move within the travel limits
    (x0, x1), (y0, y1) = prog.header.travel_limits
    pts = prog.moves.end[:, None, :2] + prog.header.offsets[None]
    assert pts[..., 0].min() >= x0 and pts[..., 0].max() <= x1
    assert pts[..., 1].min() >= y0 and pts[..., 1].max() <= y1
    assert prog.header.nozzles == cfg.head.nozzles
    working = len(np.unique(sim.deposits.nozzle))
    if model == "ring":   # round the platform axis: its infill in arcs, by pairs (planner.arcs)
        assert working >= 2
    else:
        assert working == cfg.head.nozzles  # every nozzle works


@pytest.mark.parametrize("preset", ["linear2", "triangle3", "square4"])
@pytest.mark.parametrize("strategy", ["thesis", "fast"])
def test_perimeters_sit_w2_and_3w2_inside(tmp_path_factory, preset, strategy):
    cfg, text, prog, sim, _ = _read(tmp_path_factory, preset, "square_50", strategy)
    d = sim.deposits
    per = np.isin(d.feature, [Feature.EXTERNAL_PERIMETER, Feature.PERIMETER])
    layer = 3
    sel = per & (d.layer == layer)
    z = prog.layers[layer][1] - prog.layers[layer][2] / 2
    region = section_polygons(load_part_mesh(MODELS / "square_50.stl",
                                             prog.header.transform), np.array([z]))[0]
    pts = np.vstack([d.a[sel], d.b[sel], 0.5 * (d.a[sel] + d.b[sel])])
    dist = shapely.distance(region.boundary, shapely.points(pts))
    near = np.minimum(np.abs(dist - W / 2), np.abs(dist - 1.5 * W))
    assert near.max() < 0.05
    assert (np.abs(dist - W / 2) < 0.05).any() and (np.abs(dist - 1.5 * W) < 0.05).any()
    if strategy == "thesis":  # the pair prints both loops at once: two nozzles on perimeters
        assert len(np.unique(d.nozzle[sel])) == 2


@pytest.mark.parametrize("preset", ["linear2", "triangle3", "square4"])
def test_infill_line_spacing(tmp_path_factory, preset):
    cfg, text, prog, sim, _ = _read(tmp_path_factory, preset, "square_50")
    d = sim.deposits
    head = Head(prog.header.offsets, cfg.head.layout)
    for feature, wanted in ((Feature.SOLID_INFILL, W), (Feature.INTERNAL_INFILL, W / cfg.print.infill_density)):
        sel = d.feature == feature
        layers = np.unique(d.layer[sel])
        assert len(layers)
        lay = layers[len(layers) // 2]
        s = sel & (d.layer == lay)
        v = d.b[s] - d.a[s]
        t = v[np.argmax(np.linalg.norm(v, axis=1))]
        t = t / np.linalg.norm(t)
        nrm = np.array([-t[1], t[0]])
        lat = np.unique(np.round(((d.a[s] + d.b[s]) / 2) @ nrm, 3))
        gaps = np.diff(lat)
        gaps = gaps[gaps > 0.01]
        if head.is_collinear:
            expect = wanted
        else:
            dp = head.equal_spacing_bands[0].pitch
            m = round(dp / wanted)
            expect = dp / m
        assert np.median(gaps) == pytest.approx(expect, abs=0.02)
        assert np.abs(gaps - expect).max() < 0.02


@pytest.mark.parametrize("preset", ["linear2", "triangle3", "square4"])
def test_infill_concurrency_on_100mm_square(tmp_path_factory, preset):
    """On the 100 mm square's sparse infill at least 0.7 n nozzles deposit at once on average
    along the head's path (and >= 0.65 n weighted by time, where accelerations count)."""
    cfg, text, prog, sim, tm = _read(tmp_path_factory, preset, "square_100")
    n = cfg.head.nozzles
    d = sim.deposits
    sel = d.feature == Feature.INTERNAL_INFILL
    pairs = np.unique(np.column_stack([d.move[sel], d.nozzle[sel]]), axis=0)
    moves, count = np.unique(pairs[:, 0], return_counts=True)
    run = np.linalg.norm(prog.moves.end[moves, :2] - prog.moves.start[moves, :2], axis=1)
    by_distance = float(np.sum(count * run) / np.sum(run))
    by_time = float(np.sum(count * tm.time[moves]) / np.sum(tm.time[moves]))
    assert by_distance >= 0.7 * n
    assert by_time >= 0.65 * n


def test_multi_nozzle_faster_than_one_on_100mm_square(tmp_path_factory):
    times = {p: _read(tmp_path_factory, p, "square_100")[4].total
             for p in ("single", "linear2", "square4")}
    assert times["linear2"] < times["single"]
    assert times["square4"] < 0.6 * times["single"]


def test_e_per_mm_and_relative_extrusion(tmp_path):
    """Straight from the text: every depositing value is its move's length x w h / A (1 %)."""
    cfg, text = _program("square4", "square_25")
    assert "M83" in text.split(";LAYER_CHANGE")[0]
    path = tmp_path / "sq.gcode"
    path.write_text(text)
    mv = read_program(path).moves
    run = np.hypot(*(mv.end[:, :2] - mv.start[:, :2]).T)
    straight = (mv.end[:, 3] == mv.start[:, 3]) & (run > 0.05)
    layer_h = np.array([0.4])  # FAST: every layer 0.4 mm
    e_mm = cfg.print.line_width * layer_h[0] / (math.pi * (cfg.head.filament_diameter / 2) ** 2)
    rows, k = np.nonzero((mv.e > 0) & straight[:, None])
    assert len(rows) > 1000 and len(np.unique(k)) == 4
    ratio = mv.e[rows, k] / (run[rows] * e_mm)
    assert np.abs(ratio - 1).max() < 0.01


def test_deterministic_output():
    _program.cache_clear()
    a = _program("square4", "star")[1]
    _program.cache_clear()
    assert _program("square4", "star")[1] == a


def test_overtravel_that_does_not_fit_is_refused():
    from mnslice.errors import PlanError

    cfg = load_config(CONFIGS / "linear2.toml",
                      {"print": FAST, "machine": {"x_limits": [-40.0, 40.0], "y_limits": [-40.0, 40.0]}})
    with pytest.raises(PlanError, match="travel limits"):
        slice_to_text(MODELS / "square_50.stl", cfg)


def _area_program(cfg, area, feature, speed: float):
    """``area`` filled with lines along x at the line width (``_fill_area_passes``, solid),
    written as a one-layer program and read back: ``(its estimated seconds, its simulation)``."""
    from mnslice.planner.model import LayerPlan
    from mnslice.planner.plan import _fill_area_passes, make_head
    from mnslice.slicer.model import Layer

    layer = Layer(index=5, z=1.2, height=0.2, region=shapely.MultiPolygon([area]))
    passes = _fill_area_passes(area, feature, 0.0, cfg.print.line_width, True, make_head(cfg),
                               cfg, 5, speed, 0.0)
    prog = plan_program(cfg, LayerPlan(layer, tuple(passes)), "area")
    return estimate(prog).total, simulate(prog)


@pytest.mark.parametrize("size, multi", [((4.0, 60.0), False), ((60.0, 60.0), True)])
def test_area_fill_decided_by_the_estimate(size, multi):
    """An area's fill (``plan._fill_area_plan``) is multi-nozzle only where the trapezoidal
    estimate of the written program finds it faster than nozzle 1 alone. A bridge 4 mm
    across (featuretype's slot, z 17.8 mm): its 4 mm lines in pairs, 20 mm of stagger,
    retractions and primes each, took twice nozzle 1's serpentine (50.0 s against 25.3 s
    on that layer) though the rough cost chose them; now it is nozzle 1's. A 60 mm square's
    lines stay with the head's four nozzles, which lay it faster."""
    from mnslice.config import one_nozzle_config

    cfg = load_config(CONFIGS / "square4.toml")
    area = shapely.box(-size[0] / 2, -size[1] / 2, size[0] / 2, size[1] / 2)
    speed = cfg.print.bridge_speed
    t, sim = _area_program(cfg, area, Feature.BRIDGE_INFILL, speed)
    t1, sim1 = _area_program(one_nozzle_config(cfg), area, Feature.BRIDGE_INFILL, speed)
    others = float(sim.deposited_mm[1:].sum())
    assert (others > 0.2 * float(sim.deposited_mm.sum())) is multi
    assert t <= t1 + 1e-6 and (t < 0.6 * t1) is multi
    laid, laid1 = float(sim.deposited_mm.sum()), float(sim1.deposited_mm.sum())
    assert laid == pytest.approx(laid1, rel=0.02)              # the same lines, all laid
    assert laid == pytest.approx(area.area / cfg.print.line_width, rel=0.05)

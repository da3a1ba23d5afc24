"""Property tests: random layers -> plan -> G-code -> read back -> simulate -> contract holds.

Layers are built by hand (``Layer`` with a random region: stars, polygons with holes, several
islands, thin slivers and wedges, rotated by random angles, 10-80 mm) and go from there the
slice command's way (:func:`mnslice.pipeline.plan_and_write`, as ``slice_to_text`` calls it after
slicing: the slicer's :func:`make_regions` per chunk of layers, perimeter loops at (d + 1/2) w,
mitre joins, fill area inset by perimeters * w; the planner; the writer's layer text between the
program's head and tail) for every head (linear2, triangle3, square4). The written text is READ
BACK (:func:`read_program`) and simulated (:func:`simulate`). Properties:

- every deposit centreline (part frame) lies inside the layer's region (+0.1 mm); the skirt,
  outside by design, is left out;
- no nozzle deposits while retracted, no prime larger than the open retraction, and what stays
  retracted at the end is at most one retraction per nozzle;
- every nozzle position (start and end of every move) is inside the travel limits;
- E per mm on every depositing (move, nozzle) is w h / A_filament (1 % for moves >= 0.3 mm,
  the written rounding for shorter ones);
- deposits lie at the layer's print z and inside the platform radius.

60 examples per head (derandomized: the same examples every run, no example database);
``MNSLICE_SLOW=1`` raises that to 2000. ``-s`` prints the number of examples run per head.
"""

from __future__ import annotations

import math
import os
from collections import Counter

import numpy as np
import pytest
import shapely
from shapely import affinity

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mnslice.config import load_config  # noqa: E402
from mnslice.errors import PlanError  # noqa: E402
from mnslice.gcode.reader import read_program  # noqa: E402
from mnslice.analysis.simulate import simulate, variable_width_mask  # noqa: E402
from mnslice.gcode.writer import ProgramInfo, program_text  # noqa: E402
from mnslice.pipeline import plan_and_write  # noqa: E402
from mnslice.slicer.model import Layer  # noqa: E402

from _paths import CONFIGS  # noqa: E402

HEADS = ["linear2", "triangle3", "square4"]
SLOW = os.environ.get("MNSLICE_SLOW", "") not in ("", "0")
EXAMPLES = 2000 if SLOW else 60
TOL = 0.1            # mm: a deposit centreline may stick out of the region this much
POS_TOL = 2e-3       # mm: written positions are rounded to 1e-3
E_REL = 0.01
RUNS: Counter = Counter()      # examples run per head (and outcomes)

PROPS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                        HealthCheck.filter_too_much],
                 print_blob=True)


@pytest.fixture(scope="module", autouse=True)
def _report_counts():
    yield
    if RUNS:
        print("\nproperty examples run: " + ", ".join(f"{k}={v}" for k, v in sorted(RUNS.items())))


# ------------------------------------------------------------------ geometry strategies
def _multipolygon(geom) -> shapely.MultiPolygon:
    geom = shapely.make_valid(geom)
    parts = [p for p in shapely.get_parts(geom) if p.geom_type == "Polygon" and p.area > 1e-6]
    if not parts:
        return shapely.MultiPolygon()
    return shapely.MultiPolygon(list(shapely.get_parts(shapely.orient_polygons(
        shapely.MultiPolygon(parts)))))


def _regular(n: int, r: float, phase: float = 0.0) -> shapely.Polygon:
    a = phase + np.arange(n) * 2 * np.pi / n
    return shapely.Polygon(np.column_stack([r * np.cos(a), r * np.sin(a)]))


@st.composite
def star(draw, size):
    k = draw(st.integers(3, 12))
    inner = draw(st.floats(0.25, 0.9))
    r = size / 2
    a = np.arange(2 * k) * np.pi / k
    rad = np.where(np.arange(2 * k) % 2 == 0, r, r * inner)
    return shapely.Polygon(np.column_stack([rad * np.cos(a), rad * np.sin(a)]))


@st.composite
def with_holes(draw, size):
    r = size / 2
    sides = draw(st.sampled_from([3, 4, 5, 6, 8, 64]))
    outer = _regular(sides, r, draw(st.floats(0, 1)))
    holes = []
    for _ in range(draw(st.integers(1, 3))):
        hr = draw(st.floats(0.5, max(0.6, r / 4)))
        d = draw(st.floats(0, r / 2))
        t = draw(st.floats(0, 2 * np.pi))
        c = (d * math.cos(t), d * math.sin(t))
        h = (shapely.Point(c).buffer(hr, quad_segs=8) if draw(st.booleans())
             else shapely.box(c[0] - hr, c[1] - hr, c[0] + hr, c[1] + hr))
        holes.append(h)
    return outer.difference(shapely.union_all(holes))


@st.composite
def islands(draw, size):
    n = draw(st.integers(2, 4))
    cell = size / n
    out = []
    for i in range(n):
        s = draw(st.floats(0.3, 0.9)) * cell
        cx = -size / 2 + (i + 0.5) * cell
        cy = draw(st.floats(-size / 4, size / 4))
        if draw(st.booleans()):
            out.append(shapely.Point(cx, cy).buffer(s / 2, quad_segs=8))
        else:
            h = draw(st.floats(0.2, 2.0)) * s / 2
            out.append(shapely.box(cx - s / 2, cy - h, cx + s / 2, cy + h))
    return shapely.union_all(out)


@st.composite
def sliver(draw, size):
    w = draw(st.floats(0.2, 3.0))
    if draw(st.booleans()):
        return shapely.box(-size / 2, -w / 2, size / 2, w / 2)
    return shapely.Polygon([(-size / 2, 0), (size / 2, -w / 2), (size / 2, w / 2)])  # wedge


SHAPES = {"star": star, "holes": with_holes, "islands": islands, "sliver": sliver}


@st.composite
def layer_stack(draw):
    """``(kind, [Layer...], config overrides)``: 1-2 layers of a random rotated region."""
    kind = draw(st.sampled_from(sorted(SHAPES)))
    size = draw(st.floats(10, 80))
    geom = draw(SHAPES[kind](size))
    geom = affinity.rotate(geom, draw(st.floats(0, 360)), origin=(0, 0))
    geom = affinity.translate(geom, draw(st.floats(-8, 8)), draw(st.floats(-8, 8)))
    region = _multipolygon(geom)
    h0 = 0.2
    layers = [Layer(index=0, z=h0, height=h0, region=region)]
    if draw(st.integers(0, 2)) == 0:      # a second layer: same, shrunk or rotated region
        h = draw(st.sampled_from([0.2, 0.3]))
        how = draw(st.sampled_from(["same", "shrunk", "rotated"]))
        g2 = region if how == "same" else (
            affinity.scale(region, 0.8, 0.8, origin=(0, 0)) if how == "shrunk"
            else affinity.rotate(region, draw(st.floats(1, 89)), origin=(0, 0)))
        layers.append(Layer(index=1, z=h0 + h, height=h, region=_multipolygon(g2)))
    solid = draw(st.booleans())
    pr = {"skirt_loops": draw(st.sampled_from([0, 0, 0, 1])),
          "perimeters": draw(st.integers(0, 3)),
          "top_solid_layers": 3 if solid else 0,
          "bottom_solid_layers": 3 if solid else 0,
          "infill_density": draw(st.sampled_from([0.15, 0.2, 0.4, 1.0])),
          "infill_angle": draw(st.sampled_from([0.0, 45.0, 30.0, 90.0])),
          "strategy": draw(st.sampled_from(["fast", "fast", "thesis"]))}
    lim = draw(st.sampled_from([150.0, 150.0, 110.0]))
    mc = {"x_limits": (-lim, lim), "y_limits": (-lim, lim)}
    return kind, layers, {"print": pr, "machine": mc}


# ------------------------------------------------------------------ the pipeline and the checks
_CFG_CACHE: dict = {}


def _config(head: str, overrides: dict):
    key = (head, repr(sorted((s, tuple(sorted(v.items()))) for s, v in overrides.items())))
    if key not in _CFG_CACHE:
        _CFG_CACHE[key] = load_config(CONFIGS / f"{head}.toml", overrides)
    return _CFG_CACHE[key]


IDENTITY = np.hstack([np.eye(3), np.zeros((3, 1))])


def run_pipeline(layers, cfg) -> str:
    """The program ``slice_to_text`` writes for these layers (two processes: the CLI default)."""
    offsets = cfg.head.offset_array()
    info = ProgramInfo(source="property.stl", transform=IDENTITY, extra={})
    body = plan_and_write(layers, cfg, jobs=2)
    return program_text(cfg, info, body, layers[-1].z)


def check_program(text: str, layers: list[Layer], cfg) -> dict:
    prog = read_program("property.gcode", text=text)
    n = cfg.head.nozzles
    assert prog.header.nozzles == n
    offs = cfg.head.offset_array()
    assert np.allclose(prog.header.offsets, offs, atol=1e-4)
    sim = simulate(prog, times=np.ones(len(prog.moves)))
    mv, dep = prog.moves, sim.deposits
    names = prog.feature_names

    # --- nozzle state machine: no deposit while retracted, primes balance retractions
    kinds = Counter(v["kind"] for v in sim.violations)
    assert not sim.violations, f"state-machine violations {dict(kinds)}: {sim.violations[:3]}"
    r = cfg.machine.retract_length
    assert np.all(sim.final_retraction_mm <= r + 1e-4), sim.final_retraction_mm
    assert np.allclose(sim.retracted_mm - sim.primed_mm, sim.final_retraction_mm, atol=1e-3)
    # the head ends retracted where it deposited at all
    for k in range(n):
        if sim.deposited_mm[k] > 0 and r > 0:
            assert abs(sim.final_retraction_mm[k] - r) < 1e-4, (k, sim.final_retraction_mm)

    # --- travel limits: every nozzle at every move's start and end
    (x0, x1), (y0, y1) = cfg.machine.x_limits, cfg.machine.y_limits
    assert prog.header.travel_limits == ((x0, x1), (y0, y1))
    if len(mv):
        xy = np.concatenate([mv.start[:, :2], mv.end[:, :2]])
        pts = xy[:, None, :] + offs[None, :, :]
        assert pts[..., 0].min() >= x0 - POS_TOL and pts[..., 0].max() <= x1 + POS_TOL
        assert pts[..., 1].min() >= y0 - POS_TOL and pts[..., 1].max() <= y1 + POS_TOL

    # --- deposits: inside the region, at the layer's z, on the platform
    layer_of = {L.index: L for L in layers}
    assert [int(i) for i, _, _ in prog.layers] == [L.index for L in layers]
    skirt = names.index("Skirt/Brim")
    checked = 0
    for li, (index, z, height) in enumerate(prog.layers):
        sel = dep.layer == li
        if not sel.any():
            continue
        assert np.allclose(dep.z[sel], z, atol=1e-6)
        L = layer_of[int(index)]
        assert abs(z - L.z) < 1e-6 and abs(height - L.height) < 1e-6
        sel &= dep.feature != skirt
        a, b = dep.a[sel], dep.b[sel]
        if len(a) == 0:
            continue
        allowed = L.region.buffer(TOL)
        shapely.prepare(allowed)
        degenerate = np.linalg.norm(b - a, axis=1) < 1e-9
        geoms = np.where(degenerate, shapely.points(a),
                         shapely.linestrings(np.stack([a, b], axis=1)))
        inside = shapely.covered_by(geoms, allowed)
        if not inside.all():
            bad = np.flatnonzero(~inside)[0]
            d = shapely.distance(geoms[bad], L.region)
            pytest.fail(f"layer {index}: {int((~inside).sum())} deposit pieces outside the region, "
                        f"e.g. nozzle {int(dep.nozzle[sel][bad]) + 1} {a[bad]} -> {b[bad]} "
                        f"({d:.3f} mm out, feature {names[int(dep.feature[sel][bad])]}, "
                        f"G-code line {int(mv.line[dep.move[sel][bad]])})")
        checked += len(a)
    if len(dep.a):
        rad = np.hypot(*np.concatenate([dep.a, dep.b]).T).max()
        assert rad <= cfg.machine.platform_radius + POS_TOL

    # --- E per mm = w h / A on every depositing (move, nozzle)
    e_checked = 0
    if len(dep.a):
        key = dep.move * n + dep.nozzle
        uk, first, inv = np.unique(key, return_index=True, return_inverse=True)
        length = np.bincount(inv, weights=dep.length)
        rows, noz = uk // n, uk % n
        e = mv.e[rows, noz]
        h = np.array([prog.layers[int(mv.layer[r_])][2] for r_ in rows])
        w = cfg.print.line_width
        # Gap fill / Thin wall may lay any width from w/4 to 2w (contract 2): held to that range
        variable = variable_width_mask(prog, dep.feature[first])
        if variable.any():
            width = e[variable] * cfg.filament_area / (np.maximum(length[variable], 1e-12) * h[variable])
            ok = length[variable] < 0.3
            assert np.all(ok | ((width >= w / 4 * (1 - E_REL)) & (width <= 2 * w * (1 + E_REL)))), \
                f"gap fill widths {width.min():.3f}..{width.max():.3f} outside [w/4, 2w]"
            keep = ~variable
            length, rows, noz, e, h = length[keep], rows[keep], noz[keep], e[keep], h[keep]
        per_mm = w * h / cfg.filament_area
        want = length * per_mm
        long_ = length >= 0.3
        rel = np.abs(e[long_] / want[long_] - 1.0)
        if len(rel):
            i = int(np.argmax(rel))
            assert rel[i] <= E_REL, (f"E/L off by {100 * rel[i]:.2f} % on line "
                                     f"{int(mv.line[rows[long_][i]])}, nozzle {noz[long_][i] + 1}")
        # short moves: within what writing positions to 1e-3 and E to 1e-5 allows
        err = np.abs(e[~long_] - want[~long_])
        lim = E_REL * want[~long_] + per_mm[~long_] * 3 * POS_TOL + 1e-5
        assert np.all(err <= lim), f"E off on short moves: max {err.max() if len(err) else 0}"
        e_checked = len(e)
    return {"deposits": checked, "e_checks": e_checked, "moves": len(mv)}


@pytest.mark.parametrize("head", HEADS)
def test_random_layers_keep_the_contract(head):
    @PROPS
    @given(layer_stack())
    def prop(stack):
        kind, layers, overrides = stack
        cfg = _config(head, overrides)
        RUNS[head] += 1
        try:
            text = run_pipeline(layers, cfg)
        except PlanError as err:
            # the only refusal allowed here: the head cannot reach the part within tight limits
            assert "travel limits" in str(err) and cfg.machine.x_limits[1] < 150, str(err)
            RUNS[f"{head}:refused"] += 1
            return
        out = check_program(text, layers, cfg)
        if out["deposits"]:
            RUNS[f"{head}:deposited"] += 1

    prop()
    assert RUNS[head] >= min(EXAMPLES, 100)


def test_plain_square_is_checked():
    """Control: a 30 mm square on square4 deposits and passes every check (the checks bite)."""
    cfg = _config("square4", {"print": {"skirt_loops": 0}})
    sq = _multipolygon(shapely.box(-15, -15, 15, 15))
    layers = [Layer(0, 0.2, 0.2, sq), Layer(1, 0.4, 0.2, sq)]
    text = run_pipeline(layers, cfg)
    out = check_program(text, layers, cfg)
    assert out["deposits"] > 100 and out["e_checks"] > 100
    # and a region that is too small for the program fails the outside check
    small = [Layer(0, 0.2, 0.2, _multipolygon(shapely.box(-10, -10, 10, 10))),
             Layer(1, 0.4, 0.2, _multipolygon(shapely.box(-10, -10, 10, 10)))]
    with pytest.raises(pytest.fail.Exception, match="outside the region"):
        check_program(text, small, cfg)


WEDGE = "MULTIPOLYGON (((-4 0, 6 -0.109375, 6 0.109375, -4 0)))"


@pytest.mark.parametrize("head", HEADS)
def test_thin_wedge_solid_infill_stays_inside(head):
    """Regression (found by the property test on square4): on this wedge `solid - top` was an
    8e-5 mm^2 spike polygon that GEOS clipped 45-degree lines to as pieces up to 5 mm long, so
    Solid infill went ~2 mm outside the part (fixed by the planner's sliver filter, aef8d14)."""
    cfg = _config(head, {"print": {"skirt_loops": 0, "perimeters": 0, "top_solid_layers": 3,
                                   "bottom_solid_layers": 3, "infill_density": 1.0,
                                   "infill_angle": 45.0, "strategy": "fast"}})
    layers = [Layer(0, 0.2, 0.2, shapely.from_wkt(WEDGE))]
    check_program(run_pipeline(layers, cfg), layers, cfg)

"""The pass (thesis 3.2.3, tables 1-2): on/off points projected onto nozzle 1's path and sorted."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from mnslice.config import load_config
from mnslice.frames import track_offsets
from mnslice.features import Feature
from mnslice.gcode.writer import ProgramInfo
from mnslice.pipeline import write_toolpaths
from mnslice.planner.emit import emit_layers
from mnslice.planner.head import Head
from mnslice.planner.model import LayerPlan
from mnslice.planner.passes import build_pass
from mnslice.slicer.model import Layer

OFFS = np.array([[0.0, 0.0], [20.0, 0.0]])
W = 0.45


def _write(plans, cfg) -> str:
    return write_toolpaths(emit_layers(plans, cfg), cfg, ProgramInfo("t", np.eye(3, 4), {}))


def _pair_pass(length: float):
    head = Head(OFFS, "linear")
    phi = head.spacing_angle(0, 1, W, lead=False)          # nozzle 2 trails, W to the left
    t = np.array([1.0, 0.0])
    u = phi
    lat, ahead = track_offsets(OFFS, u, t)
    assert lat[1] == pytest.approx(W) and ahead[1] == pytest.approx(-math.sqrt(400 - W * W))
    # nozzle 1 on the outer edge [0, L], nozzle 2 on the (shorter) inner edge [w, L - w]
    return build_pass(Feature.EXTERNAL_PERIMETER, u, t, np.zeros(2),
                      [(0, 0.0, length), (1, W, length - W)], OFFS, 30.0), -ahead[1]


@pytest.mark.parametrize("length,order", [
    (30.0, ["1 on", "2 on", "1 off", "2 off"]),   # table 1: long edge, the nozzles overlap
    (10.0, ["1 on", "1 off", "2 on", "2 off"]),   # table 2: short edge, one after the other
])
def test_actuation_points_sorted_along_travel(length, order):
    p, lag = _pair_pass(length)
    ev = sorted([(p.spans[i, 1], f"{int(p.spans[i, 0]) + 1} on") for i in range(2)] +
                [(p.spans[i, 2], f"{int(p.spans[i, 0]) + 1} off") for i in range(2)])
    assert [name for _, name in ev] == order
    # nozzle 2 starts when nozzle 1 is `lag` behind its own start point (point 3 of fig. 22)
    s2 = p.spans[p.spans[:, 0] == 1][0]
    assert s2[1] == pytest.approx(W + lag) and s2[2] == pytest.approx(length - W + lag)
    assert p.length == pytest.approx(length - W + lag)   # the over-travel of fig. 7


def test_written_intervals_carry_each_nozzles_own_extrusion():
    cfg = load_config(None, {"head": {"layout": "linear", "nozzles": 2, "pitch": 20.0},
                             "print": {"strategy": "thesis"}})
    p, lag = _pair_pass(30.0)
    layer = Layer(0, 0.2, 0.2, shapely.MultiPolygon())
    text = _write([LayerPlan(layer, (p,))], cfg)
    body = text.split(";TYPE:External perimeter\n")[1].split(";TYPE:Custom")[0]
    moves = [ln for ln in body.splitlines() if ln.startswith("G1 X")]
    e = np.array([[float(v) for v in ln.split(" E")[1].split()[0].split(":")] for ln in moves])
    assert (e > 0).tolist() == [[True, False], [True, True], [False, True]]
    e_mm = cfg.e_per_mm(0.2)
    assert e[:, 0].sum() == pytest.approx(30.0 * e_mm, rel=2e-3)
    assert e[:, 1].sum() == pytest.approx((30.0 - 2 * W) * e_mm, rel=2e-3)
    # thesis strategy: the head stands still for each prime and retraction (E-only lines)
    prime_lines = [ln for ln in body.splitlines() if ln.startswith("G1 E")]
    assert len(prime_lines) == 4


@pytest.mark.parametrize("radius,fails", [(100.0, False), (30.0, False), (20.0, True)])
def test_deposit_beyond_the_platform_is_refused(radius, fails):
    """The platform check (``planner.limits``):
    nozzle 1 deposits from x = -25 to 25 at U = 0; nozzle 2 reaches x = 45 but does not
    deposit, so only a platform smaller than 25 mm refuses the pass."""
    from mnslice.errors import PlanError
    from mnslice.planner.model import Pass

    cfg = load_config(None, {"head": {"layout": "linear", "nozzles": 2, "pitch": 20.0},
                             "machine": {"platform_radius": radius}})
    layer = Layer(0, 0.2, 0.2, shapely.MultiPolygon())
    p = Pass(Feature.SOLID_INFILL, 0.0, np.array([-25.0, 0.0]), np.array([1.0, 0.0]), 50.0,
             np.array([[0.0, 0.0, 50.0]]), 30.0)
    plan = [LayerPlan(layer, (p,))]
    if fails:
        with pytest.raises(PlanError, match="platform"):
            _write(plan, cfg)
    else:
        assert "G1 X25 Y0 E" in _write(plan, cfg)

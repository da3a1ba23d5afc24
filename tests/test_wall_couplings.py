"""Opposite walls in pairs (planner/pairs.py ``_greedy``): on a 20 mm box the square head's
nozzles 20 mm apart lay two opposite walls of one loop at once (nozzle b a few mm behind), and
nozzle 1 lays the rest of the loop on from where the pass leaves it.

Read back from a written program: the deposits stay right, some perimeter moves have two
nozzles depositing, and the program is faster than the same part without coupled passes.
"""

from __future__ import annotations


import numpy as np
import pytest
import shapely

from mnslice.analysis.timing import estimate
from mnslice.config import load_config
from mnslice.features import Feature
from mnslice.gcode.reader import read_program
from mnslice.pipeline import slice_to_text
from mnslice.planner import pairs
from mnslice.planner import plan as plan_module
from mnslice.planner.model import CoupledPass
from mnslice.planner.plan import LayerPlanner
from mnslice.slicer.model import Layer

from _paths import CONFIGS, sliced_and_checked

LAYER = 0.4


def _box(folder, side: float = 20.0, height: float = 2.0):
    import trimesh

    path = folder / f"box{side:g}.stl"
    mesh = trimesh.creation.box([side, side, height])
    mesh.apply_translation([0.0, 0.0, height / 2.0])
    mesh.export(path)
    return path


def _square(side: float) -> np.ndarray:
    h = side / 2.0
    return np.array([[-h, h], [-h, -h], [h, -h], [h, h]])


def _laid_lengths(passes) -> dict[int, float]:
    """Deposited length per feature: straight passes' spans and coupled passes' E lengths."""
    out: dict[int, float] = {}
    for p in passes:
        if isinstance(p, CoupledPass):
            feats = [p.feature, dict(p.nozzle_features).get(p.nozzles[1], p.feature)]
            for j, f in enumerate(feats):
                out[int(f)] = out.get(int(f), 0.0) + float(p.e_mm[:, j].sum())
        else:
            length = float((p.spans[:, 2] - p.spans[:, 1]).sum())
            out[int(p.feature)] = out.get(int(p.feature), 0.0) + length
    return out


def test_a_square_loops_opposite_walls_go_in_pairs_each_bead_once():
    """The 20 mm box's two loops (19.55 and 18.65 mm squares): the plan has coupled passes of
    opposite walls, lays each loop's length once, and the estimate times it faster."""
    cfg = load_config(CONFIGS / "square4.toml")
    planner = LayerPlanner(cfg)
    rings = [_square(19.55), _square(18.65)]
    feats = [Feature.EXTERNAL_PERIMETER, Feature.PERIMETER]
    speeds = [cfg.print.external_perimeter_speed, cfg.print.perimeter_speed]
    layer = Layer(index=5, z=1.2, height=0.2, region=shapely.MultiPolygon())
    straight = []
    for ring, f, v in zip(rings[::-1], feats[::-1], speeds[::-1]):
        straight += pairs.polyline_passes(ring, 0, 0.0, planner.head.offsets, f, v)
    plan = pairs.with_coupled_pairs(straight, rings, feats, speeds, planner.head, cfg, layer, 0.0)
    coupled = [p for p in plan if isinstance(p, CoupledPass)]
    assert len(coupled) >= 2
    # two walls 19.55 mm apart at a 20 mm nozzle distance: nozzle b 4.2 mm behind nozzle a,
    # (7.2 mm on the 18.65 mm loop), so each coupled pass lays two stretches of at least
    # 18.65 - 7.2 - 0.5 (sampling) mm
    assert all(p.e_mm.sum(axis=0).min() >= 10.9 for p in coupled)
    laid = _laid_lengths(plan)
    assert laid[int(Feature.EXTERNAL_PERIMETER)] == pytest.approx(4 * 19.55, abs=0.02)
    assert laid[int(Feature.PERIMETER)] == pytest.approx(4 * 18.65, abs=0.02)
    assert pairs.passes_seconds(plan, layer, cfg) < pairs.passes_seconds(straight, layer, cfg) - 0.1


def test_loops_of_many_vertices_are_searched_for_level_couplings_alone(monkeypatch):
    """A group of more than GREEDY_MAX_VERTICES vertices is searched for several couplings
    only among those whose chord turns at most SWING_MAX (slicing time; walls along a curved
    outline at one platform angle); a square group among all. Across a round loop every
    chord turns with the loop: none is left."""
    cfg = load_config(CONFIGS / "square4.toml")
    head = LayerPlanner(cfg).head
    layer = Layer(index=5, z=1.2, height=0.2, region=shapely.MultiPolygon())
    calls = []
    monkeypatch.setattr(pairs, "_greedy", lambda *a, swing_max=None, limits=None:
                        calls.append((len(a[1][0]), swing_max, limits)) or (None, 0.0))
    t = np.linspace(0.0, 2.0 * np.pi, pairs.GREEDY_MAX_VERTICES + 1, endpoint=False)
    circle = np.column_stack([30.0 * np.cos(t), 30.0 * np.sin(t)])
    for ring in (_square(19.55), circle):
        straight = pairs.polyline_passes(ring, 0, 0.0, head.offsets, Feature.PERIMETER, 40.0)
        pairs.with_coupled_pairs(straight, [ring], [Feature.PERIMETER], [40.0], head, cfg,
                                 layer, 0.0)
    assert calls == [(4, None, (pairs.GREEDY_TRIES, pairs.GREEDY_FAILS)),
                     (len(circle), pairs.SWING_MAX, (pairs.LARGE_TRIES, pairs.LARGE_FAILS))]
    rings = [circle, circle * (29.55 / 30.0)]      # an outer and an inner loop: coupled round
    assert pairs._all_couplings(rings, pairs.pairs_by_distance(head), head)
    assert not pairs._all_couplings(rings, pairs.pairs_by_distance(head), head, pairs.SWING_MAX)


@pytest.fixture(scope="module")
def box_programs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("box20")
    mesh = _box(folder)
    out = folder / "box.gcode"
    summary = sliced_and_checked(mesh, out, "square4", LAYER)
    cfg = load_config(CONFIGS / "square4.toml", {"print": {"layer_height": LAYER}})
    with pytest.MonkeyPatch.context() as mp:       # the straight plan: no coupled pass
        mp.setattr(plan_module, "with_coupled_pairs", lambda passes, *a, **k: passes)
        straight_text, _, _ = slice_to_text(mesh, cfg)
    straight = folder / "straight.gcode"
    straight.write_text(straight_text)
    return read_program(out), summary, estimate(read_program(straight), cfg.machine).total


def test_the_box_program_deposits_right(box_programs):
    _, summary, _ = box_programs
    assert summary["outside_share"] <= 0.001
    assert summary["overlap_max"] <= 0.03
    assert summary["flow_error_max"] <= 0.01
    assert summary["violations"] == {"deposit_retracted": 0, "over_prime": 0, "unbalanced_end": 0}
    assert summary["retract_balance_ok"]


def test_the_box_walls_are_laid_two_at_a_time_and_faster(box_programs):
    program, summary, straight_s = box_programs
    assert summary["perimeter_concurrency"] > 1.05
    assert summary["time_s"] < straight_s
    mv = program.moves
    two = (mv.e > 0).sum(axis=1) >= 2
    assert two.any()

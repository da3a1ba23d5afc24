"""Couplings beyond one loop's opposite walls (planner/pairs.py): an outer and an inner loop
coupled round their corners (``RATIO``: nozzle b all but stands while nozzle a turns a corner),
and two small loop groups a nozzle distance apart planned together (``neighbour_groups``:
two holes, two pegs, two parts of a plate), so that one nozzle lays one's loops while another
lays the other's.

Read back from a written program: two pegs 28.28 mm apart (the square head's diagonal) have
their perimeters laid two at a time, inside the part, at the right flow, faster than the
same part with each peg planned alone.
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
from mnslice.slicer.model import Layer, Loop

from _paths import CONFIGS, assert_deposits_right, sliced_and_checked

LAYER = 0.4
#: the square head's diagonal: nozzles 1 and 3 lay two pegs this far apart at one platform angle
DIAGONAL = 20.0 * np.sqrt(2.0)


def _rectangle(w: float, h: float, centre=(0.0, 0.0)) -> np.ndarray:
    x, y = w / 2.0, h / 2.0
    return np.array([[-x, y], [-x, -y], [x, -y], [x, y]]) + np.asarray(centre, float)


def _layer() -> Layer:
    return Layer(index=5, z=1.2, height=0.2, region=shapely.MultiPolygon())


def test_an_outer_and_an_inner_rectangle_are_coupled_round_their_corners():
    """A 60 x 40 mm rectangle's two loops (0.45 mm apart): coupled passes lay nearly all of
    both (nozzle b a nozzle distance behind nozzle a, round every corner), each loop's length
    once, and the estimate times the plan well below nozzle 1 laying both loops."""
    cfg = load_config(CONFIGS / "square4.toml")
    head = LayerPlanner(cfg).head
    w = cfg.print.line_width
    rings = [_rectangle(60.0, 40.0), _rectangle(60.0 - 2 * w, 40.0 - 2 * w)]
    feats = [Feature.EXTERNAL_PERIMETER, Feature.PERIMETER]
    speeds = [cfg.print.external_perimeter_speed, cfg.print.perimeter_speed]
    straight = []
    for ring, f, v in zip(rings[::-1], feats[::-1], speeds[::-1]):
        straight += pairs.polyline_passes(ring, 0, 0.0, head.offsets, f, v)
    layer = _layer()
    plan = pairs.with_coupled_pairs(straight, rings, feats, speeds, head, cfg, layer, 0.0)
    coupled = [p for p in plan if isinstance(p, CoupledPass)]
    lengths = [200.0, 200.0 - 8 * w]
    assert coupled
    assert sum(float(p.e_mm.sum()) for p in coupled) >= 0.9 * sum(lengths)
    laid = {}
    for p in plan:
        if isinstance(p, CoupledPass):
            for j, f in enumerate([p.feature, dict(p.nozzle_features).get(p.nozzles[1], p.feature)]):
                laid[int(f)] = laid.get(int(f), 0.0) + float(p.e_mm[:, j].sum())
        else:
            laid[int(p.feature)] = laid.get(int(p.feature), 0.0) + float(
                (p.spans[:, 2] - p.spans[:, 1]).sum())
    # each loop once: the coupled passes' E is each nozzle's interpolated path (round the
    # corners a little longer than the loop), within 0.1 %
    assert laid[int(Feature.EXTERNAL_PERIMETER)] == pytest.approx(lengths[0], rel=1e-3)
    assert laid[int(Feature.PERIMETER)] == pytest.approx(lengths[1], rel=1e-3)
    assert pairs.passes_seconds(plan, layer, cfg) < 0.8 * pairs.passes_seconds(straight, layer, cfg)


def _group(centre, side: float, w: float, island: int) -> list[Loop]:
    return [Loop(_rectangle(side - 2 * k * w, side - 2 * k * w, centre), k, False, island)
            for k in range(2)]


def test_small_groups_a_nozzle_distance_apart_go_together_far_ones_alone():
    cfg = load_config(CONFIGS / "square4.toml")
    head = LayerPlanner(cfg).head
    w = cfg.print.line_width
    near = [_group((-DIAGONAL / 2, 0.0), 12.0, w, 0), _group((DIAGONAL / 2, 0.0), 12.0, w, 1)]
    far = _group((0.0, 80.0), 12.0, w, 2)
    big = _group((0.0, -60.0), 70.0, w, 3)      # couples with itself: never joined
    runs = pairs.neighbour_groups(near + [far, big], head)
    assert [len(r) for r in runs] == [2, 1, 1]
    assert runs[0] == near and runs[1] == [far] and runs[2] == [big]
    assert pairs.neighbour_groups(near, head, "thesis") == [[g] for g in near]


def _pegs(folder):
    import trimesh

    path = folder / "pegs.stl"
    boxes = []
    for x in (-DIAGONAL / 2.0, DIAGONAL / 2.0):
        box = trimesh.creation.box([12.0, 12.0, 2.0])
        box.apply_translation([x, 0.0, 1.0])
        boxes.append(box)
    trimesh.util.concatenate(boxes).export(path)
    return path


@pytest.fixture(scope="module")
def peg_programs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pegs")
    mesh = _pegs(folder)
    out = folder / "pegs.gcode"
    summary = sliced_and_checked(mesh, out, "square4", LAYER)
    cfg = load_config(CONFIGS / "square4.toml", {"print": {"layer_height": LAYER}})
    with pytest.MonkeyPatch.context() as mp:       # each peg's loops planned alone
        mp.setattr(plan_module, "neighbour_groups", lambda groups, *a: [[g] for g in groups])
        alone_text, _, _ = slice_to_text(mesh, cfg)
    alone = folder / "alone.gcode"
    alone.write_text(alone_text)
    return (read_program(out), summary,
            estimate(read_program(alone), cfg.machine).total)


def test_two_pegs_a_nozzle_distance_apart_deposit_right(peg_programs):
    _, summary, _ = peg_programs
    assert_deposits_right(summary)


def test_two_pegs_perimeters_are_laid_two_at_a_time_and_faster(peg_programs):
    """The pegs' loops (12 mm squares, too small to couple with themselves at 20 mm) are laid
    one peg by nozzle 1 and the other by the nozzle across the diagonal: perimeter
    concurrency 1.5 (the first layer and the seams laid by nozzle 1 alone), faster than with
    each peg planned alone."""
    program, summary, alone_s = peg_programs
    assert summary["perimeter_concurrency"] >= 1.5
    assert summary["time_s"] < alone_s - 1.0
    mv = program.moves
    assert ((mv.e > 0).sum(axis=1) >= 2).any()


@pytest.fixture(scope="module")
def block_programs(tmp_path_factory):
    """A 60 x 40 x 1.2 mm block: square4's program, its summary read back with the mesh, and
    the estimate of the same block with couplings kept to the old speed ratio (0.5, 2), which
    break at every corner."""
    import trimesh

    folder = tmp_path_factory.mktemp("block")
    mesh = folder / "block.stl"
    box = trimesh.creation.box([60.0, 40.0, 1.2])
    box.apply_translation([0.0, 0.0, 0.6])
    box.export(mesh)
    out = folder / "block.gcode"
    summary = sliced_and_checked(mesh, out, "square4", LAYER)
    cfg = load_config(CONFIGS / "square4.toml", {"print": {"layer_height": LAYER}})
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pairs, "RATIO", (0.5, 2.0))
        narrow_text, _, _ = slice_to_text(mesh, cfg)
    narrow = folder / "narrow.gcode"
    narrow.write_text(narrow_text)
    return summary, estimate(read_program(narrow), cfg.machine).total


def test_a_block_s_loops_go_round_their_corners_in_pairs_at_the_right_flow(block_programs):
    """Coupled round the corners, the block's two loops are laid two at a time (perimeter
    concurrency above 1.5), every bead inside the part at the right flow (the nozzle that all
    but stands round a corner too), and faster than with couplings broken at the corners."""
    summary, narrow_s = block_programs
    assert summary["perimeter_concurrency"] >= 1.5
    assert summary["outside_share"] <= 0.001
    assert summary["overlap_max"] <= 0.03
    assert summary["flow_error_max"] <= 0.01
    assert summary["coverage_min"] >= 0.99
    assert summary["violations"] == {"deposit_retracted": 0, "over_prime": 0, "unbalanced_end": 0}
    assert summary["time_s"] < narrow_s - 1.0

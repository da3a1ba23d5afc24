"""Coupled perimeter pairs in real programs (planner/pairs.py): the platform turns while the head
moves and two nozzles lay two loops at once.

Each case slices a part through the CLI, reads the written program back and judges the curve
actually written (the deposition check of ``mnslice simulate --mesh``, which samples every move
that turns U), and compares the estimated time with the same part planned without coupled
passes (the straight perimeter plan the coupled one must beat).
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from mnslice.config import load_config
from mnslice.gcode.reader import read_program
from mnslice.analysis.timing import estimate
from mnslice.pipeline import slice_to_text
from mnslice.planner import plan as plan_module

from _paths import CONFIGS, MNSLICE, shared_model

LAYER = 0.4   # coarse layers keep the cases fast


def _cylinder(folder) -> tuple:
    """A 40 mm cylinder, 2 mm tall (five layers), made with trimesh."""
    import trimesh

    path = folder / "cylinder40.stl"
    mesh = trimesh.creation.cylinder(radius=20.0, height=2.0, sections=128)
    mesh.apply_translation([0.0, 0.0, 1.0])
    mesh.export(path)
    return path, "mm"


def _torus(folder) -> tuple:
    return shared_model("torus.STL"), "inch"


PARTS = {"cylinder": _cylinder, "torus": _torus}
CASES = [("cylinder", "linear2"), ("cylinder", "square4"),
         pytest.param(("torus", "linear2"), marks=pytest.mark.slow),
         pytest.param(("torus", "square4"), marks=pytest.mark.slow)]


@pytest.fixture(scope="module", params=CASES, ids=["cylinder-linear2", "cylinder-square4",
                                                   "torus-linear2", "torus-square4"])
def written(request, tmp_path_factory):
    """``(program, summary, straight_seconds, machine)`` of one part and preset."""
    part, preset = request.param
    folder = tmp_path_factory.mktemp(f"{part}_{preset}")
    mesh, units = PARTS[part](folder)
    out = folder / "part.gcode"
    subprocess.run([str(MNSLICE), str(mesh), "--config", str(CONFIGS / f"{preset}.toml"),
                    "--units", units, "--layer-height", str(LAYER), "-o", str(out), "-q"],
                   check=True, capture_output=True, text=True)
    run = subprocess.run([str(MNSLICE), "simulate", str(out), "--mesh", str(mesh), "--json",
                          "--config", str(CONFIGS / f"{preset}.toml")],
                         check=True, capture_output=True, text=True)
    cfg = load_config(CONFIGS / f"{preset}.toml", {"print": {"layer_height": LAYER}})
    with pytest.MonkeyPatch.context() as mp:       # the straight plan: no coupled pass
        mp.setattr(plan_module, "with_coupled_pairs", lambda passes, *a, **k: passes)
        straight_text, _, _ = slice_to_text(mesh, cfg, units=units)
    straight = folder / "straight.gcode"
    straight.write_text(straight_text)
    program = read_program(out)
    straight_s = estimate(read_program(straight), cfg.machine).total
    return program, json.loads(run.stdout), straight_s, cfg.machine


def test_the_written_deposits_stay_right(written):
    _, summary, _, _ = written
    assert summary["outside_share"] <= 0.001
    assert summary["overlap_max"] <= 0.03
    assert summary["flow_error_max"] <= 0.01
    assert summary["violations"] == {"deposit_retracted": 0, "over_prime": 0, "unbalanced_end": 0}
    assert summary["retract_balance_ok"]


def test_the_program_turns_the_platform_while_two_nozzles_deposit(written):
    program, _, _, _ = written
    mv = program.moves
    turning = mv.end[:, 3] != mv.start[:, 3]
    coordinated = turning & ((mv.e > 0).sum(axis=1) >= 2)
    assert coordinated.sum() >= 20
    # the F words of those moves are written with their decimals (tiny head moves)
    assert np.all(mv.feed[coordinated] > 0)


def test_the_platform_keeps_its_speed_on_coordinated_moves(written):
    """Timed by the project's estimator (the firmware's model), no coordinated move turns U
    faster than ``max_speed_u``."""
    program, _, _, machine = written
    mv = program.moves
    du = np.abs(mv.end[:, 3] - mv.start[:, 3])
    coordinated = (du > 0) & ((mv.e > 0).sum(axis=1) >= 2)
    seconds = estimate(program, machine).time[coordinated]
    assert np.all(du[coordinated] <= machine.max_speed_u * seconds * (1.0 + 1e-6) + 1e-9)


def test_perimeters_are_laid_concurrently(written):
    _, summary, _, _ = written
    assert summary["perimeter_concurrency"] > 1.3


def test_coupled_plan_is_not_slower_than_the_straight_one(written):
    _, summary, straight_s, _ = written
    assert summary["time_s"] <= straight_s + 1e-6


@pytest.mark.parametrize("turn_deg, head_mm, radius", [(40.0, 0.0, 20.0), (3.0, 15.0, 90.0),
                                                       (0.5, 60.0, 5.0), (90.0, 30.0, 60.0)])
def test_moves_that_turn_u_are_sampled_within_the_curve_tolerance(turn_deg, head_mm, radius):
    """The simulator's straight pieces of a move that turns U stay within CURVE_TOL of the
    nozzle's real path (X, Y, U linear in the move), measured at 200 points a piece."""
    from mnslice.frames import nozzle_part_positions
    from mnslice.analysis.simulate import CURVE_TOL, curve_pieces

    offs = np.array([[0.0, 0.0], [20.0, 0.0]])
    start = np.array([[radius, 0.0, 0.2, 10.0]])
    end = start + np.array([[0.0, head_mm, 0.0, turn_deg]])
    rid, pc, p1, qa, qb, seg, lens = curve_pieces(start, end, np.array([0]), offs)
    tau = np.linspace(0.0, 1.0, 201)
    for i in range(len(rid)):
        t = (i + tau) / pc[i]
        state = start + (end - start) * t[:, None]
        true = nozzle_part_positions(state[:, :2], state[:, 3], offs)      # (201, n, 2)
        chord = qa[i][None] + tau[:, None, None] * (qb[i] - qa[i])[None]
        assert np.hypot(*np.moveaxis(true - chord, -1, 0)).max() <= CURVE_TOL
    assert np.all(lens[0] >= np.hypot(*(qb[-1] - qa[0]).T) - 1e-9)

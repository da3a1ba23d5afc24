"""End to end: STL -> program -> read back, for one nozzle and for concentric infill."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mnslice.cli import main
from mnslice.config import load_config
from mnslice.features import Feature
from mnslice.analysis.check import deposition_check, load_part_mesh
from mnslice.gcode.reader import read_program
from mnslice.analysis.simulate import simulate
from mnslice.pipeline import slice_file
from mnslice.planner.firmware import config_g_lines, u_steps_per_degree

from _paths import CONFIGS, MODELS


def _check(path: Path, model: str):
    prog = read_program(path)
    sim = simulate(prog)
    chk = deposition_check(sim, load_part_mesh(MODELS / f"{model}.stl", prog.header.transform))
    return prog, sim, chk


def test_single_nozzle_cube(tmp_path):
    cfg = load_config(CONFIGS / "single.toml")
    out = tmp_path / "cube.gcode"
    res = slice_file(MODELS / "cube_10.stl", cfg, out)
    text = out.read_text()
    assert res.layers == 50
    assert text.count(";LAYER_CHANGE") == 50
    assert ";Z:10" in text and ";HEIGHT:0.2" in text and ";LAYER:49" in text
    for name in ("External perimeter", "Perimeter", "Internal infill", "Solid infill",
                 "Top solid infill", "Skirt/Brim"):
        assert f";TYPE:{name}" in text
    head = text.split("G21")[0]
    assert "; mnslice:nozzles = 1" in head and "; mnslice:offsets = 0,0" in head
    assert text.index("M83") < text.index(";LAYER_CHANGE")
    prog, sim, chk = _check(out, "cube_10")
    assert chk["outside_share"] == 0.0
    assert chk["coverage_min"] >= 0.97          # bottom and top solid layers
    assert chk["flow_error_max"] <= 0.005       # E per mm = w h / A within 0.5 %
    assert sim.retract_balance_ok
    # filament = deposited length x w h / A
    e_mm = cfg.print.line_width * 0.2 / (math.pi * (1.75 / 2) ** 2)
    assert sim.filament_mm[0] == pytest.approx(sim.deposited_mm[0] * e_mm, rel=0.005)
    assert res.stats["filament_mm"][0] == pytest.approx(sim.filament_mm[0], rel=1e-9)
    assert np.all(prog.moves.end[:, 3] == 0.0)  # one nozzle never turns the platform


def test_outer_perimeter_first_and_last(tmp_path):
    firsts = {}
    for flag in (False, True):
        cfg = load_config(CONFIGS / "single.toml",
                          {"print": {"external_perimeter_first": flag, "skirt_loops": 0}})
        out = tmp_path / f"o{flag}.gcode"
        slice_file(MODELS / "cube_10.stl", cfg, out, with_stats=False)
        body = out.read_text().split(";LAYER:5\n")[1]
        firsts[flag] = body.split(";TYPE:")[1].split("\n")[0]
    assert firsts == {False: "Perimeter", True: "External perimeter"}


@pytest.mark.parametrize("preset,model,strategy", [
    ("single", "ring", "fast"), ("linear2", "ring", "fast"), ("square4", "ring", "fast"),
    ("linear2", "square_50", "thesis"), ("square4", "square_50", "thesis")])
def test_concentric_infill(tmp_path, preset, model, strategy):
    """Concentric rings; the thesis plan lays n (linear) or 2 (polygon) rings at once. (The fast
    plan keeps them only where that is quicker: on these parts turning at every vertex is not.)"""
    cfg = load_config(CONFIGS / f"{preset}.toml",
                      {"print": {"infill_pattern": "concentric", "layer_height": 0.4,
                                 "first_layer_height": 0.4, "strategy": strategy}})
    out = tmp_path / f"{model}.gcode"
    slice_file(MODELS / f"{model}.stl", cfg, out, with_stats=False)
    prog, sim, chk = _check(out, model)
    assert chk["outside_share"] < 1e-4
    assert chk["coverage_min"] >= 0.97
    assert chk["overlap_max"] <= 0.05
    assert sim.retract_balance_ok
    d = sim.deposits
    infill = d.feature == Feature.INTERNAL_INFILL
    assert infill.any()
    if strategy == "thesis":  # rings laid at once
        pairs = np.unique(np.column_stack([d.move[infill], d.nozzle[infill]]), axis=0)
        _, per_move = np.unique(pairs[:, 0], return_counts=True)
        assert per_move.max() >= 2


def test_firmware_lines():
    cfg = load_config(CONFIGS / "square4.toml")
    text = "\n".join(config_g_lines(cfg))
    assert "M563 P0 D0:1:2:3" in text and "R1" in text and "M83" in text
    assert u_steps_per_degree(cfg) == pytest.approx(200 * 16 * 70 / 15 / 360)
    assert f"M92 U{200 * 16 * 70 / 15 / 360:.4f}" in text


def test_cli_firmware(capsys):
    assert main(["firmware", "--config", str(CONFIGS / "linear2.toml")]) == 0
    assert "M563 P0 D0:1" in capsys.readouterr().out


def test_cli_slice_preview_and_summary(tmp_path, capsys):
    out = tmp_path / "star.gcode"
    rc = main([str(MODELS / "star.stl"), "--config", str(CONFIGS / "linear2.toml"),
               "-o", str(out), "--layer-height", "0.4", "--infill-density", "15%", "--preview"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "layers: 13" in text and "filament per nozzle" in text and str(out) in text
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "; mnslice:nozzles = 2" in out.read_text()

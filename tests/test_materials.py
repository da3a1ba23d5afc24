"""Several materials (issue 15, thesis 5.2.6): parts that name their nozzle, each laid only by
its material's nozzle group; read back from the written programs."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from _paths import MNSLICE
from mnslice.analysis.materialcheck import outside_by_nozzle
from mnslice.analysis.simulate import simulate
from mnslice.analysis.timing import estimate
from mnslice.config import config_from_dict, load_config
from mnslice.gcode.reader import read_program
from mnslice.materials import load_material_sources, materials_program
from mnslice.slicer.layers import section_polygons

MATERIALS = ["PLA", "PLA", "TPU", "TPU"]
ONE_EACH = ["PLA", "X1", "TPU", "X2"]     # the same head, each material one nozzle


def _star(r_out: float, r_in: float, h: float, k: int = 5):
    import manifold3d as m3

    a = np.pi / 2 + np.arange(2 * k) * np.pi / k
    r = np.where(np.arange(2 * k) % 2 == 0, r_out, r_in)
    return m3.Manifold.extrude(m3.CrossSection([np.column_stack([r * np.cos(a), r * np.sin(a)])]), h)


def _inlay(tmp_path, height: float):
    """A 60 mm disc with an inlaid 30 mm star, ``height`` mm thick: (disc minus star, star)."""
    import manifold3d as m3
    import trimesh

    star = _star(15.0, 6.0, height)
    paths = []
    for name, man in (("disc", m3.Manifold.cylinder(height, 30.0, 30.0, 128) - star), ("star", star)):
        mesh = man.to_mesh()
        path = tmp_path / f"{name}.stl"
        trimesh.Trimesh(mesh.vert_properties[:, :3], mesh.tri_verts).export(path)
        paths.append(path)
    return paths


def _cfg(materials):
    data = load_config("square4").model_dump()
    data["head"]["materials"] = materials
    return config_from_dict(data)


def _program(paths, cfg):
    sources = load_material_sources([(paths[0], 0), (paths[1], 2)], cfg)
    res = materials_program(sources, cfg)
    prog = read_program("m.gcode", text=res.text)
    return res, prog, sources


def _sections(prog, sources):
    heights = np.array([z - h / 2.0 for _, z, h in prog.layers])
    return [section_polygons(s.source.part, heights) for s in sources]


def test_each_nozzle_lays_only_its_own_material(tmp_path):
    paths = _inlay(tmp_path, 1.6)
    cfg = _cfg(MATERIALS)
    res, prog, sources = _program(paths, cfg)
    assert prog.header.materials == tuple(MATERIALS) or list(prog.header.materials) == MATERIALS
    disc, star = _sections(prog, sources)
    sim = simulate(prog)
    assert not sim.violations
    own = outside_by_nozzle(sim, {0: disc, 1: disc, 2: star, 3: star})
    assert own[0] == 0.0 and own[2] == 0.0          # nozzle 1 lays the disc, nozzle 3 the star
    for k in (1, 3):                                 # the group's second nozzle, where it lays
        assert np.isnan(own[k]) or own[k] == 0.0
    swapped = outside_by_nozzle(sim, {0: star, 2: disc})
    assert swapped[0] > 0.9 and swapped[2] > 0.9     # and not the other material's
    assert sim.deposited_mm[2] > 0.1 * sim.deposited_mm[0]


def test_material_index_beyond_the_head_and_bad_nozzles_are_one_line(tmp_path):
    paths = _inlay(tmp_path, 0.6)
    for spec, why in ((f"{paths[1]}@5", "nozzle 5 is beyond the head's 4 nozzles"),
                      (f"{paths[1]}@0", "@0 is not a nozzle number"),
                      (f"{paths[1]}@x", "@x is not a nozzle number")):
        out = tmp_path / "bad.gcode"
        r = subprocess.run([str(MNSLICE), "plate", f"{paths[0]}@1", spec, "--config", "square4",
                            "-o", str(out)], capture_output=True, text=True)
        assert r.returncode == 2, r.stderr
        assert r.stderr.strip().count("\n") == 0 and r.stderr.startswith("error: ") and why in r.stderr
        assert not out.exists()
    r = subprocess.run([str(MNSLICE), "plate", f"{paths[0]}@1", f"{paths[1]}@3", "--copies", "2",
                        "--config", "square4", "-o", str(tmp_path / "c.gcode")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: --copies: not with parts")


@pytest.mark.slow
def test_two_material_inlay_beats_one_nozzle_per_material(tmp_path):
    """<= 0.8x the time of each material laid by one nozzle (the same head and settings)."""
    paths = _inlay(tmp_path, 3.0)
    times = {}
    for key, mats in (("groups", MATERIALS), ("one_each", ONE_EACH)):
        cfg = _cfg(mats)
        res, prog, sources = _program(paths, cfg)
        disc, star = _sections(prog, sources)
        sim = simulate(prog)
        own = outside_by_nozzle(sim, {0: disc, 1: disc, 2: star, 3: star})
        assert all(np.isnan(v) or v == 0.0 for v in own.values()), own
        times[key] = float(estimate(prog, cfg.machine).time.sum())
    assert times["groups"] <= 0.8 * times["one_each"], times

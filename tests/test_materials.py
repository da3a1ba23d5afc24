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


def _cfg(materials, joint: bool = True):
    data = load_config("square4").model_dump()
    data["head"]["materials"] = materials
    data["print"]["joint_materials"] = joint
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
    paths = _inlay(tmp_path, 1.2)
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
    r = subprocess.run([str(MNSLICE), "plate", f"{paths[0]}@1", f"{paths[1]}@3", "--copies", "auto",
                        "--config", "square4", "-o", str(tmp_path / "c.gcode")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: --copies auto: not with parts")
    assert r.stderr.count("\n") == 1 and not (tmp_path / "c.gcode").exists()
    r = subprocess.run([str(MNSLICE), "plate", f"{paths[0]}@1", f"{paths[1]}@3", "--copies", "9",
                        "--config", "square4", "-o", str(tmp_path / "c.gcode")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: 9 copies of the 2 parts do not fit")
    assert r.stderr.count("\n") == 1 and not (tmp_path / "c.gcode").exists()
    r = subprocess.run([str(MNSLICE), "batch", f"{paths[0]}@1:2", "-c", "square4", "--out",
                        str(tmp_path / "b"), "--plates", "-q"], capture_output=True, text=True)
    assert r.returncode == 2 and "parts that name their nozzle (PART@N)" in r.stderr
    assert r.stderr.count("\n") == 1 and not (tmp_path / "b").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text('[print]\njoint_materials = "yes"\n')
    r = subprocess.run([str(MNSLICE), "plate", f"{paths[0]}@1", f"{paths[1]}@3", "--config", str(bad),
                        "-o", str(tmp_path / "j.gcode")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: ") and r.stderr.count("\n") == 1
    assert "print.joint_materials" in r.stderr and not (tmp_path / "j.gcode").exists()


def test_simulate_checks_each_nozzle_against_its_own_volume(tmp_path):
    import json

    paths = _inlay(tmp_path, 0.6)
    cfg = tmp_path / "m.toml"
    cfg.write_text('[head]\nlayout = "polygon"\nnozzles = 4\nside = 20.0\n'
                   'materials = ["PLA", "PLA", "TPU", "TPU"]\n')
    out = tmp_path / "m.gcode"
    r = subprocess.run([str(MNSLICE), "plate", f"{paths[0]}@2", f"{paths[1]}@4", "--config", str(cfg),
                        "-o", str(out), "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(MNSLICE), "simulate", str(out), "--mesh", str(paths[0]), "--mesh",
                        str(paths[1]), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["outside_share"] == 0.0
    laid = [v for v in got["outside_by_nozzle"] if v is not None]   # None: lays nothing
    assert len(got["outside_by_nozzle"]) == 4 and len(laid) >= 2 and all(v == 0.0 for v in laid)
    assert "; mnslice:part_nozzles = 2 4" in out.read_text()


def _both_at_once(prog) -> int:
    """Moves on which a nozzle of each material (1-2 PLA, 3-4 TPU) deposits."""
    e = prog.moves.e
    return int(((e[:, :2] > 0).any(axis=1) & (e[:, 2:] > 0).any(axis=1)).sum())


def test_joint_layers_lay_both_materials_at_once(tmp_path):
    """The groups' infill by joint passes where faster: both materials' nozzles deposit on the
    same moves, each still only inside its own volume, faster than the groups one after
    another, coverage and flow as good."""
    from mnslice.analysis.platecheck import plate_check

    paths = _inlay(tmp_path, 0.6)
    got = {}
    for joint in (False, True):
        cfg = _cfg(MATERIALS, joint)
        res, prog, sources = _program(paths, cfg)
        sim = simulate(prog)
        chk = plate_check(sim, paths)
        got[joint] = (float(estimate(prog, cfg.machine).time.sum()), _both_at_once(prog), chk, sim)
    (t_seq, both_seq, chk_seq, _), (t_joint, both_joint, chk, sim) = got[False], got[True]
    assert both_seq == 0 and both_joint > 100, (both_seq, both_joint)
    assert t_joint < 0.97 * t_seq, (t_joint, t_seq)
    assert chk["outside_by_nozzle"] == [0.0, 0.0, 0.0, 0.0]
    assert not sim.violations and chk["flow_error_max"] < 0.01
    for part, before in zip(chk["parts"], chk_seq["parts"]):
        assert part["coverage_min"] >= before["coverage_min"] - 0.005, (part, before)


def test_copies_of_a_material_set_keep_their_nozzles(tmp_path):
    """``plate A@1 B@3 --copies 2``: the set twice, side by side, each copy's disc by the PLA
    nozzles and its star by the TPU ones (read back against each copy's own volumes)."""
    import json

    paths = _inlay(tmp_path, 0.4)
    out = tmp_path / "c.gcode"
    cfg = tmp_path / "m.toml"
    cfg.write_text('[head]\nlayout = "polygon"\nnozzles = 4\nside = 20.0\n'
                   'materials = ["PLA", "PLA", "TPU", "TPU"]\n')
    r = subprocess.run([str(MNSLICE), "plate", f"{paths[0]}@1", f"{paths[1]}@3", "--copies", "2",
                        "--scale", "0.5", "--config", str(cfg), "-o", str(out), "-q"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    prog = read_program(out)
    names = [name for name, _ in prog.header.parts]
    assert names == ["disc.stl", "star.stl", "disc.stl", "star.stl"]
    shifts = np.array([tf[:2, 3] for _, tf in prog.header.parts])
    assert np.allclose(shifts[0], shifts[1]) and np.allclose(shifts[2], shifts[3])
    assert np.hypot(*(shifts[2] - shifts[0])) >= 30.0 + 3.0 - 1e-6     # disc + copy_gap apart
    assert prog.header.extra["part_nozzles"] == "1 3 1 3"
    r = subprocess.run([str(MNSLICE), "simulate", str(out), "--mesh", str(paths[0]), "--mesh",
                        str(paths[1]), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    own = got["outside_by_nozzle"]                     # None: a nozzle that lays nothing
    assert own[0] == 0.0 and own[2] == 0.0 and all(v in (None, 0.0) for v in own)
    assert got["outside_share"] == 0.0
    assert all(p["coverage_min"] > 0.97 for p in got["parts_check"])
    assert got["touching"] == [[1, 2], [2, 1], [3, 4], [4, 3]]      # each star in its own disc


@pytest.mark.slow
def test_two_material_inlay_beats_one_nozzle_per_material(tmp_path):
    """<= 0.8x the time of each material laid by one nozzle (the same head and settings)."""
    paths = _inlay(tmp_path, 3.0)
    times = {}
    for key, mats in (("groups", MATERIALS), ("one_each", ONE_EACH)):
        cfg = _cfg(mats, joint=key == "groups")
        res, prog, sources = _program(paths, cfg)
        disc, star = _sections(prog, sources)
        sim = simulate(prog)
        own = outside_by_nozzle(sim, {0: disc, 1: disc, 2: star, 3: star})
        assert all(np.isnan(v) or v == 0.0 for v in own.values()), own
        times[key] = float(estimate(prog, cfg.machine).time.sum())
    assert times["groups"] <= 0.8 * times["one_each"], times


def _mesh_xml(oid: int, v: np.ndarray, f: np.ndarray, name: str) -> str:
    verts = "".join(f'<vertex x="{a:.6f}" y="{b:.6f}" z="{c:.6f}"/>' for a, b, c in v)
    tris = "".join(f'<triangle v1="{a}" v2="{b}" v3="{c}"/>' for a, b, c in f)
    return (f'<object id="{oid}" name="{name}" type="model"><mesh><vertices>{verts}</vertices>'
            f'<triangles>{tris}</triangles></mesh></object>')


def _model(resources: str, items: str) -> str:
    return ('<?xml version="1.0" encoding="UTF-8"?><model unit="millimeter" '
            'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">'
            f'<resources>{resources}</resources><build>{items}</build></model>')


def _write_3mf(path, model: str, config_name: str, config: str) -> None:
    import zipfile

    with zipfile.ZipFile(path, "w") as z:
        z.writestr("3D/3dmodel.model", model)
        z.writestr(config_name, config)


def _meshes(paths):
    import trimesh

    return [trimesh.load(p) for p in paths]


def test_prusaslicer_3mf_volumes_name_their_extruders(tmp_path):
    """One object, two volumes (triangle ranges), the star's volume on extruder 3."""
    from mnslice.materials import PRUSA_CONFIG

    disc, star = _meshes(_inlay(tmp_path, 0.8))
    v = np.vstack([disc.vertices, star.vertices])
    f = np.vstack([disc.faces, star.faces + len(disc.vertices)])
    nd = len(disc.faces)
    config = ('<?xml version="1.0" encoding="UTF-8"?><config><object id="1" instances_count="1">'
              '<metadata type="object" key="extruder" value="1"/>'
              f'<volume firstid="0" lastid="{nd - 1}"><metadata type="volume" key="extruder" value="1"/></volume>'
              f'<volume firstid="{nd}" lastid="{len(f) - 1}"><metadata type="volume" key="extruder" value="3"/>'
              '</volume></object></config>')
    path = tmp_path / "inlay.3mf"
    _write_3mf(path, _model(_mesh_xml(1, v, f, "inlay"), '<item objectid="1" transform="1 0 0 0 1 0 0 0 1 50 40 0"/>'),
               PRUSA_CONFIG, config)
    cfg = _cfg(MATERIALS)
    sources = load_material_sources([(path, None)], cfg)
    assert [s.nozzle for s in sources] == [0, 2]
    out = tmp_path / "inlay.gcode"     # the CLI, no [head] materials: nozzles 1 and 3 alone
    r = subprocess.run([str(MNSLICE), "plate", str(path), "--config", "square4", "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    prog = read_program(out)
    disc_s, star_s = _sections(prog, sources)
    sim = simulate(prog)
    own = outside_by_nozzle(sim, {0: disc_s, 2: star_s})
    assert own == {0: 0.0, 1: own[1], 2: 0.0, 3: own[3]} and np.isnan(own[1]) and np.isnan(own[3])
    assert abs(star_s[0].centroid.x) < 0.5 and abs(star_s[0].centroid.y) < 1.0   # placed together


def test_orca_3mf_parts_name_their_extruders(tmp_path):
    """An object of two component parts (model_settings.config ``part`` ids), part 2 on 4."""
    from mnslice.materials import ORCA_CONFIG, threemf_volumes

    disc, star = _meshes(_inlay(tmp_path, 0.8))
    res = (_mesh_xml(1, disc.vertices, disc.faces, "disc") + _mesh_xml(2, star.vertices, star.faces, "star")
           + '<object id="3" name="inlay" type="model"><components><component objectid="1"/>'
             '<component objectid="2" transform="1 0 0 0 1 0 0 0 1 0 0 0"/></components></object>')
    config = ('<?xml version="1.0" encoding="UTF-8"?><config><object id="3">'
              '<metadata key="extruder" value="1"/><part id="1" subtype="normal_part"/>'
              '<part id="2" subtype="normal_part"><metadata key="extruder" value="4"/></part>'
              '</object></config>')
    path = tmp_path / "orca.3mf"
    _write_3mf(path, _model(res, '<item objectid="3"/>'), ORCA_CONFIG, config)
    vols = threemf_volumes(path)
    assert [e for *_, e in vols] == [0, 3]
    assert len(vols[1][2]) == len(star.faces)


def _laid_by_group(passes, offsets) -> dict:
    """Per group (nozzles 1-2: 0, 3-4: 1) the part-frame bead lines of the passes' spans."""
    import shapely

    from mnslice.frames import rotate

    laid = {0: [], 1: []}
    for p in passes:
        for k, a0, a1 in p.spans:
            shift = rotate(offsets[int(k)], -p.u)
            laid[0 if k < 2 else 1].append(shapely.LineString([p.origin + a0 * p.direction + shift,
                                                               p.origin + a1 * p.direction + shift]))
    return laid


def test_joint_bands_tile_each_groups_lines_and_keep_each_nozzle_in_its_area():
    """square4's sides (1 2) and (3 4) are parallel: every joint band puts each pair's tracks a
    whole number of lines apart; groups of unequal size have none. The joint passes of a disc
    and its inlaid star lay every piece of each group's raster once, by a nozzle of its own
    group, inside its own area, several pieces to a pass."""
    import shapely

    from mnslice.features import Feature
    from mnslice.planner.groups import joint_band_passes, joint_bands, joint_fill_passes
    from mnslice.planner.plan import _raster, raster_y0, make_head

    cfg = _cfg(MATERIALS)
    head = make_head(cfg)
    s = cfg.print.line_width
    bands = joint_bands(head, [(0, 1), (2, 3)], s, 0.0, 0.0)
    assert len(bands) >= 10
    for b in bands:
        for mem, rank in b.groups:
            lat = b.lateral[mem] - b.lateral[mem[0]]
            assert np.allclose(lat, rank * s, atol=1e-6) and rank[1] == b.g and b.m == 2
    assert joint_bands(head, [(0, 1, 2), (3,)], s, 0.0, 0.0) == []

    a = np.pi / 2 + np.arange(10) * np.pi / 5
    r = np.where(np.arange(10) % 2 == 0, 15.0, 6.0)
    star = shapely.Polygon(np.column_stack([r * np.cos(a), r * np.sin(a)])).buffer(-1.0, join_style="mitre")
    disc = shapely.Point(0, 0).buffer(29.0, 128).difference(star.buffer(2.0, join_style="mitre"))
    areas = [shapely.MultiPolygon([disc]), shapely.MultiPolygon([star])]
    y0 = raster_y0(areas[0], 0.0, s, True)
    for b in bands[::4]:
        ref = b.lateral[b.groups[0][0][0]]
        rasters = [_raster(area, 0.0, s, y0 + b.lateral[mem[0]] - ref, s, True)
                   for area, (mem, _) in zip(areas, b.groups)]
        passes = joint_band_passes(b, rasters, Feature.SOLID_INFILL, 40.0, True)
        laid = _laid_by_group(passes, head.offsets)
        for g, (area, raster) in enumerate(zip(areas, rasters)):
            lines = shapely.union_all(laid[g])
            assert lines.difference(area.buffer(1e-6)).length < 1e-6       # inside its own area
            own = sum(ln.length for ln in laid[g])
            assert abs(own - lines.length) < 1e-6                           # no line laid twice
            assert abs(own - float(np.diff(raster.ends, axis=1).sum())) < 1e-6   # every piece
        assert len(passes) < 0.7 * (len(laid[0]) + len(laid[1]))           # pieces share passes
    best = joint_fill_passes(areas, [(0, 1), (2, 3)], Feature.SOLID_INFILL, 0.0, s, True, head,
                             cfg, 40.0, 0.0)
    laid = _laid_by_group(best, head.offsets)
    assert laid[0] and laid[1]
    for g, area in enumerate(areas):
        assert shapely.union_all(laid[g]).difference(area.buffer(1e-6)).length < 1e-6

"""Issue 10's deposition targets on the layers of the real-part study that broke them, read back
from the written programs: coverage no lower than the one-nozzle twin's minus 0.5 points,
overlap at most 3 %, nothing outside the part.

- counter x0.6, layer 8 (z 1.8): five pegs whose sparse interiors (1.5 mm across) the square4
  band's raster (spacing 8.944 / 4 = 2.236 mm) misses while the wanted one (2.25 mm) reaches two;
  the layer had no ``Internal infill`` and read back as a solid layer at 79 % coverage.
- bolt, layer 0, square4: a band whose other nozzles miss the small section laid it with
  nozzle 1 alone at the band's 0.447 mm (overlap 3.40 %); now at the wanted 0.45 mm (3.00 %,
  the one-nozzle program's own overlap there, which the bound allows).
- bolt, layers 0 and 2, triangle3: its equally spaced bands lay solid lines 0.4545 mm apart
  (coverage 1.1 points short); now tiling bands at 0.449 mm.
"""

from __future__ import annotations

import math

import pytest

from mnslice.analysis.check import deposition_check
from mnslice.features import Feature
from mnslice.analysis.simulate import simulate
from mnslice.config import load_config, one_nozzle_config
from mnslice.gcode.reader import read_program
from mnslice.pipeline import program_info, write_toolpaths
from mnslice.planner.choose import LayerChooser
from mnslice.slicer.layers import slice_part
from mnslice.slicer.mesh import load_part
from mnslice.slicer.regions import make_regions

from _paths import CONFIGS, shared_model

CASES = [  # mesh, scale, layers, preset
    ("counter.unitsmm.STL", 0.6, (8, 12), "square4"),
    ("bolt_25x8_socket.stl", 1.0, (0, 2), "square4"),
    ("bolt_25x8_socket.stl", 1.0, (0, 2), "triangle3"),
]


def _check(mesh, scale: float, layers: tuple[int, ...], cfg) -> dict:
    """The deposition check of a program of just ``layers`` (each as the pipeline chooses it)."""
    part = load_part(mesh, units="mm", scale=scale, rotate_deg=0.0, machine=cfg.machine)
    sliced = slice_part(part, cfg.print)
    chooser = LayerChooser(cfg)
    toolpaths = [chooser.choose(make_regions(sliced, cfg.print, i, i + 1)[0]).toolpath for i in layers]
    text = write_toolpaths(toolpaths, cfg, program_info(mesh, part, "mm", scale, 0.0))
    program = read_program(mesh.name + ".gcode", text=text)
    return deposition_check(simulate(program), mesh)


@pytest.mark.parametrize("name, scale, layers, preset", CASES, ids=[f"{c[0].split('.')[0]}-{c[3]}" for c in CASES])
def test_solid_layers_meet_the_one_nozzle_coverage_and_the_overlap_target(name, scale, layers, preset):
    mesh = shared_model(name)
    cfg = load_config(CONFIGS / f"{preset}.toml")
    multi = _check(mesh, scale, layers, cfg)
    single = _check(mesh, scale, layers, one_nozzle_config(cfg))
    assert [r["solid"] for r in multi["per_layer"]] == [r["solid"] for r in single["per_layer"]]
    for m, s in zip(multi["per_layer"], single["per_layer"]):
        if m["solid"]:
            assert m["coverage"] >= s["coverage"] - 0.005, (m["layer"], m["coverage"], s["coverage"])
            assert m["overlap"] <= max(0.03, s["overlap"] + 1e-6), (m["layer"], m["overlap"])
    assert multi["outside_share"] <= 0.001
    assert multi["flow_error_max"] <= 0.01


@pytest.mark.parametrize("preset", ["single", "square4"])
def test_bolt_solid_layers_are_97_percent_covered(preset):
    """Issue 14: coverage >= 0.97 on every solid layer of the shared bolt (0.962-0.965 before),
    overlap <= 3 %: solid line pieces that hug an edge (half on the perimeter bead) are left
    out, and the strips solid lines leave are gap filled (``planner.solidgaps``)."""
    mesh = shared_model("bolt_25x8_socket.stl")
    cfg = load_config(CONFIGS / f"{preset}.toml")
    chk = _check(mesh, 1.0, (0, 1, 2, 30, 31, 152, 153, 154), cfg)   # its solid layers
    solid = [r for r in chk["per_layer"] if r["solid"]]
    assert len(solid) == 8
    assert min(r["coverage"] for r in solid) >= 0.97, [round(r["coverage"], 4) for r in solid]
    assert max(r["overlap"] for r in solid) <= 0.03
    assert chk["outside_share"] <= 0.001 and chk["flow_error_max"] <= 0.01


def test_solid_gap_fill_covers_the_strip_a_raster_leaves():
    """A 20 x 10.2 mm plate with a 6 x 3 mm slot: the solid raster (0.45 mm lines along X)
    leaves strips along the slot's flat sides; `planner.solidgaps` lays them as Gap fill of
    the strip's width, nothing outside the area."""
    import shapely

    from mnslice.config import load_config as _load
    from mnslice.planner.plan import _fill_area_passes, make_head
    from mnslice.planner.solidgaps import pass_beads, solid_gap_passes, uncovered

    cfg = one_nozzle_config(_load(CONFIGS / "single.toml"))
    w = cfg.print.line_width
    area = shapely.box(-10, -5.1, 10, 5.1).difference(shapely.box(-3, -1.37, 3, 1.63))
    head = make_head(cfg)
    lines = _fill_area_passes(area, Feature.SOLID_INFILL, 0.0, w, True, head, cfg, 3, 40.0, 0.0)
    left = uncovered(area, lines, head.offsets, w)
    gaps = solid_gap_passes(area, lines, head.offsets, w, 0.0, 20.0, None)
    assert left.area > 1.0 and gaps
    assert {p.feature for p in gaps} == {Feature.GAP_FILL}
    segs = pass_beads(gaps, head.offsets)
    widths = [p.width for p in gaps]
    beads = shapely.union_all(shapely.buffer(shapely.linestrings(segs), [wd / 2 for wd in widths],
                                             cap_style="flat"))
    assert min(widths) >= w / 4 - 1e-9 and max(widths) <= 2 * w + 1e-9
    assert beads.difference(area.buffer(0.02)).area < 0.01           # inside the area
    assert left.difference(beads).area < 0.5 * left.area            # most of the strips laid

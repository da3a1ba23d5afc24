"""Tiling bands (``planner.head.tiling_bands``): directions where a polygon head's tracks lie a
whole number of lines apart at (nearly) the wanted spacing, though not equally spaced; the
band's passes lay every line of an area once, each nozzle on its line."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from mnslice.config import load_config
from mnslice.features import Feature
from mnslice.frames import track_offsets
from mnslice.planner.head import Head, tiling_bands
from mnslice.planner.infill import band_passes, band_tiling
from mnslice.planner.plan import SOLID_TILING_TOL, InfillGeometry, _band_for, _raster

from _paths import CONFIGS


def _head(preset: str) -> Head:
    cfg = load_config(CONFIGS / f"{preset}.toml")
    return Head(cfg.head.offset_array(), cfg.head.layout)


@pytest.mark.parametrize("preset", ["triangle3", "square4"])
def test_tiling_bands_lay_every_line_once_on_its_line(preset):
    head = _head(preset)
    bands = tiling_bands(head, 0.45, SOLID_TILING_TOL)
    assert len(bands) >= 2
    area = shapely.box(0.0, 0.0, 70.0, 50.0)
    for band, s in bands:
        assert abs(s / 0.45 - 1.0) <= SOLID_TILING_TOL
        rank, g, _ = band_tiling(band, s)
        assert len(set(rank.tolist())) == head.n and g >= 1
        for angle in (0.0, 90.0):
            raster = _raster(area, angle, s, s / 2.0, 0.45, True)
            placed, u = _band_for(head, InfillGeometry(band, s), angle, 0.0)
            passes = band_passes(raster, placed, u, Feature.SOLID_INFILL, 40.0, True)
            t = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
            nrm = np.array([-t[1], t[0]])
            lat, _ = track_offsets(head.offsets, u, t)
            lines = []
            for p in passes:
                for k, a, b in p.spans:
                    y = float(p.origin @ nrm) + lat[int(k)]
                    i = (y - raster.y0) / s
                    assert abs(i - round(i)) * s < 2e-4  # the nozzle's track is on a line
                    lines.append(round(i))
            assert sorted(lines) == sorted(raster.line.tolist())  # each line once
            assert len({int(k) for p in passes for k in p.spans[:, 0]}) == head.n


def test_triangle3_solid_candidates_leave_no_gaps():
    """triangle3's equally spaced bands lay 10 / 22 = 0.4545 mm apart (1 % gaps in solid
    areas); its solid candidates are the tiling bands, within 0.3 % of 0.45 and not wider."""
    from mnslice.planner.plan import infill_candidates

    head = _head("triangle3")
    solid = infill_candidates(head, 0.45, 0, True, "fast")
    assert solid and all(0.45 * (1 - SOLID_TILING_TOL) <= g.spacing <= 0.45 * 1.001 for g in solid)
    sparse = infill_candidates(head, 0.45, 0, False, "fast")
    assert any(g.spacing > 0.454 for g in sparse)

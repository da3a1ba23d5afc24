"""Several materials: does each nozzle lay only its own material's region (read back)?

For every nozzle, the share of its bead length (skirt, brim and support left out, as the
deposition check does) that lies farther than ``tol`` outside the section of the volume(s) it
is meant to lay, layer by layer.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from .check import _EXCLUDED


def outside_by_nozzle(sim, regions: dict[int, list], tol: float = 0.1) -> dict[int, float]:
    """``{nozzle (0-based): outside share}`` of ``sim`` (a ``Simulation``); ``regions`` maps
    each nozzle to its material's section per program layer (a list as long as
    ``sim.program.layers``). A nozzle that lays nothing has share ``nan``; a nozzle that lays
    something and is not in ``regions`` counts all of it as outside."""
    prog, dep = sim.program, sim.deposits
    names = prog.feature_names
    keep = ~np.isin(dep.feature, [names.index(f) for f in _EXCLUDED if f in names])
    out = {}
    for k in range(int(prog.header.nozzles)):
        mine = keep & (dep.nozzle == k)
        total = float(dep.length[mine].sum())
        if total == 0.0:
            out[k] = math.nan
            continue
        if k not in regions:
            out[k] = 1.0
            continue
        outside = 0.0
        for li in np.unique(dep.layer[mine]).tolist():
            sel = mine & (dep.layer == li)
            segs = shapely.linestrings(np.stack([dep.a[sel], dep.b[sel]], axis=1))
            region = regions[k][li]
            inside = 0.0
            if not region.is_empty:
                grown = shapely.buffer(region, tol)
                shapely.prepare(grown)
                inside = float(shapely.length(shapely.intersection(segs, grown)).sum())
            outside += max(float(dep.length[sel].sum()) - inside, 0.0)
        out[k] = outside / total
    return out


__all__ = ["outside_by_nozzle"]

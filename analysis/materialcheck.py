"""Several materials: does each nozzle lay only its own material's region (read back)?

For every nozzle, the share of its bead length (skirt, brim and support left out, as the
deposition check does) that lies farther than ``tol`` outside the section of the volume(s) it
is meant to lay, layer by layer.
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from .check import EXCLUDED_FEATURES


def outside_by_nozzle(sim, regions: dict[int, list], tol: float = 0.1) -> dict[int, float]:
    """``{nozzle (0-based): outside share}`` of ``sim`` (a ``Simulation``); ``regions`` maps
    each nozzle to its material's section per program layer (a list as long as
    ``sim.program.layers``). A nozzle that lays nothing has share ``nan``; a nozzle that lays
    something and is not in ``regions`` counts all of it as outside."""
    prog, dep = sim.program, sim.deposits
    names = prog.feature_names
    keep = ~np.isin(dep.feature, [names.index(f) for f in EXCLUDED_FEATURES if f in names])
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


def nozzle_regions(header, part_regions: list) -> dict[int, list] | None:
    """Each nozzle's material section per layer from a plate's ``part_regions`` (per part, per
    layer) and the header's ``; mnslice:part_nozzles`` (the nozzle each part names; its group:
    the nozzles of its ``materials`` name); None when the header names no part nozzles."""
    named = header.extra.get("part_nozzles") if header.extra else None
    if not named:
        return None
    nozzles = [int(v) - 1 for v in named.split()]
    mats = header.materials
    out: dict[int, list] = {}
    for k_part, regs in zip(nozzles, part_regions):
        group = [k for k in range(int(header.nozzles))
                 if (k == k_part if mats is None else mats[k] == mats[k_part])]
        for k in group:
            out[k] = regs if k not in out else [shapely.union(a, b) for a, b in zip(out[k], regs)]
    return out


__all__ = ["nozzle_regions", "outside_by_nozzle"]

"""Deposition check of a plate (contract 2's ``; mnslice:part`` lines): each part's mesh in the
shared part frame, the whole plate checked against the union of the parts' sections, each
part's coverage against its own section, and no part's beads touching another part.

Meshes are given one per distinct source: a source ``NAME`` is the mesh file of that name, a
source ``FILE.3mf:OBJECT`` one object of the 3MF ``FILE.3mf``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import shapely

from mnslice.errors import GcodeError
from mnslice.slicer.layers import section_polygons
from mnslice.tolerances import GEOS_GRID

from .check import PartMesh, bead_lines, EXCLUDED_FEATURES, deposition_check, load_part_mesh
from .materialcheck import nozzle_regions, outside_by_nozzle


def _source_meshes(sources: list[str], meshes: list[Path]) -> dict[str, tuple]:
    """``{source: (vertices, faces)}`` in mesh coordinates, each source matched to one file."""
    from mnslice.plates import threemf_nodes, contract_name

    files = {contract_name(p.name): p for p in meshes}
    wanted = {s.split(":", 1)[0] for s in sources}
    unused = sorted(set(files) - wanted)
    if unused:
        raise GcodeError(f"--mesh: {unused[0]} is no part of this plate (its parts: "
                         f"{', '.join(sorted(wanted))})")
    out = {}
    for s in dict.fromkeys(sources):
        file, _, obj = s.partition(":")
        if file not in files:
            raise GcodeError(f"--mesh: no mesh given for the plate's part {s}")
        if not obj:
            out[s] = files[file]
            continue
        found = [(v, f, T) for name, T, v, f in threemf_nodes(files[file]) if name == obj]
        if not found:
            raise GcodeError(f"--mesh: {file} has no object {obj}")
        out[s] = found[0][:2]
    return out


def part_meshes(program, meshes) -> list[PartMesh]:
    """Each plate part's mesh in the part frame, in part order."""
    meshes = [Path(m) for m in (meshes if isinstance(meshes, (list, tuple)) else [meshes])]
    parts = program.header.parts
    src = _source_meshes([name for name, _ in parts], meshes)
    out = []
    for name, tf in parts:
        got = src[name]
        if isinstance(got, Path):
            out.append(load_part_mesh(got, tf))
        else:
            v, f = got
            out.append(PartMesh(v @ tf[:, :3].T + tf[:, 3], f))
    return out


def _subset(sim, keep: np.ndarray):
    d = sim.deposits
    dep = replace(d, **{k: getattr(d, k)[keep] for k in ("a", "b", "z", "nozzle", "move", "layer",
                                                         "feature", "e")})
    return replace(sim, deposits=dep)


def plate_check(sim, meshes, tol: float = 0.1) -> dict:
    """The whole plate's :func:`~mnslice.analysis.check.deposition_check` figures, and
    ``parts``: per part ``{source, coverage_min, overlap_max, outside_mm}`` (its deposits: those
    nearest to its section), ``touching``: pairs ``[i, j]`` (1-based) where part ``i``'s beads
    reach part ``j``'s section, ``min_distance_mm`` between two parts' sections."""
    prog = sim.program
    heights = np.array([z - h / 2.0 for _, z, h in prog.layers], float)
    regions = [section_polygons(m, heights) if len(heights) else [] for m in part_meshes(prog, meshes)]
    union = [shapely.union_all([r[i] for r in regions]) for i in range(len(heights))]
    whole = deposition_check(sim, union, tol)
    dep = sim.deposits
    names = prog.feature_names
    excl = np.isin(dep.feature, [names.index(f) for f in EXCLUDED_FEATURES if f in names])
    mid = shapely.points((dep.a + dep.b) / 2.0)
    dist = np.full((len(regions), len(mid)), np.inf)
    for i, reg in enumerate(regions):
        for li in range(len(heights)):
            sel = np.flatnonzero(dep.layer == li)
            if len(sel) and not reg[li].is_empty:
                dist[i, sel] = shapely.distance(reg[li], mid[sel])
    owner = np.argmin(dist, axis=0) if len(regions) else np.zeros(len(mid), int)
    w = float(prog.header.line_width)
    per_part, touching = [], []
    min_gap = math.inf
    for i, reg in enumerate(regions):
        mine = (owner == i) & ~excl
        chk = deposition_check(_subset(sim, mine | excl), reg, tol)
        per_part.append({"source": prog.header.parts[i][0], "coverage_min": chk["coverage_min"],
                         "overlap_max": chk["overlap_max"], "outside_mm": chk["outside_mm"]})
        for li in range(len(heights)):
            sel = mine & (dep.layer == li)
            beads = shapely.union_all(shapely.buffer(bead_lines(dep, sel), w / 2.0, cap_style="flat",
                                                     join_style="mitre"),
                                      grid_size=GEOS_GRID) if sel.any() else None
            for j, other in enumerate(regions):
                if j == i or other[li].is_empty:
                    continue
                if j > i and not reg[li].is_empty:
                    min_gap = min(min_gap, float(shapely.distance(reg[li], other[li])))
                if beads is not None and shapely.intersection(beads, other[li]).area > 1e-6 \
                        and [i + 1, j + 1] not in touching:
                    touching.append([i + 1, j + 1])
    own = nozzle_regions(prog.header, regions)   # several materials: each nozzle's own volume
    by_nozzle = {} if own is None else {"outside_by_nozzle": list(outside_by_nozzle(sim, own, tol).values())}
    return {**whole, "parts": per_part, "touching": touching, "min_distance_mm": min_gap, **by_nozzle}

"""Deposition check: do the simulated beads fill the part's layers, and only them?

Per layer ``i`` (``program.layers[i] = (index, z, height)``) the region is the part mesh's
section at ``z - height / 2`` (mesh in the part frame: the header's ``transform`` applied).
Deposits of the features ``Skirt/Brim``, ``Support material``, ``Support material interface``
and ``Wipe tower`` are outside the part by design and are left out of every figure.

- ``outside_share``: deposited centreline length farther than ``tol`` (0.1 mm) outside the
  region, over all centreline length. ``outside_mm`` is that length.
- Beads: each nozzle's consecutive touching pieces are joined into polylines and buffered by
  ``w / 2`` (flat caps, mitre joins); ``Gap fill`` / ``Thin wall`` pieces each by their own
  width's half (``simulate.bead_widths``: from E, contract 2).
- A **solid layer** is one that has deposits but no ``Internal infill`` deposit (so its fill is
  ``Solid infill`` / ``Top solid infill`` only). On solid layers
  ``coverage`` = area(union of beads ∩ region) / area(region); on every layer
  ``overlap`` = (sum of bead areas − area of their union) / area(region). The union is taken on
  the ``tolerances.GEOS_GRID`` grid: GEOS's floating-point overlay can lose a whole bead beside one
  whose edge it touches.
  ``coverage_min`` is the lowest over solid layers, ``overlap_max`` the largest over every layer
  (``nan`` if none).
- ``air_share`` / ``air_mm``: length laid over nothing (:mod:`.air`), every feature. A program
  read in chunks judges each chunk's first layer as held (its layer below is in the chunk
  before): programs over one chunk (``CHUNK_BYTES``) under-report by those layers.
- ``flow_error_max``: max over depositing (move, nozzle) of |E/L / (w h / A_f) − 1|
  (``h`` the layer's height, ``A_f`` the filament cross-section; for ``Gap fill`` / ``Thin
  wall`` ``w`` is their own width held to ``[w / 4, 2 w]``: only a width outside counts).
  Moves shorter than 0.05 mm are skipped (rounding of written E dominates them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from mnslice.slicer.layers import section_polygons
from mnslice.slicer.mesh import read_closed_mesh
from mnslice.tolerances import GEOS_GRID

from .polylines import join_pieces, polyline_ids
from .simulate import bead_widths, variable_width_mask

EXCLUDED_FEATURES = ("Skirt/Brim", "Support material", "Support material interface", "Wipe tower")


@dataclass(frozen=True)
class PartMesh:
    """A closed mesh in the part frame: ``vertices (n, 3)``, ``faces (k, 3)`` and the
    ``manifold3d.Manifold`` its loading built (``None`` when built on demand)."""

    vertices: np.ndarray
    faces: np.ndarray
    solid: object = None


def load_part_mesh(path: str | Path, transform: np.ndarray) -> PartMesh:
    """Load a mesh file as the slicer does (same checks, repairs and refusals) and apply the
    header's ``(3, 4)`` transform (mesh -> part frame)."""
    A = np.asarray(transform, float).reshape(3, 4)
    p = Path(path)
    vertices, faces, _, solid, _ = read_closed_mesh(p, p.name, lambda v, unit: A)
    return PartMesh(vertices, faces, solid)


def layer_regions(program, mesh_or_regions) -> list:
    """Regions per ``program.layers`` entry from a mesh path, a mesh (part frame: a Part, a
    Trimesh) or a list."""
    if isinstance(mesh_or_regions, (list, tuple)):
        regs = list(mesh_or_regions)
        if len(regs) != len(program.layers):
            raise ValueError(f"{len(regs)} regions for {len(program.layers)} layers")
        return regs
    if isinstance(mesh_or_regions, (str, Path)):
        mesh = load_part_mesh(mesh_or_regions, program.header.transform)
    else:
        mesh = mesh_or_regions
    heights = np.array([z - h / 2.0 for _, z, h in program.layers], float)
    if len(heights) == 0:
        return []
    return section_polygons(mesh, heights)


def bead_lines(dep, sel: np.ndarray, with_nozzles: bool = False):
    """Join touching consecutive pieces of each nozzle into LineStrings: array of geometries
    (and, ``with_nozzles``, each line's nozzle)."""
    idx = np.flatnonzero(sel)
    if len(idx) == 0:
        empty = np.array([], dtype=object)
        return (empty, np.zeros(0, np.int64)) if with_nozzles else empty
    order = idx[np.lexsort((dep.move[idx], dep.nozzle[idx]))]
    vertices, brk, first = join_pieces(dep.a[order], dep.b[order], dep.nozzle[order])
    lines = shapely.linestrings(vertices, indices=polyline_ids(first, len(vertices)))
    return (lines, dep.nozzle[order][brk]) if with_nozzles else lines


def _beads(dep, sel: np.ndarray, variable: np.ndarray, widths: np.ndarray,
           nozzle_widths: np.ndarray):
    """The bead polygons of the deposits ``sel``: joined lines as wide as their nozzle's
    beads (``nozzle_widths (n,)``), and every variable-width piece on its own with its width
    (``widths (d,)``)."""
    lines, line_nozzle = bead_lines(dep, sel & ~variable, with_nozzles=True)
    beads = shapely.buffer(lines, nozzle_widths[line_nozzle] / 2.0, cap_style="flat",
                           join_style="mitre")
    var = np.flatnonzero(sel & variable)
    if len(var):
        pieces = shapely.linestrings(np.stack([dep.a[var], dep.b[var]], axis=1))
        beads = np.concatenate([beads, shapely.buffer(pieces, widths[var] / 2.0, cap_style="flat")])
    return beads


def deposition_check(sim, mesh_or_regions, tol: float = 0.1, min_flow_len: float = 0.05) -> dict:
    """Check ``sim`` (:class:`~mnslice.analysis.simulate.Simulation`) against the part."""
    return merge_checks([chunk_check(sim, mesh_or_regions, tol, min_flow_len)],
                        int(sim.program.header.nozzles))


def chunk_check(sim, mesh_or_regions, tol: float = 0.1, min_flow_len: float = 0.05) -> dict:
    """The check's sums and extremes for the layers of ``sim.program`` (a whole program or a
    chunk of one, with ``sim.deposits``): combine chunks with :func:`merge_checks`. A list of
    regions is the whole program's (a chunk takes its own layers' from it)."""
    prog = sim.program
    hdr = prog.header
    dep = sim.deposits
    first = int(getattr(prog, "first_layer", 0))
    if isinstance(mesh_or_regions, (list, tuple)) and (first or len(mesh_or_regions) != len(prog.layers)) \
            and getattr(prog, "first_row", 0) + first > 0:
        regions = list(mesh_or_regions)[first:first + len(prog.layers)]
    else:
        regions = layer_regions(prog, mesh_or_regions)
    names = prog.feature_names
    excl = [names.index(f) for f in EXCLUDED_FEATURES if f in names]
    infill_id = names.index("Internal infill")
    nozzle_widths = hdr.nozzle_widths   # (n,) each nozzle's bead width (contract 2: line_widths)
    keep = ~np.isin(dep.feature, excl)
    variable = variable_width_mask(prog, dep.feature)
    widths = bead_widths(prog, dep)
    length = dep.length
    per_layer = []
    total = float(length[keep].sum())
    outside_total = 0.0
    cov_vals, ovl_vals = [], []
    for li, (index, z, h) in enumerate(prog.layers):
        sel = keep & (dep.layer == li)
        region = regions[li]
        rec = {"layer": int(index), "z": float(z), "length_mm": float(length[sel].sum()),
               "outside_mm": 0.0, "solid": False, "coverage": math.nan, "overlap": math.nan}
        if sel.any():
            segs = shapely.linestrings(np.stack([dep.a[sel], dep.b[sel]], axis=1))
            grown = shapely.buffer(region, tol) if not region.is_empty else region
            shapely.prepare(grown)
            inside = shapely.length(shapely.intersection(segs, grown)).sum() if not grown.is_empty else 0.0
            rec["outside_mm"] = max(float(length[sel].sum() - inside), 0.0)
            outside_total += rec["outside_mm"]
            solid = not np.any(dep.feature[sel] == infill_id)
            rec["solid"] = bool(solid)
            area = float(region.area)
            if area > 0:   # overlap on every layer, coverage on solid ones
                beads = _beads(dep, sel, variable, widths, nozzle_widths)
                union = shapely.union_all(beads, grid_size=GEOS_GRID)
                rec["overlap"] = float(max(shapely.area(beads).sum() - union.area, 0.0) / area)
                ovl_vals.append(rec["overlap"])
                if solid:
                    rec["coverage"] = float(shapely.intersection(union, region).area / area)
                    cov_vals.append(rec["coverage"])
        per_layer.append(rec)
    # flow: per (move, nozzle)
    area_f = math.pi * (hdr.filament_diameter / 2.0) ** 2
    heights = np.array([h for _, _, h in prog.layers] + [hdr.layer_height], float)
    flow_by_nozzle = [math.nan] * hdr.nozzles
    flow_max = math.nan
    if len(dep.move):
        key = dep.move * hdr.nozzles + dep.nozzle
        uk, inv = np.unique(key[keep], return_inverse=True)
        L = np.bincount(inv, weights=length[keep])
        E = np.bincount(inv, weights=dep.e[keep])
        mv = uk // hdr.nozzles
        nz = uk % hdr.nozzles
        lay = prog.moves.layer[mv]
        hh = heights[np.where(lay >= 0, lay, len(heights) - 1)]
        ok = L >= min_flow_len
        bead_w = nozzle_widths[nz].astype(float)
        var_key = np.isin(uk, key[keep & variable])
        bead_w[var_key] = np.clip(E[var_key] * area_f / (np.where(ok, L, 1.0)[var_key] * hh[var_key]),
                                  bead_w[var_key] / 4.0, 2.0 * bead_w[var_key])
        expect = bead_w * hh / area_f
        err = np.abs(E / np.where(ok, L, 1.0) / expect - 1.0)
        err = np.where(ok, err, 0.0)
        if ok.any():
            flow_max = float(err[ok].max())
            for k in range(hdr.nozzles):
                s = ok & (nz == k)
                if s.any():
                    flow_by_nozzle[k] = float(err[s].max())
    from .air import air_share

    air = air_share(sim)
    for rec, mm in zip(per_layer, air["air_mm_per_layer"]):
        rec["air_mm"] = mm
    return {"total": total, "outside_mm": outside_total, "coverage": cov_vals,
            "overlap": ovl_vals, "flow_error_max": flow_max, "flow_error_by_nozzle": flow_by_nozzle,
            "per_layer": per_layer, "air_mm": air["air_mm"],
            "air_total": float(sim.deposits.length.sum())}


def _nanmax(vals) -> float:
    vals = [v for v in vals if not math.isnan(v)]
    return max(vals) if vals else math.nan


def merge_checks(parts: list[dict], nozzles: int) -> dict:
    """The deposition check of a program from its chunks' :func:`chunk_check` results (in file
    order): ``outside_share``, ``outside_mm``, ``coverage_min``, ``overlap_max``,
    ``flow_error_max``, ``flow_error_by_nozzle``, ``solid_layers``, ``per_layer``."""
    total = sum(p["total"] for p in parts)
    outside = sum(p["outside_mm"] for p in parts)
    cov = [v for p in parts for v in p["coverage"]]
    ovl = [v for p in parts for v in p["overlap"]]
    per_layer = [r for p in parts for r in p["per_layer"]]
    air_mm = sum(p["air_mm"] for p in parts)
    air_total = sum(p["air_total"] for p in parts)
    return {
        "air_share": air_mm / air_total if air_total > 0 else 0.0,
        "air_mm": air_mm,
        "outside_share": outside / total if total > 0 else 0.0,
        "outside_mm": outside,
        "coverage_min": min(cov) if cov else math.nan,
        "overlap_max": max(ovl) if ovl else math.nan,
        "flow_error_max": _nanmax([p["flow_error_max"] for p in parts]),
        "flow_error_by_nozzle": [_nanmax([p["flow_error_by_nozzle"][k] for p in parts])
                                 for k in range(nozzles)],
        "solid_layers": int(sum(r["solid"] for r in per_layer)),
        "per_layer": per_layer,
    }

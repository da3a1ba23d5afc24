"""Air share: how much of a program is laid over nothing.

A deposit of layer ``L`` is **held** where it lies within half a bead (``w / 2``) of the beads
laid on layer ``L - 1`` (every feature; the beads' union closed over gaps up to ``AIR_GAP``
wide, so sparse infill and support base below hold it), or of support beads whose top is no
more than ``SUPPORT_CONTACT`` below the layer's bottom (the support's contact gap). Layer 0
lies on the platform. ``air_share`` is the deposited centreline length not held, over all
deposited length; ``Bridge infill`` and ``Overhang perimeter`` are laid over air on purpose and
are not counted as air (their length counts in the total).
"""

from __future__ import annotations

import numpy as np
import shapely

from mnslice.tolerances import AIR_GAP, SUPPORT_CONTACT

from .check import bead_lines

_OVER_AIR = ("Bridge infill", "Overhang perimeter")
_SUPPORT = ("Support material", "Support material interface")
_QUAD = 4  # quarter-circle segments of the grown beads (an estimate, not a coverage figure)


def _held(dep, sel: np.ndarray, w: float):
    """The area held by the beads ``sel``: beads closed over ``AIR_GAP`` gaps, grown by w / 2."""
    lines = bead_lines(dep, sel)
    if len(lines) == 0:
        return None
    r = AIR_GAP / 2.0
    grown = shapely.union_all(shapely.buffer(lines, w / 2.0 + r, quad_segs=_QUAD))
    closed = shapely.buffer(grown, -r, quad_segs=_QUAD)
    out = shapely.buffer(closed, w / 2.0, quad_segs=_QUAD) if not closed.is_empty else closed
    shapely.prepare(out)
    return out


def air_share(sim) -> dict:
    """``air_share``, ``air_mm`` and per layer ``air_mm`` (list, program layer order)."""
    prog = sim.program
    dep = sim.deposits
    names = list(prog.feature_names)
    w = float(prog.header.line_width)
    length = dep.length
    total = float(length.sum())
    excepted = np.isin(dep.feature, [names.index(f) for f in _OVER_AIR if f in names])
    support = np.isin(dep.feature, [names.index(f) for f in _SUPPORT if f in names])
    tops = np.array([z for _, z, _ in prog.layers], float)
    per_layer = [0.0] * len(prog.layers)
    for li in range(1, len(prog.layers)):
        mine = (dep.layer == li) & ~excepted & (length > 0)
        if not mine.any():
            continue
        _, z, h = prog.layers[li]
        near = np.flatnonzero((tops < z - h + 1e-6) & (tops >= z - h - SUPPORT_CONTACT - 1e-6))
        sel = (dep.layer == li - 1) | (support & np.isin(dep.layer, near))
        held = _held(dep, sel, w)
        laid = float(length[mine].sum())
        if held is None or held.is_empty:
            per_layer[li] = laid
            continue
        segs = shapely.linestrings(np.stack([dep.a[mine], dep.b[mine]], axis=1))
        inside = float(shapely.length(shapely.intersection(segs, held)).sum())
        per_layer[li] = max(laid - inside, 0.0)
    air = float(sum(per_layer))
    return {"air_share": air / total if total > 0 else 0.0, "air_mm": air,
            "air_mm_per_layer": per_layer}

"""Support areas per layer (``[print] support``), and the warning when a part needs them.

PrusaSlicer's behaviour, in outline:

- A layer's region **needs support** where it reaches more than ``h / tan(support_angle)``
  beyond the layer below (faces flatter than ``support_angle`` from horizontal), except
  where it bridges (:func:`.overhang.bridges`: PrusaSlicer's "don't support bridges"). The
  contact area under it is its whole step beyond the layer below (so the steps of a shallow
  ramp join into one area).
- That area is projected down: the support's top is ``support_z_gap`` layers below the
  overhang, and every layer under it holds the column. A column stops where it meets the
  part (``everywhere``: support standing on the part below); with ``buildplate`` the columns
  over any part below are dropped altogether, so what is left stands on the platform.
- On each layer the support keeps ``support_xy_gap`` (bead edge to the part's outline) away
  from the part; its top ``support_interface_layers`` layers under each overhang are the dense
  interface (``Support material interface``), the rest the sparse base (``Support material``).
"""

from __future__ import annotations

import math
from dataclasses import replace

import shapely

from mnslice.config import PrintConfig

from .model import Layer
from .overhang import EMPTY, bridges, unheld
from .regions import NOISE, clean_polygons, drop_tiny, opening_of, _ranges

SHADOW_SIMPLIFY = 0.02  # mm: the part's shadow (buildplate) is simplified by this much


def support_needed(layers: list[Layer], cfg: PrintConfig) -> list[shapely.MultiPolygon]:
    """Per layer, the contact area that needs support (empty on layer 0 and where none)."""
    w = cfg.line_width
    tan = math.tan(math.radians(cfg.support_angle))
    out = [EMPTY]
    for below, layer in zip(layers[:-1], layers[1:]):
        region = layer.region
        margin = layer.height / tan if tan > 1e-9 else math.inf
        steep = unheld(region, below.region, max(margin, NOISE), min_area=w * w / 4.0)
        if steep.is_empty:
            out.append(EMPTY)
            continue
        air = unheld(region, below.region, 0.5 * w)
        bridged = [a for a, _ in bridges(air, region, below.region, w, cfg.bridge_angle)]
        if bridged:
            steep = clean_polygons(shapely.difference(steep, shapely.union_all(bridged)))
            steep = drop_tiny(opening_of(steep, NOISE), w * w / 4.0) if not steep.is_empty else steep
        if steep.is_empty:
            out.append(EMPTY)
            continue
        step = unheld(region, below.region, NOISE)
        contact = shapely.intersection(step, shapely.buffer(steep, margin + 2 * NOISE))
        out.append(clean_polygons(contact))
    return out


def _union(a, b):
    if a.is_empty:
        return b
    if b.is_empty:
        return a
    return shapely.union(a, b)


def support_areas(layers: list[Layer], cfg: PrintConfig,
                  needed: list | None = None) -> list[tuple[shapely.MultiPolygon, shapely.MultiPolygon]]:
    """``(base, interface)`` areas to fill on each layer (bead centrelines stay inside)."""
    n = len(layers)
    w = cfg.line_width
    needed = support_needed(layers, cfg) if needed is None else needed
    gap, k_int = cfg.support_z_gap, cfg.support_interface_layers
    shadow = _shadows(layers) if cfg.support == "buildplate" else [None] * n
    column = EMPTY
    recent: list = []          # the contact areas of the interface window, newest first
    out: list = [(EMPTY, EMPTY)] * n
    for k in range(n - 1, -1, -1):
        src = needed[k + 1 + gap] if k + 1 + gap < n else EMPTY
        recent = [src] + recent[:max(k_int, 1) - 1]
        column = _union(column, src)
        if column.is_empty:
            continue
        region = layers[k].region
        if not region.is_empty:
            column = clean_polygons(shapely.difference(column, region))
        if shadow[k] is not None and not column.is_empty:
            column = clean_polygons(shapely.difference(column, shadow[k]))
        if column.is_empty:
            continue
        keep_out = shapely.buffer(region, cfg.support_xy_gap + w / 2.0, join_style="mitre",
                                  mitre_limit=3.0) if not region.is_empty else EMPTY
        area = clean_polygons(shapely.difference(column, keep_out))
        area = drop_tiny(opening_of(area, w / 4.0), w * w) if not area.is_empty else area
        if area.is_empty:
            continue
        top = EMPTY
        if k_int > 0:
            top = shapely.union_all([r for r in recent if not r.is_empty]) if any(
                not r.is_empty for r in recent) else EMPTY
            top = clean_polygons(shapely.intersection(area, shapely.buffer(top, w))) if not top.is_empty else EMPTY
            top = drop_tiny(top, w * w) if not top.is_empty else top
        base = clean_polygons(shapely.difference(area, top)) if not top.is_empty else area
        base = drop_tiny(opening_of(base, NOISE), w * w) if not base.is_empty else base
        out[k] = (base, top)
    return out


def _shadows(layers: list[Layer]) -> list:
    """Per layer ``k``, the union of the part's regions on layers ``0..k`` (simplified)."""
    out, acc = [], EMPTY
    for layer in layers:
        if not layer.region.is_empty:
            acc = clean_polygons(shapely.simplify(_union(acc, layer.region), SHADOW_SIMPLIFY))
        out.append(acc)
    return out


def with_supports(layers: list[Layer], cfg: PrintConfig) -> list[Layer]:
    """``layers`` with their ``support`` and ``support_interface`` areas (``support != none``)."""
    if cfg.support == "none" or len(layers) < 2:
        return layers
    areas = support_areas(layers, cfg)
    return [replace(layer, support=base, support_interface=top) if not (base.is_empty and top.is_empty)
            else layer for layer, (base, top) in zip(layers, areas)]


def support_warning(layers: list[Layer], cfg: PrintConfig, name: str) -> str | None:
    """One line naming the heights whose overhangs need support (``support = none``)."""
    if cfg.support != "none":
        return None
    needed = support_needed(layers, cfg)
    zs = [layer.z for layer, a in zip(layers, needed) if not a.is_empty]
    if not zs:
        return None
    return (f"{name}: overhangs flatter than {cfg.support_angle:g} deg print over air at "
            f"z = {_ranges(zs, cfg.layer_height)} mm ({len(zs)} layers); "
            "use --support buildplate or everywhere")


__all__ = ["support_needed", "support_areas", "with_supports", "support_warning"]

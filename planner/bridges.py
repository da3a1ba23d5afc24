"""What a layer lays over air: overhang perimeters, bridge infill, support areas.

- :func:`overhang_perimeters`: the stretches of perimeter passes over the layer's air
  (``LayerRegions.air``) become ``Overhang perimeter`` at ``overhang_speed``. A one-nozzle
  pass is split where it enters and leaves the air (the pieces chained, so the nozzle stays
  primed across); a pass of several nozzles (a perimeter pair) or a coordinated one is
  retyped whole when most of its length is over air.
- :func:`air_fill_jobs`: the bridges, the support base and the support interface as fill
  jobs ``(area, feature, angle, spacing, solid, speed name)`` the planner lays with its
  infill bands (n-nozzle bands where they fit, as any infill).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import shapely

from mnslice.features import PERIMETER_FEATURES, Feature

from .model import CoupledPass, Pass

MIN_AIR_RUN = 0.2          # mm: shorter stretches over air are not split off
SUPPORT_ANGLE = 0.0        # degrees: the support base's lines (PrusaSlicer's support_material_angle)
_PERIMETERS = tuple(int(f) for f in PERIMETER_FEATURES)


def _air_intervals(line, air) -> list[tuple[float, float]]:
    """``[s0, s1]`` track positions of ``line``'s pieces over ``air`` (merged, sorted)."""
    pieces = shapely.get_parts(shapely.intersection(line, air))
    pieces = pieces[(shapely.get_type_id(pieces) == 1) & ~shapely.is_empty(pieces)]
    if len(pieces) == 0:
        return []
    start = np.asarray(line.coords[0])
    d = np.asarray(line.coords[-1]) - start
    d = d / np.hypot(*d)
    spans = []
    for piece in pieces:
        s = (np.asarray(piece.coords) - start) @ d
        spans.append((float(s.min()), float(s.max())))
    spans.sort()
    merged = [list(spans[0])]
    for a, b in spans[1:]:
        if a <= merged[-1][1] + 1e-6:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged if b - a >= MIN_AIR_RUN]


def _split(p: Pass, intervals, speed: float) -> list[Pass]:
    """One-nozzle pass ``p`` cut at the air intervals: chained pieces, those over air retyped."""
    cuts = [0.0]
    for a, b in intervals:
        cuts += [max(a, 0.0), min(b, p.length)]
    cuts.append(p.length)
    cuts = np.asarray(cuts)
    out = []
    k = p.spans[0, 0]
    for j, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
        if b - a < 1e-6:
            continue
        over = j % 2 == 1
        out.append(Pass(Feature.OVERHANG_PERIMETER if over else p.feature, p.u, p.point(a),
                        p.direction, float(b - a), np.array([[k, 0.0, float(b - a)]]),
                        speed if over else p.speed, chain=p.chain if not out else True))
    return out


def overhang_perimeters(passes: list, air, speed: float) -> list:
    """``passes`` with their stretches over ``air`` typed ``Overhang perimeter`` (see module)."""
    if air is None or air.is_empty or not passes:
        return passes
    shapely.prepare(air)
    lines = shapely.linestrings(np.stack([[p.origin, p.end] for p in passes]))   # (k,)
    touch = shapely.intersects(air, lines)           # all at once: most passes miss the air
    out = []
    for p, line, over in zip(passes, lines, touch):
        if int(p.feature) not in _PERIMETERS:
            out.append(p)
            continue
        if isinstance(p, CoupledPass):
            if p.length > 0 and shapely.length(shapely.intersection(line, air)) > 0.5 * float(
                    np.hypot(*(p.end - p.origin))):
                p = replace(p, feature=Feature.OVERHANG_PERIMETER)
            out.append(p)
            continue
        if p.length < MIN_AIR_RUN:
            out.append(p)
            continue
        if not over:
            out.append(p)
            continue
        intervals = _air_intervals(line, air)
        if not intervals:
            out.append(p)
        elif len(p.spans) == 1 and p.spans[0, 1] <= 1e-6 and p.spans[0, 2] >= p.length - 1e-6:
            out += _split(p, intervals, speed)
        elif sum(b - a for a, b in intervals) > 0.5 * p.length:
            out.append(replace(p, feature=Feature.OVERHANG_PERIMETER, speed=speed))
        else:
            out.append(p)
    return out


def air_fill_jobs(reg, cfg) -> list[tuple]:
    """Fill jobs ``(area, feature, angle, spacing, solid, speed name)`` for the layer's
    bridges (each its own angle, solid), support interface (dense, across the base's lines)
    and support base (``line_width / support_density`` apart)."""
    pc = cfg.print
    w = pc.line_width
    jobs = [(area, Feature.BRIDGE_INFILL, angle, w, True, "bridge_speed")
            for area, angle in reg.bridges]
    if reg.support_interface is not None and not reg.support_interface.is_empty:
        jobs.append((reg.support_interface, Feature.SUPPORT_MATERIAL_INTERFACE,
                     SUPPORT_ANGLE + 90.0, w, True, "support_speed"))
    if reg.support is not None and not reg.support.is_empty:
        jobs.append((reg.support, Feature.SUPPORT_MATERIAL, SUPPORT_ANGLE,
                     w / pc.support_density, pc.support_density >= 0.999, "support_speed"))
    return jobs

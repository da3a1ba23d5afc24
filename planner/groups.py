"""Nozzle groups: a layer's regions laid by a subset of the head's nozzles.

A group ``members`` (0-based nozzles, the first one the group's reference) is planned as a head
of its own (:func:`subset_config`: the members' offsets less the first one's, every print and
machine setting the same), so every planner, the chooser's never-slower test included, works
on it unchanged. Its toolpath is then lifted onto the whole head (:func:`lift_toolpath`): the
machine X/Y of nozzle 1 is the group reference's less that nozzle's offset (``o_1 = 0``), the
group's E, feature and width columns go to their members' columns and every other nozzle
stays at 0 (it lays nothing and, as every layer's toolpath starts and ends with every nozzle
retracted, stays retracted). Several groups' toolpaths of one layer are laid one after the
other (:func:`joined_layer`), each from the state the previous one leaves: all retracted.

Several groups at once (:func:`joint_infill_passes`): a layer's infill of every group laid by
whole-head passes where each nozzle deposits only inside its own group's area (it switches on
and off at that area's edges, as any nozzle does at an area's edge). The head turns to a
direction where each group's members lay tracks a whole number of lines apart that tile the
lines (the same block for every group: :func:`joint_bands`; a square head's two sides are
parallel, so pairs of adjacent nozzles do at every spacing one pair of them does). Each group
has its own raster of lines (the first group's on its usual grid, the others' shifted by
their tracks' lateral offset), every line laid once by one member, so nothing is left over
but what the group's own planner would leave: solid gap fill, laid by the group's first
nozzle (:func:`lift_passes`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mnslice.config import Config, config_from_dict
from mnslice.frames import rotate, track_offsets

from .head import TILING_LATERAL_TOL, Head, tiles_once
from .infill import head_line_passes
from .loops import nearest_angle
from .model import Pass
from .toolpath import MoveKind, Toolpath


def subset_config(cfg: Config, members) -> Config:
    """``cfg`` with its head replaced by the nozzles ``members`` (0-based, the first one the
    sub-head's nozzle 1): offsets relative to it, per-nozzle lists taken for the members."""
    members = [int(k) for k in members]
    offsets = cfg.head.offset_array()
    data = cfg.model_dump()
    head = data["head"]
    if len(members) == 1:
        head.update(layout="linear", nozzles=1, offsets=None)
    else:
        rel = offsets[members] - offsets[members[0]]
        head.update(layout="custom", nozzles=len(members),
                    offsets=[(float(x), float(y)) for x, y in rel])
    widths = cfg.head.bead_widths()
    for key in ("line_widths", "materials", "nozzle_diameters"):
        if head.get(key) is not None:
            head[key] = [head[key][k] for k in members]
    if cfg.head.nozzle_diameters is not None:   # nozzles of their own sizes: the group's own
        head["nozzle_diameter"] = cfg.head.nozzle_diameters[members[0]]
        data["print"]["line_width"] = widths[members[0]]
    return config_from_dict(data, f"nozzles {' '.join(str(k + 1) for k in members)}")


def lift_toolpath(tp: Toolpath, members, offsets: np.ndarray) -> Toolpath:
    """The sub-head toolpath ``tp`` (its nozzle ``j`` = head nozzle ``members[j]``) as the
    whole head's (``offsets (n, 2)``): X/Y of nozzle 1, E / feature / width ``(m, n)``."""
    members = np.asarray(members, int)
    m, n = len(tp), len(offsets)
    e = np.zeros((m, n))
    width = np.zeros((m, n))
    feature = np.repeat(tp.feature[:, :1], n, axis=1)
    e[:, members] = tp.e
    width[:, members] = tp.width
    feature[:, members] = tp.feature
    return replace(tp, xy=tp.xy - offsets[members[0]], e=e, width=width, feature=feature)


def joined_layer(toolpaths: list[Toolpath]) -> Toolpath:
    """One layer's toolpaths (the same layer, the same nozzles), laid one after the other: the
    later ones without their ``LAYER`` row, their U turned by whole turns so the platform
    turns the short way from where the one before ends."""
    kept = [tp for tp in toolpaths if len(tp)]
    if len(kept) <= 1:
        return kept[0] if kept else toolpaths[0]
    parts = [kept[0]]
    u_end = _last_u(kept[0])
    for tp in kept[1:]:
        rows = np.flatnonzero(tp.kind != MoveKind.LAYER)
        u = tp.u[rows]
        known = u[~np.isnan(u)]
        if len(known) and not np.isnan(u_end):
            u = u + 360.0 * round((u_end - known[0]) / 360.0)
        part = _rows(tp, rows, u)
        parts.append(part)
        u_end = _last_u(part) if not np.isnan(_last_u(part)) else u_end
    first = parts[0]
    cat = {name: np.concatenate([getattr(p, name) for p in parts])
           for name in ("kind", "words", "xy", "u", "z", "feed", "e", "feature", "width")}
    return replace(first, **cat)


def _last_u(tp: Toolpath) -> float:
    known = tp.u[~np.isnan(tp.u)]
    return float(known[-1]) if len(known) else float("nan")


def _rows(tp: Toolpath, rows: np.ndarray, u: np.ndarray) -> Toolpath:
    return replace(tp, kind=tp.kind[rows], words=tp.words[rows], xy=tp.xy[rows], u=u,
                   z=tp.z[rows], feed=tp.feed[rows], e=tp.e[rows], feature=tp.feature[rows],
                   width=tp.width[rows])


def lift_passes(passes: list, members, offsets: np.ndarray) -> list:
    """A sub-head's straight passes (its nozzle ``j`` = head nozzle ``members[j]``) as the whole
    head's (``offsets (n, 2)``): nozzle 1's part-frame line moved by ``R(-u) o_m`` of the
    sub-head's reference ``m``, the spans' nozzles renumbered."""
    members = np.asarray(members, int)
    shift = offsets[members[0]]
    out = []
    for p in passes:
        spans = p.spans.copy()
        spans[:, 0] = members[spans[:, 0].astype(int)]
        out.append(replace(p, origin=p.origin - rotate(shift, -p.u), spans=spans))
    return out


# ----------------------------------------------------------------------------- groups at once
#: line offsets tried between a group's first two nozzles (each, its track behind or ahead)
JOINT_LINES = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48)
JOINT_PHASES = 4           # where the blocks of lines start: this many tried for the best band


@dataclass(frozen=True)
class JointBand:
    """A platform angle ``u`` at which every group's members lay tracks a whole number of
    lines apart that tile the lines in blocks of ``g`` (``m`` members each): ``lateral`` /
    ``ahead (n,)`` every nozzle's track offsets (:func:`mnslice.frames.track_offsets`),
    ``groups`` per group ``(members by lateral (m,), line ranks (m,))``."""

    u: float
    lateral: np.ndarray
    ahead: np.ndarray
    groups: tuple
    g: int
    m: int


def joint_bands(head: Head, groups: list[tuple[int, ...]], spacing: float, angle: float,
                u_now: float) -> list[JointBand]:
    """The directions at which every group's members tile lines ``spacing`` apart at the
    part-frame angle ``angle`` (:class:`JointBand`); groups of unequal size have none."""
    sizes = {len(g) for g in groups}
    if len(sizes) != 1:
        return []
    m = sizes.pop()
    if m == 1:
        phis = list(np.arange(0.0, 360.0, 15.0))
    else:
        a, b = groups[0][0], groups[0][1]
        reach = 0.97 * float(np.hypot(*(head.offsets[b] - head.offsets[a])))
        phis = [head.spacing_angle(a, b, j * spacing, lead) for j in JOINT_LINES
                if j * spacing <= reach for lead in (False, True)]
    t = rotate(np.array([1.0, 0.0]), angle)
    out = []
    for phi in phis:
        u = nearest_angle(float(phi) - angle, u_now)
        lat, ahead = track_offsets(head.offsets, u, t)
        fits, blocks = [], set()
        for members in groups:
            mem = np.asarray(members, int)
            mem = mem[np.argsort(lat[mem], kind="stable")]
            r = (lat[mem] - lat[mem[0]]) / spacing
            rank = np.rint(r).astype(int)
            if np.abs(r - rank).max() * spacing > TILING_LATERAL_TOL or (m > 1 and not tiles_once(rank)):
                break
            blocks.add(int(np.gcd.reduce(rank[1:])) if m > 1 else 1)
            fits.append((mem, rank))
        else:
            if len(blocks) == 1:
                out.append(JointBand(u, lat, ahead, tuple(fits), blocks.pop(), m))
    return out


def joint_band_passes(band: JointBand, rasters: list, feature, speed: float, serpentine: bool,
                      phase: int = 0) -> list[Pass]:
    """The groups' rasters (one per group, in ``band.groups``' order; group ``k``'s line ``i``
    at lateral ``rasters[0].y0 + band.lateral[first_k] - band.lateral[first_0] + i * s``) laid
    together: each piece by the member its line's block gives (as :func:`.infill.band_passes`),
    every group's pieces on one head line in one pass."""
    i0, nozzle, ends = [], [], []
    g, m = band.g, band.m
    for (mem, rank), r in zip(band.groups, rasters):
        if not len(r.line):
            continue
        by_residue = np.zeros(m, int)
        by_residue[(rank // g) % m] = np.arange(m)
        q = by_residue[((r.line - phase) // g) % m]
        i0.append(r.line - rank[q])
        nozzle.append(mem[q])
        ends.append(r.ends)
    if not i0:
        return []
    first = rasters[0]
    return head_line_passes(np.concatenate(i0), np.concatenate(nozzle), np.vstack(ends), first.y0,
                            float(band.lateral[band.groups[0][0][0]]), first.spacing, band.ahead,
                            first.angle_deg, band.u, feature, speed, serpentine)


def joint_fill_passes(areas: list, groups: list[tuple[int, ...]], feature, angle: float,
                      spacing: float, solid: bool, head: Head, cfg: Config, speed: float,
                      u_now: float) -> list[Pass]:
    """The cheapest (rough cost) joint plan of the groups' ``areas`` (one each, same order):
    every joint band, the first group's raster on its usual grid, then a few block phases for
    the best band; ``[]`` when the groups have no joint band."""
    from .plan import plan_cost, _raster, raster_y0

    bands = joint_bands(head, groups, spacing, angle, u_now)
    if not bands:
        return []
    w = cfg.print.line_width
    y0 = raster_y0(areas[0], angle, spacing, solid)
    serpentine = cfg.print.strategy == "fast"
    best, best_cost, best_band, best_rasters = [], np.inf, None, None
    for band in bands:
        ref = band.lateral[band.groups[0][0][0]]
        rasters = [_raster(area, angle, spacing, y0 + band.lateral[mem[0]] - ref, w, solid)
                   for area, (mem, _) in zip(areas, band.groups)]
        passes = joint_band_passes(band, rasters, feature, speed, serpentine)
        cost = plan_cost(passes, cfg, u_now)
        if passes and cost < best_cost - 1e-9:
            best, best_cost, best_band, best_rasters = passes, cost, band, rasters
    if best_band is None:
        return []
    block = best_band.g * best_band.m
    step = max(1, -(-block // JOINT_PHASES))
    for phase in range(step, block, step):
        passes = joint_band_passes(best_band, best_rasters, feature, speed, serpentine, phase)
        cost = plan_cost(passes, cfg, u_now)
        if cost < best_cost - 1e-9:
            best, best_cost = passes, cost
    return best


def joint_infill_passes(regs: list, groups: list[tuple[int, ...]], cfg: Config) -> list[Pass] | None:
    """One layer's infill of several groups (``regs``: each group's ``LayerRegions`` of the same
    layer) by whole-head joint passes, job by job (solid, top, sparse: ``plan.infill_jobs``),
    each solid job followed by each group's gap fill over what its lines leave (by the group's
    first nozzle); None where a job cannot be laid jointly (no joint band, or a pattern other
    than rectilinear for its sparse infill)."""
    from .plan import infill_angle, infill_jobs, layer_speed, make_head
    from .solidgaps import solid_gap_passes

    pc = cfg.print
    head = make_head(cfg)
    offsets = head.offsets
    idx = regs[0].layer.index
    angle = infill_angle(pc, idx)
    jobs = [infill_jobs(reg, pc) for reg in regs]
    out: list[Pass] = []
    u = 0.0
    for k, (_, feature, spacing, solid, speed_name) in enumerate(jobs[0]):
        areas = [j[k][0] for j in jobs]
        have = [i for i, a in enumerate(areas) if a is not None and not a.is_empty]
        if not have:
            continue
        if not solid and pc.infill_pattern != "rectilinear":
            return None
        speed = layer_speed(pc, speed_name, idx)
        passes = joint_fill_passes([areas[i] for i in have], [groups[i] for i in have], feature,
                                   angle, spacing, solid, head, cfg, speed, u)
        if not passes:
            return None
        out += passes
        u = passes[-1].u
        if solid and pc.solid_gap_fill and pc.perimeters > 0:
            for i in have:   # nozzle 1's gap lines, laid by the group's first nozzle
                gaps = solid_gap_passes(areas[i], passes, offsets, pc.line_width, u,
                                        layer_speed(pc, "gap_fill_speed", idx), out[-1].end)
                out += lift_passes(gaps, groups[i][:1], offsets)
    return out


__all__ = ["JointBand", "joined_layer", "joint_bands", "joint_band_passes", "joint_fill_passes",
           "joint_infill_passes", "lift_passes", "lift_toolpath", "subset_config"]

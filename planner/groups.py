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
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mnslice.config import Config, config_from_dict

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


__all__ = ["joined_layer", "lift_toolpath", "subset_config"]

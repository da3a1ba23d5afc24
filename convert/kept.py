"""The source's moves kept as they were, as toolpath rows laid by nozzle 1, and a layer's
re-planned toolpath joined with them.

Kept moves (skirt, supports, gap fill, bridges, overhang perimeters, ironing, and any
perimeter or infill the recovery could not place) keep their path, feed and filament volume
(E scaled from the source's filament to ours, so the bead keeps its width and height). Each run
of touching moves is entered by a travel (at the platform angle the re-planned part of the layer
left, so the platform does not turn), primed, laid and retracted; a hop shorter than the
machine's ``retract_min_travel`` between two runs is travelled primed. Skirt, supports and the
wipe tower are laid before the re-planned part of the layer, the rest after it.
"""

from __future__ import annotations

import numpy as np

from mnslice.config import Config
from mnslice.features import Feature
from mnslice.frames import part_to_machine
from mnslice.planner.toolpath import (WORD_E, WORD_F, WORD_U, WORD_XY, MoveKind, Toolpath)

from .source import SourceProgram

FIRST = (int(Feature.SKIRT_BRIM), int(Feature.SUPPORT_MATERIAL),
         int(Feature.SUPPORT_MATERIAL_INTERFACE), int(Feature.WIPE_TOWER))


def _runs(idx: np.ndarray, src: SourceProgram) -> list[np.ndarray]:
    """Runs of consecutive program rows (each move starts where the last one ended)."""
    if len(idx) == 0:
        return []
    return np.split(idx, np.flatnonzero(np.diff(src.row[idx]) != 1) + 1)


def kept_rows(idx: np.ndarray, src: SourceProgram, cfg: Config, u: float, z: float,
              xy0: np.ndarray, centre: np.ndarray) -> dict:
    """Toolpath columns (``kind, words, xy, u, feed, e, feature, width``) laying source moves
    ``idx`` by nozzle 1 at platform angle ``u``, from the head at ``xy0`` (machine; NaN: unknown),
    every nozzle retracted before and after."""
    m, n = cfg.machine, cfg.head.nozzles
    scale = src.filament_area / cfg.filament_area
    kind, words, xy, feed, e1, feat, width = [], [], [], [], [], [], []
    at = np.asarray(xy0, float)
    primed = False

    def row(k, wd, p, f, e, ft, w):
        kind.append(k); words.append(wd); xy.append(p); feed.append(f)
        e1.append(e); feat.append(ft); width.append(w)

    for run in _runs(idx, src):
        a = part_to_machine(src.a[run] - centre, u)
        b = part_to_machine(src.b[run] - centre, u)
        hop = float(np.hypot(*(a[0] - at))) if np.isfinite(at).all() else np.inf
        ft = int(src.feature[run[0]])
        if primed and hop >= m.retract_min_travel:
            row(MoveKind.RETRACT, WORD_E | WORD_F, at, m.retract_speed * 60.0, -m.retract_length, ft, 0.0)
            primed = False
        if hop > 1e-9:
            row(MoveKind.TRAVEL, WORD_U | WORD_XY | WORD_F, a[0], m.travel_speed * 60.0, 0.0, ft, 0.0)
        if not primed:
            row(MoveKind.PRIME, WORD_E | WORD_F, a[0], m.retract_speed * 60.0, m.retract_length, ft, 0.0)
            primed = True
        for j, r in enumerate(run):
            row(MoveKind.DEPOSIT, WORD_XY | WORD_E | WORD_F, b[j], float(src.feed[r]),
                float(src.e[r]) * scale, int(src.feature[r]), float(src.width[r]))
        at = b[-1]
    if primed:
        row(MoveKind.RETRACT, WORD_E | WORD_F, at, m.retract_speed * 60.0, -m.retract_length,
            feat[-1], 0.0)
    k = len(kind)
    e = np.zeros((k, n))
    e[:, 0] = e1
    wcol = np.zeros((k, n))
    wcol[:, 0] = width
    return {"kind": np.array(kind, np.int8), "words": np.array(words, np.uint8),
            "xy": np.array(xy, float).reshape(k, 2), "u": np.full(k, float(u)),
            "z": np.full(k, float(z)), "feed": np.array(feed, float), "e": e,
            "feature": np.repeat(np.array(feat, np.int16)[:, None], n, axis=1), "width": wcol}


_COLUMNS = ("kind", "words", "xy", "u", "z", "feed", "e", "feature", "width")


def with_kept(tp: Toolpath, first: np.ndarray, last: np.ndarray, src: SourceProgram,
              cfg: Config, centre: np.ndarray) -> Toolpath:
    """``tp`` (a re-planned layer: its layer row, then its moves) with the kept source moves
    ``first`` laid after its layer row and ``last`` after its moves."""
    if len(first) == 0 and len(last) == 0:
        return tp
    cols = {c: getattr(tp, c) for c in _COLUMNS}
    u_end = tp.u_ends[1] if tp.u_ends else 0.0
    nan = np.full(2, np.nan)
    pieces = [{c: v[:1] for c, v in cols.items()}]
    if len(first):
        pre = kept_rows(first, src, cfg, 0.0, tp.print_z, nan, centre)
        pieces.append(pre)
        rest = {c: v[1:] for c, v in cols.items()}
        if len(rest["kind"]):
            rest = _first_travel_in_full(rest)
        pieces.append(rest)
        u_end = tp.u_ends[1] if tp.u_ends else 0.0
    else:
        pieces.append({c: v[1:] for c, v in cols.items()})
    if len(last):
        moving = np.flatnonzero((tp.words & WORD_XY) != 0)
        xy_end = tp.xy[moving[-1]] if len(moving) else (
            pieces[1]["xy"][-1] if len(first) else nan)
        pieces.append(kept_rows(last, src, cfg, u_end, tp.print_z, xy_end, centre))
    out = {c: np.concatenate([p[c] for p in pieces]) for c in _COLUMNS}
    return Toolpath(index=tp.index, print_z=tp.print_z, height=tp.height, u_shift=tp.u_shift, **out)


def _first_travel_in_full(cols: dict) -> dict:
    """The re-planned rows after kept ones: their first travel writes U, X and Y."""
    travel = np.flatnonzero(cols["kind"] == MoveKind.TRAVEL)
    if len(travel):
        words = cols["words"].copy()
        words[travel[0]] |= WORD_U | WORD_XY
        cols = {**cols, "words": words}
    return cols

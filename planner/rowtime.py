"""Toolpath rows timed by the trapezoidal estimator exactly as the written program reads back.

The estimator (:func:`mnslice.analysis.timing.estimate`) works on a read-back program's moves;
:func:`toolpath_moves` builds those moves straight from the rows (the words a row writes, the
values rounded as the writer rounds them, every other axis and F carried over as the reader
carries them), so a toolpath is timed without writing and parsing its text. The machine limits
are those the program's own ``M201``/``M203``/``M204``/``M566`` lines state
(:func:`written_limits`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mnslice.config import Config
from mnslice.gcode.model import Moves
from mnslice.analysis.timing import estimate

from .toolpath import WORD_E, WORD_F, WORD_U, WORD_XY, WORD_Z, MoveKind, Toolpath, written_rapid

# a dwell this short between two layers makes each its own look-ahead segment (a stop): a
# layer's time then depends on nothing but its rows and the position it starts from
LAYER_STOP_S = 1e-12


@dataclass(frozen=True)
class _Timed:
    """What :func:`estimate` reads of a program: its moves and the limits it states."""

    moves: Moves
    machine_limits: dict


@lru_cache(maxsize=8)
def _limits_of(config_json: str) -> dict:
    import json

    from mnslice.config import config_from_dict
    from mnslice.gcode.reader import read_program
    from mnslice.gcode.writer import ProgramInfo, program_text

    cfg = config_from_dict(json.loads(config_json))
    text = program_text(cfg, ProgramInfo("limits", np.eye(3, 4), {}), [], 0.0)
    return read_program("limits.gcode", text=text).machine_limits


def written_limits(cfg: Config) -> dict:
    """The machine limits as the program's header lines state them (read back, once per config)."""
    return _limits_of(cfg.model_dump_json())


def _carried(values: np.ndarray, written: np.ndarray, before: float) -> np.ndarray:
    """``values (m,)`` where ``written``, else the last written one (``before`` until the
    first; ``before`` NaN: the first written one)."""
    rows = np.where(written, np.arange(len(values)), -1)
    last = np.maximum.accumulate(rows) if len(rows) else rows
    if np.isnan(before) and written.any():
        before = values[np.argmax(written)]
    return np.where(last >= 0, values[np.maximum(last, 0)], before)


def toolpath_moves(toolpaths: list[Toolpath], start: np.ndarray, feed: float = 0.0,
                   stops: bool = False) -> Moves:
    """The moves ``(M rows)`` the written program of these consecutive layers reads back as.

    ``start`` ``(4,)`` is X, Y, Z, U before the first row (NaN: the first written value), ``feed``
    the F in force. With ``stops`` each layer after the first starts with a
    :data:`LAYER_STOP_S` dwell row (one look-ahead segment per layer)."""
    parts = []
    for i, tp in enumerate(toolpaths):
        n = tp.nozzles
        words = tp.words
        cols = (np.round(tp.xy[:, 0], 3), np.round(tp.xy[:, 1], 3), np.round(tp.z, 3),
                np.round(tp.written_u(), 3))
        kind = tp.kind
        e = np.where(((words & WORD_E) != 0)[:, None], np.round(tp.e, 5), 0.0)
        f = tp.written_feed()
        renamed = np.zeros(len(words), bool)
        if tp.u_rename is not None and len(words):   # G92 U before the layer's first row
            renamed[0] = True
            cols = cols[:3] + (np.where(renamed, round(tp.u_rename, 3), cols[3]),)
        if stops and i:
            cols = tuple(np.r_[np.nan, c] for c in cols)
            words = np.r_[np.uint8(0), words]
            kind = np.r_[np.int8(MoveKind.TRAVEL), kind]
            e = np.vstack([np.zeros((1, n)), e])
            f = np.r_[np.nan, f]
            renamed = np.r_[False, renamed]
        parts.append((cols, words, kind, e, f, i, renamed))
    if not parts:
        return Moves(*(np.zeros((0, 4)),) * 2, np.zeros((0, 1)), *(np.zeros(0),) * 2,
                     *(np.zeros(0, int),) * 3, np.zeros(0, bool))
    cols = [np.concatenate([p[0][a] for p in parts]) for a in range(4)]
    words = np.concatenate([p[1] for p in parts])
    kind = np.concatenate([p[2] for p in parts])
    e = np.vstack([p[3] for p in parts])
    f = np.concatenate([p[4] for p in parts])
    layer = np.concatenate([np.full(len(p[1]), p[5]) for p in parts])
    renamed = np.concatenate([p[6] for p in parts])
    m = len(words)
    start = np.asarray(start, float)
    bits = (WORD_XY, WORD_XY, WORD_Z, WORD_U)
    end = np.column_stack([_carried(c, ((words & bit) != 0) | (renamed & (bit == WORD_U)), start[a])
                           for a, (c, bit) in enumerate(zip(cols, bits))])
    first = np.where(np.isnan(start), end[0] if m else start, start)
    begin = np.vstack([first[None], end[:-1]])  # (a column never written stays NaN: no motion)
    begin[renamed, 3] = end[renamed, 3]         # G92 U renames without a motion
    dwell = np.zeros(m)
    stop = np.isnan(f)
    dwell[stop] = LAYER_STOP_S
    feed_now = _carried(np.nan_to_num(f), ((words & WORD_F) != 0) & ~stop, feed)
    return Moves(start=begin, end=end, e=e, feed=feed_now, dwell=dwell, layer=layer,
                 feature=np.full(m, -1), line=np.full(m, -1),
                 rapid=written_rapid(kind, words))


def moves_time(moves: Moves, limits: dict) -> np.ndarray:
    """``(M,)`` seconds per move by the trapezoidal estimate under the written ``limits``."""
    return estimate(_Timed(moves, limits)).time


def joined_moves(parts: list[Moves]) -> Moves:
    def joined(f: str):
        values = [getattr(p, f) for p in parts]
        return None if any(v is None for v in values) else np.concatenate(values)
    return Moves(*(joined(f) for f in Moves.__dataclass_fields__))


def toolpaths_time(toolpaths: list[Toolpath], cfg: Config, before: Moves | None = None,
                   after: Moves | None = None) -> np.ndarray:
    """``(L,)`` seconds of each of these consecutive (unwound) layers as the written program is
    timed: after the moves ``before`` (the head standing at their end, their F in force; none:
    at the first written position) and followed by ``after`` (the times of both left out)."""
    known = before is not None and len(before)
    start = before.end[-1] if known else np.full(4, np.nan)
    mv = toolpath_moves(toolpaths, start, float(before.feed[-1]) if known else 0.0)
    parts = [p for p in (before, mv, after) if p is not None and len(p)]
    t = moves_time(joined_moves(parts) if len(parts) > 1 else mv, written_limits(cfg))
    lo = len(before) if known else 0
    return np.bincount(mv.layer, weights=t[lo:lo + len(mv)], minlength=len(toolpaths))


__all__ = ["LAYER_STOP_S", "joined_moves", "moves_time", "toolpath_moves", "toolpaths_time", "written_limits"]

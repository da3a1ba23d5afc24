"""A self-contained interactive HTML viewer of a program (one file, inline JS/CSS, no network).

The page, its style sheet and its script are files in ``view/assets/`` (``viewer.html``,
``viewer.css``, ``viewer.js``), shipped as package data and inlined when a page is written.

The page has a layer slider, one toggle per nozzle and per feature, a legend with time and
share per feature, travel / head / platform toggles, a machine-frame view (the platform and
the part turn by U under a fixed head), zoom/pan and an animation (play/pause, speed, time
scrubber) of the head over the current layer. Drawing is Canvas 2D.

Embedded data (JSON in a ``<script type="application/json">``), coordinates as integers in
units of 0.01 mm (``scale = 100``):

- per layer ``{"i", "z", "t", "n": [per nozzle {"c", "s", "f", "k"}], "tr": {"c", "s"},
  "key": {"t", "x", "y", "u"}}``: ``c`` flat vertex coordinates of the deposit polylines
  (one per move and nozzle), ``s`` the start vertex of each polyline, ``f`` its feature index,
  ``k`` its move (position among the layer's moves, which the animation uses to show what has
  been printed); ``tr`` nozzle 1's travel in the part frame; ``key`` the head (X, Y machine,
  U in 0.01 degrees) at the start of the layer's first move and at the end of each move, ``t``
  in ms since the layer start.

Programs larger than ``max_vertices`` keep every k-th layer (first and last always), with a
note on the page. Output is deterministic (no time stamps, fixed key order).
"""

from __future__ import annotations

import html
import json
import math
from importlib.resources import files
from pathlib import Path

import numpy as np

from mnslice.errors import MnsliceError
from mnslice.files import write_text_atomically
from mnslice.gcode.model import Deposits, Moves, ProgramHeader
from mnslice.view.png import (
    NOZZLE_COLORS,
    LayerIndex,
    default_feature_names,
    feature_color,
    feature_times_from,
    layer_times_from,
    naive_move_times,
    no_layers_message,
    nozzle1_paths,
    travel_mask,
)

SCALE = 100  # integer coordinate units per mm (0.01 mm)


def _ints(a: np.ndarray, scale: float = SCALE) -> list[int]:
    a = np.asarray(a, float)
    return np.round(np.nan_to_num(a) * scale).astype(np.int64).ravel().tolist()


def _polylines(a: np.ndarray, b: np.ndarray, mv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Join consecutive pieces of the same move that meet into polylines.

    ``a``/``b`` ``(r, 2)``, ``mv`` ``(r,)`` -> (vertices ``(v, 2)``, break mask ``(r,)``: a piece
    that starts a new polyline); polyline ``i`` starts at vertex ``pos_b[brk][i] - 1``.
    """
    r = len(a)
    brk = np.ones(r, dtype=bool)
    if r > 1:
        brk[1:] = (mv[1:] != mv[:-1]) | (np.linalg.norm(a[1:] - b[:-1], axis=1) > 1e-6)
    pos_b = np.arange(r) + np.cumsum(brk)
    v = np.empty((r + int(brk.sum()), 2))
    v[pos_b] = b
    v[pos_b[brk] - 1] = a[brk]
    return v, brk, pos_b


def build_view_data(header: ProgramHeader, moves: Moves, deposits: Deposits, *,
                    layer_times: dict | None = None, feature_times: dict | None = None,
                    move_times: np.ndarray | None = None, max_vertices: int = 2_000_000,
                    feature_names=None) -> dict:
    """The JSON-able payload that :func:`write_html` embeds (see the module docstring)."""
    index = LayerIndex(moves, deposits)
    names = tuple(default_feature_names() if feature_names is None else feature_names)
    OTHER = len(names)  # feature index for deposits outside any ;TYPE: run
    n = int(header.nozzles)
    naive = move_times is None
    mt = naive_move_times(moves) if naive else np.asarray(move_times, float)
    lt_naive = layer_times_from(moves, mt)
    times_note = "" if (layer_times is not None and not naive) else "times: naive estimate (no acceleration)"
    if layer_times is None:
        layer_times = lt_naive
    else:
        layer_times = {int(k): float(v) for k, v in layer_times.items()}
        times_note = "" if layer_times else times_note
    if feature_times is None:
        feature_times = feature_times_from(moves, mt, names)
    nozzle_of = np.asarray(deposits.nozzle, dtype=np.int64)
    feat_of = np.asarray(deposits.feature, dtype=np.int64)
    feat_of = np.where((feat_of >= 0) & (feat_of < OTHER), feat_of, OTHER)
    a_all = np.asarray(deposits.a, float)
    b_all = np.asarray(deposits.b, float)
    move_all = np.asarray(deposits.move, dtype=np.int64)

    # --- layers to embed (thin evenly when too many vertices) ---
    layers = [int(x) for x in index.layers]
    cost = {L: 2 * len(index.deposit_rows(L)) + len(index.move_rows(L)) for L in layers}
    total = sum(cost.values())
    note = ""
    if total > max_vertices and len(layers) > 1:
        stride = int(math.ceil(total / max_vertices))
        keep = layers[::stride]
        if keep[-1] != layers[-1]:
            keep.append(layers[-1])
        note = (f"large program: showing every {stride}th layer ({len(keep)} of {len(layers)}) "
                f"to keep this file small")
        layers = keep

    tm = travel_mask(moves)
    start = np.asarray(moves.start, float)
    end = np.asarray(moves.end, float)
    out_layers = []
    for L in layers:
        rows = index.move_rows(L)
        rows = np.sort(rows)
        dt = mt[rows]
        kt = np.concatenate([[0.0], np.cumsum(dt)])
        lt = layer_times.get(L)
        if lt is not None and kt[-1] > 0 and np.isfinite(lt):
            kt = kt * (float(lt) / kt[-1])  # animate at the given layer time
        if len(rows):
            kx = np.concatenate([[start[rows[0], 0]], end[rows, 0]])
            ky = np.concatenate([[start[rows[0], 1]], end[rows, 1]])
            ku = np.concatenate([[start[rows[0], 3]], end[rows, 3]])
        else:
            kx = ky = ku = np.zeros(0)
        d = index.deposit_rows(L)
        per_nozzle = []
        for k in range(n):
            dk = d[nozzle_of[d] == k]
            if not len(dk):
                per_nozzle.append({"c": [], "s": [], "f": [], "k": []})
                continue
            a, b, mv = a_all[dk], b_all[dk], move_all[dk]
            v, brk, pos_b = _polylines(a, b, mv)
            kk = np.clip(np.searchsorted(rows, mv[brk]), 0, max(len(rows) - 1, 0)) if len(rows) \
                else np.zeros(int(brk.sum()), np.int64)
            per_nozzle.append({"c": _ints(v), "s": (pos_b[brk] - 1).tolist(),
                               "f": feat_of[dk][brk].tolist(), "k": kk.tolist()})
        trows = rows[tm[rows]]
        paths = nozzle1_paths(moves, trows)
        if paths:
            lens = np.array([len(p) for p in paths])
            tr = {"c": _ints(np.concatenate(paths)),
                  "s": np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(int).tolist()}
        else:
            tr = {"c": [], "s": []}
        z = index.z(L)
        out_layers.append({
            "i": L, "z": round(z, 4) if np.isfinite(z) else None,
            "t": round(float(lt), 3) if lt is not None and np.isfinite(lt) else None,
            "n": per_nozzle, "tr": tr,
            "key": {"t": np.round(kt * 1000).astype(np.int64).tolist(), "x": _ints(kx),
                    "y": _ints(ky), "u": _ints(ku)},
        })

    # --- whole-program summary ---
    pts = np.concatenate([a_all, b_all]) if len(a_all) else np.zeros((0, 2))
    pts = pts[np.all(np.isfinite(pts), axis=1)] if len(pts) else pts
    R = float(header.platform_radius or 0.0)
    if len(pts):
        bbox = [float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max())]
        rmax = float(np.linalg.norm(pts, axis=1).max())
    else:
        r = R if R > 0 else 100.0
        bbox, rmax = [-r, -r, r, r], r
    lengths = np.bincount(nozzle_of, weights=np.linalg.norm(b_all - a_all, axis=1), minlength=n)[:n] \
        if len(a_all) else np.zeros(n)
    present = sorted(set(np.unique(feat_of).tolist()) | {names.index(f) for f in feature_times
                                                         if f in names})
    ft = [round(float(feature_times[names[f]]), 3) if f < OTHER and names[f] in feature_times
          else None for f in range(OTHER + 1)]
    total_time = float(sum(layer_times.values())) if layer_times else float(np.sum(mt))
    return {
        "version": 1,
        "source": str(header.source or ""),
        "nozzles": n,
        "offsets": np.round(np.asarray(header.offsets, float), 4).tolist(),
        "line_width": float(header.line_width or 0.45),
        "platform_radius": R,
        "scale": SCALE,
        "colors": [NOZZLE_COLORS[k % len(NOZZLE_COLORS)] for k in range(n)],
        "features": list(names) + ["other"],
        "feature_colors": [feature_color(f) for f in names] + ["#808080"],
        "features_present": [int(f) for f in present],
        "feature_times": ft,
        "nozzle_length_mm": np.round(lengths, 1).tolist(),
        "total_time": round(total_time, 3),
        "program_layers": len(index),
        "bbox": [round(x, 3) for x in bbox],
        "rmax": round(rmax, 3),
        "note": note,
        "times_note": times_note,
        "layers": out_layers,
    }


def render_html(data: dict, title: str | None = None) -> str:
    """The page text for a payload from :func:`build_view_data`."""
    blob = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    title = title or f"mnslice view: {data.get('source') or 'program'}"
    return (page_template().replace("__TITLE__", html.escape(title))
            .replace("__DATA__", blob)
            .replace("__SCRIPT__", _asset("viewer.js")))


def _asset(name: str) -> str:
    """A file of the page shipped in ``view/assets/`` (package data, read as a wheel would)."""
    return files("mnslice.view").joinpath("assets", name).read_text(encoding="utf-8")


def page_template() -> str:
    """The page with its style sheet in place and ``__TITLE__``, ``__DATA__`` and
    ``__SCRIPT__`` still to fill."""
    return _asset("viewer.html").replace("__STYLE__", _asset("viewer.css"))


def write_html(header: ProgramHeader, moves: Moves, deposits: Deposits, path, *,
               layer_times: dict | None = None, feature_times: dict | None = None,
               move_times: np.ndarray | None = None, max_vertices: int = 2_000_000,
               feature_names=None, title: str | None = None) -> Path:
    """Write the interactive viewer to ``path`` (atomically); returns the path.

    ``layer_times``: ``{layer: seconds}``, ``feature_times``: ``{feature name: seconds}``
    (default: naive estimates from the moves); ``move_times`` ``(m,)`` seconds per move for the
    animation (default naive, rescaled per layer to ``layer_times`` when those are given).
    ``feature_names`` maps ``feature`` indexes (default: the reader's ``FEATURE_NAMES``).
    """
    if len(moves) == 0:
        raise MnsliceError("program has no moves")
    data = build_view_data(header, moves, deposits, layer_times=layer_times,
                           feature_times=feature_times, move_times=move_times,
                           max_vertices=max_vertices, feature_names=feature_names)
    if not data["layers"]:
        raise MnsliceError(no_layers_message(deposits))
    text = render_html(data, title)
    path = Path(path)
    write_text_atomically(path, text, make_parents=True)
    return path

"""A self-contained interactive HTML viewer of a program (one file, inline JS/CSS, no network).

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
from pathlib import Path

import numpy as np

from mnslice.errors import MnsliceError
from mnslice.files import write_text_atomically
from mnslice.gcode.model import Deposits, Moves, ProgramHeader
from mnslice.gcode.view_png import (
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
    return (_TEMPLATE.replace("__TITLE__", html.escape(title))
            .replace("__DATA__", blob)
            .replace("__SCRIPT__", _SCRIPT))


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


_TEMPLATE = """<!DOCTYPE html>
<html lang="en" data-status="loading">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>__TITLE__</title>
<style>
html,body{margin:0;height:100%;font:13px system-ui,-apple-system,"Segoe UI",sans-serif;color:#222;background:#fafafa}
#app{display:flex;height:100%}
#side{width:300px;flex:none;overflow-y:auto;padding:8px 10px;border-right:1px solid #ddd;background:#fff;box-sizing:border-box}
#main{flex:1;display:flex;flex-direction:column;min-width:0}
#bar{padding:6px 8px;border-bottom:1px solid #ddd;background:#fff;display:flex;gap:10px;align-items:center;flex-wrap:wrap}
#wrap{flex:1;position:relative;min-height:0}
#cv{position:absolute;left:0;top:0;width:100%;height:100%;cursor:grab;background:#fff}
.sw{display:inline-block;width:12px;height:12px;border-radius:2px;vertical-align:middle}
table{border-collapse:collapse;width:100%}
td{padding:1px 3px;vertical-align:middle}
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
h3{margin:12px 0 4px;font-size:13px}
.note{color:#a60;font-size:12px}
.dim{color:#666;font-size:12px}
button{min-width:56px}
</style>
</head>
<body>
<div id="app">
<div id="side">
<div><b id="src"></b></div>
<div id="info" class="dim"></div>
<div id="note" class="note"></div>
<h3>Nozzles</h3><table id="noz"></table>
<h3>Features</h3><table id="feat"></table>
<div id="tnote" class="dim"></div>
<h3>Show</h3>
<label><input type="checkbox" id="cTravel" checked> travel (nozzle 1)</label><br>
<label><input type="checkbox" id="cHead" checked> head</label><br>
<label><input type="checkbox" id="cPlat" checked> platform</label><br>
<label><input type="checkbox" id="cGhost" checked> unprinted part of layer (faint)</label><br>
<label><input type="checkbox" id="cMachine"> machine frame (platform turns by U)</label><br>
<label>colour by <select id="colorBy"><option value="nozzle">nozzle</option><option value="feature">feature</option></select></label>
<h3>Keys</h3>
<div class="dim">wheel: zoom &middot; drag: pan &middot; double-click: fit<br>&larr;/&rarr;: layer &middot; space: play/pause</div>
</div>
<div id="main">
<div id="bar">
<label>layer <input type="range" id="layer" min="0" max="0" value="0" step="1" style="width:200px"></label>
<span id="layerLabel"></span>
<button id="play">play</button>
<label>speed <select id="speed"><option>1</option><option>2</option><option>5</option><option selected>10</option><option>20</option><option>50</option><option>100</option><option>500</option></select>&times;</label>
<label>time <input type="range" id="time" min="0" max="1000" value="1000" style="width:160px"></label>
<span id="timeLabel"></span>
</div>
<div id="wrap"><canvas id="cv"></canvas></div>
</div>
</div>
<script id="mnslice-data" type="application/json">__DATA__</script>
<script>
__SCRIPT__
</script>
</body>
</html>
"""

_SCRIPT = r"""
(function () {
'use strict';
var root = document.documentElement;
window.addEventListener('error', function (ev) {
  root.setAttribute('data-status', 'error: ' + (ev.message || 'unknown'));
});
var D = JSON.parse(document.getElementById('mnslice-data').textContent);
var S = 1 / D.scale, DEG = Math.PI / 180;
var NF = D.features.length;
var cv = document.getElementById('cv'), ctx = cv.getContext('2d');
function $(id) { return document.getElementById(id); }
var st = {
  li: 0, t: 0, playing: false, speed: 10, last: null,
  noz: D.colors.map(function () { return true; }),
  feat: D.features.map(function () { return true; }),
  vx: 0, vy: 0, s: 1, fitted: false
};

function fmtTime(t) {
  if (t === null || t === undefined || !isFinite(t)) return '';
  if (t < 60) return t.toFixed(1) + ' s';
  if (t < 3600) return Math.floor(t / 60) + ' min ' + String(Math.round(t % 60)).padStart(2, '0') + ' s';
  return Math.floor(t / 3600) + ' h ' + String(Math.floor((t % 3600) / 60)).padStart(2, '0') + ' min';
}
function el(tag, attrs, text) {
  var e = document.createElement(tag);
  for (var k in attrs) e.setAttribute(k, attrs[k]);
  if (text !== undefined) e.textContent = text;
  return e;
}
function layerEnd(L) { var T = L.key.t; return T.length ? T[T.length - 1] / 1000 : 0; }

// ---------- sidebar ----------
$('src').textContent = D.source || 'program';
$('info').textContent = D.nozzles + ' nozzles, ' + D.program_layers + ' layers, ' +
  'total ' + fmtTime(D.total_time);
$('note').textContent = D.note || '';
$('tnote').textContent = D.times_note || '';
(function () {
  var t = $('noz');
  for (var k = 0; k < D.nozzles; k++) {
    var tr = el('tr');
    var cb = el('input', {type: 'checkbox', id: 'noz' + k, 'data-k': k}); cb.checked = true;
    cb.addEventListener('change', function (ev) { st.noz[+ev.target.getAttribute('data-k')] = ev.target.checked; draw(); });
    var td = el('td'); td.appendChild(cb); tr.appendChild(td);
    td = el('td'); var sw = el('span', {'class': 'sw'}); sw.style.background = D.colors[k]; td.appendChild(sw); tr.appendChild(td);
    tr.appendChild(el('td', {}, 'nozzle ' + (k + 1)));
    tr.appendChild(el('td', {'class': 'n dim'}, '(' + D.offsets[k][0] + ', ' + D.offsets[k][1] + ')'));
    tr.appendChild(el('td', {'class': 'n'}, (D.nozzle_length_mm[k] / 1000).toFixed(2) + ' m'));
    t.appendChild(tr);
  }
  var f = $('feat'), tot = 0;
  D.features_present.forEach(function (i) { if (D.feature_times[i]) tot += D.feature_times[i]; });
  D.features_present.forEach(function (i) {
    var tr = el('tr');
    var cb = el('input', {type: 'checkbox', id: 'feat' + i, 'data-f': i}); cb.checked = true;
    cb.addEventListener('change', function (ev) { st.feat[+ev.target.getAttribute('data-f')] = ev.target.checked; draw(); });
    var td = el('td'); td.appendChild(cb); tr.appendChild(td);
    td = el('td'); var sw = el('span', {'class': 'sw'}); sw.style.background = D.feature_colors[i]; td.appendChild(sw); tr.appendChild(td);
    tr.appendChild(el('td', {}, D.features[i]));
    var ft = D.feature_times[i];
    tr.appendChild(el('td', {'class': 'n'}, ft !== null ? fmtTime(ft) : ''));
    tr.appendChild(el('td', {'class': 'n'}, (ft !== null && tot > 0) ? (100 * ft / tot).toFixed(1) + ' %' : ''));
    f.appendChild(tr);
  });
  if (tot > 0) {
    var tr = el('tr'); tr.appendChild(el('td')); tr.appendChild(el('td'));
    tr.appendChild(el('td', {}, 'all features')); tr.appendChild(el('td', {'class': 'n'}, fmtTime(tot)));
    tr.appendChild(el('td', {'class': 'n'}, '100 %')); f.appendChild(tr);
  }
})();

// ---------- view ----------
function size() {
  var r = cv.getBoundingClientRect();
  return {w: Math.max(1, r.width), h: Math.max(1, r.height), dpr: window.devicePixelRatio || 1};
}
function fit() {
  var z = size(), b = D.bbox, pad = 1.08;
  if ($('cMachine').checked) {
    var r = D.rmax + 5;
    st.vx = 0; st.vy = 0; st.s = Math.min(z.w, z.h) / (2 * r * pad);
  } else {
    var w = Math.max(b[2] - b[0], 1), h = Math.max(b[3] - b[1], 1);
    st.vx = (b[0] + b[2]) / 2; st.vy = (b[1] + b[3]) / 2;
    st.s = Math.min(z.w / (w * pad), z.h / (h * pad));
  }
  st.fitted = true;
}
function headAt(L, t) {
  var K = L.key, T = K.t, n = T.length;
  if (!n) return null;
  var tm = t * 1000, lo = 0, hi = n - 1;
  if (tm <= T[0]) return {x: K.x[0] * S, y: K.y[0] * S, u: K.u[0] * S, j: 0};
  if (tm >= T[n - 1]) return {x: K.x[n - 1] * S, y: K.y[n - 1] * S, u: K.u[n - 1] * S, j: n - 1};
  while (hi - lo > 1) { var mid = (lo + hi) >> 1; if (T[mid] <= tm) lo = mid; else hi = mid; }
  var dt = T[hi] - T[lo], f = dt > 0 ? (tm - T[lo]) / dt : 1;
  function L1(a) { return (a[lo] + f * (a[hi] - a[lo])) * S; }
  return {x: L1(K.x), y: L1(K.y), u: L1(K.u), j: lo};
}
function nozzlePart(h) {  // q_k = R(-U)(P + o_k)
  var c = Math.cos(-h.u * DEG), s = Math.sin(-h.u * DEG), out = [];
  for (var k = 0; k < D.nozzles; k++) {
    var mx = h.x + D.offsets[k][0], my = h.y + D.offsets[k][1];
    out.push([c * mx - s * my, s * mx + c * my]);
  }
  return out;
}
function polylines(g, pred) {  // add polylines of group g (pred(i)) to the current path
  var c = g.c, s = g.s, np = s.length;
  for (var i = 0; i < np; i++) {
    if (!pred(i)) continue;
    var a = s[i] * 2, b = (i + 1 < np ? s[i + 1] : c.length / 2) * 2;
    ctx.moveTo(c[a] * S, c[a + 1] * S);
    for (var j = a + 2; j < b; j += 2) ctx.lineTo(c[j] * S, c[j + 1] * S);
  }
}
function draw() {
  var z = size();
  var W = Math.round(z.w * z.dpr), H = Math.round(z.h * z.dpr);
  if (cv.width !== W || cv.height !== H) { cv.width = W; cv.height = H; }
  if (!st.fitted) fit();
  var L = D.layers[st.li];
  var h = headAt(L, st.t);
  var U = ($('cMachine').checked && h) ? h.u * DEG : 0;
  var c = Math.cos(U), sn = Math.sin(U), s = st.s, dpr = z.dpr;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = '#ffffff'; ctx.fillRect(0, 0, W, H);
  // world (part frame) -> screen: x' = W/2 + s (R(U)q - v).x, y' = H/2 - s (R(U)q - v).y
  var M = [dpr * s * c, -dpr * s * sn, -dpr * s * sn, -dpr * s * c,
           dpr * (z.w / 2 - s * st.vx), dpr * (z.h / 2 + s * st.vy)];
  function toScreen(q) { return [(M[0] * q[0] + M[2] * q[1] + M[4]) / dpr, (M[1] * q[0] + M[3] * q[1] + M[5]) / dpr]; }
  ctx.setTransform(M[0], M[1], M[2], M[3], M[4], M[5]);
  ctx.lineCap = 'butt'; ctx.lineJoin = 'miter';
  var px = 1 / s, R = D.platform_radius;
  if ($('cPlat').checked && R > 0) {
    ctx.strokeStyle = '#555'; ctx.lineWidth = px; ctx.setLineDash([6 * px, 4 * px]);
    ctx.beginPath(); ctx.arc(0, 0, R, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]);
    ctx.lineWidth = 3 * px; ctx.beginPath(); ctx.moveTo(0.93 * R, 0); ctx.lineTo(1.07 * R, 0); ctx.stroke();  // reference mark
    ctx.lineWidth = px; ctx.beginPath(); ctx.moveTo(-5 * px, 0); ctx.lineTo(5 * px, 0);
    ctx.moveTo(0, -5 * px); ctx.lineTo(0, 5 * px); ctx.stroke();
  }
  if ($('cTravel').checked && L.tr.s.length) {
    ctx.strokeStyle = 'rgba(140,140,140,0.55)'; ctx.lineWidth = px;
    ctx.beginPath(); polylines(L.tr, function () { return true; }); ctx.stroke();
  }
  var bead = Math.max(D.line_width, px), jcur = h ? h.j : 1e18, byFeat = $('colorBy').value === 'feature';
  var ghost = $('cGhost').checked;
  ctx.lineWidth = bead;
  for (var pass = 0; pass < 2; pass++) {
    if (pass === 0 && !ghost) continue;
    ctx.globalAlpha = pass === 0 ? 0.15 : 1.0;
    for (var k = 0; k < D.nozzles; k++) {
      if (!st.noz[k]) continue;
      var g = L.n[k]; if (!g || !g.s.length) continue;
      for (var f = 0; f < NF; f++) {
        if (!st.feat[f]) continue;
        ctx.strokeStyle = byFeat ? D.feature_colors[f] : D.colors[k];
        ctx.beginPath();
        polylines(g, function (i) { return g.f[i] === f && ((g.k[i] <= jcur) === (pass === 1)); });
        ctx.stroke();
      }
    }
  }
  ctx.globalAlpha = 1;
  var labels = [];
  if (h) {
    // machine +X direction in the part frame: R(-U) e_x (turns in the part-frame view)
    var mxdir = [Math.cos(-h.u * DEG), Math.sin(-h.u * DEG)], ar = 70 * px;
    ctx.strokeStyle = '#3a7'; ctx.lineWidth = 1.5 * px; ctx.beginPath(); ctx.moveTo(0, 0);
    ctx.lineTo(ar * mxdir[0], ar * mxdir[1]); ctx.stroke();
    labels.push({q: [ar * mxdir[0], ar * mxdir[1]], text: 'machine +X', color: '#3a7'});
  }
  if ($('cHead').checked && h) {
    var q = nozzlePart(h);
    ctx.strokeStyle = '#000'; ctx.lineWidth = 1.2 * px; ctx.beginPath();
    for (var k2 = 0; k2 < q.length; k2++) { if (k2) ctx.lineTo(q[k2][0], q[k2][1]); else ctx.moveTo(q[k2][0], q[k2][1]); }
    if (q.length >= 3) ctx.closePath();
    ctx.stroke();
    for (k2 = 0; k2 < q.length; k2++) {
      ctx.fillStyle = D.colors[k2]; ctx.beginPath(); ctx.arc(q[k2][0], q[k2][1], 5 * px, 0, 2 * Math.PI);
      ctx.fill(); ctx.stroke();
      labels.push({q: q[k2], text: String(k2 + 1), color: '#000'});
    }
  }
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.font = '12px system-ui,sans-serif';
  labels.forEach(function (lb) { var p = toScreen(lb.q); ctx.fillStyle = lb.color; ctx.fillText(lb.text, p[0] + 6, p[1] - 6); });
  ctx.fillStyle = '#222'; ctx.font = '13px system-ui,sans-serif';
  var end = layerEnd(L);
  var hud = 'layer ' + L.i + '   Z ' + (L.z === null ? '?' : L.z.toFixed(3)) + ' mm   t ' + fmtTime(Math.min(st.t, end)) +
    ' / ' + fmtTime(end) + (h ? '   U ' + h.u.toFixed(1) + '\u00b0' + (Math.abs(h.u) >= 360 ? ' (' + (((h.u % 360) + 360) % 360).toFixed(1) + '\u00b0 mod 360)' : '') + '   X ' + h.x.toFixed(2) + '  Y ' + h.y.toFixed(2) : '') +
    ($('cMachine').checked ? '   [machine frame]' : '   [part frame]');
  ctx.fillText(hud, 10, 18);
  $('layerLabel').textContent = 'layer ' + L.i + ' (' + (st.li + 1) + '/' + D.layers.length + ')  Z ' +
    (L.z === null ? '?' : L.z.toFixed(2)) + (L.t !== null ? '  ' + fmtTime(L.t) : '');
  $('timeLabel').textContent = fmtTime(Math.min(st.t, end)) + ' / ' + fmtTime(end);
  $('time').value = end > 0 ? Math.round(1000 * Math.min(st.t, end) / end) : 1000;
}

// ---------- controls ----------
function setLayer(i, atStart) {
  st.li = Math.max(0, Math.min(D.layers.length - 1, i));
  $('layer').value = st.li;
  st.t = atStart ? 0 : layerEnd(D.layers[st.li]);
  draw();
}
$('layer').max = D.layers.length - 1;
$('layer').addEventListener('input', function () { setLayer(+$('layer').value, st.playing); });
$('time').addEventListener('input', function () { st.t = layerEnd(D.layers[st.li]) * (+$('time').value) / 1000; draw(); });
$('speed').addEventListener('change', function () { st.speed = +$('speed').value; });
['cTravel', 'cHead', 'cPlat', 'cGhost', 'colorBy'].forEach(function (id) { $(id).addEventListener('change', draw); });
$('cMachine').addEventListener('change', function () { fit(); draw(); });
function step(ts) {
  if (!st.playing) return;
  if (st.last !== null) {
    st.t += (ts - st.last) / 1000 * st.speed;
    var end = layerEnd(D.layers[st.li]);
    if (st.t >= end) {
      if (st.li + 1 < D.layers.length) { st.li += 1; st.t = 0; $('layer').value = st.li; }
      else { st.t = end; setPlaying(false); }
    }
  }
  st.last = ts;
  draw();
  if (st.playing) requestAnimationFrame(step);
}
function setPlaying(on) {
  st.playing = on; st.last = null;
  $('play').textContent = on ? 'pause' : 'play';
  if (on) {
    if (st.t >= layerEnd(D.layers[st.li])) st.t = 0;
    requestAnimationFrame(step);
  }
}
$('play').addEventListener('click', function () { setPlaying(!st.playing); });
document.addEventListener('keydown', function (ev) {
  if (ev.target && ev.target.tagName === 'SELECT') return;
  if (ev.key === 'ArrowRight') { setLayer(st.li + 1, false); ev.preventDefault(); }
  else if (ev.key === 'ArrowLeft') { setLayer(st.li - 1, false); ev.preventDefault(); }
  else if (ev.key === ' ') { setPlaying(!st.playing); ev.preventDefault(); }
});
cv.addEventListener('wheel', function (ev) {
  ev.preventDefault();
  var r = cv.getBoundingClientRect(), sx = ev.clientX - r.left, sy = ev.clientY - r.top;
  var mx = st.vx + (sx - r.width / 2) / st.s, my = st.vy - (sy - r.height / 2) / st.s;
  st.s *= Math.exp(-ev.deltaY * 0.0015);
  st.vx = mx - (sx - r.width / 2) / st.s; st.vy = my + (sy - r.height / 2) / st.s;
  draw();
}, {passive: false});
var drag = null;
cv.addEventListener('mousedown', function (ev) { drag = [ev.clientX, ev.clientY]; cv.style.cursor = 'grabbing'; });
window.addEventListener('mouseup', function () { drag = null; cv.style.cursor = 'grab'; });
window.addEventListener('mousemove', function (ev) {
  if (!drag) return;
  st.vx -= (ev.clientX - drag[0]) / st.s; st.vy += (ev.clientY - drag[1]) / st.s;
  drag = [ev.clientX, ev.clientY]; draw();
});
cv.addEventListener('dblclick', function () { fit(); draw(); });
window.addEventListener('resize', function () { draw(); });

// optional URL hash: #layer=<program layer index>&t=<seconds>&machine=1&color=feature
(function () {
  var h = {}, li = 0;
  (location.hash || '').replace(/^#/, '').split('&').forEach(function (kv) {
    var p = kv.split('='); if (p[0]) h[decodeURIComponent(p[0])] = decodeURIComponent(p[1] || '');
  });
  if (h.machine === '1') $('cMachine').checked = true;
  if (h.color === 'feature') $('colorBy').value = 'feature';
  if (h.layer !== undefined) {
    for (var i = 0; i < D.layers.length; i++) if (D.layers[i].i <= +h.layer) li = i;
  }
  setLayer(li, false);
  if (h.t !== undefined) { st.t = Math.max(0, +h.t); draw(); }
})();
root.setAttribute('data-status', 'ok');
root.setAttribute('data-layers', String(D.layers.length));
})();
"""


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
    tr.appendChild(el('td', {}, D.labels ? D.labels[k] : 'nozzle ' + (k + 1)));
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
  var R = D.platform_radius;
  if (D.fit === 'platform' && R > 0 && !$('cMachine').checked) {
    b = [Math.min(b[0], -R), Math.min(b[1], -R), Math.max(b[2], R), Math.max(b[3], R)];
  }
  if ($('cMachine').checked) {
    var r = (D.fit === 'platform' && R > 0 ? Math.max(D.rmax, R) : D.rmax) + 5;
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
  if (L.po && L.po.length) {  // a plate's parts: each part's outline on this layer
    ctx.strokeStyle = 'rgba(0,0,0,0.55)'; ctx.lineWidth = px; ctx.setLineDash([4 * px, 3 * px]);
    L.po.forEach(function (c, i) {
      if (c.length < 4) return;
      ctx.beginPath(); ctx.moveTo(c[0] * S, c[1] * S);
      for (var j = 2; j < c.length; j += 2) ctx.lineTo(c[j] * S, c[j + 1] * S);
      ctx.stroke();
    });
    ctx.setLineDash([]);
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
  (L.po || []).forEach(function (c, i) {   // 'part i' above each outline's highest point
    var top = -1;
    for (var j = 1; j < c.length; j += 2) if (top < 0 || c[j] > c[top]) top = j;
    if (top > 0) labels.push({q: [c[top - 1] * S, c[top] * S], text: 'part ' + (i + 1), color: '#555'});
  });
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

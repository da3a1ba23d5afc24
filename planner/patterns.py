"""Honeycomb and gyroid sparse infill, laid by several nozzles at once (issue 15, thesis 5.2.2).

In its own frame (``u`` along, ``v`` across: the part frame turned by ``alpha``), a pattern is
one or more classes of rows; the rows of a class are translates of one polyline that repeats
every ``period`` along ``u``: row ``j`` is the base shifted by ``j * (shift, pitch)``. The
translations ``i * (period, 0) + j * (shift, pitch)`` map the class onto itself, so a head
moving along row ``J`` at a fixed platform angle carries nozzle ``k`` along row ``J + j_k``,
in phase, when its offset in the pattern frame, ``R(-beta) o_k`` (``beta = alpha + U``,
:func:`mnslice.frames.track_offsets`), is such a translation: one wavy head move lays several
rows. :func:`fit_pattern` picks ``beta`` and the pattern's scale (within what the density
allows; honeycomb also its aspect) so that as many nozzles as possible are translations and
their rows ``j_k`` tile the rows (:func:`.infill.band_tiling`); the rest stay off.

- ``honeycomb`` (PrusaSlicer's): one class of zig-zag rows ``pitch`` apart whose neighbours
  share the walls along the rows (laid twice, a line width apart) and close hexagons. Regular
  hexagons turn by 60 degrees about a cell centre every layer (the cells stay where they are);
  where the head needs another aspect (a square head: a square does not fit the hexagons'
  triangular lattice) the hexagons keep one direction, so the walls still stack.
- ``gyroid``: the section at the layer's ``z`` of ``sin x cos y + sin y cos z + sin z cos x = 0``
  (period ``L``), as two classes of wave rows ``L`` apart (the two branches), along ``x`` where
  ``|sin z| <= |cos z|`` and along ``y`` elsewhere (the direction alternates up the part).

Density is PrusaSlicer's: the share of the area the beads cover (line length x line width).
A wavy row is a chain of straight passes at one platform angle, one per edge of the polyline
(``Pass.chain``), each nozzle on and off at its own row's clip ends within each edge.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import shapely

from mnslice.features import Feature
from mnslice.frames import rotate

from .head import Band, Head, tiles_once
from .infill import band_tiling
from .loops import nearest_angle
from .model import Pass
from .passes import MIN_SPAN

WAVY_PATTERNS = ("honeycomb", "gyroid")
HEX_ASPECT = 2.0 * math.sqrt(3.0)   # period / pitch of regular hexagons
HEX_ASPECT_TOL = 0.05    # the head fit may change the hexagons' aspect by this share
DENSITY_FIT_TOL = 0.06   # and the density (coverage) by this share of the requested one
FIT_TOL = 0.01           # mm: how far a nozzle may lie from a translation of its rows
GYROID_POINTS = 16       # polyline vertices per gyroid period
PHASE_TRIES = 4          # where the blocks of rows start: this many tries per area


@dataclass(frozen=True)
class PatternFit:
    """A pattern's scale and how a head lays it.

    ``period``/``pitch`` as in the module docstring (gyroid: both ``L``); ``regular``: the
    honeycomb's hexagons are regular (they turn per layer). ``beta_deg``: the head's nozzle
    offsets in the pattern frame are ``R(-beta) o_k``; ``members (m,)`` the nozzles that lay
    rows together (nozzle 1 first), ``rows (m,)`` their row offsets ``j_k``, ``ahead (m,)``
    their along offsets ``i_k * period + j_k * shift``. ``density`` the share it covers."""

    pattern: str
    period: float
    pitch: float
    regular: bool
    beta_deg: float
    members: tuple[int, ...]
    rows: tuple[int, ...]
    ahead: tuple[float, ...]
    density: float

    @property
    def shift(self) -> float:
        return 0.5 * self.period if self.pattern == "honeycomb" else 0.0

    def alone(self) -> "PatternFit":
        """The same pattern laid by nozzle 1 alone (the one-nozzle twin's layers)."""
        return PatternFit(self.pattern, self.period, self.pitch, self.regular, 0.0, (0,), (0,),
                          (0.0,), self.density)


@dataclass(frozen=True)
class RowClass:
    """One class of rows in a layer: the pattern frame at part angle ``alpha_deg``, the base
    polyline's vertices over one period ``u (K,)`` (ascending, in ``[u[0], u[0] + period)``) and
    ``v (K,)``, rows ``pitch`` apart shifted ``shift`` along per row."""

    alpha_deg: float
    u: np.ndarray
    v: np.ndarray
    period: float
    pitch: float
    shift: float


# ---------------------------------------------------------------- density

def honeycomb_density(period: float, pitch: float, w: float) -> float:
    """Share of the area covered by honeycomb rows ``pitch`` apart, ``period`` long, of beads ``w``."""
    flat, rise = period / 3.0, period / 6.0
    diag = math.hypot(rise, max(pitch - 2.0 * _wall_offset(pitch, w), 0.0))
    return w * (2.0 * flat + 2.0 * diag) / (pitch * period)


def _wall_offset(pitch: float, w: float) -> float:
    """How far a honeycomb row's shared walls stand inside its band (the two beads touch)."""
    return min(0.5 * w, 0.25 * pitch)


def _gyroid_branches(g: np.ndarray, gz: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """The two branches of the gyroid section at ``gz`` over ``g (K,)`` (radians, period 2 pi):
    ``y(x)`` when ``along_x`` else ``x(y)``; ``(lower, upper, along_x)``."""
    sz, cz = math.sin(gz), math.cos(gz)
    along_x = abs(sz) <= abs(cz)
    if along_x:   # sin x cos y + cos z sin y = -sin z cos x
        a, b, c = np.sin(g), np.full_like(g, cz), -sz * np.cos(g)
        phi = np.arctan2(b, a)
    else:         # cos y sin x + sin z cos x = -cos z sin y
        a, b, c = np.cos(g), np.full_like(g, sz), -cz * np.sin(g)
        phi = np.arctan2(a, b)
    phi = np.unwrap(phi)   # continuous where the angle crosses +-pi (sin z < 0 along y)
    half = np.arccos(np.clip(c / np.hypot(a, b), -1.0, 1.0))
    return phi - half, phi + half, along_x


def _gyroid_section_length(gz: float) -> float:
    """Length of the gyroid section curves at ``gz`` per unit area at period 1."""
    g = np.linspace(0.0, 2.0 * math.pi, 2049)
    total = sum(float(np.hypot(np.diff(g), np.diff(b)).sum()) for b in _gyroid_branches(g, gz)[:2])
    return total / (2.0 * math.pi)   # per (2 pi)^2 cell, scaled to period 1


@lru_cache(maxsize=None)
def gyroid_unit_length() -> float:
    """Mean of :func:`_gyroid_section_length` over z: the gyroid's density is its mean over
    the layers (a section's own varies, -7 % to +22 % at the sections where the branches touch)."""
    return float(np.mean([_gyroid_section_length(float(gz))
                          for gz in np.linspace(0.0, 2.0 * math.pi, 64, endpoint=False)]))


def section_density(fit: "PatternFit", z: float, w: float) -> float:
    """The share of the area the pattern covers at height ``z`` (honeycomb: every layer its
    density; gyroid: the section's own, whose mean over z is the density)."""
    if fit.pattern == "honeycomb":
        return fit.density
    return w * _gyroid_section_length(2.0 * math.pi * z / fit.period) / fit.pitch


def pattern_density(pattern: str, period: float, pitch: float, w: float) -> float:
    if pattern == "honeycomb":
        return honeycomb_density(period, pitch, w)
    return w * gyroid_unit_length() / pitch


def nominal_scale(pattern: str, density: float, w: float) -> tuple[float, float]:
    """``(period, pitch)`` of the regular pattern covering ``density`` of the area."""
    if pattern == "gyroid":
        size = w * gyroid_unit_length() / density
        return size, size
    lo, hi = 0.5 * w, 1e4 * w
    for _ in range(100):   # the density falls as the pitch grows
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if honeycomb_density(HEX_ASPECT * mid, mid, w) > density else (lo, mid)
    return HEX_ASPECT * hi, hi


# ---------------------------------------------------------------- head fit

def _lattice_coords(p: np.ndarray, period: float, pitch: float, shift: float) -> np.ndarray:
    """Real lattice coordinates ``(..., 2)`` (i, j) of pattern-frame points ``p (..., 2)``."""
    j = p[..., 1] / pitch
    i = (p[..., 0] - j * shift) / period
    return np.stack([i, j], -1)


def _candidates(pattern: str, offsets: np.ndarray, period0: float, pitch0: float):
    """``(period, pitch, beta_deg)`` worth trying: the nominal pattern, each nozzle exactly on
    a translation at the nominal aspect, and (honeycomb) pairs of nozzles exactly on
    translations at an aspect of their own."""
    out = [(period0, pitch0, 0.0)]
    sf = 0.5 if pattern == "honeycomb" else 0.0
    radius = np.hypot(offsets[:, 0], offsets[:, 1])
    reach = 1.4 * float(radius.max()) if len(radius) else 0.0
    jmax = int(reach / pitch0) + 1
    imax = int(reach / period0) + 2
    i, j = np.meshgrid(np.arange(-imax, imax + 1), np.arange(-jmax, jmax + 1), indexing="ij")
    i, j = i.ravel().astype(float), j.ravel().astype(float)
    along = i + sf * j                          # in periods
    unit = np.hypot(along * period0, j * pitch0)
    for a in range(1, len(offsets)):
        if radius[a] < 1e-9:
            continue
        ok = (unit > 0.7 * radius[a]) & (unit < 1.4 * radius[a])
        for ii, jj, al, un in zip(i[ok], j[ok], along[ok], unit[ok]):
            s = radius[a] / un
            v = np.array([al * period0 * s, jj * pitch0 * s])
            beta = math.degrees(math.atan2(offsets[a, 1], offsets[a, 0]) - math.atan2(v[1], v[0]))
            out.append((period0 * s, pitch0 * s, beta))
    if pattern != "honeycomb":
        return out
    for a, b in itertools.combinations(range(1, len(offsets)), 2):
        oa, ob = offsets[a], offsets[b]
        if radius[a] < 1e-9 or radius[b] < 1e-9:
            continue
        pa = np.flatnonzero((unit > 0.6 * radius[a]) & (unit < 1.6 * radius[a]))
        pb = np.flatnonzero((unit > 0.6 * radius[b]) & (unit < 1.6 * radius[b]))
        ka, kb = np.repeat(pa, len(pb)), np.tile(pb, len(pa))
        # |v_a|^2, |v_b|^2 and v_a.v_b linear in X = period^2, Y = pitch^2
        m = np.stack([np.stack([along[ka] ** 2, j[ka] ** 2], -1),
                      np.stack([along[kb] ** 2, j[kb] ** 2], -1),
                      np.stack([along[ka] * along[kb], j[ka] * j[kb]], -1)], 1)   # (P, 3, 2)
        rhs = np.array([oa @ oa, ob @ ob, oa @ ob])
        mtm = np.einsum("pki,pkj->pij", m, m)
        det = mtm[:, 0, 0] * mtm[:, 1, 1] - mtm[:, 0, 1] ** 2
        good = np.abs(det) > 1e-9
        mtr = np.einsum("pki,k->pi", m, rhs)
        xy = np.zeros((len(ka), 2))
        xy[good, 0] = (mtm[good, 1, 1] * mtr[good, 0] - mtm[good, 0, 1] * mtr[good, 1]) / det[good]
        xy[good, 1] = (mtm[good, 0, 0] * mtr[good, 1] - mtm[good, 0, 1] * mtr[good, 0]) / det[good]
        good &= (xy[:, 0] > 0) & (xy[:, 1] > 0)
        resid = np.abs(np.einsum("pkj,pj->pk", m, xy) - rhs).max(axis=1)
        good &= resid < 1e-6 * max(1.0, float(rhs[:2].max()))
        per, pit = np.sqrt(np.maximum(xy[:, 0], 0)), np.sqrt(np.maximum(xy[:, 1], 0))
        cross = per * pit * (along[ka] * j[kb] - along[kb] * j[ka])
        good &= np.abs(cross - (oa[0] * ob[1] - oa[1] * ob[0])) < 1e-6 * max(1.0, float(rhs[:2].max()))
        good &= np.abs(per / np.maximum(pit, 1e-12) / HEX_ASPECT - 1.0) <= HEX_ASPECT_TOL
        for q in np.flatnonzero(good).tolist():
            va = np.array([along[ka[q]] * per[q], j[ka[q]] * pit[q]])
            beta = math.degrees(math.atan2(oa[1], oa[0]) - math.atan2(va[1], va[0]))
            out.append((float(per[q]), float(pit[q]), beta))
    return out


def _tiling_subset(members: list[int], rows: dict[int, int]) -> tuple[int, ...]:
    """The largest subset of ``members`` (nozzle 1 first, always in) whose rows tile."""
    rest = members[1:]
    for size in range(len(rest), 0, -1):
        for combo in itertools.combinations(rest, size):
            rank = np.array([0] + [rows[k] for k in combo])
            if tiles_once(rank):
                return (0, *combo)
    return (0,)


def _overhang(chosen, rows: dict[int, int], ahead) -> float:
    """How far the head runs past the rows' ends, roughly: per row offset, the mean along
    offset of the nozzles laying it (the nozzles of one row share it, :func:`_share_rows`)."""
    by_row: dict[int, list[float]] = {}
    for k, a in zip(chosen, ahead):
        by_row.setdefault(rows[k], []).append(a)
    return float(sum(abs(np.mean(v)) for v in by_row.values()))


@lru_cache(maxsize=64)
def _fit_cached(pattern: str, offsets_bytes: bytes, n: int, density: float, w: float) -> PatternFit:
    offsets = np.frombuffer(offsets_bytes, dtype=float).reshape(n, 2)
    period0, pitch0 = nominal_scale(pattern, density, w)
    best, best_key = None, None
    for c, (period, pitch, beta) in enumerate(_candidates(pattern, offsets, period0, pitch0)):
        dens = pattern_density(pattern, period, pitch, w)
        d_err = abs(dens / density - 1.0)
        if d_err > DENSITY_FIT_TOL and c > 0:
            continue
        shift = 0.5 * period if pattern == "honeycomb" else 0.0
        p = rotate(offsets, -beta)
        ij = _lattice_coords(p, period, pitch, shift)
        near = np.rint(ij)
        back = np.column_stack([near[:, 0] * period + near[:, 1] * shift, near[:, 1] * pitch])
        err = np.hypot(*(p - back).T)
        on = [k for k in range(n) if err[k] < FIT_TOL]
        if 0 not in on:
            continue
        on = [0] + [k for k in on if k != 0]
        rows = {k: int(near[k, 1]) for k in on}
        chosen = _tiling_subset(on, rows)
        laid_rows = {rows[k] for k in chosen}   # nozzles on those rows too share them
        chosen += tuple(k for k in on if k not in chosen and rows[k] in laid_rows)
        aspect_err = abs(period / pitch / HEX_ASPECT - 1.0) if pattern == "honeycomb" else 0.0
        ahead = tuple(float(near[k, 0] * period + near[k, 1] * shift) for k in chosen)
        key = (-len(laid_rows), -len(chosen), round(d_err + aspect_err, 6),
               round(_overhang(chosen, rows, ahead), 3), round(float(err[list(chosen)].sum()), 6), c)
        if best_key is None or key < best_key:
            best_key = key
            best = PatternFit(pattern, float(period), float(pitch), bool(aspect_err < 1e-9),
                              float(beta), chosen, tuple(rows[k] for k in chosen), ahead, float(dens))
    if best.members == (0,):  # nobody lays rows with nozzle 1: the regular pattern
        best = PatternFit(pattern, period0, pitch0, True, 0.0, (0,), (0,), (0.0,),
                          pattern_density(pattern, period0, pitch0, w))
    return best


def fit_pattern(pattern: str, offsets: np.ndarray, density: float, w: float) -> PatternFit:
    """The scale, platform angle and nozzle set (see :class:`PatternFit`) for a head."""
    offsets = np.ascontiguousarray(offsets, dtype=float).reshape(-1, 2)
    return _fit_cached(pattern, offsets.tobytes(), len(offsets), float(density), float(w))


# ---------------------------------------------------------------- a layer's rows

def layer_classes(fit: PatternFit, angle_deg: float, layer_index: int, z: float,
                  w: float) -> list[RowClass]:
    """The row classes of one layer (see the module docstring)."""
    period, pitch = fit.period, fit.pitch
    if fit.pattern == "honeycomb":
        flat, rise = period / 3.0, period / 6.0
        off = _wall_offset(pitch, w)
        u = np.array([0.0, flat, flat + rise, 2.0 * flat + rise]) - (1.5 * flat + rise)
        v = np.array([pitch - off, pitch - off, off, off]) - pitch   # a cell centre at the origin
        alpha = angle_deg + (60.0 * (layer_index % 3) if fit.regular else 0.0)
        return [RowClass(alpha, u, v, period, pitch, fit.shift)]
    g = np.arange(GYROID_POINTS) * (2.0 * math.pi / GYROID_POINTS)
    lower, upper, along_x = _gyroid_branches(g, 2.0 * math.pi * z / period)
    scale = period / (2.0 * math.pi)
    alpha = angle_deg if along_x else angle_deg + 90.0
    sign = 1.0 if along_x else -1.0   # along y: across is -x (the frame turned by 90 degrees)
    return [RowClass(alpha, g * scale, sign * b * scale, period, pitch, 0.0) for b in (lower, upper)]


def _row_vertices(rc: RowClass, row: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(J, M)`` u and v of rows ``row (J,)`` covering ``[lo, hi]`` along."""
    k = len(rc.u)
    start = rc.u[0] + row * rc.shift
    m0 = np.floor((lo - start) / rc.period) - 1.0
    reps = int(math.ceil((hi - lo) / rc.period)) + 3
    cyc = (m0[:, None] + np.arange(reps)[None, :]) * rc.period + (row * rc.shift)[:, None]
    u = (cyc[:, :, None] + rc.u[None, None, :]).reshape(len(row), reps * k)
    v = np.broadcast_to(np.tile(rc.v, reps)[None, :], u.shape) + (row * rc.pitch)[:, None]
    return u, v


def row_pieces(area, rc: RowClass) -> tuple[np.ndarray, np.ndarray]:
    """The rows of ``rc`` clipped to ``area`` (part frame): ``row (P,) int`` and their along
    extents ``ends (P, 2)`` (the rows are graphs over ``u``), sorted by row then start."""
    local = shapely.affinity.rotate(area, -rc.alpha_deg, origin=(0.0, 0.0))
    minx, miny, maxx, maxy = local.bounds
    row = np.arange(math.floor((miny - rc.v.max()) / rc.pitch) - 1,
                    math.ceil((maxy - rc.v.min()) / rc.pitch) + 2)
    u, v = _row_vertices(rc, row.astype(float), minx, maxx)
    lines = shapely.linestrings(np.stack([u, v], -1))
    shapely.prepare(local)
    cut = shapely.intersection(lines, local)
    parts, owner = shapely.get_parts(cut, return_index=True)
    keep = shapely.get_type_id(parts) == 1
    parts, owner = parts[keep], owner[keep]
    parts_ok = shapely.length(parts) > MIN_SPAN
    parts, owner = parts[parts_ok], owner[parts_ok]
    if len(parts) == 0:
        return np.zeros(0, int), np.zeros((0, 2))
    xy, which = shapely.get_coordinates(parts, return_index=True)
    starts = np.r_[0, np.flatnonzero(np.diff(which)) + 1]
    ends = np.column_stack([np.minimum.reduceat(xy[:, 0], starts), np.maximum.reduceat(xy[:, 0], starts)])
    r = row[owner]
    order = np.lexsort((ends[:, 0], r))
    return r[order], ends[order]


# ---------------------------------------------------------------- passes

def class_passes(area, rc: RowClass, fit: PatternFit, u_deg: float, feature: Feature,
                 speed: float, phase: int = 0) -> list[Pass]:
    """The rows of one class laid by ``fit``'s nozzles: per head row, one chained pass per
    polyline edge that some nozzle deposits on, serpentine (every other head row backwards)."""
    row, ends = row_pieces(area, rc)
    if len(row) == 0:
        return []
    first = {}
    for k, j in zip(fit.members, fit.rows):   # one nozzle per row offset for the tiling
        first.setdefault(j, k)
    n_all = max(fit.members) + 1
    lat = np.full(n_all, np.nan)
    lat[list(first.values())] = np.array(list(first.keys()), float) * rc.pitch
    band = Band(0.0, rc.pitch, lat, np.zeros(n_all))
    rank, g, by_residue = band_tiling(band, rc.pitch)
    order_m = band.members                                 # members by row offset
    q = by_residue[((row - phase) // g) % len(order_m)]
    nozzle = order_m[q]
    j_of = dict(zip(fit.members, fit.rows))
    a_of = dict(zip(fit.members, fit.ahead))
    head_row = row - rank[q] - j_of[int(order_m[0])]
    head_row, nozzle = _lone_rows_shared(fit, first, row, head_row, nozzle, ends)
    head_row, nozzle, ends = _share_rows(fit, head_row, nozzle, ends)
    lead = np.array([a_of[int(k)] for k in nozzle])
    on, off = ends[:, 0] - lead, ends[:, 1] - lead          # nozzle 1's along positions
    order = np.lexsort((on, head_row))
    head_row, nozzle, on, off = head_row[order], nozzle[order], on[order], off[order]
    cuts = np.flatnonzero(np.diff(head_row)) + 1
    starts = np.r_[0, cuts]
    stops = np.r_[cuts, len(head_row)]
    out: list[Pass] = []
    forward = True
    for a, b in zip(starts.tolist(), stops.tolist()):
        out += _head_row_passes(rc, int(head_row[a]), nozzle[a:b], on[a:b], off[a:b], u_deg,
                                feature, speed, forward)
        forward = not forward
    return out


def _lone_rows_shared(fit: PatternFit, first: dict, row: np.ndarray, head_row: np.ndarray,
                      nozzle: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Head rows that lay a single row by a nozzle of its own (where the tiling's blocks
    leave a row over) moved to lay it by the largest group of nozzles on one row offset
    (:func:`_share_rows`: they lay its parts at once) where that head row is shorter.
    ``first`` maps a row offset to the nozzle that stands for it; ``row``, ``head_row``,
    ``nozzle (P,)`` and ``ends (P, 2)`` the row pieces."""
    j_of = dict(zip(fit.members, fit.rows))
    a_of = dict(zip(fit.members, fit.ahead))
    sizes = {j: sum(1 for k in fit.members if j_of[k] == j) for j in first}
    js = max(first, key=lambda j: (sizes[j], -abs(j), -j))
    if sizes[js] < 2:
        return head_row, nozzle
    group = sorted((k for k in fit.members if j_of[k] == js), key=lambda k: (a_of[k], k))
    alpha = np.array([a_of[k] for k in group])
    part = np.arange(len(group) + 1) / len(group)
    head_row, nozzle = head_row.copy(), nozzle.copy()
    taken = set(head_row.tolist())
    for h in sorted(taken):
        sel = np.flatnonzero(head_row == h)
        r = int(row[sel[0]])
        if (row[sel] != r).any() or j_of[int(nozzle[sel[0]])] == js or r - js in taken:
            continue
        a, b = ends[sel, 0], ends[sel, 1]
        cuts = a[:, None] + (b - a)[:, None] * part[None, :]          # (p, m + 1)
        shared = (cuts[:, 1:] - alpha).max() - (cuts[:, :-1] - alpha).min()
        if shared < b.max() - a.min() - MIN_SPAN:
            head_row[sel] = r - js
            nozzle[sel] = first[js]
            taken.add(r - js)
    return head_row, nozzle


def _share_rows(fit: PatternFit, head_row: np.ndarray, nozzle: np.ndarray, ends: np.ndarray):
    """Pieces of a row that several nozzles lie on (the same row offset, whole periods apart
    along) split into equal parts, the first to the nozzle farthest behind: each nozzle's part
    is under the head at the same time, so the head row is shorter than the row."""
    j_of = dict(zip(fit.members, fit.rows))
    a_of = dict(zip(fit.members, fit.ahead))
    keep = np.ones(len(nozzle), bool)
    rows, nozzles, pieces = [], [], []
    for rep in sorted(set(nozzle.tolist())):
        group = sorted((k for k in fit.members if j_of[k] == j_of[rep]), key=lambda k: (a_of[k], k))
        if len(group) == 1:
            continue
        m = len(group)
        sel = nozzle == rep
        keep &= ~sel
        a, b = ends[sel, 0], ends[sel, 1]
        cuts = a[:, None] + (b - a)[:, None] * (np.arange(m + 1) / m)[None, :]   # (p, m + 1)
        pieces.append(np.stack([cuts[:, :-1], cuts[:, 1:]], -1).reshape(-1, 2))
        rows.append(np.repeat(head_row[sel], m))
        nozzles.append(np.tile(np.array(group), int(sel.sum())))
    return (np.concatenate([head_row[keep], *rows]), np.concatenate([nozzle[keep], *nozzles]),
            np.concatenate([ends[keep], *pieces]))


def _head_row_passes(rc: RowClass, head_row: int, nozzle: np.ndarray, on: np.ndarray,
                     off: np.ndarray, u_deg: float, feature: Feature, speed: float,
                     forward: bool) -> list[Pass]:
    """Nozzle 1 along row ``head_row`` over its pieces' extents; the pieces ``(nozzle, on, off)``
    in nozzle 1's along coordinate."""
    lo, hi = float(on.min()), float(off.max())
    u, v = _row_vertices(rc, np.array([float(head_row)]), lo, hi)
    u, v = u[0], v[0]
    inside = (u > lo) & (u < hi)
    uu = np.r_[lo, u[inside], hi]
    vv = np.interp(uu, u, v)
    pts = rotate(np.column_stack([uu, vv]), rc.alpha_deg)          # part frame (E + 1, 2)
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    factor = seg_len / np.maximum(np.diff(uu), 1e-12)               # arc length per along
    s_on = (np.maximum(on[None, :], uu[:-1, None]) - uu[:-1, None]) * factor[:, None]   # (E, P)
    s_off = (np.minimum(off[None, :], uu[1:, None]) - uu[:-1, None]) * factor[:, None]
    edge, col = np.nonzero((s_off - s_on > MIN_SPAN) & (seg_len > MIN_SPAN)[:, None])
    if len(edge) == 0:
        return []
    a, b = s_on[edge, col], s_off[edge, col]
    length = seg_len[edge]
    direction = seg[edge] / length[:, None]
    origin = pts[edge]
    if not forward:   # the edges in reverse, each from its far end
        a, b, direction, origin = length - b, length - a, -direction, pts[edge + 1]
    k = nozzle[col]
    order = np.lexsort((k, a, -edge if not forward else edge))
    edge, k, a, b, length, direction, origin = (x[order] for x in (edge, k, a, b, length, direction, origin))
    cuts = np.flatnonzero(np.diff(edge)) + 1
    first, last = np.r_[0, cuts], np.r_[cuts, len(edge)] - 1
    s0 = np.minimum.reduceat(a, first)
    s1 = np.maximum.reduceat(b, first)
    e = edge[first]
    full_end = s1 >= length[first] - 1e-9
    chain = np.zeros(len(first), bool)
    chain[1:] = (np.abs(np.diff(e)) == 1) & full_end[:-1] & (s0[1:] <= 1e-9)
    spans = np.column_stack([k, a - np.repeat(s0, np.diff(np.r_[first, len(edge)])),
                             b - np.repeat(s0, np.diff(np.r_[first, len(edge)]))])
    starts = origin[first] + s0[:, None] * direction[first]
    u_deg, speed = float(u_deg), float(speed)
    return [Pass(feature, u_deg, o, d, float(l), spans[i:j + 1], speed, chain=bool(c))
            for o, d, l, i, j, c in zip(starts, direction[first], (s1 - s0).tolist(), first.tolist(),
                                        last.tolist(), chain.tolist())]


def pattern_passes(area, feature: Feature, fit: PatternFit, head: Head, angle_deg: float,
                   layer_index: int, z: float, w: float, speed: float, u_now: float,
                   cost) -> list[Pass]:
    """A sparse area's honeycomb or gyroid by ``fit``'s nozzles, or by nozzle 1 alone where
    ``cost`` (seconds of a pass list from ``u_now``) says that is cheaper."""
    if area is None or area.is_empty:
        return []
    classes = layer_classes(fit, angle_deg, layer_index, z, w)
    alone = fit.alone()

    def lay(f: PatternFit, phase: int = 0) -> list[Pass]:
        out: list[Pass] = []
        u = u_now
        for rc in classes:
            if len(f.members) > 1:
                u = nearest_angle(f.beta_deg - rc.alpha_deg, u)
            out += class_passes(area, rc, f, u, feature, speed, phase)
        return out

    if head.n == 1 or len(fit.members) == 1:
        return lay(alone)
    best, best_cost = None, math.inf
    g = max(1, int(np.gcd.reduce(np.abs(np.array(fit.rows)))))
    block = g * len(fit.members)          # rows per block of the tiling (:func:`.infill.band_tiling`)
    for phase in range(0, block, max(1, -(-block // PHASE_TRIES))):
        passes = lay(fit, phase)
        c = cost(passes)
        if c < best_cost - 1e-9:
            best, best_cost = passes, c
    laid = sum(float((p.spans[:, 2] - p.spans[:, 1]).sum()) for p in best)
    if best_cost < laid / speed:   # nozzle 1 alone needs at least this long
        return best
    single = lay(alone)
    return single if cost(single) <= best_cost else best

__all__ = ["WAVY_PATTERNS", "PatternFit", "RowClass", "class_passes", "fit_pattern",
           "layer_classes", "nominal_scale", "pattern_density", "pattern_passes", "row_pieces",
           "section_density"]

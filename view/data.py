"""What the views draw, prepared once for the PNG and the HTML page alike.

Inputs are the plain data types of :mod:`mnslice.gcode.model` (``ProgramHeader``, ``Moves``,
``Deposits``), so the drawing does not depend on how a program was read or simulated.
Everything is in the part frame: deposits per nozzle, travel of nozzle 1 (``R(-U) P``,
rotating moves sampled), the head's nozzles at one move (``nozzle_part_positions``).
Times come from :mod:`mnslice.analysis.timing` (naive when no estimate is given); rows per
layer from :class:`mnslice.analysis.moves.LayerIndex`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from mnslice.analysis.moves import LayerIndex, moving_mask, travel_mask, turning_mask
from mnslice.analysis.polylines import join_pieces, polyline_ids
from mnslice.analysis.timing import NO_FEATURE, feature_seconds, layer_seconds, naive_move_times
from mnslice.errors import MnsliceError
from mnslice.frames import machine_to_part, nozzle_part_positions, platform_angle
from mnslice.features import FEATURE_NAMES, INFILL_FEATURES, UNKNOWN_COLOR, feature_color  # noqa: F401
from mnslice.gcode.model import Deposits, Moves, ProgramHeader

# Nozzle colours: tab10 without its grey (grey is travel), then tab20's light shades.
NOZZLE_COLORS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
    "#bcbd22", "#17becf", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
    "#c49c94", "#f7b6d2", "#dbdb8d", "#9edae5",
)
OTHER_COLOR = UNKNOWN_COLOR
TRAVEL_COLOR = "#9a9a9a"
HEAD_COLOR = "#000000"
PLATFORM_COLOR = "#4d4d4d"

_ROT_SAMPLE_DEG = 2.0  # sample rotating moves every 2 degrees of U
SCALE = 100  # HTML payload: integer coordinate units per mm (0.01 mm)


def nozzle_color(k: int) -> str:
    """Colour of 0-based nozzle ``k``."""
    return NOZZLE_COLORS[k % len(NOZZLE_COLORS)]


def default_feature_names() -> tuple[str, ...]:
    """Names for ``Moves.feature`` indexes (:data:`mnslice.features.FEATURE_NAMES`)."""
    return FEATURE_NAMES


def feature_name(f: int, names=None) -> str:
    """The name of feature index ``f``; :data:`~mnslice.analysis.timing.NO_FEATURE` outside."""
    names = FEATURE_NAMES if names is None else names
    return names[f] if 0 <= f < len(names) else NO_FEATURE


def nozzle1_paths(moves: Moves, rows: np.ndarray, step_deg: float = _ROT_SAMPLE_DEG) -> list[np.ndarray]:
    """Part-frame path ``R(-U) P`` of nozzle 1 for each move row: list of ``(k, 2)`` polylines.

    Moves that turn U are sampled every ``step_deg`` degrees (they are curves in the part frame).
    """
    rows = np.asarray(rows, dtype=int)
    if len(rows) == 0:
        return []
    s = np.asarray(moves.start, float)[rows]
    e = np.asarray(moves.end, float)[rows]
    du = np.abs(e[:, 3] - s[:, 3])
    a = machine_to_part(s[:, :2], s[:, 3])
    b = machine_to_part(e[:, :2], e[:, 3])
    out: list[np.ndarray] = list(np.stack([a, b], axis=1))
    for i in np.flatnonzero(turning_mask(moves)[rows]):
        k = int(min(721, max(2, math.ceil(du[i] / step_deg) + 1)))
        t = np.linspace(0.0, 1.0, k)[:, None]
        p = s[i] + t * (e[i] - s[i])
        out[i] = machine_to_part(p[:, :2], p[:, 3])
    return out


def head_points(header: ProgramHeader, moves: Moves, row: int, at_end: bool = False) -> np.ndarray:
    """Every nozzle's part-frame point ``(n, 2)`` at the start (or end) of move ``row``."""
    p = (moves.end if at_end else moves.start)[row]
    return nozzle_part_positions(np.asarray(p[:2], float)[None], [float(p[3])],
                                 np.asarray(header.offsets, float))[0]


def default_head_move(index: LayerIndex, layer: int) -> int | None:
    """First depositing move of the layer, else its first move that changes X/Y/U, else None."""
    d = index.deposit_rows(layer)
    if len(d):
        return int(np.min(index.deposits.move[d]))
    m = index.move_rows(layer)
    if len(m):
        mv = m[moving_mask(index.moves)[m]]
        return int(mv[0]) if len(mv) else int(m[0])
    return None


def layer_times_from(moves: Moves, move_times: np.ndarray) -> dict[int, float]:
    """``{layer: seconds}`` for the layers of ``moves`` (see :func:`~mnslice.analysis.timing.layer_seconds`)."""
    return {i: float(t) for i, t in enumerate(layer_seconds(moves, move_times).tolist())}


def feature_times_from(moves: Moves, move_times: np.ndarray, names=None) -> dict[str, float]:
    """``{feature name: seconds}`` (see :func:`~mnslice.analysis.timing.feature_seconds`)."""
    return feature_seconds(moves, move_times, FEATURE_NAMES if names is None else names)


def format_angle(u: float) -> str:
    """``-4318.7°`` -> ``1.3° (-4318.7°)``: the platform's position, then the axis value."""
    s = f"{u:.1f}\N{DEGREE SIGN}"
    if abs(u) >= 360:
        s = f"{platform_angle(u):.1f}\N{DEGREE SIGN} ({s})"
    return s


def format_seconds(t: float | None) -> str:
    if t is None or not np.isfinite(t):
        return ""
    t = float(t)
    if t < 60:
        return f"{t:.1f} s"
    if t < 3600:
        return f"{int(t // 60)} min {int(round(t % 60)):02d} s"
    return f"{int(t // 3600)} h {int((t % 3600) // 60):02d} min"


def bbox(arrays: list[np.ndarray]) -> tuple[float, float, float, float] | None:
    """``(x0, y0, x1, y1)`` of the finite points of ``arrays`` (each ``(..., 2)``), or None."""
    pts = [np.asarray(a, float).reshape(-1, 2) for a in arrays if a is not None and np.size(a)]
    if not pts:
        return None
    p = np.concatenate(pts)
    p = p[np.all(np.isfinite(p), axis=1)]
    if not len(p):
        return None
    return float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max())


def padded(bb, radius: float) -> tuple[float, float, float, float]:
    """``bb`` with a margin, or the platform (radius, else 100 mm) when ``bb`` is None."""
    if bb is None:
        r = radius if radius and radius > 0 else 100.0
        return -1.05 * r, -1.05 * r, 1.05 * r, 1.05 * r
    x0, y0, x1, y1 = bb
    pad = 0.04 * max(x1 - x0, y1 - y0) + 2.0
    return x0 - pad, y0 - pad, x1 + pad, y1 + pad


@dataclass
class LayerData:
    """One layer as the PNG draws it (part frame)."""

    segs: list[np.ndarray]      # per nozzle (k, 2, 2)
    feats: list[np.ndarray]     # per nozzle (k,) feature index
    travel: list[np.ndarray]    # polylines
    head: np.ndarray | None     # (n, 2)
    head_u: float | None


def layer_data(header, index: LayerIndex, layer: int, head_at: int | None,
               with_travel: bool = True) -> LayerData:
    """Deposits per nozzle, travel of nozzle 1 and the head at move ``head_at`` (default:
    :func:`default_head_move`) of one layer."""
    moves, dep = index.moves, index.deposits
    d = index.deposit_rows(layer)
    a = np.asarray(dep.a, float)[d]
    b = np.asarray(dep.b, float)[d]
    nz = np.asarray(dep.nozzle, dtype=np.int64)[d]
    fe = np.asarray(dep.feature, dtype=np.int64)[d]
    per = [nz == k for k in range(int(header.nozzles))]
    segs = [np.stack([a[m], b[m]], axis=1) for m in per]
    feats = [fe[m] for m in per]
    travel: list[np.ndarray] = []
    if with_travel:
        rows = index.move_rows(layer)
        travel = nozzle1_paths(moves, rows[travel_mask(moves)[rows]])
    head, head_u = None, None
    if head_at is None:
        head_at = default_head_move(index, layer)
    if head_at is not None and len(moves):
        if not 0 <= head_at < len(moves):
            raise MnsliceError(f"move {head_at} out of range (program has {len(moves)} moves)")
        head = head_points(header, moves, head_at)
        head_u = float(moves.start[head_at, 3])
    return LayerData(segs, feats, travel, head, head_u)


def pick_layers(layers: np.ndarray, max_layers: int) -> list[int]:
    """At most ``max_layers`` evenly spread layers, always the first and the last."""
    layers = [int(x) for x in layers]
    if len(layers) <= max_layers:
        return layers
    idx = np.unique(np.round(np.linspace(0, len(layers) - 1, max(1, max_layers))).astype(int))
    return [layers[i] for i in idx]


def preview_layer(index: LayerIndex) -> int:
    """Layer for a preview: the middle one of the layers with infill, else the middle layer
    with deposits, else the middle layer."""
    from mnslice.analysis.moves import no_layers_message

    if len(index) == 0:
        raise MnsliceError(no_layers_message(index.deposits))
    dep = index.deposits
    infill = [int(f) for f in INFILL_FEATURES]
    for mask in (np.isin(np.asarray(dep.feature), infill), np.ones(len(dep.layer), bool)):
        ls = np.unique(np.asarray(dep.layer)[mask])
        ls = ls[ls >= 0]
        if len(ls):
            return int(ls[(len(ls) - 1) // 2])
    return int(index.layers[(len(index) - 1) // 2])


def program_times(program) -> tuple[np.ndarray, str]:
    """Per-move seconds of a read program (the trapezoidal estimate) and the model's name."""
    from mnslice.analysis.timing import estimate

    t = estimate(program)
    return np.asarray(t.time, float), str(t.model)


# ----------------------------------------------------------------------------- HTML payload
def _ints(a: np.ndarray, scale: float = SCALE) -> list[int]:
    a = np.asarray(a, float)
    return np.round(np.nan_to_num(a) * scale).astype(np.int64).ravel().tolist()


#: the page's coordinates are integers of ``1 / SCALE`` mm: its polylines are simplified
#: within half of that (what cannot be seen at the page's resolution, at any zoom)
DRAW_TOL = 0.5 / SCALE
#: a run of head keys merged into one straight stretch is at most this long (each key of the
#: run within ``DRAW_TOL / KEY_RUN`` of the straight, constant-speed line through its
#: neighbours, so the run as a whole stays within ``DRAW_TOL``)
KEY_RUN = 64


def _simplified(v: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polylines (vertices ``(v, 2)``, first vertex of each ``(p,)``) simplified within
    ``DRAW_TOL`` (Douglas-Peucker, every polyline keeps its ends)."""
    if len(v) <= 2 * len(first):
        return v, first
    lines = shapely.linestrings(v, indices=polyline_ids(first, len(v)))
    coords, idx = shapely.get_coordinates(shapely.simplify(lines, DRAW_TOL, preserve_topology=False),
                                          return_index=True)
    counts = np.bincount(idx, minlength=len(first))
    if len(counts) != len(first) or (counts < 2).any():    # a degenerate line: keep them all
        return v, first
    return coords, np.r_[0, np.cumsum(counts)[:-1]]


def _straight_keys(t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``(k,) bool``: the head keys to keep (times ``t (k,)``, positions ``pts (k, c)``): a key
    on the straight, constant-speed line from the key before to the key after (within
    ``DRAW_TOL / KEY_RUN``) is dropped, in runs of at most ``KEY_RUN``."""
    keep = np.ones(len(t), bool)
    if len(t) < 3:
        return keep
    dt = t[2:] - t[:-2]
    f = np.where(dt > 0, (t[1:-1] - t[:-2]) / np.where(dt > 0, dt, 1.0), 0.5)
    err = np.abs(pts[:-2] + f[:, None] * (pts[2:] - pts[:-2]) - pts[1:-1]).max(axis=1)
    inner = (err <= DRAW_TOL / KEY_RUN) & (dt > 0)
    idx = np.arange(len(inner))
    pos = idx - np.maximum.accumulate(np.where(inner, -1, idx)) - 1     # place in its run
    keep[1:-1] = ~inner | (pos % KEY_RUN == KEY_RUN - 1)
    return keep


@dataclass(frozen=True)
class ViewTimes:
    """Seconds per move ``(m,)``, per layer and per feature name, and a note on the page."""

    move: np.ndarray
    layer: dict
    feature: dict
    note: str


def view_times(moves: Moves, names, layer_times: dict | None = None,
               feature_times: dict | None = None, move_times: np.ndarray | None = None) -> ViewTimes:
    """The times a page shows: the given ones, naive estimates for what is not given."""
    naive = move_times is None
    mt = naive_move_times(moves) if naive else np.asarray(move_times, float)
    note = "" if (layer_times is not None and not naive) else "times: naive estimate (no acceleration)"
    if layer_times is None:
        layer_times = layer_times_from(moves, mt)
    else:
        layer_times = {int(k): float(v) for k, v in layer_times.items()}
        note = "" if layer_times else note
    if feature_times is None:
        feature_times = feature_seconds(moves, mt, names)
    return ViewTimes(mt, layer_times, feature_times, note)


def _nozzle_polylines(deposits: Deposits, d: np.ndarray, rows: np.ndarray, feat_of: np.ndarray,
                      kept: np.ndarray | None = None) -> dict:
    """One nozzle's deposit rows ``d`` as polylines (one per move, or, with ``kept``, the head
    keys the page keeps, one per stretch between two kept keys and feature; simplified within
    ``DRAW_TOL``): ``{"c", "s", "f", "k"}``, ``k`` the (kept) key each polyline starts at."""
    if not len(d):
        return {"c": [], "s": [], "f": [], "k": []}
    mv = np.asarray(deposits.move, dtype=np.int64)[d]
    kk = np.clip(np.searchsorted(rows, mv), 0, max(len(rows) - 1, 0)) if len(rows) \
        else np.zeros(len(d), np.int64)
    if kept is not None:   # the kept key at or before each piece's move: a straight run's
        kk = np.maximum(np.searchsorted(kept, kk, side="right") - 1, 0)   # moves join up
    feat = feat_of[d]
    v, brk, first = join_pieces(np.asarray(deposits.a, float)[d], np.asarray(deposits.b, float)[d],
                                kk * (int(feat.max(initial=0)) + 1) + feat)
    v, first = _simplified(v, first)
    return {"c": _ints(v), "s": first.tolist(), "f": feat[brk].tolist(), "k": kk[brk].tolist()}


def _travel_polylines(moves: Moves, rows: np.ndarray) -> dict:
    """Nozzle 1's travel on move ``rows`` in the part frame: ``{"c", "s"}``."""
    paths = nozzle1_paths(moves, rows)
    if not paths:
        return {"c": [], "s": []}
    lens = np.array([len(p) for p in paths])
    v, first = _simplified(np.concatenate(paths), np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(int))
    return {"c": _ints(v), "s": np.asarray(first).astype(int).tolist()}


def _head_keys(moves: Moves, rows: np.ndarray, dt: np.ndarray, lt: float | None
               ) -> tuple[dict, np.ndarray]:
    """The head (X, Y, U) at the start of the first move and at the end of each, and the time
    (ms, rescaled to the layer time ``lt`` when given), without the keys a straight stretch at
    constant speed makes redundant (:func:`_straight_keys`); and which keys those are."""
    kt = np.concatenate([[0.0], np.cumsum(dt)])
    if lt is not None and kt[-1] > 0 and np.isfinite(lt):
        kt = kt * (float(lt) / kt[-1])  # animate at the given layer time
    if len(rows):
        k = np.concatenate([moves.start[rows[:1]], moves.end[rows]])[:, [0, 1, 3]]
        k = np.where(np.isfinite(k), k, 0.0)
    else:
        k = np.zeros((len(kt), 3))
    kept = np.flatnonzero(_straight_keys(kt, k)) if len(k) == len(kt) else np.arange(len(kt))
    k, kt = k[kept], kt[kept]
    return {"t": np.round(kt * 1000).astype(np.int64).tolist(), "x": _ints(k[:, 0]),
            "y": _ints(k[:, 1]), "u": _ints(k[:, 2])}, kept


def nozzle_label(header, k: int) -> str:
    """``nozzle 3`` or, where the header names the nozzles' materials, ``nozzle 3 (TPU)``."""
    mats = tuple(getattr(header, "materials", ()) or ())
    return f"nozzle {k + 1}" + (f" ({mats[k]})" if k < len(mats) and mats[k] else "")


def part_outlines(header, pts: np.ndarray) -> list[np.ndarray]:
    """A plate's parts on a layer (contract 2's ``; mnslice:part`` lines): per part the convex
    hull ``(k, 2)`` of the layer's bead points ``pts (p, 2)`` nearest to its placement (the
    transform's translation); empty for a program of one part."""
    parts = getattr(header, "parts", ())
    if len(parts) < 2 or not len(pts):
        return []
    import shapely

    centres = np.array([np.asarray(tf, float)[:2, 3] for _, tf in parts])
    owner = np.argmin(((pts[:, None, :] - centres[None]) ** 2).sum(axis=2), axis=1)
    out = []
    for i in range(len(parts)):
        mine = pts[owner == i]
        hull = shapely.convex_hull(shapely.multipoints(mine)) if len(mine) >= 3 else None
        out.append(shapely.get_coordinates(shapely.get_exterior_ring(hull))
                   if hull is not None and hull.geom_type == "Polygon" else np.zeros((0, 2)))
    return out


def _outline_payload(header, deposits: Deposits, d: np.ndarray) -> list:
    """The page's part outlines of one layer (deposit rows ``d``): flat integer coordinates per
    part (empty lists for a program of one part)."""
    if len(getattr(header, "parts", ())) < 2 or not len(d):
        return []
    pts = np.concatenate([np.asarray(deposits.a, float)[d], np.asarray(deposits.b, float)[d]])
    return [_ints(r) for r in part_outlines(header, pts[np.isfinite(pts).all(axis=1)])]


def _layer_payload(header, index: LayerIndex, L: int, times: ViewTimes, feat_of, travel) -> dict:
    rows = np.sort(index.move_rows(L))
    d = index.deposit_rows(L)
    nozzle_of = np.asarray(index.deposits.nozzle, dtype=np.int64)[d]
    lt = times.layer.get(L)
    z = index.z(L)
    keys, kept = _head_keys(index.moves, rows, times.move[rows], lt)
    return {
        "i": L, "z": round(z, 4) if np.isfinite(z) else None,
        "t": round(float(lt), 3) if lt is not None and np.isfinite(lt) else None,
        "n": [_nozzle_polylines(index.deposits, d[nozzle_of == k], rows, feat_of, kept)
              for k in range(int(header.nozzles))],
        "tr": _travel_polylines(index.moves, rows[travel[rows]]),
        "key": keys,
        "po": _outline_payload(header, index.deposits, d),
        "raw": int(2 * len(d) + len(rows) + 1),
    }


def payload_vertices(payload: dict) -> int:
    """Vertices (and head keys) a layer's payload holds: what the page's size grows with."""
    return (sum(len(g["c"]) // 2 for g in payload["n"]) + len(payload["tr"]["c"]) // 2
            + len(payload["key"]["t"]))


class LayerKeeper:
    """The layers a page embeds, taken in order: all while their payloads hold at most
    ``max_vertices``, else every ``stride``-th (doubling the stride and dropping what it no
    longer keeps), the last layer always; :meth:`note` says what was left out."""

    def __init__(self, max_vertices: int):
        self.max, self.stride, self.count = max_vertices, 1, 0
        self.kept: dict[int, dict] = {}
        self.last: tuple[int, dict] | None = None
        self.vertices = 0

    def wants(self, position: int) -> bool:
        """Whether the layer at ``position`` (0-based, in order) is still worth building."""
        return position % self.stride == 0

    def add(self, position: int, payload: dict) -> None:
        self.count = max(self.count, position + 1)
        self.last = (position, payload)
        if not self.wants(position):
            return
        self.kept[position] = payload
        self.vertices += payload_vertices(payload)
        while self.vertices > self.max and len(self.kept) > 1:
            self.stride *= 2
            for p in [p for p in self.kept if p % self.stride]:
                self.vertices -= payload_vertices(self.kept.pop(p))

    def layers(self) -> list[dict]:
        out = dict(self.kept)
        if self.last is not None:
            out.setdefault(*self.last)
        return [out[p] for p in sorted(out)]

    def note(self) -> str:
        layers = self.layers()
        raw, drawn = sum(p["raw"] for p in layers), sum(payload_vertices(p) for p in layers)
        out = []
        if drawn < raw:
            out.append(f"drawn with {drawn:,} of {raw:,} points: straight runs merged within "
                       f"{DRAW_TOL:g} mm (the page's unit is {1 / SCALE:g} mm), nothing visible left out")
        if self.stride > 1:
            out.append(f"large program: showing every {self.stride}th layer ({len(layers)} of "
                       f"{self.count}) to keep this file small")
        return "; ".join(out)


def _extent(deposits: Deposits, radius: float) -> tuple[list[float], float]:
    """Bounding box ``[x0, y0, x1, y1]`` and largest radius of the deposits (the platform's
    when there are none)."""
    pts = np.concatenate([np.asarray(deposits.a, float), np.asarray(deposits.b, float)])
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        pts = pts[finite]
    if not len(pts):
        r = radius if radius > 0 else 100.0
        return [-r, -r, r, r], r
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    rmax = math.sqrt(float(np.einsum("ij,ij->i", pts, pts).max()))
    return [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])], rmax


def build_view_data(header: ProgramHeader, moves: Moves, deposits: Deposits, *,
                    times: ViewTimes | None = None, feature_names=None,
                    max_vertices: int = 2_000_000, fit: str = "part") -> dict:
    """The JSON-able payload that :func:`mnslice.view.html.write_html` embeds (see there).

    ``times``: from :func:`view_times` (default: naive estimates); ``feature_names`` map
    ``feature`` indexes (default: the reader's ``FEATURE_NAMES``).
    """
    index = LayerIndex(moves, deposits)
    names = tuple(default_feature_names() if feature_names is None else feature_names)
    other = len(names)  # feature index for deposits outside any ;TYPE: run
    n = int(header.nozzles)
    times = times or view_times(moves, names)
    feat_of = np.asarray(deposits.feature, dtype=np.int64)
    feat_of = np.where((feat_of >= 0) & (feat_of < other), feat_of, other)
    travel = travel_mask(moves)
    keeper = LayerKeeper(max_vertices)
    for pos, L in enumerate(int(x) for x in index.layers):
        if keeper.wants(pos) or pos == len(index) - 1:
            keeper.add(pos, _layer_payload(header, index, L, times, feat_of, travel))
    out_layers, note = keeper.layers(), keeper.note()
    R = float(header.platform_radius or 0.0)
    box, rmax = _extent(deposits, R)
    lengths = np.bincount(np.asarray(deposits.nozzle, dtype=np.int64), weights=deposits.length,
                          minlength=n)[:n]
    total_time = float(sum(times.layer.values())) if times.layer else float(np.sum(times.move))
    return page_data(header, names, times, np.unique(feat_of).tolist(), box, rmax, lengths,
                     total_time, len(index), note, out_layers, fit)


FITS = ("part", "platform")


def check_fit(fit: str) -> str:
    """``fit`` if it names a view extent (:data:`FITS`), else the one-line error."""
    if fit not in FITS:
        raise MnsliceError(f"--fit must be part or platform, not {fit!r}")
    return fit


def page_data(header, names, times: ViewTimes, deposit_features: list[int], box, rmax: float,
              lengths, total_time: float, program_layers: int, note: str, out_layers: list,
              fit: str = "part") -> dict:
    """The page's payload around its layers (:func:`build_view_data`; the streamed page);
    ``fit``: what the page opens zoomed to (``part`` or ``platform``)."""
    n = int(header.nozzles)
    R = float(header.platform_radius or 0.0)
    ft = times.feature
    present = sorted(set(deposit_features) | {names.index(f) for f in ft if f in names})
    labels = list(names) + [NO_FEATURE]
    return {
        "version": 1,
        "source": str(header.source or ""),
        "nozzles": n,
        "offsets": np.round(np.asarray(header.offsets, float), 4).tolist(),
        "line_width": float(header.line_width or 0.45),
        "platform_radius": R,
        "scale": SCALE,
        "colors": [nozzle_color(k) for k in range(n)],
        "labels": [nozzle_label(header, k) for k in range(n)],
        "fit": check_fit(fit),
        "features": labels,
        "feature_colors": [feature_color(f) for f in names] + [OTHER_COLOR],
        "features_present": [int(f) for f in present],
        "feature_times": [round(float(ft[f]), 3) if f in ft else None for f in labels],
        "nozzle_length_mm": np.round(lengths, 1).tolist(),
        "total_time": round(total_time, 3),
        "program_layers": program_layers,
        "bbox": [round(x, 3) for x in box],
        "rmax": round(rmax, 3),
        "note": note,
        "times_note": times.note,
        "layers": out_layers,
    }


def stream_view_data(path, *, jobs: int = 1, max_vertices: int = 2_000_000,
                     fit: str = "part") -> tuple[dict, int]:
    """The page's payload of a program file read chunk by chunk (:mod:`mnslice.analysis.stream`):
    a first pass for the times and what each layer holds, a second for the embedded layers'
    drawing; no pass holds more than a few chunks. The animation moves at each move's naive
    time, scaled to its layer's trapezoidal time. Returns ``(payload, layers with content)``."""
    import multiprocessing

    from mnslice.analysis.simulate import deposits_of
    from mnslice.analysis.stream import stream_figures
    from mnslice.gcode.reader import ChunkReader

    header, first, figs, _ = stream_figures(path, jobs=jobs)
    names = tuple(first.feature_names) if first is not None else default_feature_names()
    other = len(names)
    counts = figs["layer_counts"]
    layers = sorted(L for L, (d, m) in counts.items() if d or m)
    if not layers:
        from types import SimpleNamespace

        from mnslice.analysis.moves import no_layers_message
        raise MnsliceError(f"{path}: "
                           f"{no_layers_message(SimpleNamespace(move=range(figs['deposit_count'])))}")
    position = {L: i for i, L in enumerate(layers)}
    keeper = LayerKeeper(max_vertices)
    layer_t = {L: float(t) for L, t in enumerate(figs["time_by_layer_s"])}
    out: dict = {}
    pool = None
    try:
        if jobs > 1 and "fork" in multiprocessing.get_all_start_methods():
            pool = multiprocessing.get_context("fork").Pool(jobs)
        for prog in ChunkReader(path).chunks(pool, window=jobs):
            mine = [L for L in range(prog.first_layer, prog.first_layer + len(prog.layers))
                    if L in position and L not in out
                    and (keeper.wants(position[L]) or position[L] == len(layers) - 1)]
            if not mine:
                continue
            mv = prog.moves
            dep = (mv.e > 0) & moving_mask(mv)[:, None]
            deposits = deposits_of(prog, dep, 1.0)
            shift = prog.first_layer
            moves = Moves(**{**mv.__dict__, "layer": np.where(mv.layer >= 0, mv.layer + shift, -1)})
            deposits = Deposits(**{**deposits.__dict__,
                                   "layer": np.where(deposits.layer >= 0, deposits.layer + shift, -1)})
            index = LayerIndex(moves, deposits)
            times = ViewTimes(naive_move_times(moves), layer_t, figs["time_by_feature_s"], "")
            feat_of = np.asarray(deposits.feature, dtype=np.int64)
            feat_of = np.where((feat_of >= 0) & (feat_of < other), feat_of, other)
            travel = travel_mask(moves)
            for L in mine:
                out[L] = True
                keeper.add(position[L], _layer_payload(header, index, L, times, feat_of, travel))
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
    R = float(header.platform_radius or 0.0)
    lo, hi, r2 = figs["extent"]
    if lo is None:
        r = R if R > 0 else 100.0
        box, rmax = [-r, -r, r, r], r
    else:
        box, rmax = [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])], math.sqrt(r2)
    present = [f if 0 <= f < other else other for f in figs["features_present"]]
    times = ViewTimes(np.zeros(0), layer_t, figs["time_by_feature_s"], "")
    data = page_data(header, names, times, sorted(set(present)), box, rmax,
                     np.asarray(figs["deposited_mm_by_nozzle"], float), float(sum(layer_t.values())),
                     len(layers), keeper.note(), keeper.layers(), fit)
    return data, len(layers)

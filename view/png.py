"""Static PNG views of a program: one layer, a contact sheet, or one PNG per layer.

Inputs are the plain data types of :mod:`mnslice.gcode.model` (``ProgramHeader``, ``Moves``,
``Deposits``), so the drawing does not depend on how a program was read or simulated.
Everything is drawn in the part frame: deposits per nozzle (one ``LineCollection`` each),
travel of nozzle 1 (``R(-U) P``, rotating moves sampled), the head's nozzles at one move
(``nozzle_part_positions``) and the platform circle (a circle about the part origin).

Matplotlib is used through its object API (``Figure`` + ``FigureCanvasAgg``): no pyplot,
no global backend state, safe in threads and in tests.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mnslice.errors import MnsliceError
from mnslice.files import make_folder, write_bytes_atomically
from mnslice.frames import machine_to_part, nozzle_part_positions
from mnslice.gcode.model import FEATURES, Deposits, Moves, ProgramHeader

# Nozzle colours: tab10 without its grey (grey is travel), then tab20's light shades.
NOZZLE_COLORS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
    "#bcbd22", "#17becf", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
    "#c49c94", "#f7b6d2", "#dbdb8d", "#9edae5",
)
# PrusaSlicer's G-code viewer colours per feature (same order as FEATURES).
FEATURE_COLORS = ("#ff7d38", "#ffe64d", "#b03029", "#9654cc", "#f04040", "#00876e")
_EXTRA_FEATURE_COLORS = {
    "Overhang perimeter": "#0000ff", "Bridge infill": "#4d80ba", "Gap fill": "#aaaaaa",
    "Support material": "#00c000", "Support material interface": "#008000",
    "Wipe tower": "#b3e3ab", "Ironing": "#ff8c69", "Custom": "#5ed194",
}
TRAVEL_COLOR = "#9a9a9a"
HEAD_COLOR = "#000000"
PLATFORM_COLOR = "#4d4d4d"

INFILL_FEATURES = ("Internal infill", "Solid infill", "Top solid infill")
_ROT_SAMPLE_DEG = 2.0  # sample rotating moves every 2 degrees of U


def nozzle_color(k: int) -> str:
    """Colour of 0-based nozzle ``k``."""
    return NOZZLE_COLORS[k % len(NOZZLE_COLORS)]


def default_feature_names() -> tuple[str, ...]:
    """Names for ``Moves.feature`` indexes: the reader's list when present (``FEATURES`` first)."""
    try:
        from mnslice.gcode.reader import FEATURE_NAMES

        return tuple(FEATURE_NAMES)
    except Exception:  # noqa: BLE001  reader absent or broken: the contract names suffice
        return tuple(FEATURES)


def feature_color(name: str) -> str:
    if name in FEATURES:
        return FEATURE_COLORS[FEATURES.index(name)]
    return _EXTRA_FEATURE_COLORS.get(name, "#808080")


def feature_name(f: int, names=None) -> str:
    names = FEATURES if names is None else names
    return names[f] if 0 <= f < len(names) else "other"


# ----------------------------------------------------------------------------- data prep
def no_layers_message(deposits: Deposits) -> str:
    """Why a program has no layer to draw: no layer marker before any of its moves."""
    d = len(deposits.move)
    if d == 0:
        return "program has no layers (no ;LAYER_CHANGE or ;LAYER: markers and no deposits)"
    return (f"program has no layer markers (;LAYER_CHANGE or ;LAYER:) before its moves, "
            f"so none of its {d} deposits belongs to a layer")


class LayerIndex:
    """Rows of ``Moves`` and ``Deposits`` per layer (built once: sort by layer, stable)."""

    def __init__(self, moves: Moves, deposits: Deposits):
        self.moves = moves
        self.deposits = deposits
        ml = np.asarray(moves.layer, dtype=np.int64)
        dl = np.asarray(deposits.layer, dtype=np.int64)
        self.layers = np.unique(np.concatenate([ml[ml >= 0], dl[dl >= 0]])).astype(int)
        self._m_order = np.argsort(ml, kind="stable")
        self._m_sorted = ml[self._m_order]
        self._d_order = np.argsort(dl, kind="stable")
        self._d_sorted = dl[self._d_order]

    def __len__(self) -> int:
        return len(self.layers)

    def move_rows(self, layer: int) -> np.ndarray:
        lo, hi = np.searchsorted(self._m_sorted, [layer, layer + 1])
        return self._m_order[lo:hi]

    def deposit_rows(self, layer: int) -> np.ndarray:
        lo, hi = np.searchsorted(self._d_sorted, [layer, layer + 1])
        return self._d_order[lo:hi]

    def z(self, layer: int) -> float:
        """Print Z of a layer: median deposit Z, else the highest move end Z of the layer."""
        d = self.deposit_rows(layer)
        if len(d):
            return float(np.median(self.deposits.z[d]))
        m = self.move_rows(layer)
        return float(np.max(self.moves.end[m, 2])) if len(m) else float("nan")

    def check(self, layer: int) -> None:
        """Raise a one-line :class:`MnsliceError` unless ``layer`` is in the program."""
        if len(self.layers) == 0:
            raise MnsliceError(no_layers_message(self.deposits))
        if layer not in set(self.layers.tolist()):
            n = len(self.layers)
            if self.layers[0] == 0 and self.layers[-1] == n - 1:
                raise MnsliceError(f"layer {layer} out of range (program has {n} layers)")
            raise MnsliceError(f"layer {layer} not in program (layers {self.layers[0]}.."
                               f"{self.layers[-1]}, {n} in all)")


def moving_mask(moves: Moves) -> np.ndarray:
    """``(m,) bool``: the move changes X, Y or U."""
    d = np.abs(np.asarray(moves.end, float) - np.asarray(moves.start, float))
    return (d[:, 0] > 1e-9) | (d[:, 1] > 1e-9) | (d[:, 3] > 1e-9)


def travel_mask(moves: Moves) -> np.ndarray:
    """``(m,) bool``: travel = changes X, Y or U and no nozzle has a positive E."""
    e = np.asarray(moves.e, float).reshape(len(moves), -1)
    return moving_mask(moves) & ~np.any(e > 0, axis=1)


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
    for i in np.flatnonzero(du > 1e-9):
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


def naive_move_times(moves: Moves) -> np.ndarray:
    """Per-move seconds without acceleration (contract F rule), plus dwells: ``(m,)``.

    X/Y/Z move: XYZ distance of nozzle 1 / F; U-only: degrees / F; extruder-only: sum of all
    drives' |E| / F. F is per minute.
    """
    s = np.asarray(moves.start, float)
    e = np.asarray(moves.end, float)
    f = np.asarray(moves.feed, float) / 60.0
    dxyz = np.linalg.norm(e[:, :3] - s[:, :3], axis=1)
    du = np.abs(e[:, 3] - s[:, 3])
    de = np.abs(np.asarray(moves.e, float).reshape(len(moves), -1)).sum(axis=1)
    amount = np.where(dxyz > 1e-12, dxyz, np.where(du > 1e-12, du, de))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where((f > 0) & (amount > 0), amount / np.where(f > 0, f, 1.0), 0.0)
    return t + np.nan_to_num(np.asarray(moves.dwell, float))


def layer_times_from(moves: Moves, move_times: np.ndarray) -> dict[int, float]:
    """Sum of move times per layer index (``layer >= 0``)."""
    lay = np.asarray(moves.layer, dtype=np.int64)
    out: dict[int, float] = {}
    ok = lay >= 0
    if ok.any():
        u, inv = np.unique(lay[ok], return_inverse=True)
        sums = np.bincount(inv, weights=np.asarray(move_times, float)[ok])
        out = {int(a): float(b) for a, b in zip(u, sums)}
    return out


def feature_times_from(moves: Moves, move_times: np.ndarray, names=None) -> dict[str, float]:
    """Seconds per feature name (moves outside any ``;TYPE:`` run are left out), names' order."""
    fe = np.asarray(moves.feature, dtype=np.int64)
    t = np.asarray(move_times, float)
    out: dict[str, float] = {}
    for i, name in enumerate(FEATURES if names is None else names):
        m = fe == i
        if m.any():
            out[name] = float(t[m].sum())
    return out


def format_angle(u: float) -> str:
    """``-4318.7°`` -> ``1.3° (-4318.7°)``: the platform's position, then the axis value."""
    s = f"{u:.1f}\N{DEGREE SIGN}"
    if abs(u) >= 360:
        s = f"{u % 360.0:.1f}\N{DEGREE SIGN} ({s})"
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


def _bbox(arrays: list[np.ndarray]) -> tuple[float, float, float, float] | None:
    pts = [np.asarray(a, float).reshape(-1, 2) for a in arrays if a is not None and np.size(a)]
    if not pts:
        return None
    p = np.concatenate(pts)
    p = p[np.all(np.isfinite(p), axis=1)]
    if not len(p):
        return None
    return float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max())


def _padded(bb, radius: float) -> tuple[float, float, float, float]:
    if bb is None:
        r = radius if radius and radius > 0 else 100.0
        return -1.05 * r, -1.05 * r, 1.05 * r, 1.05 * r
    x0, y0, x1, y1 = bb
    pad = 0.04 * max(x1 - x0, y1 - y0) + 2.0
    return x0 - pad, y0 - pad, x1 + pad, y1 + pad


def save_png(fig, path, **savefig_kwargs) -> Path:
    """Encode ``fig`` as PNG in memory, then write the bytes atomically (the encoder seeks, so a
    pipe or FIFO could not take it directly); returns the path."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig_kwargs)
    return write_bytes_atomically(path, buf.getvalue(), make_parents=True)


def _atomic_save(fig, path: Path, dpi: float) -> Path:
    return save_png(fig, path, dpi=dpi, metadata={"Software": "mnslice"})


def _new_figure(figsize, dpi):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


@dataclass
class _LayerData:
    segs: list[np.ndarray]      # per nozzle (k, 2, 2)
    feats: list[np.ndarray]     # per nozzle (k,) feature index
    travel: list[np.ndarray]    # polylines
    head: np.ndarray | None     # (n, 2)
    head_u: float | None


def _layer_data(header, index: LayerIndex, layer: int, head_at: int | None,
                with_travel: bool = True) -> _LayerData:
    moves, dep = index.moves, index.deposits
    n = int(header.nozzles)
    d = index.deposit_rows(layer)
    a = np.asarray(dep.a, float)[d]
    b = np.asarray(dep.b, float)[d]
    nz = np.asarray(dep.nozzle, dtype=np.int64)[d]
    fe = np.asarray(dep.feature, dtype=np.int64)[d]
    segs, feats = [], []
    for k in range(n):
        m = nz == k
        segs.append(np.stack([a[m], b[m]], axis=1))
        feats.append(fe[m])
    travel: list[np.ndarray] = []
    if with_travel:
        rows = index.move_rows(layer)
        rows = rows[travel_mask(moves)[rows]]
        travel = nozzle1_paths(moves, rows)
    head, head_u = None, None
    if head_at is None:
        head_at = default_head_move(index, layer)
    if head_at is not None and len(moves):
        if not 0 <= head_at < len(moves):
            raise MnsliceError(f"move {head_at} out of range (program has {len(moves)} moves)")
        head = head_points(header, moves, head_at)
        head_u = float(moves.start[head_at, 3])
    return _LayerData(segs, feats, travel, head, head_u)


def _linewidth_pts(ax, fig, header, lim) -> float:
    """Bead width in points at the current scale, clamped to [0.25, 3]."""
    x0, y0, x1, y1 = lim
    pos = ax.get_position()
    w_in = pos.width * fig.get_figwidth()
    h_in = pos.height * fig.get_figheight()
    pts_per_mm = min(w_in / max(x1 - x0, 1e-9), h_in / max(y1 - y0, 1e-9)) * 72.0
    return float(np.clip(0.9 * float(header.line_width or 0.45) * pts_per_mm, 0.25, 3.0))


def _draw_platform(ax, radius: float, lw: float = 0.8):
    from matplotlib.patches import Circle

    if not radius or radius <= 0:
        return
    ax.add_patch(Circle((0, 0), radius, fill=False, ec=PLATFORM_COLOR, lw=lw, ls="--", zorder=0.5))
    ax.plot([0], [0], marker="+", color=PLATFORM_COLOR, ms=6, zorder=0.5)
    # reference mark: the platform's (= part frame's) +X direction on the rim
    ax.plot([0.95 * radius, 1.05 * radius], [0, 0], color=PLATFORM_COLOR, lw=1.5, zorder=0.5)


def _draw_layer_on(ax, fig, header, data: _LayerData, lim, *, travel: bool, head: bool,
                   labels: bool, min_lw: float = 0.25):
    from matplotlib.collections import LineCollection

    ax.set_xlim(lim[0], lim[2])
    ax.set_ylim(lim[1], lim[3])
    ax.set_aspect("equal", adjustable="box")
    lw = max(min_lw, _linewidth_pts(ax, fig, header, lim))
    _draw_platform(ax, float(header.platform_radius), lw=0.6 if not labels else 0.8)
    if travel and data.travel:
        ax.add_collection(LineCollection(data.travel, colors=TRAVEL_COLOR, linewidths=0.4,
                                         alpha=0.5, zorder=1, label="_travel"))
    for k, segs in enumerate(data.segs):
        if len(segs):
            ax.add_collection(LineCollection(segs, colors=nozzle_color(k), linewidths=lw,
                                             capstyle="butt", zorder=2 + 0.01 * k))
    if head and data.head is not None:
        h = data.head
        poly = np.vstack([h, h[:1]]) if len(h) >= 3 else h
        ax.plot(poly[:, 0], poly[:, 1], color=HEAD_COLOR, lw=0.9, zorder=5)
        ax.scatter(h[:, 0], h[:, 1], s=30 if labels else 8, c=[nozzle_color(k) for k in range(len(h))],
                   edgecolors=HEAD_COLOR, linewidths=0.8, zorder=6)
        if labels:
            for k, (x, y) in enumerate(h):
                ax.annotate(str(k + 1), (x, y), xytext=(4, 4), textcoords="offset points",
                            fontsize=8, color=HEAD_COLOR, zorder=7)


# ----------------------------------------------------------------------------- public API
def layer_figure(header: ProgramHeader, moves: Moves, deposits: Deposits, layer: int, *,
                 head_at: int | None = None, title_extra: str = "", layer_time_s: float | None = None,
                 figsize: tuple[float, float] = (10.0, 8.0), dpi: float = 100,
                 extent: str = "auto", travel: bool = True, feature_names=None,
                 _index: LayerIndex | None = None):
    """The matplotlib ``Figure`` that :func:`render_layer` saves (for tests and embedding)."""
    from matplotlib.lines import Line2D

    index = _index or LayerIndex(moves, deposits)
    index.check(layer)
    data = _layer_data(header, index, layer, head_at, with_travel=travel)
    R = float(header.platform_radius or 0.0)
    bb = _bbox(data.segs + ([data.head] if data.head is not None else []))
    if extent not in ("part", "platform", "auto"):
        raise MnsliceError(f"extent must be part, platform or auto, not {extent!r}")
    if extent == "auto":  # whole platform when the layer spans at least half its radius
        big = bb is not None and R > 0 and max(bb[2] - bb[0], bb[3] - bb[1]) >= 0.5 * R
        extent = "platform" if (big or bb is None) else "part"
    if extent == "platform":
        lim = _padded(None, R)
        if bb is not None:  # and anything that sticks out of it
            lim = (min(lim[0], bb[0]), min(lim[1], bb[1]), max(lim[2], bb[2]), max(lim[3], bb[3]))
    else:
        lim = _padded(bb, R)
    fig = _new_figure(figsize, dpi)
    ax = fig.add_axes((0.08, 0.07, 0.68, 0.84))
    _draw_layer_on(ax, fig, header, data, lim, travel=travel, head=True, labels=True)
    ax.set_xlabel("part X [mm]")
    ax.set_ylabel("part Y [mm]")
    ax.grid(True, lw=0.3, alpha=0.4)
    n = int(header.nozzles)
    handles = [Line2D([], [], color=nozzle_color(k), lw=2.5, label=f"nozzle {k + 1}") for k in range(n)]
    if travel:
        handles.append(Line2D([], [], color=TRAVEL_COLOR, lw=1, alpha=0.6, label="travel (nozzle 1)"))
    if data.head is not None:
        handles.append(Line2D([], [], color=HEAD_COLOR, lw=1, marker="o", mfc="white",
                              label=f"head (U = {format_angle(data.head_u)})"))
    handles.append(Line2D([], [], color=PLATFORM_COLOR, lw=1, ls="--", label="platform"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8,
              frameon=False, borderaxespad=0.0)
    # per-nozzle deposited length and features in this layer, under the legend
    lines = []
    for k, segs in enumerate(data.segs):
        L = float(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1).sum()) if len(segs) else 0.0
        lines.append(f"n{k + 1}: {L / 1000:.2f} m")
    fe = np.unique(np.concatenate(data.feats)) if data.feats else np.array([], int)
    if len(fe):
        lines.append("")
        names = default_feature_names() if feature_names is None else feature_names
        lines += [feature_name(int(f), names) for f in fe]
    ax.text(1.02, 0.0, "\n".join(lines), transform=ax.transAxes, fontsize=7, va="bottom",
            ha="left", family="monospace")
    z = index.z(layer)
    title = f"layer {layer}   Z = {z:.3f} mm"
    if layer_time_s is not None:
        title += f"   time {format_seconds(layer_time_s)}"
    if title_extra:
        title += f"   {title_extra}"
    ax.set_title(title, fontsize=10)
    if header.source:
        fig.text(0.99, 0.005, f"{header.source}  ({n} nozzles)", ha="right", va="bottom",
                 fontsize=7, color="#666666")
    return fig


def render_layer(header: ProgramHeader, moves: Moves, deposits: Deposits, layer: int, path, *,
                 head_at: int | None = None, title_extra: str = "", layer_time_s: float | None = None,
                 figsize: tuple[float, float] = (10.0, 8.0), dpi: float = 100, extent: str = "auto",
                 travel: bool = True, feature_names=None, _index: LayerIndex | None = None) -> Path:
    """Draw one layer in the part frame to a PNG (``figsize * dpi`` pixels); returns the path.

    ``head_at`` is a ``Moves`` row (default: the layer's first depositing move); the head is
    drawn at the start of that move. ``extent``: ``"part"`` (fit the layer), ``"platform"``
    (the whole platform) or ``"auto"`` (platform when the layer spans >= half its radius).
    """
    fig = layer_figure(header, moves, deposits, layer, head_at=head_at, title_extra=title_extra,
                       layer_time_s=layer_time_s, figsize=figsize, dpi=dpi, extent=extent,
                       travel=travel, feature_names=feature_names, _index=_index)
    return _atomic_save(fig, Path(path), dpi)


def pick_layers(layers: np.ndarray, max_layers: int) -> list[int]:
    """At most ``max_layers`` evenly spread layers, always the first and the last."""
    layers = [int(x) for x in layers]
    if len(layers) <= max_layers:
        return layers
    idx = np.unique(np.round(np.linspace(0, len(layers) - 1, max(1, max_layers))).astype(int))
    return [layers[i] for i in idx]


def render_contact_sheet(header: ProgramHeader, moves: Moves, deposits: Deposits, path,
                         layers=None, max_layers: int = 36, *, layer_times: dict | None = None,
                         cell_in: float = 2.4, dpi: float = 100, travel: bool = False,
                         _index: LayerIndex | None = None) -> Path:
    """A grid of small layer plots (same scale for all) to one PNG; returns the path.

    ``layers``: iterable of layer indexes (default all); more than ``max_layers`` are thinned
    evenly. ``layer_times``: optional ``{layer: seconds}`` shown in each cell title.
    """
    from matplotlib.lines import Line2D

    index = _index or LayerIndex(moves, deposits)
    if len(index) == 0:
        raise MnsliceError(no_layers_message(index.deposits))
    if layers is None:
        chosen = pick_layers(index.layers, max_layers)
    else:
        chosen = [int(x) for x in layers]
        for L in chosen:
            index.check(L)
        chosen = pick_layers(np.asarray(chosen), max_layers)
    datas = [_layer_data(header, index, L, None, with_travel=travel) for L in chosen]
    lim = _padded(_bbox([s for d in datas for s in d.segs]), float(header.platform_radius))
    k = len(chosen)
    cols = int(math.ceil(math.sqrt(k)))
    rows = int(math.ceil(k / cols))
    top_in, bottom_in = 0.45, 0.35
    fig = _new_figure((cols * cell_in, rows * cell_in + top_in + bottom_in), dpi)
    H = fig.get_figheight()
    cell_h = cell_in / H
    for i, (L, data) in enumerate(zip(chosen, datas)):
        r, c = divmod(i, cols)
        ax = fig.add_axes((c / cols + 0.01, 1 - top_in / H - (r + 1) * cell_h + 0.02 * cell_h,
                           1 / cols - 0.02, cell_h * 0.84))
        _draw_layer_on(ax, fig, header, data, lim, travel=travel, head=False, labels=False,
                       min_lw=0.6)
        ax.set_xticks([])
        ax.set_yticks([])
        t = f"L{L}  z {index.z(L):.2f}"
        if layer_times and L in layer_times:
            t += f"  {format_seconds(layer_times[L])}"
        ax.set_title(t, fontsize=7, pad=2)
    n = int(header.nozzles)
    total = len(index)
    fig.suptitle(f"{header.source or 'program'}: {k} of {total} layers, {n} nozzles",
                 fontsize=10, y=1 - 0.12 / H, va="top")
    handles = [Line2D([], [], color=nozzle_color(j), lw=2.5, label=f"nozzle {j + 1}") for j in range(n)]
    fig.legend(handles=handles, loc="lower center", ncol=min(n, 9), fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    return _atomic_save(fig, Path(path), dpi)


def render_all_layers(header: ProgramHeader, moves: Moves, deposits: Deposits, out_dir, *,
                      layers=None, layer_times: dict | None = None, prefix: str = "layer_",
                      **kwargs) -> list[Path]:
    """One PNG per layer, ``out_dir/layer_0000.png`` ...; returns the paths in layer order.

    Extra keyword arguments go to :func:`render_layer` (``figsize``, ``dpi``, ``extent``...).
    """
    index = LayerIndex(moves, deposits)
    if len(index) == 0:
        raise MnsliceError(no_layers_message(index.deposits))
    chosen = [int(x) for x in (index.layers if layers is None else layers)]
    for L in chosen:
        index.check(L)
    make_folder(out_dir)
    paths = []
    for L, path in zip(chosen, layer_png_paths(out_dir, chosen, index, prefix)):
        t = layer_times.get(L) if layer_times else None
        paths.append(render_layer(header, moves, deposits, L, path, layer_time_s=t, _index=index, **kwargs))
    return paths


def layer_png_paths(out_dir, layers, index: LayerIndex, prefix: str = "layer_") -> list[Path]:
    """``out_dir/layer_0000.png`` ... for ``layers`` (digits for the program's last layer)."""
    width = max(4, len(str(int(index.layers[-1]))))
    return [Path(out_dir) / f"{prefix}{int(L):0{width}d}.png" for L in layers]


def preview_layer(index: LayerIndex) -> int:
    """Layer for a preview: the middle one of the layers with infill, else the middle layer
    with deposits, else the middle layer."""
    if len(index) == 0:
        raise MnsliceError(no_layers_message(index.deposits))
    dep = index.deposits
    infill = [FEATURES.index(f) for f in INFILL_FEATURES if f in FEATURES]
    for mask in (np.isin(np.asarray(dep.feature), infill), np.ones(len(dep.layer), bool)):
        ls = np.unique(np.asarray(dep.layer)[mask])
        ls = ls[ls >= 0]
        if len(ls):
            return int(ls[(len(ls) - 1) // 2])
    return int(index.layers[(len(index) - 1) // 2])


def program_times(program) -> tuple[np.ndarray, str]:
    """Per-move seconds of a read program: the time estimator when importable, else naive."""
    try:
        from mnslice.analysis.timing import estimate
    except ImportError:
        return naive_move_times(program.moves), "naive"
    t = estimate(program)
    return np.asarray(t.time, float), str(getattr(t, "model", "trapezoid"))


def preview_for_program(gcode_path, png_path, layer: int | None = None) -> Path:
    """Read a program and draw one layer to ``png_path`` (see :func:`render_preview`)."""
    from mnslice.gcode.reader import read_program

    return render_preview(read_program(Path(gcode_path)), png_path, layer)


def render_preview(program, png_path, layer: int | None = None) -> Path:
    """Simulate a read program and draw one layer to ``png_path`` (``slice --preview``).

    Default layer: :func:`preview_layer` (middle layer with infill). Returns the PNG path.
    """
    from mnslice.analysis.simulate import simulate

    times, _model = program_times(program)
    sim = simulate(program, times=times)
    index = LayerIndex(program.moves, sim.deposits)
    if layer is None:
        layer = preview_layer(index)
    lt = layer_times_from(program.moves, times)
    return render_layer(program.header, program.moves, sim.deposits, layer, png_path,
                        layer_time_s=lt.get(layer), feature_names=program.feature_names,
                        _index=index)

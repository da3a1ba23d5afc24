"""Static PNG views of a program: one layer, a contact sheet, or one PNG per layer.

What is drawn comes from :mod:`mnslice.view.data` (the same data the HTML page shows), in the
part frame: deposits per nozzle (one ``LineCollection`` each), travel of nozzle 1, the head's
nozzles at one move and the platform circle (a circle about the part origin).

Matplotlib is used through its object API (``Figure`` + ``FigureCanvasAgg``): no pyplot,
no global backend state, safe in threads and in tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mnslice.analysis.moves import LayerIndex, no_layers_message
from mnslice.errors import MnsliceError
from mnslice.files import make_folder
from mnslice.gcode.model import Deposits, Moves, ProgramHeader
from mnslice.studyio import new_figure, write_png

from .data import (
    HEAD_COLOR, PLATFORM_COLOR, TRAVEL_COLOR, LayerData, bbox, default_feature_names,
    feature_name, format_angle, format_seconds, layer_data, layer_times_from, nozzle_color,
    nozzle_label, padded, part_outlines, pick_layers, preview_layer, program_times,
)


@dataclass(frozen=True)
class LayerView:
    """How :func:`layer_figure` draws one layer.

    ``head_at``: a ``Moves`` row (default: the layer's first depositing move), the head drawn
    at its start; ``extent``: ``"part"`` (fit the layer, the default), ``"platform"`` (the whole
    platform) or ``"auto"`` (platform when the layer spans >= half its radius); ``figsize * dpi``
    pixels.
    """

    head_at: int | None = None
    title_extra: str = ""
    layer_time_s: float | None = None
    figsize: tuple[float, float] = (10.0, 8.0)
    dpi: float = 100
    extent: str = "part"
    travel: bool = True
    feature_names: tuple | None = None


def _save(fig, path, dpi: float) -> Path:
    return write_png(Path(path), fig, make_parents=True, dpi=dpi, metadata={"Software": "mnslice"})


def _linewidth_pts(ax, fig, header, lim) -> float:
    """Bead width in points at the current scale (90 % of the bead, so tracks stay apart),
    clamped to [0.25, 12]: zoomed views draw beads to scale."""
    x0, y0, x1, y1 = lim
    pos = ax.get_position()
    w_in = pos.width * fig.get_figwidth()
    h_in = pos.height * fig.get_figheight()
    pts_per_mm = min(w_in / max(x1 - x0, 1e-9), h_in / max(y1 - y0, 1e-9)) * 72.0
    return float(np.clip(0.9 * float(header.line_width or 0.45) * pts_per_mm, 0.25, 12.0))


def _draw_platform(ax, radius: float, lw: float = 0.8):
    from matplotlib.patches import Circle

    if not radius or radius <= 0:
        return
    ax.add_patch(Circle((0, 0), radius, fill=False, ec=PLATFORM_COLOR, lw=lw, ls="--", zorder=0.5))
    ax.plot([0], [0], marker="+", color=PLATFORM_COLOR, ms=6, zorder=0.5)
    # reference mark: the platform's (= part frame's) +X direction on the rim
    ax.plot([0.95 * radius, 1.05 * radius], [0, 0], color=PLATFORM_COLOR, lw=1.5, zorder=0.5)


def _draw_layer_on(ax, fig, header, data: LayerData, lim, *, travel: bool, head: bool,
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
    _draw_part_outlines(ax, header, data, labels)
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


def _draw_part_outlines(ax, header, data: LayerData, labels: bool) -> None:
    segs = [s for s in data.segs if len(s)]
    pts = np.concatenate(segs).reshape(-1, 2) if segs else np.zeros((0, 2))
    for i, ring in enumerate(part_outlines(header, pts), start=1):
        if len(ring):
            ax.plot(ring[:, 0], ring[:, 1], color=HEAD_COLOR, lw=0.6, ls="--", alpha=0.7, zorder=4)
            if labels:
                ax.annotate(f"part {i}", ring[np.argmax(ring[:, 1])], xytext=(0, 3),
                            textcoords="offset points", fontsize=7, color=HEAD_COLOR, ha="center")


# ----------------------------------------------------------------------------- public API
def _limits(bb, radius: float, extent: str) -> tuple[float, float, float, float]:
    """Axis limits ``(x0, y0, x1, y1)`` for the layer's bounding box ``bb`` (see :class:`LayerView`)."""
    if extent not in ("part", "platform", "auto"):
        raise MnsliceError(f"extent must be part, platform or auto, not {extent!r}")
    if extent == "auto":  # whole platform when the layer spans at least half its radius
        big = bb is not None and radius > 0 and max(bb[2] - bb[0], bb[3] - bb[1]) >= 0.5 * radius
        extent = "platform" if (big or bb is None) else "part"
    if extent == "part":
        return padded(bb, radius)
    lim = padded(None, radius)
    if bb is None:
        return lim
    return (min(lim[0], bb[0]), min(lim[1], bb[1]), max(lim[2], bb[2]), max(lim[3], bb[3]))


def _legend(ax, header, data: LayerData, travel: bool) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=nozzle_color(k), lw=2.5, label=nozzle_label(header, k))
               for k in range(int(header.nozzles))]
    if travel:
        handles.append(Line2D([], [], color=TRAVEL_COLOR, lw=1, alpha=0.6, label="travel (nozzle 1)"))
    if data.head is not None:
        handles.append(Line2D([], [], color=HEAD_COLOR, lw=1, marker="o", mfc="white",
                              label=f"head (U = {format_angle(data.head_u)})"))
    handles.append(Line2D([], [], color=PLATFORM_COLOR, lw=1, ls="--", label="platform"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8,
              frameon=False, borderaxespad=0.0)


def _layer_notes(data: LayerData, names) -> str:
    """Per-nozzle deposited length and the layer's features (the text under the legend)."""
    lines = []
    for k, segs in enumerate(data.segs):
        L = float(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1).sum()) if len(segs) else 0.0
        lines.append(f"n{k + 1}: {L / 1000:.2f} m")
    fe = np.unique(np.concatenate(data.feats)) if data.feats else np.array([], int)
    if len(fe):
        lines.append("")
        names = default_feature_names() if names is None else names
        lines += [feature_name(int(f), names) for f in fe]
    return "\n".join(lines)


def _title(index: LayerIndex, layer: int, view: LayerView) -> str:
    title = f"layer {layer}   Z = {index.z(layer):.3f} mm"
    if view.layer_time_s is not None:
        title += f"   time {format_seconds(view.layer_time_s)}"
    if view.title_extra:
        title += f"   {view.title_extra}"
    return title


def layer_figure(header: ProgramHeader, moves: Moves, deposits: Deposits, layer: int,
                 view: LayerView | None = None, *, index: LayerIndex | None = None, **options):
    """The matplotlib ``Figure`` that :func:`render_layer` saves (for tests and embedding).

    ``view`` (default ``LayerView()``) with any of its fields replaced by ``options``.
    """
    view = replace(view or LayerView(), **options)
    index = index or LayerIndex(moves, deposits)
    index.check(layer)
    data = layer_data(header, index, layer, view.head_at, with_travel=view.travel)
    R = float(header.platform_radius or 0.0)
    lim = _limits(bbox(data.segs + ([data.head] if data.head is not None else [])), R, view.extent)
    fig = new_figure(*view.figsize, dpi=view.dpi)
    ax = fig.add_axes((0.08, 0.07, 0.68, 0.84))
    _draw_layer_on(ax, fig, header, data, lim, travel=view.travel, head=True, labels=True)
    ax.set_xlabel("part X [mm]")
    ax.set_ylabel("part Y [mm]")
    ax.grid(True, lw=0.3, alpha=0.4)
    _legend(ax, header, data, view.travel)
    ax.text(1.02, 0.0, _layer_notes(data, view.feature_names), transform=ax.transAxes, fontsize=7,
            va="bottom", ha="left", family="monospace")
    ax.set_title(_title(index, layer, view), fontsize=10)
    if header.source:
        fig.text(0.99, 0.005, f"{header.source}  ({int(header.nozzles)} nozzles)", ha="right",
                 va="bottom", fontsize=7, color="#666666")
    return fig


def render_layer(header: ProgramHeader, moves: Moves, deposits: Deposits, layer: int, path,
                 view: LayerView | None = None, *, index: LayerIndex | None = None,
                 **options) -> Path:
    """Draw one layer in the part frame to a PNG (see :class:`LayerView`); returns the path."""
    view = replace(view or LayerView(), **options)
    fig = layer_figure(header, moves, deposits, layer, view, index=index)
    return _save(fig, path, view.dpi)


def render_contact_sheet(header: ProgramHeader, moves: Moves, deposits: Deposits, path,
                         layers=None, max_layers: int = 36, *, layer_times: dict | None = None,
                         cell_in: float = 2.4, dpi: float = 100, travel: bool = False,
                         index: LayerIndex | None = None, extent: str = "part") -> Path:
    """A grid of small layer plots (same scale for all) to one PNG; returns the path.

    ``layers``: iterable of layer indexes (default all); more than ``max_layers`` are thinned
    evenly. ``layer_times``: optional ``{layer: seconds}`` shown in each cell title.
    ``extent``: as :class:`LayerView`'s, over all the sheet's layers (one scale for all).
    """
    from matplotlib.lines import Line2D

    index = index or LayerIndex(moves, deposits)
    if len(index) == 0:
        raise MnsliceError(no_layers_message(index.deposits))
    if layers is None:
        chosen = pick_layers(index.layers, max_layers)
    else:
        chosen = [int(x) for x in layers]
        for L in chosen:
            index.check(L)
        chosen = pick_layers(np.asarray(chosen), max_layers)
    datas = [layer_data(header, index, L, None, with_travel=travel) for L in chosen]
    lim = _limits(bbox([s for d in datas for s in d.segs]), float(header.platform_radius or 0.0),
                  extent)
    k = len(chosen)
    cols = int(math.ceil(math.sqrt(k)))
    rows = int(math.ceil(k / cols))
    top_in, bottom_in = 0.45, 0.35
    fig = new_figure(cols * cell_in, rows * cell_in + top_in + bottom_in, dpi=dpi)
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
    handles = [Line2D([], [], color=nozzle_color(j), lw=2.5, label=nozzle_label(header, j))
               for j in range(n)]
    fig.legend(handles=handles, loc="lower center", ncol=min(n, 9), fontsize=7, frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    return _save(fig, path, dpi)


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
        paths.append(render_layer(header, moves, deposits, L, path, layer_time_s=t, index=index, **kwargs))
    return paths


def layer_png_paths(out_dir, layers, index: LayerIndex, prefix: str = "layer_") -> list[Path]:
    """``out_dir/layer_0000.png`` ... for ``layers`` (digits for the program's last layer)."""
    width = max(4, len(str(int(index.layers[-1]))))
    return [Path(out_dir) / f"{prefix}{int(L):0{width}d}.png" for L in layers]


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
                        index=index)

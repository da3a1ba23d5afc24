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

Polylines are simplified within half the page's unit (``data.DRAW_TOL``) and a straight,
constant-speed run of head keys (at most ``data.KEY_RUN`` moves) keeps only its ends, so
nothing visible is left out; a page whose drawing still holds more than ``max_vertices``
points keeps every k-th layer (the last always). The note on the page says which applied. Output is deterministic (no time stamps, fixed key order).
"""

from __future__ import annotations

import html
import json
from importlib.resources import files
from pathlib import Path

import numpy as np

from mnslice.analysis.moves import no_layers_message
from mnslice.errors import MnsliceError
from mnslice.files import write_text_atomically
from mnslice.gcode.model import Deposits, Moves, ProgramHeader

from .data import build_view_data, default_feature_names, view_times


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
               feature_names=None, title: str | None = None, fit: str = "part") -> Path:
    """Write the interactive viewer to ``path`` (atomically); returns the path.

    ``layer_times``: ``{layer: seconds}``, ``feature_times``: ``{feature name: seconds}``
    (default: naive estimates from the moves); ``move_times`` ``(m,)`` seconds per move for the
    animation (default naive, rescaled per layer to ``layer_times`` when those are given).
    ``feature_names`` maps ``feature`` indexes (default: the reader's ``FEATURE_NAMES``);
    ``fit``: the page opens zoomed to the ``part`` (default) or the ``platform``.
    """
    if len(moves) == 0:
        raise MnsliceError("program has no moves")
    names = tuple(default_feature_names() if feature_names is None else feature_names)
    times = view_times(moves, names, layer_times, feature_times, move_times)
    data = build_view_data(header, moves, deposits, times=times, feature_names=names,
                           max_vertices=max_vertices, fit=fit)
    if not data["layers"]:
        raise MnsliceError(no_layers_message(deposits))
    text = render_html(data, title)
    path = Path(path)
    write_text_atomically(path, text, make_parents=True)
    return path

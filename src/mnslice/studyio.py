"""Outputs shared by the studies (``bench rip``, ``bench parts``), ``batch`` and the views: CSV rows,
figures, unchanged files.

Every file goes through :func:`mnslice.files.atomic_output`; :func:`write_if_changed` leaves a
file whose bytes would not change untouched (a resumed study that has nothing to do rewrites
nothing).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Callable, Sequence


def csv_value(v) -> str:
    """One CSV cell: ``None`` and NaN empty, floats by ``repr`` (round-trips), others ``str``."""
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def csv_text(rows: Sequence[dict], columns: Sequence[str],
             value: Callable[[object], str] = csv_value) -> str:
    """A header line of ``columns`` and one line per row, each cell ``value(row.get(column))``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([value(r.get(c)) for c in columns])
    return buf.getvalue()


def write_if_changed(path: str | Path, data: str | bytes, make_parents: bool = False) -> Path:
    """Write ``data`` atomically unless ``path`` is a regular file that already holds exactly
    these bytes (a device or FIFO is always written, never read)."""
    from mnslice.files import atomic_output

    path = Path(path)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    try:
        if path.is_file() and path.read_bytes() == raw:
            return path
    except OSError:
        pass
    with atomic_output(path, make_parents=make_parents) as tmp:
        Path(tmp).write_bytes(raw)
    return path


def write_csv(path: str | Path, rows: Sequence[dict], columns: Sequence[str]) -> Path:
    return write_if_changed(path, csv_text(rows, columns))


def new_figure(width: float, height: float, dpi: int = 100):
    """A matplotlib ``Figure`` on the Agg canvas (no pyplot state, safe in worker processes)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def write_png(path: str | Path, fig, make_parents: bool = False, **savefig_kwargs) -> Path:
    """Save ``fig`` as PNG (matplotlib writes no time stamp into PNGs: same figure, same bytes).

    Encoded in memory first (the encoder seeks, so a pipe or FIFO could not take it directly),
    then written as :func:`write_if_changed` does; ``savefig_kwargs`` go to ``Figure.savefig``.
    """
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig_kwargs)
    return write_if_changed(path, buf.getvalue(), make_parents=make_parents)

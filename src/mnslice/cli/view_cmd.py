"""`mnslice view PROGRAM.gcode [--layer N | --layers all|LIST] [--png F] [--html F] [--out-dir D]`.

Reads the program (:func:`mnslice.gcode.reader.read_program`), simulates it
(:func:`mnslice.analysis.simulate.simulate`) and draws it:

- ``--png F``: one layer (``--layer N``, default the middle layer with infill), or with
  ``--layers`` a contact sheet of those layers;
- ``--out-dir D``: one PNG per layer (``--layers``, default all) as ``D/layer_0000.png``...;
- ``--html F``: the interactive viewer (all layers);
- nothing given: ``PROGRAM.html`` next to the program.

Layers are the reader's layer numbers (``Moves.layer``, 0-based). ``--head-at LINE`` draws the
head at the move on G-code line ``LINE`` (1-based; the first move at or after it), and selects
that move's layer when ``--layer`` is not given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..errors import MnsliceError
from ..files import all_or_nothing, check_outputs
from .app import app


def parse_layers(text: str, available: list[int]) -> list[int]:
    """``all`` | ``3`` | ``0,5,9`` | ``10-20`` | ``0-40:5`` (step) -> layer numbers, checked.

    A range is intersected with ``available`` (never expanded itself: ``0-10000000000`` is fine).
    """
    import numpy as np

    s = text.strip().lower()
    if s == "all":
        return list(available)
    have = np.asarray(available, dtype=np.int64)
    usage = f"--layers: expected 'all', N, N,M or N-M[:STEP], got {text!r}"
    out: list[int] = []
    for part in s.split(","):
        part = part.strip()
        try:
            rng, _, st = part.partition(":")
            step = int(st) if st else 1
            a, dash, b = rng.partition("-")
            lo, hi = int(a), int(b if dash else a)
        except ValueError:
            raise MnsliceError(usage) from None
        if step < 1 or lo > hi:
            raise MnsliceError(usage)
        if not dash and lo not in available:
            raise MnsliceError(f"layer {lo} out of range (program has {len(have)} layers)")
        hi = min(hi, int(have.max(initial=-1)))           # no layer above the last one
        step = min(step, max(hi - lo, 0) + 1)             # a longer step picks lo alone
        sel = have[(have >= lo) & (have <= hi) & ((have - lo) % step == 0)] if lo <= hi else []
        if not len(sel):
            raise MnsliceError(f"--layers {text}: no layers in {part} "
                               f"(program has {len(have)} layers)")
        out += sel.tolist()
    return sorted(dict.fromkeys(out))


def _move_at_line(moves, line: int) -> int:
    lines = moves.line
    if len(lines) == 0:
        raise MnsliceError("program has no moves")
    import numpy as np

    i = int(np.searchsorted(lines, line, side="left"))
    if i >= len(lines):
        raise MnsliceError(f"--head-at {line}: no move at or after line {line} "
                           f"(last move is on line {int(lines[-1])})")
    return i


def _stream_html(program: Path, html: Path, jobs: int, fit: str) -> None:
    """``view [--html F]`` alone: the page from the program read chunk by chunk
    (:func:`mnslice.view.data.stream_view_data`), never the whole program at once."""
    from mnslice.files import write_text_atomically
    from mnslice.view.data import stream_view_data
    from mnslice.view.html import render_html

    check_outputs([("--html output", html)], [("program", program)])
    data, _ = stream_view_data(program, jobs=jobs, fit=fit)
    write_text_atomically(html, render_html(data), make_parents=True)
    typer.echo(f"wrote {html}")


@app.command("view")
def view_command(
    program: Path = typer.Argument(..., help="G-code program (contract or 3-axis)"),
    layer: Optional[int] = typer.Option(None, "--layer", "-l", help="layer to draw (0-based)"),
    layers: Optional[str] = typer.Option(None, "--layers", help="all | N,M | N-M[:STEP]: contact sheet / one PNG each"),
    png: Optional[Path] = typer.Option(None, "--png", help="PNG of one layer (contact sheet with --layers)"),
    html: Optional[Path] = typer.Option(None, "--html", help="interactive HTML viewer (one file)"),
    head_at: Optional[int] = typer.Option(None, "--head-at", help="draw the head at the move on this G-code line"),
    out_dir: Optional[Path] = typer.Option(None, "--out-dir", help="one PNG per layer into this directory"),
    max_layers: int = typer.Option(36, "--max-layers", help="contact sheet: thin to at most this many"),
    fit: str = typer.Option("part", "--fit", help="part | platform: what the views open zoomed to"),
) -> None:
    """Draw a program: one layer or a contact sheet as PNG, or the interactive HTML viewer."""
    from mnslice.analysis.moves import LayerIndex, no_layers_message
    from mnslice.view import data as vd
    from mnslice.view import png as vp

    if layer is not None and layers is not None:
        raise MnsliceError("give --layer or --layers, not both")
    if head_at is not None and layers is not None:
        raise MnsliceError("--head-at needs a single layer (--layer), not --layers")
    if head_at is not None and head_at < 1:
        raise MnsliceError(f"--head-at {head_at}: a G-code line number starts at 1")
    if max_layers < 1:
        raise MnsliceError(f"--max-layers {max_layers}: must be at least 1")
    vd.check_fit(fit)
    if not program.is_file():
        raise MnsliceError(f"cannot read program {program}: no such file")
    from mnslice.gcode.reader import cut_short_message, read_program
    from mnslice.analysis.simulate import simulate
    from mnslice.pipeline import available_cores

    if png is None and out_dir is None and layer is None and layers is None and head_at is None:
        _stream_html(program, html or program.with_suffix(".html"), available_cores(), fit)
        return
    prog = read_program(program, jobs=available_cores())
    partial = cut_short_message(prog, str(program))
    if partial:   # drawn as far as it goes, and said so
        typer.echo(f"warning: {partial}: drawn as far as it goes", err=True)
    times, model = vd.program_times(prog)
    sim = simulate(prog, times=times)
    header, moves, deposits = prog.header, prog.moves, sim.deposits
    names = getattr(prog, "feature_names", None)
    index = LayerIndex(moves, deposits)
    if len(index) == 0:
        raise MnsliceError(f"{program}: {no_layers_message(deposits)}")
    available = [int(x) for x in index.layers]
    layer_times = vd.layer_times_from(moves, times)
    feature_times = vd.feature_times_from(moves, times, names)
    note = "" if model != "naive" else "(naive time)"

    head_row = None
    if head_at is not None:
        head_row = _move_at_line(moves, head_at)
        if layer is None:
            lay = int(moves.layer[head_row])
            if lay < 0:
                raise MnsliceError(f"--head-at {head_at}: that move is outside any layer; give --layer")
            layer = lay
    if layer is not None:
        index.check(layer)
    chosen = parse_layers(layers, available) if layers is not None else None

    if png is None and html is None and out_dir is None:
        html = program.with_suffix(".html")
    sel = chosen if chosen is not None else ([layer] if layer is not None else available)
    layer_files = vp.layer_png_paths(out_dir, sel, index) if out_dir is not None else []
    check_outputs([("--png output", png), ("--html output", html),
                   *(("--out-dir file", p) for p in layer_files)], [("program", program)])
    written: list[Path] = []
    with all_or_nothing():  # every file or none
        if png is not None:
            if chosen is not None:
                written.append(vp.render_contact_sheet(header, moves, deposits, png, layers=chosen,
                                                       max_layers=max_layers, layer_times=layer_times,
                                                       index=index, extent=fit))
            else:
                L = layer if layer is not None else vd.preview_layer(index)
                written.append(vp.render_layer(header, moves, deposits, L, png, head_at=head_row,
                                               layer_time_s=layer_times.get(L), title_extra=note,
                                               feature_names=names, index=index, extent=fit))
        if out_dir is not None:
            written += vp.render_all_layers(header, moves, deposits, out_dir, layers=sel,
                                            layer_times=layer_times, feature_names=names,
                                            title_extra=note, extent=fit,
                                            **({"head_at": head_row} if head_row is not None else {}))
        if html is not None:
            from mnslice.view.html import write_html

            written.append(write_html(header, moves, deposits, html, layer_times=layer_times,
                                      feature_times=feature_times, move_times=times, feature_names=names,
                                      fit=fit))
    for p in written[:5]:
        typer.echo(f"wrote {p}")
    if len(written) > 5:
        typer.echo(f"... and {len(written) - 5} more ({len(written)} files)")

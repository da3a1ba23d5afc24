"""`mnslice presets`: the shipped presets, usable by name as `--config NAME`."""

from __future__ import annotations

import typer

from .app import app


def preset_rows() -> list[tuple[str, str, str, str]]:
    """``(name, nozzles, layout, description)`` of every shipped preset."""
    from ..config import load_config
    from ..shipped import preset_description, preset_names, preset_path

    rows = []
    for name in preset_names():
        head = load_config(name).head
        rows.append((name, str(head.nozzles), head.layout, preset_description(preset_path(name))))
    return rows


@app.command("presets")
def presets_command() -> None:
    """List the shipped presets (name, nozzles, layout, description); use one as --config NAME."""
    rows = [("preset", "nozzles", "layout", "description"), *preset_rows()]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        typer.echo("  ".join([r[0].ljust(widths[0]), r[1].rjust(widths[1]), r[2].ljust(widths[2]), r[3]]))

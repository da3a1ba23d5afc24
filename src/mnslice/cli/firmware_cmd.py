"""`mnslice firmware --config C.toml`: the RepRapFirmware config.g lines for that head."""

from __future__ import annotations

from pathlib import Path

import typer

from ..config import load_config
from .app import app


@app.command("firmware")
def firmware_command(
    config: Path = typer.Option(..., "--config", "-c", help="TOML config or preset name (mnslice presets)"),
) -> None:
    """Print the RepRapFirmware config.g lines (tool with all drives, rotary U, steps/degree)."""
    from mnslice.planner.firmware import config_g_lines

    typer.echo("\n".join(config_g_lines(load_config(config))))

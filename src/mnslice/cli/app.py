"""The typer application that every command module registers on."""

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="mnslice: STL to 4-axis G-code for concurrent multi-nozzle printing.\n\n"
    "`mnslice PART.stl --config CONFIG.toml` slices one part (same as `mnslice slice ...`).",
)

"""The typer application that every command module registers on."""

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="mnslice: STL to 4-axis G-code for concurrent multi-nozzle printing.\n\n"
    "`mnslice PART.stl --config CONFIG.toml` slices one part (same as `mnslice slice ...`).",
)


def _version(value: bool) -> None:
    if value:
        from mnslice import __version__

        typer.echo(f"mnslice {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")) -> None:
    """mnslice: STL to 4-axis G-code for concurrent multi-nozzle printing.

    `mnslice PART.stl --config CONFIG.toml` slices one part (same as `mnslice slice ...`).
    """

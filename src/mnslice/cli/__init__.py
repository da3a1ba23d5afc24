"""Command-line entry point. Each command lives in its own module and only wires the packages.

``mnslice PART.stl --config C.toml`` is rewritten to ``mnslice slice PART.stl ...``.
Every :class:`~mnslice.errors.MnsliceError` ends as one line on stderr and exit status 2.
"""

from __future__ import annotations

import os
import sys

import typer

from ..errors import MnsliceError
from .app import app
from . import slice_cmd, simulate_cmd, view_cmd, batch_cmd, bench_cmd, firmware_cmd, presets_cmd  # noqa: F401  (register)

__all__ = ["app", "main"]


def typer_command():
    import typer.main

    return typer.main.get_command(app)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (the console script passes it to ``sys.exit``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    cmd = typer_command()
    if args and not args[0].startswith("-") and args[0] not in cmd.commands:
        args.insert(0, "slice")
    try:
        rc = cmd.main(args=args, prog_name="mnslice", standalone_mode=False)
    except MnsliceError as err:
        typer.echo(f"error: {err}", err=True)
        return 2
    except typer.Exit as err:
        return err.exit_code
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("error: interrupted", err=True)
        return 130
    except typer.TyperException as err:  # usage errors: bad option, missing argument, ...
        show = getattr(err, "show", None)
        if show is not None:
            show()
        else:
            typer.echo(f"error: {err}", err=True)
        return int(getattr(err, "exit_code", 2))
    except Exception as err:  # noqa: BLE001  never a traceback for a user
        if os.environ.get("MNSLICE_DEBUG"):
            raise
        typer.echo(f"error: internal error ({type(err).__name__}: {err}); "
                   "set MNSLICE_DEBUG=1 for a traceback and please report it", err=True)
        return 1
    return rc if isinstance(rc, int) else 0


def run() -> None:
    """The console script: :func:`main`, then exit without tearing the interpreter down.

    Everything is written and closed by then (outputs are renamed into place atomically);
    freeing a big slice's millions of objects one by one would only cost time.
    """
    rc = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)

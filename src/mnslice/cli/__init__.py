"""Command-line entry point. Each command lives in its own module and only wires the packages.

``mnslice PART.stl --config C.toml`` is rewritten to ``mnslice slice PART.stl ...``.
Every :class:`~mnslice.errors.MnsliceError`, usage error (unknown option, bad value, extra
argument) and operating-system error (a name too long, standard output closed or full) ends as
one line on stderr and exit status 2. Python warnings and trimesh's log (numpy's overflow,
a mesh repair note) are not shown; MNSLICE_DEBUG=1 shows them and raises the tracebacks.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
import unicodedata
import warnings

import typer

from ..errors import MnsliceError
from .app import app
from . import slice_cmd, simulate_cmd, view_cmd, batch_cmd, bench_cmd, firmware_cmd, presets_cmd, plate_cmd  # noqa: F401  (register)
from . import convert_cmd  # noqa: F401  (register)

__all__ = ["app", "main"]


class StdoutError(MnsliceError):
    """Standard output is closed, full or a broken pipe."""


class _GuardedStdout(io.TextIOBase):
    """``sys.stdout`` while a command runs: a failing write or flush raises :class:`StdoutError`.

    ``inner`` is None when the process started with standard output closed (``>&-``).
    """

    def __init__(self, inner) -> None:
        self._inner = inner

    @property
    def encoding(self) -> str:
        return getattr(self._inner, "encoding", None) or "utf-8"

    def writable(self) -> bool:
        return True

    def isatty(self) -> bool:
        return self._inner is not None and self._inner.isatty()

    def fileno(self) -> int:
        if self._inner is None:
            raise io.UnsupportedOperation("standard output is closed")
        return self._inner.fileno()

    def _call(self, method: str, *args):
        if self._inner is None:
            raise StdoutError("cannot write to standard output: it is closed")
        try:
            return getattr(self._inner, method)(*args)
        except OSError as err:
            raise StdoutError(f"cannot write to standard output: {err.strerror or err}") from None

    def write(self, text: str) -> int:
        return self._call("write", text)

    def flush(self) -> None:
        if self._inner is not None:    # nothing was written to a closed stdout, or write raised
            self._call("flush")


@contextlib.contextmanager
def _guarded_stdout():
    inner = sys.stdout
    sys.stdout = _GuardedStdout(inner)
    try:
        yield
    finally:
        sys.stdout = inner


def one_line(text: str) -> str:
    """``text`` with control characters and line breaks escaped as ``repr`` does (``\\n``)."""
    return "".join(repr(c)[1:-1] if unicodedata.category(c) in ("Cc", "Zl", "Zp") else c
                   for c in text)


def _error(message: str) -> None:
    typer.echo(f"error: {one_line(message)}", err=True)


def _usage_message(err: typer.TyperException) -> str:
    ctx = getattr(err, "ctx", None)
    hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
    return err.format_message().replace("Value error, ", "") + hint


def _os_error_message(err: OSError) -> str:
    if err.filename is None:
        return err.strerror or str(err)
    names = ", ".join(str(n) for n in (err.filename, err.filename2) if n is not None)
    return f"{names}: {err.strerror}"


def _silence_libraries() -> None:
    """No Python warning and no trimesh log record reaches stderr (inside ``catch_warnings``)."""
    warnings.simplefilter("ignore")
    log = logging.getLogger("trimesh")
    if not any(isinstance(h, logging.NullHandler) for h in log.handlers):
        log.addHandler(logging.NullHandler())   # else logging's last resort prints to stderr


def typer_command():
    import typer.main

    return typer.main.get_command(app)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (the console script passes it to ``sys.exit``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    cmd = typer_command()
    if args and not args[0].startswith("-") and args[0] not in cmd.commands:
        args.insert(0, "slice")
    debug = bool(os.environ.get("MNSLICE_DEBUG"))
    with warnings.catch_warnings(), _guarded_stdout():
        if not debug:
            _silence_libraries()
        return _run(cmd, args, debug)


def _run(cmd, args: list[str], debug: bool) -> int:
    try:
        try:
            rc = cmd.main(args=args, prog_name="mnslice", standalone_mode=False)
        except typer.Exit as err:
            rc = err.exit_code
        sys.stdout.flush()
    except MnsliceError as err:
        _error(str(err))
        return 2
    except (typer.Abort, KeyboardInterrupt):
        _error("interrupted")
        return 130
    except typer.TyperException as err:  # usage errors: bad option, missing argument, ...
        if not err.format_message():      # no arguments: typer has printed the help
            return int(getattr(err, "exit_code", 2))
        _error(_usage_message(err))
        return 2
    except OSError as err:
        if debug:
            raise
        _error(_os_error_message(err))
        return 2
    except Exception as err:  # noqa: BLE001  never a traceback for a user
        if debug:
            raise
        _error(f"internal error ({type(err).__name__}: {err}); "
               "set MNSLICE_DEBUG=1 for a traceback and please report it")
        return 1
    return rc if isinstance(rc, int) else 0


def _occupy_closed_stdout() -> None:
    """With standard output closed, keep descriptor 1 taken so no output file is opened on it."""
    if sys.stdout is None:
        fd = os.open(os.devnull, os.O_WRONLY)
        if fd != 1:
            os.close(fd)


def run() -> None:
    """The console script: :func:`main`, then exit without tearing the interpreter down.

    Everything is written and closed by then (outputs are renamed into place atomically, and
    :func:`main` has flushed standard output or reported why it could not);
    freeing a big slice's millions of objects one by one would only cost time.
    """
    _occupy_closed_stdout()
    rc = main()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError, AttributeError):
            stream.flush()
    os._exit(rc)

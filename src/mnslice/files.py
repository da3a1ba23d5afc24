"""Outputs: every file mnslice writes appears whole or not at all, and never over an input.

- :func:`check_outputs` refuses an output that is the same file as an input (or as another
  output) before any work is done: the one place every command asks.
- :func:`atomic_output` writes a regular file (or a new path) through a temporary file beside
  it that is renamed into place; a symlink to a regular file has its target replaced (the link
  stays). A device, FIFO or other non-regular file is written directly (no temporary file, no
  rename: ``-o /dev/null`` stays a device), and a failed write (``ENOSPC`` on ``/dev/full``) is
  one line.
- :func:`all_or_nothing`: inside it, the renames wait until the whole block has succeeded; when
  it fails, no output is replaced (``slice --preview``, ``view --png --html``, summaries).
"""

from __future__ import annotations

import os
import stat
import tempfile
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Iterable, Iterator

from .errors import MnsliceError

#: ``(temporary file, target)`` renames waiting for the enclosing :func:`all_or_nothing`
_PENDING: ContextVar[list[tuple[Path, Path]] | None] = ContextVar("mnslice_pending_outputs", default=None)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _identity(path: str | Path) -> tuple[str, tuple[int, int] | None]:
    """The resolved path and, for an existing file, its ``(device, inode)``."""
    try:
        st = os.stat(path)
        inode = (st.st_dev, st.st_ino)
    except OSError:
        inode = None
    return os.path.realpath(path), inode


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name one file: the same resolved path or ``os.path.samefile``."""
    (ra, ia), (rb, ib) = _identity(a), _identity(b)
    return ra == rb or (ia is not None and ia == ib)


def check_outputs(outputs: Iterable[tuple[str, str | Path | None]],
                  inputs: Iterable[tuple[str, str | Path | None]]) -> None:
    """Raise :class:`MnsliceError` when an output is the same file as an input or as another
    output. ``outputs`` and ``inputs`` are ``(label, path)`` pairs; ``None`` paths are skipped."""
    seen: dict[object, str] = {}
    for label, path in inputs:
        if path is not None:
            for key in _identity(path):
                if key is not None:
                    seen.setdefault(key, f"the {label} {path}")
    for label, path in outputs:
        if path is None:
            continue
        keys = [k for k in _identity(path) if k is not None]
        clash = next((seen[k] for k in keys if k in seen), None)
        if clash is not None:
            raise MnsliceError(f"the {label} {path} is the same file as {clash}; refusing to overwrite it")
        for key in keys:
            seen[key] = f"the {label} {path}"


def make_folder(path: str | Path) -> Path:
    """Create the output folder ``path`` (and its parents); one-line errors, also when it is a
    file or cannot be written into."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        pass  # a file of that name: named below
    except OSError as err:
        raise MnsliceError(f"cannot create output folder {path}: {err.strerror or err}") from None
    return _writable_folder(path)


def _writable_folder(path: Path) -> Path:
    if not path.exists():
        raise MnsliceError(f"output folder does not exist: {path}")
    if not path.is_dir():
        raise MnsliceError(f"output folder is a file, not a folder: {path}")
    if not os.access(path, os.W_OK | os.X_OK):
        raise MnsliceError(f"output folder is not writable: {path}")
    return path


def _is_special(path: Path) -> bool:
    """An existing file (through symlinks) that is neither a regular file nor a folder."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


@contextmanager
def _one_line_errors(path: Path) -> Iterator[None]:
    try:
        yield
    except OSError as err:
        raise MnsliceError(f"cannot write {path}: {err.strerror or err}") from None


@contextmanager
def all_or_nothing() -> Iterator[None]:
    """Every :func:`atomic_output` inside this block is renamed into place only when the whole
    block succeeds; on any failure every temporary file is removed and no output replaced.
    (Devices and FIFOs are written directly, as they go.) Nested blocks join the outer one."""
    if _PENDING.get() is not None:
        yield
        return
    pending: list[tuple[Path, Path]] = []
    token = _PENDING.set(pending)
    try:
        yield
        while pending:
            tmp, target = pending[0]
            with _one_line_errors(target):
                os.replace(tmp, target)
            pending.pop(0)
    finally:
        _PENDING.reset(token)
        for tmp, _ in pending:
            _unlink(tmp)


def _unlink(path: Path) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def _temporary_beside(path: Path, make_parents: bool) -> Path:
    folder = path.parent if str(path.parent) else Path(".")
    if make_parents:
        make_folder(folder)
    else:
        _writable_folder(folder)
    if path.is_dir():
        raise MnsliceError(f"output path is a folder, not a file: {path}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
        os.close(fd)
    except OSError as err:
        raise MnsliceError(f"cannot write into {folder}: {err.strerror or err}") from None
    return Path(tmp)


@contextmanager
def atomic_output(path: str | Path, make_parents: bool = False) -> Iterator[Path]:
    """Yield the path to write ``path``'s content to.

    A regular file or a new path: a temporary file beside it (beside the target of a symlink),
    which replaces it on success (at the end of an enclosing :func:`all_or_nothing`) and is
    removed on any failure, so an existing ``path`` stays as it was. A device, FIFO or other
    non-regular file: ``path`` itself. OS errors become one-line errors.
    """
    path = Path(path)
    if _is_special(path):
        with _one_line_errors(path):
            yield path
        return
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    tmp = _temporary_beside(target, make_parents)
    try:
        with _one_line_errors(path):
            yield tmp
            os.chmod(tmp, 0o666 & ~_umask())
            pending = _PENDING.get()
            if pending is None:
                os.replace(tmp, target)
            else:
                pending.append((tmp, target))
    except BaseException:  # nothing can fail once the rename is done or queued
        _unlink(tmp)
        raise


def write_text_atomically(path: str | Path, text: str, make_parents: bool = False) -> Path:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` through :func:`atomic_output`."""
    with atomic_output(path, make_parents) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
    return Path(path)


def write_bytes_atomically(path: str | Path, data: bytes, make_parents: bool = False) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_output`."""
    with atomic_output(path, make_parents) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return Path(path)

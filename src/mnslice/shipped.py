"""The presets and sample models shipped with mnslice: package data, never repository paths.

``pyproject.toml`` installs the top-level ``configs/`` as the package ``mnslice.presets`` and
``models/`` as ``mnslice.models``; both are found through :mod:`importlib.resources`, so an
editable install, a wheel and a source checkout read the same files. A preset's name is its
path below ``configs/`` without ``.toml``: ``square4``, ``rip/square4``.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

PRESET_SUFFIX = ".toml"


def _folder(package: str) -> Path:
    """The folder of a data package (installed packages are plain folders, never zipped)."""
    return Path(str(files(package)))


def presets_dir() -> Path:
    """The shipped presets' folder (``configs/`` in the repository)."""
    return _folder("mnslice.presets")


def models_dir() -> Path:
    """The shipped sample models' folder (``models/`` in the repository)."""
    return _folder("mnslice.models")


def preset_names() -> list[str]:
    """Every shipped preset, top-level ones first: ``['linear2', ..., 'rip/linear2', ...]``."""
    root = presets_dir()
    paths = sorted(root.rglob("*" + PRESET_SUFFIX), key=lambda p: (len(p.relative_to(root).parts), p))
    return [p.relative_to(root).with_suffix("").as_posix() for p in paths]


def preset_path(name: str) -> Path | None:
    """The file of the preset ``name`` (``square4``, ``rip/square4``), or None if none is."""
    if name not in preset_names():
        return None
    return presets_dir() / (name + PRESET_SUFFIX)


def preset_description(path: Path) -> str:
    """A preset's one-line description: its first comment line."""
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
    return ""

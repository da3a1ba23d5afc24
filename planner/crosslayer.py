"""What spans layers, set on the list of toolpaths after each layer was planned on its own.

Each layer is planned from platform angle 0 (``LayerPlanner.plan``), so layers can be planned
in parallel; this step gives each layer the whole turns (``Toolpath.u_shift``) that make the
platform turn the short way from where the previous layer left it, and the ``G92 U`` renames
(``Toolpath.u_rename``, contract 2) that keep |U| small on a long print: where a layer would
reach |U| >= ``RENAME_ABOVE`` as unwound, the platform's angle is renamed by whole turns before
the layer's first move so that the layer's U range is centred on 0 (|U| stays below
``180 + (its range) / 2``, so below 720 unless one layer turns more than 1080 degrees). It
needs only each layer's first, last, lowest and highest U (``Toolpath.u_ends``), so runs of
layers are unwound from the (written) angle the runs before them end at. (A seam carried from
the last layer would be set here too, from the same per-layer ends.)
"""

from __future__ import annotations

from dataclasses import replace

from .toolpath import Toolpath

UEnds = tuple[float, float, float, float] | None

#: a layer that would reach |U| >= this (degrees) as unwound is renamed first (``G92 U``)
RENAME_ABOVE = 540.0


def layer_u_ends(toolpaths: list[Toolpath]) -> list[UEnds]:
    """``(first, last, lowest, highest)`` U of each layer (``None`` when it never moves)."""
    return [tp.u_ends for tp in toolpaths]


def unwind_steps(u_ends: list[UEnds], u0: float = 0.0) -> list[tuple[float, float | None]]:
    """Per layer ``(shift, rename)``: the multiple of 360 degrees to add to its U values so the
    platform turns the short way from where the last layer left it, and the ``G92 U`` value
    that renames the platform's angle before the layer (None: no rename; see the module
    docstring). ``u_ends`` is each layer's :attr:`Toolpath.u_ends`, ``None`` for a layer
    that never moves; the platform starts at the written angle ``u0``."""
    steps, cur = [], u0
    for ends in u_ends:
        if ends is None:
            steps.append((0.0, None))
            continue
        first, last, lo, hi = ends
        shift = 360.0 * round((cur - first) / 360.0)
        rename = None
        if max(abs(lo + shift), abs(hi + shift)) >= RENAME_ABOVE:
            turns = 360.0 * round((0.5 * (lo + hi) + shift) / 360.0)
            if turns:
                rename, shift = cur - turns, shift - turns
        steps.append((shift, rename))
        cur = last + shift
    return steps


def unwind_shifts(u_ends: list[UEnds], u0: float = 0.0) -> list[float]:
    """Per layer, the multiple of 360 degrees added to its U values (:func:`unwind_steps`)."""
    return [shift for shift, _ in unwind_steps(u_ends, u0)]


def unwound_end(u_ends: list[UEnds], u0: float = 0.0) -> float:
    """Where the platform is after these layers (written angle), unwound from ``u0`` (``u0``
    when none moves)."""
    for ends, shift in zip(reversed(u_ends), reversed(unwind_shifts(u_ends, u0))):
        if ends is not None:
            return ends[1] + shift
    return u0


def unwind(toolpaths: list[Toolpath], u0: float = 0.0) -> list[Toolpath]:
    """The toolpaths with their ``u_shift`` and ``u_rename`` set, the platform starting at ``u0``."""
    steps = unwind_steps(layer_u_ends(toolpaths), u0)
    return [replace(tp, u_shift=s, u_rename=r) for tp, (s, r) in zip(toolpaths, steps)]

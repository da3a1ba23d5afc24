"""What spans layers, set on the list of toolpaths after each layer was planned on its own.

Each layer is planned from platform angle 0 (``LayerPlanner.plan``), so layers can be planned
in parallel; this step gives each layer the whole turns (``Toolpath.u_shift``) that make the
platform turn the short way from where the previous layer left it. It needs only each layer's
first and last U (``Toolpath.u_ends``), so runs of layers are unwound from the angle the runs
before them end at. (A ``G92 U`` that keeps U small, or a seam carried from the last layer,
would be set here too, from the same per-layer ends.)
"""

from __future__ import annotations

from dataclasses import replace

from .toolpath import Toolpath

UEnds = tuple[float, float] | None


def layer_u_ends(toolpaths: list[Toolpath]) -> list[UEnds]:
    """``(first, last)`` U of each layer (``None`` when it never moves)."""
    return [tp.u_ends for tp in toolpaths]


def unwind_shifts(u_ends: list[UEnds], u0: float = 0.0) -> list[float]:
    """Per layer, the multiple of 360 degrees to add to its U values so the platform turns the
    short way from where the last layer left it: ``u_ends`` is each layer's (first, last) U,
    ``None`` for a layer that never moves; the platform starts at ``u0``."""
    shifts, cur = [], u0
    for ends in u_ends:
        if ends is None:
            shifts.append(0.0)
            continue
        first, last = ends
        shift = 360.0 * round((cur - first) / 360.0)
        shifts.append(shift)
        cur = last + shift
    return shifts


def unwound_end(u_ends: list[UEnds], u0: float = 0.0) -> float:
    """Where the platform is after these layers, unwound from ``u0`` (``u0`` when none moves)."""
    for ends, shift in zip(reversed(u_ends), reversed(unwind_shifts(u_ends, u0))):
        if ends is not None:
            return ends[1] + shift
    return u0


def unwind(toolpaths: list[Toolpath], u0: float = 0.0) -> list[Toolpath]:
    """The toolpaths with their ``u_shift`` set, the platform starting at ``u0``."""
    shifts = unwind_shifts(layer_u_ends(toolpaths), u0)
    return [replace(tp, u_shift=s) for tp, s in zip(toolpaths, shifts)]

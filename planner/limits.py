"""The machine's limits, checked on toolpaths: every nozzle inside the travel limits at every
move, every depositing nozzle over the platform.

A move is straight in X/Y, so a nozzle stays inside the (box) travel limits along it when it is
inside at both ends; and its distance from the platform axis is ``|P + o_k|`` whatever U does
(``R(-U)`` keeps lengths), largest at an end of a straight move. So the ends of the rows
suffice, for coordinated moves too.
"""

from __future__ import annotations

import numpy as np

from mnslice.config import MachineConfig
from mnslice.errors import PlanError

from .toolpath import Toolpath

TOL = 1e-6  # mm


def limit_violation(toolpaths: list[Toolpath], machine: MachineConfig, offsets: np.ndarray) -> str | None:
    """The first move (in program order) that breaks a limit, as a message; None when all fit."""
    for tp in toolpaths:
        msg = _layer_violation(tp, machine, np.asarray(offsets, float))
        if msg:
            return msg
    return None


def check_limits(toolpaths: list[Toolpath], machine: MachineConfig, offsets: np.ndarray) -> None:
    """Raise :class:`PlanError` for the first move that breaks a limit."""
    msg = limit_violation(toolpaths, machine, offsets)
    if msg:
        raise PlanError(msg)


def _layer_violation(tp: Toolpath, machine: MachineConfig, offsets: np.ndarray) -> str | None:
    noz = tp.xy[:, None, :] + offsets[None]                           # (m, n, 2)
    (x0, x1), (y0, y1) = machine.x_limits, machine.y_limits
    with np.errstate(invalid="ignore"):
        out = ((noz[..., 0] < x0 - TOL) | (noz[..., 0] > x1 + TOL)
               | (noz[..., 1] < y0 - TOL) | (noz[..., 1] > y1 + TOL))   # (m, n), NaN: False
        rad = np.hypot(noz[..., 0], noz[..., 1])                       # (m, n)
        before = np.vstack([np.full((1, tp.nozzles), np.nan), rad[:-1]])
        reach = np.where(tp.deposits(), np.fmax(rad, before), 0.0)     # both ends of the move
        far = reach > machine.platform_radius + TOL
    rows = np.flatnonzero(out.any(axis=1) | far.any(axis=1))
    if not len(rows):
        return None
    i = int(rows[0])
    if out[i].any():
        k = int(np.flatnonzero(out[i])[0])
        return (f"nozzle {k + 1} would leave the travel limits at machine point "
                f"({noz[i, k, 0]:.1f}, {noz[i, k, 1]:.1f}) mm (X {x0:g}..{x1:g}, Y {y0:g}..{y1:g}); "
                "the head's over-travel does not fit this part")
    return (f"a nozzle would deposit {float(reach[i].max()):.1f} mm from the platform axis, beyond "
            f"the platform radius {machine.platform_radius:g} mm")

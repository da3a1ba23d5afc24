"""The one place for frame and head geometry (contract section "Frames and axes").

A part point ``q`` lies at machine point ``R(U) q``; nozzle ``k`` with the head at machine
position ``P`` is over part point ``q_k = R(-U) (P + o_k)``. Angles are degrees at the API.
"""

from __future__ import annotations

import math

import numpy as np


def rotate(points: np.ndarray, u_deg: float | np.ndarray) -> np.ndarray:
    """Rotate ``(..., 2)`` points CCW by ``u_deg`` (scalar, or one angle per leading point)."""
    pts = np.asarray(points, dtype=float)
    a = np.radians(u_deg)
    c, s = np.cos(a), np.sin(a)
    x, y = pts[..., 0], pts[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], -1)


def part_to_machine(q: np.ndarray, u_deg) -> np.ndarray:
    """Machine position of part points ``q (..., 2)`` at platform angle ``u_deg``."""
    return rotate(q, u_deg)


def machine_to_part(p: np.ndarray, u_deg) -> np.ndarray:
    """Part point under machine points ``p (..., 2)`` at platform angle ``u_deg``."""
    return rotate(p, -np.asarray(u_deg, dtype=float))


def nozzle_part_positions(p: np.ndarray, u_deg, offsets: np.ndarray) -> np.ndarray:
    """Every nozzle's part-frame point: ``p (m, 2)``, ``u (m,)``, ``offsets (n, 2)`` -> ``(m, n, 2)``."""
    p = np.asarray(p, dtype=float).reshape(-1, 2)
    u = np.broadcast_to(np.asarray(u_deg, dtype=float), (p.shape[0],))
    machine = p[:, None, :] + np.asarray(offsets, dtype=float)[None, :, :]
    return rotate(machine, -u[:, None])


def track_offsets(offsets: np.ndarray, u_deg: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame-free pass geometry for part-frame track direction ``t (2,)`` at platform angle U.

    Returns ``(c, l)``, each ``(n,)``: nozzle k's track lies ``c_k`` to the left of nozzle 1's
    and runs ``l_k`` ahead of it along ``t`` (``r_k = R(-U) o_k``, ``c_k = n.r_k``, ``l_k = t.r_k``).
    """
    t = np.asarray(t, dtype=float)
    t = t / np.linalg.norm(t)
    n = np.array([-t[1], t[0]])
    r = rotate(np.asarray(offsets, dtype=float), -u_deg)
    return r @ n, r @ t


def polygon_offsets(n: int, side: float) -> np.ndarray:
    """Regular n-gon of side ``side``, numbered CCW from nozzle 1 at the origin; the side from
    the last nozzle to the first runs along +X (thesis fig. 10-11): ``(n, 2)``."""
    a = 2.0 * math.pi / n
    steps = np.array([[math.cos(k * a), math.sin(k * a)] for k in range(1, n)]) * side
    return np.round(np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)]), 9) + 0.0


def head_offsets(layout: str, n: int, pitch: float = 20.0, side: float = 20.0,
                 offsets=None) -> np.ndarray:
    """Machine-frame nozzle offsets ``(n, 2)`` for a ``linear``, ``polygon`` or ``custom`` head."""
    if n == 1:
        return np.zeros((1, 2))
    if layout == "linear":
        return np.column_stack([np.arange(n) * pitch, np.zeros(n)])
    if layout == "polygon":
        return polygon_offsets(n, side)
    return np.asarray(offsets, dtype=float).reshape(n, 2)


def platform_angle(u_deg):
    """Where the platform stands for a U axis value: ``u_deg`` modulo 360, in ``[0, 360)``."""
    return np.mod(u_deg, 360.0)

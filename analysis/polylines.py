"""Joining straight pieces into polylines (bead lines of the check, deposit paths of the view)."""

from __future__ import annotations

import numpy as np

from mnslice.tolerances import JOIN_TOL


def join_pieces(a: np.ndarray, b: np.ndarray, group: np.ndarray,
                tol: float = JOIN_TOL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Join consecutive pieces ``a[i] -> b[i]`` of one ``group`` whose ends meet (within ``tol``).

    ``a``/``b`` ``(r, 2)``, ``group`` ``(r,)`` -> vertices ``(r + p, 2)`` (each polyline's
    first ``a``, then every piece's ``b``), ``brk (r,) bool`` (the piece starts a polyline)
    and ``first (p,)``, the vertex each of the ``p`` polylines starts at.
    """
    r = len(a)
    brk = np.ones(r, dtype=bool)
    if r > 1:
        brk[1:] = (group[1:] != group[:-1]) | (np.linalg.norm(a[1:] - b[:-1], axis=1) > tol)
    pos_b = np.arange(r) + np.cumsum(brk)
    v = np.empty((r + int(brk.sum()), 2))
    v[pos_b] = b
    first = pos_b[brk] - 1
    v[first] = a[brk]
    return v, brk, first


def polyline_ids(first: np.ndarray, vertex_count: int) -> np.ndarray:
    """``(v,)`` the polyline of each vertex, from the polylines' first vertices ``(p,)``."""
    ids = np.zeros(vertex_count, dtype=np.int64)
    ids[first[1:]] = 1
    return np.cumsum(ids)

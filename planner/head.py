"""Which nozzles can print parallel tracks together, at which platform angle (thesis eq. 3-9).

The pass geometry itself (``c_k``, ``l_k``) is :func:`mnslice.frames.track_offsets`; this module
only solves for the angles. "Machine direction" ``phi`` is the angle of the head's travel in the
machine frame; for a part-frame direction ``t`` the platform angle is ``U = phi - angle(t)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from mnslice.errors import PlanError


@dataclass(frozen=True)
class Band:
    """A nozzle set that lays equally spaced parallel tracks at machine direction ``phi_deg``.

    ``lateral`` ``(n,)``: each nozzle's track offset to the left of nozzle 1's, across the
    travel direction (``nan`` for nozzles not in the band); ``ahead`` ``(n,)`` its lead along
    the travel. ``pitch`` is the spacing of adjacent tracks of the band.
    """

    phi_deg: float
    pitch: float
    lateral: np.ndarray
    ahead: np.ndarray

    @property
    def members(self) -> np.ndarray:
        """0-based nozzles of the band, ordered by lateral position."""
        idx = np.flatnonzero(~np.isnan(self.lateral))
        return idx[np.argsort(self.lateral[idx], kind="stable")]


def _projections(offsets: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lateral and along components of ``offsets (n, 2)`` for directions ``phi (m,)`` rad: ``(m, n)``."""
    d = np.stack([np.cos(phi), np.sin(phi)], -1)           # (m, 2)
    nrm = np.stack([-np.sin(phi), np.cos(phi)], -1)
    return nrm @ offsets.T, d @ offsets.T


class Head:
    """Nozzle offsets ``(n, 2)`` in the machine frame, nozzle 1 at the origin."""

    def __init__(self, offsets: np.ndarray, layout: str = "custom"):
        self.offsets = np.asarray(offsets, dtype=float).reshape(-1, 2)
        self.layout = layout

    @property
    def n(self) -> int:
        return len(self.offsets)

    @cached_property
    def is_collinear(self) -> bool:
        if self.n <= 2:
            return True
        v = self.offsets - self.offsets[0]
        return bool(np.linalg.matrix_rank(v, tol=1e-9) <= 1)

    @cached_property
    def perimeter_pair(self) -> tuple[int, int]:
        """Nozzles that print two perimeters at once: linear 1 and 2, polygon first and last."""
        if self.n < 2:
            raise PlanError("perimeter pairs need at least 2 nozzles")
        return (0, 1) if self.layout == "linear" or self.is_collinear else (0, self.n - 1)

    def band_at(self, phi_deg: float, members: np.ndarray | None = None) -> Band:
        """The band of ``members`` (default all) at machine direction ``phi_deg``."""
        lat, ahead = _projections(self.offsets, np.array([math.radians(phi_deg)]))
        lat, ahead = lat[0].copy(), ahead[0].copy()
        if members is not None:
            mask = np.ones(self.n, bool)
            mask[np.asarray(members)] = False
            lat[mask] = np.nan
            ahead[mask] = np.nan
        m = np.sort(lat[~np.isnan(lat)])
        pitch = float(np.mean(np.diff(m))) if len(m) > 1 else 0.0
        return Band(phi_deg % 360.0, pitch, lat, ahead)

    def spacing_angle(self, a: int, b: int, spacing: float, lead: bool = False) -> float:
        """Machine direction at which nozzle ``b``'s track lies ``spacing`` left of nozzle ``a``'s
        (thesis eq. 7-8 generalised). ``lead`` picks the solution where ``b`` runs ahead."""
        v = self.offsets[b] - self.offsets[a]
        dist = float(np.hypot(*v))
        if abs(spacing) > dist + 1e-12:
            raise PlanError(f"track spacing {spacing:.3f} mm exceeds the nozzle distance {dist:.3f} mm")
        theta = math.atan2(v[1], v[0])
        alpha = math.asin(max(-1.0, min(1.0, spacing / dist)))
        # lateral = dist*sin(theta - phi) = spacing;  ahead = dist*cos(theta - phi)
        phi = theta - alpha if lead else theta - (math.pi - alpha)
        return math.degrees(phi) % 360.0

    def linear_band(self, spacing: float, lead: bool = False) -> Band:
        """Collinear head: all nozzles at equal spacing ``spacing`` (eq. 7)."""
        if not self.is_collinear:
            raise PlanError("linear_band needs a collinear head")
        phi = self.spacing_angle(0, 1, spacing, lead)
        return self.band_at(phi)

    @cached_property
    def equal_spacing_bands(self) -> tuple[Band, ...]:
        """All machine directions (mod 360) where every nozzle's track is equally spaced
        (thesis eq. 3-6 for regular polygons; numeric for any head). Sorted by ``phi``."""
        if self.n == 1:
            return (self.band_at(0.0),)
        if self.is_collinear:
            raise PlanError("a collinear head has equal spacing in every direction")
        phi = np.radians(np.arange(0.0, 360.0, 0.02))

        def badness(ph: np.ndarray) -> np.ndarray:
            lat, _ = _projections(self.offsets, np.atleast_1d(ph))
            gaps = np.diff(np.sort(lat, axis=1), axis=1)
            mean = gaps.mean(axis=1)
            return np.where(mean > 1e-9, (gaps.max(axis=1) - gaps.min(axis=1)) / np.maximum(mean, 1e-9), 1e9)

        g = badness(phi)
        cand = np.flatnonzero((g < np.roll(g, 1)) & (g <= np.roll(g, -1)) & (g < 0.05))
        bands: list[Band] = []
        step = math.radians(0.02)
        for i in cand:
            lo, hi = phi[i] - step, phi[i] + step
            for _ in range(80):  # golden-section refinement
                m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
                if badness(m1)[0] < badness(m2)[0]:
                    hi = m2
                else:
                    lo = m1
            best = 0.5 * (lo + hi)
            if badness(best)[0] < 1e-6:
                bands.append(self.band_at(math.degrees(best)))
        uniq: list[Band] = []
        for b in sorted(bands, key=lambda b: b.phi_deg):
            if not uniq or abs(b.phi_deg - uniq[-1].phi_deg) > 1e-4:
                uniq.append(b)
        if uniq and abs(uniq[0].phi_deg + 360 - uniq[-1].phi_deg) < 1e-4:
            uniq.pop()
        return tuple(uniq)


TILING_STEP_DEG = 0.002      # the scan of machine directions for tiling bands (then refined)
TILING_LATERAL_TOL = 1e-4    # mm: how far a nozzle's track may lie from its line


def tiles_once(rank: np.ndarray) -> bool:
    """Whether the line offsets ``rank (n,)`` (first 0) tile the lines: over their greatest
    common divisor they are a complete residue system mod n."""
    n = len(rank)
    g = int(np.gcd.reduce(np.abs(rank[1:])))
    return g > 0 and len(set(((rank // g) % n).tolist())) == n


def _line_fit(offsets: np.ndarray, phi: np.ndarray, spacing: float):
    """Per direction ``phi (m,)`` rad: the nearest whole line offsets ``(m, n)`` of the tracks
    (nozzle 1 on line 0), the spacing that fits them best ``(m,)`` and the worst track's
    distance from its line ``(m,)`` mm."""
    v = offsets - offsets[0]
    lat = np.cos(phi)[:, None] * v[None, :, 1] - np.sin(phi)[:, None] * v[None, :, 0]
    rank = np.rint(lat / spacing)
    s = (rank * lat).sum(axis=1) / np.maximum((rank * rank).sum(axis=1), 1e-12)
    return rank, s, np.abs(lat - rank * s[:, None]).max(axis=1)


def tiling_bands(head: Head, spacing: float, rel_tol: float) -> tuple[tuple[Band, float], ...]:
    """``(band, line spacing)`` of every machine direction (mod 180) where all the head's
    nozzles lay tracks on lines ``s`` apart, ``s`` within ``rel_tol`` of ``spacing``, each
    line laid once (:func:`tiles_once`): the tracks need not be equally spaced, only whole
    numbers of lines apart. The best direction of each set of line offsets, sorted by it."""
    step = math.radians(TILING_STEP_DEG)
    phi = np.arange(0.0, math.pi, step)
    rank, s, err = _line_fit(head.offsets, phi, spacing)
    near = np.flatnonzero((err < 2.0 * step * np.abs(head.offsets).max() + TILING_LATERAL_TOL)
                          & (np.abs(s / spacing - 1.0) <= 1.5 * rel_tol))
    found: dict[tuple, tuple[float, float, float]] = {}
    fine = np.linspace(-step, step, 201)
    for i in near.tolist():
        ph = phi[i] + fine
        r, sf, e = _line_fit(head.offsets, ph, spacing)
        j = int(np.argmin(e))
        key = tuple(r[j].astype(int).tolist())
        ok = e[j] < TILING_LATERAL_TOL and abs(sf[j] / spacing - 1.0) <= rel_tol
        if ok and (key not in found or e[j] < found[key][2]) and tiles_once(r[j].astype(int)):
            found[key] = (float(ph[j]), float(sf[j]), float(e[j]))
    rows = sorted(found.values())
    return tuple((head.band_at(math.degrees(ph) % 360.0), sf) for ph, sf, _ in rows)


def thesis_polygon_angles(n: int, side: float) -> tuple[float, float, float]:
    """Thesis eq. 3, 4 and 6 for a regular n-gon: ``(a, p, dp)`` (radians, radians, mm)."""
    a = 2.0 * math.pi / n
    k = (n - 1) * a / 2.0
    num = math.sin(a / 2) ** 2 - (n - 1) * math.sin(k) ** 2
    den = math.sin(a / 2) * math.cos(a / 2) - (n - 1) * math.sin(k) * math.cos(k)
    p = math.atan(num / den)
    dp = side / 2.0 * math.cos((a - math.pi / 2.0) + p)
    return a, p, dp

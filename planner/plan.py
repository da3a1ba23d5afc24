"""Layer regions -> ordered passes (the multi-nozzle process plan).

Strategies (``[print] strategy``):
- ``thesis``: Mhatre 2019 as published — perimeters in pairs turning at every vertex,
  uni-directional infill passes with all nozzles.
- ``fast``: bi-directional (serpentine) infill bands, perimeter pairs only on edges long enough
  to repay the stagger, and per layer the cheaper of the n-nozzle and the one-nozzle infill plan.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace

import numpy as np
import shapely

from mnslice.config import Config
from mnslice.errors import PlanError
from mnslice.features import Feature
from mnslice.frames import rotate, track_offsets
from mnslice.slicer.model import Layer, LayerRegions, Loop

from .arcs import arc_alignments, arc_passes, around_axis
from .bridges import air_fill_jobs, overhang_perimeters
from .gapfill import thick_line_passes
from .solidgaps import MIN_LENGTH_W, solid_gap_passes
from .head import Band, Head, tiling_bands
from .layercache import RecentCache, feed_digest
from .infill import Raster, band_passes, band_tiling, flatten_segments, line_segments
from .loops import (nearest_angle, nearest_first, group_loop_passes, match_edges, rotate_to_start,
                    single_loop_passes)
from .model import LayerPlan, Pass, reversed_passes
from .pairs import neighbour_groups, passes_seconds, with_coupled_pairs
from .passes import pass_time
from .patterns import WAVY_PATTERNS, fit_pattern, pattern_passes
from .strips import STRIP_SAVING, edge_passes, lines_within, strip_counts, strip_edge_bands, strip_islands


@dataclass(frozen=True)
class InfillGeometry:
    band: Band       # nozzles laying parallel lines together
    spacing: float   # line spacing actually used (divides the band pitch)


def make_head(cfg: Config) -> Head:
    return Head(cfg.head.offset_array(), cfg.head.layout)


def infill_candidates(head: Head, spacing: float, layer_index: int, solid: bool,
                      strategy: str, sparse_tol: float | None = None) -> list[InfillGeometry]:
    """Bands that can lay lines ``spacing`` apart (eq. 7 / eq. 3-6 with fig. 16's interleave).

    ``thesis``: one band — linear heads at adjacent-line spacing, polygon heads alternating
    their equal-spacing directions per layer. ``fast``: every candidate worth costing — linear
    heads may also put nozzle 2 ``j`` lines away (less stagger, interleaved passes), polygon
    heads any of their directions; with ``sparse_tol`` a sparse area whose bands all lie
    farther than that share from ``spacing`` takes the tiling bands within it instead.
    """
    if head.n == 1:
        return [InfillGeometry(head.band_at(0.0), spacing)]
    if head.is_collinear:
        if strategy == "thesis":
            return [InfillGeometry(head.linear_band(spacing), spacing)]
        reach = 0.97 * float(np.linalg.norm(head.offsets[1] - head.offsets[0]))
        jmax = max(1, int(reach // spacing))
        js = sorted({1, jmax, *[j for j in (2, 3, 4, 6, 8, 12, 16, 24, 32) if j < jmax],
                     *[max(1, int(jmax * f)) for f in (0.5, 0.75, 0.9)]})
        return [InfillGeometry(head.linear_band(j * spacing), spacing) for j in js]
    bands = head.equal_spacing_bands
    if not bands:
        raise PlanError(f"this {head.n}-nozzle head has no direction in which all its nozzles "
                        "lay equally spaced tracks; use a linear layout or a custom head")
    distinct = [b for b in bands if b.phi_deg < 180.0 - 1e-6]
    chosen = [distinct[layer_index % len(distinct)]] if strategy == "thesis" else distinct
    out = []
    for band in chosen:
        ratio = band.pitch / spacing
        m = max(1, round(ratio))  # nearest spacing: solid beads overlap or gap by < 3%
        out.append(InfillGeometry(band, band.pitch / m))
    if strategy == "fast" and solid:  # solid areas: no gaps between the beads
        out = [g for g in out if g.spacing <= spacing * (1.0 + SOLID_GAP_TOL)]
        out += [InfillGeometry(b, s) for b, s in head_tiling_bands(head, spacing)]
    elif strategy == "fast" and sparse_tol is not None \
            and not any(abs(g.spacing / spacing - 1.0) <= sparse_tol for g in out):
        # sparse areas: no band near the wanted spacing (the density off by over that share),
        # so the bands that tile lines within it, where there are some
        out = [InfillGeometry(b, s) for b, s in head_tiling_bands(head, spacing, sparse_tol)] or out
    return out


def pair_geometries(head: Head, spacing: float, lines: int,
                    apart: tuple[int, ...] = (1, 2)) -> list[InfillGeometry]:
    """Two-nozzle bands of the head's closest nozzle pairs laying lines ``j`` apart (``j`` in
    ``apart``, below ``lines``), nozzle b behind or ahead: for areas of a few lines, where a band
    of all nozzles cannot lay adjacent lines together (a square head's four tracks are never
    within a few line widths of each other)."""
    if head.n < 2 or lines < 2:
        return []
    a, b = np.triu_indices(head.n, 1)
    dist = np.hypot(*(head.offsets[b] - head.offsets[a]).T)
    close = dist <= dist.min() * (1.0 + 1e-6)
    return [InfillGeometry(head.band_at(head.spacing_angle(int(i), int(k), j * spacing, lead),
                                        members=np.array([i, k])), spacing)
            for i, k in zip(a[close], b[close]) for j in apart if j < lines
            for lead in (False, True)]


SOLID_GAP_TOL = 1e-3     # a solid band's line spacing may exceed the wanted one by this share
SOLID_TILING_TOL = 3e-3  # and a tiling band's differ from it by this share


def head_tiling_bands(head: Head, spacing: float, rel_tol: float = SOLID_TILING_TOL):
    """:func:`.head.tiling_bands` of ``head`` near ``spacing`` (once per head, spacing and
    tolerance)."""
    key = (head.offsets.tobytes(), round(spacing, 9), rel_tol)
    if key not in _TILING_CACHE:
        _TILING_CACHE[key] = tiling_bands(head, spacing, rel_tol)
    return _TILING_CACHE[key]


_TILING_CACHE: dict = {}


def _band_for(head: Head, geo: InfillGeometry, angle: float, u_now: float) -> tuple[Band, float]:
    """The band's nozzle laterals for part-frame angle ``angle`` and the platform angle."""
    if head.n == 1:
        return geo.band, 0.0
    t = rotate(np.array([1.0, 0.0]), angle)
    u = nearest_angle(geo.band.phi_deg - angle, u_now)
    lat, ahead = track_offsets(head.offsets, u, t)
    out = np.isnan(geo.band.lateral)               # nozzles not in the band stay out of it
    return Band(geo.band.phi_deg, geo.band.pitch, np.where(out, np.nan, lat),
                np.where(out, np.nan, ahead)), u


#: area plans :func:`_fill_area_passes` keeps (per process): a part's walls and strips recur
#: from layer to layer where the rest of the layer does not (the box's walls beside its pockets)
FILL_CACHE_SIZE = 256
_FILL_CACHE = RecentCache()


def _fill_area_passes(area, feature: Feature, angle: float, spacing_wanted: float, solid: bool,
                      head: Head, cfg: Config, layer_index: int, speed: float,
                      u_now: float, extra: tuple = (), sparse_tol: float | None = None) -> list[Pass]:
    """:func:`_fill_area_plan`, remembered by its arguments (the area's WKB, the others' values;
    the head and config by identity: the planner's own; the layer's index only where the
    ``thesis`` strategy reads it). Its passes are shared: callers replace them, never change them."""
    if area is None or area.is_empty:
        return []
    h = hashlib.blake2b(digest_size=20)
    try:
        feed_digest(h, (int(feature), angle, spacing_wanted, solid, speed, u_now, sparse_tol,
                        layer_index if cfg.print.strategy == "thesis" else None, extra))
    except TypeError:
        return _fill_area_plan(area, feature, angle, spacing_wanted, solid, head, cfg, layer_index,
                               speed, u_now, extra, sparse_tol)
    key = (shapely.to_wkb(area, hex=False, output_dimension=2, include_srid=False), h.digest(),
           id(head), id(cfg))
    kept = _FILL_CACHE.get(key)
    if kept is not None and kept[0] is head and kept[1] is cfg:
        return list(kept[2])
    passes = _fill_area_plan(area, feature, angle, spacing_wanted, solid, head, cfg, layer_index,
                             speed, u_now, extra, sparse_tol)
    _FILL_CACHE.put(key, (head, cfg, tuple(passes)), FILL_CACHE_SIZE)
    return passes


def _fill_area_plan(area, feature: Feature, angle: float, spacing_wanted: float, solid: bool,
                    head: Head, cfg: Config, layer_index: int, speed: float,
                    u_now: float, extra: tuple = (), sparse_tol: float | None = None) -> list[Pass]:
    """The cheapest plan over the candidate bands (and ``extra`` ones; in ``fast``, one
    nozzle alone too) by the rough cost (:func:`plan_cost`); in ``fast``, a multi-nozzle plan
    only where the trapezoidal estimate too finds it faster than nozzle 1 alone.

    In ``fast``, a polygon band's spacing (its pitch over a whole number) differs a little from
    the wanted one, so its lines lie elsewhere: the pieces of ``area`` they miss altogether get
    the wanted raster's lines (the one-nozzle plan's there) from nozzle 1 (see ARCHITECTURE.md)."""
    if area is None or area.is_empty:
        return []
    strategy = cfg.print.strategy
    serpentine = strategy == "fast"
    alone = Head(head.offsets[:1])
    cands = [(head, g) for g in infill_candidates(head, spacing_wanted, layer_index, solid, strategy,
                                                  sparse_tol)]
    cands += [(head, g) for g in extra]
    if strategy == "fast" and head.n > 1:
        cands.append((alone, InfillGeometry(alone.band_at(0.0), spacing_wanted)))
    # a sparse area's edge pieces lie on its perimeter bead; support has no perimeter round it
    w = cfg.print.line_width if solid or feature is Feature.INTERNAL_INFILL else 0.0
    rasters: dict[float, Raster] = {}

    def raster(spacing: float) -> Raster:
        key = round(spacing, 9)
        if key not in rasters:
            rasters[key] = _raster(area, angle, spacing, raster_y0(area, angle, spacing, solid), w,
                                   solid)
        return rasters[key]

    def build(h: Head, geo: InfillGeometry, phase: int = 0, r: Raster | None = None,
              u_at: float = u_now) -> list[Pass]:
        band, u = _band_for(h, geo, angle, u_at)
        passes = band_passes(r or raster(geo.spacing), band, u, feature, speed, serpentine, phase)
        if h is not head:  # one nozzle alone: keep the platform where it is
            passes = [replace(p, u=u_at) for p in passes]
        return passes

    if len(cands) == 1 and strategy == "thesis" or head.n == 1:
        return build(*cands[0])
    # the cheapest candidate, then the cheapest phase for it: where the blocks of n*m lines
    # start matters at the area's edges
    scored = [(plan_cost(ps, cfg, u_now), i, ps) for i, (h, g) in enumerate(cands)
              for ps in [build(h, g)]]
    cost, i, best = min(scored, key=lambda r: (r[0], r[1]))
    h, geo = cands[i]
    block = h.n * band_tiling(geo.band, geo.spacing)[1] if h.n > 1 else 1
    tries = 1 if strategy == "thesis" else (4 if solid else 8)
    for phase in range(max(1, -(-block // tries)), block, max(1, -(-block // tries))):
        passes = build(h, geo, phase=phase)
        c = plan_cost(passes, cfg, u_now)
        if c < cost - 1e-9:
            best, cost = passes, c
    single = scored[-1][2] if cands[-1][0] is alone else None    # (fast: nozzle 1's own plan)
    if round(geo.spacing, 9) != round(spacing_wanted, 9):
        if solid and h is head and not _others_lay(best):   # nozzle 1 alone after all: at
            return single if single is not None else build(alone, cands[-1][1])   # the wanted spacing
        missed = _unreached(area, raster(geo.spacing))
        if not missed.is_empty:
            wanted = _raster(missed, angle, spacing_wanted,
                             raster_y0(area, angle, spacing_wanted, solid), w, solid)
            best = best + build(alone, cands[-1][1], r=wanted, u_at=best[-1].u if best else u_now)
    if strategy != "fast" or h is alone:
        return best
    # the rough cost misjudges short lines (a bridge's, each pair of them a pass with its
    # stagger, retractions and primes): the trapezoidal estimate decides
    if _estimated_seconds(single, cfg, layer_index, u_now) \
            < _estimated_seconds(best, cfg, layer_index, u_now):
        return single
    return best


def _estimated_seconds(passes: list[Pass], cfg: Config, layer_index: int, u_now: float) -> float:
    """The trapezoidal estimate of ``passes`` as emitted (:func:`.pairs.passes_seconds`, on a
    layer of the config's height) and of the platform's turn to them from ``u_now``."""
    if not passes:
        return 0.0
    h = cfg.print.first_layer_height if layer_index == 0 else cfg.print.layer_height
    layer = Layer(index=layer_index, z=h, height=h, region=shapely.MultiPolygon())
    turn = abs(float(passes[0].u) - u_now) / cfg.machine.rotation_speed
    return passes_seconds(passes, layer, cfg) + turn


def _others_lay(passes: list[Pass]) -> bool:
    """Whether any nozzle but nozzle 1 lays a span in ``passes``."""
    return any(len(p.spans) and bool((p.spans[:, 0] != 0).any()) for p in passes)


def _lateral_bounds(area, angle: float) -> tuple[float, float]:
    """The lowest and highest lateral position of ``area`` across lines at ``angle`` degrees
    (its y extent in the frame rotated by ``-angle``)."""
    b = shapely.affinity.rotate(area, -angle, origin=(0, 0)).bounds
    return b[1], b[3]


def raster_y0(area, angle: float, spacing: float, solid: bool) -> float:
    """Lateral position of line 0: solid areas start half a spacing inside their lowest point
    (:func:`_lateral_bounds`), sparse ones on a grid fixed to the part frame."""
    if not solid:
        return 0.0
    return _lateral_bounds(area, angle)[0] + spacing / 2.0


#: a line piece whose centre keeps at least ``HUG_DEPTH * w`` inside its area over less
#: than ``HUG_SHARE`` of its length runs along the area's edge, half on the perimeter bead
HUG_DEPTH, HUG_SHARE = 0.3, 0.5


def _raster(area, angle: float, spacing: float, y0: float, bead_width: float,
            solid: bool) -> Raster:
    """The lines of ``area`` ``spacing`` apart at ``angle``, line 0 at lateral ``y0``, without
    the pieces that hug the area's edge (``bead_width`` beads): a sparse one would lie on the
    perimeter bead, a solid one's strip is left to :mod:`.solidgaps`' gap fill, as wide as it
    is (solid line ends on slanted edges are pulled back by the bead too)."""
    line, ends = flatten_segments(line_segments(area, angle, spacing, y0,
                                                bead_width if solid else 0.0))
    if bead_width > 0 and len(line):
        keep = ~_hugging(area, angle, line, ends, spacing, y0, bead_width, solid)
        line, ends = line[keep], ends[keep]
    return Raster(line, ends, spacing, y0, angle)


def _hugging(area, angle: float, line: np.ndarray, ends: np.ndarray, spacing: float, y0: float,
             w: float, solid: bool) -> np.ndarray:
    """``(k,) bool``: the pieces (``line``, ``ends`` of a raster) whose centre lies within
    ``HUG_DEPTH * w`` of the area's edge over more than ``1 - HUG_SHARE`` of their length; of a
    ``solid`` raster only those long enough that the gap fill takes their strip over."""
    deep = shapely.buffer(area, -HUG_DEPTH * w, join_style="mitre")
    if deep.is_empty:
        return np.ones(len(line), bool)
    length = ends[:, 1] - ends[:, 0]
    inside = _length_within(deep, angle, line, ends, spacing, y0)
    # a short solid piece's strip would be too short for the gap fill (solidgaps.MIN_LENGTH_W): kept
    return (inside < HUG_SHARE * length) & ((length >= (MIN_LENGTH_W + 1.0) * w) | (not solid))


def _length_within(region, angle: float, line: np.ndarray, ends: np.ndarray, spacing: float,
                   y0: float) -> np.ndarray:
    """``(k,)``: the length of each raster piece (``line``, ``ends`` ``(k, 2)``) inside
    ``region``: the region's own pieces on the same grid lines (one scanline pass, as
    :func:`line_segments` clips) overlapped with it, instead of k polygon intersections."""
    rline, rends = flatten_segments(line_segments(region, angle, spacing, y0))
    lo = np.searchsorted(rline, line, side="left")
    count = np.searchsorted(rline, line, side="right") - lo
    piece = np.repeat(np.arange(len(line)), count)
    other = lo[piece] + np.arange(len(piece)) - np.repeat(np.cumsum(count) - count, count)
    overlap = np.minimum(ends[piece, 1], rends[other, 1]) - np.maximum(ends[piece, 0], rends[other, 0])
    return np.bincount(piece, np.maximum(overlap, 0.0), minlength=len(line))


def _unreached(area, raster: Raster):
    """The polygons of ``area`` that none of the raster's line pieces lies in (MultiPolygon)."""
    polys = shapely.get_parts(area)
    polys = polys[shapely.get_type_id(polys) == 3]
    mid = np.column_stack([raster.ends.mean(axis=1), raster.y0 + raster.line * raster.spacing])
    points = shapely.points(rotate(mid, raster.angle_deg)) if len(mid) else np.array([], object)
    reached = shapely.STRtree(points).query(polys, predicate="contains")[0]
    return shapely.MultiPolygon(list(np.delete(polys, np.unique(reached))))


def plan_cost(passes: list[Pass], cfg: Config, u_now: float) -> float:
    """Estimated seconds: passes, stops, travels and rotations (for choosing among plans)."""
    if not passes:
        return 0.0
    m = cfg.machine
    per_span = cfg.print.strategy == "thesis"
    cost = sum(pass_time(p, stops_per_span=per_span) for p in passes)
    cost += abs(passes[0].u - u_now) / m.rotation_speed
    for p, q in zip(passes[:-1], passes[1:]):
        if not q.chain:
            cost += float(np.hypot(*(q.origin - p.end))) / m.travel_speed + 0.1
        cost += abs(q.u - p.u) / m.rotation_speed
    return cost


def _drop_slivers(area, w: float):
    """The polygons of ``area`` that are more than rounding debris (area >= w^2 / 10)."""
    parts = shapely.get_parts(area)
    parts = parts[shapely.get_type_id(parts) == 3]
    return shapely.MultiPolygon(list(parts[shapely.area(parts) >= 0.1 * w * w]))


def layer_speed(pc, name: str, layer_index: int) -> float:
    """The speed ``name`` of ``pc`` (PrintConfig) on layer ``layer_index`` (the first layer's own)."""
    if layer_index == 0:
        return pc.first_layer_speed
    return getattr(pc, name)


def infill_angle(pc, layer_index: int) -> float:
    """Part-frame angle of the layer's rectilinear lines (turned 90 degrees every other layer)."""
    return pc.infill_angle + (90.0 if layer_index % 2 else 0.0)


def infill_jobs(reg: LayerRegions, pc) -> list[tuple]:
    """The layer's infill areas in the order they are laid: ``(area, feature, spacing, solid,
    speed name)`` for solid, top solid and sparse infill (``pc``: PrintConfig)."""
    top = reg.top if reg.top is not None else shapely.MultiPolygon()
    solid_inner = _drop_slivers(reg.solid.difference(top), pc.line_width) if not top.is_empty \
        else reg.solid
    jobs = [(solid_inner, Feature.SOLID_INFILL, pc.line_width, True, "solid_infill_speed"),
            (top, Feature.TOP_SOLID_INFILL, pc.line_width, True, "top_solid_infill_speed")]
    if pc.infill_density > 0 and reg.sparse is not None and not reg.sparse.is_empty:
        if pc.infill_density >= 0.999:
            jobs.append((reg.sparse, Feature.SOLID_INFILL, pc.line_width, True, "solid_infill_speed"))
        else:
            jobs.append((reg.sparse, Feature.INTERNAL_INFILL, pc.line_width / pc.infill_density,
                         False, "infill_speed"))
    return jobs


# where every layer's first loop starts (the vertex nearest this point: an aligned "rear" seam)
SEAM_HINT = np.array([0.0, 1.0e4])


class LayerPlanner:
    """Plans one layer at a time. Each layer starts afresh at platform angle 0 with its seam
    at the rear (``SEAM_HINT``), so a layer's plan depends on its regions alone and layers
    can be planned in parallel; the cross-layer step unwinds U between layers (``planner.crosslayer``)."""

    #: sparse bands farther than this share from the wanted spacing give way to tiling bands
    #: (:func:`infill_candidates`; None: off, the nearest band's spacing as it is)
    sparse_spacing_tol: float | None = None

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.head = make_head(cfg)
        self.u = 0.0
        self.cursor: np.ndarray | None = SEAM_HINT
        self.pair_cache: dict = {}   # coupled-pair choices by loop group (planner.pairs)
        self.air_cache: dict = {}    # support / bridge passes by area (support repeats up a column)
        self.pattern_head = self.head  # the head honeycomb / gyroid are scaled for (planner.patterns)
        self.sparse, self.beside = None, None   # the layer's sparse area (and grown: _sparse_beside)

    # ---------------------------------------------------------------- speeds
    def _speed(self, name: str, layer_index: int) -> float:
        return layer_speed(self.cfg.print, name, layer_index)

    # ---------------------------------------------------------------- loops
    def _loop_passes(self, loops: tuple[Loop, ...], layer_index: int) -> list[Pass]:
        head, pc = self.head, self.cfg.print
        out: list[Pass] = []
        groups = self._pair_loops(loops) if head.n > 1 else [[lp] for lp in loops]
        if not pc.external_perimeter_first:
            groups = sorted(groups, key=lambda g: (g[0].island, -g[0].depth))
        for joined in neighbour_groups(groups, head, pc.strategy):
            u_now, cursor = self.u, self.cursor
            straight: dict = {}    # the groups' straight plans, for the joined plan and alone
            together = self._joined_passes(joined, layer_index, straight) if len(joined) > 1 else None
            self.u, self.cursor = u_now, cursor
            passes = []
            for group in joined:   # each group alone, as where no neighbour is near
                r, f, v, p = self._straight_group(group, layer_index, straight)
                p = with_coupled_pairs(p, r, f, v, head, self.cfg, self.layer, self.u,
                                       self.pair_cache, cursor=self.cursor)
                if p:
                    self.u, self.cursor = p[-1].u, p[-1].end
                passes += p
            if together is not None:
                self.cursor = cursor
                if self._from_cursor(together) < self._from_cursor(passes) - 1e-6:
                    passes = together
            if passes:
                self.u = passes[-1].u
                self.cursor = passes[-1].end
            out += passes
        return out

    def _joined_passes(self, joined: list[list[Loop]], layer_index: int,
                       straight: dict | None = None) -> list | None:
        """Neighbouring loop groups (``pairs.neighbour_groups``) as one group for
        ``with_coupled_pairs`` (their straight plans one after the other, from the cursor):
        its plan with couplings of one group's loops with the other's, or None where it has
        no coupled pass (``straight``: see :meth:`_straight_group`)."""
        u_now, cursor, rings, feats, speeds, passes = self.u, self.cursor, [], [], [], []
        for group in joined:
            r, f, v, p = self._straight_group(group, layer_index, straight)
            rings, feats, speeds, passes = rings + r, feats + f, speeds + v, passes + p
            if p:
                self.u, self.cursor = p[-1].u, p[-1].end
        plan = with_coupled_pairs(passes, rings, feats, speeds, self.head, self.cfg,
                                  self.layer, u_now, self.pair_cache, cursor=cursor)
        return None if plan is passes else plan

    def _straight_group(self, group: list[Loop], layer_index: int, memo: dict | None = None):
        """A loop group's rings (from the cursor), features, speeds and its plan without coupled
        passes: one loop by nozzle 1, two by the perimeter pair (:meth:`_pair_passes`).
        ``memo`` keeps them by group, platform angle and cursor (a group planned alone from
        where the joined plan planned it gets the same)."""
        key = (id(group), np.float64(self.u).tobytes(),
               None if self.cursor is None else np.asarray(self.cursor, float).tobytes())
        if memo is not None and key in memo:
            return memo[key]
        out = self._straight_group_planned(group, layer_index)
        if memo is not None:
            memo[key] = out
        return out

    def _straight_group_planned(self, group: list[Loop], layer_index: int):
        """:meth:`_straight_group`, planned."""
        head = self.head
        rings = [rotate_to_start(lp.points, self.cursor) for lp in group]
        feats = [Feature.EXTERNAL_PERIMETER if lp.depth == 0 else Feature.PERIMETER for lp in group]
        speeds = [self._speed("external_perimeter_speed" if lp.depth == 0 else "perimeter_speed",
                              layer_index) for lp in group]
        if len(group) == 1:
            passes = single_loop_passes(rings[0], 0, self.u, head.offsets, feats[0], speeds[0])
        else:
            passes = self._pair_passes(group, rings, feats, speeds)
            rings = [rings[0]] + [rotate_to_start(r, rings[0][0]) for r in rings[1:]]
        return rings, feats, speeds, passes

    def _pair_passes(self, group: list[Loop], rings: list[np.ndarray], feats: list[Feature],
                     speeds: list[float]) -> list[Pass]:
        """Two perimeter loops by the perimeter pair (see :meth:`_group_passes`)."""
        rings = [rings[0]] + [rotate_to_start(r, rings[0][0]) for r in rings[1:]]
        return self._group_passes(rings, list(self.head.perimeter_pair), self.cfg.print.line_width,
                                  feats, speeds)

    def _group_passes(self, rings: list[np.ndarray], nozzles: list[int], spacing: float,
                      feats: list[Feature], speeds: list[float]) -> list[Pass]:
        """Parallel rings by a nozzle group. ``thesis`` groups every edge; ``fast`` costs
        grouping every edge, only edges longer than the stagger, and no grouping (each ring by
        nozzle 1 without turning), and keeps the cheapest."""
        head, pc = self.head, self.cfg.print
        stagger = float(np.linalg.norm(head.offsets[nozzles[-1]] - head.offsets[nozzles[0]]))
        options = [1.0] if pc.strategy == "thesis" else [1.0, stagger + 5.0, math.inf]
        best, best_cost = [], math.inf
        for min_edge in options:
            if math.isinf(min_edge):
                passes = []
                for ring, f, v in zip(rings[::-1], feats[::-1], speeds[::-1]):
                    passes += single_loop_passes(ring, 0, self.u, head.offsets, f, v)
            else:
                passes, _ = group_loop_passes(rings, nozzles, spacing, head, feats, speeds,
                                              min_edge, self.u)
            if len(options) == 1:
                return passes
            cost = plan_cost(passes, self.cfg, self.u)
            if cost < best_cost - 1e-9:
                best, best_cost = passes, cost
        return best

    def _pair_loops(self, loops: tuple[Loop, ...]) -> list[list[Loop]]:
        """Depth d and d+1 loops of one island and side, one-to-one: [[outer, inner], [single]...]."""
        w = self.cfg.print.line_width
        used: set[int] = set()
        groups: list[list[Loop]] = []
        # only loops whose boxes overlap can be partners: skip the rest without matching edges
        box = np.array([[*lp.points.min(axis=0), *lp.points.max(axis=0)] for lp in loops])
        for i, lp in enumerate(loops):
            if i in used or lp.depth % 2:
                continue
            near = np.flatnonzero((box[:, 0] <= box[i, 2] + 2 * w) & (box[:, 2] >= box[i, 0] - 2 * w)
                                  & (box[:, 1] <= box[i, 3] + 2 * w) & (box[:, 3] >= box[i, 1] - 2 * w))
            best, best_hits = None, 0
            for j in near.tolist():
                other = loops[j]
                if j in used or other.depth != lp.depth + 1 or other.island != lp.island \
                        or other.is_hole != lp.is_hole:
                    continue
                hits = int((match_edges(lp.points, other.points, w) >= 0).sum())
                if hits > best_hits:
                    best, best_hits = j, hits
            used.add(i)
            if best is not None:
                used.add(best)
                groups.append([lp, loops[best]])
            else:
                groups.append([lp])
        groups += [[lp] for i, lp in enumerate(loops) if i not in used]
        return groups

    # ---------------------------------------------------------------- infill
    def _infill_passes(self, reg: LayerRegions) -> list[Pass]:
        pc, head = self.cfg.print, self.head
        idx = reg.layer.index
        angle = infill_angle(pc, idx)
        jobs = infill_jobs(reg, pc)
        out: list[Pass] = []
        for area, feature, spacing, solid, speed_name in jobs:
            if area is None or area.is_empty:
                continue
            speed, gaps = self._speed(speed_name, idx), None
            if pc.infill_pattern == "concentric":
                passes = self._concentric(area, feature, spacing, speed, idx)
            elif pc.infill_pattern in WAVY_PATTERNS and feature is Feature.INTERNAL_INFILL:
                passes = self._wavy(area, feature, speed, reg)
            else:
                passes = _fill_area_passes(area, feature, angle, spacing, solid, head, self.cfg,
                                           idx, speed, self.u, sparse_tol=self.sparse_spacing_tol)
                passes, gaps = self._arcs_if_faster(area, feature, spacing, solid, speed, passes)
            if passes:
                self.u = passes[-1].u
                self.cursor = passes[-1].end
            out += passes
            if solid:
                out += self._solid_gaps(area, passes, idx, gaps)
        return out

    def _arcs_if_faster(self, area, feature: Feature, spacing: float, solid: bool, speed: float,
                        passes: list[Pass]) -> tuple[list, list | None]:
        """A ring round the platform axis in arcs (:mod:`.arcs`) where the trapezoidal estimate
        of their rows (and the travel to them) beats ``passes``; else ``passes``. One nozzle
        keeps its straight lines (the one-nozzle reference plan stays what it was). With the
        plan, its solid gap fill where it was computed to time it (else None)."""
        pc = self.cfg.print
        if pc.strategy != "fast" or self.head.n < 2 or not pc.arc_infill:
            return passes, None

        def timed(ps: list, bound: float = math.inf):   # seconds with the solid gap fill it
            # leaves, and that fill; the fill not made where ``ps`` alone take ``bound`` or more
            if solid and ps and self._from_cursor(ps) >= bound:
                return math.inf, None
            extra = self._solid_gaps_after(area, ps, self.layer.index) if solid and ps else None
            return self._from_cursor(list(ps) + (extra or [])), extra

        best, best_s, best_gaps = passes, None, None
        for arcs in self._arc_candidates(area, feature, spacing, solid, speed):
            if not arcs:
                continue
            if best_s is None:
                best_s, best_gaps = timed(passes)
            t, extra = timed(arcs, best_s - 1e-6)
            if t < best_s - 1e-6:
                best, best_s, best_gaps = arcs, t, extra
        return best, best_gaps

    def _arc_candidates(self, area, feature: Feature, spacing: float, solid: bool, speed: float):
        """The arc plans of ``area`` to time: the whole area on one set of radii (each of its
        alignments), and for a solid area of several rings apart (a sloping wall's thin inner
        and outer skins) each ring on its own radii, outermost first (the whole area's radii
        fit one ring's edges and leave strips of gap fill along the others')."""
        pc = self.cfg.print
        for align in arc_alignments(area, spacing, solid, pc.line_width):
            yield arc_passes(area, feature, spacing, solid, self.head, self.cfg, speed, self.u,
                             align)
        rings = _radial_groups(area) if solid else []
        if len(rings) < 2 or any(around_axis(r) is None for r in rings):
            return
        out, u = [], self.u
        for ring in rings:
            align = self._slack_towards_sparse(ring, arc_alignments(ring, spacing, solid, pc.line_width))
            arcs = arc_passes(ring, feature, spacing, solid, self.head, self.cfg, speed, u, align)
            if arcs:
                out += arcs
                u = arcs[-1].u
        yield out

    def _slack_towards_sparse(self, ring, aligns: tuple) -> float:
        """Of a solid ring's arc alignments (``arcs.arc_alignments``: 1 puts the width its whole
        beads leave at its inner edge, 0 at its outer), the one whose edge lies more along the
        layer's sparse infill (no gap fill there); the first where that does not decide."""
        beside = self._sparse_beside()
        if len(aligns) < 2 or beside is None:
            return aligns[0]
        r_min, r_max = around_axis(ring)
        t = np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False)
        along = [shapely.contains_xy(beside, r * np.cos(t), r * np.sin(t)).mean()
                 for r in (r_min, r_max)]
        return 1.0 if along[0] > along[1] else 0.0 if along[1] > along[0] else aligns[0]

    def _wavy(self, area, feature: Feature, speed: float, reg: LayerRegions) -> list[Pass]:
        """Honeycomb or gyroid (:mod:`.patterns`), scaled for ``pattern_head`` (the one-nozzle
        twin of a multi-nozzle head lays the same rows)."""
        pc = self.cfg.print
        fit = fit_pattern(pc.infill_pattern, self.pattern_head.offsets, pc.infill_density, pc.line_width)
        if self.head.n == 1:
            fit = fit.alone()
        return pattern_passes(area, feature, fit, self.head, pc.infill_angle, reg.layer.index,
                              reg.layer.z, pc.line_width, speed, self.u,
                              lambda ps: plan_cost(ps, self.cfg, self.u))

    def _concentric(self, area, feature: Feature, spacing: float, speed: float, idx: int) -> list[Pass]:
        """Rings of ``area`` every ``spacing`` (the first ``spacing/2`` inside), in nozzle groups."""
        head = self.head
        rings: list[list[np.ndarray]] = []
        d = spacing / 2.0
        while True:
            shrunk = area.buffer(-d, join_style="mitre", mitre_limit=3.0)
            if shrunk.is_empty:
                break
            level = []
            for poly in getattr(shrunk, "geoms", [shrunk]):
                poly = shapely.geometry.polygon.orient(poly, 1.0)
                for ring in [poly.exterior, *poly.interiors]:
                    pts = np.asarray(ring.coords)[:-1]
                    if len(pts) >= 3:
                        level.append(pts)
            rings.append(level)
            d += spacing
        out: list[Pass] = []
        g = head.n if head.is_collinear else 2
        g = min(g, head.n)
        # innermost-first would strand islands; go outside-in, grouping g consecutive levels
        level_loops = [[Loop(r, k, False, 0) for r in lv] for k, lv in enumerate(rings)]
        for k0 in range(0, len(level_loops), g):
            for ring in level_loops[k0]:
                chain = [ring.points]
                for k in range(k0 + 1, min(k0 + g, len(level_loops))):
                    cands = level_loops[k]
                    hits = [int((match_edges(chain[-1], c.points, spacing) >= 0).sum()) for c in cands]
                    if not hits or max(hits) == 0:
                        break
                    chain.append(cands.pop(int(np.argmax(hits))).points)
                if len(chain) == 1 or head.n == 1:
                    for r in chain:
                        out += single_loop_passes(rotate_to_start(r, self.cursor), 0, self.u,
                                                  head.offsets, feature, speed)
                else:
                    nozzles = list(range(len(chain))) if head.is_collinear else [0, head.n - 1]
                    chain = [rotate_to_start(chain[0], self.cursor)] + \
                            [rotate_to_start(r, chain[0][0]) for r in chain[1:]]
                    passes = self._group_passes(chain, nozzles, spacing, [feature] * len(chain),
                                                [speed] * len(chain))
                    if passes:
                        self.u = passes[-1].u
                    out += passes
                if out:
                    self.cursor = out[-1].end
            for k in range(k0 + 1, min(k0 + g, len(level_loops))):
                for ring in level_loops[k]:  # leftovers that did not pair
                    out += single_loop_passes(ring.points, 0, self.u, head.offsets, feature, speed)
        return out

    # ---------------------------------------------------------------- gaps
    def _gap_passes(self, reg: LayerRegions, idx: int) -> list[Pass]:
        """Thin walls (at the external perimeter's speed), then gap fill: nozzle 1."""
        out: list[Pass] = []
        for lines, feature, speed in ((reg.thin_walls, Feature.THIN_WALL, "external_perimeter_speed"),
                                      (reg.gap_fill, Feature.GAP_FILL, "gap_fill_speed")):
            passes = thick_line_passes(lines, feature, self.u, self.head.offsets,
                                       self._speed(speed, idx), self.cursor)
            if passes:
                self.cursor = passes[-1].end
            out += passes
        return out

    # ---------------------------------------------------------------- layer
    def plan(self, reg: LayerRegions) -> LayerPlan:
        idx = reg.layer.index
        self.u, self.cursor, self.layer = 0.0, SEAM_HINT, reg.layer
        self.sparse, self.beside = reg.sparse, None
        passes: list[Pass] = []
        for ring in reg.skirt:
            ring = rotate_to_start(np.asarray(ring, float), self.cursor)
            passes += single_loop_passes(ring, 0, self.u, self.head.offsets, Feature.SKIRT_BRIM,
                                         self._speed("skirt_speed", idx))
            if passes:
                self.cursor = passes[-1].end
        for ring in reg.brim:
            ring = rotate_to_start(np.asarray(ring, float), self.cursor)
            passes += single_loop_passes(ring, 0, self.u, self.head.offsets, Feature.SKIRT_BRIM,
                                         self._speed("skirt_speed", idx))
            self.cursor = passes[-1].end if passes else self.cursor
        pc = self.cfg.print
        strips = strip_islands(reg.layer.region, pc.line_width, pc.perimeters, reg.air) \
            if pc.strip_walls and pc.perimeters > 0 and pc.strategy == "fast" else {}
        laid = {}                        # island -> its lines, where they beat its loops
        for i, angle in sorted(strips.items()):
            lines = self._strip_lines(_island_regions(reg, i), reg.layer.region.geoms[i], angle, idx)
            if lines:
                laid[i] = lines
        passes += self._body_passes(_without_islands(reg, list(laid)), idx)
        for lines in self._strips_in_turn(list(laid.values()), bool(passes)):
            passes += lines
            self.u, self.cursor = lines[-1].u, lines[-1].end
        passes += self._air_fill_passes(reg)
        return LayerPlan(reg.layer, tuple(passes))

    def _body_passes(self, reg: LayerRegions, idx: int) -> list[Pass]:
        """Perimeters (overhang ones typed), thin walls and gap fill, infill."""
        passes = overhang_perimeters(self._loop_passes(reg.loops, idx), reg.air,
                                     self._speed("overhang_speed", idx))
        passes += self._gap_passes(reg, idx)
        return passes + self._infill_passes(reg)

    def _from_cursor(self, passes: list[Pass]) -> float:
        """Estimated seconds of ``passes`` (trapezoidal, as emitted) and of the travel to them
        from the cursor."""
        if not passes:
            return 0.0
        to = float(np.hypot(*(passes[0].origin - self.cursor))) if self.cursor is not None else 0.0
        return to / self.cfg.machine.travel_speed + passes_seconds(passes, self.layer, self.cfg)

    def _strips_in_turn(self, strips: list[list[Pass]], after: bool) -> list[list[Pass]]:
        """The strip islands' lines (each planned from the layer's start) in the order they
        are laid: nearest first from the cursor (``after`` other passes of the layer; else
        from the end of the first strip, which starts the layer) by :func:`.loops.nearest_first`,
        each reversed where its end is the nearer; kept as planned where the trapezoidal
        estimate finds that no faster (timed from the cursor, or, first, from the first strip)."""
        if len(strips) < 2:
            return strips
        rest = strips if after else strips[1:]
        ends = np.array([[run[0].origin, run[-1].end] for run in rest], float)
        order = nearest_first(ends, self.cursor if after else strips[0][-1].end)
        out = ([] if after else [strips[0]]) + [reversed_passes(rest[i]) if back else rest[i]
                                                 for i, back in order]
        timed = self._from_cursor if after else \
            (lambda ps: passes_seconds(ps, self.layer, self.cfg))
        faster = timed([p for run in out for p in run]) \
            < timed([p for run in strips for p in run]) - 1e-6
        return out if faster else strips

    def _strip_lines(self, sub: LayerRegions, island, angle: float, idx: int) -> list[Pass]:
        """A strip island (``planner.strips``) as ``Thin wall`` lines along it, as wide as they
        must be to tile it edge to edge (``strip_counts``: about the line width; laid by bands
        or pairs of nozzles; the passes laying an edge line at the external perimeter's speed;
        the fastest count), where the trapezoidal estimate of their passes saves ``STRIP_SAVING`` of the
        time of its loops, gap fill and infill (``sub``), each planned from the layer's start;
        else ``[]`` (its loops then stay with the rest of the layer's, in their order)."""
        start = (self.u, self.cursor)
        walls = self._body_passes(sub, idx)
        self.u, self.cursor = start
        lo, hi = _lateral_bounds(island, angle)
        across = hi - lo
        outer = self._speed("external_perimeter_speed", idx)
        inner = self._speed("perimeter_speed", idx)
        best, best_s = [], (1.0 - STRIP_SAVING) * self._from_cursor(walls)
        for count in strip_counts(across, self.cfg.print.line_width):
            s = across / count
            lines = _fill_area_passes(island, Feature.THIN_WALL, angle, s, True, self.head,
                                      self.cfg, idx, outer, self.u,
                                      extra=tuple(pair_geometries(self.head, s, count)))
            edge = edge_passes(lines, island, self.head.offsets, s)
            lines = [replace(p, width=s, speed=outer if e else inner) for p, e in zip(lines, edge)]
            t = self._from_cursor(lines) if lines else float("inf")
            paired, t_paired = self._strip_edges_paired(island, angle, s, count, outer, inner, idx)
            for cand, t in ((lines, t), (paired, t_paired)):
                if t < best_s:
                    best, best_s = cand, t
        return best

    def _strip_edges_paired(self, island, angle: float, s: float, count: int, outer: float,
                            inner: float, idx: int) -> list[Pass]:
        """A strip's ``count`` lines ``s`` apart with its two edge lines laid together by a pair
        of nozzles ``count - 1`` lines apart, at the external perimeter's speed, then its inner
        lines at the perimeters' (a pair laying an edge line and an inner one would run at the
        slower speed twice); with its estimated seconds from the cursor (``[]`` and infinity for
        fewer than 3 lines or a one-nozzle head)."""
        if count < 3 or self.head.n < 2:
            return [], float("inf")
        edges, middle = strip_edge_bands(island, angle, s, count)

        def lines(area, speed: float, apart: tuple[int, ...], u: float) -> list[Pass]:
            passes = _fill_area_passes(area, Feature.THIN_WALL, angle, s, True, self.head,
                                       self.cfg, idx, speed, u,
                                       extra=tuple(pair_geometries(self.head, s, count, apart)))
            return [replace(p, width=s) for p in passes]

        out = lines(edges, outer, (count - 1,), self.u)
        if not out:
            return [], float("inf")
        inside = lines(middle, inner, (1, 2), out[-1].u)
        # the middle's lines from the end the edge lines stop at, if that is faster
        timed = [(self._from_cursor(c), i, c) for i, c in enumerate((out + inside, out + reversed_passes(inside)))]
        t, _, best = min(timed)
        return best, t

    def _air_fill_passes(self, reg: LayerRegions) -> list[Pass]:
        """Bridges and supports (:func:`.bridges.air_fill_jobs`), laid as infill. The same
        area from the same platform angle is planned once (a support column's layers)."""
        out: list[Pass] = []
        idx = reg.layer.index
        for area, feature, angle, spacing, solid, speed_name in air_fill_jobs(reg, self.cfg):
            speed = self._speed(speed_name, idx)
            key = (int(feature), angle, spacing, solid, speed, self.u, shapely.to_wkb(area),
                   idx if self.cfg.print.strategy == "thesis" else 0)
            passes = self.air_cache.get(key)
            if passes is None:
                passes = _fill_area_passes(area, feature, angle, spacing, solid, self.head,
                                           self.cfg, idx, speed, self.u)
                if len(self.air_cache) > 64:
                    self.air_cache.clear()
                self.air_cache[key] = passes
            if passes:
                self.u = passes[-1].u
                self.cursor = passes[-1].end
            out += passes
            if feature is Feature.BRIDGE_INFILL:   # the strips its raster leaves, as in solid infill
                out += self._solid_gaps(area, passes, idx)
        return out

    def _solid_gaps(self, area, passes: list[Pass], idx: int, gaps: list | None = None) -> list[Pass]:
        """:meth:`_solid_gaps_after` (``gaps`` where already computed for ``passes``), the
        cursor moved to where they end."""
        gaps = self._solid_gaps_after(area, passes, idx) if gaps is None else gaps
        if gaps:
            self.cursor = gaps[-1].end
        return gaps

    def _solid_gaps_after(self, area, passes: list[Pass], idx: int) -> list[Pass]:
        """Gap fill over the strips of the solid ``area`` that ``passes`` leave uncovered, from
        where they end (the cursor where there are none); the planner's state is left as it is."""
        pc = self.cfg.print
        if not (pc.solid_gap_fill and pc.perimeters > 0):   # (without perimeters the area's
            return []                                        # edge is the part's own)
        u, at = (passes[-1].u, passes[-1].end) if passes else (self.u, self.cursor)
        return solid_gap_passes(area, passes, self.head.offsets, pc.line_width, u,
                                self._speed("gap_fill_speed", idx), at, self._sparse_beside())

    def _sparse_beside(self):
        """The layer's sparse infill area grown by a line width (None where it has none),
        once per layer: where solid infill's gap fill stops (:func:`.solidgaps.solid_gap_passes`)."""
        if self.beside is None:
            sparse = self.sparse if self.cfg.print.infill_density < 0.999 else None  # (else solid)
            self.beside = (shapely.MultiPolygon() if sparse is None or sparse.is_empty else
                           shapely.buffer(sparse, self.cfg.print.line_width, join_style="mitre"))
        return None if self.beside.is_empty else self.beside


def _island_regions(reg: LayerRegions, i: int) -> LayerRegions:
    """What ``reg`` lays on its island ``i`` alone: its loops, thin walls, gap fill and infill
    areas (no air: a strip over air is not one)."""
    island = reg.layer.region.geoms[i]

    def inside(area):
        return shapely.MultiPolygon() if area is None or area.is_empty \
            else _multi(area.intersection(island))
    return replace(reg, loops=tuple(lp for lp in reg.loops if lp.island == i),
                   solid=inside(reg.solid), top=inside(reg.top), sparse=inside(reg.sparse),
                   thin_walls=tuple(lines_within(reg.thin_walls, island)[0]),
                   gap_fill=tuple(lines_within(reg.gap_fill, island)[0]), air=None, bridges=())


def _without_islands(reg: LayerRegions, islands: list[int]) -> LayerRegions:
    """``reg`` without what it lays on its ``islands`` (indices; none: ``reg`` itself)."""
    if not islands:
        return reg
    polys = [reg.layer.region.geoms[i] for i in islands]
    thin, gaps = list(reg.thin_walls), list(reg.gap_fill)
    for island in polys:
        thin, gaps = lines_within(thin, island)[1], lines_within(gaps, island)[1]
    cut = shapely.union_all(polys)

    def outside(area):
        return area if area is None or area.is_empty else _multi(area.difference(cut))
    return replace(reg, loops=tuple(lp for lp in reg.loops if lp.island not in islands),
                   solid=outside(reg.solid), top=outside(reg.top), sparse=outside(reg.sparse),
                   thin_walls=tuple(thin), gap_fill=tuple(gaps))


def _radial_groups(area) -> list:
    """The polygons of ``area`` in groups whose radial extents about the platform axis overlap
    (each a MultiPolygon), the outermost group first."""
    polys = shapely.get_parts(area)
    polys = polys[shapely.get_type_id(polys) == 3]
    if len(polys) == 0:
        return []
    lo = shapely.distance(polys, shapely.Point(0.0, 0.0))
    hi = np.array([np.hypot(*shapely.get_coordinates(p).T).max() for p in polys])
    order = np.argsort(lo, kind="stable")
    groups, reach = [[order[0]]], hi[order[0]]
    for i in order[1:]:
        if lo[i] <= reach:
            groups[-1].append(i)
            reach = max(reach, hi[i])
        else:
            groups.append([i])
            reach = hi[i]
    return [shapely.MultiPolygon(list(polys[g])) for g in reversed(groups)]


def _multi(geom) -> shapely.MultiPolygon:
    """The polygons of ``geom`` as a MultiPolygon (lines and points left out)."""
    parts = [g for g in shapely.get_parts(geom) if g.geom_type == "Polygon" and not g.is_empty]
    return shapely.MultiPolygon(parts)


def plan_layers(regions: list[LayerRegions], cfg: Config, progress=None) -> list[LayerPlan]:
    """Plan every layer in order; ``progress`` is an optional callable run after each layer."""
    planner = LayerPlanner(cfg)
    plans = []
    for reg in regions:
        plans.append(planner.plan(reg))
        if progress is not None:
            progress()
    return plans

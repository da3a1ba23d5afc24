"""Nozzles of different sizes (thesis 5.2.5): fine nozzles lay the walls, all of them the
sparse infill, each at its own width.

With ``[head] nozzle_diameters`` of more than one size, the nozzles of the smallest diameter
are the **fine** group. Each layer's regions are made at the fine width; the fine group (a head
of its own, :mod:`.groups`) lays everything but the sparse infill (skirt, perimeters, gap fill,
solid, top and bridge infill, support); then the whole head lays the sparse infill as one mixed
band: its lines ``mean width / density`` apart (so the band's beads, each nozzle's own width,
fill the density's share of the area on average), each nozzle's E from its own width
(:func:`own_widths`; a band that only fine nozzles would lay is the fine group's plan of the
sparse area instead, at the fine spacing). With ``[print] coarse_solid_infill`` the coarse group (the other
nozzles) lays the solid infill at its own width, lines that width apart. The layer is timed against nozzle 1 laying all of it alone (the
``single`` twin) and the faster wins, as :mod:`.choose` does.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import shapely

from mnslice.config import Config, config_from_dict

from .groups import joined_layer, lift_toolpath, subset_config


def size_groups(cfg: Config) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
    """``(fine, coarse)`` 0-based nozzles, or None when every nozzle has one size."""
    d = np.asarray(cfg.head.diameters())
    if cfg.head.nozzle_diameters is None or np.allclose(d, d[0]):
        return None
    fine = np.isclose(d, d.min())
    return tuple(np.flatnonzero(fine).tolist()), tuple(np.flatnonzero(~fine).tolist())


def split_roles(reg, coarse_solid: bool = False):
    """``(fine, sparse, solid)`` regions of one layer's ``LayerRegions``: the sparse area
    alone (the mixed band's), the solid area alone when ``coarse_solid`` (the coarse group's,
    else empty) and everything else (the fine group's)."""
    empty = shapely.MultiPolygon()
    fill_only = replace(reg, loops=(), skirt=(), thin_walls=(), gap_fill=(), brim=(), air=None,
                        bridges=(), support=None, support_interface=None)
    sparse = replace(fill_only, solid=empty, top=empty)
    solid = replace(fill_only, sparse=empty) if coarse_solid else replace(fill_only, sparse=empty,
                                                                          solid=empty, top=empty)
    fine = replace(reg, sparse=empty, **({"solid": empty, "top": empty} if coarse_solid else {}))
    return fine, sparse, solid


#: the mixed band's line spacing within this share of the wanted one (20 % +- 2 points): the
#: square head's equal-spacing bands lay 8.944 / m mm, so where that is off a tiling band
BAND_SPACING_TOL = 0.1

#: the coarse group lays a layer's solid infill only where its beads lay at most this share of
#: the layer's area over the walls (the deposition check's overlap target is 3 % per layer)
COARSE_SOLID_OVERLAP = 0.025


def _has_fill(reg) -> bool:
    return not (reg.sparse.is_empty and reg.solid.is_empty)


class SizedLayers(list):
    """A part's layers as the pipeline's ``layers``; :meth:`choose_chunk` lays each layer by
    the fine and the coarse group (see the module docstring)."""

    def __init__(self, layers, cfg: Config):
        super().__init__(layers)
        self.cfg = cfg
        self.fine, self.coarse = size_groups(cfg)
        self._choosers: dict = {}

    def chooser(self, members, one_nozzle_only: bool):
        from .choose import LayerChooser

        key = (members, one_nozzle_only)
        if key not in self._choosers:
            self._choosers[key] = LayerChooser(subset_config(self.cfg, members), one_nozzle_only)
        return self._choosers[key]

    def sparse_planner(self):
        """The whole head's planner for the sparse infill, its line width the heads' mean."""
        from .plan import LayerPlanner

        if "sparse" not in self._choosers:
            data = self.cfg.model_dump()
            data["print"]["line_width"] = self.mean_width
            data["head"]["nozzle_diameters"] = None
            planner = LayerPlanner(config_from_dict(data, "mixed band"))
            planner.sparse_spacing_tol = BAND_SPACING_TOL
            self._choosers["sparse"] = planner
        return self._choosers["sparse"]

    def coarse_overlap(self, solid, reg) -> float:
        """How much of the layer's area the coarse group's solid beads (its planner's plan of
        ``solid``, flat ends) lay outside the infill areas of ``reg``, over the walls: wide
        beads meeting a curved edge at a slant (a thin ring) reach far into them."""
        from .arcs import sweep_lines
        from .model import CoupledPass, Pass
        from .solidgaps import pass_beads

        planner = self.chooser(self.coarse, False).planner
        plan = planner.plan(solid).passes
        passes = [p for p in plan if isinstance(p, Pass) and len(p.spans)]
        offsets = planner.cfg.head.offset_array()
        arcs = [shapely.linestrings(a) for p in plan if isinstance(p, CoupledPass)
                for a in sweep_lines(p, offsets)]      # arc infill's beads (planner.arcs)
        area = solid.layer.region.area
        if not (passes or arcs) or area <= 0:
            return 0.0
        w = planner.cfg.print.line_width
        lines = [shapely.linestrings(pass_beads(passes, offsets))] if passes else []
        widths = [np.concatenate([np.full(len(p.spans), p.width or w) for p in passes])] \
            if passes else []                                           # gap fill: its own
        beads = shapely.union_all(shapely.buffer(np.concatenate(lines + [np.array(arcs, object)]),
                                                 np.concatenate(widths + [np.full(len(arcs), w)]) / 2.0,
                                                 cap_style="flat", join_style="mitre"))
        fills = [reg.solid, reg.top, reg.sparse, *(area for area, _ in reg.bridges)]
        laid = shapely.union_all([g for g in fills if g is not None])
        return float(shapely.difference(beads, laid).area / area)

    @property
    def mean_width(self) -> float:
        return round(float(np.mean(self.cfg.head.bead_widths())), 4)

    def choose_chunk(self, lo: int, hi: int, chooser) -> list:
        from mnslice.slicer.regions import make_regions

        from .choose import LayerChoice, first_point
        from .emit import emit_layer

        offsets = self.cfg.head.offset_array()
        out = []
        for reg in make_regions(self, self.cfg.print, lo, hi):
            single = emit_layer(chooser.alone.plan(reg), self.cfg)
            if chooser.one_nozzle_only:
                out.append(LayerChoice(single, single, 0.0, 0.0))
                continue
            fine, sparse, solid = split_roles(reg, self.cfg.print.coarse_solid_infill)
            if _has_fill(solid) and self.coarse_overlap(solid, reg) > COARSE_SOLID_OVERLAP:
                fine, sparse, solid = split_roles(reg, False)   # the fine group's after all
            parts = [lift_toolpath(self.chooser(self.fine, False).choose(fine).toolpath, self.fine, offsets)]
            if _has_fill(solid):
                parts.append(lift_toolpath(self.chooser(self.coarse, False).choose(solid).toolpath,
                                           self.coarse, offsets))
            if _has_fill(sparse):
                planner = self.sparse_planner()
                band = emit_layer(planner.plan(sparse), planner.cfg)
                if band.deposits()[:, list(self.coarse)].any():
                    parts.append(own_widths(band, self.cfg.head.bead_widths(), self.mean_width))
                else:   # the fine nozzles alone after all: their own spacing, not the band's
                    parts.append(lift_toolpath(self.chooser(self.fine, False).choose(sparse).toolpath,
                                               self.fine, offsets))
            tp = joined_layer(parts)
            start = np.array([*first_point(single), reg.layer.z - reg.layer.height, 0.0])
            t_single, t_mixed = chooser.cycle_time(single, start), chooser.cycle_time(tp, start)
            best = single if t_single <= t_mixed else tp
            out.append(LayerChoice(best, single, min(t_single, t_mixed), t_single))
        return out


def own_widths(tp, widths, planned: float):
    """``tp`` (laid at bead width ``planned``) with each nozzle's beads at its own width
    ``widths (n,)``: E on depositing rows and the width column scaled per nozzle (primes and
    retractions as they are)."""
    w = np.asarray(widths, float)
    dep = tp.deposits()
    e = np.where(dep, tp.e * (w / planned)[None, :], tp.e)
    width = np.where(tp.width > 0, tp.width * (w / planned)[None, :], 0.0)
    return replace(tp, e=e, width=width)


def sized_layers(layers, cfg: Config):
    """``layers`` as :class:`SizedLayers` where the head's nozzles differ in size, else as
    they are."""
    return SizedLayers(layers, cfg) if size_groups(cfg) is not None and cfg.print.strategy == "fast" \
        else layers


__all__ = ["SizedLayers", "own_widths", "size_groups", "sized_layers", "split_roles"]

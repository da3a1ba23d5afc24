"""Per layer, the plan that the trapezoidal estimate says is fastest (``fast`` strategy).

Candidates for a layer: the planner's multi-nozzle plan; the layer laid by nozzle 1 alone,
exactly as the ``single`` twin lays it (the planner with a one-nozzle head of nozzle 1, same
print settings: its rows are the ``single`` program's rows with the other nozzles' E at 0);
the one-nozzle walls (skirt and perimeters) with multi-nozzle infill; and the multi-nozzle
walls with one-nozzle infill.
Each kept candidate is emitted to a toolpath and timed by the project's trapezoidal estimate of
its rows (:mod:`.rowtime`), all from the same assumed start and back to it: the head standing
at the one-nozzle plan's first point with the platform at 0, and after the layer a travel back
there, the platform turning the short way to a whole turn (what the cross-layer step makes of
the next layer's start). The smaller time wins; a tie goes to the simpler plan: nozzle 1
alone, then its walls with multi-nozzle infill, then the other mix, then the multi-nozzle plan.
The rough cost (``plan.plan_cost``) prunes inside the planner only: it is far from the real
time (a stop penalty per loop edge) and never decides here. Here the one-nozzle plan is not
even made when the multi-nozzle toolpath's concurrent deposition saves more than ``MARGIN`` of
its time (time of each row x the nozzles beyond the first laying on it: nozzle 1 alone would
lay those beads one after another). A candidate that breaks a machine limit is not kept.

The choice depends on the layer's regions alone, so a program is byte-identical for any jobs.
``thesis`` programs reproduce Mhatre 2019 and are not chosen among.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mnslice.config import Config, one_nozzle_config
from mnslice.features import Feature
from mnslice.gcode.model import Moves
from mnslice.slicer.model import LayerRegions

from .emit import emit_layer
from .layercache import LayerCache, restamped
from .limits import limit_violation
from .model import LayerPlan
from .plan import LayerPlanner
from .rowtime import joined_moves, moves_time, toolpath_moves, written_limits
from .toolpath import WORD_XY, MoveKind, Toolpath

INFILL_FEATURES = [int(f) for f in (Feature.INTERNAL_INFILL, Feature.SOLID_INFILL,
                                     Feature.TOP_SOLID_INFILL, Feature.BRIDGE_INFILL,
                                     Feature.SUPPORT_MATERIAL, Feature.SUPPORT_MATERIAL_INTERFACE)]
MARGIN = 0.15  # a multi-nozzle layer saving more than this share is not compared


@dataclass(frozen=True)
class LayerChoice:
    """A layer's chosen toolpath and its one-nozzle one (``None`` when pruned), with their
    times from the common start (``single_s`` when pruned: the multi-nozzle time plus the
    concurrent deposition it saves)."""

    toolpath: Toolpath
    single: Toolpath | None
    chosen_s: float
    single_s: float

    @property
    def is_single(self) -> bool:
        return self.toolpath is self.single


def _row_move(start: np.ndarray, end: np.ndarray, feed: float, n: int) -> Moves:
    """One travel move ``start (4,) -> end (4,)``."""
    return Moves(start=start[None], end=end[None], e=np.zeros((1, n)), feed=np.array([feed]),
                 dwell=np.zeros(1), layer=np.zeros(1, int), feature=np.full(1, -1),
                 line=np.full(1, -1), rapid=np.ones(1, bool))


def first_point(tp: Toolpath) -> np.ndarray:
    """``(2,)`` the layer's first travel target (nozzle 1, machine frame)."""
    rows = np.flatnonzero((tp.kind == MoveKind.TRAVEL) & ((tp.words & WORD_XY) != 0))
    return tp.xy[rows[0]] if len(rows) else np.zeros(2)


class LayerChooser:
    """Plans, emits and chooses one layer at a time (one per process: the planners cache)."""

    def __init__(self, cfg: Config, one_nozzle_only: bool = False):
        self.cfg = cfg
        self.planner = LayerPlanner(cfg)
        self.choosing = cfg.head.nozzles > 1 and cfg.print.strategy == "fast"
        self.one_nozzle_only = one_nozzle_only and self.choosing
        self.alone = LayerPlanner(one_nozzle_config(cfg)) if self.choosing else None
        if self.alone is not None:  # nozzle 1 alone lays the head's honeycomb / gyroid rows
            self.alone.pattern_head = self.planner.head
        self.limits = written_limits(cfg)
        self.offsets = cfg.head.offset_array()
        # (``thesis`` programs turn their infill by the layer's index itself)
        self.cache = LayerCache(cfg.print.infill_pattern) \
            if cfg.print.strategy != "thesis" else None

    def cycle_time(self, tp: Toolpath, start: np.ndarray) -> float:
        """Seconds of ``tp`` from the head standing at ``start`` (X, Y, Z, U) and back to it."""
        mv = toolpath_moves([tp], start, self.cfg.machine.travel_speed * 60.0)
        end = mv.end[-1] if len(mv) else start
        back = start.copy()
        back[2] = end[2]
        back[3] = start[3] + 360.0 * round((end[3] - start[3]) / 360.0)
        ret = _row_move(end, back, round(self.cfg.machine.travel_speed * 60.0), tp.nozzles)
        return float(moves_time(joined_moves([mv, ret]), self.limits).sum())

    def _fits(self, tp: Toolpath) -> bool:
        return limit_violation([tp], self.cfg.machine, self.offsets) is None

    def candidates(self, reg: LayerRegions, plan: LayerPlan) -> list[LayerPlan]:
        """The plans to time against the multi-nozzle ``plan``, simplest first: nozzle 1
        alone; its walls with multi-nozzle infill (planned from U = 0, where its walls leave
        the platform); the multi-nozzle walls with nozzle 1's infill."""
        alone = self.alone.plan(reg)
        k_alone, k_multi = _walls_count(alone), _walls_count(plan)
        out = [alone]
        if k_alone and k_alone < len(alone.passes):
            fill = self.planner.plan(replace(reg, loops=(), skirt=()))
            out.append(LayerPlan(reg.layer, alone.passes[:k_alone] + fill.passes))
        if k_multi and k_alone < len(alone.passes) and k_multi < len(plan.passes):
            out.append(LayerPlan(reg.layer, plan.passes[:k_multi] + alone.passes[k_alone:]))
        return out

    def choose(self, reg: LayerRegions) -> LayerChoice:
        """The layer's choice; a layer equal to one chosen before (:mod:`.layercache`) gets
        that one's, restamped with its own index and Z."""
        if self.cache is None:
            return self._choose(reg)
        key = self.cache.key(reg)
        kept = self.cache.get(key)
        if kept is not None:
            return _restamped(kept, reg.layer)
        choice = self._choose(reg)
        if key is not None:  # a copy of its own: the program's layers may be changed later
            self.cache.put(key, _restamped(choice, reg.layer))
        return choice

    def _choose(self, reg: LayerRegions) -> LayerChoice:
        if self.one_nozzle_only:
            tp = emit_layer(self.alone.plan(reg), self.cfg)
            return LayerChoice(tp, tp, 0.0, 0.0)
        plan = self.planner.plan(reg)
        tp = emit_layer(plan, self.cfg)
        if not self.choosing:
            return LayerChoice(tp, None, 0.0, 0.0)
        t_rows = moves_time(toolpath_moves([tp], np.full(4, np.nan)), self.limits)
        saved = float((t_rows * np.maximum(tp.deposits().sum(axis=1) - 1, 0)).sum())
        t_alone_est = float(t_rows.sum()) + saved
        if saved > MARGIN * float(t_rows.sum()):  # nozzle 1 alone lays those beads in turn
            return LayerChoice(tp, None, 0.0, t_alone_est)
        others = [emit_layer(p, self.cfg) for p in self.candidates(reg, plan)]
        single = others[0]
        if not self._fits(single):
            return LayerChoice(tp, None, 0.0, t_alone_est)
        start = np.array([*first_point(single), reg.layer.z - reg.layer.height, 0.0])
        kept = [c for c in others if c is single or self._fits(c)] + [tp]
        times = [self.cycle_time(c, start) for c in kept]
        best = min(range(len(kept)), key=lambda i: (times[i], i))  # a tie: the simpler plan
        return LayerChoice(kept[best], single, times[best], times[0])


def _restamped(choice: LayerChoice, layer) -> LayerChoice:
    """``choice`` (of an equal layer) as laid on ``layer`` (:func:`.layercache.restamped`)."""
    tp = restamped(choice.toolpath, layer)
    single = tp if choice.is_single else restamped(choice.single, layer)
    return LayerChoice(tp, single, choice.chosen_s, choice.single_s)


def _walls_count(plan: LayerPlan) -> int:
    """How many of the plan's passes come before its first infill pass (skirt and walls)."""
    infill = np.isin([int(p.feature) for p in plan.passes], INFILL_FEATURES)
    return int(np.argmax(infill)) if infill.any() else len(plan.passes)


__all__ = ["MARGIN", "LayerChoice", "LayerChooser"]

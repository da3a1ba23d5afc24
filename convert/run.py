"""``mnslice convert``: another slicer's one-nozzle program re-planned for the multi-nozzle head.

source (:mod:`.source`) -> per layer the recovered loops and fill areas (:mod:`.recover`) ->
the pipeline's chooser, exactly as for mnslice's own layers (``pipeline.plan_and_write`` with
:class:`RecoveredLayers`: chunks in parallel, the per-layer never-slower choice and the
whole-program guard) -> each layer's toolpath with the kept source moves (:mod:`.kept`) -> the
contract program. The part frame is the source's frame recentred on the platform axis: its
perimeters' XY bounding-box centre moves to the origin (the header's ``transform``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely

from mnslice.config import Config, config_from_dict
from mnslice.errors import GcodeError
from mnslice.features import Feature

from .kept import FIRST, with_kept
from .recover import _PERIMETERS, fill_overlap, recover_layer
from .source import SourceProgram, read_source


@dataclass
class ConvertResult:
    text: str
    layers: int
    source: SourceProgram
    cfg: Config
    transform: np.ndarray
    replanned_mm: float = 0.0
    kept_mm: float = 0.0
    warnings: list[str] = field(default_factory=list)


def _centre(src: SourceProgram) -> np.ndarray:
    """``(2,)`` XY bounding-box centre of the source's perimeters (of every move if none)."""
    sel = np.isin(src.feature, _PERIMETERS)
    if not sel.any():
        sel = np.ones(len(src.feature), bool)
    pts = np.vstack([src.a[sel], src.b[sel]])
    return 0.5 * (pts.min(axis=0) + pts.max(axis=0))


def _median_width(src: SourceProgram, features) -> float:
    sel = np.isin(src.feature, features) & np.isfinite(src.width)
    return float(np.median(src.width[sel])) if sel.any() else math.nan


def conversion_config(cfg: Config, src: SourceProgram, strategy: str | None = None) -> Config:
    """``cfg`` with the source's print settings: its perimeter line width (the contract bead of
    the same volume), layer heights and infill density; ``strategy`` when given."""
    data = cfg.model_dump()
    p = data["print"]
    w = _median_width(src, [int(Feature.PERIMETER), int(Feature.EXTERNAL_PERIMETER)])
    if math.isfinite(w):
        p["line_width"] = round(w, 4)
    heights = [h for _, _, h in src.layers if math.isfinite(h) and h > 0]
    if heights:
        p["first_layer_height"] = round(heights[0], 4)
        p["layer_height"] = round(float(np.median(heights[1:] or heights)), 4)
    density = src.setting("fill_density", math.nan)
    if math.isfinite(density) and 0.0 <= density <= 1.0:
        p["infill_density"] = density
    if strategy:
        p["strategy"] = strategy
    return config_from_dict(data, "convert")


def _external_widths(src: SourceProgram) -> tuple[float, float] | None:
    """Slic3r 1.3 (one ``perimeter`` comment for every loop): the contract widths of its
    external and other perimeters, from its header lines."""
    if src.flavor != "slic3r" or (src.feature == int(Feature.EXTERNAL_PERIMETER)).any():
        return None
    sel = src.feature == int(Feature.PERIMETER)
    if sel.sum() < 2:
        return None
    lo, hi = np.percentile(src.width[sel], [10, 90])
    return (float(lo), float(hi)) if hi - lo > 0.02 else None


class RecoveredLayers(list):
    """The source's layers as the pipeline's ``layers`` (:class:`Layer` objects: their region
    is a stand-in the size of the layer's moves, for the pipeline's chunk costs); the chunks
    are recovered and chosen by :meth:`choose_chunk` (in whichever process plans them)."""

    def __init__(self, src: SourceProgram, cfg: Config, centre: np.ndarray):
        from mnslice.slicer.model import Layer

        self.src, self.cfg, self.centre = src, cfg, centre
        self.w_ext = _external_widths(src)
        self.max_depth = max(cfg.print.perimeters, 1) + 8
        self.overlap = fill_overlap(src, cfg.print.line_width)
        counts = np.bincount(src.layer, minlength=len(src.layers))
        super().__init__(Layer(int(i), float(z), float(h),
                               shapely.multipoints(np.zeros((int(c) + 1, 2))))
                         for (i, z, h), c in zip(src.layers, counts))

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_moved"}

    def recovered(self, k: int):
        """Layer ``k`` recovered in the part frame (the source's X/Y less ``centre``)."""
        moved = self.__dict__.get("_moved")
        if moved is None:   # once per process (the chunks' workers get the source unmoved)
            src = self.src
            moved = self._moved = SourceProgram(**{**src.__dict__, "a": src.a - self.centre,
                                                   "b": src.b - self.centre})
        pc = self.cfg.print
        reach = pc.line_width / pc.infill_density if 0.0 < pc.infill_density < 0.999 else 0.0
        return recover_layer(moved, k, pc.line_width, self.max_depth, self.w_ext,
                             self.overlap, reach)

    def choose_chunk(self, lo: int, hi: int, chooser) -> list:
        """The chosen plan of each layer ``lo..hi-1`` with its kept source moves joined on."""
        from dataclasses import replace

        out = []
        for k in range(lo, hi):
            rec = self.recovered(k)
            ch = chooser.choose(rec.regions)
            kept = rec.kept
            first = kept[np.isin(self.src.feature[kept], FIRST)]
            last = kept[~np.isin(self.src.feature[kept], FIRST)]
            tp = with_kept(ch.toolpath, first, last, self.src, self.cfg, self.centre)
            single_s = ch.single_s
            if chooser.choosing and (len(first) or len(last)):
                start = np.array([0.0, 0.0, rec.regions.layer.z - rec.regions.layer.height, 0.0])
                single_s += chooser.cycle_time(tp, start) - chooser.cycle_time(ch.toolpath, start)
            out.append(replace(ch, toolpath=tp, single_s=single_s))
        return out


def convert_program(path: str | Path, cfg: Config, *, flavor: str | None = None,
                    strategy: str | None = None, jobs: int = 1) -> ConvertResult:
    """The converted program's text (and what went into it) of the one-nozzle ``path``."""
    from mnslice.gcode.writer import ProgramInfo, program_text
    from mnslice.pipeline import plan_and_write

    src = read_source(path, flavor)
    if len(src.a) == 0:
        raise GcodeError(f"{src.name}: cannot convert: it deposits nothing")
    ccfg = conversion_config(cfg, src, strategy)
    centre = _centre(src)
    layers = RecoveredLayers(src, ccfg, centre)
    body = plan_and_write(layers, ccfg, jobs)
    transform = np.array([[1.0, 0.0, 0.0, -centre[0]], [0.0, 1.0, 0.0, -centre[1]],
                          [0.0, 0.0, 1.0, 0.0]])
    info = ProgramInfo(source=Path(path).name, transform=transform,
                       extra={"converted_from": src.flavor})
    last_z = src.layers[-1][1] if src.layers else 0.0
    text = program_text(ccfg, info, body, last_z)
    return ConvertResult(text, len(src.layers), src, ccfg, transform)

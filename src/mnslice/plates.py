"""Part sets on one platform: copies at the nozzle offsets, and plates of several parts.

**Copies** (:func:`copies_program`): identical copies placed exactly where the nozzles are, the
head seen at one platform angle ``U0``. The part is sliced and planned once for nozzle 1
alone (the ``single`` twin of the configuration); that one motion, turned by ``U0`` and
shifted, is the plate's motion, and every nozzle in use gets nozzle 1's ``E`` on every row, so
the plate takes the time of one copy. The platform stays at ``U0`` (a turn would move the
copies off the nozzles). Which nozzles and which ``U0``: every subset of the nozzles and
``U0`` in whole degrees, the copies' footprints (the union of the part's layers) at least
``[print] copy_gap`` apart and on the platform; the most copies, then the widest clearance
(within :data:`CLEARANCE_STEP` of the widest), then the smallest turn.

**Plates of different parts** (:func:`plate_program`): the parts are packed on the platform
apart by the gap in a few candidate arrangements (:func:`plate_arrangements`); each is sliced
as one part (the union of the placed meshes) and planned by the normal planner (which lays its
bands across islands), and the fastest by the trapezoidal estimate of its program wins.
Parts that are the same mesh, or whose one-nozzle plans agree on most layers (the pyramids of a
3MF that differ by a label on two layers), are also tried as copy blocks (:func:`copy_blocks`)
beside the packed rest: a layer they lay alike is one motion for all, a layer where they
differ is each part's own motion by its own nozzle.

Both write contract 2's plate header: one ``; mnslice:part`` line per copy or part with the
transform that takes its mesh into the shared part frame.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import shapely

from mnslice.config import Config, config_from_dict, one_nozzle_config
from mnslice.errors import MnsliceError, PlanError
from mnslice.frames import rotate

ANGLE_STEP = 1.0        # degrees between the platform angles U0 tried for copies
CLEARANCE_STEP = 0.5    # mm: clearances this close to the widest count as equal (the smaller turn wins)
FOOTPRINT_SIMPLIFY = 0.02  # mm: the footprint's outline is simplified this much (kept outside)
MAX_SUBSET_NOZZLES = 8  # heads with more nozzles try only the first k nozzles for k copies
LAYER_MATCH_TOL = 1e-6  # mm: two one-nozzle layer plans this close are one motion
ALIKE_SHARE = 0.5      # parts whose plans agree on this share of layers print as copies (layer-wise)


class PlateError(MnsliceError):
    """Copies or parts that cannot be placed (one line: how many fit and why)."""


@dataclass(frozen=True)
class PlateSource:
    """One placed mesh of a plate: ``name`` as the header states it (no spaces: a file name,
    or ``FILE.3mf:OBJECT`` for one object of a 3MF) and the :class:`~mnslice.slicer.model.Part`
    in its own frame (lowest point on Z = 0, XY bounding box centred on the origin)."""

    name: str
    part: object


def contract_name(text: str) -> str:
    """A source name as the plate header may write it (no whitespace)."""
    return "_".join(str(text).split()) or "part"


# ----------------------------------------------------------------------------- footprints
def footprint(layers) -> shapely.Geometry:
    """The union of the layers' regions (part frame), its outline simplified outwards by at
    most :data:`FOOTPRINT_SIMPLIFY`."""
    union = shapely.union_all([la.region for la in layers if not la.region.is_empty])
    return shapely.buffer(shapely.simplify(union, FOOTPRINT_SIMPLIFY), FOOTPRINT_SIMPLIFY,
                          join_style="mitre")


def _translated(geom, t) -> shapely.Geometry:
    return shapely.transform(geom, lambda c: c + np.asarray(t, float))


def copy_margin(cfg: Config) -> float:
    """How far a copy's deposits reach beyond its footprint: its skirt (pulled in between the
    copies, :func:`copy_config`) or half a bead."""
    p = copy_config(cfg).print
    return (p.skirt_distance + p.line_width) if p.skirt_loops > 0 else p.line_width / 2.0


def copy_config(cfg: Config) -> Config:
    """The one-nozzle twin of ``cfg`` that plans one copy: print settings identical except the
    skirt, drawn at most half the gap minus a bead from the part so neighbouring copies'
    skirts stay apart."""
    one = one_nozzle_config(cfg)
    p = one.print
    skirt = min(p.skirt_distance, max(p.line_width, p.copy_gap / 2.0 - p.line_width))
    if skirt == p.skirt_distance:
        return one
    data = one.model_dump()
    data["print"]["skirt_distance"] = skirt
    return config_from_dict(data, "single")


# ----------------------------------------------------------------------------- copy layout
@dataclass(frozen=True)
class CopyLayout:
    """Copies at the nozzle offsets: ``nozzles`` the 0-based nozzles in use, ``u0`` the
    platform angle (degrees), ``shifts`` ``(k, 2)`` each copy's translation in the part frame
    (copy ``j`` under nozzle ``nozzles[j]``), ``head_shift`` ``(2,)`` the machine shift of the
    head (``P = R(u0) q + head_shift`` for nozzle 1 at ``q`` of the one-nozzle plan) and
    ``clearance`` the smallest distance between two copies' footprints (mm; inf for one)."""

    nozzles: tuple[int, ...]
    u0: float
    shifts: np.ndarray
    head_shift: np.ndarray
    clearance: float

    @property
    def count(self) -> int:
        return len(self.nozzles)


def _subsets(n: int, k: int):
    if n <= MAX_SUBSET_NOZZLES:
        return list(itertools.combinations(range(n), k))
    return [tuple(range(k))]


def _layout(offsets: np.ndarray, nozzles: tuple[int, ...], u0: float, clearance: float) -> CopyLayout:
    o = offsets[list(nozzles)]
    centre = o.mean(axis=0)
    shifts = rotate(o - centre, -u0)            # t_j = R(-U0) (o_j + b), b = -centre
    return CopyLayout(tuple(nozzles), float(u0), shifts, -centre, float(clearance))


class CopyFit:
    """Where ``k`` copies of one footprint fit on a head (:meth:`best`), and why not."""

    def __init__(self, fp, offsets: np.ndarray, gap: float, reach: float):
        self.fp = fp
        self.offsets = np.asarray(offsets, float)
        self.gap = gap
        self.reach = reach                    # the copies' hull must stay within this radius
        self.angles = np.arange(0.0, 180.0, ANGLE_STEP)  # U0 and U0 + 180 place copies alike
        self.hull = shapely.get_coordinates(shapely.convex_hull(fp))
        self._pair: dict[tuple[int, int], np.ndarray] = {}

    def pair_distance(self, a: int, b: int) -> np.ndarray:
        """``(angles,)`` distance between the footprints under nozzles ``a`` and ``b``."""
        if (a, b) not in self._pair:
            d = self.offsets[b] - self.offsets[a]
            moved = [_translated(self.fp, t) for t in rotate(np.tile(d, (len(self.angles), 1)),
                                                              -self.angles)]
            self._pair[(a, b)] = shapely.distance(self.fp, np.array(moved, dtype=object))
        return self._pair[(a, b)]

    def _radius(self, nozzles: tuple[int, ...]) -> np.ndarray:
        """``(angles,)`` the copies' largest distance from the platform axis."""
        o = self.offsets[list(nozzles)]
        o = o - o.mean(axis=0)
        out = np.zeros(len(self.angles))
        for oj in o:
            t = rotate(np.tile(oj, (len(self.angles), 1)), -self.angles)   # (angles, 2)
            r = np.hypot(self.hull[None, :, 0] + t[:, None, 0], self.hull[None, :, 1] + t[:, None, 1])
            out = np.maximum(out, r.max(axis=1))
        return out

    def candidates(self, k: int):
        """``(clearance (angles,), on_platform (angles,), nozzles)`` of every subset of ``k``."""
        for sub in _subsets(len(self.offsets), k):
            if k == 1:
                clear = np.full(len(self.angles), math.inf)
            else:
                clear = np.min([self.pair_distance(a, b) for a, b in itertools.combinations(sub, 2)],
                               axis=0)
            yield clear, self._radius(sub) <= self.reach, sub

    def best(self, k: int) -> CopyLayout | None:
        """The layout of ``k`` copies, or None when they do not fit."""
        found = None
        turn = np.minimum(self.angles, 180.0 - self.angles)
        for clear, on, sub in self.candidates(k):
            ok = on & (clear >= self.gap)
            if not ok.any():
                continue
            top = float(np.max(np.where(ok, np.minimum(clear, 1e6), -np.inf)))
            near = np.flatnonzero(ok & (np.minimum(clear, 1e6) >= top - CLEARANCE_STEP))
            i = min(near, key=lambda j: (turn[j], j))
            if found is None or top > found[0] + CLEARANCE_STEP or \
                    (top >= found[0] - CLEARANCE_STEP and turn[i] < found[1]):
                found = (top, turn[i], _layout(self.offsets, sub, self.angles[i], clear[i]))
        return None if found is None else found[2]

    def most(self) -> CopyLayout | None:
        """The layout of as many copies as fit (None when not even one fits the platform)."""
        for k in range(len(self.offsets), 0, -1):
            lay = self.best(k)
            if lay is not None:
                return lay
        return None

    def why_not(self, k: int) -> str:
        """Why ``k`` copies do not fit (the closest they come)."""
        best_clear, best_on = -math.inf, False
        for clear, on, _ in self.candidates(k):
            best_clear = max(best_clear, float(np.max(np.where(on, clear, -math.inf))))
            best_on = best_on or bool(on.any())
        x0, y0, x1, y1 = self.fp.bounds
        size = f"the footprint is {x1 - x0:.1f} x {y1 - y0:.1f} mm"
        if not best_on:
            return f"{size} and {k} copies at the nozzle offsets leave the platform"
        return (f"{size}, {k} copies at the nozzle offsets come at best {max(best_clear, 0.0):.1f} mm "
                f"apart and [print] copy_gap is {self.gap:g} mm")


def copy_fit(layers, cfg: Config) -> CopyFit:
    return CopyFit(footprint(layers), cfg.head.offset_array(), cfg.print.copy_gap,
                   cfg.machine.platform_radius - copy_margin(cfg))


def choose_copy_layout(fit: CopyFit, count: int | None, name: str) -> CopyLayout:
    """``count`` copies (None: as many as print at once), or a one-line :class:`PlateError`."""
    n = len(fit.offsets)
    if count is not None and count < 1:
        raise PlateError(f"--copies: {count} is not a number of copies (1 or more, or auto)")
    if count is not None and count > n:
        most = fit.most()
        raise PlateError(f"{name}: {count} copies do not print at once: the head has {n} nozzle"
                         f"{'s' if n > 1 else ''} and {most.count if most else 0} copies fit")
    lay = fit.most() if count is None else fit.best(count)
    if lay is None:
        most = fit.most() if count is not None else None
        k = count if count is not None else 1
        raise PlateError(f"{name}: {k} copies do not fit: at most {most.count if most else 0} "
                         f"fit, since {fit.why_not(k)}")
    return lay


# ----------------------------------------------------------------------------- copy toolpaths
def copy_toolpath(tp, layout: CopyLayout, n: int):
    """A one-nozzle layer's :class:`~mnslice.planner.toolpath.Toolpath` laid by every nozzle of
    ``layout`` at once on a head of ``n``: the motion turned by ``u0`` and shifted, nozzle 1's
    ``E`` for each nozzle in use (an E-only row's F is the sum of the drives: times the count)."""
    from mnslice.planner.toolpath import MoveKind

    u = tp.u[~np.isnan(tp.u)]
    if len(u) and np.any(np.abs(np.mod(u + 180.0, 360.0) - 180.0) > 1e-9):
        raise MnsliceError("internal error: a one-nozzle plan turns the platform")  # pragma: no cover
    cols = list(layout.nozzles)
    m = len(tp)
    e = np.zeros((m, n))
    e[:, cols] = tp.e[:, :1]
    width = np.zeros((m, n))
    width[:, cols] = tp.width[:, :1]
    feature = np.repeat(tp.feature[:, :1], n, axis=1)
    e_only = np.isin(tp.kind, (MoveKind.RETRACT, MoveKind.PRIME))
    return replace(tp, xy=rotate(tp.xy, layout.u0) + layout.head_shift, u=tp.u + layout.u0,
                   e=e, width=width, feature=feature,
                   feed=np.where(e_only, tp.feed * len(cols), tp.feed))


def shifted_transform(transform: np.ndarray, shift) -> np.ndarray:
    """``(3, 4)`` ``transform`` followed by the XY translation ``shift``."""
    tf = np.array(transform, float).reshape(3, 4)
    tf[:2, 3] += np.asarray(shift, float)
    return tf


def one_nozzle_toolpaths(layers, one: Config) -> list:
    """The one-nozzle plan of every layer (``one`` a one-nozzle configuration)."""
    from mnslice.planner.choose import LayerChooser
    from mnslice.slicer.regions import make_regions

    chooser = LayerChooser(one)
    return [chooser.choose(reg).toolpath for reg in make_regions(layers, one.print)]


@dataclass
class PlateResult:
    """A plate's program text and what it holds: ``parts`` ``(name, (3, 4) transform)`` per
    copy or part, ``layers``, ``warnings`` and ``report`` (one line for the user)."""

    text: str
    parts: tuple
    layers: int
    warnings: list
    report: str
    layout: object = None


def copies_program(source: PlateSource, cfg: Config, count: int | None,
                   extra: dict | None = None) -> PlateResult:
    """The program of ``count`` copies of ``source`` (None: as many as print at once)."""
    from mnslice.gcode.writer import ProgramInfo
    from mnslice.pipeline import write_toolpaths
    from mnslice.slicer.layers import slice_part

    one = copy_config(cfg)
    layers = slice_part(source.part, one.print)
    layout = choose_copy_layout(copy_fit(layers, cfg), count, source.name)
    n = cfg.head.nozzles
    toolpaths = [copy_toolpath(tp, layout, n) for tp in one_nozzle_toolpaths(layers, one)]
    parts = tuple((source.name, shifted_transform(source.part.transform, s)) for s in layout.shifts)
    info = ProgramInfo(source=source.name, transform=source.part.transform,
                       extra={**(extra or {}), "copies": str(layout.count),
                              "copy_nozzles": " ".join(str(k + 1) for k in layout.nozzles),
                              "copy_u": f"{layout.u0:g}"},
                       parts=parts)
    text = write_toolpaths(toolpaths, cfg, info)
    report = (f"copies: {layout.count} of {source.name} on nozzles "
              f"{' '.join(str(k + 1) for k in layout.nozzles)} at U {layout.u0:g} deg, "
              f"{'-' if math.isinf(layout.clearance) else f'{layout.clearance:.1f} mm'} apart")
    return PlateResult(text, parts, len(layers), list(source.part.warnings), report, layout)


# ----------------------------------------------------------------------------- sources
def _is_multi_object_3mf(path: Path) -> bool:
    return path.suffix.lower() == ".3mf"


def load_sources(path: str | Path, *, units: str = "mm", scale: float = 1.0,
                 rotate_deg: float = 0.0, machine=None, keep_placement: bool = False) -> list[PlateSource]:
    """The parts of one mesh file: the file itself, or a 3MF's placed objects (one part per
    object placement, named ``FILE.3mf:OBJECT``). Each part in its own frame, or with
    ``keep_placement`` where the file puts it (the whole set centred on the platform)."""
    from mnslice.slicer.mesh import load_part

    p = Path(path)
    nodes = threemf_nodes(p) if _is_multi_object_3mf(p) else []
    if len(nodes) <= 1:
        part = load_part(p, units=units, scale=scale, rotate_deg=rotate_deg, machine=machine)
        return [PlateSource(contract_name(p.name), part)]
    return _node_sources(p, nodes, scale, rotate_deg, keep_placement)


def distinct_objects(sources: list[PlateSource], prefix: str = "") -> list[PlateSource]:
    """The first part of each distinct object of a 3MF's ``sources`` (``FILE.3mf:OBJECT``: an
    object placed several times once), of the objects whose name starts with ``prefix``."""
    seen, out = set(), []
    for s in sources:
        obj = s.name.split(":", 1)[1]
        if obj.startswith(prefix) and obj not in seen:
            seen.add(obj)
            out.append(s)
    return out


def threemf_nodes(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """``(object name, (4, 4) placement, vertices, faces)`` of each placed object of a 3MF, in
    the file's node order."""
    import trimesh

    from mnslice.slicer.mesh import check_mesh_file, quiet_loading

    check_mesh_file(path, path.name)
    with quiet_loading():
        try:
            scene = trimesh.load(str(path), force="scene", process=True)
        except Exception:  # noqa: BLE001 - the single-part loader says what is wrong
            return []
    out = []
    for node in scene.graph.nodes_geometry:
        T, g = scene.graph[node]
        mesh = scene.geometry[g]
        out.append((contract_name(g), np.asarray(T, float), np.asarray(mesh.vertices, float),
                    np.asarray(mesh.faces, np.int64)))
    return out


def _node_sources(path: Path, nodes, scale: float, rotate_deg: float, keep: bool) -> list[PlateSource]:
    from mnslice.errors import MeshError
    from mnslice.slicer.mesh import closed_manifold, placement_transform
    from mnslice.slicer.model import Part

    placed = [(name, v @ T[:3, :3].T + T[:3, 3], f, T) for name, T, v, f in nodes]
    whole = placement_transform(np.vstack([v for _, v, _, _ in placed]), scale, rotate_deg)
    out = []
    for name, v, f, T in placed:
        tf = whole if keep else placement_transform(v, scale, rotate_deg)
        verts = v @ tf[:, :3].T + tf[:, 3]
        solid = closed_manifold(verts, f)
        if solid is None:
            raise MeshError(f"{path.name}: object {name} is not a closed volume")
        mesh_tf = np.hstack([tf[:, :3] @ T[:3, :3], (tf[:, :3] @ T[:3, 3] + tf[:, 3])[:, None]])
        out.append(PlateSource(f"{contract_name(path.name)}:{name}",
                               Part(verts, f, mesh_tf, str(path), (), solid)))
    return out


def combined_part(sources: list[PlateSource], shifts: np.ndarray):
    """One :class:`~mnslice.slicer.model.Part` of every source moved by its ``(2,)`` shift."""
    from mnslice.slicer.model import Part

    verts, faces, base = [], [], 0
    for s, t in zip(sources, shifts):
        verts.append(s.part.vertices + np.array([t[0], t[1], 0.0]))
        faces.append(s.part.faces + base)
        base += len(s.part.vertices)
    return Part(np.vstack(verts), np.vstack(faces), np.hstack([np.eye(3), np.zeros((3, 1))]),
                "plate")


# ----------------------------------------------------------------------------- packing
def _bboxes(fps) -> np.ndarray:
    return np.array([fp.bounds for fp in fps], float)   # (k, 4) x0 y0 x1 y1


def shelf_shifts(fps, gap: float, width: float) -> np.ndarray:
    """``(k, 2)`` shifts that lay the footprints in rows (largest first) no wider than
    ``width``, ``gap`` apart, the whole set centred on the axis."""
    b = _bboxes(fps)
    size = b[:, 2:] - b[:, :2]
    order = sorted(range(len(fps)), key=lambda i: (-size[i, 1], -size[i, 0], i))
    shifts = np.zeros((len(fps), 2))
    x = y = row_h = 0.0
    for i in order:
        if x > 0 and x + size[i, 0] > width:
            x, y, row_h = 0.0, y + row_h + gap, 0.0
        shifts[i] = (x - b[i, 0], y - b[i, 1])
        x += size[i, 0] + gap
        row_h = max(row_h, size[i, 1])
    return _centred(fps, shifts)


def _centred(fps, shifts: np.ndarray) -> np.ndarray:
    b = _bboxes(fps)
    lo = (b[:, :2] + shifts).min(axis=0)
    hi = (b[:, 2:] + shifts).max(axis=0)
    return shifts - (lo + hi) / 2.0


def plate_arrangements(fps, cfg: Config) -> list[tuple[str, np.ndarray]]:
    """Candidate ``(name, (k, 2) shifts)``: rows of about the set's square width, one row along
    X, one column along Y (each kept only when it stays on the platform)."""
    gap = cfg.print.copy_gap
    b = _bboxes(fps)
    size = b[:, 2:] - b[:, :2]
    area = float(((size[:, 0] + gap) * (size[:, 1] + gap)).sum())
    cands = [("rows", shelf_shifts(fps, gap, math.sqrt(area))),
             ("row", shelf_shifts(fps, gap, math.inf))]
    swapped = [shapely.transform(fp, lambda c: c[:, ::-1]) for fp in fps]
    cands.append(("column", shelf_shifts(swapped, gap, math.inf)[:, ::-1]))
    reach = cfg.machine.platform_radius - copy_margin_plate(cfg)
    out, seen = [], []
    for name, sh in cands:
        r = max(float(np.hypot(*(shapely.get_coordinates(fp) + t).T).max()) for fp, t in zip(fps, sh))
        key = np.round(sh, 6).tobytes()
        if r <= reach and key not in seen:
            out.append((name, sh))
            seen.append(key)
    return out


def copy_margin_plate(cfg: Config) -> float:
    """How far a plate's deposits reach beyond its parts: the skirt around the whole set."""
    p = cfg.print
    return (p.skirt_distance + p.line_width) if p.skirt_loops > 0 else p.line_width / 2.0


def program_seconds(text: str, cfg: Config) -> float:
    from mnslice.analysis.timing import estimate
    from mnslice.gcode.reader import read_program

    program = read_program("plate.gcode", text=text)
    return float(estimate(program, cfg.machine).time.sum())


def _same_mesh(a, b, tol: float = 1e-5) -> bool:
    """Parts in their own frames with the same vertices (within ``tol`` mm, in any order) and
    the same face count are one geometry."""
    va, vb = np.asarray(a.vertices, float), np.asarray(b.vertices, float)
    if va.shape != vb.shape or len(a.faces) != len(b.faces):
        return False
    return bool(np.allclose(va[np.lexsort(np.round(va, 3).T[::-1])],
                            vb[np.lexsort(np.round(vb, 3).T[::-1])], atol=tol))


def _same_layer(a, b) -> bool:
    """Two one-nozzle layer toolpaths (each in its part's own frame) that are one motion."""
    if len(a) != len(b) or not math.isclose(a.print_z, b.print_z, abs_tol=1e-9):
        return False
    return (np.array_equal(a.kind, b.kind) and np.array_equal(a.words, b.words)
            and np.allclose(a.xy, b.xy, atol=LAYER_MATCH_TOL, equal_nan=True)
            and np.allclose(a.u, b.u, atol=LAYER_MATCH_TOL, equal_nan=True)
            and np.allclose(a.e, b.e, atol=LAYER_MATCH_TOL) and np.allclose(a.feed, b.feed)
            and np.array_equal(a.feature, b.feature) and np.allclose(a.width, b.width))


def layers_alike(a: list, b: list) -> np.ndarray:
    """``(layers,)`` bool: layer ``i`` of the one-nozzle plans ``a`` and ``b`` is one motion
    (all False when the plans have different layers)."""
    if len(a) != len(b) or any(not math.isclose(x.print_z, y.print_z, abs_tol=1e-9)
                               for x, y in zip(a, b)):
        return np.zeros(max(len(a), len(b)), bool)
    return np.array([_same_layer(x, y) for x, y in zip(a, b)], bool)


@dataclass(frozen=True)
class CopyBlock:
    """Parts laid as copies at the nozzle offsets layer by layer: ``members`` source indices
    (member ``j`` under ``layout.nozzles[j]``), ``layout`` their :class:`CopyLayout`, ``fp``
    the footprint every member fits in (own frame). A layer the members' one-nozzle plans lay
    alike is one motion for all of them; a layer where they differ (a label, a different
    top) is each member's own motion by its own nozzle, one after the other."""

    members: tuple[int, ...]
    layout: CopyLayout
    fp: object

    def footprint(self) -> shapely.Geometry:
        """The block's footprint: the members' footprints at their shifts (part frame)."""
        return shapely.union_all([_translated(self.fp, t) for t in self.layout.shifts])


def _alike_clusters(plans: list, tps: dict) -> list[list[int]]:
    """Indices of parts whose one-nozzle plans agree on at least :data:`ALIKE_SHARE` of their
    layers (with the cluster's first part), in order."""
    clusters: list[list[int]] = []
    for i in plans:
        for c in clusters:
            same = layers_alike(tps[c[0]], tps[i])
            if len(same) and same.mean() >= ALIKE_SHARE:
                c.append(i)
                break
        else:
            clusters.append([i])
    return clusters


def copy_blocks(sources: list[PlateSource], cfg: Config) -> tuple[list[CopyBlock], dict]:
    """The parts of a set that print as copies at the nozzle offsets: identical parts, and
    parts whose layers mostly agree (:func:`layers_alike`), in blocks of as many as fit at
    once. Returns the blocks and each blocked part's one-nozzle plan (by source index)."""
    from mnslice.slicer.layers import slice_part

    if cfg.head.nozzles < 2 or len(sources) < 2:
        return [], {}
    one = copy_config(cfg)
    sliced, tps, fps = {}, {}, {}
    for i, s in enumerate(sources):
        twin = next((j for j in tps if _same_mesh(sources[j].part, s.part)), None)
        if twin is not None:
            sliced[i], tps[i], fps[i] = sliced[twin], tps[twin], fps[twin]
            continue
        sliced[i] = slice_part(s.part, one.print)
        fps[i] = footprint(sliced[i])
        tps[i] = one_nozzle_toolpaths(sliced[i], one)
    blocks = []
    for cluster in _alike_clusters(list(range(len(sources))), tps):
        if len(cluster) < 2:
            continue
        fp = shapely.union_all([fps[i] for i in cluster])
        fit = CopyFit(fp, cfg.head.offset_array(), cfg.print.copy_gap,
                      cfg.machine.platform_radius - copy_margin(cfg))
        most = fit.most()
        k = min(len(cluster), most.count if most else 1)
        if k < 2:
            continue
        for lo in range(0, len(cluster), k):
            chunk = cluster[lo:lo + k]
            lay = fit.best(len(chunk)) if len(chunk) >= 2 else None
            if lay is not None:
                blocks.append(CopyBlock(tuple(chunk), lay, fp))
    used = {i for b in blocks for i in b.members}
    return blocks, {i: tps[i] for i in used}


def block_toolpaths(block: CopyBlock, tps: dict, shift, n: int) -> list:
    """Every layer of ``block`` shifted by ``shift`` (part frame) on a head of ``n`` nozzles:
    the members that lay a layer alike share one motion (their nozzles together), the others
    follow, each by its own nozzle."""
    lay = replace(block.layout, shifts=block.layout.shifts + shift,
                  head_shift=block.layout.head_shift + rotate(np.asarray(shift, float), block.layout.u0))
    plans = [tps[i] for i in block.members]
    out = []
    for li in range(len(plans[0])):
        classes: list[list[int]] = []
        for j, plan in enumerate(plans):
            c = next((c for c in classes if _same_layer(plans[c[0]][li], plan[li])), None)
            (classes.append([j]) if c is None else c.append(j))
        parts = [copy_toolpath(plans[c[0]][li], replace(lay, nozzles=tuple(lay.nozzles[j] for j in c)), n)
                 for c in classes]
        layer = parts[0]
        for more in parts[1:]:
            layer = _joined(layer, more)
        out.append(layer)
    return out


def _joined(a, b):
    """One layer's toolpath ``a`` followed by ``b`` (same layer; ``b``'s Z row dropped: every
    layer starts and ends retracted, and ``b``'s first travel is written in full)."""
    from mnslice.planner.toolpath import MoveKind

    keep = b.kind != MoveKind.LAYER
    return replace(a, **{f: np.concatenate([getattr(a, f), getattr(b, f)[keep]])
                         for f in ("kind", "words", "xy", "u", "z", "feed", "e", "feature", "width")})


def _merged_layers(first: list, second: list) -> list:
    out = []
    for i in range(max(len(first), len(second))):
        a = first[i] if i < len(first) else None
        b = second[i] if i < len(second) else None
        if a is not None and b is not None and not math.isclose(a.print_z, b.print_z, abs_tol=1e-9):
            raise MnsliceError("internal error: a plate's layers do not line up")  # pragma: no cover
        out.append(_joined(a, b) if a is not None and b is not None else (a or b))
    return out


def _blocks_candidates(blocks: list[CopyBlock], cfg: Config, rest_fps) -> list[tuple[str, list, np.ndarray]]:
    """``(name, [block shift], rest shifts)``: the blocks packed (rows, one row) and the rest
    packed (:func:`plate_arrangements`) left of them, apart by the gap and both skirts (the
    rest's skirt runs around the rest's hull)."""
    gap = cfg.print.copy_gap
    bfps = [b.footprint() for b in blocks]
    b = _bboxes(bfps)
    area = float(((b[:, 2] - b[:, 0] + gap) * (b[:, 3] - b[:, 1] + gap)).sum())
    packs = [("rows", shelf_shifts(bfps, gap, math.sqrt(area))), ("row", shelf_shifts(bfps, gap, math.inf))]
    rests = plate_arrangements(rest_fps, cfg) if rest_fps else [("", np.zeros((0, 2)))]
    reach = cfg.machine.platform_radius - max(copy_margin(cfg), copy_margin_plate(cfg))
    out, seen = [], set()
    for bn, bsh in packs:
        key = np.round(bsh, 6).tobytes()
        if key in seen:
            continue
        seen.add(key)
        block = shapely.union_all([_translated(f, t) for f, t in zip(bfps, bsh)])
        for rn, rsh in rests:
            s_b, s_r = _beside(block, rsh, rest_fps, cfg)
            placed = [_translated(block, s_b)] + [_translated(f, t) for f, t in zip(rest_fps, s_r)]
            if _reach(placed) > reach:
                continue
            name = "copies+" + (rn or "none") + ("" if len(blocks) == 1 else f" (blocks in {bn})")
            out.append((name, [t + s_b for t in bsh], s_r))
    return out


def _reach(fps) -> float:
    """The largest distance of these footprints (part frame) from the platform axis."""
    xy = np.vstack([shapely.get_coordinates(f) for f in fps])
    return float(np.hypot(xy[:, 0], xy[:, 1]).max())


def _beside(block, rest_shifts: np.ndarray, rest_fps, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """Shifts of the copy blocks and of the packed rest when the blocks sit left of the rest,
    the whole set centred on the axis."""
    bx0, by0, bx1, by1 = block.bounds
    if not rest_fps:
        return -np.array([(bx0 + bx1) / 2.0, (by0 + by1) / 2.0]), rest_shifts
    rest = shapely.union_all([_translated(f, t) for f, t in zip(rest_fps, rest_shifts)])
    rx0, ry0, rx1, ry1 = rest.bounds
    sep = cfg.print.copy_gap + copy_margin(cfg) + copy_margin_plate(cfg)
    s_g = np.array([rx0 - sep - bx1, (ry0 + ry1 - by0 - by1) / 2.0])
    centre = np.array([(bx0 + s_g[0] + rx1) / 2.0, (min(by0 + s_g[1], ry0) + max(by1 + s_g[1], ry1)) / 2.0])
    return s_g - centre, rest_shifts - centre


def plate_program(sources: list[PlateSource], cfg: Config, *, keep_placement: bool = False,
                  jobs: int = 1, extra: dict | None = None) -> PlateResult:
    """The program of a plate of different parts (each once): the fastest candidate
    arrangement (:func:`plate_arrangements`; with ``keep_placement`` the parts as given).
    Where several parts are the same mesh or lay most layers alike, the candidates also hold
    them as copies at the nozzle offsets (:func:`copy_blocks`, one motion where their layers
    agree) beside the others packed and planned normally, each layer the copies' moves then
    the others'."""
    from mnslice.slicer.layers import slice_part

    names = [s.name for s in sources]
    cands: list[tuple[str, object, object]] = []
    if keep_placement:
        cands = [("as placed", np.zeros((len(sources), 2)), None)]
    else:
        fps = [footprint(slice_part(s.part, cfg.print)) for s in sources]
        cands = [(n, sh, None) for n, sh in plate_arrangements(fps, cfg)]
        blocks, tps = copy_blocks(sources, cfg)
        if blocks:
            used = {i for b in blocks for i in b.members}
            rest = [i for i in range(len(sources)) if i not in used]
            for n, b_sh, r_sh in _blocks_candidates(blocks, cfg, [fps[i] for i in rest]):
                cands.append((n, (b_sh, r_sh), (blocks, tps, rest)))
        if not cands:
            raise PlateError(f"the {len(sources)} parts ({', '.join(names)}) do not fit the "
                             f"platform {cfg.machine.platform_radius:g} mm with [print] copy_gap "
                             f"{cfg.print.copy_gap:g} mm")
    best, refused = None, None
    for name, shifts, group in cands:
        try:
            text, parts, n_layers = (_plain_plate(sources, shifts, cfg, jobs, name, extra) if group is None
                                     else _blocked_plate(sources, shifts, group, cfg, name, extra))
        except PlanError as err:  # this arrangement breaks a machine limit (a nozzle off the platform)
            refused = refused or err
            continue
        if not _on_platform(parts, sources, cfg):
            continue
        secs = program_seconds(text, cfg) if len(cands) > 1 else 0.0
        if best is None or secs < best[0]:
            best = (secs, name, text, parts, n_layers)
    if best is None and refused is not None:
        raise refused
    if best is None:
        raise PlateError(f"the {len(sources)} parts ({', '.join(names)}) do not fit the platform")
    secs, name, text, parts, n_layers = best
    warnings = [w for s in sources for w in s.part.warnings]
    report = f"plate: {len(sources)} parts, arrangement {name} (of {len(cands)} tried)"
    return PlateResult(text, parts, n_layers, warnings, report, name)


def _on_platform(parts, sources, cfg: Config) -> bool:
    by_name = {}
    for s in sources:
        by_name.setdefault(s.name, s.part)
    reach = cfg.machine.platform_radius - max(copy_margin(cfg), copy_margin_plate(cfg))
    for (name, tf), s in zip(parts, sources):
        v = s.part.vertices[:, :2] - s.part.transform[:2, 3] + tf[:2, 3]
        if float(np.hypot(v[:, 0], v[:, 1]).max()) > reach:
            return False
    return True


def _info(sources, parts, name: str, extra: dict | None):
    from mnslice.gcode.writer import ProgramInfo

    return ProgramInfo(source=sources[0].name, transform=sources[0].part.transform,
                       extra={**(extra or {}), "arrangement": name.replace(" ", "_")}, parts=parts)


def _plain_plate(sources, shifts, cfg: Config, jobs: int, name: str, extra) -> tuple:
    from mnslice.gcode.writer import program_text
    from mnslice.pipeline import plan_and_write
    from mnslice.slicer.layers import slice_part

    layers = slice_part(combined_part(sources, shifts), cfg.print)
    body = plan_and_write(layers, cfg, jobs)
    parts = tuple((s.name, shifted_transform(s.part.transform, t)) for s, t in zip(sources, shifts))
    text = program_text(cfg, _info(sources, parts, name, extra), body, layers[-1].z if layers else 0.0)
    return text, parts, len(layers)


def _blocked_plate(sources, shifts, group, cfg: Config, name: str, extra) -> tuple:
    from mnslice.planner.choose import LayerChooser
    from mnslice.pipeline import write_toolpaths
    from mnslice.slicer.layers import slice_part
    from mnslice.slicer.regions import make_regions

    blocks, tps, rest_idx = group
    block_shifts, rest_shifts = shifts
    n = cfg.head.nozzles
    merged: list = []
    at = {}
    for block, shift in zip(blocks, block_shifts):
        merged = _merged_layers(merged, block_toolpaths(block, tps, shift, n))
        at.update({i: t + shift for i, t in zip(block.members, block.layout.shifts)})
    if rest_idx:
        rest = [sources[i] for i in rest_idx]
        layers = slice_part(combined_part(rest, rest_shifts), cfg.print)
        chooser = LayerChooser(cfg)
        merged = _merged_layers(merged, [chooser.choose(reg).toolpath
                                         for reg in make_regions(layers, cfg.print)])
        at.update(dict(zip(rest_idx, rest_shifts)))
    parts = tuple((s.name, shifted_transform(s.part.transform, at[i])) for i, s in enumerate(sources))
    text = write_toolpaths(merged, cfg, _info(sources, parts, name, extra))
    return text, parts, len(merged)


def write_plate(result: PlateResult, out: str | Path, cfg: Config) -> dict:
    """Write the plate's program (atomically) and return its read-back summary."""
    from mnslice.analysis.stats import summarize
    from mnslice.files import all_or_nothing
    from mnslice.gcode.reader import read_program
    from mnslice.gcode.writer import write_atomically

    with all_or_nothing():
        path = write_atomically(out, result.text)
        program = read_program(path, text=result.text)
        return summarize(path, machine=cfg.machine, program=program)


# ----------------------------------------------------------------------------- batches
def parse_counted(spec: str) -> tuple[Path, int]:
    """``bolt.stl:8`` -> (bolt.stl, 8); ``bolt.stl`` -> (bolt.stl, 1)."""
    head, sep, tail = spec.rpartition(":")
    path, count = (Path(head), int(tail)) if sep and tail.isdigit() and head else (Path(spec), 1)
    if sep and tail.isdigit() and head and count < 1:
        raise PlateError(f"{spec}: a count must be 1 or more")
    if "@" in path.name and not path.is_file():
        raise PlateError(f"{spec}: parts that name their nozzle (PART@N) are one plate of several "
                         "materials: mnslice plate PART@N ... --copies K")
    return path, count


def batch_plates(sources: list[tuple[PlateSource, int]], cfg: Config) -> list[tuple[PlateSource, int]]:
    """The plates of a counted set: per part, as many copies per plate as print at once
    (:class:`CopyFit`), the last plate the remainder. ``[(source, copies), ...]`` in order."""
    from mnslice.slicer.layers import slice_part

    one = copy_config(cfg)
    out = []
    for src, count in sources:
        most = copy_fit(slice_part(src.part, one.print), cfg).most()
        if most is None:
            raise PlateError(f"{src.name}: does not fit the platform")
        full, rest = divmod(count, most.count)
        out += [(src, most.count)] * full + ([(src, rest)] if rest else [])
    return out


PLATE_COLUMNS = ("plate", "part", "copies", "time_s", "time_per_part_s", "concurrency", "output")


def run_plate_batch(specs: list[str], cfg: Config, out_dir: str | Path, *, units: str = "mm",
                    scale: float = 1.0) -> list[dict]:
    """``mnslice batch --plates``: every counted part (``bolt.stl:8``) on as few plates as
    print at once, one program per plate (``plate_01.gcode`` ...) and ``summary.csv``
    (:data:`PLATE_COLUMNS`). Nothing is written unless every plate is planned."""
    from mnslice.files import all_or_nothing
    from mnslice.studyio import csv_text
    from mnslice.files import write_text_atomically

    counted = [parse_counted(s) for s in specs]
    for p, _ in counted:
        if not p.is_file():
            raise PlateError(f"part not found: {p}")
    sources = [(load_sources(p, units=units, scale=scale, machine=cfg.machine)[0], c)
               for p, c in counted]
    plan = batch_plates(sources, cfg)
    results = [copies_program(src, cfg, k) for src, k in plan]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    with all_or_nothing():
        for i, ((src, k), res) in enumerate(zip(plan, results), start=1):
            path = out_dir / f"plate_{i:02d}.gcode"
            stats = write_plate(res, path, cfg)
            rows.append({"plate": i, "part": src.name, "copies": k, "time_s": stats["time_s"],
                         "time_per_part_s": stats["time_s"] / k,
                         "concurrency": stats["concurrency"], "output": path.name})
        write_text_atomically(out_dir / "summary.csv", csv_text(rows, PLATE_COLUMNS, _csv_cell))
    return rows


def _csv_cell(v) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)

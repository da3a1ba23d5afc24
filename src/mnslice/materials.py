"""Several materials (thesis 5.2.6): a part set whose parts each name the nozzle that lays them.

``mnslice plate A.stl@1 B.stl@3`` (or a 3MF whose objects / volumes carry PrusaSlicer's or
Orca's ``extruder``): each part is laid by its nozzle's **group**, the nozzles of the same
``[head] materials`` name (without ``materials``: the nozzle alone). The parts keep their
placement relative to each other (an inlay stays in its part), the whole set centred on the
platform. Per layer, each group's regions are planned by the group as a head of its own (its
own never-slower choice: :mod:`mnslice.planner.groups`), lifted onto the whole head and laid
one group after the other; no nozzle ever lays another group's region. With ``[print]
joint_materials`` a layer whose groups' infill the joint passes of
:func:`mnslice.planner.groups.joint_infill_passes` lay faster (the trapezoidal estimate, from the
same start) gets the groups' walls one after the other and then that joint infill. The
pipeline's guard compares the program with each group laid by its first nozzle alone.
``--copies N`` copies the whole set (:func:`copies_program`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import shapely

from .config import Config
from .errors import ConfigError


@dataclass(frozen=True)
class MaterialSource:
    """A placed part (:class:`mnslice.plates.PlateSource`) and its nozzle (0-based)."""

    source: object
    nozzle: int


def parse_part_spec(text: str) -> tuple[Path, int | None]:
    """``A.stl@2`` -> ``(A.stl, 1)`` (0-based nozzle); ``A.stl`` -> ``(A.stl, None)``. A file
    that exists under the whole name is taken as it is."""
    if "@" not in Path(text).name or Path(text).is_file():
        return Path(text), None
    head, _, tail = text.rpartition("@")
    if not tail.isdigit() or int(tail) < 1:
        raise ConfigError(f"{text}: @{tail} is not a nozzle number (write e.g. {head}@1)")
    return Path(head), int(tail) - 1


def check_nozzle(name: str, nozzle: int, cfg: Config) -> None:
    if not 0 <= nozzle < cfg.head.nozzles:
        raise ConfigError(f"{name}: nozzle {nozzle + 1} is beyond the head's {cfg.head.nozzles} "
                          f"nozzle{'s' if cfg.head.nozzles > 1 else ''}")


def nozzle_group(cfg: Config, nozzle: int) -> tuple[int, ...]:
    """The nozzles (0-based) that share ``nozzle``'s material (``[head] materials``)."""
    mats = cfg.head.materials
    if mats is None:
        return (nozzle,)
    return tuple(k for k in range(cfg.head.nozzles) if mats[k] == mats[nozzle])


def placed_together(parts: list) -> list:
    """``Part``s loaded one by one (each centred on its own) moved back to where their files
    put them relative to each other, the whole set centred on the axis, lowest point on Z = 0
    (every part was loaded with the same units, scale and rotation: only the placement
    differs)."""
    from mnslice.slicer.model import Part

    raw = [p.vertices - p.transform[:, 3] for p in parts]
    allv = np.vstack(raw)
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    b = -np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])
    out = []
    for p, v in zip(parts, raw):
        move = b - p.transform[:, 3]
        solid = p.solid.translate(tuple(move.tolist())) if p.solid is not None else None
        tf = np.hstack([p.transform[:, :3], b[:, None]])
        out.append(Part(v + b, p.faces, tf, p.source, p.warnings, solid))
    return out


def _aligned(layers: list, z_all: np.ndarray, h_all: np.ndarray) -> list:
    """``layers`` of one group (from ``slice_part``) on the set's layer grid: one Layer per
    grid index, empty where the group has no section, each indexed by its grid index."""
    from mnslice.slicer.model import Layer

    out = [Layer(i, float(z), float(h), shapely.MultiPolygon())
           for i, (z, h) in enumerate(zip(z_all, h_all))]
    for la in layers:
        i = int(np.argmin(np.abs(z_all - la.z)))
        out[i] = replace(la, index=i)
    return out


class MaterialLayers(list):
    """The set's layers as the pipeline's ``layers`` (each the union of the groups' sections,
    for the chunk costs); :meth:`choose_chunk` plans each group's regions by the group."""

    def __init__(self, groups: list[tuple[tuple[int, ...], list]], cfg: Config):
        from mnslice.slicer.layers import layer_heights
        from mnslice.slicer.model import Layer

        top = max(la.z for _, layers in groups for la in layers)
        z_all, h_all = layer_heights(top, cfg.print)
        z_all, h_all = z_all[z_all <= top + 1e-9], h_all[z_all <= top + 1e-9]
        self.cfg = cfg
        self.groups = [(members, _aligned(layers, z_all, h_all)) for members, layers in groups]
        first = min(next(i for i, la in enumerate(g) if not la.region.is_empty) for _, g in self.groups)
        self.groups = [(m, [replace(la, index=la.index - first) for la in g[first:]])
                       for m, g in self.groups]
        self._choosers: dict = {}
        self._whole = None   # the whole head's chooser: times and limits of a joint layer
        super().__init__(Layer(i, g0.z, g0.height,
                               shapely.union_all([g[i].region for _, g in self.groups]))
                         for i, g0 in enumerate(self.groups[0][1]))

    def chooser(self, members: tuple[int, ...], one_nozzle_only: bool):
        from mnslice.planner.choose import LayerChooser
        from mnslice.planner.groups import subset_config

        key = (members, one_nozzle_only)
        if key not in self._choosers:
            self._choosers[key] = LayerChooser(subset_config(self.cfg, members), one_nozzle_only)
        return self._choosers[key]

    def choose_chunk(self, lo: int, hi: int, chooser) -> list:
        """Per layer ``lo..hi-1``: each group's choice, lifted and laid one after the other
        (``planner.choose.LayerChoice``; its one-nozzle plan: each group's first nozzle)."""
        from mnslice.planner.choose import LayerChoice
        from mnslice.planner.groups import lift_toolpath as lift
        from mnslice.slicer.regions import make_regions, skirt_loops

        per_group = [make_regions(layers, self.cfg.print, lo, hi) for _, layers in self.groups]
        offsets = self.cfg.head.offset_array()
        out = []
        for i in range(lo, hi):
            chosen, singles, chosen_s, single_s, active = [], [], 0.0, 0.0, []
            skirt = skirt_loops(self[i].region, self.cfg.print) if i == 0 else ()
            for (members, _), regs in zip(self.groups, per_group):
                reg = regs[i - lo]
                if reg.layer.region.is_empty:
                    continue
                reg, skirt = replace(reg, skirt=skirt), ()   # the set's skirt, by the first group
                sub = self.chooser(members, chooser.one_nozzle_only)
                ch = sub.choose(reg)
                single = ch.single if sub.choosing else ch.toolpath
                chosen.append(lift(ch.toolpath, members, offsets))
                singles.append(None if single is None else lift(single, members, offsets))
                chosen_s += ch.chosen_s
                single_s += ch.single_s
                active.append((members, reg, sub))
            choice = self._choice(i, chosen, singles, chosen_s, single_s, LayerChoice)
            if len(active) > 1 and self.cfg.print.joint_materials and not chooser.one_nozzle_only \
                    and self.cfg.print.strategy == "fast":
                choice = self._joint_if_faster(i, active, choice)
            out.append(choice)
        return out

    def _joint_if_faster(self, i: int, active: list, choice):
        """``choice`` (the groups one after another) or, where the trapezoidal estimate says
        it is faster, the groups' walls one after another and their infill laid together
        (:func:`mnslice.planner.groups.joint_infill_passes`); the same start for both."""
        from mnslice.planner.choose import LayerChooser, first_point
        from mnslice.planner.emit import emit_layer
        from mnslice.planner.groups import joined_layer, joint_infill_passes
        from mnslice.planner.groups import lift_toolpath as lift
        from mnslice.planner.model import LayerPlan

        passes = joint_infill_passes([reg for _, reg, _ in active], [m for m, _, _ in active],
                                     self.cfg)
        if not passes:
            return choice
        offsets = self.cfg.head.offset_array()
        empty = shapely.MultiPolygon()
        walls = [lift(sub.choose(replace(reg, solid=empty, top=empty, sparse=empty)).toolpath,
                      members, offsets) for members, reg, sub in active]
        joint = joined_layer(walls + [emit_layer(LayerPlan(self[i], tuple(passes)), self.cfg)])
        if self._whole is None:
            self._whole = LayerChooser(self.cfg)
        start = np.array([*first_point(choice.toolpath), self[i].z - self[i].height, 0.0])
        t_seq = self._whole.cycle_time(choice.toolpath, start)
        t_joint = self._whole.cycle_time(joint, start)
        if t_joint < t_seq and self._whole._fits(joint):
            return replace(choice, toolpath=joint, chosen_s=t_joint)
        return choice

    def _choice(self, i: int, chosen: list, singles: list, chosen_s: float, single_s: float,
                choice_type):
        from mnslice.planner.emit import emit_layer
        from mnslice.planner.groups import joined_layer
        from mnslice.planner.model import LayerPlan

        if not chosen:
            empty = emit_layer(LayerPlan(self[i], ()), self.cfg)
            return choice_type(empty, empty, 0.0, 0.0)
        tp = joined_layer(chosen)
        single = None if any(s is None for s in singles) else joined_layer(singles)
        return choice_type(tp, single, chosen_s, single_s)


def material_layers(sources: list[MaterialSource], cfg: Config) -> MaterialLayers:
    """Slice each group's parts together and put them on one layer grid."""
    from .plates import combined_part
    from mnslice.slicer.layers import slice_part

    by_group: dict[tuple[int, ...], list] = {}
    for s in sources:
        check_nozzle(s.source.name, s.nozzle, cfg)
        by_group.setdefault(nozzle_group(cfg, s.nozzle), []).append(s.source)
    groups = []
    sizes = cfg.head.diameters()
    for members in sorted(by_group):
        if len({sizes[k] for k in members}) > 1:
            raise ConfigError(f"several materials: nozzles {' '.join(str(k + 1) for k in members)} "
                              "share a material but differ in size (not supported)")
        srcs = by_group[members]
        part = combined_part(srcs, np.zeros((len(srcs), 2))) if len(srcs) > 1 else srcs[0].part
        groups.append((members, slice_part(part, cfg.print)))
    return MaterialLayers(groups, cfg)


def materials_program(sources: list[MaterialSource], cfg: Config, *, jobs: int = 1,
                      extra: dict | None = None):
    """The program of a part set whose parts name their nozzles (``plates.PlateResult``)."""
    from mnslice.gcode.writer import ProgramInfo, program_text
    from mnslice.pipeline import plan_and_write

    from .plates import PlateResult

    layers = material_layers(sources, cfg)
    body = plan_and_write(layers, cfg, jobs)
    parts = tuple((s.source.name, s.source.part.transform) for s in sources)
    info = ProgramInfo(source=sources[0].source.name, transform=sources[0].source.part.transform,
                       extra={**(extra or {}),
                              "part_nozzles": " ".join(str(s.nozzle + 1) for s in sources)},
                       parts=parts)
    text = program_text(cfg, info, body, layers[-1].z if len(layers) else 0.0)
    groups = sorted({nozzle_group(cfg, s.nozzle) for s in sources})
    report = ("materials: " + ", ".join(
        f"nozzles {' '.join(str(k + 1) for k in g)}"
        + (f" ({cfg.head.materials[g[0]]})" if cfg.head.materials else "") for g in groups)
        + f"; {len(sources)} parts")
    warnings = [w for s in sources for w in s.source.part.warnings]
    return PlateResult(text, parts, len(layers), warnings, report, "materials")


def copies_program(sources: list[MaterialSource], cfg: Config, count: int, *, jobs: int = 1,
                   extra: dict | None = None):
    """``count`` copies of the part set ``sources``, arranged as a plate arranges different
    parts (``plates.plate_arrangements`` of the set's footprint, the whole set moved as one so
    its inlays stay in place), each copy's parts keeping their nozzles; the fastest arrangement
    by the read-back estimate (``plates.PlateResult``)."""
    from mnslice.errors import PlanError
    from mnslice.slicer.layers import slice_part

    from .plates import PlateError, PlateSource, program_seconds, footprint, plate_arrangements

    if count == 1:
        return materials_program(sources, cfg, jobs=jobs, extra=extra)
    fp = shapely.union_all([footprint(slice_part(s.source.part, cfg.print)) for s in sources])
    cands = plate_arrangements([fp] * count, cfg)
    if not cands:
        raise PlateError(f"{count} copies of the {len(sources)} parts do not fit the platform "
                         f"{cfg.machine.platform_radius:g} mm with [print] copy_gap "
                         f"{cfg.print.copy_gap:g} mm")
    best, refused = None, None
    for name, shifts in cands:
        moved = [MaterialSource(PlateSource(s.source.name, _moved(s.source.part, t)), s.nozzle)
                 for t in shifts for s in sources]
        try:
            res = materials_program(moved, cfg, jobs=jobs, extra={**(extra or {}), "copies": str(count),
                                                                  "arrangement": name})
        except PlanError as err:   # this arrangement breaks a machine limit
            refused = refused or err
            continue
        secs = program_seconds(res.text, cfg) if len(cands) > 1 else 0.0
        if best is None or secs < best[0]:
            best = (secs, name, res)
    if best is None:
        raise refused
    _, name, res = best
    res.report += f"; {count} copies, arrangement {name} (of {len(cands)} tried)"
    res.layout = name
    return res


def _moved(part, t):
    """``part`` (a ``Part``) moved by the XY shift ``t (2,)``."""
    from mnslice.slicer.model import Part

    from .plates import shifted_transform

    move = (float(t[0]), float(t[1]), 0.0)
    solid = part.solid.translate(move) if part.solid is not None else None
    return Part(part.vertices + np.array(move), part.faces, shifted_transform(part.transform, t),
                part.source, part.warnings, solid)


def load_material_sources(specs: list[tuple[Path, int | None]], cfg: Config, *, units: str = "mm",
                          scale: float = 1.0) -> list[MaterialSource]:
    """Each ``(path, nozzle)``: the file's part (a 3MF: its objects / volumes, each with its
    own extruder where the file names one), placed together (:func:`placed_together`)."""
    from .plates import PlateSource, contract_name
    from mnslice.slicer.mesh import load_part

    named, from_3mf = [], []
    for path, nozzle in specs:
        if Path(path).suffix.lower() == ".3mf" and threemf_volumes(Path(path)):
            from_3mf += threemf_material_sources(Path(path), nozzle, cfg, scale=scale)
            continue
        if nozzle is None:
            raise ConfigError(f"{path}: names no nozzle (write {path}@1) while other parts do")
        part = load_part(path, units=units, scale=scale)
        named.append((contract_name(Path(path).name), part, nozzle))
    placed = placed_together([p for _, p, _ in named]) if named else []
    out = [MaterialSource(PlateSource(name, part), nozzle)
           for (name, _, nozzle), part in zip(named, placed)]
    for s in out:
        check_nozzle(s.source.name, s.nozzle, cfg)
    if from_3mf and out:
        raise ConfigError("several materials: give either one 3MF whose volumes name their "
                          "extruders or mesh files named PART@N, not both")
    return out or from_3mf


# ----------------------------------------------------------------------------- 3MF extruders
_NS = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}
PRUSA_CONFIG = "Metadata/Slic3r_PE_model.config"     # PrusaSlicer: objects and volumes
ORCA_CONFIG = "Metadata/model_settings.config"       # Orca / Bambu: objects and parts


def _matrix(text: str | None) -> np.ndarray:
    """A 3MF ``transform`` (12 numbers, row vectors) as a ``(4, 4)`` column-vector matrix."""
    T = np.eye(4)
    if text:
        m = np.array([float(v) for v in text.split()], float).reshape(4, 3)
        T[:3, :3], T[:3, 3] = m[:3].T, m[3]
    return T


def _config_extruders(z) -> tuple[dict, dict, dict]:
    """``({object id: extruder}, {object id: [(first, last, extruder)]} (PrusaSlicer volumes as
    triangle ranges), {component object id: extruder} (Orca parts))``, 0-based extruders."""
    import xml.etree.ElementTree as ET

    def extruder(node) -> int | None:
        for md in node.findall("metadata"):
            if md.get("key") == "extruder" and md.get("value", "").strip().isdigit():
                v = int(md.get("value"))
                return v - 1 if v >= 1 else None
        return None

    objects, volumes, parts = {}, {}, {}
    names = set(z.namelist())
    for name in (PRUSA_CONFIG, ORCA_CONFIG):
        if name not in names:
            continue
        root = ET.fromstring(z.read(name))
        for obj in root.findall("object"):
            oid, e = obj.get("id"), extruder(obj)
            if e is not None:
                objects[oid] = e
            for vol in obj.findall("volume"):
                ev = extruder(vol)
                if ev is not None:
                    volumes.setdefault(oid, []).append((int(vol.get("firstid")), int(vol.get("lastid")), ev))
            for part in obj.findall("part"):
                ep = extruder(part)
                if ep is not None:
                    parts[part.get("id")] = ep
    return objects, volumes, parts


def threemf_volumes(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, int | None]]:
    """``(name, vertices (placed, file units), faces, extruder 0-based or None)`` of every
    volume of a 3MF's build items, where its PrusaSlicer / Orca config names an extruder
    (a volume's own, else its object's); ``[]`` when the file names no extruder at all."""
    import xml.etree.ElementTree as ET
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            objects_e, volumes_e, parts_e = _config_extruders(z)
            if not (objects_e or volumes_e or parts_e):
                return []
            model = next(n for n in z.namelist() if n.lower().endswith("3d/3dmodel.model"))
            root = ET.fromstring(z.read(model))
    except (zipfile.BadZipFile, StopIteration, ET.ParseError, KeyError, OSError):
        return []
    objs = {o.get("id"): o for o in root.iterfind("m:resources/m:object", _NS)}
    out = []

    def mesh_of(obj):
        mesh = obj.find("m:mesh", _NS)
        if mesh is None:
            return None
        v = np.array([[float(x.get(c)) for c in "xyz"] for x in mesh.iterfind("m:vertices/m:vertex", _NS)])
        f = np.array([[int(t.get(c)) for c in ("v1", "v2", "v3")]
                      for t in mesh.iterfind("m:triangles/m:triangle", _NS)], np.int64)
        return v.reshape(-1, 3), f.reshape(-1, 3)

    def add(oid: str, T: np.ndarray, inherited: int | None, label: str):
        obj = objs.get(oid)
        if obj is None:
            return
        own = parts_e.get(oid, objects_e.get(oid, inherited))
        got = mesh_of(obj)
        if got is not None:
            v, f = got
            v = v @ T[:3, :3].T + T[:3, 3]
            ranges = volumes_e.get(oid) or [(0, len(f) - 1, own)]
            for i, (a, b, e) in enumerate(ranges):
                out.append((label + (f":{i + 1}" if len(ranges) > 1 else ""), v, f[a:b + 1],
                            own if e is None else e))
        for j, comp in enumerate(obj.iterfind("m:components/m:component", _NS)):
            add(comp.get("objectid"), T @ _matrix(comp.get("transform")), own, f"{label}:{j + 1}")

    for item in root.iterfind("m:build/m:item", _NS):
        oid = item.get("objectid")
        obj = objs.get(oid)
        name = (obj.get("name") if obj is not None else None) or f"object{oid}"
        add(oid, _matrix(item.get("transform")), None, name)
    return out


def threemf_material_sources(path: Path, nozzle: int | None, cfg: Config, *, scale: float = 1.0
                             ) -> list[MaterialSource]:
    """The volumes of a 3MF (:func:`threemf_volumes`) as placed parts, each with its extruder
    (``nozzle``, when given, for all; a volume naming none: nozzle 1), the whole set placed
    together."""
    import xml.etree.ElementTree as ET
    import zipfile

    from mnslice.errors import MeshError
    from mnslice.slicer.mesh import THREEMF_UNITS, closed_manifold, placement_transform
    from mnslice.slicer.model import Part

    from .plates import PlateSource, contract_name

    vols = threemf_volumes(path)
    with zipfile.ZipFile(path) as z:
        model = next(n for n in z.namelist() if n.lower().endswith("3d/3dmodel.model"))
        unit = ET.fromstring(z.read(model)).get("unit", "millimeter")
    tf = placement_transform(np.vstack([v for _, v, _, _ in vols]), THREEMF_UNITS.get(unit, 1.0) * scale, 0.0)
    out = []
    for name, v, f, e in vols:
        used = np.unique(f)
        remap = np.zeros(len(v), np.int64)
        remap[used] = np.arange(len(used))
        verts = v[used] @ tf[:, :3].T + tf[:, 3]
        faces = remap[f]
        solid = closed_manifold(verts, faces)
        label = f"{contract_name(path.name)}:{contract_name(name)}"
        if solid is None:
            raise MeshError(f"{path.name}: volume {name} is not a closed volume")
        k = nozzle if nozzle is not None else (e if e is not None else 0)
        check_nozzle(label, k, cfg)
        out.append(MaterialSource(PlateSource(label, Part(verts, faces, tf, str(path), (), solid)), k))
    return out


__all__ = ["MaterialLayers", "MaterialSource", "check_nozzle", "copies_program", "load_material_sources",
           "threemf_material_sources", "threemf_volumes",
           "materials_program", "nozzle_group", "parse_part_spec", "placed_together"]

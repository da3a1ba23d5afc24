"""Which way up to print a part (thesis 5.2.3): ``orient = "keep" | "flat" | "auto"``.

Candidates are the file's own orientation (``keep``) and the part's stable resting faces:
convex-hull facets that the centre of mass projects into (``trimesh.poses.compute_stable_poses``),
each turned about Z so its footprint's long side lies along X and, for a head of several
nozzles, also by half the head's symmetry angle (45 deg for a square head, 90 for a linear
pair). ``flat`` takes the resting face with the largest contact area. ``auto`` ranks the
candidates by a cheap estimate (:func:`cheap_seconds`: height, walls, skins, overhang area)
and the caller times the real plan of ``keep`` and of the best few (``orient_candidates``),
keeping the fastest (:func:`fastest`). A candidate that does not fit the machine (too tall,
too wide) is never chosen, so a part too tall standing is laid down.

Every rotation is ``(3, 3)`` and acts on the ``keep`` part's frame
(:func:`mnslice.slicer.mesh.reoriented` places the part again and composes the header's
transform).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mnslice.config import Config, HeadConfig

from .mesh import fit_problem, reoriented
from .model import Part

MAX_RESTING_FACES = 12      # the most probable resting faces considered (curved parts have many)
CONTACT_TOL = 0.01          # mm: a face this close to Z = 0 touches the platform
LAYER_CHANGE_S = 1.0        # cheap estimate: seconds a layer costs beyond its tracks
SQUARE_TOL = 0.01           # a footprint rectangle whose sides differ less is a square
SAME_CONTACT = 1e-3         # flat: a contact area within this share of the largest counts as it


@dataclass(frozen=True)
class Orientation:
    """One candidate: ``label`` (``keep`` or ``face K (rotate ...)``), ``rotation (3, 3)`` of
    the keep frame, the part's ``height`` (mm), ``contact`` area on the platform (mm^2),
    ``overhang`` area (mm^2, faces flatter than ``support_angle`` above the platform),
    ``estimate_s`` (cheap seconds) and ``problem`` (why it does not fit; None when it does)."""

    label: str
    rotation: np.ndarray
    height: float
    contact: float
    overhang: float
    estimate_s: float
    problem: str | None

    @property
    def is_keep(self) -> bool:
        return self.label == "keep"


def head_symmetry(head: HeadConfig) -> int:
    """The head's rotational symmetry order: a regular polygon of n nozzles n, a linear head 2,
    one nozzle 1 (any turn is the same), a custom layout 1."""
    if head.nozzles == 1 or head.layout == "custom":
        return 1
    return head.nozzles if head.layout == "polygon" else 2


def z_turns(head: HeadConfig) -> tuple[float, ...]:
    """Degrees about Z tried for each resting face: 0 and half the head's symmetry angle
    (turns by a whole symmetry angle meet the head the same way); one nozzle: 0 only."""
    if head.nozzles == 1:
        return (0.0,)
    return (0.0, 180.0 / head_symmetry(head))


def rotation_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def footprint_turns(vertices: np.ndarray) -> list[float]:
    """Degrees about Z that put the long side of the minimum-area rectangle around
    ``vertices (n, 3)``'s XY footprint along X: two (a half turn apart), or four when the
    rectangle is (nearly) a square."""
    import shapely

    rect = shapely.MultiPoint(vertices[:, :2]).minimum_rotated_rectangle
    if rect.geom_type != "Polygon":
        return [0.0]
    c = np.asarray(rect.exterior.coords)[:4]
    edges = np.diff(np.vstack([c, c[:1]]), axis=0)
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    long = edges[np.argmax(lengths)]
    angle = -math.degrees(math.atan2(long[1], long[0]))
    step = 90.0 if lengths.min() > lengths.max() * (1.0 - SQUARE_TOL) else 180.0
    return [angle + k * step for k in range(int(round(360.0 / step)))]


def rotation_angle(rotation: np.ndarray) -> float:
    """Degrees turned by ``rotation (3, 3)``."""
    return math.degrees(math.acos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)))


def resting_rotations(vertices: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """Rotations ``(3, 3)`` that lay the closed mesh ``vertices (n, 3)``, ``faces (m, 3)`` on
    each of its stable resting faces, most probable
    first (at most :data:`MAX_RESTING_FACES`), each turned so the footprint's long side is on X
    (of those turns the one that turns the part least). Deterministic: the centre of mass is
    not sampled."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    poses, _ = trimesh.poses.compute_stable_poses(mesh, sigma=0.0, n_samples=1, seed=0)
    out = []
    for tf in poses[:MAX_RESTING_FACES]:
        r = np.asarray(tf[:3, :3], float)
        turned = [rotation_z(a) @ r for a in footprint_turns(vertices @ r.T)]
        best = min(turned, key=lambda t: round(rotation_angle(t), 6))
        out.append(np.round(best, 12) + 0.0)
    return out


def contact_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """mm^2 of the faces lying on the lowest Z (the part's contact with the platform)."""
    tri = vertices[faces]
    on = np.all(tri[:, :, 2] - vertices[:, 2].min() < CONTACT_TOL, axis=1)
    cross = np.cross(tri[on, 1] - tri[on, 0], tri[on, 2] - tri[on, 0])
    return float(np.linalg.norm(cross, axis=1).sum() / 2.0)


def cheap_seconds(vertices: np.ndarray, faces: np.ndarray, cfg: Config) -> tuple[float, float]:
    """A quick ``(seconds, overhang mm^2)`` for printing the placed mesh, from its faces alone.

    Walls: a face's vertical extent is track of every perimeter loop (area x sin(tilt) / h,
    one nozzle); skins: up- and down-facing area x top/bottom solid layers; sparse infill:
    volume x density; overhangs (faces flatter than ``support_angle``, off the platform) at
    ``bridge_speed``; every layer :data:`LAYER_CHANGE_S`. Fills share the nozzles."""
    p, n = cfg.print, cfg.head.nozzles
    h, w = p.layer_height, p.line_width
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    double = np.linalg.norm(cross, axis=1)
    area = double / 2.0
    nz = np.divide(cross[:, 2], double, out=np.zeros(len(area)), where=double > 0)
    height = float(np.ptp(vertices[:, 2]))
    volume = float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)
    walls = float((area * np.sqrt(np.clip(1.0 - nz * nz, 0.0, 1.0))).sum()) / h * max(p.perimeters, 1)
    up = float((area * np.clip(nz, 0.0, None)).sum())
    down = float((area * np.clip(-nz, 0.0, None)).sum())
    skins = (up * p.top_solid_layers + down * p.bottom_solid_layers) / w
    sparse = abs(volume) * p.infill_density / (w * h)
    lifted = tri[:, :, 2].min(axis=1) - vertices[:, 2].min() > CONTACT_TOL
    flat_below = nz < -math.cos(math.radians(p.support_angle))
    overhang = float((area * -nz)[lifted & flat_below].sum())
    seconds = (walls / p.perimeter_speed + skins / (p.solid_infill_speed * n)
               + sparse / (p.infill_speed * n) + overhang / w / p.bridge_speed
               + math.ceil(height / h) * LAYER_CHANGE_S)
    return seconds, overhang


def rotation_label(rotation: np.ndarray) -> str:
    """``rotate x 90``, ``rotate z -45``, ``rotate 120 about (0.577, 0.577, 0.577)``, ``as is``."""
    from scipy.spatial.transform import Rotation

    vec = Rotation.from_matrix(rotation).as_rotvec(degrees=True)
    angle = float(np.linalg.norm(vec))
    if angle < 1e-6:
        return "as is"
    axis = vec / angle
    main = int(np.argmax(np.abs(axis)))
    if abs(axis[main]) > 1.0 - 1e-9:
        return f"rotate {'xyz'[main]} {math.copysign(angle, axis[main]):.4g}"
    return f"rotate {angle:.4g} about ({', '.join(f'{a:.3g}' for a in axis)})"


def describe(part: Part, rotation: np.ndarray, label: str, cfg: Config,
             scale: float = 1.0) -> Orientation:
    """The candidate ``part`` turned by ``rotation`` (the turned part's figures; ``scale``: the
    factor already applied, for the refusal's hint)."""
    turned = part if label == "keep" else reoriented(part, rotation)
    seconds, overhang = cheap_seconds(turned.vertices, turned.faces, cfg)
    return Orientation(label, rotation, float(np.ptp(turned.vertices[:, 2])),
                       contact_area(turned.vertices, turned.faces), overhang, seconds,
                       fit_problem(turned.vertices, cfg.machine, scale))


def orientations(part: Part, cfg: Config, rotate_deg: float = 0.0,
                 scale: float = 1.0) -> list[Orientation]:
    """``keep`` first, then every resting face x Z turn (:func:`z_turns`), cheapest estimate
    (to 0.1 s) first, then unturned first; faces that give the same figures at the same turn
    (a plate's two sides) once. ``rotate_deg``: the user's turn about Z, already in ``part``:
    the faces are found on the part as the file has it and the turn is made after laying it
    down; ``scale``: the user's factor, already in ``part``."""
    user = rotation_z(rotate_deg)
    keep = describe(part, np.eye(3), "keep", cfg, scale)
    seen, faces = set(), []
    unturned = part.vertices @ user   # rows: user.T @ v, the part before --rotate
    for k, rest in enumerate(resting_rotations(unturned, part.faces), start=1):
        for turn in z_turns(cfg.head):
            laid = user @ rest @ user.T
            rotation = rotation_z(turn) @ laid
            if np.allclose(rotation, np.eye(3), atol=1e-9):
                continue  # the file's own orientation: that is keep
            label = f"face {k} ({rotation_label(laid)}" + (f", z {turn:g})" if turn else ")")
            c = describe(part, rotation, label, cfg, scale)
            key = (round(c.height, 3), round(c.contact, 1), round(c.estimate_s, 1), turn)
            if key not in seen:
                seen.add(key)
                faces.append((round(c.estimate_s, 1), turn, c))
    # stable: among equal estimates the unturned faces first, in probability order
    faces.sort(key=lambda f: f[:2])
    return [keep, *(c for *_, c in faces)]


def flattest(candidates: list[Orientation]) -> Orientation | None:
    """The fitting candidate with the largest contact area (``keep`` when it has as much; then
    the cheaper estimate); None when none fits."""
    fitting = [c for c in candidates if c.problem is None]
    if not fitting:
        return None
    best = max(c.contact for c in fitting)
    return next(c for c in fitting if c.contact >= best * (1.0 - SAME_CONTACT))


def to_time(candidates: list[Orientation], count: int) -> list[Orientation]:
    """``auto``: the candidates whose real plan is timed: ``keep`` (when it fits) and the
    ``count`` fitting others of cheapest estimate."""
    keep = [c for c in candidates if c.is_keep and c.problem is None]
    others = [c for c in candidates if not c.is_keep and c.problem is None]
    return keep + others[:count]


def fastest(timed: list[tuple[Orientation, float]]) -> int:
    """Index of the fastest ``(candidate, seconds)``; the earlier one (``keep`` first) on a tie."""
    return min(range(len(timed)), key=lambda i: (round(timed[i][1], 6), i))


def no_fit_message(name: str, candidates: list[Orientation]) -> str:
    """The one-line refusal when no orientation fits (the file's own problem, and that lying
    down does not help)."""
    keep = candidates[0]
    return f"{name}: {keep.problem}; it fits lying on none of its resting faces either"


__all__ = ["Orientation", "orientations", "flattest", "to_time", "fastest", "cheap_seconds",
           "contact_area", "resting_rotations", "head_symmetry", "z_turns", "no_fit_message"]

"""Load, repair and place a part: mesh file -> :class:`~mnslice.slicer.model.Part`.

``load_part`` reads STL (ASCII/binary), OBJ, 3MF (anything trimesh reads), scales it to mm,
rotates it about Z, puts its lowest point on Z = 0 and its XY bounding-box centre on the
platform axis, repairs what can be repaired and refuses (one-line :class:`MeshError`) what
is still not a closed volume or does not fit the machine.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import re
import stat
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import numpy as np

from mnslice.config import MachineConfig
from mnslice.errors import MeshError

from .model import Part

UNITS = {"mm": 1.0, "inch": 25.4, "in": 25.4, "cm": 10.0}

# the ``unit`` a 3MF model declares (3MF core spec; millimeter when absent), in mm
THREEMF_UNITS = {"micron": 0.001, "millimeter": 1.0, "centimeter": 10.0, "inch": 25.4,
                 "foot": 304.8, "meter": 1000.0}

# a part whose bounding-box diagonal is below this (in mm, units="mm") was probably modelled in inches
INCH_HINT_DIAGONAL = 10.0
INCH_HINT_MIN_DIAGONAL = 0.1  # ... unless even 25.4 times larger it would still print nothing


_STL_RECORD = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
_ASCII_VERTEX = re.compile(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)")


def read_stl_triangles(path: Path, name: str) -> np.ndarray | None:
    """A STL file's triangles ``(m, 3, 3) float64``, read with numpy alone.

    Binary STL by record size, ASCII STL by its ``vertex`` lines; ``None`` when the ASCII
    text is not plain enough to be read this way (the caller then asks trimesh).
    """
    count = _check_stl(path, name)
    if count is not None:
        return np.fromfile(path, dtype=_STL_RECORD, count=count, offset=84)["v"].astype(np.float64)
    data = path.read_bytes()
    found = _ASCII_VERTEX.findall(data)
    if not found or len(found) % 3 or data.count(b"facet") < 2 * (len(found) // 3):
        error = _ascii_stl_error(data, name)
        if error:
            raise error
        return None
    try:
        v = np.array(found, dtype=np.float64)
    except ValueError:
        return None
    return v.reshape(-1, 3, 3)


_ASCII_CODES = {b"solid": "s", b"facet": "f", b"outer": "o", b"vertex": "v", b"endloop": "l",
                b"endfacet": "e", b"endsolid": "d"}
# the longest well-formed beginning of an ASCII STL, one letter per line's first word
_ASCII_PREFIX = re.compile(r"(?:s(?:fovvvle)*d)*(?:s(?:fovvvle)*(?:f(?:o(?:v(?:v(?:v(?:l)?)?)?)?)?)?)?")


def ascii_stl_problem(data: bytes) -> tuple[str, int] | None:
    """Where an ASCII STL's text stops following ``solid (facet outer vertex*3 endloop
    endfacet)* endsolid``: ``("truncated" | "malformed", line)``, 1-based; None when well-formed
    or merely without its last ``endsolid``. A bad last line counts as truncation."""
    words = re.findall(rb"^[ \t]*(\S*)", data, flags=re.M)
    lines = [i + 1 for i, w in enumerate(words) if w]
    codes = "".join(_ASCII_CODES.get(w.lower(), "x") for w in words if w)
    end = _ASCII_PREFIX.match(codes).end()
    if end < len(codes) - 1:
        return "malformed", lines[end]
    if end == len(codes) and (not codes or codes[-1] in "de"):
        return None
    # the text stops inside a facet, or its last line is cut short
    return "truncated", lines[-1]


def _ascii_stl_error(data: bytes, name: str) -> MeshError | None:
    """The one-line MeshError for an ASCII STL that is truncated or malformed, else None."""
    problem = ascii_stl_problem(data)
    if problem is None:
        return None
    kind, line = problem
    what = "the file ends inside a facet" if kind == "truncated" else "unexpected text"
    return MeshError(f"{name}: {kind} ASCII STL: {what} (line {line})")


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of ``a (m, k)`` in lexicographic order: ``(first_index (r,), inverse (m,))``
    (``np.unique(axis=0)``'s result, by one lexsort: several times faster)."""
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.empty(len(a), bool)
    new[:1] = True
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    inverse = np.empty(len(a), np.int64)
    inverse[order] = np.cumsum(new) - 1
    return order[new], inverse


def merge_triangles(tris: np.ndarray, digits: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Triangle soup ``(m, 3, 3)`` -> ``vertices (n, 3)``, ``faces (k, 3)``.

    Vertices equal to ``digits`` decimals are merged; faces with a repeated vertex and
    repeated faces (same vertex set) are dropped.
    """
    key = np.round(tris.reshape(-1, 3), digits) + 0.0  # + 0.0: -0.0 -> 0.0
    first, inverse = _unique_rows(key)
    verts = key[first]
    faces = inverse.reshape(-1, 3)
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    faces = faces[ok]
    first_face, _ = _unique_rows(np.sort(faces, axis=1))
    return verts, faces[np.sort(first_face)]


def closed_manifold(vertices: np.ndarray, faces: np.ndarray):
    """``manifold3d.Manifold`` of the mesh when it is a closed, outward-facing volume, else None.

    Every connected body must be a solid (positive volume) or a void: a body of negative
    volume lying inside a solid (an inside-out body anywhere else returns None so the repair
    path can turn it).
    """
    import manifold3d

    try:
        m = manifold3d.Manifold(manifold3d.Mesh64(
            vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(faces, dtype=np.uint64)))
    except Exception:  # noqa: BLE001 - any refusal -> repair path
        return None
    if m.status() != manifold3d.Error.NoError or m.is_empty() or not m.volume() > 0:
        return None
    bodies = m.decompose()
    if len(bodies) > 1 and not all(b.volume() > 0 for b in bodies):
        labels, volumes = body_volumes(vertices, faces)
        voids = np.flatnonzero(volumes < 0)
        if not np.all(np.abs(enclosing_winding(vertices, faces, labels, voids) - 1.0) < 1e-3):
            return None
    return m


def body_volumes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh's connected bodies: ``labels (m,)`` (body of each face) and signed
    ``volumes (k,)`` (negative for a body whose faces point inwards)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(vertices)
    edges = coo_matrix((np.ones(2 * len(faces)), (faces[:, [0, 1]].ravel(), faces[:, [1, 2]].ravel())),
                       shape=(n, n))
    _, vertex_body = connected_components(edges, directed=False)
    labels = vertex_body[faces[:, 0]]
    tri = vertices[faces]
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    return labels, np.bincount(labels, weights=signed)


def enclosing_winding(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray,
                      bodies: np.ndarray) -> np.ndarray:
    """``(len(bodies), 6)``: the winding number of the other bodies around each of the
    ``bodies``' six extreme vertices (lowest/highest x, y, z).

    Each closed body adds +1 around a point inside it (-1 if inside-out), 0 outside: around
    a void inside a solid it is 1 at every vertex, around a body inside a void inside a solid 0
    (outward bodies: the nesting depth). Only bodies whose bounding box holds the probed one's
    are summed. Solid angles by Van Oosterom and Strackee.
    """
    corners = vertices[faces]                                   # (m, 3, 3)
    count = int(labels.max()) + 1
    lo = np.full((count, 3), np.inf)
    hi = np.full((count, 3), -np.inf)
    np.minimum.at(lo, labels, corners.min(axis=1))
    np.maximum.at(hi, labels, corners.max(axis=1))
    out = np.zeros((len(bodies), 6))
    for row, body in enumerate(bodies):
        holders = np.all((lo <= lo[body]) & (hi >= hi[body]), axis=1)
        holders[body] = False
        if not holders.any():
            continue
        pts = vertices[np.unique(faces[labels == body])]
        probes = pts[np.r_[pts.argmin(axis=0), pts.argmax(axis=0)]]
        tri = corners[holders[labels]]
        for col, p in enumerate(probes):
            a, b, c = (tri[:, k] - p for k in range(3))
            la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
            det = np.einsum("ij,ij->i", a, np.cross(b, c))
            den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
                   + np.einsum("ij,ij->i", a, c) * lb + np.einsum("ij,ij->i", b, c) * la)
            out[row, col] = np.arctan2(det, den).sum() / (2.0 * math.pi)
    return out


def orient_by_nesting(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces ``(m, 3)`` of an outward-facing mesh with every body nested inside an odd number
    of others (a void in a solid) turned inwards, so sections keep it a hole; a body only
    partly inside another (overlapping solids) is left as it is."""
    labels, volumes = body_volumes(vertices, faces)
    if len(volumes) < 2:
        return faces
    depth = np.rint(enclosing_winding(vertices, faces, labels, np.arange(len(volumes)))).astype(int)
    voids = np.flatnonzero(np.all(depth % 2 == 1, axis=1) & np.all(depth == depth[:, :1], axis=1))
    if len(voids) == 0:
        return faces
    faces = faces.copy()
    turn = np.isin(labels, voids)
    faces[turn] = faces[turn][:, ::-1]
    return faces


@contextmanager
def quiet_loading():
    """numpy, trimesh's warnings and its log say nothing meanwhile: a problem is one error line."""
    was = logging.root.manager.disable
    logging.disable(logging.CRITICAL)
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            yield
    finally:
        logging.disable(was)


def check_mesh_file(path: Path, name: str) -> None:
    """A one-line MeshError unless ``path`` is a regular, non-empty file (never opens it)."""
    try:
        st = path.stat()
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise MeshError(f"{name}: is a symlink loop (the link never reaches a file)") from None
        if path.is_symlink():
            raise MeshError(f"{name}: is a broken symlink (its target does not exist)") from None
        if err.errno == errno.ENOENT:
            raise MeshError(f"{name}: file not found") from None
        raise MeshError(f"{name}: cannot be read ({err.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise MeshError(f"{name}: is a folder, not a mesh file")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "a device")
        raise MeshError(f"{name}: is not a regular file ({kind})")
    if st.st_size == 0:
        raise MeshError(f"{name}: file is empty")


def _threemf_has_objects(path: Path) -> bool | None:
    """Whether a 3MF package's model parts define any ``<object>`` (None: not a zip package)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            models = [n for n in z.namelist() if n.lower().endswith(".model")]
            return any(re.search(rb"<(?:\w+:)?object[\s>/]", z.read(n)) for n in models)
    except (OSError, zipfile.BadZipFile):
        return None


def _unreadable(path: Path, name: str, detail: str) -> MeshError:
    """The most telling one-line error for a file trimesh could not turn into triangles."""
    suffix = path.suffix.lower()
    if suffix == ".3mf" and _threemf_has_objects(path) is False:
        return MeshError(f"{name}: the 3MF holds no objects (no <object> in its model)")
    return (suffix == ".stl" and _ascii_stl_error(path.read_bytes(), name)) or MeshError(f"{name}: {detail}")


def read_mesh(path: Path, name: str):
    """Any mesh file trimesh reads -> ``trimesh.Trimesh`` (processed), or a one-line MeshError.

    What numpy or trimesh would say on the way is silenced (the error line says it all).
    """
    import trimesh

    check_mesh_file(path, name)
    if path.suffix.lower() == ".stl":
        _check_stl(path, name)
    with quiet_loading():
        try:
            loaded = trimesh.load(str(path), force="mesh", process=True)
        except Exception as err:  # trimesh raises many types for unreadable files
            detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise _unreadable(path, name, f"not a mesh file ({detail[:120]})") from None
        if isinstance(loaded, trimesh.Scene):  # force="mesh" on an empty scene
            units = loaded.units
            loaded = loaded.to_mesh() if loaded.geometry else trimesh.Trimesh()
            loaded.units = units
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{name}: not a mesh file (no triangles; got {type(loaded).__name__})")
    if len(loaded.faces) == 0:
        raise _unreadable(path, name, "file is empty (no triangles)")
    if not np.all(np.isfinite(loaded.vertices)):
        raise MeshError(f"{name}: not a mesh file (vertices with NaN or infinite coordinates)")
    return loaded


def declared_unit(mesh, path: Path) -> str | None:
    """The unit a 3MF model declares (a :data:`THREEMF_UNITS` key; trimesh keeps it as
    ``mesh.units``), None for formats without one (STL, OBJ, ...)."""
    if path.suffix.lower() != ".3mf":
        return None
    unit = str(getattr(mesh, "units", None) or "millimeter").lower()
    if unit not in THREEMF_UNITS:
        raise MeshError(f"{path.name}: the 3MF declares an unknown unit {unit!r} "
                        f"(3MF units: {', '.join(THREEMF_UNITS)})")
    return unit


def binary_stl_count(head: bytes, size: int) -> int | None:
    """The triangle count of a binary STL from its first 84 bytes ``head`` and its ``size``,
    or None when the size does not match (then it is not a binary STL)."""
    if size < 84 or len(head) < 84:
        return None
    count = int.from_bytes(head[80:84], "little")
    return count if size == 84 + 50 * count else None


def _check_stl(path: Path, name: str) -> int | None:
    """Binary STL: the size must match the triangle count (returned); otherwise it must be
    ASCII STL (None)."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(84)
        count = binary_stl_count(head, size)
        if count is not None:
            if count == 0:
                raise MeshError(f"{name}: file is empty (no triangles)")
            return count
        text = head + fh.read(4096)
    if not text.lstrip().lower().startswith(b"solid"):
        raise MeshError(f"{name}: not a mesh file (neither ASCII STL nor a binary STL of "
                        f"consistent size: {size} bytes)")


def _repair(mesh, name: str):
    """Merge vertices, drop degenerate/duplicate faces, fill small holes, fix winding/normals."""
    import trimesh
    from trimesh.grouping import group_rows

    mesh = mesh.copy()
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise MeshError(f"{name}: not a closed volume (every triangle is degenerate)")
    before = len(group_rows(mesh.edges_sorted, require_count=1))
    if before >= 3 * len(mesh.faces) - 3:
        # hardly a triangle shares an edge: nothing to repair
        raise MeshError(f"{name}: not a closed volume (triangle soup with {before} boundary "
                        "edges) — repair it in a mesh tool")
    if before:
        trimesh.repair.fill_holes(mesh)  # triangles and quads only: "small holes"
    edges = mesh.edges_sorted
    boundary = len(group_rows(edges, require_count=1))
    _, counts = np.unique(edges, axis=0, return_counts=True)
    nonmanifold = int(np.count_nonzero(counts > 2))
    if boundary or nonmanifold:
        what = [f"{boundary} boundary edges"] if boundary else []
        if nonmanifold:
            what.append(f"{nonmanifold} edges shared by more than two triangles")
        raise MeshError(
            f"{name}: not a closed volume (open surface with {' and '.join(what)}) "
            "— repair it in a mesh tool")
    # consistent winding, outward normals, per body (an inverted body gets flipped)
    trimesh.repair.fix_normals(mesh, multibody=True)
    if not mesh.is_winding_consistent:
        raise MeshError(f"{name}: not a closed volume (non-orientable surface) "
                        "— repair it in a mesh tool")
    if not mesh.volume > 0:
        raise MeshError(f"{name}: not a closed volume (zero volume) — repair it in a mesh tool")
    return mesh


def placement_transform(vertices: np.ndarray, factor: float, rotate_deg: float) -> np.ndarray:
    """The (3, 4) affine ``[s R_z | t]`` that scales, rotates and places ``vertices`` (n, 3)."""
    a = math.radians(rotate_deg)
    c, s = math.cos(a), math.sin(a)
    lin = factor * np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    moved = vertices @ lin.T
    lo, hi = moved.min(axis=0), moved.max(axis=0)
    t = np.array([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    return np.hstack([lin, t[:, None]])


def read_closed_mesh(path: Path, name: str,
                     transform_of: Callable[[np.ndarray, str | None], np.ndarray]):
    """Read, check and if need be repair a mesh file, then move it by ``transform_of(vertices,
    declared_unit)`` (a ``(3, 4)`` affine of positive determinant; the unit a 3MF declares,
    else None). Returns ``vertices (n, 3)``, ``faces (m, 3)``, ``transform (3, 4)``, its
    ``manifold3d.Manifold`` (None when built later) and the declared unit.
    Every failure is a one-line :class:`MeshError` naming the file.
    """
    unit = solid = None
    with quiet_loading():
        plain = _plain_stl(path, name)
        if plain is not None:  # a plain STL: it is a closed outward-facing volume as it stands?
            transform = transform_of(plain[0], None)
            vertices = plain[0] @ transform[:, :3].T + transform[:, 3]
            faces = plain[1]
            solid = closed_manifold(vertices, faces)
        if solid is None:  # anything else goes through trimesh's repair
            mesh = read_mesh(path, name)
            unit = declared_unit(mesh, path)
            mesh = _repair(mesh, name)
            raw = np.asarray(mesh.vertices, dtype=float)
            faces = orient_by_nesting(raw, np.asarray(mesh.faces, dtype=np.int64))
            transform = transform_of(raw, unit)
            vertices = raw @ transform[:, :3].T + transform[:, 3]
    # a rotation/scale (det > 0) keeps the winding; nothing here mirrors
    return vertices, faces, transform, solid, unit


def load_part(path: str | os.PathLike, *, units: str = "mm", scale: float = 1.0,
              rotate_deg: float = 0.0, machine: MachineConfig | None = None) -> Part:
    """Load, repair and place a mesh file.

    ``units``: ``"mm"`` or ``"inch"`` (x25.4; ``"in"``, ``"cm"`` also accepted) for formats
    without a unit (STL, OBJ); a 3MF's own ``unit`` (micron ... meter, millimeter when absent)
    takes precedence, and ``units`` other than mm that disagree with it get a warning.
    ``scale`` is a further factor, ``rotate_deg`` a rotation about Z (degrees, CCW seen from
    above). The part frame has the lowest point on Z = 0 and the XY bounding-box centre on the
    origin. With ``machine`` given, the part must fit: max XY radius <= ``platform_radius``,
    height <= ``max_z``. Every failure is a one-line :class:`MeshError` naming the file.
    """
    p = Path(path)
    name = p.name
    if units not in UNITS:
        raise MeshError(f"{name}: unknown units {units!r} (use mm or inch)")
    if not (math.isfinite(scale) and scale > 0):
        raise MeshError(f"{name}: scale must be a positive number, got {scale}")

    def unit_factor(declared: str | None) -> float:
        return THREEMF_UNITS[declared] if declared else UNITS[units]

    vertices, faces, transform, solid, declared = read_closed_mesh(
        p, name, lambda v, declared: placement_transform(v, unit_factor(declared) * scale, rotate_deg))
    notes: list[str] = []
    ext = vertices.max(axis=0) - vertices.min(axis=0)
    diagonal = float(np.linalg.norm(ext))
    if declared and UNITS[units] not in (1.0, THREEMF_UNITS[declared]):
        notes.append(f"{name}: --units {units} ignored: the 3MF declares its unit ({declared})")
    if units == "mm" and not declared and scale == 1.0 and INCH_HINT_MIN_DIAGONAL <= diagonal < INCH_HINT_DIAGONAL:
        notes.append(
            f"{name}: the part is only {ext[0]:.3g} x {ext[1]:.3g} x {ext[2]:.3g} mm — it looks "
            f"like it was modelled in inches; pass --units inch (x25.4)")
    if machine is not None:
        problem = fit_problem(vertices, machine, scale)
        if problem:
            raise MeshError(f"{name}: {problem}")
    return Part(vertices, faces, transform, str(path), tuple(notes), solid)


def fit_problem(vertices: np.ndarray, machine: MachineConfig, scale: float = 1.0) -> str | None:
    """Why placed ``vertices (n, 3)`` do not fit the machine (platform radius, ``max_z``), or
    None when they do (``scale``: the factor already applied, for the hint)."""
    radius = float(np.max(np.hypot(vertices[:, 0], vertices[:, 1])))
    if radius > machine.platform_radius:
        fit = math.floor(scale * machine.platform_radius / radius * 100) / 100
        return (f"part does not fit the platform: it needs radius {radius:.1f} mm, "
                f"the platform has {machine.platform_radius:g} mm (scale it by <= {fit:.2f})")
    height = float(np.ptp(vertices[:, 2]))
    if height > machine.max_z:
        return f"part is too tall: {height:.1f} mm, the machine reaches {machine.max_z:g} mm"
    return None


def reoriented(part: Part, rotation: np.ndarray) -> Part:
    """``part`` turned by ``rotation (3, 3)`` (det +1) and placed again (lowest point on Z = 0,
    XY bounding-box centre on the axis); its transform still takes the file's coordinates to
    the new part frame. The Manifold is rebuilt on demand (``solid`` None)."""
    lin = np.asarray(rotation, float)
    moved = part.vertices @ lin.T
    lo, hi = moved.min(axis=0), moved.max(axis=0)
    t = np.array([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    transform = np.hstack([lin @ part.transform[:, :3], (lin @ part.transform[:, 3] + t)[:, None]])
    return Part(moved + t, part.faces, transform, part.source, part.warnings)


def _plain_stl(path: Path, name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``vertices (n, 3)``, ``faces (m, 3)`` of a STL file read with numpy, or None when it
    is not a STL numpy can read (other formats, unusual ASCII) or has non-finite numbers."""
    if not (path.is_file() and path.suffix.lower() == ".stl" and path.stat().st_size > 0):
        return None
    tris = read_stl_triangles(path, name)
    if tris is None or not len(tris) or not np.all(np.isfinite(tris)):
        return None
    vertices, faces = merge_triangles(tris)
    return (vertices, faces) if len(faces) >= 4 else None

"""Load, repair and place a part: mesh file -> :class:`~mnslice.slicer.model.Part`.

``load_part`` reads STL (ASCII/binary), OBJ, 3MF (anything trimesh reads), scales it to mm,
rotates it about Z, puts its lowest point on Z = 0 and its XY bounding-box centre on the
platform axis, repairs what can be repaired and refuses (one-line :class:`MeshError`) what
is still not a closed volume or does not fit the machine.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from mnslice.config import MachineConfig
from mnslice.errors import MeshError

from .model import Part

UNITS = {"mm": 1.0, "inch": 25.4, "in": 25.4, "cm": 10.0}

# a part whose bounding-box diagonal is below this (in mm, units="mm") was probably modelled in inches
INCH_HINT_DIAGONAL = 10.0


_STL_RECORD = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
_ASCII_VERTEX = re.compile(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)")


def read_stl_triangles(path: Path, name: str) -> np.ndarray | None:
    """A STL file's triangles ``(m, 3, 3) float64``, read with numpy alone.

    Binary STL by record size, ASCII STL by its ``vertex`` lines; ``None`` when the ASCII
    text is not plain enough to be read this way (the caller then asks trimesh).
    """
    _check_stl(path, name)
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(84)
        count = int.from_bytes(head[80:84], "little") if size >= 84 else -1
        if size == 84 + 50 * count:
            return np.fromfile(fh, dtype=_STL_RECORD, count=count)["v"].astype(np.float64)
    data = path.read_bytes()
    found = _ASCII_VERTEX.findall(data)
    if not found or len(found) % 3 or data.count(b"facet") < 2 * (len(found) // 3):
        return None
    try:
        v = np.array(found, dtype=np.float64)
    except ValueError:
        return None
    return v.reshape(-1, 3, 3)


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

    Every connected body must have positive volume (an inside-out body returns None so the
    repair path can turn it).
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
        return None
    return m


def read_mesh(path: Path, name: str):
    """Any mesh file trimesh reads -> ``trimesh.Trimesh`` (processed), or a one-line MeshError."""
    import trimesh

    if not path.is_file():
        raise MeshError(f"{name}: file not found")
    if path.stat().st_size == 0:
        raise MeshError(f"{name}: file is empty")
    if path.suffix.lower() == ".stl":
        _check_stl(path, name)
    try:
        loaded = trimesh.load(str(path), force="mesh", process=True)
    except Exception as err:  # trimesh raises many types for unreadable files
        detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise MeshError(f"{name}: not a mesh file ({detail[:120]})") from None
    if isinstance(loaded, trimesh.Scene):  # force="mesh" on an empty scene
        loaded = loaded.to_mesh() if loaded.geometry else trimesh.Trimesh()
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{name}: not a mesh file (no triangles; got {type(loaded).__name__})")
    if len(loaded.faces) == 0:
        raise MeshError(f"{name}: file is empty (no triangles)")
    if not np.all(np.isfinite(loaded.vertices)):
        raise MeshError(f"{name}: not a mesh file (vertices with NaN or infinite coordinates)")
    return loaded


def _check_stl(path: Path, name: str) -> None:
    """Binary STL: the size must match the triangle count; otherwise it must be ASCII STL."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(84)
        if size >= 84:
            count = int.from_bytes(head[80:84], "little")
            if size == 84 + 50 * count:
                if count == 0:
                    raise MeshError(f"{name}: file is empty (no triangles)")
                return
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


def load_part(path: str | os.PathLike, *, units: str = "mm", scale: float = 1.0,
              rotate_deg: float = 0.0, machine: MachineConfig | None = None) -> Part:
    """Load, repair and place a mesh file.

    ``units``: ``"mm"`` or ``"inch"`` (x25.4; ``"in"``, ``"cm"`` also accepted), ``scale`` a
    further factor, ``rotate_deg`` a rotation about Z (degrees, CCW seen from above). The
    part frame has the lowest point on Z = 0 and the XY bounding-box centre on the origin.
    With ``machine`` given, the part must fit: max XY radius <= ``platform_radius``,
    height <= ``max_z``. Every failure is a one-line :class:`MeshError` naming the file.
    """
    p = Path(path)
    name = p.name
    if units not in UNITS:
        raise MeshError(f"{name}: unknown units {units!r} (use mm or inch)")
    if not (math.isfinite(scale) and scale > 0):
        raise MeshError(f"{name}: scale must be a positive number, got {scale}")
    factor = UNITS[units] * scale
    solid = None
    plain = _plain_stl(p, name)
    if plain is not None:  # a plain STL: it is a closed outward-facing volume as it stands?
        transform = placement_transform(plain[0], factor, rotate_deg)
        vertices = plain[0] @ transform[:, :3].T + transform[:, 3]
        faces = plain[1]
        solid = closed_manifold(vertices, faces)
    if solid is None:  # anything else goes through trimesh's repair
        mesh = _repair(read_mesh(p, name), name)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        transform = placement_transform(mesh.vertices, factor, rotate_deg)
        vertices = np.asarray(mesh.vertices, dtype=float) @ transform[:, :3].T + transform[:, 3]
    # a rotation/scale (det > 0) keeps the winding; nothing here mirrors
    warnings: list[str] = []
    ext = vertices.max(axis=0) - vertices.min(axis=0)
    diagonal = float(np.linalg.norm(ext))
    if units == "mm" and diagonal < INCH_HINT_DIAGONAL:
        warnings.append(
            f"{name}: the part is only {ext[0]:.3g} x {ext[1]:.3g} x {ext[2]:.3g} mm — it looks "
            f"like it was modelled in inches; pass --units inch (x25.4)")
    if machine is not None:
        radius = float(np.max(np.hypot(vertices[:, 0], vertices[:, 1])))
        if radius > machine.platform_radius:
            fit = math.floor(factor / UNITS[units] * machine.platform_radius / radius * 100) / 100
            raise MeshError(
                f"{name}: part does not fit the platform: it needs radius {radius:.1f} mm, "
                f"the platform has {machine.platform_radius:g} mm (scale it by <= {fit:.2f})")
        height = float(ext[2])
        if height > machine.max_z:
            raise MeshError(f"{name}: part is too tall: {height:.1f} mm, "
                            f"the machine reaches {machine.max_z:g} mm")
    return Part(vertices, faces, transform, str(path), tuple(warnings), solid)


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

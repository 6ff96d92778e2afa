"""Rigid objects: a surface mesh in the object frame O plus exact mass properties; reading mesh files."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh


@dataclass(frozen=True)
class RigidObject:
    """A rigid body: its surface and its mass properties, given, not derived from the mesh.

    The mass and inertia need not be those of the mesh at one uniform density: a shape of
    :mod:`fliptosee.geometry.shapes` sums parts of different densities (a dense hammer head,
    a filled cup), so its centre of mass need not be the volume centroid.  Polycubes and
    YCB scans are uniform (:func:`rigid_object_from_mesh`).

    Attributes:
        name: stable identifier (e.g. ``"b7_0012"`` or ``"003_cracker_box"``).
        mesh_O: surface mesh, vertices in frame O (metres).  Frame O has its
            origin at the centre of mass, so ``p_OScm = 0``.
        mass: kg.
        I_SScm_O: (3, 3) rotational inertia about the centre of mass, in O (kg m^2).
    """

    name: str
    mesh_O: trimesh.Trimesh
    mass: float
    I_SScm_O: np.ndarray

    def hull_vertices_O(self) -> np.ndarray:
        """(H, 3) vertices of the convex hull in O: the only points that can touch a flat table."""
        return np.asarray(self.mesh_O.convex_hull.vertices)

    def contact_points_O(self, max_points: int) -> np.ndarray:
        """(<= max_points, 3) hull vertices that stand in for the hull in table contact.

        Polycube hulls have few vertices and are kept whole.  Scanned meshes have
        thousands; farthest-point sampling keeps the extreme ones, so the support
        polygon of every large face survives while the contact count stays small.
        Deterministic: sampling starts at the vertex farthest from the centre of mass.
        """
        hull = self.hull_vertices_O()
        if len(hull) <= max_points:
            return hull
        chosen = [int(np.argmax(np.linalg.norm(hull, axis=1)))]
        dist = np.linalg.norm(hull - hull[chosen[0]], axis=1)
        for _ in range(max_points - 1):
            chosen.append(int(np.argmax(dist)))
            dist = np.minimum(dist, np.linalg.norm(hull - hull[chosen[-1]], axis=1))
        return hull[np.sort(chosen)]

    @property
    def scale(self) -> float:
        """Radius (m) of the smallest origin-centred sphere that holds the mesh."""
        return float(np.linalg.norm(self.mesh_O.vertices, axis=1).max())


def rigid_object_from_mesh(mesh: trimesh.Trimesh, density: float, name: str) -> RigidObject:
    """Make a :class:`RigidObject` from a closed mesh, re-centred on its centre of mass.

    Raises:
        ValueError: if the mesh is empty, not watertight, or has non-positive volume.
    """
    if mesh is None or len(mesh.faces) == 0:
        raise ValueError(f"{name}: mesh is empty")
    if not mesh.is_watertight:
        raise ValueError(f"{name}: mesh is not watertight, so its volume and inertia are undefined")
    if density <= 0:
        raise ValueError(f"{name}: density must be positive, got {density}")
    mesh = mesh.copy()
    if mesh.volume < 0:
        mesh.invert()
    if mesh.volume <= 0:
        raise ValueError(f"{name}: mesh has zero volume")
    mesh.density = density
    com = mesh.center_mass.copy()
    mesh.apply_translation(-com)
    return RigidObject(name=name, mesh_O=mesh, mass=float(mesh.mass),
                       I_SScm_O=np.asarray(mesh.moment_inertia, dtype=float).copy())


# Mesh files a user may give as an object (trimesh reads them; GLB scenes are merged into one mesh).
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb")
# The sizes (m, largest bounding-box extent after scaling) a mesh file may have: the RG6 opens
# 16 cm and the camera sees about 50 cm, so anything outside 1 cm-1 m is a unit mistake (a
# millimetre mesh read as metres is 1000 times too large).
MESH_SIZE_RANGE = (0.01, 1.0)


class HullMassWarning(UserWarning):
    """A mesh file is not a closed surface: its mass properties are those of its convex hull."""


def is_mesh_path(name: str) -> bool:
    """Whether an object name is a mesh file: it ends in one of :data:`MESH_SUFFIXES`."""
    return Path(name).suffix.lower() in MESH_SUFFIXES


def read_mesh(path: str | Path) -> trimesh.Trimesh:
    """The triangles of a mesh file, as stored (units and frame untouched), cleaned.

    Geometry only (texture and normals are dropped); coincident vertices are merged (OBJ
    files split them at UV seams, STL files store each triangle on its own), degenerate and
    duplicate faces are dropped.

    Returns:
        Mesh with (V, 3) float vertices and (F, 3) int faces, F > 0.
    Raises:
        FileNotFoundError: no such file.  ValueError: naming the file: a folder, a format
            trimesh cannot parse, or no triangles.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if not path.is_file():
        raise ValueError(f"{path}: not a mesh file (a directory)")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:   # trimesh's parsers raise anything on a malformed file
        raise ValueError(f"{path}: unreadable {path.suffix.lower()} mesh ({type(exc).__name__}: {exc})") from None
    faces = getattr(loaded, "faces", None)
    if faces is None or len(faces) == 0:
        raise ValueError(f"{path}: no triangles (an empty or unreadable {path.suffix.lower()} file)")
    loaded.merge_vertices(merge_tex=True, merge_norm=True)
    mesh = trimesh.Trimesh(vertices=loaded.vertices, faces=loaded.faces, process=False)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise ValueError(f"{path}: no triangles with area (every face is degenerate)")
    return mesh


def mesh_file_object(path: str | Path, scale: float = 1.0, density: float = 500.0) -> RigidObject:
    """A user's mesh file as a :class:`RigidObject` of uniform ``density`` (kg/m^3).

    The file's units times ``scale`` must be metres (0.001 for a millimetre mesh); frame O is
    the file's frame translated to the centre of mass (no rotation); the name is the file's
    name (``mug.obj``), which no embedded block or YCB id has.  A closed, consistently wound
    surface gives its own centre of mass and inertia; any other (an open scan, a triangle
    soup) gives those of its convex hull, with a :class:`HullMassWarning`, and keeps its
    triangles for rendering (contact uses the hull anyway).

    Raises:
        FileNotFoundError, ValueError: as :func:`read_mesh`; and naming the file: non-finite
            vertices, no volume (flat or collinear points), or a size outside
            :data:`MESH_SIZE_RANGE` after scaling.
    """
    path = Path(path)
    if not (np.isfinite(scale) and scale > 0 and density > 0):
        raise ValueError(f"{path}: scale and density must be positive, got {scale!r} and {density!r}")
    mesh = read_mesh(path)
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError(f"{path}: has non-finite vertex coordinates")
    mesh.apply_scale(scale)
    size = float(np.ptp(mesh.vertices, axis=0).max())
    lo, hi = MESH_SIZE_RANGE
    if not lo <= size <= hi:
        raise ValueError(f"{path}: {size:.4g} m across after scaling by {scale:g}, outside {lo:g}-{hi:g} m "
                         f"(units must be metres: a millimetre mesh needs scale 0.001, station.mesh_scale)")
    centred = mesh.vertices - mesh.vertices.mean(axis=0)
    if np.linalg.matrix_rank(centred, tol=1e-6 * size) < 3:
        raise ValueError(f"{path}: no volume (its {len(mesh.vertices)} vertices are flat or collinear)")
    if mesh.is_watertight and mesh.is_winding_consistent:
        return rigid_object_from_mesh(mesh, density, path.name)
    warnings.warn(f"{path}: not a closed surface ({'open' if not mesh.is_watertight else 'inconsistently wound'}), "
                  f"so its centre of mass and inertia are those of its convex hull", HullMassWarning, stacklevel=2)
    hull = mesh.convex_hull
    solid = rigid_object_from_mesh(hull, density, path.name)   # re-centred on the hull's centre of mass
    mesh.apply_translation(-hull.center_mass)
    return RigidObject(name=path.name, mesh_O=mesh, mass=solid.mass, I_SScm_O=solid.I_SScm_O)

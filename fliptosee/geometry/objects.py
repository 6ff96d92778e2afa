"""Rigid objects: a surface mesh in the object frame O plus exact mass properties."""

from __future__ import annotations

from dataclasses import dataclass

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

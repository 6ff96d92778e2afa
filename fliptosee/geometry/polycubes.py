"""Polycubes: random generation, canonical form up to rotation and translation, splits.

A polycube is an (V, 3) integer array of voxel coordinates, face-connected.
Its object frame O is the voxel lattice scaled by the edge length and shifted
so that the centre of mass (uniform density) is the origin.
"""

from __future__ import annotations

import numpy as np
import trimesh

from fliptosee.geometry.objects import RigidObject
from fliptosee.geometry.rotations import proper_cube_rotations

_FACE_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
_ROTATIONS = proper_cube_rotations()


def canonical_form(voxels: np.ndarray) -> tuple[tuple[int, int, int], ...]:
    """Canonical key of a polycube, invariant to the 24 proper rotations and translation.

    Args:
        voxels: (V, 3) integer voxel coordinates.
    Returns:
        The lexicographically smallest sorted tuple of voxel coordinates over all
        rotations, each translated so its minimum corner is the origin.
    """
    voxels = np.asarray(voxels, dtype=int)
    best = None
    for R in _ROTATIONS:
        v = voxels @ R.T
        v = v - v.min(axis=0)
        key = tuple(sorted(map(tuple, v.tolist())))
        if best is None or key < best:
            best = key
    return best


def grow_polycube(n_voxels: int, rng: np.random.Generator) -> np.ndarray:
    """Grow a random polycube from one cube by attaching cubes to exposed faces.

    Each step picks uniformly among all (voxel, face) pairs whose neighbour is empty.

    Returns:
        (n_voxels, 3) integer coordinates in growth order.
    """
    if n_voxels < 1:
        raise ValueError(f"n_voxels must be >= 1, got {n_voxels}")
    voxels = [(0, 0, 0)]
    occupied = {voxels[0]}
    while len(voxels) < n_voxels:
        exposed = [tuple(np.add(v, d)) for v in voxels for d in _FACE_DIRS.tolist()
                   if tuple(np.add(v, d)) not in occupied]
        pick = exposed[rng.integers(len(exposed))]
        voxels.append(pick)
        occupied.add(pick)
    return np.array(voxels, dtype=int)


def unique_polycubes(n_voxels: int, count: int, rng: np.random.Generator,
                     max_tries: int = 200_000) -> list[np.ndarray]:
    """``count`` distinct polycubes of ``n_voxels`` voxels, each in canonical form.

    Raises:
        RuntimeError: if ``count`` distinct shapes are not found in ``max_tries`` growths.
    """
    seen: set = set()
    shapes: list[np.ndarray] = []
    for _ in range(max_tries):
        key = canonical_form(grow_polycube(n_voxels, rng))
        if key not in seen:
            seen.add(key)
            shapes.append(np.array(key, dtype=int))
            if len(shapes) == count:
                return shapes
    raise RuntimeError(f"found only {len(shapes)} distinct {n_voxels}-voxel polycubes "
                       f"in {max_tries} growths (asked for {count})")


def split_counts(count: int, fractions: tuple[float, float, float]) -> tuple[int, int, int]:
    """Integer (train, val, test) sizes for ``count`` items; train absorbs rounding."""
    n_val = int(round(count * fractions[1]))
    # Rounding val and test up together can overshoot count (e.g. 3 at 0/.5/.5); never let train go negative.
    n_test = min(int(round(count * fractions[2])), count - n_val)
    return count - n_val - n_test, n_val, n_test


def voxel_surface_mesh(voxels: np.ndarray, edge: float) -> trimesh.Trimesh:
    """Closed surface of the voxel union: every voxel face whose neighbour is empty.

    Coplanar faces are kept as separate quads (two triangles each); the mesh is
    closed but may have non-manifold edges where voxels touch along an edge only.
    """
    occupied = set(map(tuple, np.asarray(voxels).tolist()))
    verts, faces = [], []
    for v in occupied:
        for d in _FACE_DIRS:
            if tuple(np.add(v, d)) in occupied:
                continue
            # Cyclic (u, w) axes give u x w = +axis, so the quad is counter-clockwise seen
            # from outside; swapping them flips it for the -axis face.  No repair pass is
            # needed (and trimesh's fix_normals can invert meshes with non-manifold edges).
            axis = int(np.argmax(np.abs(d)))
            u_ax, w_ax = (axis + 1) % 3, (axis + 2) % 3
            if d[axis] < 0:
                u_ax, w_ax = w_ax, u_ax
            base = np.array(v, dtype=float) + (d > 0)
            corners = []
            for du, dw in ((0, 0), (1, 0), (1, 1), (0, 1)):
                c = base.copy()
                c[u_ax] += du
                c[w_ax] += dw
                corners.append(c)
            k = len(verts)
            verts.extend(corners)
            faces.extend([[k, k + 1, k + 2], [k, k + 2, k + 3]])
    mesh = trimesh.Trimesh(np.array(verts) * edge, np.array(faces), process=True)
    if not mesh.volume > 0:
        raise RuntimeError("voxel surface came out inside-out (a winding bug)")
    return mesh


def polycube_object(voxels: np.ndarray, edge: float, density: float, name: str) -> RigidObject:
    """Rigid object for a polycube with exact (analytic) mass properties.

    Args:
        voxels: (V, 3) integer coordinates.  edge: voxel edge length (m).  density: kg/m^3.
    """
    voxels = np.asarray(voxels, dtype=float)
    if voxels.ndim != 2 or voxels.shape[1] != 3 or len(voxels) == 0:
        raise ValueError(f"{name}: voxels must be a non-empty (V, 3) array, got shape {voxels.shape}")
    centres = (voxels + 0.5) * edge
    com = centres.mean(axis=0)
    m_voxel = density * edge**3
    r = centres - com
    # Each voxel: solid-cube inertia m a^2 / 6 plus the parallel-axis term.
    I = m_voxel * (np.sum(r * r) * np.eye(3) - r.T @ r) + len(voxels) * m_voxel * edge**2 / 6.0 * np.eye(3)
    mesh = voxel_surface_mesh(voxels.astype(int), edge)
    mesh.apply_translation(-com)
    return RigidObject(name=name, mesh_O=mesh, mass=float(len(voxels) * m_voxel), I_SScm_O=I)

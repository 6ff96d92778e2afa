"""PyBullet's random objects: ``pybullet_data/random_urdfs/000..999``, read as closed convex pieces.

Each object is ``<pybullet_data>/random_urdfs/<kkk>/<kkk>.obj``, a V-HACD convex
decomposition in file units; :func:`random_urdf_path` is the one place that finds it,
without importing pybullet.  :func:`load_random_urdf` parses the OBJ itself (one piece per
``o`` group) and returns the pieces with a digest of the file, so a spec can tell when
the file under it has changed.
"""

from __future__ import annotations

import hashlib
import importlib.util
from pathlib import Path

import numpy as np
import trimesh

RANDOM_URDF_COUNT = 1000   # pybullet_data/random_urdfs/000..999


def random_urdfs_dir() -> Path:
    """``<pybullet_data>/random_urdfs``, found without importing pybullet.

    Raises:
        FileNotFoundError: if pybullet_data (the ``pybullet`` package) is not installed.
    """
    found = importlib.util.find_spec("pybullet_data")
    root = Path(list(found.submodule_search_locations)[0]) / "random_urdfs" if found else None
    if root is None or not root.is_dir():
        raise FileNotFoundError("the random_urdf family needs pybullet_data/random_urdfs: "
                                "pip install pybullet (in fliptosee's [test] extra)")
    return root


def random_urdf_path(index: int) -> Path:
    """``<pybullet_data>/random_urdfs/<kkk>/<kkk>.obj`` of random object ``index`` (0-999)."""
    return random_urdfs_dir() / f"{index:03d}" / f"{index:03d}.obj"


def load_random_urdf(index: int) -> tuple[list[trimesh.Trimesh], str]:
    """The convex pieces (one per OBJ ``o`` group, file units) of random object ``index``, and
    16 hex digits of the file's SHA-256.

    The files are convex decompositions (``o convex_k`` groups): every piece is closed and
    convex (but for 4 pieces of 297.obj and 602.obj); the pieces touch and, by a 20 000-point
    Monte Carlo probe of all 999 good files, overlap by at most 2.9 % of their volume (0.34 %
    at the 95th percentile).  An overlap counts twice in the mass: a valid rigid body with a
    denser seam.

    Raises:
        ValueError: naming the file, if a vertex is not finite, a face is not a triangle,
            or a piece is not closed with positive volume (only 168.obj, all NaN, fails).
    """
    path = random_urdf_path(index)
    data = path.read_bytes()
    verts, pieces = [], []
    for line in data.decode().splitlines():
        tok = line.split()
        if tok and tok[0] == "v":
            verts.append([float(x) for x in tok[1:4]])
        elif tok and tok[0] == "o":
            pieces.append([])
        elif tok and tok[0] == "f":
            if len(tok) != 4:
                raise ValueError(f"{path}: a face with {len(tok) - 1} corners (triangles only)")
            if not pieces:
                pieces.append([])
            pieces[-1].append([int(x.split("/")[0]) - 1 for x in tok[1:]])
    verts = np.array(verts, dtype=float)
    if not np.isfinite(verts).all():
        raise ValueError(f"{path}: vertices are not finite")
    meshes = []
    for faces in filter(None, pieces):
        used, local = np.unique(np.array(faces), return_inverse=True)
        mesh = trimesh.Trimesh(verts[used], local.reshape(-1, 3), process=False)
        if not (mesh.is_watertight and mesh.volume > 0):
            raise ValueError(f"{path}: a piece of {len(faces)} faces is not closed with positive volume")
        meshes.append(mesh)
    return meshes, hashlib.sha256(data).hexdigest()[:16]

"""YCB objects: find the Google-16k scans, load one as a closed mesh, make a RigidObject.

Each object is ``<root>/<ycb_id>/textured.obj`` or, as the YCB download unpacks,
``<root>/<ycb_id>/google_16k/textured.obj`` (16,384 triangles, metres, in the scan's
own frame: not centred, not gravity-aligned); :func:`mesh_file` is the one place that
finds it.  ``root`` is an argument or the ``FLIPTOSEE_YCB_DIR`` environment variable.
Meshes are read in place and never copied into the repository.

As stored, the OBJ vertices are split at UV seams, so no file is watertight as
loaded.  After merging coincident vertices 58 of the 78 are watertight; the other
20 carry a few degenerate two-face slivers glued on by non-manifold edges.
:func:`load_ycb_mesh` removes those and returns a watertight, outward-oriented
surface for all 78.  Beside it, ``textured_vhacd.stl`` (where the download ships it) is a
V-HACD convex decomposition, 35-157 pieces: :func:`ycb_convex_pieces_O` gives it in O, for the
station's gripper contact (a bowl's rim can be pinched, where its hull would be solid).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import trimesh

from fliptosee.geometry.objects import RigidObject, read_mesh, rigid_object_from_mesh

YCB_DIR_ENV = "FLIPTOSEE_YCB_DIR"
MESH_FILENAME = "textured.obj"
DECOMPOSITION_FILENAME = "textured_vhacd.stl"   # beside the mesh, in either layout
# Pieces of the decomposition thinner than this (m) are left out: V-HACD leaves slivers 0.01-0.1 mm
# thick (10-19 of the bowl's, the plate's, the cups' 70-74 pieces), which enclose nothing.
SLIVER_THICKNESS = 1e-3
# Where a mesh may sit under <root>/<ycb_id>/, in the order tried: ours (../shared/ycb),
# then the layout of the YCB google_16k download.
MESH_LAYOUTS = (MESH_FILENAME, f"google_16k/{MESH_FILENAME}")
LAYOUT_HINT = " or ".join(f"<ycb_id>/{rel}" for rel in MESH_LAYOUTS)
# A YCB id: three digits, an optional variant letter, then the name ("004_sugar_box", "065-a_cups").
YCB_ID = re.compile(r"\d{3}(-[a-z])?_[a-z0-9_]+")

# A body survives if it has at least this fraction of the largest body's faces.
# Slivers are 1 face each after de-duplication (< 1e-4 of the largest body), while
# the real extra bodies in the set hold 13% (028_skillet_lid knob) and 36%
# (022_windex_bottle spray head); 1% separates the two groups by two orders of magnitude.
MIN_BODY_FACE_FRACTION = 0.01

# Uniform density in kg/m^3.  Published YCB masses over these mesh volumes give
# apparent densities from about 190 (003_cracker_box: 411 g / 2.17 L, a hollow
# carton) to about 1100 (005_tomato_soup_can: 349 g / 0.32 L); 500 sits between
# them.  With uniform density the centre of mass, the stable poses and the
# inertia-to-mass ratio do not depend on the value; only mass and forces scale.
DEFAULT_DENSITY = 500.0


def resolve_ycb_dir(path: str | Path | None = None) -> Path:
    """The YCB root folder: ``path`` if given, else ``$FLIPTOSEE_YCB_DIR``.

    Raises:
        FileNotFoundError: if neither is set, or the chosen folder does not exist.
    """
    if path is None:
        env = os.environ.get(YCB_DIR_ENV)
        if not env:
            raise FileNotFoundError(
                f"YCB meshes not found: no path was given and {YCB_DIR_ENV} is not set; "
                f"set {YCB_DIR_ENV} to the folder holding {LAYOUT_HINT}")
        root, source = Path(env), f"{YCB_DIR_ENV}={env!r}"
    else:
        root, source = Path(path), f"argument {str(path)!r}"
    if not root.is_dir():
        raise FileNotFoundError(
            f"YCB meshes not found: {root} (from {source}) is not a directory; "
            f"pass a path or set {YCB_DIR_ENV} to the folder holding {LAYOUT_HINT}")
    return root


def list_ycb_ids(root: str | Path | None = None) -> list[str]:
    """Sorted ids (e.g. ``"003_cracker_box"``) of the sub-folders of ``root`` that hold a mesh.

    Raises:
        FileNotFoundError: if the folder is missing (see :func:`resolve_ycb_dir`) or no
            sub-folder holds a mesh in a known layout (:data:`MESH_LAYOUTS`).
    """
    root = resolve_ycb_dir(root)
    folders = [p for p in root.iterdir() if p.is_dir()]
    ids = sorted(p.name for p in folders if _find_mesh(p) is not None)
    if not ids:
        raise FileNotFoundError(
            f"no YCB meshes in {root}: none of its {len(folders)} sub-folders is laid out as "
            f"{LAYOUT_HINT}")
    return ids


def mesh_file(ycb_id: str, root: str | Path | None = None) -> Path:
    """The mesh file of one YCB id: the first of :data:`MESH_LAYOUTS` under ``<root>/<ycb_id>/``.

    Raises:
        FileNotFoundError: if the folder (see :func:`resolve_ycb_dir`) or the id is missing.
    """
    root = resolve_ycb_dir(root)
    path = _find_mesh(root / ycb_id)
    if path is None:
        available = list_ycb_ids(root)
        raise FileNotFoundError(
            f"unknown YCB id {ycb_id!r}: no {' or '.join(str(root / ycb_id / rel) for rel in MESH_LAYOUTS)}; "
            f"{len(available)} ids available, e.g. {', '.join(available[:5])}")
    return path


def _find_mesh(folder: Path) -> Path | None:
    """The mesh of one id folder in the first layout that has it; None if none does."""
    for rel in MESH_LAYOUTS:
        if (folder / rel).is_file():
            return folder / rel
    return None


def load_ycb_mesh(ycb_id: str, root: str | Path | None = None,
                  min_body_fraction: float = MIN_BODY_FACE_FRACTION) -> trimesh.Trimesh:
    """Load one YCB scan as a watertight, outward-oriented surface (metres, scan frame).

    Steps: read the cleaned triangles (:func:`fliptosee.geometry.objects.read_mesh`: geometry
    only, coincident vertices merged, degenerate and duplicate faces dropped), split them
    into edge-connected bodies, and keep every body with at least ``min_body_fraction`` of
    the largest body's faces, each turned to enclose positive volume.  Kept bodies are disjoint in this
    set (022_windex_bottle: bottle plus spray head, 2 cm gap; 028_skillet_lid: lid
    plus knob), so together they are one rigid object with well-defined mass
    properties.  ``min_body_fraction=1.0`` keeps only the largest body.

    Args:
        ycb_id: folder name under ``root``, e.g. ``"003_cracker_box"``.
        root: YCB folder; see :func:`resolve_ycb_dir`.
        min_body_fraction: in (0, 1]; smaller bodies are dropped as scan debris.
    Returns:
        Mesh with (V, 3) float vertices in metres and (F, 3) int faces.
    Raises:
        FileNotFoundError: if the folder or the id is missing.
        ValueError: if ``min_body_fraction`` is out of range, the file is unreadable or holds
            no triangles (:func:`~fliptosee.geometry.objects.read_mesh`), or the kept bodies do not
            form a closed, consistently wound surface.
    """
    if not 0 < min_body_fraction <= 1:
        raise ValueError(f"min_body_fraction must be in (0, 1], got {min_body_fraction}")
    mesh = read_mesh(mesh_file(ycb_id, root))
    bodies = mesh.split(only_watertight=False)
    largest = max(len(b.faces) for b in bodies)
    kept = [b for b in bodies if len(b.faces) >= min_body_fraction * largest]
    for body in kept:
        if not (body.is_watertight and body.is_winding_consistent):
            raise ValueError(f"{ycb_id}: a body of {len(body.faces)} faces is not a closed, "
                             f"consistently wound surface after removing slivers")
        if body.volume < 0:
            body.invert()
    return trimesh.util.concatenate(kept)


def ycb_object(ycb_id: str, root: str | Path | None = None,
               density: float = DEFAULT_DENSITY) -> RigidObject:
    """The YCB object as a :class:`RigidObject` of uniform ``density`` (kg/m^3).

    Frame O is the scan frame translated to the centre of mass (no rotation).
    See :data:`DEFAULT_DENSITY` for why 500 kg/m^3.

    Raises:
        FileNotFoundError, ValueError: as :func:`load_ycb_mesh`.
    """
    return rigid_object_from_mesh(load_ycb_mesh(ycb_id, root), density=density, name=ycb_id)


def ycb_convex_pieces_O(ycb_id: str, root: str | Path | None = None) -> list[np.ndarray]:
    """The convex decomposition shipped beside one scan (:data:`DECOMPOSITION_FILENAME`), each
    piece's (n, 3) vertices in O (the scan frame moved to the centre of mass, as
    :func:`ycb_object` makes it); [] where none ships.  Flat pieces (fewer than 4 points, or
    thinner than :data:`SLIVER_THICKNESS`) are left out.

    Raises:
        FileNotFoundError, ValueError: as :func:`load_ycb_mesh`, or a decomposition file
            trimesh cannot read (naming it).
    """
    path = mesh_file(ycb_id, root).with_name(DECOMPOSITION_FILENAME)
    if not path.is_file():
        return []
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:   # trimesh raises what its parsers raise
        raise ValueError(f"{path}: not a readable mesh ({type(exc).__name__}: {exc})") from exc
    if len(getattr(mesh, "faces", ())) == 0:
        raise ValueError(f"{path}: not a readable mesh (no triangles)")
    pieces = mesh.split(only_watertight=False)
    com = load_ycb_mesh(ycb_id, root).center_mass   # independent of the density
    out = []
    for piece in pieces:
        v = np.asarray(piece.vertices, float) - com
        if len(v) >= 4 and piece_thickness(v) >= SLIVER_THICKNESS:
            out.append(v)
    return out


def thin_axis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least principal axis (3,) of points (n, 3), and each point's coordinate along it (n,),
    from their mean (m)."""
    centred = points - points.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][-1]
    return axis, centred @ axis


def piece_thickness(points: np.ndarray) -> float:
    """The extent (m) of points (n, 3) along their least principal axis."""
    return float(np.ptp(thin_axis(points)[1]))

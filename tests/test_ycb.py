"""Tests for fliptosee.geometry.ycb.

Tests on real scans skip unless the YCB folder resolves (argument-free, i.e. via
FLIPTOSEE_YCB_DIR); the rest build small fake roots in tmp_path.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fliptosee.geometry.objects import rigid_object_from_mesh
from fliptosee.geometry.ycb import (
    DECOMPOSITION_FILENAME, DEFAULT_DENSITY, MESH_FILENAME, YCB_DIR_ENV, list_ycb_ids, load_ycb_mesh, mesh_file,
    resolve_ycb_dir, ycb_convex_pieces_O, ycb_object)

# Sorted bounding-box extents (m) from /work/shared/ycb/SOURCES.md.
SOURCES_EXTENTS = {
    "003_cracker_box": (0.213, 0.164, 0.072),     # watertight after vertex merge
    "005_tomato_soup_can": (0.102, 0.068, 0.068),  # slivers only
    "022_windex_bottle": (0.270, 0.095, 0.083),    # slivers plus a real second body
}
# The table has 3 decimals and sits up to 0.55 mm from the files' own extents
# (not always round-to-nearest), so 1 mm.
EXTENT_ATOL = 1e-3
# COM after re-centring is zero up to float64 round-off on ~0.1 m coordinates
# (~1e-16 m); a nanometre leaves ample room.
COM_ATOL = 1e-9


@pytest.fixture(scope="module")
def ycb_objects(ycb_root):
    return {ycb_id: ycb_object(ycb_id, ycb_root) for ycb_id in SOURCES_EXTENTS}


def _write_triangle_soup(path: Path, triangles: np.ndarray) -> None:
    """Write (T, 3, 3) triangles as an OBJ with unshared vertices, like UV-seam splits."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in triangles.reshape(-1, 3)]
    lines += [f"f {3 * t + 1} {3 * t + 2} {3 * t + 3}" for t in range(len(triangles))]
    path.write_text("\n".join(lines) + "\n")


def _fake_root(tmp_path: Path) -> Path:
    """Root with ids ``a`` (two boxes, the second inside-out, plus a stray triangle) and ``c``."""
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    inverted = box.copy()
    inverted.invert()
    inverted.apply_translation((1.0, 0.0, 0.0))
    stray = np.array([[[0.0, 0.0, 2.0], [0.1, 0.0, 2.0], [0.0, 0.1, 2.0]]])
    soup = np.concatenate([box.triangles, inverted.triangles, stray])
    _write_triangle_soup(tmp_path / "a" / MESH_FILENAME, soup)
    _write_triangle_soup(tmp_path / "c" / MESH_FILENAME, box.triangles)
    (tmp_path / "b").mkdir()  # no mesh: not an id
    (tmp_path / "notes.txt").write_text("not an object")
    return tmp_path


def test_import_needs_neither_torch_nor_pydrake():
    code = ("import sys, fliptosee.geometry.ycb; "
            "print(sorted(m for m in ('torch', 'pydrake') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "[]"


def test_resolve_unset_env_names_the_variable(monkeypatch):
    monkeypatch.delenv(YCB_DIR_ENV, raising=False)
    with pytest.raises(FileNotFoundError, match=YCB_DIR_ENV):
        resolve_ycb_dir()


def test_resolve_missing_dir_names_variable_and_path(monkeypatch, tmp_path):
    missing = tmp_path / "nowhere"
    monkeypatch.setenv(YCB_DIR_ENV, str(missing))
    with pytest.raises(FileNotFoundError, match=YCB_DIR_ENV) as err:
        resolve_ycb_dir()
    assert str(missing) in str(err.value)
    with pytest.raises(FileNotFoundError, match="argument"):
        resolve_ycb_dir(missing)


def test_argument_overrides_env(monkeypatch, tmp_path):
    monkeypatch.setenv(YCB_DIR_ENV, str(tmp_path / "nowhere"))
    assert resolve_ycb_dir(str(tmp_path)) == tmp_path


def test_list_ids_only_folders_with_a_mesh(tmp_path):
    assert list_ycb_ids(_fake_root(tmp_path)) == ["a", "c"]


def test_google_16k_layout_is_found(tmp_path):
    """The YCB download's layout (<id>/google_16k/textured.obj) beside ours (<id>/textured.obj)."""
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    _write_triangle_soup(tmp_path / "g" / "google_16k" / MESH_FILENAME, box.triangles)
    _write_triangle_soup(tmp_path / "c" / MESH_FILENAME, box.triangles)
    _write_triangle_soup(tmp_path / "both" / MESH_FILENAME, box.triangles)
    _write_triangle_soup(tmp_path / "both" / "google_16k" / MESH_FILENAME, box.triangles[:4])
    (tmp_path / "p" / "poisson").mkdir(parents=True)  # another scan type of the download: no mesh
    (tmp_path / "p" / "poisson" / MESH_FILENAME).write_text("v 0 0 0\n")
    assert list_ycb_ids(tmp_path) == ["both", "c", "g"]
    assert mesh_file("g", tmp_path) == tmp_path / "g" / "google_16k" / MESH_FILENAME
    assert mesh_file("both", tmp_path) == tmp_path / "both" / MESH_FILENAME  # ours first
    assert load_ycb_mesh("g", tmp_path).volume == pytest.approx(0.1 * 0.2 * 0.3, rel=1e-9)  # round-off
    with pytest.raises(FileNotFoundError, match=r"'p'.*3 ids available"):
        mesh_file("p", tmp_path)


@pytest.mark.parametrize("layout", ["empty", "other files", "poisson only"])
def test_no_mesh_in_any_layout_names_folder_and_layouts(tmp_path, layout):
    root = tmp_path / "ycb"
    root.mkdir()
    if layout == "other files":
        (root / "003_cracker_box").mkdir()
        (root / "003_cracker_box" / "nontextured.ply").write_text("ply\n")
        (root / "textured.obj").write_text("v 0 0 0\n")  # one object's folder, not a root
    elif layout == "poisson only":
        (root / "003_cracker_box" / "poisson").mkdir(parents=True)
        (root / "003_cracker_box" / "poisson" / MESH_FILENAME).write_text("v 0 0 0\n")
    with pytest.raises(FileNotFoundError) as err:
        list_ycb_ids(root)
    message = str(err.value)
    assert f"no YCB meshes in {root}:" in message
    assert "<ycb_id>/textured.obj or <ycb_id>/google_16k/textured.obj" in message
    with pytest.raises(FileNotFoundError, match="no YCB meshes in"):  # an id lookup says the same
        mesh_file("003_cracker_box", root)


def test_unknown_id_lists_available(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"'zz'.*2 ids available, e\.g\. a, c"):
        load_ycb_mesh("zz", _fake_root(tmp_path))


def test_fake_mesh_merged_oriented_and_stray_dropped(tmp_path):
    root = _fake_root(tmp_path)
    # The stray triangle is 1/12 of a box's faces, so 0.5 drops it; each box is 0.006 m^3.
    mesh = load_ycb_mesh("a", root, min_body_fraction=0.5)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert len(mesh.split()) == 2
    assert mesh.volume == pytest.approx(2 * 0.1 * 0.2 * 0.3, rel=1e-9)  # float round-off only
    # At the default threshold the stray triangle is kept, and it is open.
    with pytest.raises(ValueError, match="not a closed"):
        load_ycb_mesh("a", root)
    with pytest.raises(ValueError, match="min_body_fraction"):
        load_ycb_mesh("a", root, min_body_fraction=0.0)


def test_rigid_object_rejects_empty_and_open_meshes():
    with pytest.raises(ValueError, match="empty"):
        rigid_object_from_mesh(trimesh.Trimesh(), DEFAULT_DENSITY, "empty")
    box = trimesh.creation.box()
    open_box = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    with pytest.raises(ValueError, match="not watertight"):
        rigid_object_from_mesh(open_box, DEFAULT_DENSITY, "open_box")


def test_raw_scan_is_open_and_rejected(ycb_root):
    raw = trimesh.load(mesh_file("005_tomato_soup_can", ycb_root), force="mesh", process=False)
    raw.merge_vertices(merge_tex=True, merge_norm=True)
    assert not raw.is_watertight  # slivers are still there: the cleaning is needed
    with pytest.raises(ValueError, match="not watertight"):
        rigid_object_from_mesh(raw, DEFAULT_DENSITY, "005_tomato_soup_can")


def test_unknown_real_id(ycb_root):
    with pytest.raises(FileNotFoundError, match="003_cracker_box"):
        load_ycb_mesh("001_chips_can", ycb_root)  # absent from the source: see SOURCES.md


@pytest.mark.parametrize("ycb_id", sorted(SOURCES_EXTENTS))
def test_ycb_object_closed_centred_and_sized(ycb_objects, ycb_id):
    obj = ycb_objects[ycb_id]
    mesh = obj.mesh_O
    assert obj.name == ycb_id
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert 0 < mesh.volume <= mesh.convex_hull.volume
    assert obj.mass == pytest.approx(DEFAULT_DENSITY * mesh.volume, rel=1e-12)
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=COM_ATOL)
    np.testing.assert_allclose(np.sort(mesh.extents)[::-1], SOURCES_EXTENTS[ycb_id],
                               atol=EXTENT_ATOL)
    assert np.all(np.linalg.eigvalsh(obj.I_SScm_O) > 0)


def test_windex_keeps_spray_head(ycb_objects, ycb_root):
    # Bottle (12,028 faces) and spray head (4,352) are disjoint scanned bodies.
    assert len(ycb_objects["022_windex_bottle"].mesh_O.split()) == 2
    bottle_only = load_ycb_mesh("022_windex_bottle", ycb_root, min_body_fraction=1.0)
    assert len(bottle_only.faces) == 12028
    assert np.sort(bottle_only.extents)[-1] == pytest.approx(0.189, abs=EXTENT_ATOL)


def test_convex_pieces_are_moved_to_the_centre_of_mass_and_flat_ones_left_out(tmp_path):
    """A box scanned 0.5 m off its frame, decomposed into its two halves and a flat sliver: the
    pieces come back in O (the box centred on its COM), the sliver left out; none ships: []."""
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    box.apply_translation((0.5, 0.0, 0.0))
    _write_triangle_soup(tmp_path / "c" / MESH_FILENAME, box.triangles)
    assert ycb_convex_pieces_O("c", tmp_path) == []
    halves = [trimesh.creation.box(extents=(0.05, 0.2, 0.3)) for _ in range(2)]
    halves[0].apply_translation((0.475, 0.0, 0.0))
    halves[1].apply_translation((0.525, 0.0, 0.0))
    sliver = trimesh.Trimesh([[0.5, 0, 0], [0.6, 0, 0], [0.5, 0.1, 0], [0.6, 0.1, 0]], [[0, 1, 2], [1, 3, 2]])
    trimesh.util.concatenate([*halves, sliver]).export(tmp_path / "c" / DECOMPOSITION_FILENAME)
    pieces = ycb_convex_pieces_O("c", tmp_path)
    assert len(pieces) == 2
    lo, hi = sorted(pieces, key=lambda v: v[:, 0].mean())
    f32 = 1e-7   # STL stores float32: ~6e-8 at 0.5 m
    np.testing.assert_allclose([lo.min(axis=0), lo.max(axis=0)], [[-0.05, -0.1, -0.15], [0.0, 0.1, 0.15]], atol=f32)
    np.testing.assert_allclose([hi.min(axis=0), hi.max(axis=0)], [[0.0, -0.1, -0.15], [0.05, 0.1, 0.15]], atol=f32)
    (tmp_path / "c" / DECOMPOSITION_FILENAME).write_text("solid nonsense\n")
    with pytest.raises(ValueError, match=rf"{DECOMPOSITION_FILENAME}: not a readable mesh"):
        ycb_convex_pieces_O("c", tmp_path)


def test_the_bowls_shipped_decomposition_fills_its_scan(ycb_root):
    """The V-HACD pieces of the bowl lie on the scan in O: their bounding box is the mesh's to 3 mm,
    and the bowl stays open (no piece covers the middle of its rim plane)."""
    obj = ycb_object("024_bowl", ycb_root)
    pieces = ycb_convex_pieces_O("024_bowl", ycb_root)
    assert 35 <= len(pieces) <= 157
    points = np.concatenate(pieces)
    np.testing.assert_allclose([points.min(axis=0), points.max(axis=0)], obj.mesh_O.bounds, atol=3e-3)
    centre = obj.mesh_O.bounds.mean(axis=0) + [0.0, 0.0, 0.2 * obj.mesh_O.extents[2]]   # inside the bowl, above its floor
    inside = [trimesh.convex.convex_hull(v).contains([centre])[0] for v in pieces]
    assert not any(inside) and trimesh.convex.convex_hull(obj.hull_vertices_O()).contains([centre])[0]

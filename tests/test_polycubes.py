"""Tests for fliptosee.geometry.polycubes: canonical form, unique generation, mass properties, splits."""

from __future__ import annotations

import numpy as np
import pytest

from fliptosee.geometry.polycubes import (
    canonical_form, grow_polycube, polycube_object, split_counts, unique_polycubes, voxel_surface_mesh)
from fliptosee.geometry.rotations import proper_cube_rotations

EDGE = 0.04
DENSITY = 1000.0
ROTATIONS = proper_cube_rotations()
FACE_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])

# Number of polycubes with n cells up to proper rotation (mirror images distinct),
# OEIS A000162: 1, 1, 2, 8, 29, 166, 1023, ...
N_POLYCUBES = {1: 1, 2: 1, 3: 2, 4: 8, 5: 29}

# Mass properties: trimesh integrates the closed surface exactly, in float64, from
# coordinates of ~0.1 m, so the two agree to round-off (~1e-16 relative); 1e-9
# relative leaves room for the ~100 summed triangle terms and stays 1e6x below
# any real discrepancy (one missing voxel changes the inertia by >10%).
MASS_RTOL = 1e-9
# COM of the re-centred mesh: round-off on 0.1 m coordinates is ~1e-17 m; 1e-12 m is ample.
COM_ATOL = 1e-12


def is_face_connected(voxels: np.ndarray) -> bool:
    cells = set(map(tuple, voxels.tolist()))
    start = next(iter(cells))
    seen, stack = {start}, [start]
    while stack:
        v = stack.pop()
        for d in FACE_DIRS:
            w = tuple(np.add(v, d).tolist())
            if w in cells and w not in seen:
                seen.add(w)
                stack.append(w)
    return len(seen) == len(cells)


def test_canonical_form_invariant_under_rotation_and_translation():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(1, 11))
        v = grow_polycube(n, rng)
        key = canonical_form(v)
        assert len(key) == n
        for R in ROTATIONS:
            shift = rng.integers(-5, 6, size=3)
            moved = v @ R.T + shift
            rng.shuffle(moved)  # voxel order must not matter either
            assert canonical_form(moved) == key


def test_canonical_form_separates_mirror_images():
    # The chiral tetracube pair: a mirror image is not a proper rotation of it.
    screw = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]])
    mirror = screw * np.array([-1, 1, 1])
    assert canonical_form(screw) != canonical_form(mirror)
    # ...while an achiral shape (L tromino) equals its mirror.
    ell = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert canonical_form(ell) == canonical_form(ell * np.array([-1, 1, 1]))


def test_canonical_form_is_a_translated_copy_of_the_shape():
    v = np.array([[5, 5, 5], [6, 5, 5], [6, 6, 5], [6, 6, 6], [7, 6, 6]])
    key = np.array(canonical_form(v))
    assert key.min(axis=0).tolist() == [0, 0, 0]
    assert any(sorted(map(tuple, (v @ R.T - (v @ R.T).min(axis=0)).tolist())) == sorted(map(tuple, key.tolist()))
               for R in ROTATIONS)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_unique_polycubes_finds_exactly_the_known_number(n):
    shapes = unique_polycubes(n, N_POLYCUBES[n], np.random.default_rng(n))
    assert len({canonical_form(s) for s in shapes}) == N_POLYCUBES[n]
    # Asking for one more than exist must fail after max_tries, having found them all
    # (2000 growths find all 29 pentacubes for this seed; ~500 are needed typically).
    with pytest.raises(RuntimeError, match=f"found only {N_POLYCUBES[n]} distinct"):
        unique_polycubes(n, N_POLYCUBES[n] + 1, np.random.default_rng(n), max_tries=2000)


@pytest.mark.parametrize("n", [7, 10])
def test_unique_polycubes_are_distinct_canonical_connected(n):
    shapes = unique_polycubes(n, 12, np.random.default_rng(42))
    assert len(shapes) == 12
    keys = [canonical_form(s) for s in shapes]
    assert len(set(keys)) == 12
    for s, key in zip(shapes, keys):
        assert s.shape == (n, 3)
        assert len(set(map(tuple, s.tolist()))) == n  # no repeated voxel
        assert tuple(map(tuple, s.tolist())) == key  # returned in canonical form
        assert is_face_connected(s)


def test_unique_polycubes_reproducible_for_a_seed():
    a = unique_polycubes(8, 6, np.random.default_rng(7))
    b = unique_polycubes(8, 6, np.random.default_rng(7))
    c = unique_polycubes(8, 6, np.random.default_rng(8))
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert [canonical_form(x) for x in a] != [canonical_form(x) for x in c]


def test_grow_polycube_rejects_empty():
    with pytest.raises(ValueError, match="n_voxels"):
        grow_polycube(0, np.random.default_rng(0))


def test_unit_cube_closed_form():
    obj = polycube_object(np.zeros((1, 3), int), EDGE, DENSITY, "cube")
    m = DENSITY * EDGE**3
    assert obj.mass == pytest.approx(m, rel=MASS_RTOL)
    np.testing.assert_allclose(obj.I_SScm_O, m * EDGE**2 / 6 * np.eye(3), rtol=MASS_RTOL, atol=0)
    np.testing.assert_allclose(obj.mesh_O.vertices.mean(axis=0), 0.0, atol=COM_ATOL)
    np.testing.assert_allclose(np.abs(obj.mesh_O.vertices), EDGE / 2, rtol=MASS_RTOL)
    assert obj.scale == pytest.approx(EDGE * np.sqrt(3) / 2, rel=MASS_RTOL)


def test_cuboid_closed_form():
    # 2x1x1 voxels = a 2a x a x a box: I = m/12 diag(b^2+c^2, ...).
    obj = polycube_object(np.array([[0, 0, 0], [1, 0, 0]]), EDGE, DENSITY, "box")
    m = 2 * DENSITY * EDGE**3
    lx, ly, lz = 2 * EDGE, EDGE, EDGE
    expected = m / 12 * np.diag([ly**2 + lz**2, lx**2 + lz**2, lx**2 + ly**2])
    assert obj.mass == pytest.approx(m, rel=MASS_RTOL)
    # atol: the zero products of inertia come out as round-off of ~1e-22 kg m^2 (I ~ 1e-6).
    np.testing.assert_allclose(obj.I_SScm_O, expected, rtol=MASS_RTOL, atol=1e-20)


@pytest.mark.parametrize("voxels", [
    [[0, 0, 0], [1, 0, 0]],                                          # 2x1x1 cuboid
    [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]],                    # straight line
    [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0, 1, 0]],         # asymmetric L
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1], [2, 1, 1]],          # chiral screw: products of inertia
], ids=["cuboid", "line", "ell", "screw"])
def test_mass_properties_match_trimesh(voxels):
    # Shapes with no two voxels meeting along an edge only, so the surface is a manifold.
    voxels = np.array(voxels)
    obj = polycube_object(voxels, EDGE, DENSITY, "shape")
    mesh = obj.mesh_O.copy()
    assert mesh.is_watertight and mesh.is_winding_consistent
    mesh.density = DENSITY
    assert mesh.volume == pytest.approx(len(voxels) * EDGE**3, rel=MASS_RTOL)
    assert obj.mass == pytest.approx(mesh.mass, rel=MASS_RTOL)
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=COM_ATOL)
    I_ref = mesh.moment_inertia
    if len(voxels) == 5 and voxels[-1].tolist() == [2, 1, 1]:
        assert np.abs(I_ref - np.diag(np.diag(I_ref))).max() > 0.05 * np.abs(I_ref).max()  # off-diagonals tested
    np.testing.assert_allclose(obj.I_SScm_O, I_ref, rtol=0, atol=MASS_RTOL * np.abs(I_ref).max())
    np.testing.assert_allclose(obj.I_SScm_O, obj.I_SScm_O.T, atol=0)


def test_inertia_rotates_with_the_voxels():
    # Invariance: rotating the lattice by a cube rotation R gives I' = R I R^T.
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1], [2, 1, 1], [0, 0, 1]])  # may be non-manifold: analytic I only
    I = polycube_object(v, EDGE, DENSITY, "a").I_SScm_O
    for R in ROTATIONS[::3]:
        I_rot = polycube_object(v @ R.T, EDGE, DENSITY, "b").I_SScm_O
        np.testing.assert_allclose(I_rot, R @ I @ R.T, rtol=0, atol=MASS_RTOL * np.abs(I).max())


def test_surface_mesh_area_counts_exposed_faces():
    # Every voxel face without a neighbour is exposed: a 4-line has 4*6 - 2*3 = 18 faces.
    mesh = voxel_surface_mesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]), EDGE)
    assert mesh.area == pytest.approx(18 * EDGE**2, rel=MASS_RTOL)


def test_polycube_object_rejects_bad_voxels():
    with pytest.raises(ValueError, match="non-empty"):
        polycube_object(np.zeros((0, 3), int), EDGE, DENSITY, "empty")
    with pytest.raises(ValueError, match="non-empty"):
        polycube_object(np.zeros((3, 2), int), EDGE, DENSITY, "flat")


@pytest.mark.parametrize("count, fractions, expected", [
    (100, (0.70, 0.15, 0.15), (70, 15, 15)),
    (400, (0.70, 0.15, 0.15), (280, 60, 60)),
    (4, (0.5, 0.25, 0.25), (2, 1, 1)),
    (3, (0.5, 0.25, 0.25), (1, 1, 1)),
    (0, (0.5, 0.25, 0.25), (0, 0, 0)),
    (7, (1.0, 0.0, 0.0), (7, 0, 0)),
])
def test_split_counts_values(count, fractions, expected):
    assert split_counts(count, fractions) == expected


def test_split_counts_invariants():
    for fractions in [(0.7, 0.15, 0.15), (0.5, 0.25, 0.25), (0.0, 0.5, 0.5), (0.2, 0.4, 0.4), (0.34, 0.33, 0.33)]:
        for count in range(0, 40):
            parts = split_counts(count, fractions)
            assert sum(parts) == count
            assert min(parts) >= 0, (count, fractions, parts)
            # Val and test round to nearest (ties: at most one less to keep train >= 0).
            assert abs(parts[1] - count * fractions[1]) <= 0.5 + 1e-9
            assert abs(parts[2] - count * fractions[2]) <= 1.0 + 1e-9


def test_voxel_surface_is_outward_for_every_shape():
    """Regression: some shapes with edge-only voxel contacts came out inside-out.

    A signed volume of exactly V a^3 means every quad is wound counter-clockwise from
    outside; 200 seeded 9-voxel shapes include many edge-only contacts.
    """
    from fliptosee.geometry.polycubes import voxel_surface_mesh

    for vox in unique_polycubes(9, 200, np.random.default_rng(7)):
        mesh = voxel_surface_mesh(vox, 0.04)
        assert mesh.volume == pytest.approx(9 * 0.04**3, rel=1e-9)

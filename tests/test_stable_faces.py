"""Tests for fliptosee.geometry.stable_faces against closed-form solid angles and margins."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from fliptosee.geometry.polycubes import polycube_object
from fliptosee.geometry.rotations import unit
from fliptosee.geometry.stable_faces import landing_probability, stable_faces

# Probabilities are sums of exact (Van Oosterom-Strackee) triangle solid angles in
# float64: each is good to ~1e-16, so 1e-9 is round-off slack, not modelling slack.
PROB_ATOL = 1e-9
# Normals, areas, margins and heights come from float64 geometry on O(1) coordinates.
GEOM_ATOL = 1e-9


def box_corners(lx, ly, lz):
    return np.array(list(itertools.product((-lx / 2, lx / 2), (-ly / 2, ly / 2), (-lz / 2, lz / 2))))


def rect_solid_angle(a, b, d):
    """Solid angle of a 2a x 2b rectangle seen from distance d above its centre."""
    return 4.0 * np.arcsin(a * b / np.sqrt((a * a + d * d) * (b * b + d * d)))


def by_normal(faces, n):
    # cos > 1 - 1e-9 is ~4e-5 rad: round-off passes, any other hull face (>= 18 deg away here) fails.
    hits = [f for f in faces if np.dot(f.normal_O, unit(n)) > 1 - 1e-9]
    assert len(hits) == 1, f"expected one face with normal {n}"
    return hits[0]


def test_unit_cube_six_faces_one_sixth():
    faces = stable_faces(box_corners(1, 1, 1), margin=1e-3)
    assert len(faces) == 6
    for f in faces:
        assert f.stable
        assert f.probability == pytest.approx(1 / 6, abs=PROB_ATOL)
        assert f.area == pytest.approx(1.0, abs=GEOM_ATOL)
        assert f.margin == pytest.approx(0.5, abs=GEOM_ATOL)
        assert f.height == pytest.approx(0.5, abs=GEOM_ATOL)
        assert np.sort(np.abs(f.normal_O)) == pytest.approx([0, 0, 1], abs=GEOM_ATOL)
    normals = np.array([f.normal_O for f in faces])
    np.testing.assert_allclose(np.sort(normals, axis=0).sum(axis=0), 0.0, atol=GEOM_ATOL)
    assert len({tuple(np.round(n).astype(int)) for n in normals}) == 6


def test_cuboid_2x1x1_closed_form():
    faces = stable_faces(box_corners(2, 1, 1), margin=1e-3)
    assert len(faces) == 6 and all(f.stable for f in faces)
    # Rolling model: no face tips, so a face's probability is its solid angle / 4 pi.
    p_end = rect_solid_angle(0.5, 0.5, 1.0) / (4 * np.pi)     # = arcsin(0.2) / pi
    p_long = rect_solid_angle(1.0, 0.5, 0.5) / (4 * np.pi)
    assert 4 * p_long + 2 * p_end == pytest.approx(1.0, abs=1e-12)  # the closed forms tile the sphere (round-off only)
    ends = [by_normal(faces, s * np.array([1.0, 0, 0])) for s in (1, -1)]
    longs = [by_normal(faces, n) for n in ([0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0])]
    for f in ends:
        assert f.probability == pytest.approx(p_end, abs=PROB_ATOL)
        assert f.area == pytest.approx(1.0, abs=GEOM_ATOL)
        assert f.margin == pytest.approx(0.5, abs=GEOM_ATOL)
    for f in longs:
        assert f.probability == pytest.approx(p_long, abs=PROB_ATOL)
        assert f.area == pytest.approx(2.0, abs=GEOM_ATOL)
        assert f.margin == pytest.approx(0.5, abs=GEOM_ATOL)
    assert min(f.probability for f in longs) > max(f.probability for f in ends)
    assert sum(f.probability for f in faces) == pytest.approx(1.0, abs=PROB_ATOL)
    # Sorted by decreasing probability: the four long faces come first.
    assert all(abs(f.normal_O[0]) < 0.5 for f in faces[:4])


def test_landing_probability_sums_matching_stable_faces():
    faces = stable_faces(box_corners(2, 1, 1), margin=1e-3)
    p_end = rect_solid_angle(0.5, 0.5, 1.0) / (4 * np.pi)
    p_long = rect_solid_angle(1.0, 0.5, 0.5) / (4 * np.pi)
    tilt = np.array([np.cos(np.radians(8)), np.sin(np.radians(8)), 0.0])   # 8 deg off +x: still the end face
    normals = np.array([[1.0, 0, 0], tilt, [0, 0, 1.0], [0, 0, -1.0], unit([1.0, 1.0, 0])])
    p = landing_probability(faces, normals, np.radians(10))
    np.testing.assert_allclose(p, [p_end, p_end, p_long, p_long, 0.0], atol=PROB_ATOL)
    # The face the body rests on now (-z) never counts; a 10 deg radius spans no two faces (90 deg apart).
    p = landing_probability(faces, normals, np.radians(10), exclude_O=np.array([0, 0, -1.0]))
    np.testing.assert_allclose(p, [p_end, p_end, p_long, 0.0, 0.0], atol=PROB_ATOL)
    # A 46 deg radius reaches both faces beside the diagonal: their probabilities add.
    assert landing_probability(faces, normals[-1:], np.radians(46))[0] == pytest.approx(p_end + p_long, abs=PROB_ATOL)
    assert landing_probability([], normals, np.radians(10)).tolist() == [0.0] * 5


def test_icosahedron_twenty_equal_faces():
    ico = trimesh.creation.icosahedron()
    faces = stable_faces(ico.vertices)
    assert len(faces) == 20
    for f in faces:
        assert f.stable
        assert f.probability == pytest.approx(1 / 20, abs=PROB_ATOL)
    np.testing.assert_allclose(sorted(f.area for f in faces), ico.area_faces, rtol=1e-9)  # same triangles, round-off


def test_polycube_object_hull_of_a_cube():
    obj = polycube_object(np.zeros((1, 3), int), 0.04, 1000.0, "cube")
    faces = stable_faces(obj.hull_vertices_O(), margin=1e-3)
    assert len(faces) == 6
    assert [f.probability for f in faces] == pytest.approx([1 / 6] * 6, abs=PROB_ATOL)
    assert all(f.margin == pytest.approx(0.02, abs=GEOM_ATOL) for f in faces)


def asymmetric_ell():
    """4-long bar with one voxel on top of its end: voxel centres' mean is (1.7, 0.7, 0.5)."""
    voxels = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0, 1, 0]])
    return polycube_object(voxels, 1.0, 1.0, "ell")  # unit voxels keep the closed forms simple


def test_asymmetric_ell_unstable_face():
    ell = asymmetric_ell()
    faces = stable_faces(ell.hull_vertices_O(), margin=1e-3)
    # Hull = prism over the 2-D hull (0,0) (4,0) (4,1) (1,2) (0,2): 5 side faces + 2 caps.
    assert len(faces) == 7
    assert sum(f.probability for f in faces) == pytest.approx(1.0, abs=PROB_ATOL)
    # The top of the raised voxel (y = 2, x in [0, 1]) lies 0.7 beyond the COM's x = 1.7:
    # the COM projects outside it, so it is unstable and gets no probability.
    top = by_normal(faces, [0, 1.0, 0])
    assert not top.stable
    assert top.margin == pytest.approx(-0.7, abs=GEOM_ATOL)
    assert top.height == pytest.approx(2 - 0.7, abs=GEOM_ATOL)
    assert top.probability == 0.0
    # The short end (x = 4, y in [0, 1]) holds the COM (y = 0.7) 0.3 from its top edge.
    end = by_normal(faces, [1.0, 0, 0])
    assert end.stable and end.margin == pytest.approx(0.3, abs=GEOM_ATOL)
    # The slanted face x + 3y = 7 (normal (1, 3)/sqrt 10) catches what tips off the top.
    slant = by_normal(faces, np.array([1.0, 3.0, 0]) / np.sqrt(10))
    assert slant.stable
    assert slant.height == pytest.approx((7 - 1.7 - 3 * 0.7) / np.sqrt(10), abs=GEOM_ATOL)
    assert slant.height < top.height
    stable = [f for f in faces if f.stable]
    assert sum(f.probability for f in stable) == pytest.approx(1.0, abs=PROB_ATOL)
    # Caps and bottom are stable; the only unstable face is the top.
    assert [f for f in faces if not f.stable] == [top]


def test_rotating_the_points_rotates_the_faces():
    # Invariance: faces of R p are R n with the same probability, area and margin.
    ell = asymmetric_ell()
    pts = ell.hull_vertices_O()
    R = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    base = stable_faces(pts)
    rotated = stable_faces(pts @ R.T)
    assert len(base) == len(rotated)
    for f in base:
        g = by_normal(rotated, R @ f.normal_O)
        assert (g.stable, g.probability, g.area, g.margin) == pytest.approx(
            (f.stable, f.probability, f.area, f.margin), abs=GEOM_ATOL)


def test_margin_threshold_decides_stability():
    # Cube margin is 0.5: a threshold above it makes every face unstable -> error.
    stable_faces(box_corners(1, 1, 1), margin=0.49)
    with pytest.raises(ValueError, match="no stable face"):
        stable_faces(box_corners(1, 1, 1), margin=0.51)


def test_coplanar_triangles_merge_into_one_face():
    # Extra points in the middle of each cube face split its triangles but not the face.
    pts = np.vstack([box_corners(1, 1, 1), 0.5 * np.eye(3), -0.5 * np.eye(3),
                     [[0.5, 0.2, -0.1], [-0.1, 0.5, 0.3]]])
    faces = stable_faces(pts)
    assert len(faces) == 6
    assert [f.probability for f in faces] == pytest.approx([1 / 6] * 6, abs=PROB_ATOL)


@pytest.mark.filterwarnings("ignore:invalid value encountered in divide")  # trimesh's COM of a 0-volume hull
@pytest.mark.parametrize("points", [
    np.c_[np.random.default_rng(0).normal(size=(10, 2)), np.zeros(10)],      # flat
    np.outer(np.linspace(-1, 1, 6), [1.0, 2.0, 3.0]),                        # collinear
], ids=["flat", "collinear"])
def test_degenerate_input_raises(points):
    with pytest.raises(ValueError, match="no 3-D convex hull"):
        stable_faces(points)


@pytest.mark.parametrize("points", [box_corners(1, 1, 1)[:3], np.zeros((8, 2))], ids=["too_few", "2d"])
def test_bad_shape_raises(points):
    with pytest.raises(ValueError, match=r"need \(V>=4, 3\) points"):
        stable_faces(points)


def test_com_outside_hull_raises():
    with pytest.raises(ValueError, match="centre of mass"):
        stable_faces(box_corners(1, 1, 1) + [2.0, 0.0, 0.0])


def test_support_area_of_box_faces_and_edges():
    from fliptosee.geometry.stable_faces import support_area

    box = trimesh.creation.box([2.0, 1.0, 0.5]).vertices
    # Resting on a face, the support polygon is that face: exact up to float rounding.
    assert support_area(box, [0, 0, -1]) == pytest.approx(2.0, rel=1e-12)
    assert support_area(box, [1, 0, 0]) == pytest.approx(0.5, rel=1e-12)
    # Balanced on an edge the support is a segment, and on a corner a point: zero area.
    assert support_area(box, np.array([1.0, 1.0, 0.0]) / np.sqrt(2)) == 0.0
    assert support_area(box, np.array([2.0, 1.0, 0.5])) == 0.0


@pytest.mark.parametrize("points", [box_corners(2, 1, 1), np.random.default_rng(3).normal(size=(60, 3))])
def test_boundary_edges_of_every_face_by_definition(points):
    """``_Edges.boundaries`` lists, per merged face, the edges its triangles do not share with
    each other (sorted like ``np.unique``), each with the face across it."""
    from fliptosee.geometry.stable_faces import _Edges, _merged_faces

    hull = trimesh.convex.convex_hull(points)
    F = np.asarray(hull.faces)
    groups = _merged_faces(np.asarray(hull.face_normals), np.asarray(hull.area_faces),
                           np.asarray(hull.face_adjacency), np.deg2rad(1.0))
    tri_to_group = np.empty(len(F), dtype=int)
    for k, g in enumerate(groups):
        tri_to_group[g] = k
    pairs, group, other, start = _Edges(F, tri_to_group, len(hull.vertices)).boundaries(len(groups))
    assert start[0] == 0 and start[-1] == len(pairs) and np.all(np.diff(start) >= 3)
    face_of_edge = {}                                   # sorted vertex pair -> the triangles on it
    for t, f in enumerate(F):
        for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            face_of_edge.setdefault(tuple(sorted(e)), []).append(t)
    for k in range(len(groups)):
        expected = sorted(e for e, ts in face_of_edge.items()
                          if tri_to_group[ts].tolist().count(k) == 1)   # not shared within face k
        rows = slice(start[k], start[k + 1])
        assert [tuple(p) for p in pairs[rows].tolist()] == expected
        assert np.all(group[rows] == k)
        for e, o in zip(expected, other[rows]):
            assert sorted(tri_to_group[face_of_edge[e]].tolist()) == sorted([k, o])
    if len(points) == 8:                                 # a box: 6 rectangles of 4 edges
        assert len(groups) == 6 and np.all(np.diff(start) == 4)

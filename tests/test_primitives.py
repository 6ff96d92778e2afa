"""Tests for fliptosee.geometry.primitives: closed meshes against closed-form volumes,
surfaces and bounds, and the parallel-axis sum of parts against closed-form inertia."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from fliptosee.geometry.primitives import (
    SECTIONS, Part, box, combined_mass_properties, concatenate, cylinder, extrude, part_mass_properties, revolve,
    rotated_z_to_x, shell, shifted, superquadric, tube_arc)

# Volumes and mass properties are float64 surface integrals over ~0.1 m coordinates: 1e-12
# relative is far above their round-off (~1e-15) and far below any missing facet (> 1e-3).
RTOL = 1e-12
# Coordinates of ~0.1 m computed by a few trigonometric operations: round-off ~1e-17 m.
XTOL = 1e-15


def closed_outward(mesh: trimesh.Trimesh) -> bool:
    return mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0


def prism_area(radius: float, n: int = SECTIONS) -> float:
    """Area of the regular n-gon of circumradius ``radius``."""
    return n / 2 * radius ** 2 * np.sin(2 * np.pi / n)


def box_inertia(mass: float, ext: np.ndarray) -> np.ndarray:
    return mass / 12 * (np.sum(np.square(ext)) * np.eye(3) - np.diag(np.square(ext)))


# ---------------------------------------------------------------- meshes
def test_cylinder_is_a_regular_prism_of_sections_sides():
    r, z0, z1 = 0.04, 0.01, 0.13
    mesh = cylinder(r, z0, z1)
    assert closed_outward(mesh)
    assert mesh.volume == pytest.approx(prism_area(r) * (z1 - z0), rel=RTOL)
    assert np.allclose(mesh.bounds[:, 2], [z0, z1], rtol=0, atol=XTOL)
    rim = mesh.vertices[np.linalg.norm(mesh.vertices[:, :2], axis=1) > 0]
    assert len(rim) == 2 * SECTIONS and np.allclose(np.linalg.norm(rim[:, :2], axis=1), r, rtol=0, atol=XTOL)
    # phase 0 puts a corner on +x, phase 0.5 the middle of a facet.
    assert mesh.vertices[:, 0].max() == pytest.approx(r, abs=XTOL)
    assert cylinder(r, z0, z1, phase=0.5).vertices[:, 0].max() == pytest.approx(r * np.cos(np.pi / SECTIONS), abs=XTOL)


def test_revolved_frustum_has_the_closed_form_volume():
    r0, r1, h, n = 0.05, 0.02, 0.1, 12
    mesh = revolve([[0, 0], [r0, 0], [r1, h], [0, h]], sections=n)
    assert closed_outward(mesh) and len(mesh.vertices) == 2 * n + 2
    # A frustum of regular n-gons: h / 3 (A0 + A1 + sqrt(A0 A1)).
    a0, a1 = prism_area(r0, n), prism_area(r1, n)
    assert mesh.volume == pytest.approx(h / 3 * (a0 + a1 + np.sqrt(a0 * a1)), rel=RTOL)


def test_revolve_refuses_a_profile_that_does_not_close_on_the_axis():
    with pytest.raises(ValueError, match="start and end on the axis"):
        revolve([[0, 0], [0.05, 0], [0.05, 0.1]])


@pytest.mark.parametrize("winding", [1, -1])
def test_extruded_l_section_is_closed_and_outward_in_either_winding(winding):
    w, h, t, depth = 0.1, 0.08, 0.02, 0.05
    section = [[0, 0], [w, 0], [w, t], [t, t], [t, h], [0, h]][::winding]
    mesh = extrude(section, depth)
    assert closed_outward(mesh)
    assert len(mesh.faces) == 2 * (len(section) - 2) + 2 * len(section)     # two ear-clipped caps, the sides
    assert mesh.volume == pytest.approx((w * t + (h - t) * t) * depth, rel=RTOL)
    assert np.allclose(mesh.bounds, [[0, 0, 0], [w, h, depth]], rtol=0, atol=XTOL)


def test_superquadric_lies_on_its_surface_and_is_cut_flat():
    a, b, c, e1, e2, bottom, top = 0.05, 0.03, 0.02, 0.5, 1.2, 0.6, 0.8
    mesh = superquadric([a, b, c], e1, e2, bottom, top)
    assert closed_outward(mesh)
    assert np.allclose(mesh.bounds[:, 2], [-bottom * c, top * c], rtol=0, atol=XTOL)
    x, y, z = mesh.vertices[1:-1].T                 # every ring point (not the two cap centres)
    implicit = (np.abs(x / a) ** (2 / e2) + np.abs(y / b) ** (2 / e2)) ** (e2 / e1) + np.abs(z / c) ** (2 / e1)
    assert np.allclose(implicit, 1.0, rtol=0, atol=1e-12)     # powers of O(1) numbers: round-off ~1e-15
    # Uncut at the top, it ends in a pole at z = c.
    assert superquadric([a, b, c], e1, e2, bottom).vertices[-1] == pytest.approx([0, 0, c], abs=XTOL)


def test_tube_arc_end_caps_are_flat_on_the_plane_through_the_arc_ends():
    tube, arc = 0.01, 0.05
    mesh = tube_arc(tube, arc, -np.pi / 2, np.pi / 2, n_arc=16, n_ring=12)
    assert closed_outward(mesh)
    rings = mesh.vertices[1:-1].reshape(17, 12, 3)
    # A half-turn from -z to +z: both end rings lie in x = 0 (where a mug handle meets its facet).
    assert np.allclose(rings[[0, -1], :, 0], 0.0, rtol=0, atol=XTOL)
    assert mesh.vertices[:, 0].max() == pytest.approx(arc + tube, abs=XTOL)
    assert np.allclose(mesh.vertices[[0, -1]], [[0, 0, -arc], [0, 0, arc]], rtol=0, atol=XTOL)


def test_shell_is_the_outer_solid_less_the_void():
    outer, inner = box([0, 0, 0], [0.1, 0.08, 0.06]), box([0.01, 0.01, 0.01], [0.09, 0.07, 0.05])
    hollow = shell(outer, inner)
    assert closed_outward(hollow)
    assert hollow.volume == pytest.approx(outer.volume - inner.volume, rel=RTOL)


def test_moved_and_joined_meshes_keep_their_vertices_and_volumes():
    can = cylinder(0.02, 0.0, 0.1)
    along_x = rotated_z_to_x(can)
    assert closed_outward(along_x) and along_x.volume == pytest.approx(can.volume, rel=RTOL)
    assert np.allclose(along_x.bounds[:, 0], [0.0, 0.1], rtol=0, atol=XTOL)
    moved = shifted(can, [0.3, 0.0, -0.1])
    assert np.allclose(moved.vertices, can.vertices + [0.3, 0.0, -0.1], rtol=0, atol=XTOL)
    both = concatenate([can, moved])
    assert len(both.vertices) == 2 * len(can.vertices)                 # not merged: each piece stays closed
    assert closed_outward(both) and both.volume == pytest.approx(2 * can.volume, rel=RTOL)


# ---------------------------------------------------------------- mass properties
def test_box_part_has_the_closed_form_mass_properties():
    lo, hi, rho = np.array([0.01, -0.02, 0.0]), np.array([0.21, 0.08, 0.05]), 700.0
    mass, com, inertia = part_mass_properties(Part(box(lo, hi), rho))
    m = rho * np.prod(hi - lo)
    assert mass == pytest.approx(m, rel=RTOL)
    assert np.allclose(com, (lo + hi) / 2, rtol=0, atol=XTOL)
    expected = box_inertia(m, hi - lo)
    assert np.allclose(inertia, expected, rtol=0, atol=RTOL * expected.max())


def test_two_slabs_sum_by_the_parallel_axis_theorem():
    """A box cut across x into a dense and a light slab: com by the lever rule, inertia by
    each slab's own plus m d^2, in closed form."""
    a1, a2, b, c, rho, k = 0.05, 0.15, 0.1, 0.04, 1000.0, 4.0
    parts = [Part(box([0, 0, 0], [a1, b, c]), k * rho), Part(box([a1, 0, 0], [a1 + a2, b, c]), rho)]
    mass, com, inertia = combined_mass_properties(parts)
    m1, m2 = k * rho * a1 * b * c, rho * a2 * b * c
    x = (m1 * a1 / 2 + m2 * (a1 + a2 / 2)) / (m1 + m2)
    assert mass == pytest.approx(m1 + m2, rel=RTOL)
    assert np.allclose(com, [x, b / 2, c / 2], rtol=0, atol=XTOL)
    d1, d2 = a1 / 2 - x, a1 + a2 / 2 - x
    expected = box_inertia(m1, np.array([a1, b, c])) + box_inertia(m2, np.array([a2, b, c])) \
        + np.diag([0.0, m1 * d1 ** 2 + m2 * d2 ** 2, m1 * d1 ** 2 + m2 * d2 ** 2])
    assert np.allclose(inertia, expected, rtol=0, atol=RTOL * np.abs(expected).max())
    # At one density the two slabs are the whole box.
    whole = part_mass_properties(Part(box([0, 0, 0], [a1 + a2, b, c]), rho))
    uniform = combined_mass_properties([Part(q.mesh, rho) for q in parts])
    assert uniform[0] == pytest.approx(whole[0], rel=RTOL)
    assert np.allclose(uniform[1], whole[1], rtol=0, atol=XTOL)
    assert np.allclose(uniform[2], whole[2], rtol=0, atol=RTOL * np.abs(whole[2]).max())

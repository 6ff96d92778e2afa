"""Closed meshes and exact mass properties of solids built from parts.

A :class:`Part` is a closed, outward-wound surface with its own uniform density.  Parts
that meet only on shared planes or not at all (never overlapping) make a rigid body whose
mass, centre of mass and inertia are the exact sum of the parts' (parallel-axis theorem,
:func:`combined_mass_properties`), so no boolean engine is needed (trimesh's needs manifold3d).

The builders return closed, outward-wound ``trimesh.Trimesh`` es made with
``process=False``: vertices and faces are exactly the ones computed here, in a fixed
order, so the mesh bytes are a pure function of the arguments.  Lengths are in the
caller's units (metres, or lattice units scaled later).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

# Facets round a revolved surface: 10 deg apart, the drop-mode tolerance, so a can's side
# facets are separate rests, and wide enough (r sin 5 deg >= 1 mm for r >= 12 mm) to be stable.
SECTIONS = 36


@dataclass(frozen=True)
class Part:
    """One closed, outward-wound piece of a shape with its own uniform density.

    Attributes:
        mesh: closed surface, vertices in the shape's construction frame (m).  A hollow
            piece is its outer surface plus its inverted inner surface.
        density: kg/m^3.
    """

    mesh: trimesh.Trimesh
    density: float


# ---------------------------------------------------------------- mass properties
def part_mass_properties(part: Part) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass p_Scm (3,) and inertia about it (3, 3), in the construction frame."""
    props = trimesh.triangles.mass_properties(part.mesh.triangles, density=part.density)
    return float(props.mass), np.asarray(props.center_mass, dtype=float), np.asarray(props.inertia, dtype=float)


def combined_mass_properties(parts: list[Part]) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass (3,) and inertia about it (3, 3) of rigidly joined, non-overlapping parts.

    Each part's inertia about its own centre of mass is moved to the common one by the
    parallel-axis theorem: I += m (|d|^2 E - d d^T), d = p_part - p_com.
    """
    props = [part_mass_properties(p) for p in parts]
    mass = sum(m for m, _, _ in props)
    com = sum(m * c for m, c, _ in props) / mass
    inertia = np.zeros((3, 3))
    for m, c, I in props:
        d = c - com
        inertia += I + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, inertia


# ---------------------------------------------------------------- closed primitive meshes
def _outward(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """The closed mesh, its winding flipped if it enclosed negative volume."""
    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=float), np.asarray(faces, dtype=np.int64), process=False)
    if mesh.volume < 0:
        mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False)
    return mesh


def _polar_mesh(bottom: np.ndarray, rings: np.ndarray, top: np.ndarray) -> trimesh.Trimesh:
    """Closed surface of a pole, R rings of S points (R, S, 3) and another pole: fans and quad strips."""
    n_rings, n = rings.shape[:2]
    verts = np.vstack([bottom[None], rings.reshape(-1, 3), top[None]])
    k = np.arange(n)
    ring = [1 + r * n + k for r in range(n_rings)]
    faces = [np.stack([np.zeros(n, int), ring[0][(k + 1) % n], ring[0]], axis=1)]
    for a, b in zip(ring[:-1], ring[1:]):
        a1, b1 = a[(k + 1) % n], b[(k + 1) % n]
        faces += [np.stack([a, a1, b1], axis=1), np.stack([a, b1, b], axis=1)]
    faces.append(np.stack([ring[-1], ring[-1][(k + 1) % n], np.full(n, len(verts) - 1)], axis=1))
    return _outward(verts, np.vstack(faces))


def revolve(profile_rz: np.ndarray, sections: int = SECTIONS, phase: float = 0.0) -> trimesh.Trimesh:
    """Closed surface of revolution of a profile about the z axis.

    Args:
        profile_rz: (P, 2) points (r, z) from an axis point (r = 0) to another, r > 0 in between;
            the polyline and the axis bound the revolved cross-section.
        sections: facets round the axis; ring point k sits at angle 2 pi (k + phase) / sections
            (``phase`` 0.5 puts a facet's middle, not an edge, on +x).
    """
    p = np.asarray(profile_rz, dtype=float)
    if p[0, 0] != 0 or p[-1, 0] != 0 or not np.all(p[1:-1, 0] > 0):
        raise ValueError(f"a revolved profile must start and end on the axis, r > 0 between: {p.tolist()}")
    theta = 2 * np.pi * (np.arange(sections) + phase) / sections
    rings = np.stack([p[1:-1, :1] * np.cos(theta), p[1:-1, :1] * np.sin(theta),
                      np.broadcast_to(p[1:-1, 1:], (len(p) - 2, sections))], axis=2)
    return _polar_mesh(np.array([0.0, 0.0, p[0, 1]]), rings, np.array([0.0, 0.0, p[-1, 1]]))


def cylinder(radius: float, z0: float, z1: float, phase: float = 0.0) -> trimesh.Trimesh:
    """Closed prism of :data:`SECTIONS` sides round the z axis, z in [z0, z1]."""
    return revolve([[0, z0], [radius, z0], [radius, z1], [0, z1]], phase=phase)


def _triangulate(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear-clipping triangles (indices) of a simple counter-clockwise polygon (P, 2)."""
    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    idx, tris = list(range(len(poly))), []
    while len(idx) > 3:
        for j in range(len(idx)):
            a, b, c = idx[j - 1], idx[j], idx[(j + 1) % len(idx)]
            if cross(poly[a], poly[b], poly[c]) <= 0:     # reflex or straight corner: no ear
                continue
            # An ear holds no other vertex, boundary included.
            if any(min(cross(poly[a], poly[b], poly[q]), cross(poly[b], poly[c], poly[q]),
                       cross(poly[c], poly[a], poly[q])) >= 0 for q in idx if q not in (a, b, c)):
                continue
            tris.append((a, b, c))
            del idx[j]
            break
        else:
            raise ValueError(f"polygon is not simple: {poly.tolist()}")
    tris.append(tuple(idx))
    return tris


def extrude(polygon_xy: np.ndarray, depth: float) -> trimesh.Trimesh:
    """Closed prism of a simple polygon (P, 2), z in [0, depth]."""
    poly = np.asarray(polygon_xy, dtype=float)
    if np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]) < 0:
        poly = poly[::-1]
    n = len(poly)
    verts = np.vstack([np.hstack([poly, np.zeros((n, 1))]), np.hstack([poly, np.full((n, 1), depth)])])
    cap = np.array(_triangulate(poly))
    k = np.arange(n)
    k1 = (k + 1) % n
    faces = np.vstack([cap[:, ::-1], cap + n, np.stack([k, k1, k1 + n], axis=1), np.stack([k, k1 + n, k + n], axis=1)])
    return _outward(verts, faces)


def box(lo: np.ndarray, hi: np.ndarray) -> trimesh.Trimesh:
    """Closed axis-aligned box from corner ``lo`` (3,) to ``hi`` (3,)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    mesh = extrude([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]], hi[2] - lo[2])
    return trimesh.Trimesh(mesh.vertices + [0.0, 0.0, lo[2]], mesh.faces, process=False)


def tube_arc(tube_radius: float, arc_radius: float, phi0: float, phi1: float,
             n_arc: int = 16, n_ring: int = 12) -> trimesh.Trimesh:
    """Closed torus segment: a circle of ``tube_radius`` swept along the arc of ``arc_radius``
    round the origin in the xz plane, angles phi0..phi1 from +x towards +z; flat end caps."""
    phi = np.linspace(phi0, phi1, n_arc + 1)
    psi = 2 * np.pi * np.arange(n_ring) / n_ring
    u = np.stack([np.cos(phi), np.zeros_like(phi), np.sin(phi)], axis=1)          # radial, in xz
    centre = arc_radius * u
    rings = (centre[:, None] + tube_radius * (np.cos(psi)[None, :, None] * u[:, None]
                                              + np.sin(psi)[None, :, None] * np.array([0.0, 1.0, 0.0])))
    return _polar_mesh(centre[0], rings, centre[-1])


def superquadric(semi_axes: np.ndarray, e1: float, e2: float, cut_bottom: float, cut_top: float = 1.0,
                 n_lat: int = 18, n_lon: int = SECTIONS) -> trimesh.Trimesh:
    """Closed superellipsoid (|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) = 1, cut flat at
    z = -cut_bottom c and, if ``cut_top`` < 1, at z = cut_top c.

    e1 shapes the profile in z and e2 the cross-section (1, 1: an ellipsoid; small: box-like;
    2: a double cone).  A smooth solid has no hull face that holds the centre of mass (every
    facet is a sliver), so the flat bottom cut gives at least one stable rest.
    """
    def spow(x, e):
        return np.sign(x) * np.abs(x) ** e

    eta_b, eta_t = -np.arcsin(cut_bottom ** (1 / e1)), np.arcsin(cut_top ** (1 / e1))
    eta = np.linspace(eta_b, eta_t, n_lat + 1)
    if cut_top >= 1:
        eta = eta[:-1]                                    # the top is a pole, not a ring
    omega = 2 * np.pi * np.arange(n_lon) / n_lon
    ce, se = spow(np.cos(eta), e1)[:, None], spow(np.sin(eta), e1)[:, None]
    a, b, c = semi_axes
    rings = np.stack([a * ce * spow(np.cos(omega), e2), b * ce * spow(np.sin(omega), e2),
                      np.broadcast_to(c * se, (len(eta), n_lon))], axis=2)
    return _polar_mesh(np.array([0.0, 0.0, -cut_bottom * c]), rings, np.array([0.0, 0.0, min(cut_top, 1.0) * c]))


# ---------------------------------------------------------------- moving and joining closed meshes
def shell(outer: trimesh.Trimesh, inner: trimesh.Trimesh) -> trimesh.Trimesh:
    """Closed hollow solid: ``outer`` with the void ``inner`` (inside it) turned inside out."""
    return trimesh.Trimesh(np.vstack([outer.vertices, inner.vertices]),
                           np.vstack([outer.faces, inner.faces[:, ::-1] + len(outer.vertices)]), process=False)


def rotated_z_to_x(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh rotated by +90 deg about y: its z axis onto +x, the +x direction onto -z."""
    v = mesh.vertices
    return trimesh.Trimesh(np.stack([v[:, 2], v[:, 1], -v[:, 0]], axis=1), mesh.faces, process=False)


def shifted(mesh: trimesh.Trimesh, offset: np.ndarray) -> trimesh.Trimesh:
    """The mesh translated by ``offset`` (3,)."""
    return trimesh.Trimesh(mesh.vertices + np.asarray(offset, dtype=float), mesh.faces, process=False)


def concatenate(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """One mesh of all faces; vertices are not merged, so each piece stays closed on its own."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return trimesh.Trimesh(np.vstack([m.vertices for m in meshes]),
                           np.vstack([m.faces + o for m, o in zip(meshes, offsets)]), process=False)

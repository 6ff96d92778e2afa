"""Household-like training shapes: procedural families, PyBullet's random objects, small polycubes.

A shape is a JSON spec, drawn from a seed by :func:`shape_specs` and turned into a
:class:`~fliptosee.geometry.objects.RigidObject` by :func:`shape_object`, a pure
function of the spec::

    {"id": "revolved_0003", "kind": "shape", "source": "procedural" | "pybullet_data" | "polycube",
     "family": "box" | ... (see FAMILIES), "split": "train" | "val" | "test" (split_shapes),
     "voxels": null, "params": {"extent": m, "density": kg/m^3, ...family parameters}}

Floats in ``params`` are rounded to 6 decimals (1 um for lengths), and the
object is built from the rounded values only, so a seed gives the same specs and the
same mesh bytes.  Each object is a set of :class:`~fliptosee.geometry.primitives.Part` s,
closed meshes of their own density built by :mod:`fliptosee.geometry.primitives`, that
meet only on shared planes or not at all (never overlapping), so mass, centre of mass
and inertia are the exact sum of the parts' (parallel-axis theorem).
Its surface mesh is the parts' concatenation (watertight: every part is closed); only
its convex hull touches a table, and a first ray hit from outside is always on the
union's outer surface.  No boolean engine is needed (trimesh's needs manifold3d).

Scale: each family is designed in metres around ``extent`` and then scaled uniformly
so that the longest side of its bounding box is exactly ``extent`` (3-30 cm).  Mass:
the base ``density`` is drawn in :data:`DENSITY_RANGE` and then brought into
:data:`MASS_RANGE` (a 30 cm solid cube at 1500 kg/m^3 would weigh 40 kg and sink
into the 2e4 N/m contact points), so mass, not size, stays household-like.

Nothing here derives from a YCB mesh: YCB stays zero-shot.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from fliptosee.geometry.objects import RigidObject
from fliptosee.geometry.polycubes import split_counts, unique_polycubes, voxel_surface_mesh
from fliptosee.geometry.primitives import (
    SECTIONS, Part, box, combined_mass_properties, concatenate, cylinder, extrude, revolve, rotated_z_to_x, shell,
    shifted, superquadric, tube_arc)
from fliptosee.geometry.random_urdfs import RANDOM_URDF_COUNT, load_random_urdf, random_urdf_path
from fliptosee.geometry.stable_faces import stable_faces

EXTENT_RANGE = (0.03, 0.30)      # longest bounding-box side (m)
MASS_RANGE = (0.005, 3.0)        # kg: a die to a full jug; 3 kg on one 2e4 N/m table contact point sinks 1.5 mm
DENSITY_RANGE = (300.0, 1500.0)  # kg/m^3 of the base material (foam board to dense plastic), before MASS_RANGE
POLYCUBE_VOXELS = (4, 5, 6)      # disjoint from Blocks (7-9 ID, 10 OOD): no Blocks test shape in training
POLYCUBE_POOL = {4: 8, 5: 29, 6: 120}   # distinct shapes drawn per voxel count (all 166 of 6 take ~7 s)
# Every drawn shape must rest on a face of its contact hull (CONTACT_POINTS: PhysicsConfig's
# default max_contact_points) with MIN_REST_MARGIN, twice DatasetConfig's default face_margin, or
# it is redrawn (at most MAX_DRAWS times): the drop cross-check needs an analytic stable face,
# and 6 of 260 random blobs of 5-6 cm hold their centre of mass by only 0.5-0.9 mm.
CONTACT_POINTS = 96
MIN_REST_MARGIN = 2e-3
MAX_DRAWS = 20


# ---------------------------------------------------------------- family geometry: params -> parts
def _stack_z(profile_at, z0: float, z1: float, split: float, density: float, ratio: float) -> list[Part]:
    """A solid of revolution cut at height ``split``: the lower part ``ratio`` times denser.

    ``profile_at(a, b)`` is the (r, z) profile of the slab between heights a and b.
    """
    return [Part(revolve(profile_at(z0, split)), density * ratio), Part(revolve(profile_at(split, z1)), density)]


def _box_parts(p: dict) -> list[Part]:
    ext = np.array(p["extents"])
    rho, mode = p["density"], p.get("mode", "solid")
    if mode == "hollow":
        t = p["wall"]
        return [Part(shell(box(-ext / 2, ext / 2), box(-ext / 2 + t, ext / 2 - t)), rho)]
    if mode == "heavy_base":     # cut across axis base_axis; the lower slab is base_ratio times denser
        axis = p["base_axis"]
        base_top, rest_bottom = ext / 2, -ext / 2
        base_top[axis] = rest_bottom[axis] = -ext[axis] / 2 + p["base_fraction"] * ext[axis]
        return [Part(box(-ext / 2, base_top), rho * p["base_ratio"]), Part(box(rest_bottom, ext / 2), rho)]
    return [Part(box(-ext / 2, ext / 2), rho)]


def _disc_parts(p: dict) -> list[Part]:
    return [Part(cylinder(p["radius"], 0.0, p["thickness"]), p["density"])]


def _cylinder_parts(p: dict) -> list[Part]:
    r, h, rho, mode = p["radius"], p["height"], p["density"], p.get("mode", "solid")
    if mode == "hollow":           # a closed can: outer prism less the inner one
        t = p["wall"]
        return [Part(shell(cylinder(r, 0.0, h), cylinder(r - t, t, h - t)), rho)]
    if mode == "heavy_base":
        return _stack_z(lambda a, b: [[0, a], [r, a], [r, b], [0, b]], 0.0, h, p["base_fraction"] * h,
                        rho, p["base_ratio"])
    return [Part(cylinder(r, 0.0, h), rho)]


def _cone_parts(p: dict) -> list[Part]:
    r0, r1, h, rho = p["radius_bottom"], p["radius_top"], p["height"], p["density"]

    def profile(a, b):
        ra, rb = r0 + (r1 - r0) * a / h, r0 + (r1 - r0) * b / h
        return [[0, a], [ra, a]] + ([[rb, b]] if rb > 0 else []) + [[0, b]]

    if p.get("mode", "solid") == "heavy_base":
        return _stack_z(profile, 0.0, h, p["base_fraction"] * h, rho, p["base_ratio"])
    return [Part(revolve(profile(0.0, h)), rho)]


def _cup_profile(r_bottom: float, r_top: float, h: float, wall: float, floor: float) -> list[list[float]]:
    """(r, z) of an open cup: outer wall up, rim, inner wall down (offset by ``wall``), floor at ``floor``."""
    return [[0, 0], [r_bottom, 0], [r_top, h], [r_top - wall, h], [r_bottom - wall, floor], [0, floor]]


def _fill(r_floor: float, r_top: float, floor: float, top: float, fraction: float, density: float,
          phase: float = 0.0) -> Part:
    """Contents filling ``fraction`` of a cavity's straight-walled bottom: the inner wall runs from
    radius ``r_floor`` at height ``floor`` to ``r_top`` at ``top``.  With the vessel's ``phase``, the
    fill's side lies on the vessel's inner facets (touching, not overlapping)."""
    z, r = floor + fraction * (top - floor), r_floor + fraction * (r_top - r_floor)
    return Part(revolve([[0, floor], [r_floor, floor], [r, z], [0, z]], phase=phase), density)


def _revolved_parts(p: dict) -> list[Part]:
    shape, rho, t, tb = p["shape"], p["density"], p["wall"], p["floor"]
    if shape == "cup":
        rb, rt, h = p["radius_bottom"], p["radius_top"], p["height"]
        parts = [Part(revolve(_cup_profile(rb, rt, h, t, tb)), rho)]
        cavity = (rb - t, rt - t, tb, h)
    elif shape == "bottle":
        R, rn, hb, hs, hn = p["radius"], p["neck_radius"], p["body_height"], p["shoulder_height"], p["neck_height"]
        s = np.arange(1, 8) / 8
        shoulder = np.stack([rn + (R - rn) * (1 + np.cos(np.pi * s)) / 2, hb + hs * s], axis=1)
        H = hb + hs + hn
        outer = [[0, 0], [R, 0], [R, hb], *shoulder.tolist(), [rn, hb + hs], [rn, H]]
        inner = [[rn - t, H], [rn - t, hb + hs], *(shoulder[::-1] - [t, 0]).tolist(), [R - t, hb], [R - t, tb], [0, tb]]
        parts = [Part(revolve(outer + inner), rho)]
        cavity = (R - t, R - t, tb, hb)             # the fill stays below the shoulder
    elif shape == "bowl":
        R, rf, h, e = p["radius"], p["foot_radius"], p["height"], p["flare"]
        s = np.arange(1, 11) / 10
        z = h * s ** (1 / e)                               # r = rf + (R - rf) (z / h)^e, uniform in r
        outer = [[0, 0], [rf, 0], *np.stack([rf + (R - rf) * s, z], axis=1).tolist()]
        zi = np.concatenate([[tb], z[z > tb]])
        ri = rf + (R - rf) * (zi / h) ** e - t
        inner = np.stack([ri, zi], axis=1)[::-1].tolist()
        return [Part(revolve(outer + inner + [[0, tb]]), rho)]
    else:
        raise ValueError(f"unknown revolved shape {shape!r} (known: cup, bottle, bowl)")
    if p.get("fill_fraction", 0) > 0:
        parts.append(_fill(*cavity, p["fill_fraction"], rho * p["fill_ratio"]))
    return parts


_CROSS_SECTIONS = {
    "L": lambda w, h, t: [[0, 0], [w, 0], [w, t], [t, t], [t, h], [0, h]],
    "T": lambda w, h, t: [[(w - t) / 2, 0], [(w + t) / 2, 0], [(w + t) / 2, h - t], [w, h - t], [w, h],
                          [0, h], [0, h - t], [(w - t) / 2, h - t]],
    "U": lambda w, h, t: [[0, 0], [w, 0], [w, h], [w - t, h], [w - t, t], [t, t], [t, h], [0, h]],
}


def _extrusion_parts(p: dict) -> list[Part]:
    section = _CROSS_SECTIONS[p["section"]](p["width"], p["height"], p["thickness"])
    return [Part(extrude(section, p["depth"]), p["density"])]


def _superquadric_parts(p: dict) -> list[Part]:
    return [Part(superquadric(p["semi_axes"], p["e1"], p["e2"], p["cut_bottom"], p["cut_top"]), p["density"])]


def _facet_x(radius: float) -> float:
    """x of the flat facet that a ``phase=0.5`` prism of this radius turns to +x."""
    return radius * np.cos(np.pi / SECTIONS)


def _union_parts(p: dict) -> list[Part]:
    kind, rho = p["shape"], p["density"]
    if kind == "mug":            # straight cup, handle ends flush on the facet facing +x
        R, h, t, tb = p["radius"], p["height"], p["wall"], p["floor"]
        x0, zc, rho_arc = _facet_x(R), p["handle_z"], p["handle_span"]
        handle = shifted(tube_arc(p["handle_radius"], rho_arc, -np.pi / 2, np.pi / 2), [x0, 0.0, zc])
        parts = [Part(revolve(_cup_profile(R, R, h, t, tb), phase=0.5), rho), Part(handle, rho)]
        if p.get("fill_fraction", 0) > 0:
            parts.append(_fill(R - t, R - t, tb, h, p["fill_fraction"], rho * p["fill_ratio"], phase=0.5))
        return parts
    if kind == "hammer":         # box head on top of a cylinder handle, the handle cap on its bottom face
        hl, hw, hh, off = p["head_length"], p["head_width"], p["head_height"], p["handle_offset"]
        head = box([-hl / 2, -hw / 2, 0.0], [hl / 2, hw / 2, hh])
        handle = shifted(cylinder(p["handle_radius"], -p["handle_length"], 0.0), [off, 0.0, 0.0])
        return [Part(head, rho * p["head_ratio"]), Part(handle, rho)]
    if kind == "screwdriver":    # coaxial: handle, then a denser shaft on its top cap
        lh = p["handle_length"]
        return [Part(cylinder(p["handle_radius"], 0.0, lh), rho),
                Part(cylinder(p["shaft_radius"], lh, lh + p["shaft_length"]), rho * p["shaft_ratio"])]
    if kind == "dumbbell":       # along x: plate, bar, plate (caps coplanar)
        td, lb = p["plate_thickness"], p["bar_length"]
        return [Part(rotated_z_to_x(cylinder(p["plate_radius"], 0.0, td)), rho),
                Part(rotated_z_to_x(cylinder(p["bar_radius"], td, td + lb)), rho),
                Part(rotated_z_to_x(cylinder(p["plate2_radius"], td + lb, 2 * td + lb)), rho * p["plate2_ratio"])]
    if kind == "pan":            # shallow cup, handle bar flush on the facet facing +x
        R, h, t, tb = p["radius"], p["height"], p["wall"], p["floor"]
        x0, wh, zh = _facet_x(R), p["handle_width"], p["handle_z"]
        handle = box([x0, -wh / 2, zh], [x0 + p["handle_length"], wh / 2, zh + p["handle_thickness"]])
        return [Part(revolve(_cup_profile(R, R, h, t, tb), phase=0.5), rho), Part(handle, rho * p["handle_ratio"])]
    if kind == "lamp":           # dense base disc, pole, light frustum shade, stacked on coplanar caps
        hb, hp, hs = p["base_height"], p["pole_height"], p["shade_height"]
        z = hb + hp
        return [Part(cylinder(p["base_radius"], 0.0, hb), rho * p["base_ratio"]),
                Part(cylinder(p["pole_radius"], hb, z), rho),
                Part(revolve([[0, z], [p["shade_radius_bottom"], z], [p["shade_radius_top"], z + hs], [0, z + hs]]),
                     rho * p["shade_ratio"])]
    raise ValueError(f"unknown union shape {kind!r} (known: {', '.join(UNION_SHAPES)})")


UNION_SHAPES = ("mug", "hammer", "screwdriver", "dumbbell", "pan", "lamp")


def _random_urdf_parts(p: dict) -> list[Part]:
    """The file's convex pieces (:func:`~fliptosee.geometry.random_urdfs.load_random_urdf`), one maybe denser."""
    pieces, digest = load_random_urdf(p["index"])
    if digest != p["sha256"]:
        raise ValueError(f"{random_urdf_path(p['index'])} has changed since the spec was drawn "
                         f"(sha256 {digest}, spec {p['sha256']}); regenerate the specs")
    ratio = [p["piece_ratio"] if k == p.get("dense_piece", -1) else 1.0 for k in range(len(pieces))]
    return [Part(m, p["density"] * r) for m, r in zip(pieces, ratio)]


def _polycube_parts(p: dict) -> list[Part]:
    """Unit voxels (lattice units; the extent scaling sets the edge), one of them maybe denser."""
    heavy = p.get("heavy_voxel", -1)
    return [Part(box(v, np.add(v, 1)), p["density"] * (p["voxel_ratio"] if k == heavy else 1.0))
            for k, v in enumerate(p["voxels"])]


# ---------------------------------------------------------------- parameter samplers: rng, extent -> params
def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _lu(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _pick(rng: np.random.Generator, options: tuple, p: tuple | None = None):
    return options[int(rng.choice(len(options), p=p))]


def _wall(rng: np.random.Generator, lo: float, hi: float, cap: float) -> float:
    """A wall thickness drawn in [lo, hi] (m), at most ``cap`` (a share of the radius it is cut from)."""
    return min(_u(rng, lo, hi), cap)


def _heavy_base(rng: np.random.Generator) -> dict:
    return {"mode": "heavy_base", "base_fraction": _u(rng, 0.1, 0.4), "base_ratio": _lu(rng, 2.0, 8.0)}


def _sample_box(rng, L):
    b = L * _u(rng, 0.3, 1.0)
    c = max(b * _u(rng, 0.3, 1.0), 0.012)
    ext = sorted([L, b, c], reverse=True)
    mode = _pick(rng, ("solid", "hollow", "heavy_base"), (0.5, 0.25, 0.25))
    if mode == "hollow":        # a carton
        return {"extents": ext, "mode": mode, "wall": _wall(rng, 0.0015, 0.006, ext[2] / 4)}
    if mode == "heavy_base":
        return {"extents": ext, **_heavy_base(rng), "base_axis": int(rng.integers(3))}
    return {"extents": ext, "mode": mode}


def _sample_plate(rng, L):
    w = L * _u(rng, 0.3, 1.0)
    return {"extents": [L, w, _u(rng, 0.004, min(0.02, 0.25 * w))]}


def _sample_disc(rng, L):
    return {"radius": L / 2, "thickness": _u(rng, 0.004, min(0.025, 0.15 * L))}


def _round_dims(rng, L, aspect_range):
    """(radius, height) of a round solid whose longest side (height or diameter) is L."""
    aspect = _lu(rng, *aspect_range)        # height / diameter
    return (L / 2, L * aspect) if aspect < 1 else (L / (2 * aspect), L)


def _sample_cylinder(rng, L):
    r, h = _round_dims(rng, L, (0.3, 3.0))
    mode = _pick(rng, ("solid", "hollow", "heavy_base"), (0.4, 0.3, 0.3))
    if mode == "hollow":        # a closed can
        return {"radius": r, "height": h, "mode": mode, "wall": _wall(rng, 0.001, 0.004, min(r / 4, h / 8))}
    if mode == "heavy_base":
        return {"radius": r, "height": h, **_heavy_base(rng)}
    return {"radius": r, "height": h, "mode": mode}


def _sample_cone(rng, L):
    r, h = _round_dims(rng, L, (0.4, 2.5))
    top = 0.0 if rng.uniform() < 0.4 else r * _u(rng, 0.15, 0.8)
    r0, r1 = (top, r) if top > 0 and rng.uniform() < 0.3 else (r, top)    # some frusta stand on the small end
    out = {"radius_bottom": r0, "radius_top": r1, "height": h}
    return {**out, **(_heavy_base(rng) if rng.uniform() < 0.4 else {"mode": "solid"})}


def _sample_fill(rng) -> dict:
    if rng.uniform() < 0.4:
        return {"fill_fraction": _u(rng, 0.2, 0.9), "fill_ratio": _lu(rng, 0.4, 2.5)}
    return {}


def _sample_revolved(rng, L):
    shape = _pick(rng, ("cup", "bottle", "bowl"))
    if shape == "cup":
        r, h = _round_dims(rng, L, (0.6, 2.0))
        rb = r * _u(rng, 0.7, 1.0)
        t = _wall(rng, 0.0015, 0.005, 0.12 * rb)
        return {"shape": shape, "radius_bottom": rb, "radius_top": r, "height": h, "wall": t,
                "floor": t * _u(rng, 1.0, 2.5), **_sample_fill(rng)}
    if shape == "bottle":
        R = L / (2 * _lu(rng, 1.2, 3.0))
        hb, hs = L * _u(rng, 0.45, 0.7), L * _u(rng, 0.1, 0.25)
        rn = R * _u(rng, 0.25, 0.6)
        t = _wall(rng, 0.0008, 0.004, 0.2 * rn)
        return {"shape": shape, "radius": R, "neck_radius": rn, "body_height": hb, "shoulder_height": hs,
                "neck_height": L - hb - hs, "wall": t, "floor": t * _u(rng, 1.0, 3.0), **_sample_fill(rng)}
    R = L / 2
    rf = R * _u(rng, 0.3, 0.6)
    t = _wall(rng, 0.0015, 0.006, 0.15 * rf)
    return {"shape": shape, "radius": R, "foot_radius": rf, "height": L * _u(rng, 0.25, 0.6),
            "flare": _u(rng, 0.5, 0.9), "wall": t, "floor": t * _u(rng, 1.0, 2.0)}


def _sample_extrusion(rng, L):
    dims = np.array([_u(rng, 0.4, 1.0), _u(rng, 0.4, 1.0), _u(rng, 0.1, 1.0)])
    w, h, d = (L * dims / dims.max()).tolist()
    return {"section": _pick(rng, ("L", "T", "U")), "width": w, "height": h, "depth": d,
            "thickness": min(w, h) * _u(rng, 0.15, 0.35)}


def _sample_superquadric(rng, L):
    # Pebbles, soap bars, pills, cushions: always a flat bottom, half of them a flat top too.
    return {"semi_axes": [L / 2, L / 2 * _u(rng, 0.35, 1.0), L / 2 * _u(rng, 0.35, 1.0)],
            "e1": _u(rng, 0.25, 1.6), "e2": _u(rng, 0.25, 1.6), "cut_bottom": _u(rng, 0.4, 0.95),
            "cut_top": 1.0 if rng.uniform() < 0.5 else _u(rng, 0.4, 0.95)}


def _sample_union(rng, L):
    shape = _pick(rng, UNION_SHAPES)
    if shape == "mug":
        R, h = _round_dims(rng, L * 0.8, (0.8, 1.6))
        t = _wall(rng, 0.002, 0.006, 0.12 * R)
        # The handle's end caps must fit on the facet facing +x (half-width R sin(pi / SECTIONS)).
        rh = R * np.sin(np.pi / SECTIONS) * _u(rng, 0.6, 0.95)
        span = (h / 2 - rh) * _u(rng, 0.5, 0.85)
        return {"shape": shape, "radius": R, "height": h, "wall": t, "floor": t * _u(rng, 1.0, 2.0),
                "handle_radius": rh, "handle_span": span, "handle_z": h / 2, **_sample_fill(rng)}
    if shape == "hammer":
        hl = L * _u(rng, 0.35, 0.6)
        hw, hh = hl * _u(rng, 0.15, 0.3), hl * _u(rng, 0.15, 0.3)
        return {"shape": shape, "head_length": hl, "head_width": hw, "head_height": hh,
                "handle_radius": min(hw, hh) * _u(rng, 0.3, 0.45), "handle_length": L - hh,
                "handle_offset": hl * _u(rng, -0.25, 0.25), "head_ratio": _lu(rng, 3.0, 10.0)}
    if shape == "screwdriver":
        lh, rh = L * _u(rng, 0.3, 0.45), L * _u(rng, 0.05, 0.1)
        return {"shape": shape, "handle_length": lh, "handle_radius": rh, "shaft_length": L - lh,
                "shaft_radius": rh * _u(rng, 0.15, 0.3), "shaft_ratio": _lu(rng, 3.0, 10.0)}
    if shape == "dumbbell":
        rd = L * _u(rng, 0.12, 0.25)
        rd2 = rd * _u(rng, 0.6, 1.0)
        return {"shape": shape, "plate_radius": rd, "plate2_radius": rd2, "plate_thickness": L * _u(rng, 0.06, 0.15),
                "bar_radius": rd2 * _u(rng, 0.2, 0.5), "bar_length": L * _u(rng, 0.4, 0.7),
                "plate2_ratio": _lu(rng, 1.0, 4.0)}
    if shape == "pan":
        R = L / 2 / _u(rng, 1.5, 2.5)                     # body diameter 40-67 % of the length with handle
        h = R * _u(rng, 0.2, 0.4)
        t = _wall(rng, 0.002, 0.005, h / 4)
        th = h * _u(rng, 0.3, 0.6)
        return {"shape": shape, "radius": R, "height": h, "wall": t, "floor": t * _u(rng, 1.0, 2.0),
                "handle_length": L - 2 * R, "handle_width": 2 * R * np.sin(np.pi / SECTIONS) * _u(rng, 0.6, 0.9),
                "handle_thickness": th, "handle_z": (h - th) * _u(rng, 0.5, 1.0), "handle_ratio": _lu(rng, 0.3, 1.0)}
    hb, hp = L * _u(rng, 0.04, 0.1), L * _u(rng, 0.4, 0.7)
    rb = L * _u(rng, 0.15, 0.3)
    r1 = rb * _u(rng, 0.8, 1.3)
    return {"shape": shape, "base_height": hb, "base_radius": rb, "base_ratio": _lu(rng, 2.0, 8.0),
            "pole_height": hp, "pole_radius": min(rb, r1) * _u(rng, 0.08, 0.2), "shade_height": L - hb - hp,
            "shade_radius_bottom": r1, "shade_radius_top": r1 * _u(rng, 0.4, 0.8), "shade_ratio": _lu(rng, 0.2, 1.0)}


@dataclass(frozen=True)
class _Family:
    source: str
    extent: tuple[float, float]     # log-uniform range of the longest side (m)
    build: Callable[[dict], list[Part]]     # params -> parts in the construction frame
    sample: Callable | None = None          # (rng, extent) -> family params; None: drawn list-wide


FAMILIES = {
    "box": _Family("procedural", (0.03, 0.30), _box_parts, _sample_box),
    "plate": _Family("procedural", (0.06, 0.30), _box_parts, _sample_plate),
    "disc": _Family("procedural", (0.04, 0.30), _disc_parts, _sample_disc),
    "cylinder": _Family("procedural", (0.04, 0.30), _cylinder_parts, _sample_cylinder),
    "cone": _Family("procedural", (0.04, 0.30), _cone_parts, _sample_cone),
    "revolved": _Family("procedural", (0.06, 0.30), _revolved_parts, _sample_revolved),
    "extrusion": _Family("procedural", (0.05, 0.30), _extrusion_parts, _sample_extrusion),
    "superquadric": _Family("procedural", (0.03, 0.30), _superquadric_parts, _sample_superquadric),
    "union": _Family("procedural", (0.08, 0.30), _union_parts, _sample_union),
    "random_urdf": _Family("pybullet_data", (0.04, 0.30), _random_urdf_parts),
    "polycube": _Family("polycube", (0.03, 0.20), _polycube_parts),
}


# ---------------------------------------------------------------- specs -> objects
def _params(spec: dict) -> dict:
    sid = spec.get("id", "?")
    if spec.get("family") not in FAMILIES:
        raise ValueError(f"{sid}: unknown shape family {spec.get('family')!r} (known: {', '.join(FAMILIES)})")
    params = spec.get("params")
    if not isinstance(params, dict) or "extent" not in params or "density" not in params:
        raise ValueError(f"{sid}: params must be a mapping with extent and density, got {params!r}")
    return params


def shape_parts(spec: dict) -> tuple[list[Part], trimesh.Trimesh]:
    """The parts of a shape and its surface, scaled so the longest bounding-box side is ``extent``.

    Returns:
        parts (construction frame, m) and the surface mesh (the parts' concatenation; a
        polycube's voxel surface).
    Raises:
        ValueError: naming the spec's id, for an unknown family or a missing parameter.
    """
    p = _params(spec)
    try:
        parts = FAMILIES[spec["family"]].build(p)
    except KeyError as err:
        raise ValueError(f"{spec.get('id', '?')}: family {spec['family']} needs parameter {err.args[0]!r}") from None
    if spec["family"] == "polycube":
        surface = voxel_surface_mesh(np.array(p["voxels"]), 1.0)
    else:
        surface = concatenate([q.mesh for q in parts])
    s = p["extent"] / float(np.ptp(surface.vertices, axis=0).max())
    scaled = [Part(trimesh.Trimesh(q.mesh.vertices * s, q.mesh.faces, process=False), q.density) for q in parts]
    return scaled, trimesh.Trimesh(surface.vertices * s, surface.faces, process=False)


def shape_object(spec: dict, name: str) -> RigidObject:
    """The rigid object of a shape spec: surface in O (origin at the centre of mass), exact
    mass and inertia about the centre of mass from its parts.

    Raises:
        ValueError: naming ``name``, as :func:`shape_parts`, or if the mass or inertia is not positive.
    """
    parts, surface = shape_parts(spec)
    mass, p_com, I = combined_mass_properties(parts)
    if not mass > 0 or not np.linalg.eigvalsh(I).min() > 0:
        raise ValueError(f"{name}: mass {mass} and inertia eigenvalues {np.linalg.eigvalsh(I)} must be positive")
    mesh_O = trimesh.Trimesh(surface.vertices - p_com, surface.faces, process=False)
    return RigidObject(name=name, mesh_O=mesh_O, mass=mass, I_SScm_O=I)


def _rounded(x):
    """JSON-stable copy: floats rounded to 6 decimals (1 um for lengths), tuples and arrays as lists."""
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_rounded(v) for v in x]
    if isinstance(x, (bool, str)) or x is None:
        return x
    if isinstance(x, (int, np.integer)):
        return int(x)
    return round(float(x), 6)


def _spec(family: str, k: int, params: dict) -> dict:
    return {"id": f"{family}_{k:04d}", "kind": "shape", "source": FAMILIES[family].source, "family": family,
            "voxels": None, "params": _rounded(params)}


def _stream(seed: int, family: str, *more: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(family.encode()), *more]))


def best_rest_margin(obj: RigidObject) -> float:
    """Largest margin (m) by which a hull face of the :data:`CONTACT_POINTS` contact points holds
    the centre of mass's projection (negative: no face holds it)."""
    return max(f.margin for f in stable_faces(obj.contact_points_O(CONTACT_POINTS), margin=-np.inf))


def _finished(draw, rng: np.random.Generator) -> dict | None:
    """The first of :data:`MAX_DRAWS` specs ``draw(rng)`` whose best rest margin is at least
    :data:`MIN_REST_MARGIN`, its base density scaled (ratios kept) so the mass lies in
    :data:`MASS_RANGE` (a common factor moves no centre of mass); None if no draw passes."""
    for _ in range(MAX_DRAWS):
        spec = draw(rng)
        obj = shape_object(spec, spec["id"])
        if best_rest_margin(obj) >= MIN_REST_MARGIN:
            factor = float(np.clip(obj.mass, *MASS_RANGE)) / obj.mass
            return {**spec, "params": {**spec["params"], "density": round(spec["params"]["density"] * factor, 6)}}
    return None


def _procedural_specs(seed: int, family: str, count: int) -> list[dict]:
    fam, specs = FAMILIES[family], []
    for k in range(count):
        def draw(rng, k=k):
            L = _lu(rng, *fam.extent)
            return _spec(family, k, {"extent": L, "density": _lu(rng, *DENSITY_RANGE), **fam.sample(rng, L)})

        spec = _finished(draw, _stream(seed, family, k))
        if spec is None:
            raise RuntimeError(f"{family}_{k:04d}: none of {MAX_DRAWS} draws rests with a "
                               f"{MIN_REST_MARGIN * 1e3:g} mm margin (a sampler bug)")
        specs.append(spec)
    return specs


def _random_urdf_specs(seed: int, count: int) -> list[dict]:
    """``count`` distinct random objects, in the order of a seeded permutation, skipping files that
    do not load (168.obj: NaN vertices) and round blobs that never rest with the margin (a small
    one is redrawn, so these shapes lean large: the 1 mm stability margin is absolute)."""
    order = _stream(seed, "random_urdf").permutation(RANDOM_URDF_COUNT)
    specs = []
    for index in order.tolist():
        if len(specs) == count:
            break
        try:
            pieces, digest = load_random_urdf(index)
        except ValueError:
            continue

        def draw(rng, index=index, n_pieces=len(pieces), digest=digest):
            params = {"extent": _lu(rng, *FAMILIES["random_urdf"].extent), "density": _lu(rng, *DENSITY_RANGE),
                      "index": index, "sha256": digest}
            if n_pieces > 1 and rng.uniform() < 0.3:
                params.update(dense_piece=int(rng.integers(n_pieces)), piece_ratio=_lu(rng, 2.0, 8.0))
            return _spec("random_urdf", len(specs), params)

        spec = _finished(draw, _stream(seed, "random_urdf", index))
        if spec is not None:
            specs.append(spec)
    if len(specs) < count:
        raise ValueError(f"asked for {count} random_urdf shapes, only {len(specs)} files are usable")
    return specs


def _polycube_specs(seed: int, count: int) -> list[dict]:
    """Polycubes of 4-6 voxels from the Blocks generator (:func:`unique_polycubes`): a tenth (at
    most all 8) of 4 voxels, a quarter (at most 28) of 5, the rest of 6.

    Each voxel count draws a fixed pool (all 8, all 29, 120 of the 166) and keeps, in draw
    order, the shapes whose voxel surface is a manifold (no two voxels touching along an edge
    only; 8, 28 and about 107 of the pools), so every shape is watertight.

    Raises:
        ValueError: if a pool has fewer manifold shapes than asked for.
    """
    n4 = min(8, count // 10)
    n5 = min(28, count // 4)
    specs = []
    for n_vox, n in zip(POLYCUBE_VOXELS, (n4, n5, count - n4 - n5)):
        if not n:
            continue
        pool = unique_polycubes(n_vox, POLYCUBE_POOL[n_vox], _stream(seed, "polycube", n_vox))
        shapes = [v for v in pool if voxel_surface_mesh(v, 1.0).is_watertight][:n]
        if len(shapes) < n:
            raise ValueError(f"asked for {count} polycube shapes: {n} of {n_vox} voxels, "
                             f"but this seed's pool has only {len(shapes)}")
        for j, vox in enumerate(shapes):
            def draw(rng, vox=vox):
                params = {"extent": _lu(rng, *FAMILIES["polycube"].extent), "density": _lu(rng, *DENSITY_RANGE),
                          "voxels": vox.tolist()}
                if rng.uniform() < 0.3:
                    params.update(heavy_voxel=int(rng.integers(len(vox))), voxel_ratio=_lu(rng, 2.0, 8.0))
                return _spec("polycube", len(specs), params)

            spec = _finished(draw, _stream(seed, "polycube", n_vox, j))
            if spec is None:
                raise RuntimeError(f"polycube_{len(specs):04d}: no draw rests with the margin (a sampler bug)")
            specs.append(spec)
    return specs


def shape_specs(seed: int, counts: dict[str, int]) -> list[dict]:
    """Specs of ``counts[family]`` shapes of each family, families in :data:`FAMILIES` order.

    Every shape rests on some face of its contact hull with at least :data:`MIN_REST_MARGIN`
    (a draw that does not is redrawn), so its analytic stable faces are never empty, and
    its mass lies in :data:`MASS_RANGE`.  Each family draws from its own seed streams, so
    changing one family's count changes no other family.  A procedural object's parameters
    come from (seed, family, index) and a random object's from (seed, file index), so raising
    their count only appends; polycubes are drawn per voxel count (see ``_polycube_specs``).
    Specs have no ``split`` yet (see :func:`split_shapes`).

    Raises:
        ValueError: naming the family, for an unknown family or a bad count.
        FileNotFoundError: if ``random_urdf`` is asked for without pybullet_data.
    """
    unknown = sorted(set(counts) - set(FAMILIES))
    if unknown:
        raise ValueError(f"unknown shape families {unknown} (known: {', '.join(FAMILIES)})")
    bad = {f: n for f, n in counts.items() if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0}
    if bad:
        raise ValueError(f"shape counts must be non-negative integers, got {bad}")
    specs = []
    for family in FAMILIES:
        n = int(counts.get(family, 0))
        if family == "random_urdf":
            specs += _random_urdf_specs(seed, n) if n else []
        elif family == "polycube":
            specs += _polycube_specs(seed, n)
        else:
            specs += _procedural_specs(seed, family, n)
    return specs


def split_shapes(specs: list[dict], fractions: tuple[float, float, float], seed: int) -> list[dict]:
    """Copies of ``specs`` with a ``split``: each family divided train/val/test by ``fractions``
    (train absorbs rounding, as :func:`~fliptosee.geometry.polycubes.split_counts`), the
    labels shuffled by a seeded stream of that family.

    Raises:
        ValueError: if ``fractions`` are not 3 non-negative numbers summing to 1.
    """
    fractions = tuple(float(f) for f in fractions)
    if len(fractions) != 3 or min(fractions) < 0 or abs(sum(fractions) - 1.0) > 1e-9:
        raise ValueError(f"split fractions must be 3 non-negative numbers summing to 1, got {fractions}")
    out = [dict(s) for s in specs]
    for family in sorted({s["family"] for s in specs}):
        idx = [i for i, s in enumerate(specs) if s["family"] == family]
        n_tr, n_va, n_te = split_counts(len(idx), fractions)
        labels = ["train"] * n_tr + ["val"] * n_va + ["test"] * n_te
        _stream(seed, family, 1 << 31).shuffle(labels)      # 1 << 31: apart from the per-object streams
        for i, label in zip(idx, labels):
            out[i]["split"] = label
    return out

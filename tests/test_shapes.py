"""Tests for fliptosee.geometry.shapes (and its pybullet_data loader, geometry.random_urdfs):
determinism, validity of every family, exact mass properties against trimesh and closed
forms, analytic stable faces, splits.  The mesh builders are tested in test_primitives.py.

No simulation: stable faces are the analytic ones of fliptosee.geometry.stable_faces.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import json
import os
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
import trimesh

from fliptosee.geometry import random_urdfs
from fliptosee.geometry.polycubes import polycube_object
from fliptosee.geometry.primitives import SECTIONS, Part, combined_mass_properties
from fliptosee.geometry.random_urdfs import load_random_urdf, random_urdf_path
from fliptosee.geometry.shapes import (
    CONTACT_POINTS, EXTENT_RANGE, FAMILIES, MASS_RANGE, MIN_REST_MARGIN, POLYCUBE_VOXELS, UNION_SHAPES,
    best_rest_margin, shape_object, shape_parts, shape_specs, split_shapes)
from fliptosee.geometry.stable_faces import stable_faces

HAVE_PYBULLET_DATA = importlib.util.find_spec("pybullet_data") is not None
needs_pybullet_data = pytest.mark.skipif(not HAVE_PYBULLET_DATA, reason="pybullet_data (pip install pybullet) absent")
PROCEDURAL = [f for f, fam in FAMILIES.items() if fam.source == "procedural"]
LIST_WIDE = [pytest.param("random_urdf", marks=needs_pybullet_data), "polycube"]

# Mass properties are float64 surface integrals (trimesh) over ~0.1 m coordinates, each good
# to ~1e-16 relative; summing a few hundred triangles and parts leaves room for 1e-9
# relative, a million times below any modelling error (a missing part moves them by > 1 %).
MASS_RTOL = 1e-9
# Lengths after the 1 um rounding of the spec: extents land within round-off of ``extent``.
LENGTH_ATOL = 1e-9
# Probabilities: sums of exact triangle solid angles (see test_stable_faces.py).
PROB_ATOL = 1e-9


def spec(family: str, **params) -> dict:
    """A hand-written spec (what shape_specs draws), for closed-form checks."""
    return {"id": f"{family}_test", "kind": "shape", "source": FAMILIES[family].source, "family": family,
            "voxels": None, "params": {"density": 1000.0, **params}}


def com_in_construction_frame(s: dict) -> np.ndarray:
    """p_com (3,) of the object in its construction frame: mesh_O is the scaled surface less p_com."""
    surface = shape_parts(s)[1]
    return surface.vertices[0] - shape_object(s, "x").mesh_O.vertices[0]


@pytest.fixture(scope="module")
def unions() -> list[dict]:
    """40 drawn unions (every shape several times); tests take deep copies."""
    return shape_specs(2, {"union": 40})


def first_union(unions: list[dict], shape: str) -> dict:
    return copy.deepcopy(next(x for x in unions if x["params"]["shape"] == shape))


def floats_in(x) -> list[float]:
    if isinstance(x, dict):
        return [f for v in x.values() for f in floats_in(v)]
    if isinstance(x, list):
        return [f for v in x for f in floats_in(v)]
    return [x] if isinstance(x, float) else []


def closed_and_oriented(mesh: trimesh.Trimesh) -> bool:
    """Every directed edge is matched by its reverse: a closed, consistently wound surface
    (true of a voxel surface with edge-only contacts too, unlike ``is_watertight``)."""
    e = mesh.faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
    return Counter(map(tuple, e.tolist())) == Counter(map(tuple, e[:, ::-1].tolist()))


# ---------------------------------------------------------------- determinism
def test_same_seed_same_specs_and_mesh_bytes():
    counts = {"box": 2, "revolved": 3, "union": 3, "superquadric": 1, "polycube": 2}
    a, b = shape_specs(7, counts), shape_specs(7, counts)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    for sa, sb in zip(a, b):
        oa, ob = shape_object(sa, sa["id"]), shape_object(sb, sb["id"])
        assert oa.mesh_O.vertices.tobytes() == ob.mesh_O.vertices.tobytes()
        assert oa.mesh_O.faces.tobytes() == ob.mesh_O.faces.tobytes()
        assert oa.mass == ob.mass and oa.I_SScm_O.tobytes() == ob.I_SScm_O.tobytes()
    assert json.dumps(shape_specs(8, counts), sort_keys=True) != json.dumps(a, sort_keys=True)


def test_specs_regenerate_byte_for_byte_in_a_fresh_interpreter():
    # A fresh process has another hash seed: nothing may depend on set or dict-of-hash order.
    code = ("import json, hashlib; from fliptosee.geometry.shapes import shape_specs, shape_object\n"
            "s = shape_specs(3, {'union': 4, 'cone': 2})\n"
            "h = hashlib.sha256(b''.join(shape_object(x, x['id']).mesh_O.vertices.tobytes() for x in s))\n"
            "print(json.dumps([json.dumps(s, sort_keys=True), h.hexdigest()]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONHASHSEED": "123"})
    assert out.returncode == 0, out.stderr
    text, digest = json.loads(out.stdout)
    here = shape_specs(3, {"union": 4, "cone": 2})
    assert text == json.dumps(here, sort_keys=True)
    assert digest == hashlib.sha256(b"".join(shape_object(x, x["id"]).mesh_O.vertices.tobytes()
                                             for x in here)).hexdigest()


def test_specs_are_json_stable_and_families_independent():
    small = shape_specs(0, {"box": 2})
    more = shape_specs(0, {"box": 4, "cylinder": 3})
    assert more[:2] == small                       # raising a count appends; another family changes nothing
    assert [s["id"] for s in more] == ["box_0000", "box_0001", "box_0002", "box_0003",
                                       "cylinder_0000", "cylinder_0001", "cylinder_0002"]
    for s in more:
        assert json.loads(json.dumps(s)) == s      # lists, not tuples; plain floats and ints
        assert all(round(f, 6) == f for f in floats_in(s["params"]))


# ---------------------------------------------------------------- every family is a valid rigid object
@pytest.mark.parametrize("family", PROCEDURAL + LIST_WIDE)
def test_every_family_builds_a_valid_rigid_object(family):
    specs = shape_specs(1, {family: 6})
    assert len(specs) == 6 and len({s["id"] for s in specs}) == 6
    for s in specs:
        assert s["kind"] == "shape" and s["family"] == family and s["source"] == FAMILIES[family].source
        obj = shape_object(s, s["id"])
        mesh = obj.mesh_O
        assert closed_and_oriented(mesh) and mesh.is_watertight, s["id"]
        assert mesh.volume > 0
        assert obj.mass > 0 and MASS_RANGE[0] * (1 - 1e-6) <= obj.mass <= MASS_RANGE[1] * (1 + 1e-6), s["id"]
        assert np.allclose(obj.I_SScm_O, obj.I_SScm_O.T, rtol=0, atol=1e-15)
        assert np.linalg.eigvalsh(obj.I_SScm_O).min() > 0, s["id"]
        longest = np.ptp(mesh.vertices, axis=0).max()
        assert longest == pytest.approx(s["params"]["extent"], abs=LENGTH_ATOL)
        assert EXTENT_RANGE[0] - LENGTH_ATOL <= longest <= EXTENT_RANGE[1] + LENGTH_ATOL
        # Frame O: the origin is the centre of mass, strictly inside the hull, and some face holds it.
        assert best_rest_margin(obj) >= MIN_REST_MARGIN
        assert any(f.stable for f in stable_faces(obj.contact_points_O(CONTACT_POINTS)))


def test_every_union_shape_and_mass_mode_is_drawn():
    specs = shape_specs(0, {"union": 20, "box": 10, "cylinder": 10, "revolved": 10})
    assert {s["params"]["shape"] for s in specs if s["family"] == "union"} == set(UNION_SHAPES)
    assert {s["params"]["shape"] for s in specs if s["family"] == "revolved"} == {"cup", "bottle", "bowl"}
    assert {s["params"]["mode"] for s in specs if s["family"] == "box"} == {"solid", "hollow", "heavy_base"}
    assert {s["params"]["mode"] for s in specs if s["family"] == "cylinder"} == {"solid", "hollow", "heavy_base"}
    assert any("fill_fraction" in s["params"] for s in specs if s["family"] == "revolved")


def test_extents_span_the_household_range():
    specs = shape_specs(0, {f: 5 for f in PROCEDURAL})
    extents = np.array([s["params"]["extent"] for s in specs])
    assert extents.min() < 0.05 and extents.max() > 0.25
    assert EXTENT_RANGE[0] <= extents.min() and extents.max() <= EXTENT_RANGE[1]


# ---------------------------------------------------------------- mass properties
@pytest.mark.parametrize("shape", UNION_SHAPES)
def test_uniform_union_matches_trimesh_on_the_whole_mesh(unions, shape):
    """With every density equal, the parts' parallel-axis sum is trimesh's integral over the
    concatenated surface (valid because the parts never overlap)."""
    s = first_union(unions, shape)
    s["params"].update({k: 1.0 for k in s["params"] if k.endswith("_ratio")})
    obj = shape_object(s, s["id"])
    whole = trimesh.triangles.mass_properties(obj.mesh_O.triangles, density=s["params"]["density"])
    assert obj.mass == pytest.approx(whole.mass, rel=MASS_RTOL)
    assert np.allclose(whole.center_mass, 0.0, atol=MASS_RTOL * s["params"]["extent"])
    assert np.allclose(obj.I_SScm_O, whole.inertia, rtol=0, atol=MASS_RTOL * np.abs(whole.inertia).max())


def test_nonuniform_union_com_is_the_mass_weighted_mean_of_its_parts():
    s = spec("union", extent=0.3, shape="hammer", head_length=0.12, head_width=0.03, head_height=0.025,
             handle_radius=0.01, handle_length=0.275, handle_offset=0.02, head_ratio=8.0)
    parts = shape_parts(s)[0]
    masses = np.array([trimesh.triangles.mass_properties(p.mesh.triangles, density=p.density).mass for p in parts])
    centres = np.array([p.mesh.center_mass for p in parts])          # trimesh: each part's own centroid
    expected = masses @ centres / masses.sum()
    p_com = com_in_construction_frame(s)
    assert np.allclose(p_com, expected, rtol=0, atol=1e-12)
    # Not the volume centroid: the dense head pulls the centre of mass up by centimetres.
    volume_centroid = trimesh.triangles.mass_properties(shape_parts(s)[1].triangles).center_mass
    assert p_com[2] - volume_centroid[2] > 0.03
    # Inertia: trimesh integrates each part about the common centre of mass directly (its own
    # parallel-axis transfer); the sum must equal ours.
    obj = shape_object(s, "hammer")
    direct = sum(trimesh.triangles.mass_properties(p.mesh.triangles, density=p.density, center_mass=p_com).inertia
                 for p in parts)
    assert np.allclose(obj.I_SScm_O, direct, rtol=0, atol=MASS_RTOL * np.abs(direct).max())
    assert obj.mass == pytest.approx(masses.sum(), rel=MASS_RTOL)


def test_box_mass_properties_are_closed_form():
    a, b, c = 0.2, 0.1, 0.05
    obj = shape_object(spec("box", extent=a, extents=[a, b, c], mode="solid"), "box")
    m = 1000.0 * a * b * c
    assert obj.mass == pytest.approx(m, rel=MASS_RTOL)
    expected = m / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    assert np.allclose(obj.I_SScm_O, expected, rtol=0, atol=MASS_RTOL * expected.max())


def test_hollow_box_is_the_outer_box_less_the_inner():
    a, b, c, t = 0.2, 0.1, 0.06, 0.004
    obj = shape_object(spec("box", extent=a, extents=[a, b, c], mode="hollow", wall=t), "carton")
    inner = np.array([a, b, c]) - 2 * t

    def solid(ext):
        m = 1000.0 * np.prod(ext)
        return m, m / 12 * (np.sum(np.square(ext)) * np.eye(3) - np.diag(np.square(ext)))

    (mo, Io), (mi, Ii) = solid(np.array([a, b, c])), solid(inner)
    assert obj.mass == pytest.approx(mo - mi, rel=MASS_RTOL)
    assert np.allclose(obj.I_SScm_O, Io - Ii, rtol=0, atol=MASS_RTOL * Io.max())


def test_heavy_base_lowers_the_centre_of_mass_by_the_lever_rule():
    h, f, k = 0.2, 0.25, 5.0
    s = spec("cylinder", extent=h, radius=0.04, height=h, mode="heavy_base", base_fraction=f, base_ratio=k)
    # Two slabs of one cross-section: masses k f and (1 - f), centres f h / 2 and (1 + f) h / 2.
    z = (k * f * f * h / 2 + (1 - f) * (1 + f) * h / 2) / (k * f + 1 - f)
    assert com_in_construction_frame(s) == pytest.approx([0.0, 0.0, z], abs=1e-12)


def test_polycube_matches_the_blocks_analytic_mass_properties():
    vox = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0], [2, 1, 1]]
    edge = 0.03
    ours = shape_object(spec("polycube", extent=3 * edge, voxels=vox), "p")
    blocks = polycube_object(np.array(vox), edge, 1000.0, "p")
    assert ours.mass == pytest.approx(blocks.mass, rel=MASS_RTOL)
    assert np.allclose(ours.I_SScm_O, blocks.I_SScm_O, rtol=0, atol=MASS_RTOL * blocks.I_SScm_O.max())
    def rows(v):
        return v[np.lexsort(v.T)]

    assert np.allclose(rows(ours.mesh_O.vertices), rows(blocks.mesh_O.vertices), rtol=0, atol=1e-12)


def test_a_heavy_voxel_pulls_the_centre_of_mass_toward_it():
    vox = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]
    s = spec("polycube", extent=0.12, voxels=vox, heavy_voxel=3, voxel_ratio=4.0)
    # Voxel centres 0.5..3.5 edges (edge 3 cm); weights 1, 1, 1, 4.
    x = (0.5 + 1.5 + 2.5 + 4 * 3.5) / 7 * 0.03
    assert com_in_construction_frame(s) == pytest.approx([x, 0.015, 0.015], abs=1e-12)


def overlapping_points(parts: list[Part], n: int = 1000) -> int:
    """Sample points in each pair of parts' bounding-box overlap (the only place the two can
    overlap); count those inside both."""
    rng, found = np.random.default_rng(0), 0
    for i in range(len(parts)):
        for j in range(i + 1, len(parts)):
            lo = np.maximum(parts[i].mesh.bounds[0], parts[j].mesh.bounds[0])
            hi = np.minimum(parts[i].mesh.bounds[1], parts[j].mesh.bounds[1])
            if np.any(hi <= lo):
                continue
            points = rng.uniform(lo, hi, size=(n, 3))
            found += int((parts[i].mesh.contains(points) & parts[j].mesh.contains(points)).sum())
    return found


@pytest.mark.parametrize("shape", [*UNION_SHAPES, "filled_cup", "filled_bottle"])
def test_parts_touch_but_never_overlap(unions, shape):
    """No point lies inside two parts, so summing the parts' mass properties needs no boolean union."""
    if shape.startswith("filled_"):
        s = next(x for x in shape_specs(4, {"revolved": 16})
                 if x["params"]["shape"] == shape[7:] and "fill_fraction" in x["params"])
    else:
        s = first_union(unions, shape)
    assert overlapping_points(shape_parts(s)[0]) == 0


def test_the_overlap_probe_finds_a_handle_pushed_into_the_mug(unions):
    cup, handle = shape_parts(first_union(unions, "mug"))[0][:2]
    pushed = Part(trimesh.Trimesh(handle.mesh.vertices - [0.002, 0.0, 0.0], handle.mesh.faces), handle.density)
    assert overlapping_points([cup, pushed]) > 0


# ---------------------------------------------------------------- analytic stable faces: closed forms
def rect_solid_angle(a, b, d):
    """Solid angle of a 2a x 2b rectangle seen from distance d above its centre."""
    return 4.0 * np.arcsin(a * b / np.sqrt((a * a + d * d) * (b * b + d * d)))


def test_box_rests_on_its_six_faces_with_solid_angle_probabilities():
    ext = np.array([0.24, 0.1, 0.06])
    obj = shape_object(spec("box", extent=0.24, extents=ext.tolist(), mode="solid"), "box")
    faces = stable_faces(obj.contact_points_O(CONTACT_POINTS))
    assert len(faces) == 6 and all(f.stable for f in faces)
    assert sum(f.probability for f in faces) == pytest.approx(1.0, abs=PROB_ATOL)
    for f in faces:
        axis = int(np.argmax(np.abs(f.normal_O)))
        a, b = (ext[j] / 2 for j in range(3) if j != axis)
        assert f.probability == pytest.approx(rect_solid_angle(a, b, ext[axis] / 2) / (4 * np.pi), abs=PROB_ATOL)


def test_cylinder_rests_on_its_caps_and_side_facets_on_one_great_circle():
    obj = shape_object(spec("cylinder", extent=0.12, radius=0.04, height=0.12, mode="solid"), "can")
    faces = [f for f in stable_faces(obj.contact_points_O(CONTACT_POINTS)) if f.stable]
    caps = [f for f in faces if abs(f.normal_O[2]) > 1 - 1e-12]
    sides = [f for f in faces if abs(f.normal_O[2]) < 1e-12]           # orthogonal to the axis
    assert sorted(np.sign(f.normal_O[2]) for f in caps) == [-1, 1]
    assert len(sides) == SECTIONS and len(caps) + len(sides) == len(faces)
    assert sum(f.probability for f in faces) == pytest.approx(1.0, abs=PROB_ATOL)
    # The side normals are evenly spaced round the circle, 360 / SECTIONS degrees apart.
    angles = np.sort(np.degrees(np.arctan2([f.normal_O[1] for f in sides], [f.normal_O[0] for f in sides])))
    assert np.allclose(np.diff(angles), 360 / SECTIONS, atol=1e-9)
    # Each cap: a 36-gon of circumradius r seen from h/2; the sides share the rest equally.
    assert caps[0].probability == pytest.approx(caps[1].probability, abs=PROB_ATOL)
    assert np.allclose([f.probability for f in sides], sides[0].probability, atol=PROB_ATOL)


# ---------------------------------------------------------------- pybullet's random objects
@needs_pybullet_data
def test_random_urdf_pieces_are_closed_and_the_bad_file_is_refused():
    pieces, digest = load_random_urdf(17)
    assert len(pieces) == 9 and all(p.is_watertight and p.volume > 0 for p in pieces)
    assert len(digest) == 16
    with pytest.raises(ValueError, match="168.obj"):
        load_random_urdf(168)                     # NaN vertices and quads


@needs_pybullet_data
def test_random_urdf_spec_refuses_a_changed_file():
    s = shape_specs(0, {"random_urdf": 1})[0]
    s["params"]["sha256"] = "0" * 16
    with pytest.raises(ValueError, match=str(random_urdf_path(s["params"]["index"]).name)):
        shape_object(s, s["id"])


@needs_pybullet_data
def test_a_dense_piece_pulls_the_centre_of_mass_toward_it():
    s = next(x for x in shape_specs(0, {"random_urdf": 20}) if "dense_piece" in x["params"])
    parts = shape_parts(s)[0]
    piece = parts[s["params"]["dense_piece"]].mesh.center_mass
    uniform = combined_mass_properties([Part(p.mesh, 1.0) for p in parts])[1]
    com = com_in_construction_frame(s)
    assert np.linalg.norm(com - piece) < np.linalg.norm(uniform - piece) - 1e-4


def test_random_urdf_without_pybullet_data_says_what_to_install(monkeypatch):
    monkeypatch.setattr(random_urdfs.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(FileNotFoundError, match="pip install pybullet"):
        shape_specs(0, {"random_urdf": 2})


# ---------------------------------------------------------------- polycubes
def test_polycubes_are_small_blocks_disjoint_from_the_blocks_sets():
    specs = shape_specs(0, {"polycube": 20})
    sizes = Counter(len(s["params"]["voxels"]) for s in specs)
    assert set(sizes) == set(POLYCUBE_VOXELS) and sizes == {4: 2, 5: 5, 6: 13}
    keys = [json.dumps(sorted(s["params"]["voxels"])) for s in specs]
    assert len(set(keys)) == len(keys)


# ---------------------------------------------------------------- splits and errors
def test_split_is_by_object_per_family_and_seeded():
    specs = shape_specs(0, {"box": 20, "cone": 7})
    a = split_shapes(specs, (0.85, 0.15, 0.0), seed=0)
    assert a == split_shapes(specs, (0.85, 0.15, 0.0), seed=0)
    assert "split" not in specs[0]                       # copies: the input is untouched
    by = Counter((s["family"], s["split"]) for s in a)
    assert by == {("box", "train"): 17, ("box", "val"): 3, ("cone", "train"): 6, ("cone", "val"): 1}
    assert [s["split"] for s in split_shapes(specs, (0.85, 0.15, 0.0), seed=1)] != [s["split"] for s in a]
    with pytest.raises(ValueError, match="summing to 1"):
        split_shapes(specs, (0.8, 0.1, 0.0), seed=0)


def test_bad_counts_and_specs_name_the_problem():
    with pytest.raises(ValueError, match="teapot"):
        shape_specs(0, {"teapot": 3})
    with pytest.raises(ValueError, match="box"):
        shape_specs(0, {"box": -1})
    with pytest.raises(ValueError, match="box_test.*radius"):
        shape_object(spec("disc", extent=0.1, thickness=0.01) | {"id": "box_test"}, "x")
    with pytest.raises(ValueError, match="unknown shape family"):
        shape_object(spec("box", extent=0.1) | {"family": "teapot"}, "x")
    with pytest.raises(ValueError, match="pool has only"):
        shape_specs(0, {"polycube": 400})

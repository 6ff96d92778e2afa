"""A user's mesh file as the station's object (issue 37, section 4): units, mass, start pose, broken files."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

pytest.importorskip("pydrake")

from fliptosee.cli import main
from fliptosee.geometry.objects import HullMassWarning
from fliptosee.robot.config import StationConfig
from fliptosee.robot.station import make_object, start_pose_W

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "configs" / "demo_tiny.yaml"
EXTENTS = np.array([0.05, 0.06, 0.08])   # m: the box every test writes
OFFSET = np.array([0.3, -0.2, 0.1])      # m: the file's frame is not at the centre of mass


def box_file(path: Path, scale: float = 1.0) -> Path:
    """A closed box of EXTENTS (times ``scale``), centred at OFFSET (times ``scale``), written to ``path``."""
    box = trimesh.creation.box(extents=EXTENTS * scale)
    box.apply_translation(OFFSET * scale)
    box.export(path)
    return path


def box_inertia(mass: float) -> np.ndarray:
    """The closed form: I_xx = m (b^2 + c^2) / 12, and so on; no products of inertia."""
    a, b, c = EXTENTS
    return mass / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".off", ".glb"])
def test_a_box_mesh_loads_with_its_closed_form_mass_and_inertia(tmp_path, suffix):
    path = box_file(tmp_path / f"box{suffix}")
    obj = make_object(StationConfig(object=str(path)))
    mass = 500.0 * EXTENTS.prod()                          # the default density, 500 kg/m^3
    # STL and GLB store float32 vertices: 1e-6 relative covers their round-off.
    assert obj.name == f"box{suffix}"
    assert obj.mass == pytest.approx(mass, rel=1e-6)
    np.testing.assert_allclose(obj.I_SScm_O, box_inertia(mass), rtol=1e-5, atol=1e-12)
    # Frame O is the file's frame moved to the centre of mass: the box's own extents, centred.
    np.testing.assert_allclose(obj.mesh_O.bounds, [-EXTENTS / 2, EXTENTS / 2], atol=1e-7)


def test_density_and_mass_set_the_mass_and_the_inertia_scales_with_it(tmp_path):
    path = str(box_file(tmp_path / "box.obj"))
    dense = make_object(StationConfig(object=path, density=1000.0))
    assert dense.mass == pytest.approx(1000.0 * EXTENTS.prod(), rel=1e-12)
    given = make_object(StationConfig(object=path, mass=0.3))
    assert given.mass == 0.3
    np.testing.assert_allclose(given.I_SScm_O, box_inertia(0.3), rtol=1e-9, atol=1e-15)
    with pytest.raises(ValueError, match="StationConfig.mass must be positive, got -1"):
        StationConfig(object=path, mass=-1.0)


def test_a_millimetre_mesh_with_mesh_scale_is_the_metre_mesh(tmp_path):
    metres = make_object(StationConfig(object=str(box_file(tmp_path / "box_m.obj"))))
    mm = make_object(StationConfig(object=str(box_file(tmp_path / "box_mm.obj", 1000.0)), mesh_scale=0.001))
    # OBJ keeps about 8 significant digits, of millimetres here: relative 1e-7.
    assert mm.mass == pytest.approx(metres.mass, rel=1e-7)
    np.testing.assert_allclose(mm.I_SScm_O, metres.I_SScm_O, rtol=1e-6, atol=1e-13)
    np.testing.assert_allclose(mm.mesh_O.bounds, metres.mesh_O.bounds, atol=1e-9)
    with pytest.raises(ValueError, match=r"mesh_scale applies to a mesh file object only.*'l_block'"):
        StationConfig(object="l_block", mesh_scale=0.001)


def test_a_mesh_starts_on_its_most_stable_face_as_a_ycb_scan_does(tmp_path):
    """The largest face (6 x 8 cm) is the most probable: the 5 cm edge stands vertical, the
    centre of mass 2.5 cm up plus the 1 mm clearance and the 1 mm contact spheres."""
    config = StationConfig(object=str(box_file(tmp_path / "box.stl")), start_yaw_deg=0.0)
    X_WO = start_pose_W(make_object(config), config)
    assert abs(X_WO.rotation().matrix()[2, 0]) == pytest.approx(1.0, abs=1e-9)   # x_O along z_W
    np.testing.assert_allclose(X_WO.translation(), [*config.object_xy, 0.027], atol=1e-7)


def test_an_open_mesh_gets_its_hull_mass_properties_with_a_warning(tmp_path):
    box = trimesh.creation.box(extents=EXTENTS)
    box.update_faces(np.arange(len(box.faces) - 1))         # one triangle missing: a hole
    box.apply_translation(OFFSET)
    box.export(tmp_path / "open.obj")
    with pytest.warns(HullMassWarning, match="open.obj: not a closed surface"):
        obj = make_object(StationConfig(object=str(tmp_path / "open.obj")))
    mass = 500.0 * EXTENTS.prod()                           # the hull is the closed box
    assert obj.mass == pytest.approx(mass, rel=1e-9)
    np.testing.assert_allclose(obj.I_SScm_O, box_inertia(mass), rtol=1e-9, atol=1e-15)
    assert len(obj.mesh_O.faces) == 11                      # the file's triangles, for rendering


def test_the_cli_warns_of_an_open_mesh_on_one_line_before_the_station_is_built(tmp_path, monkeypatch, capsys):
    from fliptosee.robot import station

    box = trimesh.creation.box(extents=EXTENTS)
    box.update_faces(np.arange(len(box.faces) - 1))
    box.export(tmp_path / "open.stl")

    def stop(*args, **kwargs):
        raise ValueError("station not built in this test")

    monkeypatch.setattr(station, "make_station", stop)
    code = main(["demo", "--config", str(TINY), "--out-dir", str(tmp_path / "out"),
                 "--set", f"station.object={tmp_path / 'open.stl'}"])
    assert code == 2
    assert capsys.readouterr().err.splitlines() == [
        f"fliptosee: warning: {tmp_path / 'open.stl'}: not a closed surface (open), so its centre of mass "
        f"and inertia are those of its convex hull",
        "fliptosee: error: station not built in this test"]


def _single_triangle(path: Path) -> None:
    trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], [[0, 1, 2]]).export(path)


# Each case: how the file is made (None: not at all), and what the one error line says after the name.
BROKEN = {
    "missing": ("missing.obj", None, "mesh file not found: missing.obj"),
    "empty": ("empty.stl", lambda p: p.write_bytes(b""), "empty.stl: no triangles (an empty or unreadable .stl file)"),
    "garbage": ("garbage.ply", lambda p: p.write_bytes(bytes(range(256)) * 4),
                "garbage.ply: unreadable .ply mesh (ValueError: Not a ply file!)"),
    "a single triangle": ("triangle.stl", _single_triangle,
                          "triangle.stl: no volume (its 3 vertices are flat or collinear)"),
    "a 5 m box": ("big.obj", lambda p: trimesh.creation.box(extents=(5.0, 0.5, 0.5)).export(p),
                  "big.obj: 5 m across after scaling by 1, outside 0.01-1 m (units must be metres: a millimetre "
                  "mesh needs scale 0.001, station.mesh_scale)"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_a_broken_mesh_is_one_error_line_naming_it_before_the_station_is_built(tmp_path, monkeypatch, case):
    """Through the CLI, with the path relative to the working directory (as every --set value):
    exit 2, one line, nothing on stdout (not even step 0); in-process the station is never built."""
    from fliptosee.config import load_config
    from fliptosee.robot import station
    from fliptosee.robot.config import DemoConfig
    from fliptosee.robot.demo import run

    name, make, message = BROKEN[case]
    if make is not None:
        make(tmp_path / name)
    cmd = [sys.executable, "-m", "fliptosee.cli", "demo", "--config", str(TINY), "--out-dir", str(tmp_path / "out"),
           "--set", f"station.object={name}"]
    bad = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=120, check=False)
    assert bad.returncode == 2, bad.stderr
    assert bad.stderr.splitlines() == [f"fliptosee: error: {message}"]
    assert bad.stdout == ""

    def never(*args, **kwargs):
        raise AssertionError("the station was built")

    monkeypatch.setattr(station, "make_station", never)
    monkeypatch.chdir(tmp_path)
    with pytest.raises((ValueError, FileNotFoundError), match=name):
        run(load_config(DemoConfig, TINY, [f"out_dir={tmp_path / 'out'}", f"station.object={name}"]), progress=False)


def test_a_mesh_path_in_a_config_file_is_read_from_its_folder_and_a_name_is_left_alone(tmp_path, monkeypatch):
    from fliptosee.config import load_config
    from fliptosee.robot.config import DemoConfig

    box_file(tmp_path / "box.stl")
    (tmp_path / "mine.yaml").write_text("station:\n  object: box.stl\n")
    (tmp_path / "named.yaml").write_text("station:\n  object: l_small\n")
    monkeypatch.chdir(REPO)                                # another folder than the config's
    assert load_config(DemoConfig, tmp_path / "mine.yaml").station.object == str(tmp_path / "box.stl")
    assert load_config(DemoConfig, tmp_path / "named.yaml").station.object == "l_small"

"""Typed configs of the regrasp station and the demo (YAML in ``configs/demo*.yaml``).

Loaded with :func:`fliptosee.config.load_config` (YAML plus dotted ``key=value``
overrides); ``__post_init__`` raises ``ValueError`` naming the bad field.
Frames: W is the world (table top is z = 0, +z up); positions are metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fliptosee.config import INPUT_PATH
from fliptosee.geometry.objects import is_mesh_path
from fliptosee.named_weights import is_weights_name

GRIPPER_CONTACTS = ("decomposition", "hull")   # StationConfig.gripper_contact


def _positive(cfg, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and value > 0):
            raise ValueError(f"{type(cfg).__name__}.{name} must be positive, got {value!r}")


def _vector(cfg, name: str, n: int) -> None:
    value = getattr(cfg, name)
    if len(value) != n or not all(np.isfinite(float(x)) for x in value):
        raise ValueError(f"{type(cfg).__name__}.{name} must be {n} finite numbers, got {value!r}")


@dataclass(frozen=True)
class CameraConfig:
    """A Zivid 2 M70-like depth camera, scaled down for speed.

    Zivid 2 M70 (data sheet, approximate): 1944 x 1200 px, field of view about
    57 x 37 deg (770 x 480 mm at its 700 mm focus distance).  The default keeps the
    field of view and divides the resolution by 4 (486 x 300 px): ~1.6 mm per pixel at
    0.7 m, ample for a 5 mm coverage tolerance.

    Attributes:
        width, height: pixels.  fov_y_deg: vertical field of view (deg).
        position_W: camera centre p_WK (m).  target_W: point it looks at (m).
        depth_min, depth_max: valid depth range (m); outside it pixels are invalid.
    """

    width: int = 486
    height: int = 300
    fov_y_deg: float = 37.0
    position_W: tuple[float, float, float] = (1.10, 0.26, 0.50)
    target_W: tuple[float, float, float] = (0.65, 0.0, 0.03)
    depth_min: float = 0.25
    depth_max: float = 1.5

    def __post_init__(self):
        _positive(self, "width", "height", "fov_y_deg", "depth_min", "depth_max")
        _vector(self, "position_W", 3)
        _vector(self, "target_W", 3)
        if self.depth_min >= self.depth_max:
            raise ValueError(f"CameraConfig.depth_min ({self.depth_min}) must be < depth_max ({self.depth_max})")


@dataclass(frozen=True)
class StationConfig:
    """The simulated station: UR10e + RG6 on a table, one object, one fixed depth camera.

    Attributes:
        object: ``l_block`` / ``l_small`` (embedded polycubes), a YCB id (needs ``ycb_dir``
            or ``$FLIPTOSEE_YCB_DIR``), or a mesh file of one's own (``.obj``, ``.stl``, ``.ply``,
            ``.off``, ``.glb``; :func:`fliptosee.geometry.objects.mesh_file_object`).  A mesh file
            is read in metres times ``mesh_scale``, in its own frame; it must be 1 cm to 1 m
            across after scaling.  A closed surface gives its own centre of mass and inertia;
            an open one (a scan with holes, a triangle soup) those of its convex hull, with a
            warning on stderr.  It starts resting on its ``start_face`` (as a YCB scan: the
            hull's stable faces merged as in ``configs/ycb.yaml``).  A broken file (missing,
            unreadable, empty, flat, out of size) is refused before the station is built.
            A relative path in a config file is read from the file's folder, then its
            repository, as the other input paths (``INPUT_PATH``); on the command line, from
            the working directory.
        ycb_dir: YCB mesh root.  voxel_edge: polycube voxel edge (m).
        density: kg/m^3, uniform, for every object (YCB scans: see
            :data:`fliptosee.geometry.ycb.DEFAULT_DENSITY`).
        mass: kg; when set, the object's mass, in place of the one ``density`` gives (the
            inertia scales with it: the density stays uniform).  None: from ``density``.
        mesh_scale: metres per unit of a mesh file (0.001 for a millimetre mesh); 1 otherwise.
        object_xy: where the object starts on the table (m).  start_yaw_deg: its yaw (deg).
        start_face: index of the starting stable face, by decreasing quasi-static probability.
        time_step: SAP step (s).  friction: object-table Coulomb friction.
        pad_friction: finger-pad friction.  contact_stiffness: point-contact stiffness (N/m).
        contact_relaxation_time: SAP's contact damping (s): the time constant of the linear
            Kelvin-Voigt dissipation (SAP ignores Hunt-Crossley dissipation) of the object's
            and the finger pads' geometry; 0.1 s is SceneGraph's default, which the drop
            plant and the model files' geometry (table top, arm and gripper links) use.
        arm_kp, arm_kd: joint PD gains of the arm (N m/rad, N m s/rad).
        grip_force: RG6 gripping force (N, data sheet range 25-120): the finger actuator's
            effort limit, at which its PD force saturates when closing on an object of any
            width (the closing target lies beyond closed; ``station.GripperCommand``).  The
            right finger is coupled to the actuated left one, so each pad presses with half.
        crop_min_W, crop_max_W: the box that segments the object's points from the scene.
        gripper_contact: what of a YCB scan the finger pads touch: ``decomposition``, the V-HACD
            convex pieces that ship with it (a bowl's rim can be pinched: the default, for
            fidelity), or ``hull``, its convex hull (a bowl is solid; a convex object's exact
            surface, where the pieces sit ~1 mm inside the scan: BUILD-NOTES compares the two).
            A user's mesh always gives its hull, a polycube its voxels.
    """

    object: str = field(default="l_block", metadata={**INPUT_PATH, "when": is_mesh_path})
    ycb_dir: str | None = field(default=None, metadata=INPUT_PATH)
    voxel_edge: float = 0.04
    density: float = 500.0
    mass: float | None = None
    mesh_scale: float = 1.0
    object_xy: tuple[float, float] = (0.65, 0.0)
    start_yaw_deg: float = 20.0
    start_face: int = 0
    time_step: float = 0.002
    friction: float = 0.5
    pad_friction: float = 1.0
    contact_stiffness: float = 5e4
    contact_relaxation_time: float = 0.1
    arm_kp: float = 4000.0
    arm_kd: float = 300.0
    grip_force: float = 60.0
    crop_min_W: tuple[float, float, float] = (0.30, -0.40, 0.004)
    crop_max_W: tuple[float, float, float] = (1.00, 0.40, 0.40)
    gripper_contact: str = "decomposition"
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self):
        if not isinstance(self.object, str) or not self.object:
            raise ValueError(f"StationConfig.object must be a non-empty name, got {self.object!r}")
        _positive(self, "voxel_edge", "density", "time_step", "friction", "pad_friction",
                  "contact_stiffness", "contact_relaxation_time", "arm_kp", "arm_kd", "grip_force")
        if not 25.0 <= self.grip_force <= 120.0:
            raise ValueError(f"StationConfig.grip_force must be within the RG6's 25-120 N (data sheet), "
                             f"got {self.grip_force!r}")
        if self.gripper_contact not in GRIPPER_CONTACTS:
            raise ValueError(f"StationConfig.gripper_contact must be {'|'.join(GRIPPER_CONTACTS)}, "
                             f"got {self.gripper_contact!r}")
        if self.mass is not None:
            _positive(self, "mass")
        _positive(self, "mesh_scale")
        if self.mesh_scale != 1.0 and not is_mesh_path(self.object):
            raise ValueError(f"StationConfig.mesh_scale applies to a mesh file object only, got "
                             f"mesh_scale={self.mesh_scale!r} with object {self.object!r}")
        _vector(self, "object_xy", 2)
        _vector(self, "crop_min_W", 3)
        _vector(self, "crop_max_W", 3)
        if not all(a < b for a, b in zip(self.crop_min_W, self.crop_max_W)):
            raise ValueError(f"StationConfig.crop_min_W must be below crop_max_W on every axis, "
                             f"got {self.crop_min_W!r} and {self.crop_max_W!r}")
        if self.start_face < 0:
            raise ValueError(f"StationConfig.start_face must be >= 0, got {self.start_face}")
        if self.time_step > 0.005:
            raise ValueError(f"StationConfig.time_step must be <= 0.005 s for stable grasps, got {self.time_step}")


@dataclass(frozen=True)
class PlannerConfig:
    """Feasibility checking of regrasps (``fliptosee.robot.planning``).

    Attributes:
        place_region_min, place_region_max: (x, y) box where placements are sampled (m).
        placement_samples: (yaw, position) samples per proposal, ranked by visibility.
        max_attempts: (grasp, placement) pairs checked with IK per proposal before giving up.
        ik_starts: random restarts per IK after the seeded one.
        min_distance: collision clearance (m) required of IK and trajectories.
        pregrasp_distance: retreat along the approach before grasping / after placing (m).
        lift_height: lift above the grasp (m).
        kto_control_points: B-spline control points of each trajectory.
        kto_collision_samples: path samples checked for collision.
        max_grasps: best-scored antipodal grasps kept.
        approach_limit_deg: grasps are sampled, and planned at pick and at place, with the
            approach within this of straight down (deg; 90 = horizontal, a side grasp; up to
            120).
        place_gap: place by contact: the predicted support face is lowered to this height
            above the table (m) before the gripper opens.
        max_intermediate: intermediate placements per exploration step when no single
            pick-and-place reaches an unvisited proposal (0: never search;
            :mod:`fliptosee.robot.regrasp_graph`).  Their cost is a planner per reached
            intermediate and a feasibility check per edge tested.
        max_intermediate_nodes: candidate intermediate placements per search.
        weight_by_p_stable: choose among feasible proposals by visibility gain times the prior's
            calibrated P(stable face) (``Proposal.p_stable``) instead of the gain alone.  Off:
            with the blocks-trained prior it cost the station sweep 5.9 points of executed steps
            (58.8 -> 52.9 %) and 2.5 of settled ones (BUILD-NOTES, robot/).
        min_support_area: among feasible proposals, those whose plan rests the object on a
            stable face of the cumulative hull at least this large (m^2) go first, by visibility
            gain; the others follow, by gain (0: the gain alone).  Of a 17-object probe's
            executed steps, all 14 placed on a hull face under 4 cm^2 (sponge end, padlock,
            cups, duplo sides) tipped over after release, and none of the 15 on a larger one.
        push_overhang: a push (:mod:`fliptosee.robot.push`) slides the object across the table,
            perpendicular to the table's -y edge (``station.TABLE_TOP_W``), until its hull
            reaches this far beyond the edge (m), or less where that would leave the centre of
            mass within ``planning.EDGE_COM_MARGIN`` of it.  Pinched 9 mm from its rim (a 4 cm overhang)
            the YCB plate slipped out when turned; over 7 cm, it turned over.
        push_height: height above the table of the pusher's contact, the leading bottom edge of
            the closed fingers (m): low, so the object slides without tipping.
        push_tilt_deg: the pusher leans this far from vertical with its fingertips leading (deg),
            so only that edge touches an upright side (0: the fingers' whole front face).
        push_speed: the pusher's peak speed (m/s), on a smooth-step profile.
        slide: when neither one pick-and-place nor a regrasp sequence reaches an unvisited
            proposal, push the object to the table's -y edge (y = -0.30 m,
            ``station.TABLE_TOP_W``, at the margin of the camera's view), observe it there, pinch the overhang,
            turn it and put it down at the edge again (:meth:`fliptosee.robot.regrasp.Explorer.step`).
        edge_yaw_samples: placements checked per proposal for a pinch of the overhang: the object
            stays where it is, at evenly spaced yaws (its gripper must stay beyond the edge).
    """

    place_region_min: tuple[float, float] = (0.55, -0.12)
    place_region_max: tuple[float, float] = (0.72, 0.12)
    placement_samples: int = 6
    max_attempts: int = 4
    ik_starts: int = 2
    min_distance: float = 0.004
    pregrasp_distance: float = 0.08
    lift_height: float = 0.15
    kto_control_points: int = 8
    kto_collision_samples: int = 16
    max_grasps: int = 24
    approach_limit_deg: float = 100.0
    place_gap: float = 0.003
    max_intermediate: int = 2
    max_intermediate_nodes: int = 4
    weight_by_p_stable: bool = False
    min_support_area: float = 4e-4
    push_overhang: float = 0.07
    push_height: float = 0.011
    push_tilt_deg: float = 10.0
    push_speed: float = 0.08
    slide: bool = True
    edge_yaw_samples: int = 12

    def __post_init__(self):
        _vector(self, "place_region_min", 2)
        _vector(self, "place_region_max", 2)
        if any(a > b for a, b in zip(self.place_region_min, self.place_region_max)):
            raise ValueError(f"PlannerConfig.place_region_min {self.place_region_min} must be <= "
                             f"place_region_max {self.place_region_max}")
        _positive(self, "placement_samples", "max_attempts", "min_distance",
                  "pregrasp_distance", "lift_height", "kto_control_points",
                  "kto_collision_samples", "max_grasps", "approach_limit_deg", "place_gap", "edge_yaw_samples")
        if self.approach_limit_deg > 120.0:
            raise ValueError(f"PlannerConfig.approach_limit_deg must be <= 120 (beyond it the gripper comes "
                             f"from under the object), got {self.approach_limit_deg!r}")
        if self.ik_starts < 0:
            raise ValueError(f"PlannerConfig.ik_starts must be >= 0, got {self.ik_starts}")
        if not self.min_support_area >= 0:
            raise ValueError(f"PlannerConfig.min_support_area must be >= 0 (m^2), got {self.min_support_area!r}")
        if self.max_intermediate < 0:
            raise ValueError(f"PlannerConfig.max_intermediate must be >= 0, got {self.max_intermediate}")
        if self.max_intermediate_nodes < 1:
            raise ValueError(f"PlannerConfig.max_intermediate_nodes must be >= 1, got {self.max_intermediate_nodes}")
        _positive(self, "push_overhang", "push_height", "push_speed")
        if not 0.0 <= self.push_tilt_deg <= 45.0:
            raise ValueError(f"PlannerConfig.push_tilt_deg must be within 0-45 (beyond it the fingertips "
                             f"dig into the table before they meet the object), got {self.push_tilt_deg!r}")
        if self.push_speed > 0.3:
            raise ValueError(f"PlannerConfig.push_speed must be <= 0.3 m/s (a quasi-static push), "
                             f"got {self.push_speed!r}")
        if self.kto_control_points < 4:
            raise ValueError(f"PlannerConfig.kto_control_points must be >= 4 (cubic B-spline), "
                             f"got {self.kto_control_points}")


@dataclass(frozen=True)
class DemoConfig:
    """``fliptosee demo``: sequential exploratory regrasps.

    Attributes:
        regrasps: exploratory regrasps to attempt.
        method: proposal method: ``vmf`` (the learned prior; the default) or a geometric
            baseline (``chsa``, ``bbf``, ``rpf``, ``flip``, ``random``).
        weights: ``model.pt`` checkpoint for ``vmf`` (relative in a config file: read from the
            file's folder or repository, :mod:`fliptosee.config`), or the name of committed
            weights (``vmf_blocks``, :mod:`fliptosee.named_weights`); None: the committed
            ``fliptosee/weights/vmf_blocks.pt`` (a missing file is a FileNotFoundError when
            the demo starts).  Refused with a geometric method (they take none).
        k: proposals per step.  ranking: ``density|robustness|joint`` (``vmf`` only).
        hull: the observed hull check on the prior's proposals (``vmf`` only; see
            :meth:`fliptosee.prior.PlacementPrior.propose_batch`).
        mirror: the mirror average of the prior's proposals (``vmf`` only; see there too).
        max_tries: proposals executed per step at most when execution fails.
        html: static Meshcat replay written here (None: no Meshcat at all).
        out_dir: PNGs of the cumulative cloud per step go here.  Both default under
            ``runs/demo/`` (git-ignored), relative to the working directory.
        json: the run's record as JSON (:func:`fliptosee.robot.demo.demo_record`) is written
            here, atomically, relative to the working directory (None: not written).
        meshcat: serve Meshcat live on localhost and wait for Ctrl-C at the end.
        settle_time: simulated seconds to let the object settle after release.
        registration: ``estimate`` (free-space-consistency search + ICP around the planned
            motion; the simulator pose only when no estimate is consistent) or ``simulator``
            (ground-truth poses, to separate registration error from exploration).
        seed: the run's one seed (planning samples and random proposals derive from it).
    """

    regrasps: int = 2
    method: str = "vmf"
    weights: str | None = field(default=None, metadata={**INPUT_PATH, "when": lambda v: not is_weights_name(v)})
    k: int = 5
    ranking: str = "joint"
    hull: bool = False
    mirror: bool = False
    max_tries: int = 3
    html: str | None = "runs/demo/demo.html"
    out_dir: str = "runs/demo"
    json: str | None = None
    meshcat: bool = False
    settle_time: float = 1.5
    registration: str = "estimate"
    seed: int = 0
    station: StationConfig = field(default_factory=StationConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self):
        if self.regrasps < 0:
            raise ValueError(f"DemoConfig.regrasps must be >= 0, got {self.regrasps}")
        _positive(self, "k", "max_tries", "settle_time")
        if self.method == "vmf" and self.k > 20:
            raise ValueError(f"DemoConfig.k must be <= 20 with method vmf (the prior proposes at most 20), got {self.k}")
        if self.registration not in ("estimate", "simulator"):
            raise ValueError(f"DemoConfig.registration must be estimate|simulator, got {self.registration!r}")
        if self.ranking not in ("density", "robustness", "joint"):
            raise ValueError(f"DemoConfig.ranking must be density|robustness|joint, got {self.ranking!r}")
        known = ("vmf", "chsa", "bbf", "rpf", "flip", "random")
        if self.method not in known:
            raise ValueError(f"DemoConfig.method must be one of {'|'.join(known)}, got {self.method!r}")
        for f in ("hull", "mirror"):
            v = getattr(self, f)
            if not isinstance(v, bool) or (v and self.method != "vmf"):
                raise ValueError(f"DemoConfig.{f} must be a bool, and true only with method vmf, "
                                 f"got {f}={v!r} with method {self.method!r}")
        if self.weights is not None and (not isinstance(self.weights, str) or not self.weights):
            raise ValueError(f"DemoConfig.weights must be a checkpoint path or null, got {self.weights!r}")

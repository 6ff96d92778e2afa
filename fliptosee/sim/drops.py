"""Drops, settling, tilt perturbations and proposal verification in a :class:`DropScene`.

All functions are plain functions over a scene (no LeafSystem is needed: the
object only falls).  Every random draw comes from an explicit generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from scipy.spatial.transform import Rotation

from fliptosee.config import SettleCriteria
from fliptosee.geometry.rotations import GRAVITY_W, angle_between, axis_angle_to_matrix, resting_rotation
from fliptosee.sim.plant import DropScene, set_object_pose


@dataclass(frozen=True)
class SettleResult:
    """Outcome of one simulation.

    Attributes:
        settled: the object met :class:`SettleCriteria` before ``max_time``.
        R_WO: (3, 3) final orientation.
        n_O: (3,) final support normal in O, ``R_WO^T g``.
        time: simulated seconds until settled (or ``max_time``).
    """

    settled: bool
    R_WO: np.ndarray
    n_O: np.ndarray
    time: float


def release_height(hull_O: np.ndarray, R_WO: np.ndarray, sphere_radius: float, clearance: float) -> float:
    """The height of O at which, turned by ``R_WO``, the lowest of the contact spheres at
    ``hull_O`` (H, 3) is ``clearance`` above the table."""
    return clearance - ((hull_O @ R_WO.T)[:, 2].min() - sphere_radius)   # this order: the tables' drops, bit for bit


def release_pose(scene: DropScene, R_WO: np.ndarray, clearance: float) -> RigidTransform:
    """Pose with orientation ``R_WO`` whose lowest contact sphere is ``clearance`` above the table."""
    z = release_height(scene.hull_O, R_WO, scene.config.sphere_radius, clearance)
    return RigidTransform(RotationMatrix(R_WO), [0.0, 0.0, z])


def simulate_until_settled(scene: DropScene, X_WO: RigidTransform, criteria: SettleCriteria) -> SettleResult:
    """Release the object at rest at ``X_WO`` and step until it settles or time runs out."""
    set_object_pose(scene, X_WO)
    plant, simulator = scene.plant, scene.simulator
    context = scene.plant_context
    dt = scene.config.time_step * criteria.check_every
    contact_height = scene.config.sphere_radius + criteria.contact_tol
    t, still = 0.0, 0.0
    settled = False
    while t < criteria.max_time - 1e-9:
        t = min(t + dt, criteria.max_time)
        simulator.AdvanceTo(t)
        v = plant.GetVelocities(context)  # [w_WO, v_WO]
        X = plant.EvalBodyPoseInWorld(context, scene.body)
        z_low = (scene.hull_O @ X.rotation().matrix().T)[:, 2].min() + X.translation()[2]
        if (np.linalg.norm(v[3:]) < criteria.v_tol and np.linalg.norm(v[:3]) < criteria.w_tol
                and z_low < contact_height):
            still += dt
            if still >= criteria.hold_time - 1e-9:
                settled = True
                break
        else:
            still = 0.0
    R_WO = X.rotation().matrix()
    return SettleResult(settled, R_WO, R_WO.T @ GRAVITY_W, t)


def random_drops_seeded(scene: DropScene, n_drops: int, object_seed: int, clearance: float,
                        criteria: SettleCriteria) -> list[SettleResult]:
    """Drop from ``n_drops`` uniformly random orientations, ``clearance`` above the table.

    Drop t draws its orientation from ``SeedSequence([object_seed, t])``, so any
    single drop can be replayed on its own.
    """
    results = []
    for t in range(n_drops):
        rng = np.random.default_rng(np.random.SeedSequence([object_seed, t]))
        R_WO = Rotation.random(random_state=rng).as_matrix()
        results.append(simulate_until_settled(scene, release_pose(scene, R_WO, clearance), criteria))
    return results


def tilt_directions(n_dirs: int) -> np.ndarray:
    """(n_dirs, 3) evenly spaced horizontal unit tilt axes in W."""
    a = 2.0 * np.pi * np.arange(n_dirs) / n_dirs
    return np.stack([np.cos(a), np.sin(a), np.zeros(n_dirs)], axis=1)


# Numerical slack (rad) on the "within eps of the perturbed target" check.  A
# tilt equal to eps puts an object that returns exactly onto its face exactly
# eps from the tilted target, and contact-sphere settling adds ~0.1 deg of
# noise; without the slack a unit cube would score 14/16 instead of 1.
TARGET_SLACK = np.deg2rad(0.5)


def mode_robustness(scene: DropScene, n_O: np.ndarray, tilts_deg: tuple[float, ...], n_dirs: int,
                    eps_rad: float, clearance: float, criteria: SettleCriteria) -> float:
    """Fraction of tilt perturbations of a resting mode that settle back into it.

    The object rests on ``n_O``, is tilted by each angle about each of ``n_dirs``
    horizontal axes, and released ``clearance`` above the table.  A trial
    succeeds if it settles with support normal within ``eps_rad`` of the
    original mode and within ``eps_rad`` (+ :data:`TARGET_SLACK`) of the
    perturbed target (the tilted pose's normal).
    """
    R_rest = resting_rotation(n_O)
    ok = 0
    for tilt in tilts_deg:
        for axis in tilt_directions(n_dirs):
            R_tilted = axis_angle_to_matrix(axis, np.deg2rad(tilt)) @ R_rest
            n_target = R_tilted.T @ GRAVITY_W
            r = simulate_until_settled(scene, release_pose(scene, R_tilted, clearance), criteria)
            ok += bool(r.settled and angle_between(r.n_O, n_target) <= eps_rad + TARGET_SLACK
                       and angle_between(r.n_O, n_O) <= eps_rad)
    return ok / (len(tilts_deg) * n_dirs)


@dataclass(frozen=True)
class Verification:
    """Outcome of physically checking one proposed support normal.

    Attributes:
        success: settled, within eps of the proposal, and not back on the current face.
        settled: the simulation reached static equilibrium.
        n_settled_C: (3,) settled support normal, in the observation frame of the current placement.
        reason: ``"ok"``, ``"did not settle"``, ``"landed elsewhere"`` or ``"same face"``.
    """

    success: bool
    settled: bool
    n_settled_C: np.ndarray
    reason: str


def verify_proposal(scene: DropScene, R_WO_current: np.ndarray, n_C: np.ndarray, eps_rad: float,
                    clearance: float, criteria: SettleCriteria) -> Verification:
    """Rotate the object so proposal ``n_C`` points along gravity, drop it, and judge the result.

    Args:
        R_WO_current: (3, 3) the object's current placement; the observation frame C
            is world-aligned, so ``n_O = R_WO_current^T n_C``.
        n_C: (3,) unit proposed support normal in C.
    """
    n_C = np.asarray(n_C, dtype=float)
    if n_C.shape != (3,) or not np.all(np.isfinite(n_C)) or np.linalg.norm(n_C) < 1e-9:
        raise ValueError(f"proposal must be a finite non-zero 3-vector, got {n_C}")
    n_C = n_C / np.linalg.norm(n_C)
    # Minimal rotation taking n_C onto g, applied on top of the current placement.
    R_WO_new = resting_rotation(n_C) @ R_WO_current
    r = simulate_until_settled(scene, release_pose(scene, R_WO_new, clearance), criteria)
    n_settled_C = R_WO_current @ r.n_O
    if not r.settled:
        return Verification(False, False, n_settled_C, "did not settle")
    if angle_between(n_settled_C, n_C) > eps_rad:
        return Verification(False, True, n_settled_C, "landed elsewhere")
    if angle_between(n_settled_C, GRAVITY_W) <= eps_rad:
        return Verification(False, True, n_settled_C, "same face")
    return Verification(True, True, n_settled_C, "ok")

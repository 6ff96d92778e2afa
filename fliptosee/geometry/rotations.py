"""Rotations and support normals (numpy only).

Conventions (Drake monogram notation): ``R_AB`` rotates vectors expressed in
frame B into frame A, so ``v_A = R_AB @ v_B``.  World W has +z up; gravity
points along ``GRAVITY_W = [0, 0, -1]``.  A *support normal* ``n_O`` of an
object is the unit direction, in the object frame O, that points along gravity
when the object rests on the corresponding face: ``R_WO @ n_O = GRAVITY_W``.
"""

from __future__ import annotations

import itertools

import numpy as np

GRAVITY_W = np.array([0.0, 0.0, -1.0])
GRAVITY_C = GRAVITY_W   # an observation frame C is world-aligned (R_WC = I): the current support


def unit(v: np.ndarray, axis: int = -1) -> np.ndarray:
    """Normalise vectors along ``axis``; raises on (near-)zero vectors."""
    v = np.asarray(v, dtype=float)
    norm = np.linalg.norm(v, axis=axis, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("cannot normalise a zero-length vector")
    return v / norm


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in radians between unit vectors ``a`` (..., 3) and ``b`` (..., 3)."""
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def rotation_aligning(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimal rotation R (3, 3) with ``R @ a = b`` for unit vectors a, b (Rodrigues).

    For antiparallel vectors the rotation is by pi about an axis perpendicular
    to ``a``, chosen deterministically.
    """
    a = unit(a)
    b = unit(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    c = float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # Antiparallel: rotate by pi about any axis perpendicular to a.
        helper = np.eye(3)[np.argmin(np.abs(a))]
        k = unit(np.cross(a, helper))
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = axis / s
    return axis_angle_to_matrix(k, np.arctan2(s, c))


def axis_angle_to_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) for a rotation of ``angle`` radians about unit ``axis``."""
    k = unit(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def rot_z(angle: float) -> np.ndarray:
    """Rotation (3, 3) by ``angle`` radians about +z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def resting_rotation(n_O: np.ndarray) -> np.ndarray:
    """Canonical R_WO that rests the object on support normal ``n_O``.

    It is the minimal rotation taking ``n_O`` onto gravity; yaw about the
    gravity axis is left as Rodrigues gives it, which makes the observation
    frame of each placement well defined.
    """
    return rotation_aligning(n_O, GRAVITY_W)


def support_normal_for_placement(R_WO_current: np.ndarray, R_WO_target: np.ndarray) -> np.ndarray:
    """n = R_i R_j^T g: the normal that must point along gravity, in the current observation frame.

    Args:
        R_WO_current: (3, 3) placement i the object rests in now.
        R_WO_target: (3, 3) placement j we want to reach.
    Returns:
        (3,) unit normal expressed in the world-aligned observation frame of i.
    """
    return R_WO_current @ R_WO_target.T @ GRAVITY_W


def proper_cube_rotations() -> np.ndarray:
    """The 24 proper rotations of the cube: signed permutation matrices with det +1.

    Returns:
        (24, 3, 3) integer matrices in a fixed order.
    """
    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3), dtype=int)
            for row, (col, sgn) in enumerate(zip(perm, signs)):
                m[row, col] = sgn
            if round(np.linalg.det(m)) == 1:
                mats.append(m)
    return np.stack(mats)


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors (n, 3) on the sphere (spherical Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)

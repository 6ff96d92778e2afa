"""The station's model files (``drake_models/``) and the UR10e's DH kinematics in numpy.

``drake_models/`` sits at the repository root, next to ``fliptosee/``; it is found
relative to this file (no package data, no network).  Its ``package.xml`` names the
package ``fliptosee_models``, so URDF/SDFormat files are loaded as
``package://fliptosee_models/<file>`` after :func:`add_models_package`.

:func:`ur10e_dh_fk` is an independent forward-kinematics implementation of the
published DH table (a twin of the URDF, used by the tests to check it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

MODELS_DIR = Path(__file__).resolve().parents[2] / "drake_models"
PACKAGE_NAME = "fliptosee_models"
UR10E_URL = f"package://{PACKAGE_NAME}/ur10e.urdf"
RG6_URL = f"package://{PACKAGE_NAME}/rg6.urdf"
TABLE_URL = f"package://{PACKAGE_NAME}/table.sdf"
CAMERA_URL = f"package://{PACKAGE_NAME}/zivid2.sdf"

ARM_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
              "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
FINGER_JOINTS = ("left_finger_joint", "right_finger_joint")

# UR10e standard DH table (Universal Robots, "DH parameters for calculations of kinematics
# and dynamics"): rows (d_i, a_i, alpha_i) in metres and radians.
UR10E_DH = np.array([
    [0.1807, 0.0, np.pi / 2],
    [0.0, -0.6127, 0.0],
    [0.0, -0.57155, 0.0],
    [0.17415, 0.0, np.pi / 2],
    [0.11985, 0.0, -np.pi / 2],
    [0.11655, 0.0, 0.0],
])
UR10E_MASSES = (7.369, 13.051, 3.989, 2.1, 1.98, 0.615)  # kg, links 1..6 (same source)

# RG6 data sheet: total stroke 160 mm, i.e. each finger travels 0-80 mm.
RG6_STROKE = 0.160


def models_dir() -> Path:
    """The ``drake_models`` folder; raises if the checkout lacks it."""
    if not (MODELS_DIR / "package.xml").is_file():
        raise FileNotFoundError(f"station models not found: {MODELS_DIR / 'package.xml'} is missing "
                                f"(drake_models/ must sit next to the fliptosee/ package)")
    return MODELS_DIR


def add_models_package(parser) -> None:
    """Register ``package://fliptosee_models`` with a pydrake ``Parser`` (idempotent)."""
    package_map = parser.package_map()
    if not package_map.Contains(PACKAGE_NAME):
        package_map.AddPackageXml(str(models_dir() / "package.xml"))


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform (4, 4): Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def ur10e_dh_fk(q: np.ndarray) -> np.ndarray:
    """Pose X_B6 (4, 4) of the tool flange (DH frame 6) in the base frame (DH frame 0).

    Args:
        q: (6,) joint angles (rad).
    """
    q = np.asarray(q, dtype=float).reshape(6)
    X = np.eye(4)
    for theta, (d, a, alpha) in zip(q, UR10E_DH):
        X = X @ dh_transform(theta, d, a, alpha)
    return X

"""A box's camera-side surface as a cloud with outward normals: the test scene of the grasp,
push and regrasp-graph tests (imported by them; pytest puts ``tests/`` on the path)."""

import numpy as np


def box_view(size, xy=(0.65, 0.0), n: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points and (n, 3) outward normals on the five faces of a box of ``size`` (m) lying
    on z = 0 centred at ``xy`` that a camera above sees (the bottom is never seen)."""
    rng = np.random.default_rng(seed)
    half = np.asarray(size) / 2
    pts = rng.uniform(-half, half, (n, 3))
    axis = rng.integers(0, 3, n)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    sign[axis == 2] = 1.0
    pts[np.arange(n), axis] = sign * half[axis]
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return pts + [xy[0], xy[1], half[2]], normals

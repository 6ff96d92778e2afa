"""Ground truth of one object: drop modes, their robustness and the analytic cross-check."""

from __future__ import annotations

import time

import numpy as np

from fliptosee.config import DatasetConfig
from fliptosee.geometry.modes import cluster_normals, match_normals
from fliptosee.geometry.objects import RigidObject
from fliptosee.geometry.stable_faces import stable_faces
from fliptosee.sim.drops import mode_robustness, random_drops_seeded
from fliptosee.sim.plant import make_drop_scene

ROUND = 6  # decimals kept in the table: far below any tolerance, and keeps the files small.


def _r(x) -> list | float:
    return np.round(np.asarray(x, dtype=float), ROUND).tolist()


def object_ground_truth(obj: RigidObject, config: DatasetConfig, object_seed: int) -> tuple[dict, float]:
    """Drop, cluster, perturb and cross-check one object.

    Args:
        obj: the object.  config: dataset settings.
        object_seed: this object's seed; drop t uses ``SeedSequence([object_seed, t])``.
    Returns:
        (record, wall_time_s).  ``record`` is the JSON-able per-object table entry
        (deterministic for a given seed); wall time is kept apart so tables are byte-identical.
    Raises:
        RuntimeError: no drop settled (the frequencies are shares of the settled drops).
    """
    start = time.perf_counter()
    eps = np.deg2rad(config.eps_deg)
    scene = make_drop_scene(obj, config.physics)
    drops = random_drops_seeded(scene, config.n_drops, object_seed, config.clearance, config.settle)
    settled = [d for d in drops if d.settled]
    if not settled:
        raise RuntimeError(f"{obj.name}: none of its {len(drops)} drops settled within "
                           f"max_time={config.settle.max_time} s ({config.settle}); it has no ground truth")
    modes = cluster_normals(np.array([d.n_O for d in settled]).reshape(-1, 3), eps)
    n_settled = len(settled)

    faces = stable_faces(scene.hull_O, config.face_margin, config.coplanar_tol_deg)
    stable = [f for f in faces if f.stable]
    face_normals = np.array([f.normal_O for f in stable]).reshape(-1, 3)
    mode_to_face = match_normals(modes.normals, face_normals, eps)
    face_to_mode = match_normals(face_normals, modes.normals, eps)
    hull_area = sum(f.area for f in faces)

    mode_records = []
    for k, n_O in enumerate(modes.normals):
        robustness = mode_robustness(scene, n_O, config.tilts_deg, config.n_tilt_dirs, eps,
                                     config.perturb_clearance, config.settle)
        face = int(mode_to_face[k])
        mode_records.append({
            "normal_O": _r(n_O),
            "count": int(modes.counts[k]),
            "frequency": _r(modes.counts[k] / n_settled),
            "robustness": _r(robustness),
            "analytic_face": face,
            "support_area_fraction": _r(stable[face].area / hull_area) if face >= 0 else None,
        })
    record = {
        "mass": _r(obj.mass),
        "drops": {"n": len(drops), "settled": n_settled,
                  "mean_settle_time": _r(np.mean([d.time for d in settled]))},
        "modes": mode_records,
        "analytic_faces": [{"normal_O": _r(f.normal_O), "probability": _r(f.probability),
                            "margin": _r(f.margin), "area": _r(f.area), "mode": int(m)}
                           for f, m in zip(stable, face_to_mode)],
        "disagreements": {"modes_without_face": [k for k in range(len(modes.counts)) if mode_to_face[k] < 0],
                          "faces_without_mode": [j for j in range(len(stable)) if face_to_mode[j] < 0]},
    }
    return record, time.perf_counter() - start

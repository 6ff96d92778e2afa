"""Drop throughput: our Drake drop against a PyBullet drop, side by side in one run.

What it measures
    For ``--objects`` random polycubes of ``--voxels`` voxels it drops each one
    ``--drops`` times from uniformly random orientations.  Each orientation is
    dropped twice, once in our Drake scene (``fliptosee.sim.plant.make_drop_scene`` +
    ``fliptosee.sim.drops.simulate_until_settled``) and once in a PyBullet scene of the
    same object, and both use the same settle criteria (``SettleCriteria`` defaults).
    It prints:

    * the median wall time of one drop in each engine, the median of the per-drop
      ratios Drake/PyBullet on paired drops, and the median of the per-object ratios
      (per object: total Drake wall time / total PyBullet wall time over its drops);
    * the settle rate of each engine;
    * per object, the stable modes each engine finds (settled support normals
      ``n_O = R_WO^T g`` clustered with ``cluster_normals`` at ``--eps-deg``), whether the
      two mode sets match (``match_normals`` both ways) and how many paired drops land
      in the same mode.

    Scene construction is timed apart from the drops and reported on its own line.
    The two engines alternate which goes first on successive drops, so load from
    other processes on the machine falls on both alike.

The PyBullet scene
    ``p.DIRECT``, gravity 9.81 m/s^2, a plane at z = 0, the object as one rigid
    multibody with the same mass and centre of mass (the origin of O); its inertia
    is diagonalised, ``I_SScm_O = R_OI diag(l) R_OI^T``, and set through
    ``baseInertialFrameOrientation = R_OI`` and ``localInertiaDiagonal = l``.  Its
    collision shape is the convex hull of ``hull_vertices_O()`` (``GEOM_MESH`` with
    ``vertices=``, which PyBullet treats as a convex hull).  Restitution 0.  Bullet
    multiplies the two bodies' friction coefficients, so the plane gets 1.0 and the
    object 0.5, which gives the same Coulomb friction 0.5 as the Drake scene.  The
    time step is PyBullet's default 1/240 s (the paper used PyBullet).  PyBullet
    reports and resets the pose of the *inertial* frame I, so ``R_WO = R_WI R_OI^T``.
    Each drop starts from a state saved right after construction (``restoreState``),
    so a drop does not depend on the one before it, just as a Drake drop does not.

Same start, same test
    Drop ``t`` of object ``k`` draws its orientation with ``Rotation.random`` from
    ``np.random.default_rng(SeedSequence([seed, k, t]))``, so ``--drops 200`` repeats
    the first 100 drops of ``--drops 100``.  In both engines the lowest point of the
    collision geometry starts ``clearance`` (1 cm) above the table: in Drake that is
    the bottom of the lowest hull-vertex contact sphere (``release_pose``), in PyBullet
    the lowest hull vertex.  A drop settles when, within ``max_time``, the object
    stays in contact (lowest point within ``contact_tol`` of the table) with
    ``|v| < v_tol`` and ``|w| < w_tol`` for ``hold_time``.  Drake checks every
    ``check_every`` steps (``time_step * check_every`` s, 0.04 s with today's
    defaults); PyBullet checks after the whole number of its steps nearest to that
    period (10 steps of 1/240 s = 0.0417 s).  A resting PyBullet hull sits about
    1 mm above the plane (the collision margin), inside the 2 mm contact test.

Run (from the repository root)::

    PYTHONPATH=. .venv/bin/python benchmarks/drop_throughput.py
    PYTHONPATH=. .venv/bin/python benchmarks/drop_throughput.py --drops 200 --seed 1

This is a benchmark, not a test: it prints figures and asserts nothing about time.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import sys
import time
from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from fliptosee.config import PhysicsConfig, SettleCriteria
from fliptosee.geometry.modes import Modes, cluster_normals, match_normals
from fliptosee.geometry.objects import RigidObject
from fliptosee.geometry.polycubes import polycube_object, unique_polycubes
from fliptosee.geometry.rotations import GRAVITY_W, angle_between
from fliptosee.sim.drops import SettleResult, release_pose, simulate_until_settled
from fliptosee.sim.plant import DropScene, make_drop_scene

GRAVITY = 9.81  # m/s^2, Drake's default magnitude.


@dataclass(frozen=True)
class BenchConfig:
    """Settings of one benchmark run.

    Attributes:
        objects: number of distinct polycubes.  drops: drops per object and engine.
        voxels: voxels per polycube.  seed: base seed of shapes and orientations.
        edge: voxel edge (m).  density: kg/m^3.
        clearance: release height (m) of the lowest point above the table.
        eps_deg: angular tolerance (deg) of mode clustering and matching.
        bullet_time_step: PyBullet step (s).
        bullet_check_every: PyBullet steps between settle checks; ``None``: the whole
            number of steps nearest to Drake's check period.
    """

    objects: int = 6
    drops: int = 100
    voxels: int = 8
    seed: int = 0
    edge: float = 0.04
    density: float = 1000.0
    clearance: float = 0.01
    eps_deg: float = 10.0
    bullet_time_step: float = 1.0 / 240.0
    bullet_check_every: int | None = None
    physics: PhysicsConfig = dataclasses.field(default_factory=PhysicsConfig)
    settle: SettleCriteria = dataclasses.field(default_factory=SettleCriteria)

    def __post_init__(self):
        if self.bullet_check_every is None:
            drake_period = self.physics.time_step * self.settle.check_every
            object.__setattr__(self, "bullet_check_every", max(1, round(drake_period / self.bullet_time_step)))
        for name in ("objects", "drops", "voxels", "edge", "density", "clearance", "eps_deg",
                     "bullet_time_step", "bullet_check_every"):
            if getattr(self, name) <= 0:
                raise ValueError(f"BenchConfig.{name} must be positive, got {getattr(self, name)}")


@dataclass
class BulletDropScene:
    """Handles to one object-on-plane PyBullet world.

    Attributes:
        client: physics client id.  body: object body id.
        hull_O: (H, 3) hull vertices in O.
        R_OI: (3, 3) principal-axis (inertial) frame I in O.
        state_id: saved state to restore before each drop.
    """

    client: int
    body: int
    hull_O: np.ndarray
    R_OI: np.ndarray
    state_id: int
    time_step: float
    check_every: int


def principal_axes(I_SScm_O: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(l (3,), R_OI (3, 3)) with ``I_SScm_O = R_OI diag(l) R_OI^T`` and det R_OI = +1."""
    moments, R_OI = np.linalg.eigh(I_SScm_O)
    if np.linalg.det(R_OI) < 0:
        R_OI[:, 2] *= -1.0
    return moments, R_OI


def make_bullet_scene(obj: RigidObject, friction: float, time_step: float, check_every: int) -> BulletDropScene:
    """A fresh ``p.DIRECT`` world: plane at z = 0 and ``obj`` as one free rigid body."""
    client = p.connect(p.DIRECT)
    p.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=client)
    p.setTimeStep(time_step, physicsClientId=client)
    plane = p.createMultiBody(0.0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client),
                              physicsClientId=client)
    # Bullet's combined friction is the product of the two bodies' coefficients.
    p.changeDynamics(plane, -1, lateralFriction=1.0, restitution=0.0, physicsClientId=client)
    hull_O = obj.hull_vertices_O()
    moments, R_OI = principal_axes(obj.I_SScm_O)
    shape = p.createCollisionShape(p.GEOM_MESH, vertices=hull_O.tolist(), physicsClientId=client)
    body = p.createMultiBody(baseMass=obj.mass, baseCollisionShapeIndex=shape,
                             basePosition=[0.0, 0.0, 1.0],
                             baseInertialFramePosition=[0.0, 0.0, 0.0],
                             baseInertialFrameOrientation=Rotation.from_matrix(R_OI).as_quat().tolist(),
                             physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=friction, restitution=0.0,
                     localInertiaDiagonal=moments.tolist(), physicsClientId=client)
    state_id = p.saveState(physicsClientId=client)
    return BulletDropScene(client, body, hull_O, R_OI, state_id, time_step, check_every)


def bullet_simulate_until_settled(scene: BulletDropScene, R_WO: np.ndarray, clearance: float,
                                  criteria: SettleCriteria) -> SettleResult:
    """Release at rest with orientation ``R_WO``, lowest hull vertex ``clearance`` above the plane.

    Mirrors :func:`fliptosee.sim.drops.simulate_until_settled` step for step.
    """
    c, body = scene.client, scene.body
    p.restoreState(stateId=scene.state_id, physicsClientId=c)
    z_low = (scene.hull_O @ R_WO.T)[:, 2].min()
    q_WI = Rotation.from_matrix(R_WO @ scene.R_OI).as_quat().tolist()
    p.resetBasePositionAndOrientation(body, [0.0, 0.0, clearance - z_low], q_WI, physicsClientId=c)
    p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=c)
    dt = scene.time_step * scene.check_every
    n_checks = int(np.ceil(criteria.max_time / dt - 1e-9))
    t, still, settled = 0.0, 0.0, False
    R_WO_now = R_WO
    for k in range(1, n_checks + 1):
        for _ in range(scene.check_every):
            p.stepSimulation(physicsClientId=c)
        t = k * dt
        p_WI, q = p.getBasePositionAndOrientation(body, physicsClientId=c)
        v_WI, w_W = p.getBaseVelocity(body, physicsClientId=c)
        R_WO_now = Rotation.from_quat(q).as_matrix() @ scene.R_OI.T
        z_low = (scene.hull_O @ R_WO_now.T)[:, 2].min() + p_WI[2]
        if np.linalg.norm(v_WI) < criteria.v_tol and np.linalg.norm(w_W) < criteria.w_tol \
                and z_low < criteria.contact_tol:
            still += dt
            if still >= criteria.hold_time - 1e-9:
                settled = True
                break
        else:
            still = 0.0
    return SettleResult(settled, R_WO_now, R_WO_now.T @ GRAVITY_W, t)


def drake_drop(scene: DropScene, R_WO: np.ndarray, clearance: float, criteria: SettleCriteria) -> SettleResult:
    """Our drop: ``release_pose`` then ``simulate_until_settled``."""
    return simulate_until_settled(scene, release_pose(scene, R_WO, clearance), criteria)


def drop_orientation(seed: int, object_id: int, trial: int) -> np.ndarray:
    """(3, 3) uniformly random R_WO of drop ``trial`` of object ``object_id``."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, object_id, trial]))
    return Rotation.random(random_state=rng).as_matrix()


@dataclass
class EngineRecord:
    """One engine's drops of one object: (D,) wall times (s), settled flags, sim times; (D, 3) n_O."""

    wall: np.ndarray
    settled: np.ndarray
    sim_time: np.ndarray
    n_O: np.ndarray
    build_s: float

    def modes(self, eps_rad: float) -> Modes:
        return cluster_normals(self.n_O[self.settled].reshape(-1, 3), eps_rad)


def _record(results: list[SettleResult], wall: list[float], build_s: float) -> EngineRecord:
    return EngineRecord(np.array(wall), np.array([r.settled for r in results], dtype=bool),
                        np.array([r.time for r in results]), np.array([r.n_O for r in results]), build_s)


def bench_object(obj: RigidObject, object_id: int, config: BenchConfig,
                 progress: tqdm) -> tuple[EngineRecord, EngineRecord]:
    """Paired drops of one object in both engines: (drake, bullet)."""
    t0 = time.perf_counter()
    d_scene = make_drop_scene(obj, config.physics)
    d_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    b_scene = make_bullet_scene(obj, config.physics.friction, config.bullet_time_step, config.bullet_check_every)
    b_build = time.perf_counter() - t0
    d_res, b_res, d_wall, b_wall = [], [], [], []
    try:
        for trial in range(config.drops):
            R_WO = drop_orientation(config.seed, object_id, trial)
            order = ("drake", "bullet") if trial % 2 == 0 else ("bullet", "drake")
            for engine in order:
                t0 = time.perf_counter()
                if engine == "drake":
                    r = drake_drop(d_scene, R_WO, config.clearance, config.settle)
                    d_wall.append(time.perf_counter() - t0)
                    d_res.append(r)
                else:
                    r = bullet_simulate_until_settled(b_scene, R_WO, config.clearance, config.settle)
                    b_wall.append(time.perf_counter() - t0)
                    b_res.append(r)
            progress.update(1)
    finally:
        p.disconnect(physicsClientId=b_scene.client)
    return _record(d_res, d_wall, d_build), _record(b_res, b_wall, b_build)


def _unmatched_counts(a: Modes, b: Modes, eps_rad: float) -> list[int]:
    """Member counts of the modes of ``a`` with no mode of ``b`` within ``eps_rad``."""
    return [int(c) for c, m in zip(a.counts, match_normals(a.normals, b.normals, eps_rad)) if m < 0]


def run(config: BenchConfig) -> dict:
    """Run the benchmark, print the figures and return them.

    Returns:
        A dict of the headline figures (wall times in s, ratios, rates, per-object rows).
    """
    eps = np.deg2rad(config.eps_deg)
    shapes = unique_polycubes(config.voxels, config.objects, np.random.default_rng(config.seed))
    objects = [polycube_object(v, config.edge, config.density, f"b{config.voxels}_{k:04d}")
               for k, v in enumerate(shapes)]
    records = []
    with tqdm(total=config.objects * config.drops, desc="paired drops", unit="drop",
              file=sys.stderr, disable=not sys.stderr.isatty()) as progress:
        for k, obj in enumerate(objects):
            records.append(bench_object(obj, k, config, progress))

    rows = []
    print(f"\n{config.objects} polycubes x {config.drops} paired drops, {config.voxels} voxels, "
          f"edge {config.edge} m, density {config.density} kg/m^3, seed {config.seed}")
    versions = {name: importlib.metadata.version(name) for name in ("drake", "pybullet")}
    print(f"Drake {versions['drake']}: time_step {config.physics.time_step} s, "
          f"{config.physics.contact_approximation}, "
          f"check every {config.physics.time_step * config.settle.check_every:.4f} s | "
          f"PyBullet {versions['pybullet']}: time_step {config.bullet_time_step:.6f} s, "
          f"check every {config.bullet_time_step * config.bullet_check_every:.4f} s")
    header = (f"{'object':<10} {'hull':>4} {'drake ms':>8} {'bullet ms':>9} {'ratio':>6} "
              f"{'settled D/B':>11} {'modes D/B':>9} {'same':>5} {'paired':>6}  unmatched D | B")
    print(header)
    for obj, (d, b) in zip(objects, records):
        d_modes, b_modes = d.modes(eps), b.modes(eps)
        d_only = _unmatched_counts(d_modes, b_modes, eps)
        b_only = _unmatched_counts(b_modes, d_modes, eps)
        both = d.settled & b.settled
        paired = float(np.mean(angle_between(d.n_O[both], b.n_O[both]) <= eps)) if both.any() else float("nan")
        row = {
            "name": obj.name, "hull_vertices": len(obj.hull_vertices_O()),
            "drake_median_s": float(np.median(d.wall)), "bullet_median_s": float(np.median(b.wall)),
            "ratio_total": float(d.wall.sum() / b.wall.sum()),
            "drake_settled": float(d.settled.mean()), "bullet_settled": float(b.settled.mean()),
            "drake_modes": len(d_modes.counts), "bullet_modes": len(b_modes.counts),
            "drake_mode_counts": d_modes.counts.tolist(), "bullet_mode_counts": b_modes.counts.tolist(),
            "same_modes": not d_only and not b_only, "paired_same_mode": paired,
            "drake_only": d_only, "bullet_only": b_only,
        }
        rows.append(row)
        settled = f"{row['drake_settled']:.2f}/{row['bullet_settled']:.2f}"
        n_modes = f"{row['drake_modes']}/{row['bullet_modes']}"
        print(f"{row['name']:<10} {row['hull_vertices']:>4} {1e3 * row['drake_median_s']:>8.2f} "
              f"{1e3 * row['bullet_median_s']:>9.2f} {row['ratio_total']:>6.3f} {settled:>11} "
              f"{n_modes:>9} {'yes' if row['same_modes'] else 'no':>5} {paired:>6.2f}  {d_only} | {b_only}")
        print(f"{'':<10} mode sizes  drake {row['drake_mode_counts']}  bullet {row['bullet_mode_counts']}")

    d_wall = np.concatenate([d.wall for d, _ in records])
    b_wall = np.concatenate([b.wall for _, b in records])
    d_sim = np.concatenate([d.sim_time for d, _ in records])
    b_sim = np.concatenate([b.sim_time for _, b in records])
    d_set = np.concatenate([d.settled for d, _ in records])
    b_set = np.concatenate([b.settled for _, b in records])
    summary = {
        "drake_median_drop_s": float(np.median(d_wall)),
        "bullet_median_drop_s": float(np.median(b_wall)),
        "median_paired_ratio": float(np.median(d_wall / b_wall)),
        "median_object_ratio": float(np.median([r["ratio_total"] for r in rows])),
        "drake_settle_rate": float(d_set.mean()), "bullet_settle_rate": float(b_set.mean()),
        "drake_median_sim_s": float(np.median(d_sim)), "bullet_median_sim_s": float(np.median(b_sim)),
        "drake_build_s": float(np.median([d.build_s for d, _ in records])),
        "bullet_build_s": float(np.median([b.build_s for _, b in records])),
        "objects_same_modes": sum(r["same_modes"] for r in rows),
        "rows": rows,
    }
    s = summary
    print(f"\nmedian wall time per drop   Drake {1e3 * s['drake_median_drop_s']:.2f} ms   "
          f"PyBullet {1e3 * s['bullet_median_drop_s']:.2f} ms")
    print(f"Drake/PyBullet              median per-drop ratio {s['median_paired_ratio']:.3f}   "
          f"median per-object ratio (total time) {s['median_object_ratio']:.3f}")
    print(f"median simulated time       Drake {s['drake_median_sim_s']:.2f} s   "
          f"PyBullet {s['bullet_median_sim_s']:.2f} s")
    print(f"settle rate                 Drake {s['drake_settle_rate']:.3f}   "
          f"PyBullet {s['bullet_settle_rate']:.3f}")
    print(f"same mode set (eps {config.eps_deg:g} deg)  {s['objects_same_modes']}/{config.objects} objects")
    print(f"scene construction (median) Drake {1e3 * s['drake_build_s']:.1f} ms   "
          f"PyBullet {1e3 * s['bullet_build_s']:.1f} ms   (excluded from drop times)")
    return summary


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--objects", type=int, default=BenchConfig.objects)
    parser.add_argument("--drops", type=int, default=BenchConfig.drops, help="paired drops per object")
    parser.add_argument("--voxels", type=int, default=BenchConfig.voxels)
    parser.add_argument("--seed", type=int, default=BenchConfig.seed)
    parser.add_argument("--edge", type=float, default=BenchConfig.edge, help="voxel edge (m)")
    parser.add_argument("--density", type=float, default=BenchConfig.density, help="kg/m^3")
    parser.add_argument("--eps-deg", type=float, default=BenchConfig.eps_deg, help="mode tolerance (deg)")
    args = parser.parse_args(argv)
    run(BenchConfig(objects=args.objects, drops=args.drops, voxels=args.voxels, seed=args.seed,
                    edge=args.edge, density=args.density, eps_deg=args.eps_deg))


if __name__ == "__main__":
    main()

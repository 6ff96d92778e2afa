"""How many of the 1000-drop modes do the first 100 / 300 drops find? (BUILD-NOTES, "Drops per object").

For each of the first ``--objects`` blocks of a small config, drop 1000 times with the
dataset's own seeds and physics, cluster all settled normals at eps, then check which
of those modes the first 100 and 300 drops recover.  Prints mode recall, frequency-
weighted recall and the largest missed mode frequency.  A measurement, not a test.

    .venv/bin/python benchmarks/drops_per_object.py --objects 8
"""

from __future__ import annotations

import argparse

import numpy as np

from fliptosee.config import DatasetConfig, to_dict
from fliptosee.data.generate import object_seed, object_specs
from fliptosee.data.table import build_object
from fliptosee.geometry.modes import cluster_normals, match_normals
from fliptosee.sim.drops import random_drops_seeded
from fliptosee.sim.plant import make_drop_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=8)
    parser.add_argument("--full", type=int, default=1000)
    parser.add_argument("--subsets", type=int, nargs="+", default=[100, 300])
    args = parser.parse_args()
    cfg = DatasetConfig(id_counts={7: 3, 8: 3, 9: 3}, ood_counts={10: 2})
    eps = np.deg2rad(cfg.eps_deg)
    rows = {k: [] for k in args.subsets}
    for spec in object_specs(cfg)[: args.objects]:
        scene = make_drop_scene(build_object(spec, to_dict(cfg)), cfg.physics)
        drops = random_drops_seeded(scene, args.full, object_seed(cfg, spec["id"]), cfg.clearance, cfg.settle)
        normals = np.array([d.n_O for d in drops if d.settled])
        full = cluster_normals(normals, eps)
        freq = full.counts / full.counts.sum()
        for k in args.subsets:
            hit = match_normals(full.normals, cluster_normals(normals[:k], eps).normals, eps) >= 0
            rows[k].append((len(hit), hit.sum(), freq[hit].sum(), freq[~hit].max(initial=0.0)))
        print(spec["id"], "modes", len(full.counts))
    for k, r in rows.items():
        r = np.array(r)
        print(f"{k} drops: mode recall {r[:, 1].sum() / r[:, 0].sum():.3f}, frequency-weighted recall "
              f"{r[:, 2].mean():.4f}, largest missed mode frequency {r[:, 3].max():.3f}")


if __name__ == "__main__":
    main()

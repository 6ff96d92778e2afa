"""How many of the 1000-drop modes do the first 100 / 300 drops find? (BUILD-NOTES, "Drops per object").

For each of the first ``--objects`` blocks of a small config, drop 1000 times with the
dataset's own seeds and physics, cluster all settled normals at eps, then check which
of those modes the first 100 and 300 drops recover (``fliptosee.eval.ablation.drop_count_recall``,
also behind ``notebooks/ablation_prior.ipynb``).  Prints mode recall, frequency-weighted
recall and the largest missed mode frequency.  A measurement, not a test.

    .venv/bin/python benchmarks/drops_per_object.py --objects 8
"""

from __future__ import annotations

import argparse

from fliptosee.config import DatasetConfig
from fliptosee.eval.ablation import drop_count_recall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=8)
    parser.add_argument("--full", type=int, default=1000)
    parser.add_argument("--subsets", type=int, nargs="+", default=[100, 300])
    args = parser.parse_args()
    cfg = DatasetConfig(id_counts={7: 3, 8: 3, 9: 3}, ood_counts={10: 2})
    for r in drop_count_recall(cfg, args.objects, args.full, args.subsets):
        print(f"{r['drops']} drops: mode recall {r['mode_recall']:.3f}, frequency-weighted recall "
              f"{r['weighted_recall']:.4f}, largest missed mode frequency {r['largest_missed']:.3f}")


if __name__ == "__main__":
    main()

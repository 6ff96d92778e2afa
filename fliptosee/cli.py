"""``fliptosee`` command line: thin parsers around each stage's ``run(config)``."""

from __future__ import annotations

import argparse
import sys


def _dataset(args: argparse.Namespace) -> int:
    from fliptosee.config import DatasetConfig, load_config

    if args.action == "generate":
        from fliptosee.data.generate import generate

        config = load_config(DatasetConfig, args.config, args.set)
        print(generate(config, progress=not args.quiet))
    else:
        from fliptosee.data.summary import summary

        print(summary(args.data))
    return 0


def _train(args: argparse.Namespace) -> int:
    from fliptosee.config import TrainConfig, load_config
    from fliptosee.models.train import run

    print(run(load_config(TrainConfig, args.config, args.set), progress=not args.quiet))
    return 0


def read_cloud(path: str):
    """(N, 3) points from PLY, PCD or XYZ (open3d) or NPY."""
    import numpy as np
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"point cloud not found: {p}")
    if p.suffix.lower() == ".npy":
        return np.load(p)
    if p.suffix.lower() not in (".ply", ".pcd", ".xyz"):
        raise ValueError(f"{p}: unsupported cloud format {p.suffix!r} (use .ply, .pcd, .xyz or .npy)")
    import open3d as o3d

    return np.asarray(o3d.io.read_point_cloud(str(p)).points)


def _predict(args: argparse.Namespace) -> int:
    import json

    from fliptosee.prior import PlacementPrior, prepare_cloud

    prior = PlacementPrior.load(args.weights)
    points = read_cloud(args.cloud)
    proposals = prior.propose(points, k=args.k, ranking=args.ranking)
    if args.json:
        print(json.dumps({"proposals": [p.to_dict() for p in proposals]}))
    else:
        print(f"{'rank':>4} {'normal (x, y, z)':>28} {'density':>9} {'robust':>7} {'score':>9}")
        for r, p in enumerate(proposals, 1):
            q = "-" if p.robustness is None else f"{p.robustness:.3f}"
            n = ", ".join(f"{x:+.3f}" for x in p.normal_C)
            print(f"{r:>4} {n:>28} {p.density:>9.3f} {q:>7} {p.score:>9.3f}")
    if args.plot:
        from fliptosee.eval.plots import plot_prediction

        plot_prediction(prepare_cloud(points, prior.n_points), proposals, prior.mixture(points), args.plot)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fliptosee", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    ds = sub.add_parser("dataset", help="generate or summarise ground-truth tables")
    ds_sub = ds.add_subparsers(dest="action", required=True)
    gen = ds_sub.add_parser("generate", help="simulate drops and write data/<name>/ground_truth.json")
    gen.add_argument("--config", required=True, help="configs/<name>.yaml")
    gen.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                     help="config overrides, e.g. --set workers=1 physics.time_step=0.005")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    summ = ds_sub.add_parser("summary", help="print statistics of committed tables")
    summ.add_argument("data", nargs="*", default=["data/blocks", "data/ycb"],
                      help="dataset directories (default: data/blocks data/ycb)")
    ds.set_defaults(func=_dataset)

    tr = sub.add_parser("train", help="train a prior (and its robustness heads); resumes from last.pt")
    tr.add_argument("--config", required=True, help="configs/train_<name>.yaml")
    tr.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides")
    tr.add_argument("--quiet", action="store_true", help="no progress bars")
    tr.set_defaults(func=_train)

    pr = sub.add_parser("predict", help="ranked support normals for a point cloud (+z against gravity)")
    pr.add_argument("cloud", help="PLY, PCD, XYZ or NPY file of one object resting on a table")
    pr.add_argument("--k", type=int, default=5)
    pr.add_argument("--ranking", choices=["density", "robustness", "joint"], default="joint")
    pr.add_argument("--weights", default=None, help="checkpoint (default: the committed vMF prior)")
    pr.add_argument("--json", action="store_true", help="print JSON")
    pr.add_argument("--plot", default=None, metavar="OUT.png", help="draw the cloud, proposals and density")
    pr.set_defaults(func=_predict)

    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, ValueError) as exc:
        print(f"fliptosee: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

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

    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, ValueError) as exc:
        print(f"fliptosee: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""``fliptosee`` command line: thin parsers around each stage's ``run(config)``."""

from __future__ import annotations

import argparse
import sys


def _dataset(args: argparse.Namespace) -> int:
    from fliptosee.config import DatasetConfig, load_config

    if args.action == "generate":
        from fliptosee.data.generate import generate

        config = load_config(DatasetConfig, args.config, args.set)
        print(generate(config, progress=not args.quiet, executor=args.executor, address=args.address,
                       force=args.force))
    else:
        from fliptosee.data.summary import summary

        print(summary(args.data))
    return 0


def _train(args: argparse.Namespace) -> int:
    from fliptosee.config import TrainConfig, load_config
    from fliptosee.models.train import run

    import shlex

    command = shlex.join(["fliptosee", "train", "--config", args.config, *(["--set", *args.set] if args.set else [])])
    final = run(load_config(TrainConfig, args.config, args.set), progress=not args.quiet, command=command)
    if final is not None:   # None: a torchrun rank other than 0, which writes nothing
        print(final)
    return 0


def _publish(args: argparse.Namespace) -> int:
    from fliptosee.prior import WEIGHTS_DIR, publish

    out = publish(args.checkpoint, args.name, args.weights_dir or WEIGHTS_DIR)
    print(out)
    print(out.with_suffix(".json"))
    return 0


def _predict(args: argparse.Namespace) -> int:
    import json
    import warnings

    from fliptosee.atomic import check_output_path
    from fliptosee.geometry.cloud_files import cloud_paths, read_cloud
    from fliptosee.geometry.clouds import check_support_plane, clean
    from fliptosee.named_weights import weights_path

    # Every input and output is checked before the model loads.
    if args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    if args.device != "cpu":   # torch is imported here only where CUDA must be asked for
        from fliptosee.models.precision import resolve_device

        resolve_device(args.device, "--device")
    paths = cloud_paths(args.clouds)
    if args.plot is not None:
        if len(paths) > 1:
            raise ValueError(f"--plot draws one cloud; {len(paths)} are given")
        check_output_path(args.plot, "--plot")
    weights = None if args.weights is None else weights_path(args.weights)   # a name: committed weights
    if weights is not None and not weights.is_file():
        if weights.is_dir():
            raise ValueError(f"--weights {args.weights} is a directory, not a checkpoint file")
        raise FileNotFoundError(f"checkpoint not found: {args.weights}")
    clouds, bad = [], 0
    for path in paths:
        try:
            points = read_cloud(path)
            try:
                clean(points)
            except ValueError as exc:
                raise ValueError(f"{path}: {exc}") from exc
        except (OSError, ValueError) as exc:   # each bad file on its line; none is predicted
            print(f"fliptosee: error: {user_message(exc)}", file=sys.stderr)
            bad += 1
            continue
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_support_plane(points, str(path))
        for w in caught:
            print(f"fliptosee: warning: {w.message}", file=sys.stderr)
        clouds.append(points)
    if bad:
        return 2

    import torch

    from fliptosee.prior import PlacementPrior

    torch.set_num_threads(args.threads)
    prior = PlacementPrior.load(weights, bf16=args.bf16, device=args.device)
    for i, (path, points) in enumerate(zip(paths, clouds)):
        proposals = prior.propose(points, k=args.k, ranking=args.ranking, hull=args.hull, mirror=args.mirror)
        if args.json:
            print(json.dumps({"file": str(path), "proposals": [p.to_dict() for p in proposals]}), flush=True)
            continue
        if len(paths) > 1:
            print(("\n" if i else "") + str(path))
        print(f"{'rank':>4} {'normal (x, y, z)':>28} {'density':>9} {'robust':>7} {'score':>9}"
              + (f" {'hull':>6}" if args.hull else ""))
        for r, p in enumerate(proposals, 1):
            q = "-" if p.robustness is None else f"{p.robustness:.3f}"
            n = ", ".join(f"{x:+.3f}" for x in p.normal_C)
            print(f"{r:>4} {n:>28} {p.density:>9.3f} {q:>7} {p.score:>9.3f}"
                  + (f" {p.hull:>6.3f}" if args.hull else ""))
    if args.plot:   # of the one cloud
        from fliptosee.eval.plots import plot_prediction
        from fliptosee.geometry.clouds import prepare_cloud

        plot_prediction(prepare_cloud(points, prior.n_points), proposals, prior.mixture(points), args.plot)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from fliptosee.config import load_config
    from fliptosee.eval.config import EvalConfig, with_user_inputs
    from fliptosee.eval.runner import run

    given = {"--name": args.name, "--ranking": args.ranking, "--robustness": args.robustness}
    if not args.checkpoint and any(v is not None for v in given.values()):
        flags = ", ".join(f for f, v in given.items() if v is not None)
        raise ValueError(f"{flags}: options of --checkpoint, which is not given")
    config = with_user_inputs(load_config(EvalConfig, args.config, args.set), tuple(args.checkpoint),
                              args.name or "user", tuple(args.ranking or ["density"]),
                              tuple(args.robustness or ["candidate_aligned"]), args.table, args.split,
                              args.mesh_dir, args.hull, args.mirror)
    out = run(config, progress=not args.quiet, executor=args.executor, address=args.address)
    print(f"{out['objects']} objects, {out['views']} views, {out['drops']} drops simulated, "
          f"verification cache hit rate {out['hit_rate']:.1%}, {out['seconds']:.1f} s")
    for path in out["reports"]:
        print(path)
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fliptosee.eval.calibrate import calibrate

    from fliptosee.named_weights import weights_path

    if args.weights is None:
        from fliptosee.prior import DEFAULT_WEIGHTS

        weights = DEFAULT_WEIGHTS
    else:
        weights = weights_path(args.weights)
    record = calibrate(weights, args.data, args.split, args.views, args.seed, args.label, progress=not args.quiet)
    for variant, held in record["held_out"].items():
        for label, r in held.items():
            print(f"{variant:>5} {label:>11}: held-out ECE {r['ece']:.4f}, Brier {r['brier']:.4f}, "
                  f"positives {r['positive_rate']:.3f}, mean p_stable true modes {r['mean_p_true_mode']} "
                  f"vs not {r['mean_p_not_mode']} ({r['n']} proposals)")
    print(f"calibration ({record['label']}) written to {Path(weights).with_suffix('.json')}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    import contextlib
    import json
    import warnings

    from fliptosee.config import load_config
    from fliptosee.robot.config import DemoConfig
    from fliptosee.robot.demo import demo_record, run

    to_stdout = args.json == "-"   # --json alone: the record is stdout's only text; the rest goes to stderr
    overrides = list(args.set) + ([] if args.json is None or to_stdout else [f"json={args.json}"])
    for key, value in (("station.object", args.object), ("regrasps", args.regrasps), ("html", args.html),
                       ("method", args.method), ("weights", args.weights), ("out_dir", args.out_dir),
                       ("seed", args.seed)):
        if value is not None:
            overrides.append(f"{key}={value}")
    if args.meshcat:
        overrides.append("meshcat=true")
    for flag in ("hull", "mirror"):
        if getattr(args, flag):
            overrides.append(f"{flag}=true")
    config = load_config(DemoConfig, args.config, overrides)
    with warnings.catch_warnings(), contextlib.redirect_stdout(sys.stderr if to_stdout else sys.stdout):
        warnings.showwarning = _print_warning
        result = run(config, progress=not args.quiet)
        print(f"demo: {len(result.steps) - 1} regrasp steps in {result.seconds:.1f} s; coverage "
              + " -> ".join(f"{100 * c:.1f} %" for c in result.coverages))
        for path in [result.html, *result.pngs, config.json]:
            if path is not None:
                print(path)
    if to_stdout:
        print(json.dumps(demo_record(config, result), indent=1))
    return 0


def _print_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one ``fliptosee: warning:`` line on stderr (in place of Python's two)."""
    print(f"fliptosee: warning: {' '.join(str(message).split())}", file=sys.stderr)


def _executor_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--executor", choices=["local", "ray"], default="local",
                        help="run the objects in a local process pool (default) or as Ray tasks (pip install -e '.[ray]')")
    parser.add_argument("--address", default=None,
                        help="with --executor ray: join this cluster (auto: the one `ray start` made); "
                             "default: a local Ray instance with num_cpus=workers")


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
    gen.add_argument("--force", action="store_true",
                     help="replace an existing table even by one lacking some of its objects or with another config digest")
    _executor_args(gen)
    summ = ds_sub.add_parser("summary", help="print statistics of committed tables")
    summ.add_argument("data", nargs="*", default=["data/blocks", "data/ycb"],
                      help="dataset directories (default: data/blocks data/ycb)")
    ds.set_defaults(func=_dataset)

    tr = sub.add_parser("train", help="train a prior (and its robustness heads); resumes from last.pt")
    tr.add_argument("--config", required=True, help="configs/train_<name>.yaml")
    tr.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides")
    tr.add_argument("--quiet", action="store_true", help="no progress bars")
    tr.set_defaults(func=_train)

    pu = sub.add_parser("publish", help="copy a trained model.pt into the package weights with its model card")
    pu.add_argument("checkpoint", help="runs/<run>/model.pt (the final checkpoint of `fliptosee train`)")
    pu.add_argument("--name", default=None, help="weights name (default: <method>_<data folder>, e.g. mlp_blocks)")
    pu.add_argument("--weights-dir", default=None, help="target folder (default: fliptosee/weights)")
    pu.set_defaults(func=_publish)

    pr = sub.add_parser("predict", help="ranked support normals for point clouds (+z against gravity)")
    pr.add_argument("clouds", nargs="+", metavar="CLOUD",
                    help="PLY, PCD, XYZ or NPY file of one object resting on a table; a directory stands for "
                         "its cloud files, a quoted pattern ('views/*.npy') for its matches; the model loads "
                         "once, after every file is checked")
    pr.add_argument("--k", type=int, default=5,
                    help="proposals per cloud (default 5; a mixture prior gives at most its components, "
                         "14 for the committed vMF)")
    pr.add_argument("--ranking", choices=["density", "robustness", "joint"], default="joint")
    pr.add_argument("--weights", default=None, help="checkpoint, or the name of committed weights such as vmf_blocks "
                                                     "(default: the committed vMF prior)")
    pr.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: a prediction gains ~1 ms a cloud from a second thread on an "
                         "idle core, and loses ~0.3 s a cloud when another process holds it)")
    pr.add_argument("--bf16", action="store_true",
                    help="encoder under bfloat16 autocast, as trained (faster on CPUs with AMX/AVX512-BF16, "
                         "much slower on others: it warns there)")
    pr.add_argument("--device", choices=["auto", "cpu", "cuda"], default="cpu",
                    help="where the encoder runs (default cpu; auto: CUDA where torch sees it; cuda: an error "
                         "where there is none); the heads and the ranking run on the CPU")
    pr.add_argument("--hull", action="store_true",
                    help="the observed hull check: add the visible hull's stable faces to the candidates and "
                         "score all by prior and hull (an extension of the paper; see README)")
    pr.add_argument("--mirror", action="store_true",
                    help="the mirror average: also run the prior on the cloud's mirror image and score every "
                         "candidate by both (an extension of the paper; see README)")
    pr.add_argument("--json", action="store_true",
                    help='one JSON line per cloud: {"file": ..., "proposals": [...]}')
    pr.add_argument("--plot", default=None, metavar="OUT.png", help="draw the cloud, proposals and density")
    pr.set_defaults(func=_predict)

    ev = sub.add_parser("evaluate", help="verify every method's proposals in Drake; write results, tables, figures")
    ev.add_argument("--config", required=True, help="configs/eval_<set>.yaml")
    ev.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="config overrides, e.g. --set max_objects=3 workers=1")
    ev.add_argument("--checkpoint", nargs="*", default=[], metavar="MODEL.pt",
                    help="add a learned method from these checkpoints (one per seed)")
    ev.add_argument("--name", default=None, help="method name of --checkpoint (default: user)")
    ev.add_argument("--ranking", nargs="+", default=None, choices=["density", "robustness", "joint"],
                    help="rankings of --checkpoint (default: density)")
    ev.add_argument("--robustness", nargs="+", default=None, choices=["candidate_aligned", "mode_supervised"],
                    help="robustness heads of --checkpoint (default: candidate_aligned)")
    ev.add_argument("--hull", action="store_true",
                    help="also evaluate --checkpoint with the observed hull check (as <name>_hull)")
    ev.add_argument("--mirror", action="store_true",
                    help="also evaluate --checkpoint with the mirror average (as <name>_mirror)")
    ev.add_argument("--table", default=None, help="evaluate this ground-truth table directory instead ...")
    ev.add_argument("--split", default=None, help="... on this split (with --table)")
    ev.add_argument("--mesh-dir", default=None, help="mesh folder (<id>/textured.obj) of a YCB-style table")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    _executor_args(ev)
    ev.set_defaults(func=_evaluate)

    ca = sub.add_parser("calibrate", help="fit P(a proposal is a stable face) on a blocks split; store it in "
                                          "the weights' model card")
    ca.add_argument("--weights", default=None, metavar="MODEL.pt",
                    help="a published checkpoint with its <name>.json card, or its name (default: "
                         "fliptosee/weights/vmf_blocks.pt)")
    ca.add_argument("--data", default="data/blocks", help="ground-truth table directory (default data/blocks)")
    ca.add_argument("--split", default="val", help="split to fit on (default val; never ycb, the zero-shot test set)")
    ca.add_argument("--views", type=int, default=None,
                    help="a seeded subsample of the split's eval views (default: all)")
    ca.add_argument("--seed", type=int, default=0, help="seeds the views (as `fliptosee evaluate`), subsample, halves")
    ca.add_argument("--label", default="mode", choices=["mode", "robust_mode"],
                    help="what p_stable predicts: within 10 deg of a true mode (default), or of one with "
                         "tilt robustness >= 0.5")
    ca.add_argument("--quiet", action="store_true", help="no progress bar")
    ca.set_defaults(func=_calibrate)

    dm = sub.add_parser("demo", help="UR10e + RG6 exploratory regrasps in simulation; Meshcat replay + cloud PNGs")
    dm.add_argument("--config", default=None,
                    help="configs/demo*.yaml (default: built-in L block, 2 regrasps, vmf prior)")
    dm.add_argument("--object", default=None,
                    help="l_block (default), l_small, a YCB id (needs FLIPTOSEE_YCB_DIR), or a mesh file "
                         "(.obj, .stl, .ply, .off, .glb; metres, or --set station.mesh_scale=0.001 for mm)")
    dm.add_argument("--regrasps", type=int, default=None, help="exploratory regrasps (default 2)")
    dm.add_argument("--html", default=None, metavar="OUT.html",
                    help="static Meshcat replay (default runs/demo/demo.html; --set html=null: no Meshcat)")
    dm.add_argument("--method", default=None, choices=["vmf", "chsa", "bbf", "rpf", "flip", "random"],
                    help="proposal method (default vmf, the learned prior; chsa, bbf, rpf, flip, random: "
                         "geometric baselines, no weights needed)")
    dm.add_argument("--weights", default=None, metavar="MODEL.pt",
                    help="checkpoint for --method vmf, or the name of committed weights (default: the "
                         "committed fliptosee/weights/vmf_blocks.pt)")
    dm.add_argument("--hull", action="store_true", help="the observed hull check on the vmf proposals (see README)")
    dm.add_argument("--mirror", action="store_true", help="the mirror average of the vmf proposals (see README)")
    dm.add_argument("--out-dir", default=None, help="where the per-step cloud PNGs go (default runs/demo)")
    dm.add_argument("--seed", type=int, default=None, help="the run's seed (default 0)")
    dm.add_argument("--json", nargs="?", const="-", default=None, metavar="FILE",
                    help="the run's record as JSON (per step: what was executed, tries, intermediate "
                         "placements, settled as predicted, settle error, coverage, why nothing was feasible): "
                         "written to FILE, or alone (or -) printed as stdout's only text, the rest on stderr")
    dm.add_argument("--meshcat", action="store_true", help="serve Meshcat live on localhost; wait for Ctrl-C")
    dm.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="config overrides, e.g. planner.ik_starts=4")
    dm.add_argument("--quiet", action="store_true", help="no per-step progress lines")
    dm.set_defaults(func=_demo)

    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (OSError, ValueError) as exc:   # user errors; anything else is a bug and keeps its traceback
        print(f"fliptosee: error: {user_message(exc)}", file=sys.stderr)
        return 2


def user_message(exc: BaseException) -> str:
    """One line for a user error: an OSError names its file (``exc.filename``) and says what
    the system said; a ValueError's message is taken as it is, folded onto one line."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        where = f"{exc.filename} -> {exc.filename2}" if exc.filename2 is not None else str(exc.filename)
        text = f"{where}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())

"""What a ``fliptosee predict`` process costs, against ``import torch`` on the same box.

    .venv/bin/python benchmarks/predict_process.py [--runs 15] [--clouds 100] [--batch-runs 5]
                                                   [--weights MODEL.pt]

1. Process time: wall time of the whole process ``fliptosee predict cloud.npy --json`` (the
   example cloud) against ``python -c "import torch"``, the floor any prediction pays, and
   ``python -c "import fliptosee.prior"`` between them; ``--runs`` of each, interleaved in a
   rotating order so that load from other processes falls on all alike.  Medians of the wall
   time and of the CPU time (user + sys: less moved by other processes on a shared box, but
   it counts every thread), and the ratio predict / torch of each (goal, issue 36: <= 1.3).
   ``--before DIR``: also the same predict run in DIR, on DIR's ``fliptosee`` package, e.g. the
   last commit's (``git archive HEAD fliptosee | tar -x -C DIR``), at its own defaults.
2. Batch: ``fliptosee predict DIR --json`` on ``--clouds`` clouds (the example cloud turned
   about z, one .npy each) in one process, against one single-cloud process plus as many
   ``PlacementPrior.propose`` calls in this process (what a batch cannot avoid); the two
   process kinds interleaved, ``--batch-runs`` each.  Ratio batch / (single + n x propose)
   (goal: <= 1.5).

The committed weights unless ``--weights``; ``--threads`` torch threads, in the CLI and in this
process alike (default 1, the CLI's).
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").is_file() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def timed(cmd: list[str], cwd: Path = ROOT) -> tuple[float, float]:
    """(wall, CPU) seconds of one run of ``cmd`` in ``cwd`` (``-m`` imports the package there);
    CPU = its user + sys time."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    t = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return t, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def interleaved(cmds: dict[str, tuple[list[str], Path]], runs: int) -> dict[str, list[tuple[float, float]]]:
    """(wall, CPU) seconds of each (command, folder), ``runs`` each, in a rotating order; one
    untimed run each first."""
    for cmd, cwd in cmds.values():
        timed(cmd, cwd)
    out = {name: [] for name in cmds}
    names = list(cmds)
    for r in range(runs):
        for name in names[r % len(names):] + names[:r % len(names)]:
            out[name].append(timed(*cmds[name]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--clouds", type=int, default=100)
    parser.add_argument("--batch-runs", type=int, default=5)
    parser.add_argument("--weights", default=None, help="checkpoint (default: the committed vMF prior)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as the CLI's default)")
    parser.add_argument("--before", default=None, metavar="DIR",
                        help="a source tree whose fliptosee package to time too (e.g. the last commit's)")
    args = parser.parse_args()

    from fliptosee.examples import EXAMPLE_CLOUD
    from fliptosee.geometry.cloud_files import read_cloud

    cloud = read_cloud(EXAMPLE_CLOUD)
    fliptosee = [sys.executable, "-m", "fliptosee.cli", "predict"]
    weights = ["--threads", str(args.threads), *(["--weights", args.weights] if args.weights else [])]
    with tempfile.TemporaryDirectory() as tmp:
        one = Path(tmp) / "cloud.npy"
        np.save(one, cloud)
        folder = Path(tmp) / "clouds"
        folder.mkdir()
        for i in range(args.clouds):
            a = 2 * np.pi * i / args.clouds
            R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
            np.save(folder / f"cloud_{i:04d}.npy", cloud @ R.T)
        print(f"{cpu_model()}, Python {platform.python_version()}, {args.threads} torch thread(s); "
              f"medians of {args.runs} interleaved runs (s)")
        cmds = {"import torch": ([sys.executable, "-c", "import torch"], ROOT),
                "import fliptosee.prior": ([sys.executable, "-c", "import fliptosee.prior"], ROOT),
                "fliptosee predict cloud.npy --json": ([*fliptosee, str(one), "--json", *weights], ROOT)}
        if args.before:
            cmds["the same, --before's package"] = ([*fliptosee, str(one), "--json"], Path(args.before).resolve())
        t = interleaved(cmds, args.runs)
        med = {name: [statistics.median(x[i] for x in v) for i in (0, 1)] for name, v in t.items()}
        print(f"  {'':<36} {'wall':>6}  {'(min)':>7}  {'CPU':>6}")
        for name, v in t.items():
            print(f"  {name:<36} {med[name][0]:6.3f}  ({min(x[0] for x in v):5.3f})  {med[name][1]:6.3f}")
        ratio = [med["fliptosee predict cloud.npy --json"][i] / med["import torch"][i] for i in (0, 1)]
        print(f"  predict / import torch: {ratio[0]:.2f}x wall, {ratio[1]:.2f}x CPU (goal <= 1.3)")
        if args.before:
            was = [med["the same, --before's package"][i] / med["import torch"][i] for i in (0, 1)]
            print(f"  --before's predict / import torch: {was[0]:.2f}x wall, {was[1]:.2f}x CPU")

        import torch

        from fliptosee.prior import PlacementPrior

        torch.set_num_threads(args.threads)
        prior = PlacementPrior.load(args.weights)
        for _ in range(5):
            prior.propose(cloud)
        calls = []
        for i in range(args.clouds):
            p = np.load(folder / f"cloud_{i:04d}.npy")
            s = time.perf_counter()
            prior.propose(p)
            calls.append(time.perf_counter() - s)
        b = interleaved({"single": ([*fliptosee, str(one), "--json", *weights], ROOT),
                         "batch": ([*fliptosee, str(folder), "--json", *weights], ROOT)}, args.batch_runs)
        single, batch = (statistics.median(x[0] for x in b[name]) for name in ("single", "batch"))
        propose = statistics.median(calls)
        floor = single + args.clouds * propose
        print(f"\n{args.clouds} clouds: one batch process {batch:.3f} s; one single-cloud process {single:.3f} s + "
              f"{args.clouds} x propose {1e3 * propose:.1f} ms = {floor:.3f} s (medians of {args.batch_runs} and "
              f"{args.clouds})")
        print(f"  batch / (single + {args.clouds} x propose): {batch / floor:.2f}x (goal <= 1.5); "
              f"{1e3 * (batch - single) / (args.clouds - 1):.1f} ms a cloud after the first")


if __name__ == "__main__":
    main()

"""Encoder throughput: our channels-last PointNet++ against the classic reference, side by side in one run.

What it measures
    For the encoder alone (``PointNet2Encoder`` vs ``PointNet2Reference``, same
    architecture, same weights via ``copy_weights``), on a fixed random cloud of
    ``--points`` points:

    * training samples/s: one forward + backward + Adam step on a batch of ``--batch``
      (loss = mean of h^2, a stand-in for a head), median over ``--repeats``;
    * batch-1 inference latency: eval mode, ``torch.inference_mode``, median over
      ``--latency-repeats`` calls.

    Variants of ours: indices computed in ``forward`` (what a plain training loop
    gets) or cached (``encoder.indices`` once, as a per-view cache would give);
    float32 or bfloat16 autocast; ``PointNet2Config(fused_batchnorm=True)``
    (ATen's fused BatchNorm kernel: faster, ~1e-4 less accurate in the batch
    variance, see ``fliptosee.models.batchnorm``); and ``torch.compile``
    (``--compile``; skipped with a note if it fails).  Training runs the compiled
    fused-BN encoder in bf16 where the CPU has native bf16 and in float32 elsewhere
    (``bf16: auto``); the header says which this CPU is.  The reference always
    computes its indices in ``forward`` (that is the classic code).

    Each timed repeat runs every variant once, in a rotating order, so load from
    other processes on the machine falls on all of them alike.  One untimed
    warm-up call per variant comes first.  ``--threads`` sets
    ``torch.set_num_threads`` (default 2).

Run (from the repository root)::

    PYTHONPATH=. .venv/bin/python benchmarks/encoder_throughput.py
    PYTHONPATH=. .venv/bin/python benchmarks/encoder_throughput.py --repeats 5 --compile

This is a benchmark, not a test: it prints figures and asserts nothing about time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import torch

from fliptosee.models.pointnet2 import PointNet2Config, PointNet2Encoder
from fliptosee.models.pointnet2_reference import PointNet2Reference, copy_weights
from fliptosee.models.precision import native_bf16


@dataclass
class Variant:
    """One encoder set-up: ``model`` owns the parameters, ``call`` runs it (the model or its compiled form)."""

    name: str
    model: torch.nn.Module
    cached: bool = False            # pass precomputed indices (ours only)
    bf16: bool = False              # bfloat16 autocast
    call: Callable | None = None
    train_times: list = field(default_factory=list)
    infer_times: list = field(default_factory=list)

    def __post_init__(self):
        if self.call is None:        # not `or`: a compiled module has no truth value
            self.call = self.model

    def forward(self, points: torch.Tensor, indices) -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            return self.call(points, indices) if self.cached else self.call(points)


def make_train_step(v: Variant, points: torch.Tensor) -> Callable[[], None]:
    """forward + backward + Adam step on the batch (indices cached once if ``v.cached``)."""
    opt = torch.optim.Adam(v.model.parameters(), lr=1e-3)
    indices = v.model.indices(points) if v.cached else None

    def step():
        loss = v.forward(points, indices).float().square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def make_infer(v: Variant, point: torch.Tensor) -> Callable[[], None]:
    """Eval-mode batch-1 forward under inference_mode."""
    indices = v.model.indices(point) if v.cached else None

    def infer():
        with torch.inference_mode():
            v.forward(point, indices)
    return infer


def timed(fn: Callable[[], None]) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--points", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=3, help="timed training steps per variant")
    parser.add_argument("--latency-repeats", type=int, default=10, help="timed batch-1 calls per variant")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--lite", action="store_true", help="half-width encoder")
    parser.add_argument("--npoint", type=int, nargs=2, default=None, metavar=("SA1", "SA2"),
                        help="FPS centres of the two sampled layers (default 512 128; training uses 256 64)")
    parser.add_argument("--compile", action="store_true",
                        help="add torch.compile variants (fp32; fused BN in fp32 and bf16: the training set-up "
                             "without and with native bf16)")
    parser.add_argument("--no-reference", action="store_true", help="skip the (slow) reference")
    parser.add_argument("--no-reference-warmup", action="store_true",
                        help="skip the reference's untimed warm-up step (it is eager code; saves a slow step)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    config = PointNet2Config.lite() if args.lite else PointNet2Config()
    if args.npoint:
        config = replace(config, npoint=tuple(args.npoint))
    g = torch.Generator().manual_seed(args.seed)
    points = torch.randn(args.batch, args.points, 3, generator=g)
    points = points - points.mean(1, keepdim=True)
    points = points / points.norm(dim=-1).amax(1).view(-1, 1, 1)
    point = points[:1].clone()

    base = PointNet2Encoder(config)

    def ours(fused_batchnorm: bool = False) -> PointNet2Encoder:
        m = PointNet2Encoder(replace(config, fused_batchnorm=fused_batchnorm))
        copy_weights(base, m)
        return m

    variants = []
    if not args.no_reference:
        ref = PointNet2Reference(config)
        copy_weights(base, ref)
        variants.append(Variant("reference (classic, fp32)", ref))
    variants += [
        Variant("ours fp32", ours()),
        Variant("ours fp32, cached indices", ours(), cached=True),
        Variant("ours bf16 autocast, cached indices", ours(), cached=True, bf16=True),
        Variant("ours fp32 fused BN, cached indices", ours(fused_batchnorm=True), cached=True),
    ]
    compile_note = ""
    if args.compile:
        m = ours()
        variants.append(Variant("ours fp32 torch.compile, cached", m, cached=True, call=torch.compile(m)))
        m = ours(fused_batchnorm=True)
        variants.append(Variant("ours fp32 fused BN compile, cached", m, cached=True, call=torch.compile(m)))
        m = ours(fused_batchnorm=True)
        variants.append(Variant("ours bf16 fused BN compile, cached", m, cached=True, bf16=True,
                                call=torch.compile(m)))

    steps = {}
    for v in list(variants):
        steps[v.name] = make_train_step(v, points)
        if args.no_reference_warmup and isinstance(v.model, PointNet2Reference):
            continue
        t0 = time.perf_counter()
        try:
            steps[v.name]()                                # warm-up (compiles, for the compiled variant)
        except Exception as e:  # noqa: BLE001 - report and go on
            compile_note += f"{v.name} failed: {type(e).__name__}: {str(e).splitlines()[0][:200]}; "
            variants.remove(v)
            continue
        if v.call is not v.model:
            compile_note += f"{v.name}: first training call (compilation) {time.perf_counter() - t0:.1f} s; "

    t_start = time.perf_counter()
    for r in range(args.repeats):
        for v in variants[r % len(variants):] + variants[:r % len(variants)]:   # rotate the order
            v.train_times.append(timed(steps[v.name]))
            print(f"  train step {r}: {v.name}: {v.train_times[-1]:.2f} s", file=sys.stderr, flush=True)
    t_train = time.perf_counter() - t_start

    infers = {}
    for v in list(variants):
        v.model.eval()
        infers[v.name] = make_infer(v, point)
        try:
            infers[v.name]()                               # warm-up (recompiles for eval, batch 1)
        except Exception as e:  # noqa: BLE001
            compile_note += f"; {v.name} inference failed: {type(e).__name__}"
            v.infer_times.append(float("nan"))
            del infers[v.name]
    for r in range(args.latency_repeats):
        for v in variants[r % len(variants):] + variants[:r % len(variants)]:
            if v.name in infers:
                v.infer_times.append(timed(infers[v.name]))

    print(f"PointNet++ SSG encoder ({'lite' if args.lite else 'full'} width, h = {config.feature_dim}, "
          f"npoint {config.npoint}), "
          f"batch {args.batch} x {args.points} points, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, CPU capability {torch.backends.cpu.get_cpu_capability()}, "
          f"native bf16 {native_bf16()}")
    print(f"medians of {args.repeats} training steps and {args.latency_repeats} batch-1 calls "
          f"(training phase {t_train:.0f} s)")
    if compile_note:
        print(compile_note)
    reference = next((v for v in variants if isinstance(v.model, PointNet2Reference)), None)   # None: off or failed
    ref_train = statistics.median(reference.train_times) if reference else None
    ref_lat = statistics.median(reference.infer_times) if reference else None
    print(f"{'variant':38s} {'step s':>8s} {'samples/s':>10s} {'vs ref':>7s} {'b1 ms':>8s} {'vs ref':>7s}")
    for v in variants:
        step = statistics.median(v.train_times)
        lat = statistics.median(v.infer_times)
        sp = f"{ref_train / step:6.2f}x" if ref_train else "-"
        sl = f"{ref_lat / lat:6.2f}x" if ref_lat else "-"
        print(f"{v.name:38s} {step:8.3f} {args.batch / step:10.2f} {sp:>7s} {lat * 1e3:8.1f} {sl:>7s}")


if __name__ == "__main__":
    main()

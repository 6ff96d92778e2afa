"""``fliptosee demo``: sequential exploratory regrasps in the simulated station.

    from fliptosee.robot.config import DemoConfig
    from fliptosee.robot.demo import run
    result = run(DemoConfig())          # L block, 2 regrasps, the learned vMF prior,
                                        # runs/demo/demo.html + runs/demo/step*_cloud.png

``run`` builds the station with the proposal method as its ``placement_prior`` system
(:class:`fliptosee.robot.prior_system.PlacementPriorSystem` on the segmented cloud), lets
the object settle, takes the first view (step 0), then performs ``regrasps`` exploration
steps (:class:`fliptosee.robot.regrasp.Explorer`, which reads the system's ``proposals``
port after each capture), prints the step table, then writes one PNG of the cumulative
cloud per step, the static Meshcat replay and with ``json`` the run's record
(:func:`demo_record`), and returns the step reports.  A step with no feasible or no
successful proposal is reported and the run goes on.  Its inputs (the object included: a
user's mesh file is read and checked) and every output path are checked before the
station is built (:func:`check_inputs`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fliptosee.atomic import check_output_path, write_atomic
from fliptosee.robot.config import DemoConfig


@dataclass
class DemoResult:
    steps: list = field(default_factory=list)     # StepReport per step (0 = first view)
    html: Path | None = None
    pngs: list = field(default_factory=list)
    seconds: float = 0.0

    @property
    def coverages(self) -> list[float]:
        return [s.coverage for s in self.steps]


def run(config: DemoConfig, progress: bool = True) -> DemoResult:
    """Run the demo (see the module docstring).

    Raises:
        ValueError / FileNotFoundError: bad object id, missing YCB folder or weights, weights
            for a geometric method, an output path that cannot be written (see :func:`check_inputs`).
    """
    check_inputs(config)   # before the prior and the station: each takes seconds to build
    from pydrake.systems.analysis import Simulator

    from fliptosee.geometry.objects import HullMassWarning
    from fliptosee.robot import meshcat as mc
    from fliptosee.robot.prior_system import PlacementPriorSystem
    from fliptosee.robot.regrasp import MERGE_VOXEL, Explorer, StepReport
    from fliptosee.robot.station import make_station

    t_start = time.perf_counter()
    say = print if progress else (lambda *a, **k: None)
    # First, so a missing checkpoint fails before the station is built.
    prior = PlacementPriorSystem(config.method, config.k, config.ranking, config.weights, config.seed,
                                 voxel=MERGE_VOXEL, hull=config.hull, mirror=config.mirror)
    meshcat = mc.make_meshcat() if (config.html or config.meshcat) else None
    if meshcat is not None and config.meshcat:
        say(f"meshcat: {meshcat.web_url()}")
    with warnings.catch_warnings():   # check_inputs gave it once
        warnings.simplefilter("ignore", HullMassWarning)
        diagram = make_station(config.station, meshcat, prior)
    simulator = Simulator(diagram)
    if meshcat is not None:
        mc.start_recording(diagram)
    simulator.AdvanceTo(0.5)   # let the object settle on its start face
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 1]))
    explorer = Explorer(diagram, simulator, config.planner, rng, config.settle_time, config.max_tries,
                        config.registration == "simulator")

    result = DemoResult()
    first = StepReport(0, executed="first view")
    explorer.observe(first, np.eye(4))
    result.steps.append(first)
    clouds = [explorer.cloud_M]   # the cumulative cloud after each step (the explorer replaces it)
    say(f"step 0: {first.n_points} points, coverage {100 * first.coverage:.1f} %")
    for k in range(1, config.regrasps + 1):
        report = explorer.step(k)
        result.steps.append(report)
        clouds.append(explorer.cloud_M)
        say(f"step {k}: {report.executed}; coverage {100 * report.coverage:.1f} % "
            f"(planning {report.plan_seconds:.2f} s)")
    if meshcat is not None:
        mc.publish_recording(diagram)
        mc.show_cloud(meshcat, "cumulative", explorer.cloud_M)
    say(step_table(result.steps))
    # The files come last, so a write that fails anyway (a full disk) loses none of the lines above.
    for step, cloud in zip(result.steps, clouds):
        coverage = step.coverage if step.step == 0 or step.chosen is not None else None
        result.pngs.append(mc.save_cloud_png(cloud, png_path(config.out_dir, step.step), f"step {step.step}",
                                             coverage))
    if meshcat is not None and config.html:
        result.html = mc.save_html(meshcat, config.html)
    result.seconds = time.perf_counter() - t_start
    if config.json:
        write_atomic(config.json, json.dumps(demo_record(config, result), indent=1) + "\n")
    if meshcat is not None and config.meshcat:
        try:   # Ctrl-C may come while the line is still being written (a reader acts on it at once)
            say(f"meshcat is serving the replay at {meshcat.web_url()}; press Ctrl-C to exit", flush=True)
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return result


def check_inputs(config: DemoConfig) -> None:
    """Fail fast, before the station is built: what the demo would otherwise find out only at
    the end of the simulation, or never.

    Raises:
        ValueError: ``weights`` with a geometric method (they would be ignored); ``html``,
            ``json``, a step PNG or ``out_dir`` that cannot be written (see
            :func:`fliptosee.atomic.check_output_path`); an unknown object or a broken mesh file
            (:func:`fliptosee.robot.station.make_object`, which also warns of an open mesh).
        FileNotFoundError: a missing mesh file or YCB folder.
    """
    if config.weights is not None and config.method != "vmf":
        raise ValueError(f"DemoConfig.weights is only for method vmf (the learned prior); method "
                         f"{config.method} takes none, got weights={config.weights}")
    if config.html:
        check_output_path(config.html, "DemoConfig.html")
    if config.json:
        check_output_path(config.json, "DemoConfig.json")
    check_output_path(config.out_dir, "DemoConfig.out_dir", folder=True)
    for k in range(config.regrasps + 1):
        check_output_path(png_path(config.out_dir, k), "DemoConfig.out_dir")
    from fliptosee.robot.station import make_object

    make_object(config.station)   # 0.2 s for a 16k-triangle scan; the station builds it again


def png_path(out_dir: str | Path, step: int) -> Path:
    """Where the picture of the cumulative cloud after ``step`` goes."""
    return Path(out_dir) / f"step{step}_cloud.png"


def demo_record(config: DemoConfig, result: DemoResult) -> dict:
    """The run as JSON data: ``object``, ``method``, ``seed``, ``regrasps``, ``seconds`` and
    ``steps``, one :func:`step_record` per step (0 = the first view)."""
    return {"object": config.station.object, "method": config.method, "seed": config.seed,
            "regrasps": config.regrasps, "seconds": result.seconds,
            "steps": [step_record(s) for s in result.steps]}


def step_record(report) -> dict:
    """One :class:`~fliptosee.robot.regrasp.StepReport` as JSON data: every field, as the step
    table prints it before rounding (``dataclasses.asdict``, so a new field appears without
    change here; arrays become lists, NaN and infinities None), plus

    * ``tries``: the executions it made (each ``#<proposal> (<normal>): <outcome>`` in
      ``executed``; a failed one re-observes and re-plans);
    * ``reason``: when no proposal of its last plan was feasible (a regrasp step only), why:
      each proposal's status (``infeasible: <the failed constraint>``, ``visited``, ...);
      None otherwise.
    """
    record = _plain(dataclasses.asdict(report))
    record["tries"] = sum(part.startswith("#") for part in report.executed.split("; "))
    record["reason"] = None
    if report.step > 0 and not any(p.status == "feasible" for p in report.proposals):
        record["reason"] = ("no feasible proposal: " + "; ".join(
            f"#{i + 1} {p.status}" for i, p in enumerate(report.proposals))) if report.proposals else "no proposal"
    return record


def _plain(value):
    """``value`` with numpy arrays and scalars as lists and Python numbers, non-finite floats as
    None (strict JSON has no NaN) and paths as strings."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.ndarray, np.generic)):
        return _plain(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def step_table(steps: list) -> str:
    """The per-step report as a text table."""
    lines = []
    for s in steps:
        lines.append(f"step {s.step}: coverage {100 * s.coverage:5.1f} %  points {s.n_points:5d}  "
                     f"{s.executed}")
        if s.step == 0:
            continue
        for via in s.intermediate:
            n = ", ".join(f"{x:+.2f}" for x in via["normal_C"])
            settled = ("" if via["settle_error_deg"] is None else
                       f"  (settled {via['settle_error_deg']:.1f} deg from it)")
            lines.append(f"    via n_C = ({n})  intermediate placement: {via['outcome']}{settled}")
        for i, p in enumerate(s.proposals):
            mark = "*" if s.chosen == i else " "
            n = ", ".join(f"{x:+.2f}" for x in p.normal_C)
            face = f"a {1e4 * p.support_area:.1f} cm^2 hull face" if p.support_area > 0 else "no hull face"
            vis = f"  new area {1e4 * p.visibility:6.1f} cm^2, placed on {face}" if p.status == "feasible" else ""
            stable = "" if p.p_stable is None else f"  P(stable) {p.p_stable:.2f}"
            edge = "  (pinched over the table edge)" if p.after_slide else ""
            lines.append(f"   {mark}{i + 1}  n_C = ({n})  score {p.score:7.3f}{stable}  {p.status}{vis}{edge}")
        if s.slide is not None:
            push = ("" if "travel_mm" not in s.slide else
                    f"pushed {s.slide['object_travel_mm']:.0f} mm to a {s.slide['overhang_mm']:.0f} mm overhang "
                    f"(tipping ratio {s.slide['tipping_ratio']:.2f}); ")
            lines.append(f"    slide to the table edge: {push}{s.slide['outcome'] or 'not executed'}")
        if s.chosen is not None:
            reg = ("" if s.registration_error_deg is None else
                   f"; registration error {s.registration_error_deg:.2f} deg / {s.registration_error_mm:.1f} mm"
                   f" (ICP fitness {s.icp_fitness:.2f}; used: {s.registration})")
            lines.append(f"    settled as predicted: {'yes' if s.settled_as_predicted else 'no'} "
                         f"({s.settle_error_deg:.1f} deg from the proposal){reg}")
    return "\n".join(lines)

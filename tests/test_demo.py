"""End-to-end smoke runs of the regrasp demo, its CLI, and the static Meshcat replay in Chromium."""

import errno
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pydrake")

from fliptosee.config import load_config
from fliptosee.robot.config import DemoConfig
from fliptosee.robot.demo import run
from fliptosee.robot.meshcat import chromium, screenshot_html

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "configs" / "demo_tiny.yaml"


@pytest.fixture
def vmf_checkpoint(tiny_checkpoint) -> Path:
    return tiny_checkpoint


def test_default_demo_is_the_learned_prior_and_demo_yaml_matches_it():
    assert DemoConfig().method == "vmf" and DemoConfig().weights is None
    assert load_config(DemoConfig, REPO / "configs" / "demo.yaml") == DemoConfig()
    # Default outputs land in the git-ignored runs/ folder.
    assert Path(DemoConfig().out_dir).parts[0] == "runs" and Path(DemoConfig().html).parts[0] == "runs"
    with pytest.raises(ValueError, match="DemoConfig.method"):
        DemoConfig(method="gmm")
    with pytest.raises(ValueError, match="DemoConfig.hull"):
        DemoConfig(method="chsa", hull=True)
    with pytest.raises(ValueError, match="DemoConfig.mirror must be a bool, and true only with method vmf"):
        DemoConfig(method="bbf", mirror=True)


@pytest.mark.parametrize("hull", [False, True])
def test_tiny_demo_runs_on_a_vmf_checkpoint_through_the_station_port(tmp_path, vmf_checkpoint, hull):
    config = load_config(DemoConfig, TINY, [f"out_dir={tmp_path}", "method=vmf", f"weights={vmf_checkpoint}",
                                            f"hull={str(hull).lower()}"])
    assert config.hull is hull
    result = run(config, progress=False)
    first, step = result.steps
    # A one-epoch prior proposes whatever it proposes; what matters is that the loop ran on it.
    assert step.proposals and {p.method for p in step.proposals} == {"vmf"}
    assert all(np.linalg.norm(p.normal_C) == pytest.approx(1.0, abs=1e-5) for p in step.proposals)
    if step.chosen is not None:   # a regrasp ran to the end: it was feasible and the next view was merged
        assert step.proposals[step.chosen].status == "feasible"
        assert step.executed.endswith(": ok") and step.n_points > first.n_points
        assert step.coverage >= first.coverage
    else:                         # or the step names why nothing ran, consistently with the verdicts
        feasible = [p for p in step.proposals if p.status == "feasible"]
        failures = ("grasp missed", "object dropped while carried", "no path from the current pose")
        assert (step.executed == "no feasible proposal" and not feasible) or any(
            f in step.executed for f in failures), step.executed
        assert step.coverage >= first.coverage     # a failed try re-observes: never less than seen


def test_one_regrasp_on_a_small_block_reveals_new_surface(tmp_path, monkeypatch):
    from fliptosee.robot import regrasp
    from fliptosee.robot.planning import RegraspPlanner
    from fliptosee.robot.station import Q_HOME

    # Record what the loop planned on and executed, to recompute the visibility of each plan.
    plans, checks, executed = [], [], []

    def make_planner(cloud_W, outward_W, views_W, camera_W, config, rng, edge=None):
        plans.append((cloud_W, views_W, camera_W))
        checks.clear()                              # the report lists the last plan's proposals
        return real_make_planner(cloud_W, outward_W, views_W, camera_W, config, rng, edge)

    def check(self, proposal, visibility=None):
        verdict = real_check(self, proposal, visibility)
        checks.append(verdict)
        return verdict

    def execute(self, planner, plan):
        executed.append(plan)
        # The path home -> pre-grasp was checked with the plan and is the one followed from home.
        assert plan.from_home is not None and planner.approach_from(Q_HOME, plan) is plan.from_home
        return real_execute(self, planner, plan)

    real_make_planner, real_check, real_execute = regrasp.make_planner, RegraspPlanner.check, regrasp.Explorer.execute
    monkeypatch.setattr(regrasp, "make_planner", make_planner)
    monkeypatch.setattr(RegraspPlanner, "check", check)
    monkeypatch.setattr(regrasp.Explorer, "execute", execute)
    config = load_config(DemoConfig, TINY, [f"out_dir={tmp_path}"])
    result = run(config, progress=False)
    first, step = result.steps
    assert step.proposals and all(p.status for p in step.proposals)
    assert step.chosen is not None, step.executed
    chosen = step.proposals[step.chosen]
    assert chosen.status == "feasible"
    # The visibility objective picked the feasible proposal with the most expected new area among those
    # placed on a hull face of at least min_support_area (all of them, if none is).  Recomputed
    # independently: a fresh objective on the same estimate (other hull samples, 4x as many) scores each
    # feasible plan's motion; the executed plan must be the chosen proposal's and the best of them.
    feasible = [f for f in checks if f.feasible]
    assert {round(p.support_area, 9) for p in step.proposals if p.status == "feasible"} == \
        {round(f.plan.support_area, 9) for f in feasible}
    big = [f for f in feasible if f.plan.support_area >= config.planner.min_support_area]
    assert [np.asarray(f.proposal.normal_C).tolist() for f in feasible] == \
        [p.normal_C.tolist() for p in step.proposals if p.status == "feasible"]
    assert executed[-1] is next(f.plan for f in feasible if np.array_equal(f.proposal.normal_C, chosen.normal_C))
    objective = regrasp.VisibilityObjective(*plans[-1], np.random.default_rng(123), n_samples=12000)
    recomputed = [objective(f.plan.X_rel) for f in feasible]
    for f, value in zip(feasible, recomputed):
        # 5 % + 1 cm^2: the sampling error of 3000 hull samples (1.3 % measured at 67 cm^2).
        assert value == pytest.approx(f.plan.visibility, rel=0.05, abs=1e-4), (value, f.plan.visibility)
    chosen_value = next(v for f, v in zip(feasible, recomputed) if f.plan is executed[-1])
    pool = [v for f, v in zip(feasible, recomputed) if not big or any(f is b for b in big)]
    assert chosen_value >= max(pool) - 1e-4, (chosen_value, recomputed)   # 1 cm^2: as above
    assert step.settled_as_predicted is True and step.settle_error_deg <= 10.0
    # One view covers about half of the block; flipping it must reveal a good deal more.
    assert step.coverage > first.coverage + 0.15
    assert [p.name for p in result.pngs] == ["step0_cloud.png", "step1_cloud.png"]
    assert all(p.stat().st_size > 5000 for p in result.pngs)


def test_one_regrasp_on_a_ycb_scan_reveals_new_surface(tmp_path, ycb_root):
    """The station on a real scan (its convex hull collides with the fingers): the foam brick,
    one regrasp, the CHSA baseline.  Skips without the YCB meshes."""
    config = load_config(DemoConfig, TINY, [f"out_dir={tmp_path}", "station.object=061_foam_brick",
                                            f"station.ycb_dir={ycb_root}"])
    first, step = run(config, progress=False).steps
    assert step.chosen is not None and step.proposals[step.chosen].status == "feasible"
    assert step.settled_as_predicted is True and step.settle_error_deg <= 10.0
    assert step.coverage > first.coverage + 0.15


def test_cli_demo_runs_and_rejects_a_bad_object(tmp_path):
    cmd = [sys.executable, "-m", "fliptosee.cli", "demo", "--config", str(TINY), "--regrasps", "0",
           "--out-dir", str(tmp_path), "--quiet"]
    ok = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300, check=False)
    assert ok.returncode == 0, ok.stderr
    summary, *paths = ok.stdout.strip().splitlines()
    # What run() gives for the same config and seed, in this process: the same first view.
    api = run(load_config(DemoConfig, TINY, ["regrasps=0", f"out_dir={tmp_path / 'api'}"]), progress=False)
    assert summary.startswith("demo: 0 regrasp steps in ")
    assert summary.endswith(f"coverage {100 * api.coverages[0]:.1f} %"), (summary, api.coverages)
    assert [Path(p).name for p in paths] == [p.name for p in [api.html, *api.pngs] if p is not None]
    assert all(Path(p).is_file() for p in paths)
    bad = subprocess.run(cmd + ["--object", "no_such_thing"], capture_output=True, text=True, cwd=REPO, timeout=300, check=False)
    assert bad.returncode == 2
    assert "unknown object 'no_such_thing'" in bad.stderr
    missing = subprocess.run(cmd + ["--method", "vmf", "--weights", str(tmp_path / "nope.pt")], capture_output=True,
                             text=True, cwd=REPO, timeout=300, check=False)
    assert missing.returncode == 2
    assert "method vmf: weights not found" in missing.stderr and "--method chsa" in missing.stderr


# Each case: CLI flags (over --out-dir <tmp>/out) and the one error line, built from the test's folder.
BAD_OUTPUTS = {
    "html is a folder": lambda t: ({"--html": t / "folder"}, f"DemoConfig.html: {t / 'folder'} is a directory, not a file"),
    "html under a file": lambda t: ({"--html": t / "file" / "replay.html"},
                                    f"DemoConfig.html: cannot create {t / 'file' / 'replay.html'}: "
                                    f"{t / 'file'} is a file, not a directory"),
    "out_dir is a file": lambda t: ({"--out-dir": t / "file"}, f"DemoConfig.out_dir: {t / 'file'} is a file, not a directory"),
    "a step PNG is a folder": lambda t: ({"--out-dir": t / "pngs"},
                                         f"DemoConfig.out_dir: {t / 'pngs' / 'step1_cloud.png'} is a directory, not a file"),
    "weights without vmf": lambda t: ({"--method": "chsa", "--weights": t / "model.pt"},
                                      f"DemoConfig.weights is only for method vmf (the learned prior); method chsa "
                                      f"takes none, got weights={t / 'model.pt'}"),
}
FLAG_KEYS = {"--html": "html", "--out-dir": "out_dir", "--method": "method", "--weights": "weights"}


@pytest.mark.parametrize("case", list(BAD_OUTPUTS))
def test_cli_demo_refuses_unwritable_outputs_and_stray_weights_before_simulating(tmp_path, monkeypatch, case):
    """Issue 35: these were found after the whole simulation (a traceback, the step table lost) or
    never (weights ignored).  Now: one line naming the path, exit 2, and nothing simulated: no step
    line and no PNG from the CLI, and in-process the station is never built."""
    from fliptosee.robot import station

    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("not a folder")
    (tmp_path / "pngs" / "step1_cloud.png").mkdir(parents=True)   # demo_tiny makes step0 and step1
    flags, message = BAD_OUTPUTS[case](tmp_path)
    flags = {"--out-dir": tmp_path / "out", **flags}
    cmd = [sys.executable, "-m", "fliptosee.cli", "demo", "--config", str(TINY),
           *[str(x) for flag, value in flags.items() for x in (flag, value)]]
    bad = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300, check=False)
    assert bad.returncode == 2, bad.stderr
    assert bad.stderr.splitlines() == [f"fliptosee: error: {message}"]
    assert bad.stdout == ""                       # not even step 0's progress line
    # No picture, whole or part (atomic_open's temporary), and no output folder: only what the test made.
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == [tmp_path / "file"]
    assert {p.name for p in tmp_path.iterdir()} == {"folder", "file", "pngs"}

    def never(*args, **kwargs):
        raise AssertionError("the station was built")

    monkeypatch.setattr(station, "make_station", never)
    config = load_config(DemoConfig, TINY, [f"{FLAG_KEYS[f]}={v}" for f, v in flags.items()])
    with pytest.raises(ValueError) as err:
        run(config, progress=False)
    assert str(err.value) == message


def test_a_late_write_failure_loses_no_printed_result(tmp_path, monkeypatch, capsys):
    """The step table is printed before any file is written, so a write that fails although the
    paths were checked (a full disk) still leaves the user the run's result."""
    from fliptosee.robot import meshcat

    def full(cloud, path, *args):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(meshcat, "save_cloud_png", full)
    with pytest.raises(OSError, match="No space left on device"):
        run(load_config(DemoConfig, TINY, [f"out_dir={tmp_path}", "regrasps=0"]))
    out = capsys.readouterr().out
    assert re.search(r"^step 0: coverage +\d+\.\d % +points +\d+ +first view$", out, re.M), out


def test_cli_demo_serves_meshcat_live_until_ctrl_c(tmp_path):
    """``--meshcat``: the replay is served on localhost (the page loads) until SIGINT, then a clean exit."""
    import signal
    import urllib.request

    cmd = [sys.executable, "-u", "-m", "fliptosee.cli", "demo", "--config", str(TINY), "--regrasps", "0",
           "--out-dir", str(tmp_path), "--meshcat"]
    # A shell without job control starts background jobs with SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler: give the demo the terminal's default, as a user has.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        lines = []
        for line in proc.stdout:             # ends at EOF if the demo dies first
            lines.append(line)
            if "meshcat is serving the replay at " in line:
                break
        assert "meshcat is serving the replay at " in lines[-1], "".join(lines) + proc.stderr.read()
        url = lines[-1].split(" at ")[1].split(";")[0].strip()
        assert url.startswith("http://") and url == lines[0].split("meshcat: ")[1].strip()
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200 and b"meshcat" in page.read().lower()
        assert proc.poll() is None           # still serving after the request
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert "demo: 0 regrasp steps in " in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.skipif(chromium() is None, reason="chromium is not installed (setup.sh installs Debian's "
                                               "'chromium' when run as root)")
def test_static_html_replay_renders_the_robot_in_headless_chromium(tmp_path):
    import matplotlib.image as mpimg

    html = tmp_path / "replay.html"
    run(load_config(DemoConfig, TINY, [f"out_dir={tmp_path}", "regrasps=0", f"html={html}"]), progress=False)
    assert html.stat().st_size > 100_000      # meshcat's JavaScript is inlined

    def screenshot():
        shot = screenshot_html(html, tmp_path / "shot.png")
        return None if shot is None else mpimg.imread(shot)[:, :, :3]

    # The UR10e's joint caps are "ur_blue" (0.09, 0.45, 0.76); shading moves it, so take a box around it.
    def blue_pixels(img):
        return ((np.abs(img[:, :, 0] - 0.09) < 0.12) & (np.abs(img[:, :, 1] - 0.45) < 0.15)
                & (img[:, :, 2] > 0.6)).sum()

    for _ in range(3):   # a render under heavy load can come out before the scene is drawn: retry
        img = screenshot()
        if img is not None and img.std() > 0.05 and blue_pixels(img) > 50:
            break
    assert img is not None, "chromium wrote no screenshot"
    assert img.std() > 0.05                   # not a blank page
    assert blue_pixels(img) > 50
    # ... and the table top (0.62, 0.50, 0.36).
    table = (np.abs(img[:, :, 0] - 0.62) < 0.15) & (np.abs(img[:, :, 1] - 0.50) < 0.15) & (np.abs(img[:, :, 2] - 0.36) < 0.15)
    assert table.sum() > 500

"""The executors: failure semantics of map_unordered, local pool workers that do not outlive
a killed parent, and dataset generation on local Ray —
byte-identical to the local executor, and complete and identical after a worker is killed
and the run repeated.  The Ray tests skip when Ray is not installed (pip install -e '.[ray]')."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from fliptosee.config import DatasetConfig, load_config
from fliptosee.data import generate as generate_module
from fliptosee.data.generate import generate
from fliptosee.data.table import TABLE_NAME
from fliptosee.executors import init_local_ray, map_unordered

ROOT = Path(__file__).resolve().parents[1]
TINY_YAML = ROOT / "configs" / "tiny.yaml"
# The local executor's tiny table: test_generate.py regenerates it byte for byte with the pool.
COMMITTED = ROOT / "data" / "tiny" / TABLE_NAME
VICTIM = "b8_0001"  # the object whose worker is killed


def _half(x: int) -> float:
    if x == 3:
        raise ValueError("unit 3 fails")
    return x / 2


def mini(out_dir: Path) -> DatasetConfig:
    """Three small objects with a handful of drops (as in test_generate.py): seconds."""
    return DatasetConfig(name="mini", out_dir=str(out_dir), id_counts={5: 2}, ood_counts={6: 1},
                         split_fractions=(0.5, 0.5, 0.0), n_drops=6, tilts_deg=(5.0,), n_tilt_dirs=1,
                         workers=2)


# ---------------------------------------------------------------- no Ray needed
def test_local_inline_runs_every_unit_then_raises_the_first_error():
    seen = []
    with pytest.raises(ValueError, match="unit 3 fails"):
        for item, result in map_unordered(_half, range(6), workers=1):
            seen.append((item, result))
    assert seen == [(0, 0.0), (1, 0.5), (2, 1.0), (4, 2.0), (5, 2.5)]  # the units after 3 still ran


def test_local_pool_runs_every_unit_then_raises_the_first_error():
    seen = {}
    with pytest.raises(ValueError, match="unit 3 fails"):
        for item, result in map_unordered(_half, range(6), workers=2):
            seen[item] = result
    assert seen == {0: 0.0, 1: 0.5, 2: 1.0, 4: 2.0, 5: 2.5}


def test_bad_arguments_and_missing_ray(monkeypatch):
    with pytest.raises(ValueError, match="executor must be one of"):
        list(map_unordered(_half, [1], workers=1, executor="dask"))
    with pytest.raises(ValueError, match="needs executor='ray'"):
        list(map_unordered(_half, [1], workers=1, address="auto"))
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ImportError, match=r"pip install -e '\.\[ray\]'"):
        list(map_unordered(_half, [1], workers=1, executor="ray"))


# A parent that fans out units which outlast it: each records its worker's pid, then sleeps.
KILLED_PARENT = """
import os, sys, time
from pathlib import Path
from fliptosee.executors import init_local_ray, map_unordered

def unit(i):
    Path(sys.argv[1], f"{os.getpid()}.pid").touch()
    time.sleep(600)

if __name__ == "__main__":
    for _ in map_unordered(unit, range(4), workers=2):
        pass
"""


def _alive(pid: int) -> bool:
    """Running (a zombie counts as gone: who reaps orphans depends on the machine's init)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _poll(condition, seconds: float) -> bool:
    """Whether ``condition()`` holds within ``seconds`` (a liveness bound, not a speed check)."""
    end = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.2)
    return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pool_workers_exit_when_the_parent_is_killed(tmp_path):
    """SIGKILL runs no clean-up in the parent: its workers, mid-unit, must still go with it."""
    script = tmp_path / "parent.py"
    script.write_text(KILLED_PARENT)
    pids = tmp_path / "pids"
    pids.mkdir()
    parent = subprocess.Popen([sys.executable, str(script), str(pids)], cwd=ROOT)
    workers: list[int] = []
    try:
        assert _poll(lambda: len(list(pids.iterdir())) == 2, 120), "the pool's two units never started"
        workers = [int(p.stem) for p in pids.iterdir()]
        assert all(_alive(pid) for pid in workers)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        assert _poll(lambda: not any(_alive(pid) for pid in workers), 30), \
            f"pool workers {[p for p in workers if _alive(p)]} outlived their killed parent"
    finally:
        parent.kill()
        for pid in workers:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


# ---------------------------------------------------------------- local Ray
@pytest.fixture(scope="module")
def ray_local():
    """One local Ray instance (2 CPUs) for the module; map_unordered uses it rather than its own."""
    ray = pytest.importorskip("ray")
    init_local_ray(2)
    yield ray
    ray.shutdown()


def test_local_ray_workers_run_unniced(ray_local):
    """Workers at the caller's niceness (0 here), not Ray's 15: at 15 they starve under load."""
    def niceness(_):
        import os
        return os.nice(0)

    assert [r for _, r in map_unordered(niceness, range(4), workers=2, executor="ray")] == [os.nice(0)] * 4


def test_a_ray_instance_map_unordered_starts_runs_unniced():
    """The instance map_unordered starts itself (no caller's ray.init), in a fresh interpreter."""
    pytest.importorskip("ray")
    code = ("import os\nfrom fliptosee.executors import map_unordered\n"
            "def niceness(_):\n    import os\n    return os.nice(0)\n"
            "print(sorted(r for _, r in map_unordered(niceness, range(2), workers=2, executor='ray')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == str([os.nice(0)] * 2)


def test_ray_map_runs_every_unit_then_raises_the_first_error(ray_local):
    def half(x):  # a closure, which Ray ships by value (workers cannot import this test module)
        if x == 3:
            raise ValueError("unit 3 fails")
        return x / 2

    seen = {}
    with pytest.raises(ValueError, match="unit 3 fails"):  # Ray's RayTaskError is also a ValueError
        for item, result in map_unordered(half, range(6), workers=2, executor="ray"):
            seen[item] = result
    assert seen == {0: 0.0, 1: 0.5, 2: 1.0, 4: 2.0, 5: 2.5}


@pytest.mark.skipif(not COMMITTED.is_file(), reason=f"{COMMITTED} not present")
def test_tiny_on_ray_is_byte_identical_to_local(ray_local, tmp_path):
    config = replace(load_config(DatasetConfig, TINY_YAML), out_dir=str(tmp_path / "tiny"))
    path = generate(config, progress=False, executor="ray")
    assert path.read_bytes() == COMMITTED.read_bytes()


def test_ray_retries_a_killed_worker(ray_local, tmp_path, monkeypatch):
    """A worker that dies once is retried by Ray: the run completes, identical to local."""
    marker = tmp_path / "killed_once"

    def run_unit_or_die_once(config, spec):  # a closure: Ray ships it by value
        import os
        from fliptosee.data import generate as g  # the real one (workers do not see the patch)

        if spec["id"] == "b5_0001" and not marker.exists():
            marker.touch()
            os._exit(1)  # the worker process dies mid-run, as when a node is lost
        return g._run_unit(config, spec)

    local = generate(replace(mini(tmp_path / "local"), workers=1), progress=False)
    monkeypatch.setattr(generate_module, "_run_unit", run_unit_or_die_once)
    on_ray = generate(mini(tmp_path / "ray"), progress=False, executor="ray")
    assert marker.exists()
    assert on_ray.read_bytes() == local.read_bytes()


@pytest.mark.skipif(not COMMITTED.is_file(), reason=f"{COMMITTED} not present")
def test_killed_worker_loses_only_its_object_and_a_rerun_fills_the_gap(ray_local, tmp_path, monkeypatch):
    """Kill the worker of one object on every try (past Ray's retries): the run fails having
    written every other shard; the rerun computes only that object and gives the local table."""
    ray = ray_local

    def run_unit_or_die(config, spec):
        import os
        from fliptosee.data import generate as g

        if spec["id"] == VICTIM:
            os._exit(1)
        return g._run_unit(config, spec)

    config = replace(load_config(DatasetConfig, TINY_YAML), out_dir=str(tmp_path / "tiny"))
    shards = Path(config.out_dir) / "shards"
    with monkeypatch.context() as m:
        m.setattr(generate_module, "_run_unit", run_unit_or_die)
        with pytest.raises(ray.exceptions.WorkerCrashedError):
            generate(config, progress=False, executor="ray")
    assert not (Path(config.out_dir) / TABLE_NAME).exists()
    written = {p.stem: p.stat().st_mtime_ns for p in shards.glob("*.json")}
    assert len(written) == 11 and VICTIM not in written  # every other object survived

    path = generate(config, progress=False, executor="ray")
    assert path.read_bytes() == COMMITTED.read_bytes()
    assert {p.stem: p.stat().st_mtime_ns for p in shards.glob("*.json") if p.stem != VICTIM} == written

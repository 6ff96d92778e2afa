"""Tests for fliptosee.memory: a prediction stops faulting its activations back in."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from fliptosee.memory import INT_MAX, retain_freed_memory

REPO = Path(__file__).resolve().parents[1]
THP = Path("/sys/kernel/mm/transparent_hugepage/enabled")

FAULTS_PER_CALL = """
import json, resource, sys
from fliptosee.geometry.cloud_files import read_cloud
from fliptosee.examples import EXAMPLE_CLOUD
from fliptosee.prior import PlacementPrior
prior = PlacementPrior.load(retain_memory=sys.argv[1] == "retain")
cloud = read_cloud(EXAMPLE_CLOUD)
for _ in range(5):
    prior.propose(cloud)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    prior.propose(cloud)
print(json.dumps((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20))
"""


def faults_per_propose(mode: str) -> float:
    """Minor page faults per float32 ``propose`` call of the committed prior, in a fresh
    process (malloc settings are per process; none inherited from this one)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k not in ("GLIBC_TUNABLES", "LD_PRELOAD")}
    proc = subprocess.run([sys.executable, "-c", FAULTS_PER_CALL, mode], capture_output=True, text=True, cwd=REPO,
                          timeout=300, check=False, env={**env, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the setting is glibc's")
@pytest.mark.skipif(THP.is_file() and "[always]" in THP.read_text(),
                    reason="transparent huge pages on every mapping change how many faults a mapping takes")
def test_retained_memory_removes_the_page_faults_of_a_prediction():
    default, retained = faults_per_propose("default"), faults_per_propose("retain")
    # glibc's own thresholds: the activations are mapped afresh on every call (800-1 000
    # faults a call on the boxes here); retained, they are reused.
    assert default > 200, default
    assert retained < 0.05 * default and retained < 50, (default, retained)


def test_retain_freed_memory_checks_its_arguments():
    with pytest.raises(ValueError, match="mmap_threshold"):
        retain_freed_memory(mmap_threshold=0)
    with pytest.raises(ValueError, match="mmap_threshold"):
        retain_freed_memory(mmap_threshold=64 << 20, trim_threshold=32 << 20)
    with pytest.raises(ValueError, match="mmap_threshold"):   # mallopt's C int would wrap it
        retain_freed_memory(trim_threshold=INT_MAX + 1)
    assert retain_freed_memory() is (platform.libc_ver()[0] == "glibc")

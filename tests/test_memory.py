"""Tests for fliptosee.memory: a prediction stops faulting its activations back in."""

from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

from fliptosee.memory import retain_freed_memory

FAULTS_PER_CALL = """
import json, resource, sys
from fliptosee.cli import read_cloud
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
    """Minor page faults per ``propose`` call, in a fresh process (malloc settings are per process)."""
    out = subprocess.run([sys.executable, "-c", FAULTS_PER_CALL, mode], capture_output=True, text=True,
                         check=True, env={"OMP_NUM_THREADS": "1", "PATH": ""})
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the setting is glibc's")
def test_retained_memory_removes_the_page_faults_of_a_prediction():
    default, retained = faults_per_propose("default"), faults_per_propose("retain")
    # glibc's own thresholds: the activations are mapped afresh on every call (~2 000 faults
    # a call on the boxes here); retained, they are reused.
    assert default > 200, default
    assert retained < 0.05 * default and retained < 50, (default, retained)


def test_retain_freed_memory_checks_its_arguments():
    with pytest.raises(ValueError, match="mmap_threshold"):
        retain_freed_memory(mmap_threshold=0)
    with pytest.raises(ValueError, match="mmap_threshold"):
        retain_freed_memory(mmap_threshold=64 << 20, trim_threshold=32 << 20)
    assert retain_freed_memory() is (platform.libc_ver()[0] == "glibc")

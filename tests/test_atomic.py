"""Atomic writes: a clean exit replaces the file, a failure leaves the old one and no temporary,
and what a killed writer leaves is swept once it is stale."""

import os
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from fliptosee.atomic import atomic_open, remove_stale_temporaries, write_atomic


def test_text_replaces_file_with_shared_mode(tmp_path):
    path = tmp_path / "sub" / "table.json"
    write_atomic(path, "old\n")
    write_atomic(path, "new ε\n")
    assert path.read_text(encoding="utf-8") == "new ε\n"
    assert (path.stat().st_mode & 0o777) == 0o644
    assert [p.name for p in path.parent.iterdir()] == ["table.json"]


def test_failure_keeps_old_file_and_removes_temporary(tmp_path):
    path = tmp_path / "views.npz"
    np.savez(path, a=np.arange(3))
    with pytest.raises(RuntimeError, match="killed"):
        with atomic_open(path) as f:
            f.write(b"half a file")
            raise RuntimeError("killed mid-write")
    with np.load(path) as data:
        np.testing.assert_array_equal(data["a"], np.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["views.npz"]


def test_binary_writers_round_trip(tmp_path):
    with atomic_open(tmp_path / "idx.npz") as f:
        np.savez(f, c1=np.arange(5, dtype=np.int16))
    with np.load(tmp_path / "idx.npz") as data:
        np.testing.assert_array_equal(data["c1"], np.arange(5))
    with atomic_open(tmp_path / "last.pt") as f:
        torch.save({"epoch": 7, "w": torch.ones(2)}, f)
    ck = torch.load(tmp_path / "last.pt")
    assert ck["epoch"] == 7 and torch.equal(ck["w"], torch.ones(2))


def test_a_killed_writer_leaves_only_a_temporary_which_is_swept_once_stale(tmp_path):
    path = tmp_path / "b7_0003.json"
    write_atomic(path, "old\n")
    killed = ("import os, sys\nfrom fliptosee.atomic import atomic_open\n"
              "with atomic_open(sys.argv[1]) as f:\n    f.write(b'half'); f.flush(); os._exit(9)\n")
    assert subprocess.run([sys.executable, "-c", killed, str(path)]).returncode == 9
    (left,) = [p for p in tmp_path.iterdir() if p != path]
    assert left.name.startswith(".b7_0003.json.") and left.name.endswith(".tmp")
    assert path.read_text() == "old\n"
    live = tmp_path / ".last.pt.abc123.tmp"          # a writer on another host, still at work
    live.write_bytes(b"...")
    assert remove_stale_temporaries(tmp_path) == []  # both younger than an hour
    os.utime(left, (time.time() - 7200,) * 2)
    assert remove_stale_temporaries(tmp_path) == [left]
    assert sorted(p.name for p in tmp_path.iterdir()) == [live.name, path.name]
    assert remove_stale_temporaries(tmp_path / "missing") == []

"""Atomic writes: a clean exit replaces the file, a failure leaves the old one and no temporary."""

import numpy as np
import pytest
import torch

from fliptosee.atomic import atomic_open, write_atomic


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

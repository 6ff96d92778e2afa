"""Atomic file writes: readers and killed runs see the old file or the new one, never a part.

Every artefact that a long job or a shared folder holds (ground-truth tables and their
shards, view and index caches, checkpoints, result files and figures) goes through
:func:`atomic_open`: a unique temporary file beside the target, fsync, then a rename.
Writers on several hosts sharing the folder (Ray on NFS) never share a temporary file.
A writer killed mid-write (SIGKILL, OOM, a pool worker whose parent died) leaves its hidden
temporary file behind; :func:`remove_stale_temporaries` clears them where a job resumes.
"""

from __future__ import annotations

import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Iterator


TMP_SUFFIX = ".tmp"


@contextmanager
def atomic_open(path: str | Path) -> Iterator[BinaryIO]:
    """Open a binary file that replaces ``path`` when the block exits cleanly.

    The parent folder is created.  The file gets mode 0644 (not mkstemp's 0600: tables
    and caches are shared).  On an exception the temporary file is removed and ``path``
    is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o644)
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_open(path) as f:
        f.write(text.encode("utf-8"))


def save_png(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure to ``path`` as a PNG, atomically; returns the path."""
    with atomic_open(path) as f:
        fig.savefig(f, format="png", dpi=dpi)
    return Path(path)


def remove_stale_temporaries(folder: str | Path, min_age_s: float = 3600.0) -> list[Path]:
    """Remove the hidden temporary files that killed writers left in ``folder``; returns them.

    Only :func:`atomic_open`'s own names (``.<target>.<random>.tmp``) untouched for
    ``min_age_s`` go: a live writer on another host sharing the folder touches its file as
    it writes (the largest, a checkpoint, takes seconds).  A missing folder has none.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    cutoff = time.time() - min_age_s
    removed = []
    for tmp in folder.glob(f".*{TMP_SUFFIX}"):
        try:
            if tmp.is_file() and tmp.stat().st_mtime < cutoff:
                tmp.unlink()
                removed.append(tmp)
        except FileNotFoundError:   # another host's sweep or writer got there first
            pass
    return removed


def check_output_path(path: str | Path, what: str, folder: bool = False) -> Path:
    """Refuse an output that could not be written, before the work that makes it.

    ``path`` is a file to write (``folder`` False) or a folder to fill.  It need not exist,
    but it must not exist as the other kind, and its nearest existing ancestor must be a
    writable folder (:func:`fliptosee.atomic.atomic_open` creates the folders between).

    Raises:
        ValueError: naming ``what`` (the config key) and the path.
    """
    path = Path(path)
    if path.exists() and path.is_dir() != folder:
        raise ValueError(f"{what}: {path} is {'a file, not a directory' if folder else 'a directory, not a file'}")
    base = path if folder else path.parent
    while not base.exists():   # ends: "." and "/" exist
        base = base.parent
    if not base.is_dir():
        raise ValueError(f"{what}: cannot create {path}: {base} is a file, not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ValueError(f"{what}: cannot write {path}: {base} is not writable")
    return path

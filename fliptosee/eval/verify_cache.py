"""A persistent cache of physical verification outcomes, one small JSON file per object.

Verifying a proposal is a Drake drop (~15 ms, up to ~70 ms when it never
settles), and the same drop recurs: reruns, the +z of "flip" and of several
methods, the density-ranked proposals shared by every robustness head of one
checkpoint, the box axes BBF and RPF both find.  Outcomes are therefore cached,
keyed by

    (table digest, protocol version, object id, placement index, quantised normal)

Quantisation.  A proposal ``n_C`` is rounded component-wise to
:data:`DECIMALS` = 3 decimals and renormalised (``-0.0`` written as ``0.0``);
the angular distance to the original is at most about 0.05 deg.  The *quantised*
normal is what gets dropped, so a cached outcome is exactly the outcome of its
key and never depends on which of two nearby proposals came first.  A 0.05 deg
change of the drop orientation is far inside the 10 deg tolerance of the
success test.

Files.  ``<root>/<table digest>-v<VERSION>/<object id>[-<geometry>].json``::

    {"schema": "fliptosee.verify_cache/1", "table_digest": "...", "object": "b7_0003",
     ["geometry": "...",] "entries": {"<placement>|<x>,<y>,<z>": [success, settled, reason, [nx, ny, nz]], ...}}

The table digest is the hash of the dataset config (physics, settling, eps and
clearance included), so a table generated with other settings gets a fresh
cache.  A polycube is fixed by its table entry; a scanned object is not (its mesh
folder is an argument), so its cache also names the mesh file's digest
(``geometry``): other meshes under the same ids get their own files.  Change :data:`VERSION` when the verification protocol itself changes.
An object's file is written atomically (temporary file + rename), merged with
what is on disk at that moment, so two runs that share an object lose nothing
worse than a duplicate drop.  One evaluation worker owns one object at a time.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fliptosee.data.table import write_atomic

SCHEMA = "fliptosee.verify_cache/1"
VERSION = 1     # bump when verify_proposal's protocol changes
DECIMALS = 3    # quantisation grid of the cached normal: <= ~0.05 deg from the proposal


def quantise_normal(n_C: np.ndarray) -> tuple[str, np.ndarray]:
    """Snap a proposal onto the cache lattice.

    Args:
        n_C: (3,) finite non-zero normal (any length).
    Returns:
        (key, q_C): the lattice key ``"x,y,z"`` and the (3,) unit normal that is verified.
    Raises:
        ValueError: for a malformed or zero normal.
    """
    n_C = np.asarray(n_C, dtype=float)
    if n_C.shape != (3,) or not np.all(np.isfinite(n_C)) or np.linalg.norm(n_C) < 1e-9:
        raise ValueError(f"normal must be a finite non-zero 3-vector, got {n_C}")
    r = np.round(n_C / np.linalg.norm(n_C), DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0
    if np.linalg.norm(r) < 1e-9:  # impossible for a unit vector at 3 decimals; kept as a guard
        raise ValueError(f"normal {n_C} rounds to zero")
    key = ",".join(f"{x:.{DECIMALS}f}" for x in r)
    q = np.array([float(x) for x in key.split(",")])  # from the key itself: the same bits on every call
    return key, q / np.linalg.norm(q)


@dataclass(frozen=True)
class CachedVerification:
    """A cached (or fresh) outcome; mirrors :class:`fliptosee.sim.drops.Verification`."""

    success: bool
    settled: bool
    reason: str
    n_settled_C: np.ndarray


def _safe_name(object_id: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", object_id)
    if not name or name.startswith("."):
        name = "_" + name
    return name


class ObjectVerifyCache:
    """The cached outcomes of one object; ``get``/``put`` in memory, ``flush`` to disk.

    Args:
        root: cache root directory (e.g. ``cache/verify``), or None for a
            memory-only cache (nothing read or written).
        table_digest: ``table.header["config_digest"]``.  object_id: the object's id.
        geometry: a digest of the object's mesh where the table does not fix it (scans), or None.
    """

    def __init__(self, root: str | Path | None, table_digest: str, object_id: str, geometry: str | None = None):
        self.table_digest, self.object_id, self.geometry = table_digest, object_id, geometry
        name = object_id if geometry is None else f"{object_id}-{geometry}"
        self.path = None if root is None else Path(root) / f"{table_digest}-v{VERSION}" / f"{_safe_name(name)}.json"
        self.entries: dict[str, list] = self._read()
        self._dirty = False
        self.hits = 0
        self.misses = 0

    def _read(self) -> dict[str, list]:
        if self.path is None or not self.path.is_file():
            return {}
        try:
            data = json.loads(self.path.read_text())
        except json.JSONDecodeError:  # cannot happen with atomic writes; recompute rather than fail
            return {}
        if data.get("schema") != SCHEMA or data.get("table_digest") != self.table_digest \
                or data.get("object") != self.object_id or data.get("geometry") != self.geometry:
            raise ValueError(f"{self.path}: not a verification cache of object {self.object_id!r} "
                             f"(table {self.table_digest}, geometry {self.geometry}); delete it")
        return data["entries"]

    @staticmethod
    def key(placement: int, normal_key: str) -> str:
        return f"{int(placement)}|{normal_key}"

    def get(self, placement: int, normal_key: str) -> CachedVerification | None:
        """The cached outcome, or None (counts a hit or a miss)."""
        e = self.entries.get(self.key(placement, normal_key))
        if e is None:
            self.misses += 1
            return None
        self.hits += 1
        return CachedVerification(bool(e[0]), bool(e[1]), str(e[2]), np.array(e[3], dtype=float))

    def put(self, placement: int, normal_key: str, outcome) -> None:
        """Store an outcome (anything with success, settled, reason, n_settled_C)."""
        self.entries[self.key(placement, normal_key)] = [
            bool(outcome.success), bool(outcome.settled), str(outcome.reason),
            [round(float(x), 6) for x in outcome.n_settled_C]]
        self._dirty = True

    def flush(self) -> None:
        """Merge with the file on disk and write it atomically (no-op when nothing is new)."""
        if self.path is None or not self._dirty:
            return
        merged = {**self._read(), **self.entries}
        body = {"schema": SCHEMA, "table_digest": self.table_digest, "object": self.object_id,
                **({} if self.geometry is None else {"geometry": self.geometry}),
                "entries": dict(sorted(merged.items()))}
        write_atomic(self.path, json.dumps(body, separators=(",", ":")) + "\n")
        self.entries = merged
        self._dirty = False

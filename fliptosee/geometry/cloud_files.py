"""Point-cloud files: PLY, PCD, XYZ and NPY to (N, 3) float64 points, numpy only.

PLY (ascii, binary little / big endian) and PCD (ascii, binary) are parsed here, so a
file is checked against its own header: one that holds fewer points than it declares
(cut off, say) is an error naming the file, never a cloud padded with zeros (open3d
returns every declared point of a short file, the missing ones as zeros, with exit 0).
Only a ``binary_compressed`` PCD goes through open3d, imported then, its console output
sent to stderr, and its point count checked against the header.  XYZ: one point a line
(the first three numbers).  NPY: a float array of shape (N, 3).

Every error is a ``ValueError`` (or ``FileNotFoundError``) whose message names the file.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz", ".npy")
_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_PCD_TYPES = {"F": "f", "I": "i", "U": "u"}


def read_cloud(path: str | Path) -> np.ndarray:
    """(N, 3) float64 points of a PLY, PCD, XYZ or NPY file (the suffix decides).

    Raises:
        FileNotFoundError: no such file.  ValueError: a directory, another suffix, or a
            file that is not a complete cloud of that format, naming the file.
    """
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{p} is a directory, not a point cloud file")
    if not p.is_file():
        raise FileNotFoundError(f"point cloud not found: {p}")
    suffix = p.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise ValueError(f"{p}: unsupported cloud format {p.suffix!r} (use {', '.join(CLOUD_SUFFIXES)})")
    reader = {".ply": _read_ply, ".pcd": _read_pcd, ".xyz": _read_xyz, ".npy": _read_npy}[suffix]
    points = reader(p)
    if len(points) == 0:
        raise ValueError(f"{p}: the file holds no points")
    return points


def _read_npy(p: Path) -> np.ndarray:
    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise ValueError(f"{p}: not a readable .npy array ({' '.join(str(e).split())})") from e
    if not isinstance(a, np.ndarray):
        raise ValueError(f"{p}: holds {type(a).__name__}, not one array (save the cloud with np.save)")
    if a.dtype.kind != "f":
        raise ValueError(f"{p}: holds {a.dtype} values; a point cloud is floating-point coordinates (N, 3)")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{p}: holds an array of shape {a.shape}; a point cloud is (N, 3)")
    return a.astype(np.float64)


def _read_xyz(p: Path) -> np.ndarray:
    rows = []
    for number, line in enumerate(p.read_bytes().splitlines(), 1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) < 3:
            raise ValueError(f"{p}: line {number} holds {len(tokens)} numbers, not x y z (cut off?)")
        rows.append(tokens[:3])
    return _numbers(p, rows, (len(rows), 3))


def _numbers(p: Path, tokens, shape: tuple[int, int]) -> np.ndarray:
    try:
        return np.array(tokens, dtype=bytes).astype(np.float64).reshape(shape)
    except ValueError as e:
        raise ValueError(f"{p}: not a table of numbers ({' '.join(str(e).split())})") from e


def _header(p: Path, data: bytes, magic: bytes, last: bytes) -> tuple[list[list[str]], int]:
    """The header's lines (split into words) up to and including the one starting with ``last``,
    and the offset of the first byte after it."""
    if not data.startswith(magic):
        raise ValueError(f"{p}: not a {p.suffix[1:].upper()} file (it does not start with {magic.decode()!r})")
    lines, start = [], 0
    while True:
        end = data.find(b"\n", start)
        if end < 0:
            raise ValueError(f"{p}: the header has no {last.decode()!r} line (cut off?)")
        words = data[start:end].decode("ascii", errors="replace").split()
        start = end + 1
        if words:
            lines.append(words)
            if words[0].encode() == last:
                return lines, start


def _rows(p: Path, body: bytes, skip: int, n: int, width: int, what: str) -> np.ndarray:
    """n ascii rows of ``width`` numbers after ``skip`` rows of ``body``; every one must end
    with a newline, so a file cut inside its last row is caught."""
    parts = body.split(b"\n", skip + n)
    complete = len(parts) - 1          # rows followed by a newline
    if complete < skip + n:
        raise ValueError(f"{p}: the header declares {n} {what}, the file holds {max(complete - skip, 0)} complete "
                         f"rows of them (cut off?)")
    rows = [r.split() for r in parts[skip:skip + n]]
    short = next((i for i, r in enumerate(rows) if len(r) != width), None)
    if short is not None:
        raise ValueError(f"{p}: row {short + 1} of the {what} holds {len(rows[short])} numbers, "
                         f"the header declares {width}")
    return _numbers(p, rows, (n, width))


def _records(p: Path, body: bytes, offset: int, dtype: np.dtype, n: int, what: str) -> np.ndarray:
    """n binary records after ``offset`` bytes of ``body``."""
    have = max(len(body) - offset, 0) // dtype.itemsize
    if have < n:
        raise ValueError(f"{p}: the header declares {n} {what}, the file holds {have} (cut off?)")
    return np.frombuffer(body, dtype=dtype, count=n, offset=offset)


def _xyz_index(p: Path, names: list[str]) -> list[int]:
    """Where x, y and z are among the per-point values ``names``."""
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise ValueError(f"{p}: the points have no {', '.join(missing)} (fields {' '.join(names)})")
    return [names.index(c) for c in "xyz"]


def _read_ply(p: Path) -> np.ndarray:
    data = p.read_bytes()
    lines, start = _header(p, data, b"ply", b"end_header")
    fmt = next((w[1] for w in lines if w[0] == "format" and len(w) > 1), None)
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"{p}: unknown PLY format {fmt!r}")
    elements: list[tuple[str, int, list[list[str]]]] = []
    for w in lines:
        if w[0] == "element" and len(w) == 3:
            elements.append((w[1], int(w[2]), []))
        elif w[0] == "property" and elements:
            elements[-1][2].append(w[1:])
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise ValueError(f"{p}: the PLY header declares no vertex element")
    before, (_, n, props) = elements[:names.index("vertex")], elements[names.index("vertex")]
    columns = [pr[1] for pr in props]
    body = data[start:]
    if fmt == "ascii":
        return _rows(p, body, sum(e[1] for e in before), n, len(props), "vertices")[:, _xyz_index(p, columns)]
    order = "<" if fmt == "binary_little_endian" else ">"
    for name, _, e_props in [*before, ("vertex", n, props)]:
        bad = next((pr[0] for pr in e_props if pr[0] not in _PLY_TYPES), None)
        if bad is not None:
            raise ValueError(f"{p}: the {name} element, at or before the vertices, has a property of type {bad!r}; "
                             f"only scalar types are read there")
    offset = sum(count * np.dtype([(f"f{i}", order + _PLY_TYPES[pr[0]]) for i, pr in enumerate(e_props)]).itemsize
                 for _, count, e_props in before)
    vertex = np.dtype([(f"f{i}", order + _PLY_TYPES[pr[0]]) for i, pr in enumerate(props)])
    xyz = _xyz_index(p, columns)
    records = _records(p, body, offset, vertex, n, "vertices")
    return np.column_stack([records[f"f{i}"].astype(np.float64) for i in xyz])


def _read_pcd(p: Path) -> np.ndarray:
    data = p.read_bytes()
    lines, start = _header(p, data, b"", b"DATA")
    head = {w[0].upper(): w[1:] for w in lines if not w[0].startswith("#")}
    try:
        fields = head["FIELDS"]
        sizes = [int(v) for v in head.get("SIZE", ["4"] * len(fields))]
        types = head.get("TYPE", ["F"] * len(fields))
        counts = [int(v) for v in head.get("COUNT", ["1"] * len(fields))]
        n = int(head["POINTS"][0]) if "POINTS" in head else int(head["WIDTH"][0]) * int(head.get("HEIGHT", ["1"])[0])
        kind = head["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as e:
        raise ValueError(f"{p}: not a PCD header (FIELDS, SIZE, TYPE, COUNT, POINTS, DATA): {e!r}") from e
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise ValueError(f"{p}: the PCD header's FIELDS, SIZE, TYPE and COUNT differ in length")
    columns = [f if c == 1 else f"{f}_{i}" for f, c in zip(fields, counts) for i in range(c)]
    body = data[start:]
    if kind == "ascii":
        return _rows(p, body, 0, n, sum(counts), "points")[:, _xyz_index(p, columns)]
    if kind == "binary":
        try:
            dtype = np.dtype([(f"f{i}", f"<{_PCD_TYPES[t]}{s}", (c,) if c > 1 else ())
                              for i, (s, t, c) in enumerate(zip(sizes, types, counts))])
        except (KeyError, TypeError) as e:
            raise ValueError(f"{p}: a PCD field type the header gives is not F, I or U of 1-8 bytes: {e!r}") from e
        xyz = _xyz_index(p, [f if c == 1 else "" for f, c in zip(fields, counts)])
        records = _records(p, body, 0, dtype, n, "points")
        return np.column_stack([records[f"f{i}"].astype(np.float64) for i in xyz])
    if kind == "binary_compressed":
        return _read_pcd_open3d(p, n)
    raise ValueError(f"{p}: unknown PCD DATA {kind!r}")


def _read_pcd_open3d(p: Path, n: int) -> np.ndarray:
    """A binary_compressed PCD through open3d, its console output moved to stderr so stdout
    stays the caller's; its point count must be the header's ``n``."""
    import open3d as o3d

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        points = np.asarray(o3d.io.read_point_cloud(str(p), format="pcd").points)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    if len(points) != n:
        raise ValueError(f"{p}: the header declares {n} points, open3d read {len(points)} (cut off or corrupt?)")
    return points


def cloud_paths(arguments: list[str]) -> list[Path]:
    """The cloud files that command-line arguments name, in order.

    A file stands for itself (:func:`read_cloud` reports a missing one); a directory for its
    cloud files (suffixes :data:`CLOUD_SUFFIXES`, not in subfolders), sorted by name; an
    argument with ``*``, ``?`` or ``[`` that is no path for the files it matches, sorted.

    Raises:
        ValueError: a directory without cloud files, or a pattern that matches none.
    """
    import glob

    out: list[Path] = []
    for argument in arguments:
        p = Path(argument)
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in CLOUD_SUFFIXES and f.is_file())
            if not files:
                raise ValueError(f"{p} is a directory without point cloud files ({', '.join(CLOUD_SUFFIXES)})")
            out += files
        elif not p.exists() and any(c in argument for c in "*?["):
            files = sorted(Path(m) for m in glob.glob(argument) if Path(m).is_file())
            if not files:
                raise ValueError(f"no file matches {argument}")
            out += files
        else:
            out.append(p)
    return out

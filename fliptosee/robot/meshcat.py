"""Meshcat replay and cloud pictures of an exploration run.

Meshcat is optional everywhere: with ``meshcat=None`` the station has no visualiser
and these helpers are not called.  The replay is Drake's recording of the
``MeshcatVisualizer`` (``StartRecording`` / ``PublishRecording``), saved with
``Meshcat.StaticHtml()``: one self-contained HTML file (Drake inlines meshcat's
JavaScript; no network is needed to open it).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from fliptosee.atomic import save_png, write_atomic

# Where the cumulative clouds are drawn in the replay: beside the table, off the robot's path.
CLOUD_DISPLAY_OFFSET_W = np.array([0.65, 0.75, 0.0])


def make_meshcat():
    """A Meshcat server on localhost (first free port from 7000)."""
    from pydrake.geometry import Meshcat

    return Meshcat()


def start_recording(diagram) -> None:
    diagram.GetSubsystemByName("meshcat_visualizer").StartRecording(False)


def publish_recording(diagram) -> None:
    visualizer = diagram.GetSubsystemByName("meshcat_visualizer")
    visualizer.StopRecording()
    visualizer.PublishRecording()


def show_cloud(meshcat, name: str, cloud: np.ndarray, rgba=(0.10, 0.35, 0.90, 1.0)) -> None:
    """Draw a cloud (N, 3), shifted by :data:`CLOUD_DISPLAY_OFFSET_W` (centred on it)."""
    from pydrake.geometry import Rgba
    from pydrake.perception import PointCloud

    pc = PointCloud(len(cloud))
    pc.mutable_xyzs()[:] = (cloud - cloud.mean(axis=0) + CLOUD_DISPLAY_OFFSET_W + [0, 0, 0.1]).T
    meshcat.SetObject(f"/clouds/{name}", pc, 0.004, Rgba(*rgba))


def save_html(meshcat, path: str | Path) -> Path:
    """Write the replay as one self-contained HTML file, atomically; returns the path."""
    write_atomic(path, meshcat.StaticHtml())
    return Path(path)


def chromium() -> str | None:
    """The headless Chromium binary (Debian ``chromium``), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot_html(html: str | Path, png: str | Path, size: tuple[int, int] = (960, 720),
                    timeout: float = 300.0) -> Path | None:
    """Render a saved replay in headless Chromium after 5 s of virtual time; the PNG, or None.

    None when Chromium is missing, times out or writes nothing (it can, on a loaded
    machine); the caller decides whether that is an error.
    """
    exe = chromium()
    png = Path(png)
    png.unlink(missing_ok=True)
    if exe is None:
        return None
    # Chromium's helper processes (crashpad, zygote) can outlive the browser and still be writing
    # the profile when it is removed: run it in its own session and end the whole group after it.
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        proc = subprocess.Popen([exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                                 f"--user-data-dir={profile}", "--virtual-time-budget=5000", f"--screenshot={png}",
                                 f"--window-size={size[0]},{size[1]}", Path(html).resolve().as_uri()],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            png.unlink(missing_ok=True)   # a screenshot cut off mid-write is not one
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return png if png.is_file() else None


def save_cloud_png(cloud: np.ndarray, path: str | Path, title: str, coverage: float | None = None) -> Path:
    """Three orthographic views of a cloud (N, 3) in the map frame, each coloured by the hidden axis."""
    from matplotlib.figure import Figure   # no pyplot: never touches the caller's backend

    c = cloud - cloud.mean(axis=0)
    fig = Figure(figsize=(10, 3.6))
    axes = fig.subplots(1, 3)
    for ax, (i, j, label) in zip(axes, ((0, 1, "top (x, y)"), (0, 2, "front (x, z)"), (1, 2, "side (y, z)"))):
        ax.scatter(c[:, i] * 100, c[:, j] * 100, s=1.5, c=c[:, 3 - i - j], cmap="viridis")
        ax.set_aspect("equal")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("cm")
    suffix = "" if coverage is None else f"  (coverage {100 * coverage:.1f} % of the true surface within 5 mm)"
    fig.suptitle(f"{title}: {len(cloud)} points{suffix}", fontsize=10)
    fig.tight_layout()
    return save_png(fig, path)

"""The probes' shared ending: print a report as JSON and optionally write it to a file."""

from __future__ import annotations

import json


def emit(report: dict, path: str | None) -> None:
    """Print ``report`` as indented JSON; with ``path``, also write it there."""
    text = json.dumps(report, indent=1)
    print(text)
    if path:
        with open(path, "w") as f:
            f.write(text + "\n")

"""Committed weights by name: ``vmf_blocks`` is ``fliptosee/weights/vmf_blocks.pt``.

Wherever a checkpoint is asked for (``PlacementPrior.load``, ``fliptosee predict --weights``,
``fliptosee calibrate --weights``, the demo's ``weights``), a bare name (no folder, no suffix)
that is not a file names the published weights of that name (``fliptosee publish --name``); any
other value is a path.  numpy-free and torch-free, so a bad name fails before torch is imported.
"""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).parent / "weights"


def is_weights_name(value) -> bool:
    """Whether ``value`` is a bare name of committed weights rather than a path: a string with no
    folder and no suffix (``vmf_blocks``) that is not a file here."""
    if not isinstance(value, str) or not value:
        return False
    p = Path(value)
    return p.name == value and not p.suffix and not p.exists()


def committed_names(weights_dir: Path = WEIGHTS_DIR) -> list[str]:
    """The names of the weights published in ``weights_dir``."""
    return sorted(p.stem for p in weights_dir.glob("*.pt"))


def weights_path(weights: str | Path, weights_dir: Path = WEIGHTS_DIR) -> Path:
    """The checkpoint file ``weights`` names: the committed ``<name>.pt`` for a bare name, else
    the path itself (not checked here).

    Raises:
        FileNotFoundError: a name with no committed weights, listing those there are.
    """
    if not is_weights_name(weights):
        return Path(weights)
    path = weights_dir / f"{weights}.pt"
    if not path.is_file():
        raise FileNotFoundError(f"no committed weights named {weights!r} (committed: "
                                f"{', '.join(committed_names(weights_dir)) or 'none'}); pass a checkpoint path "
                                f"or one of those names")
    return path

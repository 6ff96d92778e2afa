"""FlipToSee on Drake: a probabilistic stable-placement prior and exploratory regrasps.

``from fliptosee import PlacementPrior`` loads torch lazily, so ``fliptosee.geometry``
stays importable without torch or pydrake.
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    if name in ("PlacementPrior", "Proposal"):
        from fliptosee import prior

        return getattr(prior, name)
    raise AttributeError(f"module 'fliptosee' has no attribute {name!r}")

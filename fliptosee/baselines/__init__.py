"""Geometric baselines for support-normal proposals; see :mod:`fliptosee.baselines.geometric`."""

from fliptosee.baselines.geometric import GEOMETRIC_METHODS

__all__ = ["GEOMETRIC_METHODS"]

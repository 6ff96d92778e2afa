"""Learned placement prior: PointNet++ encoder, vMF / GMM mixture heads, robustness head, baselines (torch)."""

"""Resampling (ALGORITHM.md, step 6): effective sample size and ancestor indices."""

from __future__ import annotations

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.core.rng import Stream, uniforms


def effective_sample_size(weights: np.ndarray) -> float:
    """1 / sum(w^2) for normalised weights `(P,)`."""
    return float(1.0 / np.sum(weights * weights))


def _ancestors(weights: np.ndarray, positions: np.ndarray) -> np.ndarray:
    cumulative = np.cumsum(weights)
    idx = np.searchsorted(cumulative, positions, side="right")
    # Round-off can leave cumsum[-1] a hair below 1.
    return np.minimum(idx, weights.shape[0] - 1)


def systematic_ancestors(weights: np.ndarray, u: float) -> np.ndarray:
    """Systematic resampling: positions (i + u) / P with one uniform u; `(P,)` ancestors.

    Each particle gets floor(P w) or ceil(P w) copies.
    """
    p = weights.shape[0]
    return _ancestors(weights, (np.arange(p) + u) / p)


def stratified_ancestors(weights: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Stratified resampling (Bailey's `stratified_resample`): positions (i + u_i) / P."""
    p = weights.shape[0]
    return _ancestors(weights, (np.arange(p) + u) / p)


def draw_ancestors(weights: np.ndarray, step: int, cfg: FilterConfig) -> np.ndarray | None:
    """Ancestors `(P,)` when the effective sample size is below the threshold, else None."""
    p = weights.shape[0]
    if effective_sample_size(weights) >= cfg.resample_threshold * p:
        return None
    if cfg.resampler == "systematic":
        u = uniforms(cfg.seed, Stream.RESAMPLE, step, np.zeros(1), 1)[0, 0]
        return systematic_ancestors(weights, u)
    u = uniforms(cfg.seed, Stream.RESAMPLE, step, np.arange(p), 1)[:, 0]
    return stratified_ancestors(weights, u)

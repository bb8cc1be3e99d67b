"""Angle helpers. All angles are radians."""

from __future__ import annotations

import numpy as np


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi] (pi itself only through round-off), elementwise."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def circular_mean(angle_rad: np.ndarray, weights: np.ndarray) -> float:
    """Weighted circular mean of angles `(P,)` with weights `(P,)` summing to one."""
    return float(np.arctan2(weights @ np.sin(angle_rad), weights @ np.cos(angle_rad)))

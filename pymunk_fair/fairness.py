"""Fairness of travelled distances: the paper's metric F, its reward, and spread statistics.

All functions take ``path_lengths`` of shape (N,) in world units (distance travelled per agent).
"""

from __future__ import annotations

import numpy as np

__all__ = ["fairness_index", "fairness_reward", "gini", "jain_index"]


def fairness_index(path_lengths: np.ndarray, epsilon: float = 1e-4) -> float:
    """F = mean(d) / (std(d) + epsilon), the inverse coefficient of variation (paper eq. 1).

    The standard deviation is the population one (ddof=0). All-zero distances give F = 0.
    """
    d = np.asarray(path_lengths, dtype=np.float64)
    if d.size == 0:
        return 0.0
    return float(d.mean() / (d.std() + epsilon))


def fairness_reward(fairness: float, scale: float = 1.0, shift: float = 5.0) -> float:
    """R_fair = lambda * tanh(F - tau0) (paper eq. 2); ``scale`` is lambda, ``shift`` is tau0."""
    return float(scale * np.tanh(fairness - shift))


def jain_index(path_lengths: np.ndarray) -> float:
    """Jain's index (sum d)^2 / (N sum d^2), in [1/N, 1]; 1 when all distances are equal (also all 0)."""
    d = np.asarray(path_lengths, dtype=np.float64)
    square_sum = float(np.dot(d, d))
    if d.size == 0 or square_sum == 0.0:
        return 1.0
    return float(d.sum() ** 2 / (d.size * square_sum))


def gini(path_lengths: np.ndarray) -> float:
    """Gini coefficient sum|d_i - d_j| / (2 N^2 mean(d)), in [0, 1 - 1/N]; 0 when all are equal."""
    d = np.asarray(path_lengths, dtype=np.float64)
    total = float(d.sum())
    if d.size == 0 or total == 0.0:
        return 0.0
    diff_sum = float(np.abs(d[:, None] - d[None, :]).sum())
    return diff_sum / (2.0 * d.size * total)

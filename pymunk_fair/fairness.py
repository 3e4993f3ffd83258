"""Fairness of travelled distances: the paper's metric F, its reward, and spread statistics.

All functions take ``path_lengths`` of shape (N,) in world units (distance travelled per agent).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fairness_index", "fairness_indices", "fairness_reward", "gini", "jain_index"]

_sum = np.add.reduce  # what ndarray.sum/mean/std reduce with (same pairwise summation)


def fairness_index(path_lengths: np.ndarray, epsilon: float = 1e-4) -> float:
    """F = mean(d) / (std(d) + epsilon), the inverse coefficient of variation (paper eq. 1).

    The standard deviation is the population one (ddof=0). All-zero distances give F = 0.
    """
    d = np.asarray(path_lengths, dtype=np.float64)
    n = d.size
    if n == 0:
        return 0.0
    # The operations of d.mean() and d.std() (numpy's own summation, then the same divisions
    # and square root), without their Python-level wrappers: this runs every env step.
    mean = _sum(d, axis=None) / n
    dev = d - mean
    dev *= dev
    return float(mean / (math.sqrt(_sum(dev, axis=None) / n) + epsilon))


def fairness_indices(path_lengths: np.ndarray, epsilon: float = 1e-4) -> np.ndarray:
    """:func:`fairness_index` of every row of ``path_lengths`` (B, N), shape (B,).

    The same operations row by row (numpy's summation along the contiguous last axis, then
    the same divisions and square root), so each entry equals :func:`fairness_index` of its
    row bit for bit; a batched env relies on that.
    """
    d = np.asarray(path_lengths, dtype=np.float64)
    n = d.shape[1]
    if n == 0:
        return np.zeros(d.shape[0])
    mean = _sum(d, axis=1) / n
    dev = d - mean[:, None]
    dev *= dev
    return mean / (np.sqrt(_sum(dev, axis=1) / n) + epsilon)


def fairness_reward(fairness: float, scale: float = 1.0, shift: float = 5.0) -> float:
    """R_fair = lambda * tanh(F - tau0) (paper eq. 2); ``scale`` is lambda, ``shift`` is tau0."""
    return float(scale * np.tanh(fairness - shift))


def jain_index(path_lengths: np.ndarray) -> float:
    """Jain's index (sum d)^2 / (N sum d^2), in [1/N, 1]; 1 when all distances are equal (also all 0)."""
    d = np.asarray(path_lengths, dtype=np.float64)
    square_sum = float(np.dot(d, d))
    if d.size == 0 or square_sum == 0.0:
        return 1.0
    return float(_sum(d, axis=None) ** 2 / (d.size * square_sum))


def gini(path_lengths: np.ndarray) -> float:
    """Gini coefficient sum|d_i - d_j| / (2 N^2 mean(d)), in [0, 1 - 1/N]; 0 when all are equal."""
    d = np.asarray(path_lengths, dtype=np.float64)
    total = float(_sum(d, axis=None))
    if d.size == 0 or total == 0.0:
        return 0.0
    diff_sum = float(_sum(np.abs(d[:, None] - d[None, :]), axis=None))
    return diff_sum / (2.0 * d.size * total)

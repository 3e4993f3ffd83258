"""Fairness of travelled distances: the paper's metric F, its reward, and spread statistics.

The scalar functions take ``path_lengths`` of shape (N,) in world units (distance travelled
per agent); the batched ones (``*_indices``, :func:`ginis`, :func:`maxmin_ratios`) take
(B, N) and give, row by row, exactly the scalar function's value.

The fairness reward can use any of four measures (``reward.fairness``, docs/scenarios.md):
``cv`` (the paper's F), ``jain``, ``gini`` and ``maxmin``. Each is shaped as
``lambda * tanh(slope * (m - threshold))`` (``threshold - m`` for Gini, where lower is fairer),
so the term stays in [-lambda, lambda]. Each default threshold is the measure's value at a
coefficient of variation of 0.2 (the paper's tau0 = 5) for the reference distribution: half
of the agents at ``mu (1 - c)``, half at ``mu (1 + c)``, c = 0.2, whose CV is exactly c. Each
default slope makes the reward's derivative with respect to F = 1/CV at the threshold, along
that family, equal to the paper's (lambda per unit of F).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "DEFAULT_SLOPES",
    "DEFAULT_THRESHOLDS",
    "FAIRNESS_MEASURES",
    "fairness_index",
    "fairness_indices",
    "fairness_reward",
    "gini",
    "ginis",
    "jain_index",
    "jain_indices",
    "maxmin_ratio",
    "maxmin_ratios",
    "measure_indices",
    "measure_reward",
]

#: The measures ``reward.fairness`` can name.
FAIRNESS_MEASURES = ("cv", "jain", "gini", "maxmin")
#: Coefficient of variation where the paper's reward is 0 (tau0 = 5 = 1/CV).
_REFERENCE_CV = 0.2
#: Default thresholds of jain, gini and maxmin (cv's is ``reward.fairness_shift``, 5): each
#: measure at the reference distribution (half the agents at mu (1 - c), half at mu (1 + c))
#: with c = 0.2. Jain's index is 1 / (1 + CV^2) for any distribution; the Gini coefficient of
#: the reference is c / 2 and its max-min ratio (1 - c) / (1 + c).
DEFAULT_THRESHOLDS = {
    "jain": 1.0 / (1.0 + _REFERENCE_CV**2),
    "gini": _REFERENCE_CV / 2.0,
    "maxmin": (1.0 - _REFERENCE_CV) / (1.0 + _REFERENCE_CV),
}
#: Default slopes: 1 / |dm/dF| at F = 5 along the reference family (F = 1/c), so a unit of F
#: near the threshold moves every measure's reward as much as the paper's:
#: jain J = F^2/(F^2+1), dJ/dF = 2F/(F^2+1)^2 = 10/676; gini G = 1/(2F), |dG/dF| = 1/(2F^2)
#: = 1/50; maxmin (F-1)/(F+1), derivative 2/(F+1)^2 = 1/18.
DEFAULT_SLOPES = {"cv": 1.0, "jain": 67.6, "gini": 50.0, "maxmin": 18.0}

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


def measure_reward(
    value: float, measure: str, scale: float, threshold: float, slope: float
) -> float:
    """``scale * tanh(slope * (value - threshold))`` of a fairness measure's ``value``, with
    ``threshold - value`` for ``gini`` (0 is perfectly fair). For ``cv`` with slope 1 this is
    exactly :func:`fairness_reward` (multiplying by 1.0 changes no bit)."""
    gap = threshold - value if measure == "gini" else value - threshold
    return float(scale * np.tanh(slope * gap))


def measure_indices(path_lengths: np.ndarray, measure: str, epsilon: float = 1e-4) -> np.ndarray:
    """The fairness ``measure`` (one of :data:`FAIRNESS_MEASURES`) of every row of
    ``path_lengths`` (B, N), shape (B,); ``epsilon`` is cv's (F = mean/(std + epsilon))."""
    if measure == "cv":
        return fairness_indices(path_lengths, epsilon)
    if measure == "jain":
        return jain_indices(path_lengths)
    if measure == "gini":
        return ginis(path_lengths)
    if measure == "maxmin":
        return maxmin_ratios(path_lengths)
    raise ValueError(f"unknown fairness measure {measure!r} (one of {', '.join(FAIRNESS_MEASURES)})")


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


def maxmin_ratio(path_lengths: np.ndarray) -> float:
    """min(d) / max(d), in [0, 1]; 1 when all distances are equal (also all 0, as Jain's)."""
    d = np.asarray(path_lengths, dtype=np.float64)
    if d.size == 0:
        return 1.0
    high = float(d.max())
    if high == 0.0:
        return 1.0
    return float(d.min()) / high


def jain_indices(path_lengths: np.ndarray) -> np.ndarray:
    """:func:`jain_index` of every row of ``path_lengths`` (B, N), shape (B,), bit for bit."""
    d = np.asarray(path_lengths, dtype=np.float64)
    b, n = d.shape
    out = np.ones(b)
    if n == 0:
        return out
    # A (1, N) @ (N, 1) product per row is numpy's dot (the BLAS one jain_index calls).
    square_sums = np.matmul(d[:, None, :], d[:, :, None])[:, 0, 0]
    sums = _sum(d, axis=1)
    for k in np.flatnonzero(square_sums != 0.0).tolist():
        # A scalar's ** 2 (libm's pow, as in jain_index), not the array square (x * x):
        # they can differ in the last bit.
        out[k] = sums[k] ** 2 / (n * float(square_sums[k]))
    return out


def ginis(path_lengths: np.ndarray) -> np.ndarray:
    """:func:`gini` of every row of ``path_lengths`` (B, N), shape (B,), bit for bit: each
    row's N x N absolute differences are summed as one contiguous run of N^2 values, as
    :func:`gini` sums its N x N array."""
    d = np.asarray(path_lengths, dtype=np.float64)
    b, n = d.shape
    out = np.zeros(b)
    if n == 0:
        return out
    totals = _sum(d, axis=1)
    diff_sums = _sum(np.abs(d[:, :, None] - d[:, None, :]).reshape(b, n * n), axis=1)
    np.divide(diff_sums, 2.0 * n * totals, out=out, where=totals != 0.0)
    return out


def maxmin_ratios(path_lengths: np.ndarray) -> np.ndarray:
    """:func:`maxmin_ratio` of every row of ``path_lengths`` (B, N), shape (B,), bit for bit."""
    d = np.asarray(path_lengths, dtype=np.float64)
    b, n = d.shape
    out = np.ones(b)
    if n == 0:
        return out
    high = d.max(axis=1)
    np.divide(d.min(axis=1), high, out=out, where=high != 0.0)
    return out

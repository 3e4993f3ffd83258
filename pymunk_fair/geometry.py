"""Vectorised plane geometry shared by placement, physics bookkeeping and observations."""

from __future__ import annotations

import numpy as np

__all__ = ["closest_points_on_segments", "pairwise_distances"]


def pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances between point sets ``a`` (P, 2) and ``b`` (Q, 2), shape (P, Q)."""
    diff = a[:, None, :] - b[None, :, :]
    return np.sqrt(np.einsum("pqk,pqk->pq", diff, diff))


def closest_points_on_segments(
    points: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on each segment to each point, and the distance.

    Parameters
    ----------
    points : (P, 2) query points.
    starts, ends : (W, 2) segment end points (centre lines of walls).

    Returns
    -------
    closest : (P, W, 2) closest point of segment w to point p.
    distance : (P, W) distance from p to that point.
    """
    seg = ends - starts  # (W, 2)
    length_sq = np.einsum("wk,wk->w", seg, seg)
    rel = points[:, None, :] - starts[None, :, :]  # (P, W, 2)
    t = np.einsum("pwk,wk->pw", rel, seg) / np.where(length_sq > 0, length_sq, 1.0)
    t = np.clip(t, 0.0, 1.0)
    closest = starts[None, :, :] + t[..., None] * seg[None, :, :]
    diff = points[:, None, :] - closest
    return closest, np.sqrt(np.einsum("pwk,pwk->pw", diff, diff))

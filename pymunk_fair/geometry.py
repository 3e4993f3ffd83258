"""Vectorised plane geometry shared by placement, physics bookkeeping and observations."""

from __future__ import annotations

import numpy as np

__all__ = ["SceneDistances", "closest_points_on_segments", "pairwise_distances"]


def pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances between point sets ``a`` (P, 2) and ``b`` (Q, 2), shape (P, Q)."""
    diff = a[:, None, :] - b[None, :, :]
    return np.sqrt(np.einsum("pqk,pqk->pq", diff, diff))


def _segment_constants(starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Direction of each segment and its squared length (1 for degenerate segments)."""
    seg = ends - starts  # (W, 2)
    length_sq = np.einsum("wk,wk->w", seg, seg)
    return seg, np.where(length_sq > 0, length_sq, 1.0)


def _closest_points(
    points: np.ndarray, starts: np.ndarray, seg: np.ndarray, length_sq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Core of :func:`closest_points_on_segments` with the per-segment constants given.

    Both the public function and :class:`SceneDistances` run exactly these operations, so
    precomputing the constants once per episode cannot change a single bit of the result.
    Dot products over the 2 coordinates are written out as x0*y0 + x1*y1 (what an einsum over
    a length-2 axis computes, in the same order) and the clip to [0, 1] as max then min:
    fewer, cheaper numpy calls, same values.
    """
    rel = points[:, None, :] - starts[None, :, :]  # (P, W, 2)
    prod = rel * seg
    t = prod[..., 0] + prod[..., 1]
    t /= length_sq
    np.maximum(t, 0.0, out=t)
    np.minimum(t, 1.0, out=t)
    closest = t[..., None] * seg
    closest += starts
    diff = points[:, None, :] - closest
    diff *= diff
    return closest, np.sqrt(diff[..., 0] + diff[..., 1])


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
    seg, length_sq = _segment_constants(starts, ends)
    return _closest_points(points, starts, seg, length_sq)


class SceneDistances:
    """Distances from every agent to every entity of a scene, computed once per env step.

    Collisions, the assignment, finishing, rewards and observations all need the same
    agent-agent, agent-target, agent-obstacle and agent-wall distances; computing them in one
    broadcast per step instead of once per consumer saves most of the small-array numpy calls
    that dominate a step at a few agents.

    Columns of :attr:`dist` (N, C): the agents (N), then ``points_before`` (fixed points such
    as goal nodes and obstacles), then one column per segment (distance to its closest point),
    then ``points_after`` (further fixed points, e.g. formation targets). Every entry equals,
    bit for bit, what :func:`pairwise_distances` / :func:`closest_points_on_segments` give for
    that pair: the same float64 operations run, only once and for all pairs.

    ``points_before`` rows may be replaced between steps with :meth:`set_points` (moving
    obstacles).
    """

    def __init__(
        self,
        n_agents: int,
        points_before: np.ndarray,
        starts: np.ndarray,
        ends: np.ndarray,
        points_after: np.ndarray,
    ) -> None:
        n = n_agents
        before = np.asarray(points_before, dtype=np.float64).reshape(-1, 2)
        after = np.asarray(points_after, dtype=np.float64).reshape(-1, 2)
        self.starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        self.n_agents = n
        self.seg_begin = n + len(before)
        self.seg_end = self.seg_begin + len(self.starts)
        self.n_columns = self.seg_end + len(after)
        # One point per column; the segment columns hold placeholders whose distances are
        # overwritten by the segment distances (cheaper than splitting the broadcast).
        self._points = np.zeros((self.n_columns, 2))
        self._points[n : self.seg_begin] = before
        self._points[self.seg_end :] = after
        self._seg, self._length_sq = _segment_constants(
            self.starts, np.asarray(ends, dtype=np.float64).reshape(-1, 2)
        )
        self.dist = np.zeros((n, self.n_columns))
        self.segment_points = np.zeros((n, len(self.starts), 2))

    def set_points(self, first_column: int, points: np.ndarray) -> None:
        """Replace the fixed points of columns ``first_column ...`` (before the segments)."""
        self._points[first_column : first_column + len(points)] = points

    def update(self, agent_pos: np.ndarray) -> None:
        """Recompute :attr:`dist` and :attr:`segment_points` for agents at ``agent_pos``."""
        pts = self._points
        pts[: self.n_agents] = agent_pos
        diff = agent_pos[:, None, :] - pts[None, :, :]
        diff *= diff
        # (dx*dx) + (dy*dy), then sqrt: the same operations as the einsum of pairwise_distances.
        dist = np.sqrt(diff[..., 0] + diff[..., 1])
        if self.seg_end > self.seg_begin:
            closest, seg_dist = _closest_points(agent_pos, self.starts, self._seg, self._length_sq)
            dist[:, self.seg_begin : self.seg_end] = seg_dist
            self.segment_points = closest
        self.dist = dist

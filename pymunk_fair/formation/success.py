"""A shape's per-agent success test (paper §4.5.1) and the metrics read from its record.

:func:`shape_test` reduces every shape's test to segments and a distance range, once per
episode; :func:`shape_test_passes` is then the whole per-step test. :func:`shape_time_fraction`
and :func:`first_pass_metrics` are the definitions of the env's shape metrics, for recorded
trajectories.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .curves import curve_points
from .positions import arrow_directions, as_points, infinity_lobes
from .shapes import (
    ArrowFormation,
    CircleFormation,
    CurveFormation,
    FormationConfig,
    InfinityFormation,
    LineFormation,
    PointsFormation,
)

__all__ = [
    "ShapeTest",
    "first_pass_metrics",
    "shape_success",
    "shape_test",
    "shape_test_passes",
    "shape_time_fraction",
]


def _min_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest of a set of segments.

    points (..., N, 2); a, b (..., M, 2) segment ends, with the same leading axes (or none)
    -> (..., N). A degenerate segment (a = b) is the point a, and the distance to it is
    exactly sqrt(dx^2 + dy^2) of ``point - a``. Only elementwise operations and a min over
    the segment axis, so a stack of problems (leading axes) gives bit for bit the answers of
    each problem on its own: the batched env relies on this.
    """
    dx = b[..., 0] - a[..., 0]  # (..., M)
    dy = b[..., 1] - a[..., 1]
    length_sq = dx * dx + dy * dy
    rx = points[..., :, None, 0] - a[..., None, :, 0]  # (..., N, M)
    ry = points[..., :, None, 1] - a[..., None, :, 1]
    dx, dy, length_sq = dx[..., None, :], dy[..., None, :], length_sq[..., None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (rx * dx + ry * dy) / length_sq
    s = np.where(length_sq > 0.0, np.clip(s, 0.0, 1.0), 0.0)
    gx = rx - s * dx
    gy = ry - s * dy
    return np.sqrt(gx * gx + gy * gy).min(axis=-1)


@dataclass(frozen=True)
class ShapeTest:
    """One episode's success test of a shape, reduced to segments and a distance range.

    ``d`` is an agent's distance to the nearest segment (``starts[m]`` to ``ends[m]``; a
    segment with equal ends is a point). ``band`` (circle): the agent passes iff
    ``low < d < high``; otherwise iff ``d <= high``. Built once per episode by
    :func:`shape_test`, so the per-step test is :func:`shape_test_passes` and nothing else.
    """

    starts: np.ndarray  # (M, 2)
    ends: np.ndarray  # (M, 2)
    band: bool
    low: float
    high: float

    def passes(self, positions: Any) -> np.ndarray:
        """Per-agent success, bool (N,), of ``positions`` (N, 2)."""
        return shape_test_passes(
            self.starts, self.ends, as_points(positions, "positions"), self.band, self.low,
            self.high,
        )


def shape_test_passes(
    starts: np.ndarray,
    ends: np.ndarray,
    positions: np.ndarray,
    band: bool,
    low: float,
    high: float,
) -> np.ndarray:
    """The test of a :class:`ShapeTest` for ``positions`` (..., N, 2) -> bool (..., N).

    ``starts``/``ends`` (..., M, 2) may carry the same leading axes as ``positions`` (one
    episode's segments per env of a batch); the answer for each is bit for bit the answer of
    that problem alone.
    """
    d = _min_segment_distance(positions, starts, ends)
    if band:
        return (low < d) & (d < high)
    return d <= high


def shape_test(
    cfg: FormationConfig,
    landmarks: Any,
    *,
    expected: Any = None,
    n_agents: int | None = None,
) -> ShapeTest:
    """The per-agent success test (paper §4.5.1) of this episode's shape as a :class:`ShapeTest`.

    ``landmarks`` (L, 2) as for :func:`expected_positions`. ``expected`` (M, 2) is this
    episode's expected positions; only the arrow needs it, and only with ``half_angle: null``
    (the drawn angle is read back from expected position 0). The arrow's arm lengths follow
    the number of expected positions (``expected``'s rows, else ``n_agents``).

    * circle: the centre as a point, band ``(1 - tol) R < d < (1 + tol) R``;
    * line: the segment between the two landmarks, ``d <= tol``;
    * arrow: the two arms from the tip, ``d <= tol``;
    * infinity: the two lobe-circle centres (:func:`infinity_lobes`) as points,
      ``d <= lobe radius + tol``;
    * points: the points, ``d <= tol``;
    * curve: the ``samples``-point polyline, ``d <= tol``.
    """
    landmarks = as_points(landmarks, "landmarks")
    centre = landmarks[0]
    inf = -math.inf

    if isinstance(cfg, CircleFormation):
        pts = centre[None, :].copy()
        return ShapeTest(pts, pts.copy(), True, (1.0 - cfg.tolerance) * cfg.radius,
                         (1.0 + cfg.tolerance) * cfg.radius)

    if isinstance(cfg, LineFormation):
        return ShapeTest(landmarks[0:1].copy(), landmarks[1:2].copy(), False, inf, cfg.tolerance)

    if isinstance(cfg, ArrowFormation):
        if cfg.half_angle is not None:
            half_angle = cfg.half_angle
        elif expected is not None:
            first = as_points(expected, "expected")[0] - centre
            # Expected position 0 lies on the + arm along (sin a, -cos a).
            half_angle = math.atan2(first[0], -first[1])
        else:
            raise ValueError("arrow with half_angle None needs this episode's expected positions")
        if expected is not None:
            n = as_points(expected, "expected").shape[0]
        elif n_agents is not None:
            n = n_agents
        else:
            raise ValueError("arrow success test needs expected positions or n_agents")
        dirs = arrow_directions(half_angle)
        # Each arm runs from the tip to its farthest expected position plus one spacing, so an
        # agent a little beyond the last slot still counts. Agent k (k even: + arm, odd: - arm)
        # sits at spacing*(k+1); an arm with no agent (the - arm for N = 1) is one spacing long.
        last_plus = n - 1 if (n - 1) % 2 == 0 else n - 2
        last_minus = n - 1 if (n - 1) % 2 == 1 else n - 2
        lengths = np.array(
            [
                cfg.spacing * (last + 2) if last >= 0 else cfg.spacing
                for last in (last_plus, last_minus)
            ]
        )
        ends = centre + lengths[:, None] * dirs
        return ShapeTest(np.stack([centre, centre]), ends, False, inf, cfg.tolerance)

    if isinstance(cfg, InfinityFormation):
        offsets, radius = infinity_lobes(cfg)
        pts = centre + offsets
        return ShapeTest(pts, pts.copy(), False, inf, radius + cfg.tolerance)

    if isinstance(cfg, PointsFormation):
        pts = centre + np.asarray(cfg.points, dtype=float)
        return ShapeTest(pts, pts.copy(), False, inf, cfg.tolerance)

    if isinstance(cfg, CurveFormation):
        verts = centre + curve_points(cfg.x, cfg.y, cfg.t_range, cfg.closed, cfg.samples)
        return ShapeTest(verts[:-1].copy(), verts[1:].copy(), False, inf, cfg.tolerance)

    raise TypeError(f"not a formation config: {type(cfg).__name__}")


def shape_success(
    cfg: FormationConfig,
    landmarks: Any,
    positions: Any,
    *,
    expected: Any = None,
) -> np.ndarray:
    """Per-agent formation success (paper §4.5.1): bool array (N,) for ``positions`` (N, 2).

    ``landmarks`` (L, 2) as for :func:`expected_positions`. ``expected`` (M, 2) is this
    episode's expected positions; only the arrow needs it, and only with ``half_angle: null``
    (the drawn angle is read back from expected position 0). The arrow's arm lengths follow
    the number of expected positions (``expected``'s rows, else ``positions``' rows). The
    test itself is :func:`shape_test`'s.
    """
    positions = as_points(positions, "positions")
    test = shape_test(cfg, landmarks, expected=expected, n_agents=positions.shape[0])
    return test.passes(positions)


def shape_time_fraction(passes: Any, episode_length: int) -> float:
    """The episode fraction T by shape test, from a whole record of shape-test results.

    ``passes`` (S + 1, N) bool: row t is every agent's shape test after step t (row 0 at
    reset), up to the current step S. If some agent fails at step S the answer is 1.0;
    otherwise it is s / ``episode_length``, where s is the first step from which every agent
    passes at every step up to S. The env computes the same number step by step (its
    ``shape_time_fraction`` metric); this is the definition, for recorded trajectories.
    """
    passes = np.asarray(passes, dtype=bool)
    if passes.ndim != 2 or passes.shape[0] < 1:
        raise ValueError(f"passes must have shape (steps + 1, n_agents), got {passes.shape}")
    all_pass = passes.all(axis=1)
    if not all_pass[-1]:
        return 1.0
    failing = np.flatnonzero(~all_pass)
    since = 0 if failing.size == 0 else int(failing[-1]) + 1
    return since / episode_length


def first_pass_metrics(
    passes: Any, path_lengths: Any, episode_length: int
) -> tuple[np.ndarray, float]:
    """Per-agent distance and the episode fraction T at the first pass of the shape test
    (the reference code's formation D and T), from a whole record.

    ``passes`` (S + 1, N) bool as in :func:`shape_time_fraction`; ``path_lengths`` (S + 1, N):
    every agent's path length after step t. An agent's distance is its path length at the
    first step its shape test passes (its current one if it never passed); T is the latest
    first-pass step over ``episode_length``, or 1.0 if some agent never passed. The env
    keeps the same numbers step by step (``first_pass_distance`` is the sum of the
    distances, ``first_pass_time_fraction`` is T).
    """
    passes = np.asarray(passes, dtype=bool)
    lengths = np.asarray(path_lengths, dtype=np.float64)
    if passes.ndim != 2 or passes.shape[0] < 1 or lengths.shape != passes.shape:
        raise ValueError(f"passes and path_lengths must both have shape (steps + 1, n_agents), "
                         f"got {passes.shape} and {lengths.shape}")
    passed = passes.any(axis=0)
    first = passes.argmax(axis=0)  # first True row (0 where none: masked below)
    columns = np.arange(passes.shape[1])
    distances = np.where(passed, lengths[first, columns], lengths[-1])
    t = float(first.max()) / episode_length if passed.all() else 1.0
    return distances, t

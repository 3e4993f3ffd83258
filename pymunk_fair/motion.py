"""Motion laws: where a moving thing is at time ``t`` (seconds since the episode began).

One module for every motion in a scenario: moving obstacles and moving goals
(``obstacles.motion``, ``goals.motion``: :func:`motion_positions`) and a formation's moving
landmark or scripted leader (``formation.landmark_motion``: :func:`landmark_position`).
Everything is plain numpy on float64 values, elementwise, so one env and a batch of envs
compute the same bits. Nothing here draws random numbers.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["fold_into", "landmark_position", "motion_positions", "polyline_point"]


def fold_into(raw: np.ndarray, lo: float, span: float) -> np.ndarray:
    """``raw`` positions folded into ``[lo, lo + span]`` on each axis: a point moving at a
    constant velocity bounces off the edges (a triangle wave of period ``2 span``)."""
    period = 2.0 * span
    folded = np.mod(raw - lo, period)
    return lo + np.where(folded > span, period - folded, folded)


def polyline_point(points: np.ndarray, s: float) -> np.ndarray:
    """The point (2,) at arc length ``s`` (0 <= s <= total length) along the polyline
    ``points`` (P, 2); past the end, the last point."""
    seg_len = np.linalg.norm(np.diff(points, axis=0), axis=1)
    ends = np.cumsum(seg_len)
    k = int(np.searchsorted(ends, s, side="right"))
    k = min(k, len(seg_len) - 1)
    before = s - (ends[k] - seg_len[k])
    frac = before / seg_len[k] if seg_len[k] > 0 else 0.0
    frac = min(frac, 1.0)
    return points[k] + frac * (points[k + 1] - points[k])


def motion_positions(
    motion: Any, anchor: np.ndarray, phase: np.ndarray, t: float, half_size: float,
    radius: float,
) -> np.ndarray:
    """Positions (K, 2) at time ``t`` of K bodies of radius ``radius`` anchored at ``anchor``
    (K, 2) that follow ``motion`` (a :class:`~pymunk_fair.scenario.schema.MotionConfig`),
    in an arena of half-size ``half_size``; ``phase`` (K,): each body's circular start angle.

    static: the anchor; linear: constant velocity from the anchor, bouncing off the arena's
    edges (kept ``radius`` inside); circular: ``anchor + radius_m (cos, sin)(phase + 2 pi t /
    period)``; waypoints: the closed loop through the points, each body offset from the
    first point by its anchor."""
    if motion.kind == "static" or len(anchor) == 0:
        return anchor
    if motion.kind == "linear":
        lo = -half_size + radius
        span = 2.0 * (half_size - radius)
        raw = anchor + np.asarray(motion.velocity) * t - lo
        period = 2.0 * span
        folded = np.mod(raw, period)
        return lo + np.where(folded > span, period - folded, folded)
    if motion.kind == "circular":
        ang = phase + 2.0 * math.pi * t / motion.period
        return anchor + motion.radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    # waypoints: a closed polyline of absolute points, every body offset from the first
    # point by its anchor so that several bodies follow the same shape.
    pts = np.asarray(motion.points, dtype=np.float64)
    loop = np.vstack([pts, pts[:1]])
    seg_len = np.linalg.norm(np.diff(loop, axis=0), axis=1)
    total = seg_len.sum()
    s = np.mod(motion.speed * t, total)
    k = int(np.searchsorted(np.cumsum(seg_len), s, side="right"))
    k = min(k, len(seg_len) - 1)
    before = s - (np.cumsum(seg_len)[k] - seg_len[k])
    frac = before / seg_len[k] if seg_len[k] > 0 else 0.0
    point = loop[k] + frac * (loop[k + 1] - loop[k])
    return anchor - pts[0] + point


def landmark_position(motion: Any, anchor: np.ndarray, t: float, half_size: float) -> np.ndarray:
    """Landmark 0's position (2,) at time ``t`` for ``formation.landmark_motion`` ``motion``
    (a :class:`~pymunk_fair.formation.LandmarkMotion`) with the placed landmark ``anchor``
    (2,); for ``kind: leader`` the path of ``motion.path`` (the leader's position).

    static: the anchor. linear: inside the box ``[-half_size + margin, half_size - margin]²``,
    starting at the anchor (or the box's nearest point when the anchor lies outside it) and
    moving at ``velocity``; at an edge the velocity's component across it is reflected
    (``at_edge: bounce``) or the landmark stops there for good (``stop``). circular:
    ``centre + radius (cos, sin)(phase +- 2 pi t / period)`` (``-`` when clockwise), the
    centre being ``motion.centre`` or the anchor. waypoints: the polyline through the points,
    shifted so that its first point is the anchor, at ``speed``; after the last point it goes
    straight back to the first and repeats (``at_end: loop``) or stops there (``stop``).

    The linear and waypoints laws are the start plus a displacement that is exactly 0 at
    ``t = 0`` (and at every ``t`` for a zero velocity), so such a landmark starts bit for bit
    where a static one would.
    """
    anchor = np.asarray(anchor, dtype=np.float64).reshape(2)
    kind = motion.law
    if kind == "static":
        return anchor.copy()
    if kind == "linear":
        lo = -half_size + motion.margin
        span = 2.0 * (half_size - motion.margin)
        start = np.clip(anchor, lo, lo + span)
        velocity = np.asarray(motion.velocity, dtype=np.float64)
        if motion.at_edge == "bounce":
            return start + (fold_into(start + velocity * t, lo, span) - fold_into(start, lo, span))
        # stop: at the first time any coordinate reaches an edge of the box, for good.
        hit = math.inf
        for axis in range(2):
            v = float(velocity[axis])
            if v > 0.0:
                hit = min(hit, (lo + span - float(start[axis])) / v)
            elif v < 0.0:
                hit = min(hit, (lo - float(start[axis])) / v)
        return start + velocity * min(t, hit)
    if kind == "circular":
        centre = anchor if motion.centre is None else np.asarray(motion.centre, dtype=np.float64)
        sign = -1.0 if motion.clockwise else 1.0
        ang = motion.phase + sign * 2.0 * math.pi * t / motion.period
        return centre + motion.radius * np.array([math.cos(ang), math.sin(ang)])
    pts = np.asarray(motion.points, dtype=np.float64)
    if motion.at_end == "loop":
        pts = np.vstack([pts, pts[:1]])
        total = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        s = math.fmod(motion.speed * t, total)
    else:
        s = motion.speed * t
    return anchor + (polyline_point(pts, s) - pts[0])

"""Geometry of a formation's expected positions: one point per agent, drawn once per episode.

Constants follow the reference implementation (the line grows as 0.8 x the arena, the arrow's
arms open at U(0, pi/2) from straight down, the infinity curve is sampled on two lobes); the
definitions follow the paper where the two disagree. Randomness comes only from the
``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .curves import curve_t_values, eval_curve
from .shapes import (
    ArrowFormation,
    CircleFormation,
    CurveFormation,
    FormationConfig,
    InfinityFormation,
    LineFormation,
    PointsFormation,
    check_agent_count,
    landmark_count,
)

__all__ = [
    "arrow_directions",
    "as_points",
    "expected_positions",
    "infinity_lobes",
    "line_length",
    "ring_positions",
    "second_landmark",
]


def as_points(array: Any, name: str) -> np.ndarray:
    """``array`` as a float array of shape (n, 2); a ValueError naming ``name`` otherwise."""
    out = np.asarray(array, dtype=float)
    if out.ndim != 2 or out.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got {out.shape}")
    return out


def infinity_lobes(cfg: InfinityFormation) -> tuple[np.ndarray, float]:
    """Lobe-circle offsets from the centre and their radius, for the paper's success test.

    The curve is x(t) = 1.5R sin t / (1 + cos^2 t), y(t) = 2R sin t cos t / (1 + cos^2 t).
    x(t) passes through 0 at t = 0 and t = pi (the crossing at the centre) and
    dx/dt is proportional to cos t (1 + cos^2 t + 2 sin^2 t), which vanishes only at
    cos t = 0: the right lobe (t in (0, pi)) spans x in [0, 1.5R], peaking at t = pi/2, and the
    left lobe mirrors it. Each lobe is approximated by the circle over its x-extent: centre at
    x = +-0.75R, radius 0.75R. (Its y half-height, max |y| = R/sqrt(2) ~ 0.71R, is close to
    0.75R, so the circle is a fair stand-in.)

    Returns (offsets (2, 2), radius).
    """
    lobe_extent = 1.5 * cfg.half_width  # max of x(t), at t = pi/2
    radius = 0.5 * lobe_extent
    offsets = np.array([[radius, 0.0], [-radius, 0.0]])
    return offsets, radius


def _infinity_points(half_width: float, t: np.ndarray) -> np.ndarray:
    denom = 1.0 + np.cos(t) ** 2
    x = 1.5 * half_width * np.sin(t) / denom
    y = 2.0 * half_width * np.sin(t) * np.cos(t) / denom
    return np.stack([x, y], axis=-1)


def arrow_directions(half_angle: float) -> np.ndarray:
    """Unit vectors (2, 2) of the + arm (even agents) and the - arm (odd agents)."""
    s, c = math.sin(half_angle), math.cos(half_angle)
    return np.array([[s, -c], [-s, -c]])


def line_length(cfg: LineFormation, half_size: float) -> float:
    """The line's length in an arena of half-size ``half_size``: ``cfg.length``, or with
    ``length: arena`` 0.8 x the arena side (the reference's 0.8 x world size)."""
    return 1.6 * half_size if cfg.length == "arena" else float(cfg.length)


def ring_positions(centres: np.ndarray, radius: float, agent_pos: np.ndarray) -> np.ndarray:
    """Circle expected positions (B, N, 2) of B envs whose ring starts at the agents' smallest
    polar angle about ``centres`` (B, 2) (in [0, 2pi)), ``agent_pos`` (B, N, 2): the rule of
    ``phase: agents`` at reset, and of ``phase: turning`` at every step."""
    rel = agent_pos - centres[:, None, :]
    phase = np.mod(np.arctan2(rel[..., 1], rel[..., 0]), 2.0 * math.pi).min(axis=1)
    n = agent_pos.shape[1]
    theta = phase[:, None] + 2.0 * math.pi * np.arange(n) / n
    return centres[:, None, :] + radius * np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def second_landmark(
    cfg: LineFormation, start: Any, rng: np.random.Generator, half_size: float
) -> np.ndarray:
    """Far end (landmark 1) of a line that starts at ``start`` (2,).

    Draws a direction theta ~ U(0, 2pi) and, as the reference does, turns it in 5 degree steps
    until the end ``start + length (cos theta, sin theta)`` fits; unlike the reference (which
    only asks |x|, |y| < world size, i.e. twice the arena) the end must lie inside the arena
    ``[-half_size, half_size]^2`` shrunk by ``cfg.end_margin``.

    Returns the end point (2,). Raises ``ValueError`` if none of the 72 directions fits (a start
    near the centre cannot fit a long line); placement then draws a new start.
    """
    start = np.asarray(start, dtype=float).reshape(2)
    limit = half_size - cfg.end_margin
    length = line_length(cfg, half_size)
    theta0 = rng.uniform(0.0, 2.0 * math.pi)
    step = math.radians(5.0)
    for k in range(72):
        theta = theta0 + k * step
        end = start + length * np.array([math.cos(theta), math.sin(theta)])
        if np.all(np.abs(end) <= limit):
            return end
    raise ValueError(
        f"no direction fits a line of length {length:g} from {tuple(start)} inside "
        f"[-{limit}, {limit}]^2; choose another start or a shorter line"
    )


def expected_positions(
    cfg: FormationConfig,
    landmarks: Any,
    n_agents: int,
    rng: np.random.Generator | None = None,
    agent_positions: Any = None,
) -> np.ndarray:
    """Expected positions (n_agents, 2) of the formation for this episode.

    ``landmarks`` (L, 2) with L = :func:`landmark_count`. ``rng`` is used only for the random
    parts (arrow ``half_angle: null``, circle ``phase: random``); ``agent_positions`` (N, 2) only
    for circle ``phase: agents``. Call once per episode, at reset, and keep the result.
    """
    check_agent_count(cfg, n_agents)
    landmarks = as_points(landmarks, "landmarks")
    if landmarks.shape[0] < landmark_count(cfg):
        raise ValueError(f"shape {cfg.shape!r} needs {landmark_count(cfg)} landmark(s)")
    centre = landmarks[0]
    k = np.arange(n_agents)

    if isinstance(cfg, CircleFormation):
        if cfg.phase in ("agents", "turning"):
            if agent_positions is None:
                raise ValueError("circle phase 'agents' needs agent_positions")
            rel = as_points(agent_positions, "agent_positions") - centre
            # Smallest polar angle in [0, 2pi), the reference's rule. The reference redoes this
            # every step so the ring turns with the agents; we fix it at reset so the targets
            # are stable within an episode.
            phase = float(np.min(np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2.0 * math.pi)))
        elif cfg.phase == "random":
            phase = _require_rng(rng, "circle phase 'random'").uniform(0.0, 2.0 * math.pi)
        else:
            phase = float(cfg.phase)
        theta = phase + 2.0 * math.pi * k / n_agents
        return centre + cfg.radius * np.stack([np.cos(theta), np.sin(theta)], axis=-1)

    if isinstance(cfg, LineFormation):
        end = landmarks[1]
        if n_agents == 1:
            return centre[None, :].copy()
        # start + k * length/(N-1) * direction, with length and direction taken from the two
        # landmarks so fixed ends and drawn ends are treated alike.
        frac = k / (n_agents - 1)
        return centre + frac[:, None] * (end - centre)

    if isinstance(cfg, ArrowFormation):
        if cfg.half_angle is None:
            half_angle = _require_rng(rng, "arrow half_angle None").uniform(0.0, math.pi / 2)
        else:
            half_angle = cfg.half_angle
        dirs = arrow_directions(half_angle)
        return centre + cfg.spacing * (k + 1)[:, None] * dirs[k % 2]

    if isinstance(cfg, InfinityFormation):
        n_right = n_agents // 2
        # Reference sampling: floor(N/2) values on the right lobe in [0, pi - 0.1) and the rest
        # on the left lobe in [pi + 0.5, 2pi), both ends excluded. (The reference wraps t to
        # [-pi, pi); the curve is 2pi-periodic, so the points are the same.)
        t = np.concatenate(
            [
                np.linspace(0.0, math.pi - 0.1, n_right, endpoint=False),
                np.linspace(math.pi + 0.5, 2.0 * math.pi, n_agents - n_right, endpoint=False),
            ]
        )
        return centre + _infinity_points(cfg.half_width, t)

    if isinstance(cfg, PointsFormation):
        return centre + np.asarray(cfg.points, dtype=float)

    if isinstance(cfg, CurveFormation):
        t = curve_t_values(cfg.t_range, cfg.closed, n_agents)
        return centre + eval_curve(cfg.x, cfg.y, t)

    raise TypeError(f"not a formation config: {type(cfg).__name__}")


def _require_rng(rng: np.random.Generator | None, what: str) -> np.random.Generator:
    if rng is None:
        raise ValueError(f"{what} needs a numpy Generator (rng) for its per-episode draw")
    return rng

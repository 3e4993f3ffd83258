"""Slots: expected positions must keep two agent radii apart, or two agents cannot sit on them.

A scenario whose slots clash is refused at load time where the positions are known before an
episode (:func:`slot_clash`), and at placement otherwise (:func:`slot_problem`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .positions import expected_positions
from .shapes import ArrowFormation, CircleFormation, FormationConfig, LineFormation, landmark_count

__all__ = ["close_slots", "slot_clash", "slot_problem"]


#: Expected positions closer than (1 - this) x 2 agent radii are refused: slots exactly two
#: radii apart (a line of length 0.2 for 3 agents of radius 0.05) must not fail on rounding.
_SLOT_TOLERANCE = 1e-9


def close_slots(positions: Any, min_distance: float) -> tuple[int, int, float] | None:
    """The first pair ``(i, j, distance)`` (i < j, in row order) of ``positions`` (N, 2) closer
    than ``min_distance``; None when every pair keeps it."""
    pts = np.asarray(positions, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return None
    diff = pts[:, None, :] - pts[None, :, :]
    dist = np.sqrt((diff * diff).sum(axis=-1))
    close = np.triu(dist < min_distance * (1.0 - _SLOT_TOLERANCE), k=1)
    if not close.any():
        return None
    i, j = (int(v) for v in np.argwhere(close)[0])
    return i, j, float(dist[i, j])


def _point_text(p: np.ndarray) -> str:
    return "(" + ", ".join(repr(round(float(v), 3) + 0.0) for v in p) + ")"


def slot_problem(positions: Any, agent_radius: float) -> str | None:
    """None when the expected ``positions`` (N, 2) are at least two agent radii apart, else
    one sentence naming the first pair that is not: two agents cannot both sit on it."""
    pts = np.asarray(positions, dtype=float).reshape(-1, 2)
    found = close_slots(pts, 2.0 * agent_radius)
    if found is None:
        return None
    i, j, d = found
    a, b = _point_text(pts[i]), _point_text(pts[j])
    where = a if a == b else f"{a} and {b}"
    return (f"expected positions {i} and {j} are {d:.3f} apart at {where}, closer than "
            f"2 x agents.radius = {2.0 * agent_radius:g}")


def _fixed_positions(cfg: FormationConfig, n_agents: int) -> np.ndarray | None:
    """Expected positions that do not depend on the episode, else None.

    With fixed ``landmarks``, the positions themselves; otherwise offsets from landmark 0
    (for a shape whose distances do not depend on where its landmark lies). A circle's phase
    turns the ring without changing distances: a phase chosen per episode is taken as 0. A
    line between random landmarks and an arrow with a random half angle are not fixed.
    """
    if isinstance(cfg, ArrowFormation) and cfg.half_angle is None:
        return None
    if isinstance(cfg, CircleFormation) and isinstance(cfg.phase, str):
        cfg = cfg.model_copy(update={"phase": 0.0})
    if cfg.landmarks is not None:
        landmarks = np.asarray(cfg.landmarks, dtype=float)
    elif isinstance(cfg, LineFormation):
        return None
    else:
        landmarks = np.zeros((landmark_count(cfg), 2))
    return expected_positions(cfg, landmarks, n_agents)


def slot_clash(cfg: FormationConfig, n_agents: int, agent_radius: float) -> str | None:
    """:func:`slot_problem` of the shape's expected positions where they are known before an
    episode (see ``_fixed_positions``); the rest are checked at placement."""
    positions = _fixed_positions(cfg, n_agents)
    return None if positions is None else slot_problem(positions, agent_radius)

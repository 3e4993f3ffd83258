"""Random placement of obstacles, walls, landmarks, agents and goals for one episode.

Order and rules follow the reference (obstacles and goals in 0.8 x arena, agents anywhere,
rejection sampling with minimum spacings), with two fixes: bodies keep a real clearance from
walls (surface gap, not a centre box that lets an agent spawn inside a wall), and every group
gives up after a bounded number of tries with a one-line error instead of looping forever.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import formation as formation_mod
from .geometry import _closest_points, _segment_constants
from .scenario import Scenario, ScenarioError

__all__ = ["Layout", "PlacementError", "place", "MAX_TRIES_PER_BODY"]

#: Candidate draws allowed for one body before placement gives up.
MAX_TRIES_PER_BODY = 2000
_BLOCK = 64  # candidates drawn and tested at once


class PlacementError(ScenarioError):
    """The requested bodies do not fit their region with the requested spacings."""


@dataclass
class Layout:
    """Positions of everything at the start of an episode (world units).

    agents (N, 2); targets (G, 2): goals, or a formation's expected positions;
    landmarks (L, 2): a formation's landmarks (L = 0 in navigation); obstacles (O, 2):
    obstacle centres (for moving obstacles, the motion's anchor), group after group;
    wall_starts, wall_ends (W, 2) and wall_thickness (W,).
    """

    agents: np.ndarray
    targets: np.ndarray
    landmarks: np.ndarray
    obstacles: np.ndarray
    wall_starts: np.ndarray
    wall_ends: np.ndarray
    wall_thickness: np.ndarray


def _region(scenario: Scenario, block, default_scale: float | None = None) -> np.ndarray:
    if block.region is not None:
        return np.asarray(block.region, dtype=np.float64)
    scale = block.region_scale if default_scale is None else default_scale
    h = scenario.half_size * scale
    return np.array([[-h, -h], [h, h]])


class _Neighbours:
    """Placed points hashed on a grid of cell side ``distance``.

    :meth:`clear` tells whether a point keeps ``distance`` from every placed point by looking
    at the 3 x 3 cells around it only, so placing n bodies costs O(n) instead of O(n^2): a
    point outside those cells is at least one cell side away. Points are kept as Python
    floats: a few placed points per cell are tested faster in plain float arithmetic than
    through numpy calls, with the same IEEE operations (``sqrt(dx*dx + dy*dy)``, as
    :func:`~pymunk_fair.geometry.pairwise_distances`).
    """

    def __init__(self, distance: float, points: np.ndarray | None = None) -> None:
        self.distance = float(distance)
        self.count = 0
        self._cells: dict[tuple[int, int], list[tuple[float, float]]] = {}
        for p in (np.asarray(points).tolist() if points is not None else ()):
            self.add(p)

    def add(self, p) -> None:
        """Add the point ``p`` (x, y)."""
        self.count += 1
        if self.distance > 0:
            x, y = float(p[0]), float(p[1])
            cell = (math.floor(x / self.distance), math.floor(y / self.distance))
            self._cells.setdefault(cell, []).append((x, y))

    def clear(self, p) -> bool:
        """Whether ``p`` (x, y) keeps ``distance`` from every placed point."""
        d = self.distance
        if d <= 0 or not self.count:
            return True
        x, y = float(p[0]), float(p[1])
        cx, cy = math.floor(x / d), math.floor(y / d)
        cells = self._cells
        sqrt = math.sqrt
        for i in (cx - 1, cx, cx + 1):
            for j in (cy - 1, cy, cy + 1):
                for qx, qy in cells.get((i, j), ()):
                    dx = x - qx
                    dy = y - qy
                    if sqrt(dx * dx + dy * dy) < d:
                        return False
        return True


def _sample(
    rng: np.random.Generator,
    count: int,
    region: np.ndarray,
    ok: Callable[[np.ndarray], np.ndarray | None],
    min_spacing: float,
    what: str,
    keep_from: tuple[_Neighbours, ...] = (),
) -> np.ndarray:
    """Rejection-sample ``count`` points in ``region`` that pass ``ok`` (vectorised over a
    block of candidates), keep ``min_spacing`` from each other and clear every ``keep_from``.

    Candidates are drawn in blocks of ``_BLOCK`` and the first one that passes is kept.
    """
    placed = np.zeros((count, 2))
    own = _Neighbours(min_spacing)
    low = region[0]
    span = region[1] - region[0]
    for k in range(count):
        tries = 0
        while True:
            if tries >= MAX_TRIES_PER_BODY:
                lo, hi = region.tolist()
                raise PlacementError(
                    f"{what}: could not place {count} bodies in region {lo}..{hi} with "
                    f"min_spacing {min_spacing:g} ({k} placed, gave up after "
                    f"{MAX_TRIES_PER_BODY} tries for one body); enlarge the region or reduce "
                    "the count or spacing"
                )
            # What rng.uniform(low, high, (_BLOCK, 2)) draws, bit for bit (low + range * u
            # with the same doubles), without its per-call argument checks.
            cand = rng.random((_BLOCK, 2))
            cand *= span
            cand += low
            tries += _BLOCK
            passes = ok(cand)
            points = cand.tolist()
            hit = next((p for p in (points if passes is None else
                                    (points[i] for i in np.flatnonzero(passes)))
                        if own.clear(p) and all(g.clear(p) for g in keep_from)), None)
            if hit is not None:
                placed[k] = hit
                own.add(hit)
                break
    return placed


def _fixed(points, what: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(arr).all():
        raise PlacementError(f"{what}: points must be finite")
    return arr


def _random_walls(
    scenario: Scenario, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cfg = scenario.walls
    h = scenario.half_size
    starts, ends = [], []
    for k in range(cfg.random_count):
        if k % 2 == 0:  # walls come in mirrored pairs at +wp and -wp (reference)
            wp = rng.uniform(*cfg.position) * h
        axis = wp if k % 2 == 0 else -wp
        half = rng.uniform(*cfg.half_length) * h
        if rng.random() < 0.5:  # horizontal: spans x in [-L, L] at y = axis
            starts.append((-half, axis))
            ends.append((half, axis))
        else:  # vertical: spans y in [-L, L] at x = axis
            starts.append((axis, -half))
            ends.append((axis, half))
    thickness = np.full(len(starts), cfg.thickness)
    return np.array(starts).reshape(-1, 2), np.array(ends).reshape(-1, 2), thickness


def _bound_walls(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if scenario.world.bounds != "walls":
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    t = scenario.world.bound_thickness
    c = scenario.half_size + t / 2.0  # inner surface on the arena edge
    corners = np.array([[-c, -c], [c, -c], [c, c], [-c, c]])
    return corners, np.roll(corners, -1, axis=0), np.full(4, t)


def place(scenario: Scenario, rng: np.random.Generator) -> Layout:
    """Draw one episode's layout from ``rng``.

    Raises
    ------
    PlacementError
        A group does not fit (one line naming the group, region and spacing).
    """
    # Walls first so every body can keep clear of them.
    listed_s = np.array([s.start for s in scenario.walls.segments]).reshape(-1, 2)
    listed_e = np.array([s.end for s in scenario.walls.segments]).reshape(-1, 2)
    listed_t = np.array([s.thickness for s in scenario.walls.segments])
    rs, re, rt = _random_walls(scenario, rng)
    bs, be, bt = _bound_walls(scenario)
    wall_starts = np.vstack([listed_s, rs, bs])
    wall_ends = np.vstack([listed_e, re, be])
    wall_thickness = np.concatenate([listed_t, rt, bt])
    gap = scenario.walls.clearance

    # The walls' constants once per layout (closest_points_on_segments computes them on
    # every call, with the same operations: the same distances, bit for bit).
    seg, length_sq = _segment_constants(wall_starts, wall_ends)

    def clear_of_walls(radius: float):
        if len(wall_starts) == 0:
            return lambda cand: None  # every candidate passes
        least = radius + wall_thickness[None, :] / 2.0 + gap

        def ok(cand: np.ndarray) -> np.ndarray:
            _, dist = _closest_points(cand, wall_starts, seg, length_sq)
            return (dist >= least).all(axis=1)

        return ok

    # Obstacles, group after group: each group in its own region, clear of walls by its own
    # radius, keeping its min_spacing among its obstacles and from the earlier groups'.
    groups = scenario.obstacle_groups
    placed: list[np.ndarray] = []
    for k, (obs_cfg, n_obs) in enumerate(zip(groups, scenario.obstacle_counts, strict=True)):
        what = "obstacles" if len(groups) == 1 else f"obstacles.{k}"
        if obs_cfg.points is not None:
            group = _fixed(obs_cfg.points, what)
        elif n_obs == 0:
            group = np.zeros((0, 2))
        else:
            earlier = (_Neighbours(obs_cfg.min_spacing, np.vstack(placed)),) if placed else ()
            group = _sample(
                rng, n_obs, _region(scenario, obs_cfg), clear_of_walls(obs_cfg.radius),
                obs_cfg.min_spacing, what, keep_from=earlier,
            )
        placed.append(group)
    obstacles = placed[0] if len(placed) == 1 else np.vstack(placed)

    # Formation landmarks.
    form = scenario.formation
    agent_r = scenario.agents.radius
    if form is None:
        landmarks = np.zeros((0, 2))
    else:
        n_land = formation_mod.landmark_count(form)
        if form.landmarks is not None:
            landmarks = _fixed(form.landmarks, "formation.landmarks")
            if len(landmarks) != n_land:
                raise PlacementError(
                    f"formation.landmarks: {form.shape} needs {n_land} landmark(s), "
                    f"got {len(landmarks)}"
                )
        else:
            h = scenario.half_size * form.landmark_region_scale
            region = np.array([[-h, -h], [h, h]])
            start = getattr(form, "start", None)
            if n_land == 1:
                landmarks = _sample(
                    rng, 1, region, clear_of_walls(agent_r), 0.0, "formation.landmarks"
                )
            else:
                # A line: its far end must fit in the arena; a random start near the centre may
                # fit no direction, so draw starts until one does (bounded like every group).
                for _ in range(MAX_TRIES_PER_BODY):
                    first = (
                        _fixed([start], "formation.start")
                        if start is not None
                        else _sample(rng, 1, region, clear_of_walls(agent_r), 0.0,
                                     "formation.landmarks")
                    )
                    try:
                        second = formation_mod.second_landmark(
                            form, first[0], rng, scenario.half_size
                        )
                        break
                    except ValueError as exc:
                        if start is not None:
                            raise PlacementError(f"formation: {exc}") from None
                else:
                    raise PlacementError(
                        f"formation: no line start in the landmark region fits a line of length "
                        f"{form.length} after {MAX_TRIES_PER_BODY} tries"
                    )
                landmarks = np.vstack([first, second[None, :]])

    # Agents.
    ag_cfg = scenario.agents
    n_agents = scenario.n_agents
    if ag_cfg.points is not None:
        agents = _fixed(ag_cfg.points, "agents")
    else:
        agents = _sample(
            rng, n_agents, _region(scenario, ag_cfg),
            clear_of_walls(agent_r), ag_cfg.min_spacing, "agents",
            keep_from=(_Neighbours(ag_cfg.obstacle_clearance, obstacles),),
        )

    # Goals, or the formation's expected positions.
    if form is None:
        g_cfg = scenario.goals
        if g_cfg.points is not None:
            targets = _fixed(g_cfg.points, "goals")
        else:
            targets = _sample(
                rng, scenario.n_goals, _region(scenario, g_cfg),
                clear_of_walls(agent_r), g_cfg.min_spacing, "goals",
                keep_from=(_Neighbours(g_cfg.obstacle_clearance, obstacles),),
            )
    else:
        targets = np.asarray(
            formation_mod.expected_positions(form, landmarks, n_agents, rng, agents),
            dtype=np.float64,
        )
        # Two agents cannot share a slot (fixed shapes are refused by the schema already;
        # this catches the ones drawn per episode: random landmarks or angle).
        problem = formation_mod.slot_problem(targets, agent_r)
        if problem is not None:
            raise PlacementError(f"formation.{form.shape}: {problem}")
    return Layout(
        agents=agents,
        targets=targets,
        landmarks=landmarks,
        obstacles=obstacles,
        wall_starts=wall_starts,
        wall_ends=wall_ends,
        wall_thickness=wall_thickness,
    )

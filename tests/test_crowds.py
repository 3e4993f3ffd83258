"""Crowds and walls: no agent ever leaves a walled arena or crosses a wall, whatever a valid
scenario says. Agents never start overlapping (each other, an obstacle, or outside the
walls)."""

from __future__ import annotations


import numpy as np
import pytest

from pymunk_fair.placement import place
from pymunk_fair.scenario import Scenario, ScenarioError, load_scenario
from pymunk_fair.world import World


def _crossed(p0, p1, starts, ends, margin):
    """(N,) whether each agent's centre went from one side of a wall's midline to the other
    between ``p0`` and ``p1`` (N, 2), crossing it at least ``margin`` from its ends (closer to
    an end, one step may have gone round it)."""
    d = p1 - p0
    s = ends - starts
    denom = d[:, None, 0] * s[None, :, 1] - d[:, None, 1] * s[None, :, 0]
    q = starts[None] - p0[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (q[..., 0] * s[None, :, 1] - q[..., 1] * s[None, :, 0]) / denom
        v = (q[..., 0] * d[:, None, 1] - q[..., 1] * d[:, None, 0]) / denom
    length = np.hypot(s[:, 0], s[:, 1])[None]
    hit = (denom != 0) & (u >= 0) & (u <= 1) & (v * length >= margin) & ((1 - v) * length >= margin)
    return hit.any(axis=1)


def _world(sc: Scenario, seed: int = 0) -> World:
    rng = np.random.default_rng(seed)
    world = World(sc)
    world.build(place(sc, rng), rng)
    return world


def _stays_on_its_side(sc: Scenario, world: World, steps: int, policy) -> tuple[bool, str]:
    """Step ``world`` with ``policy(step, positions)`` (actions in [-1, 1], N x 2); False and
    what happened when an agent leaves the walled arena or crosses a wall."""
    r = sc.agents.radius
    force = sc.world.force * sc.agents.mass
    starts, ends, thickness = world.wall_starts, world.wall_ends, world.wall_thickness
    margin = 2.0 * sc.world.max_speed * sc.world.dt + r + (thickness.max() if len(thickness) else 0)
    edge = sc.half_size + sc.world.bound_thickness / 2.0  # the arena walls' midlines
    continuous = sc.agents.action == "continuous"
    for step in range(steps):
        before = world.agent_pos.copy()
        action = np.clip(np.asarray(policy(step, before), dtype=np.float64), -1.0, 1.0)
        if not continuous:  # a discrete action pushes with at most the force along one axis
            action /= np.maximum(np.linalg.norm(action, axis=1, keepdims=True), 1.0)
        world.step(action * force)
        after = world.agent_pos
        if sc.world.bounds == "walls" and np.abs(after).max() >= edge:
            return False, f"left the arena at step {step}"
        if len(starts) and _crossed(before, after, starts, ends, margin).any():
            return False, f"crossed a wall at step {step}"
    return True, ""


# ---------------------------------------------------------------------------------------------
# Agents never start overlapping


def test_spawn_spacing_below_two_radii_is_refused_naming_the_field():
    # 30 agents of radius 0.25 spawned on top of each other used to push each other through the
    # walls of a 2 x 2 arena with no-op actions (largest |coordinate| 1.40, walls at 1.05).
    with pytest.raises(ScenarioError) as err:
        load_scenario("nav3", **{"world.bounds": "walls", "agents.count": 30, "goals.count": 30,
                                 "agents.radius": 0.25, "agents.min_spacing": 0.0,
                                 "agents.obstacle_clearance": 0.0})
    msg = str(err.value)
    assert msg.startswith("nav3: agents.min_spacing: 0 is less than 2 x agents.radius = 0.5")
    assert msg.endswith("use at least 0.5") and "\n" not in msg


@pytest.mark.parametrize(("points", "bounds", "fragment"), [
    ([[0.0, 0.03], [0.0, -0.02]], "none",
     "agents.points: points 0 and 1 are 0.05 apart, closer than 2 x agents.radius = 0.1"),
    ([[0.0, 0.0], [1.2, 0.0]], "walls",
     "agents.points: point 1 (1.2, 0) lies outside the walled arena [-1, 1]^2"),
])
def test_listed_agents_that_overlap_or_lie_outside_a_walled_arena_are_refused(
        points, bounds, fragment):
    with pytest.raises(ScenarioError) as err:
        load_scenario("nav3", **{"world.bounds": bounds, "agents.count": None,
                                 "agents.points": points, "goals.count": None,
                                 "goals.points": [[0.5, 0.5], [-0.5, 0.5]]})
    assert fragment in str(err.value) and "\n" not in str(err.value)
    # Touching is not overlapping.
    load_scenario("nav3", **{"agents.count": None, "agents.points": [[0.0, 0.0], [0.1, 0.0]],
                             "goals.count": None, "goals.points": [[0.5, 0.5], [-0.5, 0.5]]})


def test_agents_never_start_overlapping_an_obstacle_whatever_obstacle_clearance():
    sc = load_scenario("nav3", **{"agents.obstacle_clearance": 0.0, "agents.count": 8,
                                  "goals.count": 8, "obstacles.count": 30,
                                  "obstacles.radius": 0.1, "obstacles.region_scale": 1.0})
    for seed in range(20):
        layout = place(sc, np.random.default_rng(seed))
        d = np.linalg.norm(layout.agents[:, None] - layout.obstacles[None], axis=-1)
        assert d.min() >= sc.agents.radius + 0.1


def test_random_obstacles_keep_clear_of_listed_agents():
    sc = load_scenario("nav3", **{"agents.count": None, "agents.points": [[0.0, 0.0], [0.3, 0.3]],
                                  "goals.count": None, "goals.points": [[0.5, -0.5], [-0.5, 0.5]],
                                  "obstacles.count": 40, "obstacles.radius": 0.1,
                                  "obstacles.region": [[-0.4, -0.4], [0.4, 0.4]]})
    for seed in range(10):
        layout = place(sc, np.random.default_rng(seed))
        d = np.linalg.norm(layout.agents[:, None] - layout.obstacles[None], axis=-1)
        assert d.min() >= 0.15


def test_agents_start_inside_a_walled_arena_whatever_their_region():
    sc = load_scenario("nav3", **{"world.bounds": "walls", "agents.region_scale": 3.0,
                                  "agents.count": 10, "goals.count": 10})
    inner = sc.half_size - sc.agents.radius
    for seed in range(20):
        assert np.abs(place(sc, np.random.default_rng(seed)).agents).max() < inner


def test_a_crowd_at_rest_stays_in_its_walled_arena():
    # The crowd of the refused scenario above with the spacing its bodies need.
    sc = load_scenario("nav3", **{"world.bounds": "walls", "agents.count": 6, "goals.count": 6,
                                  "agents.radius": 0.25, "agents.min_spacing": 0.5,
                                  "agents.obstacle_clearance": 0.0, "obstacles.count": 0})
    for seed in range(3):
        world = _world(sc, seed)
        ok, what = _stays_on_its_side(sc, world, 100, lambda k, p: np.zeros_like(p))
        assert ok, what
        # Then all of them into one corner at full thrust.
        ok, what = _stays_on_its_side(sc, world, 300, lambda k, p: np.ones_like(p))
        assert ok, what

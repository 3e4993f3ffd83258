"""Crowds and walls: no agent ever leaves a walled arena or crosses a wall, whatever a valid
scenario says. Agents never start overlapping (each other, an obstacle, or outside the
walls), pushing neighbours cannot carry one through a wall, and a moving obstacle (which
nothing stops) cannot either."""

from __future__ import annotations

import math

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


# ---------------------------------------------------------------------------------------------
# Moving obstacles: nothing stops them


def _fewest_substeps(data: dict) -> Scenario:
    """``data`` with the fewest substeps the no-tunnelling rule accepts."""
    data.setdefault("world", {})
    for substeps in range(1, 65):
        data["world"]["substeps"] = substeps
        try:
            return Scenario.model_validate(data)
        except ValueError as exc:
            if "world.substeps" not in str(exc):
                raise
    raise AssertionError("no substep count is accepted")


@pytest.mark.parametrize(("radius", "thickness", "speed", "offset"), [
    (0.05, 0.1, 2.0, 0.0),  # the paper's bodies and walls, the obstacle at an agent's top speed
    (0.05, 0.1, 2.0, 1e-4),
    (0.05, 0.02, 0.5, 0.0),
    (0.0066, 0.00175, 2.0, 0.0),
    (0.0066, 0.00175, 2.0, 1e-4),
])
def test_a_moving_obstacle_never_carries_an_agent_through_a_wall(radius, thickness, speed, offset):
    # An agent between a wall at x = 0.5 and an obstacle that moves straight through the wall:
    # the kinematic obstacle used to carry the agent to the far side (even with the paper's
    # 0.1 walls and radii, at speed 2). Now the agent stays on its side and the obstacle
    # passes over it.
    x = 0.5 - thickness / 2 - radius - 0.02
    sc = _fewest_substeps({
        "agents": {"count": None, "points": [[x, offset]], "radius": radius,
                   "action": "continuous"},
        "goals": {"points": [[-0.5, -0.5]]},
        "obstacles": {"count": None, "points": [[x - radius - 0.05 - 0.06, 0.0]], "radius": 0.05,
                      "motion": {"kind": "linear", "velocity": [speed, 0.0]}},
        "walls": {"segments": [{"start": [0.5, -0.5], "end": [0.5, 0.5], "thickness": thickness}],
                  "clearance": 0.0},
    })
    world = _world(sc)
    for _ in range(int(2.5 / (speed * sc.world.dt))):  # till the obstacle is far past the wall
        world.step(np.zeros((1, 2)))
        assert world.agent_pos[0, 0] < 0.5, world.agent_pos
    assert world.wall_guard_count > 0 or world.agent_pos[0, 0] < x  # it was really caught


def test_a_crowd_pushed_into_the_arena_walls_by_moving_obstacles_stays_inside():
    # 40 small agents, thin arena walls, obstacles bouncing off the arena's edges at their
    # own speed and the agents all heading for a corner: an agent squeezed between an
    # obstacle and a wall used to leave the arena.
    sc = _fewest_substeps({
        "world": {"size": 0.6, "bounds": "walls", "bound_thickness": 0.00175},
        "agents": {"count": 40, "radius": 0.0066, "min_spacing": 0.0133,
                   "obstacle_clearance": 0.03, "action": "continuous"},
        "goals": {"count": 40, "radius": 0.01, "min_spacing": 0.0, "obstacle_clearance": 0.0},
        "obstacles": {"count": 3, "radius": 0.01,
                      "motion": {"kind": "linear", "velocity": [0.9, -0.7]}},
        "walls": {"random_count": 4, "thickness": 0.00175, "clearance": 0.0},
    })
    for seed in range(3):
        world = _world(sc, seed)
        rng = np.random.default_rng(seed)
        corner = rng.choice([-1.0, 1.0], 2)

        def policy(k, p, corner=corner, rng=rng):
            return corner - p / sc.half_size + rng.uniform(-0.3, 0.3, p.shape)

        ok, what = _stays_on_its_side(sc, world, 200, policy)
        assert ok, (seed, what)


# ---------------------------------------------------------------------------------------------
# Fuzz: crowded spawns, thin walls, moving obstacles, near the no-tunnelling limit


def _crowd_scenario(rng: np.random.Generator) -> dict:
    def pick(*values):
        return values[int(rng.integers(len(values)))]

    r = pick(0.0066, 0.02, 0.05)
    thickness = r * pick(0.25, 1.0, 2.0)
    n = int(pick(15, 30))
    size = float(math.sqrt(n * math.pi * r * r / 0.06))  # agents cover 6% of the arena
    kind = pick("static", "linear", "circular", "waypoints")
    r_o = max(2 * r, 0.02 * size)
    motion = {
        "static": {"kind": "static"},
        "linear": {"kind": "linear", "velocity": [pick(-1.0, 0.5), pick(-0.8, 1.2)]},
        "circular": {"kind": "circular", "radius": 0.15 * size, "period": pick(1.0, 3.0)},
        "waypoints": {"kind": "waypoints", "speed": pick(0.5, 1.5), "points": [
            [-0.3 * size, 0.0], [0.3 * size, 0.1 * size], [0.0, -0.3 * size]]},
    }[kind]
    return {
        "world": {"size": size, "bounds": "walls", "bound_thickness": thickness,
                  "max_speed": pick(2.0, 4.0), "force": pick(5.0, 20.0)},
        "agents": {"count": n, "radius": r, "min_spacing": 2 * r, "obstacle_clearance": 0.0,
                   "action": pick("discrete", "continuous")},
        "goals": {"count": n, "radius": r, "min_spacing": 0.0, "obstacle_clearance": 0.0},
        "obstacles": {"count": int(pick(2, 5)), "radius": r_o, "motion": motion},
        "walls": {"random_count": int(pick(2, 4)), "thickness": thickness,
                  "half_length": [0.3, 0.9], "clearance": 0.0},
    }


def test_no_crowd_crosses_a_wall():
    rng = np.random.default_rng(2024)
    runs = 0
    for trial in range(12):
        sc = _fewest_substeps(_crowd_scenario(rng))
        world = _world(sc, trial)
        n = sc.n_agents
        targets = rng.uniform(-1.3, 1.3, (6, 2)) * sc.half_size  # some beyond the walls
        noise = rng.uniform(-0.4, 0.4, (200, n, 2))

        def policy(k, p, targets=targets, noise=noise):
            heading = targets[k // 35] - p
            heading /= np.linalg.norm(heading, axis=1, keepdims=True) + 1e-12
            return np.clip(heading + noise[k], -1.0, 1.0)

        ok, what = _stays_on_its_side(sc, world, 200, policy)
        assert ok, (trial, what, sc.model_dump(include={"world", "agents", "obstacles"}))
        runs += 1
    assert runs == 12

"""Hostile numbers and sizes: every one is refused in one line naming the field, every scenario
the schema accepts resets and steps with finite values, and no accepted scenario tunnels."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from pymunk_fair.env import FairNavEnv
from pymunk_fair.limits import (
    MAX_AGENTS,
    MAX_BODIES,
    TUNNELLING_MARGIN,
    force_gain,
    substep_travel,
    tunnelling_problem,
)
from pymunk_fair.placement import _Neighbours, place
from pymunk_fair.scenario import Scenario, ScenarioError, load_scenario

BIG = 1e300


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"agents.mass": math.inf}, "agents.mass"),
        ({"agents.mass": BIG}, "agents.mass: Input should be less than or equal to 1000"),
        ({"world.dt": math.inf}, "world.dt"),
        ({"world.dt": 5.0}, "world.dt: Input should be less than or equal to 1"),
        ({"world.force": BIG}, "world.force"),
        ({"world.size": BIG}, "world.size: Input should be less than or equal to 1000"),
        ({"world.max_speed": BIG}, "world.max_speed"),
        ({"agents.radius": BIG}, "agents.radius"),
        ({"agents.radius": 0.9}, "agents.radius: 0.9 is more than a quarter of world.size 2"),
        ({"obstacles.radius": 3.0}, "obstacles.radius"),
        ({"agents.region_scale": BIG}, "agents.region_scale"),
        ({"walls.segments": [{"start": [0, 0], "end": [BIG, 0]}]}, "walls.segments.0.end.0"),
        ({"walls.segments": [{"start": [0, 0], "end": [1, 0], "thickness": BIG}]},
         "walls.segments.0.thickness"),
        ({"walls.random_count": 2, "walls.position": [0.2, BIG]}, "walls: position must be"),
        ({"walls.random_count": 2, "walls.half_length": [0.1, BIG]}, "walls: half_length"),
        ({"walls.random_count": 2, "walls.thickness": BIG}, "walls.thickness"),
        ({"obstacles.motion": {"kind": "circular", "radius": BIG}}, "obstacles.motion.radius"),
        ({"obstacles.motion": {"kind": "waypoints", "points": [[0, 0], [1, 1]], "speed": BIG}},
         "obstacles.motion.speed"),
        ({"obstacles.motion": {"kind": "linear", "velocity": [BIG, 0]}},
         "obstacles.motion.velocity.0"),
        ({"reward.fairness_lambda": math.nan}, "reward.fairness_lambda"),
        ({"reward.goal_reward": math.inf}, "reward.goal_reward"),
        ({"reward.collision_penalty": BIG}, "reward.collision_penalty"),
        ({"observation.sensing_radius": BIG}, "observation.sensing_radius"),
        ({"episode.length": 10**12}, "episode.length"),
        ({"agents.count": 10**6, "goals.count": 10**6},
         f"agents.count: 1000000 is more than the limit of {MAX_AGENTS}"),
        ({"agents.count": 3000, "goals.count": 3000}, "agents.count"),
        ({"agents.count": 200, "goals.count": 200, "obstacles.count": 200},
         f"more than the limit of {MAX_BODIES}"),
        ({"goals.count": 10**5}, "goals.count: 100000 is more than the limit of 400"),
        ({"agents.count": None, "agents.points": [[0.0, 0.0]] * 5000},
         "agents.points: 5000 points, more than the limit of 200"),
        ({"walls.random_count": 10**6}, "walls.random_count"),
        ({"goals.count": 2}, "goals.count: 2 is smaller than agents.count 3"),
    ],
)
def test_hostile_numbers_are_refused_naming_the_field(overrides, fragment):
    with pytest.raises(ScenarioError) as err:
        load_scenario("nav3", **overrides)
    msg = str(err.value)
    assert fragment in msg
    assert "\n" not in msg and len(msg) < 400


@pytest.mark.parametrize(
    ("formation", "fragment"),
    [
        ({"shape": "infinity", "half_width": BIG}, "formation.infinity.half_width"),
        ({"shape": "circle", "radius": BIG}, "formation.circle.radius"),
        ({"shape": "line", "length": BIG}, "formation.line.length"),
        ({"shape": "arrow", "spacing": BIG}, "formation.arrow.spacing"),
        ({"shape": "curve", "t_range": [0, 1e308]}, "t_range entries must lie within"),
        ({"shape": "curve", "samples": 10**11}, "formation.curve.samples"),
        ({"shape": "points", "points": [[0.0, i * 1e-3] for i in range(300)]},
         "formation.points.points"),
    ],
)
def test_hostile_formations_are_refused(tmp_path, formation, fragment):
    path = tmp_path / "formation.yaml"
    path.write_text(yaml.safe_dump({"formation": formation}))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert fragment in str(err.value)


def test_error_messages_show_a_short_prefix_of_a_large_input():
    with pytest.raises(ScenarioError) as err:
        load_scenario("nav3", **{"agents.radius": "x" * 10**6})
    assert len(str(err.value)) < 200
    with pytest.raises(ScenarioError) as err:
        load_scenario("nav3", **{"obstacles.motion.velocity": list(range(10**5))})
    assert len(str(err.value)) < 200


def _random_scenario(rng: np.random.Generator) -> dict:
    """A scenario with fields drawn over many orders of magnitude, up to and past the limits."""

    def pick(*values):
        return values[int(rng.integers(len(values)))]

    n = int(pick(1, 2, 5))
    radius = pick(1e-3, 0.05, 0.2)
    return {
        "world": {"size": pick(0.5, 2.0, 50.0, 1000.0), "dt": pick(1e-3, 0.1, 1.0),
                  "substeps": pick(1, 4, 64), "max_speed": pick(0.1, 2.0, 1000.0),
                  "force": pick(1e-3, 5.0, 1e4), "damping": pick(0.0, 0.25, 0.99),
                  "bounds": pick("none", "walls"), "bound_thickness": pick(0.01, 0.1, 100.0)},
        # Agents never start overlapping: min_spacing is at least two radii.
        "agents": {"count": n, "radius": radius, "mass": pick(1e-3, 1.0, 1e3),
                   "min_spacing": 2.0 * radius * pick(1.0, 1.5), "obstacle_clearance": 0.0,
                   "action": pick("discrete", "continuous")},
        "goals": {"count": n, "min_spacing": 0.0, "obstacle_clearance": 0.0,
                  "threshold": pick(1e-3, 0.05, 100.0)},
        "obstacles": {"count": int(pick(0, 2)), "radius": pick(1e-3, 0.05)},
        "walls": {"random_count": int(pick(0, 2)), "thickness": pick(0.01, 0.1, 1.0),
                  "clearance": 0.0},
        "reward": {"goal_reward": pick(-1e6, 30.0, 1e6), "collision_penalty": pick(0.0, 1e6),
                   "fairness_lambda": pick(-1e6, 1.0, 1e6), "fairness_shift": pick(0.0, 1e6),
                   "distance_scale": pick(1e-3, 1.0, 1e6), "collision_mode": pick("any", "count")},
        "observation": {"sensing_radius": pick(1e-3, 1.0, 1e4)},
        "episode": {"length": 12},
    }


def test_every_accepted_scenario_resets_and_steps_with_finite_values():
    rng = np.random.default_rng(7)
    accepted = 0
    for _ in range(150):
        data = _random_scenario(rng)
        try:
            sc = Scenario.model_validate(data)
        except ValueError:
            continue
        try:
            env = FairNavEnv(sc)
            obs, _ = env.reset(seed=int(rng.integers(1000)))
        except ScenarioError:  # the bodies do not fit: a one-line placement error, not a crash
            continue
        accepted += 1
        for _ in range(12):
            if not env.agents:
                break
            actions = {a: env.action_space(a).sample() for a in env.agents}
            obs, rewards, *_ = env.step(actions)
            for value in [*obs.values(), *rewards.values()]:
                arrays = value.values() if isinstance(value, dict) else [value]
                for arr in arrays:
                    assert np.all(np.isfinite(np.asarray(arr, dtype=np.float64))), data
    assert accepted >= 20  # the draw reaches many accepted configurations, not just refusals


# ---------------------------------------------------------------------------------------------
# Tunnelling


def _box_scenario(substeps: int, radius: float, thickness: float, max_speed: float,
                  force: float) -> dict:
    """One agent in a walled 2 x 2 arena whose four walls are ``thickness`` thick."""
    return {
        "world": {"substeps": substeps, "max_speed": max_speed, "force": force,
                  "bounds": "walls", "bound_thickness": thickness},
        "agents": {"count": 1, "points": [[0.0, 0.0]], "radius": radius, "action": "continuous"},
        "goals": {"count": 1, "points": [[-0.9, 0.9]]},
        "obstacles": {"count": 0},
        "walls": {"clearance": 0.0},
        "episode": {"length": 10**5},
    }


def _escapes(sc: Scenario, steps: int, direction: tuple[float, float]) -> bool:
    """Full thrust along ``direction`` for ``steps`` env steps: does the agent's centre ever
    cross a wall's midline? (Past it, the contact pushes the agent out on the far side; before
    it, a pressed agent sits a little inside the wall's surface, as soft contacts do.)"""
    env = FairNavEnv(sc)
    env.reset(seed=0)
    world = env.world
    force = np.array([direction]) * sc.world.force * sc.agents.mass
    midline = sc.half_size + sc.world.bound_thickness / 2.0
    for _ in range(steps):
        world.step(force.copy())
        if np.abs(world.agent_pos).max() >= midline:
            return True
    return False


_GRID = [
    (radius, thickness, speed, force)
    for radius in (0.01, 0.05)
    for thickness in (0.01, 0.1)
    for speed, force in ((2.0, 5.0), (10.0, 50.0))
]


def _fewest_accepted_substeps(radius, thickness, speed, force) -> int | None:
    for substeps in range(1, 65):
        try:
            Scenario.model_validate(_box_scenario(substeps, radius, thickness, speed, force))
            return substeps
        except ValueError as exc:
            assert "world.substeps >= " in str(exc) or "lower world.max_speed" in str(exc)
            # Refused only where one substep's travel breaks the rule's bound.
            travel = substep_travel(0.1, substeps, speed, force * math.sqrt(2), 0.25)
            assert travel > TUNNELLING_MARGIN * (radius + thickness / 2)
    return None


@pytest.mark.parametrize(("radius", "thickness", "speed", "force"), _GRID)
def test_no_accepted_configuration_tunnels(radius, thickness, speed, force):
    # The configuration closest to the rule's bound: the fewest substeps it accepts.
    substeps = _fewest_accepted_substeps(radius, thickness, speed, force)
    if substeps is None:  # no substep count up to 64 is enough: refused outright
        return
    sc = Scenario.model_validate(_box_scenario(substeps, radius, thickness, speed, force))
    # Into a corner (two walls at once) for 10^4 steps, then straight into one wall.
    assert not _escapes(sc, 10_000, (1.0, 1.0)), (substeps, radius, thickness, speed, force)
    assert not _escapes(sc, 1_000, (1.0, 0.0)), (substeps, radius, thickness, speed, force)


def test_a_refused_configuration_really_tunnels():
    # substeps 1, a small agent and a thin wall: the rule refuses it, and it does tunnel.
    data = _box_scenario(1, 0.01, 0.01, 2.0, 5.0)
    with pytest.raises(ValueError, match="world.substeps >= "):
        Scenario.model_validate(data)
    ok = Scenario.model_validate(_box_scenario(24, 0.01, 0.01, 2.0, 5.0))
    raw = ok.model_copy(update={"world": ok.world.model_copy(update={"substeps": 1})})
    assert _escapes(raw, 200, (1.0, 0.0))
    assert not _escapes(ok, 2000, (1.0, 0.0))


def test_rule_message_and_fix():
    msg = tunnelling_problem(0.1, 1, 2.0, 5.0, 0.25, 0.0, 0.05, 0.1, None)
    assert msg is not None and "use world.substeps >= " in msg
    needed = int(msg.split("world.substeps >= ")[1].split(",")[0])
    assert tunnelling_problem(0.1, needed, 2.0, 5.0, 0.25, 0.0, 0.05, 0.1, None) is None
    assert tunnelling_problem(0.1, needed - 1, 2.0, 5.0, 0.25, 0.0, 0.05, 0.1, None) is not None
    # The paper's defaults keep the rule, with and without obstacles.
    assert tunnelling_problem(0.1, 4, 2.0, 5.0 * math.sqrt(2), 0.25, 0.0, 0.05, 0.1, 0.05) is None
    assert force_gain(0.0, 4) == 1.0


def test_moving_obstacle_speed_counts():
    fast = {"kind": "linear", "velocity": [40.0, 0.0]}
    with pytest.raises(ScenarioError, match="pass through an obstacle"):
        load_scenario("nav3", **{"obstacles.motion": fast})


# ---------------------------------------------------------------------------------------------
# Placement


def test_neighbour_grid_agrees_with_all_pairs():
    rng = np.random.default_rng(0)
    for spacing in (0.01, 0.1, 0.5):
        pts = rng.uniform(-1, 1, (300, 2))
        grid = _Neighbours(spacing, pts)
        for q in rng.uniform(-1.2, 1.2, (300, 2)):
            brute = bool((np.linalg.norm(pts - q, axis=1) >= spacing).all())
            assert grid.clear(q) == brute


def test_placement_at_the_limits_places_every_body():
    sc = load_scenario("nav3", **{"agents.count": MAX_AGENTS, "goals.count": MAX_AGENTS,
                                  "obstacles.count": MAX_BODIES - 2 * MAX_AGENTS,
                                  "world.size": 10.0})
    layout = place(sc, np.random.default_rng(0))
    assert layout.agents.shape == (MAX_AGENTS, 2)
    d = np.linalg.norm(layout.agents[:, None] - layout.agents[None], axis=-1)
    assert d[~np.eye(MAX_AGENTS, dtype=bool)].min() >= sc.agents.min_spacing


def test_validate_runs_trial_episodes():
    from typer.testing import CliRunner

    from agents.cli import app

    ok = CliRunner().invoke(app, ["validate", "nav3-walls", "--seeds", "2"])
    assert ok.exit_code == 0 and ok.output.strip() == "ok"
    tunnels = CliRunner().invoke(app, ["validate", "nav3", "--set", "world.substeps=1"])
    assert tunnels.exit_code == 2
    assert "world.substeps: 1 substep(s)" in tunnels.output and "world.substeps >= 3" in tunnels.output
    crowded = CliRunner().invoke(app, ["validate", "nav3", "--set", "agents.count=40",
                                       "--set", "goals.count=40", "--set", "world.size=0.5"])
    assert crowded.exit_code == 2 and "could not place" in crowded.output

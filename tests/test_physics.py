"""Physics: terminal speed, no tunnelling through walls, frozen agents, moving obstacles."""

import numpy as np
import pytest

from pymunk_fair.env import parallel_env
from pymunk_fair.placement import place
from pymunk_fair.scenario import load_scenario
from pymunk_fair.world import World


def _single_agent(**extra):
    return load_scenario(
        "nav3",
        **{
            "agents.count": None,
            "agents.points": [[0.0, 0.0]],
            "goals.count": None,
            "goals.points": [[0.9, 0.9]],
            "obstacles.count": 0,
            **extra,
        },
    )


@pytest.mark.parametrize("substeps", [1, 2, 4, 8])
def test_terminal_speed_under_held_action_is_two(substeps):
    sc = _single_agent(**{"world.substeps": substeps})
    world = World(sc)
    world.build(place(sc, np.random.default_rng(0)), np.random.default_rng(0))
    force = np.array([[sc.world.force * sc.agents.mass, 0.0]])
    speeds = []
    for _ in range(60):
        world.step(force)
        speeds.append(float(np.linalg.norm(world.agent_vel[0])))
    assert speeds[-1] == pytest.approx(2.0, rel=0.01)
    # The velocity map per env step is the reference's v <- 0.75 v + 0.5 (not only its limit).
    assert speeds[0] == pytest.approx(0.5, rel=1e-6)
    assert speeds[1] == pytest.approx(0.875, rel=1e-6)


def test_every_contact_is_inelastic_and_frictionless():
    # World.build relies on Chipmunk's defaults (elasticity 0, friction 0) instead of setting
    # them shape by shape; a pymunk whose defaults differ must fail here.
    sc = load_scenario("nav3-walls", **{"world.bounds": "walls"})
    world = World(sc)
    world.build(place(sc, np.random.default_rng(0)), np.random.default_rng(0))
    shapes = world.space.shapes
    assert len(shapes) == sc.n_agents + sc.n_obstacles + len(world.wall_starts)
    assert all(s.elasticity == 0.0 and s.friction == 0.0 for s in shapes)


@pytest.mark.parametrize("scenario", ["nav3", "formation-circle", "nav3-walls"])
def test_bodies_moved_into_a_new_episode_behave_as_new_bodies(scenario, monkeypatch):
    # World.build moves the first episode's bodies into every new space. A body that ends an
    # episode in contact keeps the solver's bias velocity, and a frozen agent is kinematic;
    # both must start the next episode exactly like a newly created body.
    import pymunk_fair.world as world_mod

    def trajectory() -> list[np.ndarray]:
        env = parallel_env(scenario)
        env.reset(seed=7)
        rng = np.random.default_rng(3)
        seen = []
        for _ in range(300):
            if not env.agents:
                env.reset(seed=int(rng.integers(1 << 30)))
            env.step({a: int(rng.integers(5)) for a in env.agents})
            seen.append(np.concatenate([env.world.agent_pos.ravel(), env.world.agent_vel.ravel()]))
        return seen

    moved = trajectory()
    # Bodies created anew every episode instead; the trajectories must not change.
    monkeypatch.setattr(world_mod, "_REUSE_BODIES", False)
    created = trajectory()
    assert len(moved) == len(created) == 300
    for a, b in zip(moved, created, strict=True):
        np.testing.assert_array_equal(a, b)


def test_damping_without_force_keeps_three_quarters_per_step():
    sc = _single_agent()
    world = World(sc)
    world.build(place(sc, np.random.default_rng(0)), np.random.default_rng(0))
    world.step(np.array([[5.0, 0.0]]))
    v0 = world.agent_vel[0, 0]
    world.step(np.zeros((1, 2)))
    assert world.agent_vel[0, 0] == pytest.approx(0.75 * v0, rel=1e-9)


def test_no_tunnelling_through_walls_at_full_speed_for_1e5_steps():
    # A closed 4 x 4 arena split by a wall at x = 0; the agent lives in the left half and holds
    # each push for a while so that it reaches full speed before it hits a wall.
    sc = load_scenario(
        "nav3",
        **{
            "world.size": 4.0,
            "world.bounds": "walls",
            "agents.count": None,
            "agents.points": [[-1.0, 0.0]],
            "goals.count": None,
            "goals.points": [[-1.0, 0.5]],
            "obstacles.count": 0,
            "walls.segments": [{"start": [0.0, -2.2], "end": [0.0, 2.2], "thickness": 0.1}],
        },
    )
    world = World(sc)
    world.build(place(sc, np.random.default_rng(0)), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    directions = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1]], dtype=float) * 5.0
    steps = 100_000
    max_x = -np.inf
    max_abs = 0.0
    impact_speeds = []
    done = 0
    while done < steps:
        k = rng.choice(6, p=[0.4, 0.15, 0.15, 0.15, 0.075, 0.075])
        hold = int(rng.integers(10, 40))
        for _ in range(min(hold, steps - done)):
            before = float(np.hypot(*world.agent_vel[0]))
            world.step(directions[k][None, :])
            done += 1
            x, y = world.agent_pos[0]
            max_x = max(max_x, x)
            max_abs = max(max_abs, abs(x), abs(y))
            after = float(np.hypot(*world.agent_vel[0]))
            if after < before - 0.5:  # stopped by a wall
                impact_speeds.append(before)
    r, half_t = 0.05, 0.05
    # pymunk moves bodies before it detects contacts, so an agent can overlap a wall by at most
    # one substep of travel (v_max * h = 2.0 * 0.025) before the contact stops it.
    overlap = sc.world.max_speed * sc.world.dt / sc.world.substeps + 1e-3
    assert len(impact_speeds) > 500
    assert max(impact_speeds) > 1.95  # it really hit walls at full speed, many times
    assert sum(v > 1.9 for v in impact_speeds) > 100
    assert max_x < 0.0 - half_t - r + overlap  # never through the middle wall
    assert max_x < -half_t  # the centre never even reaches the wall's surface
    assert max_abs < 2.0 - r + overlap  # never out of the bounded arena


def test_frozen_agent_is_not_pushed():
    env = parallel_env(
        "nav3",
        **{
            "agents.count": None,
            "agents.points": [[0.0, 0.0], [-0.5, 0.0]],
            "goals.count": None,
            "goals.points": [[0.0, 0.0], [-0.9, 0.9]],
            "obstacles.count": 0,
        },
    )
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"agent_0": 0, "agent_1": 0})
    assert infos["agent_0"]["finished"] == 1
    frozen_at = env.world.agent_pos[0].copy()
    min_gap = np.inf
    for _ in range(20):
        # agent_0 is sent a push too: a finished agent's valid action is a no-op.
        obs, _, _, _, infos = env.step({"agent_0": 1, "agent_1": 1})
        assert obs["agent_0"]["action_mask"].tolist() == [1, 0, 0, 0, 0]
        min_gap = min(min_gap, float(np.linalg.norm(env.world.agent_pos[1] - frozen_at)))
        if not env.agents:
            break
    np.testing.assert_array_equal(env.world.agent_pos[0], frozen_at)
    assert env.world.agent_vel[0].tolist() == [0.0, 0.0]
    # agent_1 really reached agent_0 and was stopped by it (contact at 2r = 0.1, overlap at
    # most one substep of travel, see the wall test).
    assert min_gap < 0.11
    assert min_gap > 0.1 - (2.0 * 0.025 + 1e-3)


@pytest.mark.parametrize(
    "motion",
    [
        {"kind": "linear", "velocity": [0.5, 0.2]},
        {"kind": "circular", "radius": 0.2, "period": 2.0},
        {"kind": "waypoints", "points": [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5]], "speed": 0.5},
    ],
)
def test_moving_obstacles_follow_their_motion(motion):
    env = parallel_env("nav3", **{"obstacles.motion": motion})
    env.reset(seed=3)
    start = env.world.obstacle_pos.copy()
    for _ in range(10):
        env.step({a: 0 for a in env.agents})
    moved = np.linalg.norm(env.world.obstacle_pos - start, axis=1)
    assert (moved > 0.05).all()
    expected = env.world._motion_positions(env.world.time)
    np.testing.assert_allclose(env.world.obstacle_pos, expected, atol=1e-9)
    # The graph sees their velocity (obstacle nodes carry rel velocity = v_obs - v_ego).
    assert np.abs(env.world.obstacle_vel).max() > 0.1


def test_step_worlds_refuses_worlds_of_different_banks_and_unbuilt_worlds():
    from pymunk_fair.world import step_worlds

    sc = _single_agent()
    a, b = World(sc), World(sc)
    zeros = np.zeros((2, 1, 2))
    with pytest.raises(RuntimeError, match="every world must be built"):
        step_worlds([a], zeros[:1], zeros[:1], zeros[:1], np.zeros((1, 1), dtype=bool))
    for w in (a, b):
        w.build(place(sc, np.random.default_rng(0)), np.random.default_rng(0))
    with pytest.raises(ValueError, match="worlds must be those of one RecordBank"):
        step_worlds([a, b], zeros, zeros, zeros, np.zeros((2, 1), dtype=bool))


@pytest.mark.parametrize("scenario", ["nav10", "nav5-walls"])
def test_freezing_agents_together_equals_freezing_them_one_by_one(scenario):
    # A step that finishes several agents of one env freezes them in one call, with one
    # refresh of the record order; the records, and every later step, are those of freezing
    # them one at a time.
    from pymunk_fair.core import Core

    def run(together: bool) -> list[np.ndarray]:
        core = Core(load_scenario(scenario), num_envs=1)
        core.reset_env(0, np.random.default_rng(7))
        world = core.worlds[0]
        rng = np.random.default_rng(3)
        seen = []
        for step in range(60):
            if step == 10:
                chosen = [0, 2] if core.n_agents > 2 else [0]
                if together:
                    world.freeze(*chosen)
                else:
                    for i in chosen:
                        world.freeze(i)
                core.finished[0, chosen] = True
                core.any_finished = True
            actions = rng.integers(0, 5, (1, core.n_agents))
            core.step(core.force_table[np.where(core.finished, 0, actions)])
            seen.append(np.concatenate([world._records.get_records.ravel(),
                                        world._agent_rec.astype(float), core.pos.ravel(),
                                        core.vel.ravel()]))
        return seen

    together, alone = run(True), run(False)
    for step, (a, b) in enumerate(zip(together, alone, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"step {step}")
    assert not np.array_equal(together[0], together[-1])  # the bodies moved

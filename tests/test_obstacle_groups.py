"""``obstacles:`` as a list of groups: static and moving obstacles of different sizes together."""

from __future__ import annotations

import copy

import numpy as np
import pymunk
import pytest
from loop_vector_env import LoopVectorEnv
from pettingzoo.test import parallel_api_test

from pymunk_fair.env import FairNavEnv, parallel_env
from pymunk_fair.placement import PlacementError, place
from pymunk_fair.scenario import (
    ObstaclesConfig,
    Scenario,
    ScenarioError,
    load_scenario,
    scenario_from_data,
)
from pymunk_fair.vector import VectorEnv, make_vector_env

CIRCULAR = {"kind": "circular", "radius": 0.3, "period": 6}
MIXED = {
    "name": "mixed",
    "obstacles": [
        {"count": 2, "radius": 0.05},  # static
        {"count": 1, "radius": 0.08, "motion": CIRCULAR},
    ],
}
YAML = """\
name: mixed-yaml
obstacles:
  - {count: 2, radius: 0.05}                                  # static
  - {count: 1, radius: 0.08, motion: {kind: circular, radius: 0.3, period: 6}}
"""


def _mixed(**extra) -> Scenario:
    return scenario_from_data({**MIXED, **extra})


def _noop(env) -> dict:
    return {a: 0 for a in env.agents}


# ---------------------------------------------------------------------------------------------
# Schema


def test_mixed_groups_validate_and_round_trip(tmp_path):
    path = tmp_path / "mixed.yaml"
    path.write_text(YAML)
    sc = load_scenario(path)
    assert sc.n_obstacles == 3 and sc.obstacle_counts == [2, 1]
    assert [g.radius for g in sc.obstacle_groups] == [0.05, 0.08]
    assert [g.motion.kind for g in sc.obstacle_groups] == ["static", "circular"]
    # Checkpoints store model_dump() and read it back with model_validate.
    for mode in ("python", "json"):
        again = Scenario.model_validate(sc.model_dump(mode=mode))
        assert again == sc and isinstance(again.obstacles, list)
    assert scenario_from_data(sc.model_dump()) == sc


def test_one_block_keeps_its_meaning():
    sc = load_scenario("nav3")
    assert isinstance(sc.obstacles, ObstaclesConfig)
    assert sc.obstacle_groups == [sc.obstacles] and sc.n_obstacles == 3
    assert isinstance(sc.model_dump()["obstacles"], dict)
    one = scenario_from_data({"obstacles": [sc.obstacles.model_dump()]})
    assert one.n_obstacles == 3 and isinstance(one.obstacles, list)


def test_override_into_a_group():
    sc = _mixed().override(**{"obstacles.1.radius": 0.1, "obstacles.0.count": 4})
    assert [g.radius for g in sc.obstacle_groups] == [0.05, 0.1] and sc.n_obstacles == 5
    with pytest.raises(ScenarioError, match="obstacles.radius: 'radius' is not an index"):
        _mixed().override(**{"obstacles.radius": 0.1})
    with pytest.raises(ScenarioError, match="obstacles.1.radius: Input should be greater"):
        _mixed().override(**{"obstacles.1.radius": -1})


@pytest.mark.parametrize(
    "obstacles, fragment",
    [
        ([], "obstacles: an empty list of groups"),
        ([{"count": 2}, {"radius": -0.1}], "obstacles.1.radius: Input should be greater than 0"),
        ([{"count": 2}, {"radius": 0.9}], "obstacles.1.radius: 0.9 is more than a quarter"),
        ([{"count": 2}, {"cuont": 1}], "obstacles.1.cuont: unknown key (expected one of: count,"),
        ([{"motion": {"kind": "spiral"}}], "obstacles.0.motion.kind: Input should be"),
        ([{"count": 1}, {"motion": {"kind": "circular", "radius": -1}}],
         "obstacles.1.motion.radius"),
        ([{"count": 1}, {"count": 1000}], "obstacles.1.count: 1000 is more than the limit"),
        ([{"count": 150}, {"count": 150}], "obstacles: 300 obstacles in 2 groups, more than"),
        ([{"count": 1}, 3], "obstacles.1: Input should be a valid dictionary"),
        ("many", "obstacles: Input should be a valid dictionary"),
    ],
)
def test_bad_groups_name_the_field(obstacles, fragment):
    with pytest.raises(ScenarioError) as err:
        scenario_from_data({"obstacles": obstacles}, "f.yaml")
    msg = str(err.value)
    assert msg.startswith("f.yaml: ") and fragment in msg, msg
    assert "\n" not in msg and "groups." not in msg and "block." not in msg


def test_tunnelling_rule_uses_the_fastest_motion_and_smallest_radius():
    fast = {"kind": "linear", "velocity": [4.0, 0.0]}
    # Fast but large obstacles pass; the same speed next to a small group does not.
    scenario_from_data({"obstacles": [{"count": 1, "radius": 0.2, "motion": fast}]})
    with pytest.raises(ScenarioError, match=r"world.substeps: .*obstacles.radius 0.01"):
        scenario_from_data({"obstacles": [{"count": 1, "radius": 0.2, "motion": fast},
                                          {"count": 1, "radius": 0.01}]})


# ---------------------------------------------------------------------------------------------
# Placement


def test_each_group_placed_in_order_with_its_own_region_and_spacing():
    sc = scenario_from_data({"obstacles": [
        {"count": 3, "radius": 0.05, "region": [[-0.9, -0.9], [-0.1, -0.1]]},
        {"count": 4, "radius": 0.1, "region": [[0.1, 0.1], [0.9, 0.9]], "min_spacing": 0.3},
        {"count": None, "points": [[0.0, 0.5]], "radius": 0.07},
    ]})
    for seed in range(5):
        obs = place(sc, np.random.default_rng(seed)).obstacles
        assert obs.shape == (8, 2)
        assert ((obs[:3] >= -0.9) & (obs[:3] <= -0.1)).all()
        assert ((obs[3:7] >= 0.1) & (obs[3:7] <= 0.9)).all()
        d = np.linalg.norm(obs[3:7, None] - obs[None, 3:7], axis=-1)
        assert d[~np.eye(4, dtype=bool)].min() >= 0.3
        np.testing.assert_array_equal(obs[7], [0.0, 0.5])


def test_later_groups_keep_their_spacing_from_earlier_ones_and_walls_by_their_radius():
    sc = scenario_from_data({
        "world": {"bounds": "walls"},
        "obstacles": [{"count": 5, "radius": 0.05, "region_scale": 1.0},
                      {"count": 5, "radius": 0.2, "region_scale": 1.0, "min_spacing": 0.25}],
    })
    for seed in range(5):
        obs = place(sc, np.random.default_rng(seed)).obstacles
        d = np.linalg.norm(obs[5:, None] - obs[None, :], axis=-1)
        d[np.arange(5), np.arange(5, 10)] = np.inf  # a point and itself
        assert d.min() >= 0.25
        # Clear of the arena walls by each group's own radius plus the clearance.
        assert (np.abs(obs[:5]) <= 1.0 - 0.05 - 0.01 + 1e-12).all()
        assert (np.abs(obs[5:]) <= 1.0 - 0.2 - 0.01 + 1e-12).all()


def test_agents_and_goals_keep_clearance_from_every_group():
    sc = _mixed(obstacles=[{"count": 4, "radius": 0.05}, {"count": 4, "radius": 0.08}])
    for seed in range(5):
        layout = place(sc, np.random.default_rng(seed))
        for bodies in (layout.agents, layout.targets):
            d = np.linalg.norm(bodies[:, None] - layout.obstacles[None], axis=-1)
            assert d.min() >= 0.2


def test_a_group_that_does_not_fit_names_its_index():
    sc = scenario_from_data({"obstacles": [
        {"count": 1}, {"count": 20, "region": [[0, 0], [0.1, 0.1]], "min_spacing": 0.2}]})
    with pytest.raises(PlacementError, match=r"^obstacles.1: could not place 20 bodies"):
        place(sc, np.random.default_rng(0))


# ---------------------------------------------------------------------------------------------
# World, collisions, observations


def test_world_bodies_per_obstacle():
    env = FairNavEnv(_mixed())
    env.reset(seed=0)
    w = env.world
    np.testing.assert_array_equal(w.obstacle_radius, [0.05, 0.05, 0.08])
    np.testing.assert_array_equal(w.obstacle_group, [0, 0, 1])
    np.testing.assert_array_equal(w.obstacle_moving, [False, False, True])
    circles = [s for s in w.space.shapes if isinstance(s, pymunk.Circle)
               and s.body not in w.agent_bodies]
    static = sorted(s.radius for s in circles if s.body.body_type == pymunk.Body.STATIC)
    kinematic = [s.radius for s in circles if s.body.body_type == pymunk.Body.KINEMATIC]
    assert static == [0.05, 0.05] and kinematic == [0.08]


def test_static_groups_never_move_and_moving_ones_follow_their_law():
    sc = _mixed(obstacles=[
        {"count": 2, "radius": 0.05},
        {"count": 1, "radius": 0.08, "motion": CIRCULAR},
        {"count": 2, "radius": 0.06, "motion": {"kind": "linear", "velocity": [0.5, 0.2]}},
    ])
    env = FairNavEnv(sc)
    env.reset(seed=3)
    w = env.world
    start = w.obstacle_pos.copy()
    anchor = w.obstacle_anchor.copy()
    for _ in range(15):
        env.step(_noop(env))
    t = w.time
    np.testing.assert_array_equal(w.obstacle_pos[:2], start[:2])  # bit for bit in place
    np.testing.assert_array_equal(w.obstacle_vel[:2], 0.0)
    # Circular: on its orbit around the anchor, at its phase plus 2 pi t / period.
    ang = w._phase[2] + 2 * np.pi * t / 6.0
    expected = anchor[2] + 0.3 * np.array([np.cos(ang), np.sin(ang)])
    np.testing.assert_allclose(w.obstacle_pos[2], expected, atol=1e-9)
    # Linear: anchor + v t while inside the arena.
    np.testing.assert_allclose(w.obstacle_pos[3:], w._motion_positions(t)[3:], atol=1e-9)
    assert (np.linalg.norm(w.obstacle_pos[2:] - start[2:], axis=1) > 0.05).all()
    assert np.abs(w.obstacle_vel[2:]).max() > 0.1
    # The phase is drawn for the circular group only.
    np.testing.assert_array_equal(w._phase[[0, 1, 3, 4]], 0.0)


def test_collisions_use_each_obstacles_radius():
    # Collision when closer than obstacle_factor (2) x (r_agent + r_obstacle): 0.2 for the
    # small obstacle, 0.5 for the large one. Both agents sit 0.3 from an obstacle centre.
    sc = scenario_from_data({
        "agents": {"count": None, "points": [[-0.7, 0.3], [0.7, 0.3], [0.0, -0.8]]},
        "goals": {"count": None, "points": [[-0.8, -0.8], [0.8, -0.8], [0.0, 0.8]]},
        "obstacles": [{"count": None, "points": [[-0.7, 0.0]], "radius": 0.05},
                      {"count": None, "points": [[0.7, 0.0]], "radius": 0.2}],
    })
    env = FairNavEnv(sc)
    env.reset(seed=0)
    np.testing.assert_allclose(env._hit_threshold[env._core.builder.o0:], [0.2, 0.5])
    _, _, _, _, infos = env.step(_noop(env))
    assert [infos[a]["collisions"] for a in env.agents] == [0, 1, 0]


def test_observations_count_every_obstacle():
    sc = _mixed()
    env = FairNavEnv(sc)
    obs, _ = env.reset(seed=0)
    m = 3 + 3 + 3  # agents, goals, obstacles of both groups
    assert env.sizes.n_obstacles == 3 and env.sizes.max_nodes == m
    assert obs["agent_0"]["nodes"].shape == (m, 11)
    for _ in range(3):
        obs, *_ = env.step(_noop(env))
    # Obstacle rows of the entity table: positions and velocities of every group.
    b = env._core.builder
    table = b._table[0, b.o0:b.w0]  # env 0 of the core (B = 1)
    np.testing.assert_array_equal(table[:, 0:2], env.world.obstacle_pos)
    np.testing.assert_array_equal(table[:, 2:4], env.world.obstacle_vel)
    flat = FairNavEnv(sc, observation__mode="flat")
    flat_obs, _ = flat.reset(seed=0)
    assert flat_obs["agent_0"].shape == (flat.flat_size,)
    assert env.state().shape == env.state_space.shape


def test_parallel_api():
    parallel_api_test(parallel_env(_mixed()), num_cycles=100)


def _run(env, seed, steps=40):
    out = []
    obs, infos = env.reset(seed=seed)
    out.append((obs, infos))
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        if not env.agents:
            obs, infos = env.reset()
            out.append((obs, infos))
            continue
        step = env.step({a: int(rng.integers(5)) for a in env.agents})
        out.append((step, env.world.obstacle_pos.copy()))
    return out


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_same_seed_same_results():
    sc = _mixed()
    _assert_same(_run(FairNavEnv(sc), 5), _run(FairNavEnv(sc), 5))
    a, b = FairNavEnv(sc), FairNavEnv(sc)
    a.reset(seed=1)
    b.reset(seed=2)
    assert not np.array_equal(a.world.obstacle_pos, b.world.obstacle_pos)


def test_copy_mid_episode_continues_bit_for_bit():
    env = FairNavEnv(_mixed())
    env.reset(seed=4)
    for _ in range(5):
        env.step({a: 1 for a in env.agents})
    twin = copy.deepcopy(env)
    for _ in range(5):
        _assert_same(env.step({a: 3 for a in env.agents}), twin.step({a: 3 for a in twin.agents}))
    np.testing.assert_array_equal(env.world.obstacle_pos, twin.world.obstacle_pos)


def test_batched_env_agrees_with_the_single_envs():
    sc = _mixed()
    loop, batch = LoopVectorEnv(sc, 3, seed=2), make_vector_env(sc, 3, seed=2)
    assert type(batch) is VectorEnv
    obs_l, obs_b = loop.reset(), batch.reset()
    _assert_same(obs_b, obs_l)
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(60):
        actions = rng.integers(0, 5, (3, sc.n_agents))
        res_l, res_b = loop.step(actions), batch.step(actions)
        for name in ("reward", "active", "finished", "ended", "truncated"):
            np.testing.assert_array_equal(getattr(res_b, name), getattr(res_l, name))
        _assert_same(res_b.obs, res_l.obs)
        _assert_same(res_b.final_obs, res_l.final_obs)
        assert res_b.episode_metrics == res_l.episode_metrics
        episodes += len(res_l.episode_metrics)
    assert episodes > 0


def test_render_and_trajectory_draw_each_radius(tmp_path):
    pytest.importorskip("pygame")
    pytest.importorskip("matplotlib")
    from pymunk_fair.trajectory import TrajectoryRecorder, plot_trajectory

    env = FairNavEnv(_mixed(), render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    r = env._renderer
    assert frame.ndim == 3 and len(r._r_obstacle) == 3
    assert r._r_obstacle[0] == r._r_obstacle[1] < r._r_obstacle[2]
    recorder = TrajectoryRecorder()
    recorder.start(env)
    env.step(_noop(env))
    recorder.record(env)
    record = recorder.result()
    assert record.obstacle_radius == [0.05, 0.05, 0.08]
    plot_trajectory(record, tmp_path / "t.png", size_in=3.0, dpi=60)
    assert (tmp_path / "t.png").stat().st_size > 0
    env.close()

"""Env semantics: rewards (paper eq. 4), finishing, death masking, metrics, infos, state."""

import itertools

import numpy as np
import pytest

import pymunk_fair
from pymunk_fair import FORMATION_INFO_KEYS, INFO_KEYS
from pymunk_fair.fairness import fairness_index


def _fixed_env(agents, goals, obstacles=(), **extra):
    return pymunk_fair.parallel_env(
        "nav3",
        **{
            "agents.count": None, "agents.points": [list(p) for p in agents],
            "goals.count": None, "goals.points": [list(p) for p in goals],
            "obstacles.count": 0 if not obstacles else None,
            **({"obstacles.points": [list(p) for p in obstacles]} if obstacles else {}),
            **extra,
        },
    )


def _brute_fair(cost):
    best = None
    for perm in itertools.permutations(range(cost.shape[1]), cost.shape[0]):
        vec = sorted((cost[i, j] for i, j in enumerate(perm)), reverse=True)
        if best is None or vec < best[0]:
            best = (vec, perm)
    return np.array(best[1])


def test_reward_is_paper_equation_4():
    env = _fixed_env([(-0.6, 0.0), (0.0, 0.6), (0.5, -0.5)], [(0.6, 0.6), (-0.6, -0.6), (0.0, 0.0)])
    env.reset(seed=0)
    for _ in range(3):
        _, rewards, _, _, infos = env.step({"agent_0": 1, "agent_1": 4, "agent_2": 2})
        pos = env.world.agent_pos
        cost = np.linalg.norm(pos[:, None] - env.targets[None], axis=-1)
        fair = _brute_fair(cost)
        f = fairness_index(env.path_length, 1e-4)
        for i, a in enumerate(env.possible_agents):
            assert infos[a]["assigned_goal"] == fair[i]
            expected = -cost[i, fair[i]] + 1.0 * np.tanh(f - 5.0)
            assert rewards[a] == pytest.approx(expected, abs=1e-12)
        assert infos["agent_0"]["fairness"] == pytest.approx(f)


@pytest.mark.parametrize("variant, fr", [("OA", False), ("FA", False), ("RA", False)])
def test_variants_without_fairness_reward(variant, fr):
    env = _fixed_env([(-0.6, 0.0), (0.0, 0.6), (0.5, -0.5)], [(0.6, 0.6), (-0.6, -0.6), (0.0, 0.0)],
                     **{"reward.variant": variant})
    env.reset(seed=2)
    fixed = env.fixed_assignment
    _, rewards, _, _, infos = env.step({a: 0 for a in env.agents})
    pos = env.world.agent_pos
    cost = np.linalg.norm(pos[:, None] - env.targets[None], axis=-1)
    for i, a in enumerate(env.possible_agents):
        g = infos[a]["assigned_goal"]
        assert rewards[a] == pytest.approx(-cost[i, g], abs=1e-12)
    assigned = np.array([infos[a]["assigned_goal"] for a in env.possible_agents])
    if variant == "OA":
        best = min(itertools.permutations(range(3)), key=lambda p: sum(cost[i, p[i]] for i in range(3)))
        np.testing.assert_array_equal(assigned, best)
    elif variant == "RA":
        np.testing.assert_array_equal(assigned, fixed)  # drawn once at reset
        assert sorted(assigned.tolist()) == [0, 1, 2]


def test_goal_reward_once_then_frozen_and_zero():
    env = _fixed_env([(0.0, 0.0), (0.5, -0.5)], [(0.0, 0.01), (0.7, -0.7)])
    env.reset(seed=0)
    obs, rewards, term, trunc, infos = env.step({"agent_0": 0, "agent_1": 0})
    assert infos["agent_0"]["finished"] == 1 and infos["agent_0"]["held_goal"] == 0
    assert infos["agent_0"]["arrival_step"] == 1
    # -distance + R_fair + 30: the one-time goal reward.
    assert rewards["agent_0"] > 25
    assert not term["agent_0"]  # stays until the shared episode end (default)
    assert obs["agent_0"]["action_mask"].tolist() == [1, 0, 0, 0, 0]
    _, rewards, _, _, infos = env.step({"agent_0": 3, "agent_1": 0})
    assert rewards["agent_0"] == 0.0
    assert infos["agent_0"]["path_length"] == 0.0
    assert "agent_0" in env.agents


def test_collision_penalty_any_and_count():
    pts = [(0.0, 0.0), (0.1, 0.0), (-0.1, 0.0)]
    goals = [(0.8, 0.8), (-0.8, 0.8), (0.8, -0.8)]
    for mode, middle in (("any", 30.0), ("count", 60.0)):
        env = _fixed_env(pts, goals, **{"reward.collision_mode": mode, "reward.fairness_reward": False,
                                        "agents.min_spacing": 0.0})
        env.reset(seed=0)
        _, rewards, _, _, infos = env.step({a: 0 for a in env.agents})
        pos = env.world.agent_pos
        g = infos["agent_0"]["assigned_goal"]
        base = -np.linalg.norm(pos[0] - env.targets[g])
        assert infos["agent_0"]["collisions"] == 2
        assert rewards["agent_0"] == pytest.approx(base - middle, abs=1e-9)
        assert infos["agent_0"]["collisions_total"] == 2.0  # two pairs, each counted once


def test_obstacle_and_wall_collisions_are_counted():
    env = _fixed_env([(0.0, 0.0), (0.5, 0.5)], [(0.8, -0.8), (-0.8, 0.8)], obstacles=[(0.15, 0.0)],
                     **{"walls.segments": [{"start": [0.4, 0.595], "end": [0.6, 0.595]}]})
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: 0 for a in env.agents})
    assert infos["agent_0"]["collisions"] == 1  # obstacle closer than 2 x (r + r) = 0.2
    assert infos["agent_1"]["collisions"] == 1  # wall surface at 0.545: touching


def test_training_vs_evaluation_finishing():
    # agent_0 starts on goal 1, which the fair assignment gives to agent_1.
    agents = [(0.0, 0.0), (0.05, 0.3)]
    goals = [(-0.9, -0.9), (0.0, 0.02)]
    train = _fixed_env(agents, goals)
    train.reset(seed=0)
    _, _, _, _, infos = train.step({a: 0 for a in train.agents})
    assert infos["agent_0"]["assigned_goal"] == 0 and infos["agent_0"]["finished"] == 0
    evaluation = _fixed_env(agents, goals, **{"episode.finish_on": "any_free_goal",
                                             "reward.assignment": "none"})
    evaluation.reset(seed=0)
    _, _, _, _, infos = evaluation.step({a: 0 for a in evaluation.agents})
    assert infos["agent_0"]["finished"] == 1 and infos["agent_0"]["held_goal"] == 1
    # The goal is now held: agent_1 cannot finish on it too.
    for _ in range(5):
        if not evaluation.agents:
            break
        _, _, _, _, infos = evaluation.step({"agent_0": 0, "agent_1": 4})
    assert infos["agent_1"]["held_goal"] != 1


def test_two_agents_on_one_free_goal_the_closer_takes_it():
    # Smaller agents, so that both start within the goal's threshold without overlapping.
    env = _fixed_env([(0.0, 0.035), (0.0, -0.03)], [(0.0, 0.0), (0.9, 0.9)],
                     **{"episode.finish_on": "any_free_goal", "agents.radius": 0.03})
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: 0 for a in env.agents})
    assert infos["agent_1"]["held_goal"] == 0 and infos["agent_0"]["finished"] == 0


def test_episode_metrics_at_the_end():
    env = pymunk_fair.parallel_env("nav5")
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    while env.agents:
        _, _, term, trunc, infos = env.step({a: int(rng.integers(5)) for a in env.agents})
    info = infos["agent_0"]
    d = env.path_length
    assert info["total_distance"] == pytest.approx(d.sum())
    assert info["fairness"] == pytest.approx(d.mean() / (d.std() + 1e-4))
    assert info["path_length_max"] == pytest.approx(d.max())
    assert info["path_length_min"] == pytest.approx(d.min())
    assert info["success_rate"] == pytest.approx(env.finished.mean())
    if not env.finished.all():
        assert info["time_fraction"] == 1.0
        assert all(trunc.values())
    assert 0.2 <= info["jain_index"] <= 1.0 and 0.0 <= info["gini"] < 1.0


def test_all_finished_ends_the_episode_early_with_t_below_one():
    env = _fixed_env([(0.0, 0.0), (0.3, 0.3)], [(0.0, 0.01), (0.3, 0.32)])
    env.reset(seed=0)
    _, _, term, trunc, infos = env.step({a: 0 for a in env.agents})
    assert all(term.values()) and not any(trunc.values())
    assert env.agents == []
    assert infos["agent_0"]["time_fraction"] == pytest.approx(1 / 25)
    assert infos["agent_0"]["success_rate"] == 1.0


def test_remove_finished_option():
    env = _fixed_env([(0.0, 0.0), (0.5, -0.5)], [(0.0, 0.01), (0.7, -0.7)],
                     **{"episode.remove_finished": True})
    env.reset(seed=0)
    _, _, term, _, _ = env.step({a: 0 for a in env.agents})
    assert term["agent_0"] and not term["agent_1"]
    assert env.agents == ["agent_1"]
    obs, _, _, _, _ = env.step({"agent_1": 0})
    assert list(obs) == ["agent_1"]
    # The removed agent is still a frozen obstacle in the world.
    assert env.world.frozen[0]


@pytest.mark.parametrize(
    "name", ["nav3-walls", "nav5", "formation-circle", "formation-line", "formation-arrow",
             "formation-infinity"],
)
def test_info_keys_are_the_same_at_reset_and_every_step(name):
    env = pymunk_fair.parallel_env(name)
    formation = name.startswith("formation-")
    numeric = INFO_KEYS + (FORMATION_INFO_KEYS if formation else ())
    _, infos = env.reset(seed=0)
    keys = set(infos["agent_0"])
    assert set(INFO_KEYS) <= keys
    # S and T by shape test: in every formation info dict, in no navigation one.
    assert (set(FORMATION_INFO_KEYS) <= keys) == formation
    assert not set(FORMATION_INFO_KEYS) & keys or formation
    assert (set(FORMATION_INFO_KEYS) <= set(env.episode_metrics())) == formation
    steps = 0
    while env.agents:
        _, _, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
        steps += 1
        for info in infos.values():
            assert set(info) == keys
            for k in numeric:
                assert isinstance(info[k], (int, float)), k
            if formation:
                assert 0.0 <= info["shape_success"] <= 1.0
                assert 0.0 <= info["shape_time_fraction"] <= 1.0
    assert steps > 0


def test_formation_infos_carry_shape_success():
    env = pymunk_fair.parallel_env("formation-circle")
    _, infos = env.reset(seed=0)
    assert "shape_success" in infos["agent_0"]
    c = env.landmarks[0]
    r = np.linalg.norm(env.targets - c, axis=1)
    np.testing.assert_allclose(r, 0.5)  # the expected positions are the targets


def test_state_and_state_space():
    for name in ("nav3", "nav7-walls", "formation-line"):
        env = pymunk_fair.parallel_env(name)
        env.reset(seed=0)
        s = env.state()
        assert s.shape == env.state_space.shape and s.dtype == np.float32
        assert env.state_space.contains(s)
        np.testing.assert_array_equal(s[: 2 * env.n_agents], env.world.agent_pos.ravel().astype(np.float32))


def test_render_mode_is_checked():
    with pytest.raises(ValueError, match="render_mode 'video'"):
        pymunk_fair.parallel_env("nav3", render_mode="video")

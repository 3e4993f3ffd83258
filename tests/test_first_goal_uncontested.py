"""observation.first_goal: uncontested: slot 1 is the nearest free goal that no other active
agent the ego senses is nearer to, so agents that see each other stop chasing one goal."""

from __future__ import annotations

import numpy as np
import pytest

from pymunk_fair.env import FairNavEnv
from pymunk_fair.observation import UNCONTESTED_CANDIDATES
from pymunk_fair.scenario import ScenarioError, load_scenario
from pymunk_fair.vector import VectorEnv


def _placed(agents, goals, rule="uncontested", radius=1.0):
    return load_scenario(
        "nav3", agents={"count": len(agents), "points": agents},
        goals={"count": len(goals), "points": goals}, obstacles={"count": 0},
        observation={"first_goal": rule, "sensing_radius": radius})


def _first_slots(scenario):
    env = FairNavEnv(scenario)
    env.reset(seed=0)
    return env.obs_batch.goal_slots[:, 0].tolist(), env


def test_the_farther_of_two_agents_that_see_each_other_takes_the_next_goal():
    # Goal 0 at 0.5 is the nearest for both; agent 1 (0.2 away) is nearer than agent 0 (0.5).
    agents, goals = [[0.0, 0.0], [0.3, 0.0]], [[0.5, 0.0], [-0.6, 0.0]]
    assert _first_slots(_placed(agents, goals, "nearest_free"))[0] == [0, 0]
    slots, env = _first_slots(_placed(agents, goals))
    assert slots == [1, 0]
    # Slot 2 is the nearest remaining goal; every agent node shows its agent's slot-1 goal.
    assert env.obs_batch.goal_slots[0].tolist() == [1, 0]
    ego = env.obs_batch.ego[0]
    np.testing.assert_allclose(ego[4:6], [-0.6, 0.0], atol=1e-6)
    np.testing.assert_allclose(ego[7:9], [0.5, 0.0], atol=1e-6)


def test_an_agent_that_does_not_sense_its_rival_keeps_the_nearest_goal():
    # Sensing radius 0.25: agent 0 does not see agent 1 (0.3 away), so nothing contests goal 0.
    slots, _ = _first_slots(_placed([[0.0, 0.0], [0.3, 0.0]], [[0.5, 0.0], [-0.6, 0.0]],
                                    radius=0.25))
    assert slots == [0, 0]


def test_equal_distances_go_to_the_lower_agent_index():
    _, env = _first_slots(_placed([[-0.2, 0.0], [0.2, 0.0]], [[0.0, 0.5], [0.0, -0.8]]))
    builder = env._core.builder
    # An exact tie, given directly: agents 0.4 apart, both 0.5 from goal 0; goal 1 is 0.9
    # from agent 0 and 0.8 from agent 1.
    dist = np.array([[[0.0, 0.4], [0.4, 0.0]]])
    dist_at = np.array([[[0.5, 0.9], [0.5, 0.8]]])
    held = np.array([[-1, -1]])
    assert builder._uncontested_targets(dist, dist_at, held, None).tolist() == [[0, 1]]
    # A finished agent keeps its goal and contests nothing.
    assert builder._uncontested_targets(dist, dist_at, np.array([[1, -1]]),
                                        np.array([[False, True]])).tolist() == [[1, 0]]


def test_when_every_candidate_is_contested_the_nearest_free_goal_stays():
    # Agent 0 at the centre; a ring of nearer agents next to each of its candidate goals.
    k = UNCONTESTED_CANDIDATES
    angles = np.linspace(0, 2 * np.pi, k, endpoint=False)
    goals = [[0.6 * np.cos(a), 0.6 * np.sin(a)] for a in angles]
    rivals = [[0.45 * np.cos(a), 0.45 * np.sin(a)] for a in angles]
    extra_goals = [[0.9, 0.9], [-0.9, 0.9], [0.9, -0.9], [-0.9, -0.9]]
    agents = [[0.0, 0.0]] + rivals
    slots, env = _first_slots(_placed(agents, goals + extra_goals[: len(agents) - len(goals)]))
    d0 = np.linalg.norm(env._core.builder.targets[0] - np.array([0.0, 0.0]), axis=1)
    assert slots[0] == int(np.argsort(d0, kind="stable")[0])


def _check_rule(env: VectorEnv) -> int:
    """Property check of every agent's slot 1 in the vector env's current state; returns how
    many active agents were sent past their nearest free goal."""
    core = env.core
    radius = env.scenario.observation.sensing_radius
    moved = 0
    firsts = core.observe().goal_slots[:, :, 0]  # the state's observation, built again
    for k in range(env.num_envs):
        held, pos = core.held[k], core.pos[k]
        targets = core.builder.targets[k]
        d = np.linalg.norm(pos[:, None] - targets[None], axis=2)
        free = np.ones(len(targets), bool)
        free[held[held >= 0]] = False
        first = firsts[k]
        for i in range(env.n_agents):
            if held[i] >= 0:
                assert first[i] == held[i]
                continue
            assert free[first[i]]
            sensed = [j for j in range(env.n_agents) if j != i and held[j] < 0
                      and np.linalg.norm(pos[i] - pos[j]) < radius]

            def contested(g, i=i, sensed=sensed, d=d):
                return any(d[j, g] < d[i, g] or (d[j, g] == d[i, g] and j < i) for j in sensed)

            order = [g for g in np.argsort(np.where(free, d[i], np.inf), kind="stable")
                     if free[g]][:UNCONTESTED_CANDIDATES]
            open_ = [g for g in order if not contested(g)]
            assert first[i] == (open_[0] if open_ else order[0])
            moved += first[i] != order[0]
    return moved


def test_the_rule_holds_in_every_state_of_seeded_crowded_episodes():
    sc = load_scenario("nav10", observation__first_goal="uncontested")
    env = VectorEnv(sc, 3, seed=11)
    env.reset()
    rng = np.random.default_rng(0)
    moved = _check_rule(env)
    for _ in range(20):
        env.step(rng.integers(0, 5, (3, sc.n_agents)))
        moved += _check_rule(env)
    assert moved > 0  # crowded: the rule did send agents past their nearest free goal


def test_uncontested_is_deterministic_and_the_vector_env_equals_single_envs():
    sc = load_scenario("nav10", observation__first_goal="uncontested")
    vec = VectorEnv(sc, 2, seed=5)
    obs = vec.reset()
    for k in range(2):
        single = FairNavEnv(sc)
        s_obs, _ = single.reset(seed=5 + 1000 * k)
        for a, name in enumerate(single.agents):
            np.testing.assert_array_equal(s_obs[name]["ego"], obs["ego"][k, a])


def test_uncontested_with_limited_communication_is_refused_in_one_line():
    with pytest.raises(ScenarioError) as err:
        load_scenario("nav3", observation={"first_goal": "uncontested",
                                           "communication": {"range": 0.5}})
    text = str(err.value)
    assert "observation.first_goal" in text and "communication" in text and "\n" not in text
    with pytest.raises(ScenarioError):
        load_scenario("nav3", observation={"first_goal": "uncontested",
                                           "communication": {"delay_steps": 2}})

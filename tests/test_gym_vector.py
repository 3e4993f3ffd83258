"""The Gymnasium vector env (pymunk_fair.gym_vector): its spaces hold what it returns, its
rewards, flags, final observations and resets are the package vector env's, step by step and
past the end of episodes, ``gymnasium.make_vec`` builds it, bad input is one line, and one
seed gives one result."""

from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import pymunk_fair
from pymunk_fair.gym_vector import AGENT_INFO_KEYS, GymVectorEnv, make_gym_vector_env
from pymunk_fair.registry import env_id
from pymunk_fair.vector import OBS_KEYS, SubprocVectorEnv, make_vector_env

ROOT = Path(__file__).resolve().parents[1]
#: Goals reached from far away and short episodes: within 30 steps of random actions some
#: teams finish (terminated) and some run out of time (truncated).
QUICK = {"goals__threshold": 0.8, "episode__length": 12}


def _actions(rng: np.random.Generator, envs: GymVectorEnv) -> np.ndarray:
    return rng.integers(0, 5, size=(envs.num_envs, envs.n_agents))


def test_spaces_are_the_team_observation_and_hold_every_observation():
    envs = make_gym_vector_env("nav3", 3, seed=1)
    n = envs.n_agents
    # One agent's space of the PettingZoo env, stacked over the team's N agents.
    agent_space = pymunk_fair.parallel_env("nav3").observation_space("agent_0")
    assert envs.single_observation_space == batch_space(agent_space, n)
    assert envs.observation_space == batch_space(envs.single_observation_space, 3)
    assert set(envs.single_observation_space.spaces) == set(OBS_KEYS)
    for key, space in envs.single_observation_space.spaces.items():
        assert isinstance(space, gymnasium.spaces.Box), key
        assert space.shape[0] == n, key
    assert envs.single_action_space == gymnasium.spaces.MultiDiscrete([5] * n)
    assert envs.action_space == batch_space(envs.single_action_space, 3)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP

    obs, infos = envs.reset()
    assert infos == {}
    rng = np.random.default_rng(0)
    seen_final = False
    for _ in range(27):  # past the end of the first episodes (length 25)
        for key, space in envs.observation_space.spaces.items():
            assert obs[key].shape == space.shape and obs[key].dtype == space.dtype, key
        assert envs.observation_space.contains(obs)
        obs, reward, terminated, truncated, infos = envs.step(_actions(rng, envs))
        assert reward.shape == (3,) and reward.dtype == np.float64
        for flag in (terminated, truncated):
            assert flag.shape == (3,) and flag.dtype == np.bool_
        assert infos["agent_rewards"].shape == (3, n)
        assert infos["agent_rewards"].dtype == np.float32
        if "final_obs" in infos:
            seen_final = True
            for k in np.flatnonzero(infos["_final_obs"]):
                assert envs.single_observation_space.contains(infos["final_obs"][k])
    assert seen_final
    envs.close()
    assert envs.closed


@pytest.mark.parametrize("reward", ["sum", "mean"])
def test_every_step_is_the_package_vector_envs(reward):
    """Rewards, flags, observations, final observations and metrics equal those of the
    package's vector env (another instance, same seed and actions) over 30 steps, through
    episodes that end by termination and by truncation; the team reward is the sum or mean
    of its agents' rewards."""
    envs = make_gym_vector_env("nav2-open", 4, seed=3, reward=reward, **QUICK)
    ref = make_vector_env("nav2-open", 4, seed=3, **QUICK)
    obs, _ = envs.reset()
    ref_obs = ref.reset()
    rng = np.random.default_rng(5)
    counts = {"terminated": 0, "truncated": 0}
    for _ in range(30):
        for key in OBS_KEYS:
            np.testing.assert_array_equal(obs[key], ref_obs[key])
        actions = _actions(rng, envs)
        obs, team, terminated, truncated, infos = envs.step(actions)
        res = ref.step(actions)
        ref_obs = res.obs
        per_agent = res.reward.astype(np.float64)
        expected = per_agent.sum(axis=1) if reward == "sum" else per_agent.sum(axis=1) / 2
        np.testing.assert_array_equal(team, expected)
        np.testing.assert_array_equal(infos["agent_rewards"], res.reward)
        np.testing.assert_array_equal(infos["agent_active"], res.active)
        np.testing.assert_array_equal(infos["agent_finished"], res.finished)
        for key in AGENT_INFO_KEYS:
            assert infos[f"_{key}"].all()
        # terminated: every agent finished; truncated: the time limit with one unfinished.
        np.testing.assert_array_equal(terminated, res.ended & ~res.truncated)
        np.testing.assert_array_equal(truncated, res.truncated)
        assert not (terminated & truncated).any()
        ended = np.flatnonzero(terminated | truncated)
        counts["terminated"] += int(terminated.sum())
        counts["truncated"] += int(truncated.sum())
        if not ended.size:
            assert "final_obs" not in infos and "final_info" not in infos
            continue
        np.testing.assert_array_equal(infos["_final_obs"], terminated | truncated)
        np.testing.assert_array_equal(infos["_final_info"], terminated | truncated)
        for j, k in enumerate(ended):
            for key in OBS_KEYS:
                np.testing.assert_array_equal(infos["final_obs"][k][key], res.final_obs[key][j])
            for key, value in res.episode_metrics[j].items():
                assert infos["final_info"][key][k] == value and infos["final_info"][f"_{key}"][k]
            assert envs.envs.step_count[k] == 0  # the next episode's first observation
        assert all(infos["final_obs"][k] is None for k in np.flatnonzero(~(terminated | truncated)))
    assert counts["terminated"] > 0 and counts["truncated"] > 0, counts


def test_a_team_reward_is_the_sum_of_the_pettingzoo_envs_rewards():
    """Sub-env k plays what a PettingZoo env reset with seed + 1000 k plays: its team reward
    is the sum of that env's per-agent rewards, until the episode ends."""
    envs = make_gym_vector_env("nav3-walls", 2, seed=4)
    single = pymunk_fair.parallel_env("nav3-walls")
    single.reset(seed=4 + 1000)
    envs.reset()
    rng = np.random.default_rng(2)
    for _ in range(envs.scenario.episode.length):
        actions = _actions(rng, envs)
        _, team, terminated, truncated, _ = envs.step(actions)
        act = {a: int(actions[1, i]) if not single.finished[i] else 0
               for i, a in enumerate(single.possible_agents)}
        _, rewards, terms, truncs, _ = single.step(act)
        assert team[1] == pytest.approx(sum(rewards.values()), rel=1e-6, abs=1e-6)
        assert terminated[1] == all(terms.values()) and truncated[1] == any(truncs.values())
        if terminated[1] or truncated[1]:
            break
    assert terminated[1] or truncated[1]


def test_make_vec_builds_it_for_every_bundled_id_and_a_yaml_path():
    ids = pymunk_fair.register_gymnasium_envs()  # a second call changes nothing
    assert ids == [env_id(n) for n in pymunk_fair.bundled_scenarios()]
    for key in ids:
        assert gymnasium.spec(key).vector_entry_point == "pymunk_fair.gym_vector:make_gym_vector_env"
    envs = gymnasium.make_vec("pymunk_fair/nav3-v0", num_envs=8,
                              vectorization_mode="vector_entry_point")
    assert isinstance(envs, GymVectorEnv) and envs.num_envs == 8 and envs.n_agents == 3
    assert envs.spec.id == "pymunk_fair/nav3-v0"
    obs, _ = envs.reset(seed=0)
    ref = make_vector_env("nav3", 8, seed=0).reset()
    assert data_equivalence(obs, ref, exact=True)
    # Without a mode, make_vec takes the vector entry point; kwargs reach the scenario.
    path = ROOT / "scenarios" / "nav3-walls.yaml"
    custom = gymnasium.make_vec("pymunk_fair/nav3-v0", num_envs=2, scenario=str(path),
                                reward="mean", max_episode_steps=7, seed=9, reward__variant="OA")
    assert isinstance(custom, GymVectorEnv) and custom.reward_mode == "mean"
    assert custom.scenario.name == "nav3-walls" and custom.scenario.reward.variant_name == "OA"
    assert custom.scenario.episode.length == 7 and custom.envs.seed == 9
    # There is no single-env entry point, so Gymnasium refuses its own vectorisers.
    with pytest.raises(gymnasium.error.Error, match="doesn't have an entry point"):
        gymnasium.make_vec("pymunk_fair/nav3-v0", num_envs=2, vectorization_mode="sync")


@pytest.mark.parametrize(
    "actions, fault",
    [
        ([[0, 1], [2, 5]], "actions[1, 1]: 5 is out of range 0..4 (env 1, agent_1)"),
        ([[0, 1], [2, -1]], "actions[1, 1]: -1 is out of range"),
        ([[0, 1.0], [2, 3]], "actions[0, 1]: 1.0 (float) is not an int"),
        ([[0, True], [2, 3]], "actions[0, 1]: True (bool) is not an int"),
        ([[0, "1"], [2, 3]], "actions[0, 1]: '1' (str) is not an int"),
        (np.zeros((2, 3), dtype=np.int64), "actions: shape (2, 3), expected (2, 2)"),
        (np.zeros(4, dtype=np.int64), "actions: shape (4,), expected (2, 2)"),
        (np.zeros((2, 2)), "actions: expected integers 0..4, got dtype float64"),
    ],
)
def test_bad_actions_are_one_line_errors_and_step_nothing(actions, fault):
    envs = make_gym_vector_env("nav2-open", 2, seed=0)
    envs.reset()
    envs.step(np.zeros((2, 2), dtype=np.int64))
    before = envs.envs.pos.copy()
    with pytest.raises(ValueError) as err:
        envs.step(actions)
    assert str(err.value).startswith(fault) and "\n" not in str(err.value)
    np.testing.assert_array_equal(envs.envs.pos, before)
    assert (envs.envs.step_count == 1).all()


@pytest.mark.parametrize(
    "make, error, fault",
    [
        (lambda: make_gym_vector_env("nav2-open", 2, reward="max"), ValueError,
         "reward: expected one of 'sum', 'mean', got 'max'"),
        (lambda: GymVectorEnv(make_vector_env("nav2-open", 2), reward=None), ValueError,
         "reward: expected one of"),
        (lambda: make_gym_vector_env("nav2-open", 0), ValueError, "num_envs: expected at least 1"),
        (lambda: make_gym_vector_env("nav2-open", 2, agents__action="continuous"), ValueError,
         "agents.action: the vector env takes discrete actions"),
        (lambda: GymVectorEnv(pymunk_fair.parallel_env("nav2-open")), TypeError,
         "GymVectorEnv: envs must be a pymunk_fair.vector.VectorEnv (in-process), got FairNavEnv"),
        (lambda: make_gym_vector_env("nav2-open", 2).step(np.zeros((2, 2), np.int64)),
         gymnasium.error.ResetNeeded, "GymVectorEnv.step: call reset() first"),
        (lambda: make_gym_vector_env("nav2-open", 2).reset(seed=[1, 2]), TypeError,
         "seed: expected an int (sub-env k gets seed + 1000 k) or None, got list"),
        (lambda: make_gym_vector_env("nav2-open", 2).reset(options={"x": 1}), ValueError,
         "options: GymVectorEnv.reset takes no options"),
        (lambda: make_gym_vector_env("nav2-open", 2).render(), NotImplementedError,
         "GymVectorEnv does not render"),
    ],
)
def test_bad_arguments_are_one_line_errors(make, error, fault):
    with pytest.raises(error) as err:
        make()
    assert str(err.value).startswith(fault) and "\n" not in str(err.value), str(err.value)


def test_a_subprocess_vector_env_is_refused_in_one_line():
    sub = SubprocVectorEnv.__new__(SubprocVectorEnv)  # no processes: only its type matters
    with pytest.raises(TypeError, match=r"^GymVectorEnv: envs must be .*got SubprocVectorEnv;"):
        GymVectorEnv(sub)


def _rollout(envs: GymVectorEnv, seed: int | None, steps: int) -> list:
    out = [envs.reset(seed=seed)]
    rng = np.random.default_rng(1)
    out += [envs.step(_actions(rng, envs)) for _ in range(steps)]
    return out


def test_one_seed_gives_one_result_and_resets_follow_the_package():
    a = make_gym_vector_env("nav2-open", 3, seed=11, **QUICK)
    b = make_gym_vector_env("nav2-open", 3, seed=0, **QUICK)
    first = _rollout(a, None, 15)  # the first reset: the seed it was made with
    assert data_equivalence(first, _rollout(b, 11, 15), exact=True)
    assert data_equivalence(first, _rollout(a, 11, 15), exact=True)  # reseeded: replays
    assert not data_equivalence(first, _rollout(b, 12, 15), exact=True)
    # A reset without a seed continues every stream: it draws the episodes an automatic
    # reset of the package's vector env would draw next.
    a.reset(seed=11)
    obs, _ = a.reset()
    ref = make_vector_env("nav2-open", 3, seed=11, **QUICK)
    ref.reset()
    for _ in range(QUICK["episode__length"]):
        res = ref.step(np.zeros((3, 2), dtype=np.int64))
    assert res.ended.all()
    assert data_equivalence(obs, res.obs, exact=True)
    assert not data_equivalence(obs, ref.reset(), exact=True)

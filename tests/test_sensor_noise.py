"""observation.noise: Gaussian sensor noise on the observations, seeded from the env's generator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_batched import _assert_same_run

from pymunk_fair.env import FairNavEnv
from pymunk_fair.scenario import ScenarioError, load_scenario, scenario_from_data
from pymunk_fair.vector import VectorEnv

PARTS = ("ego_position", "ego_velocity", "relative_position", "relative_velocity")
KEYS = ("ego", "nodes", "node_mask", "edge_index", "edge_attr", "edge_mask", "action_mask")


def _noisy(**std: float):
    return load_scenario("nav3", observation__noise=std)


def _run(scenario, steps: int = 30, seed: int = 3):
    """Observations, rewards and positions of a seeded episode with fixed actions."""
    env = FairNavEnv(scenario)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = [(obs, {}, env.world.agent_pos.copy())]
    for _ in range(steps):
        if not env.agents:
            break
        actions = {a: int(rng.integers(0, 5)) for a in env.agents}
        obs, rew, *_ = env.step(actions)
        out.append((obs, rew, env.world.agent_pos.copy()))
    return out


def _same_obs(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        for key in a[name]:
            np.testing.assert_array_equal(a[name][key], b[name][key], err_msg=f"{name} {key}")


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("part", PARTS)
@pytest.mark.parametrize("value, says", [
    (-0.1, "greater than or equal to 0"), (math.nan, "finite"), (math.inf, "finite"),
    ("a", "valid number"),
])
def test_bad_std_is_one_line_naming_the_field(part, value, says):
    with pytest.raises(ScenarioError) as err:
        scenario_from_data({"observation": {"noise": {part: value}}})
    message = str(err.value)
    assert "\n" not in message
    assert f"observation.noise.{part}:" in message and says in message


def test_unknown_noise_key_is_refused_with_the_known_ones():
    with pytest.raises(ScenarioError) as err:
        scenario_from_data({"observation": {"noise": {"ego_pos": 0.1}}})
    message = str(err.value)
    assert "\n" not in message and "observation.noise.ego_pos: unknown key" in message
    assert all(p in message for p in PARTS)


def test_default_is_off():
    noise = load_scenario("nav3").observation.noise
    assert not noise.active and all(getattr(noise, p) == 0.0 for p in PARTS)


# ------------------------------------------------------------------------------ off = none
@pytest.mark.parametrize("scenario", ["nav3", "nav3-walls", "formation-circle"])
def test_zero_noise_equals_no_block_bit_for_bit(scenario):
    plain = load_scenario(scenario)
    zero = load_scenario(scenario, observation__noise={p: 0.0 for p in PARTS})
    a, b = _run(plain), _run(zero)
    assert len(a) == len(b)
    for (oa, ra, pa), (ob, rb, pb) in zip(a, b, strict=True):
        _same_obs(oa, ob)
        assert ra == rb
        np.testing.assert_array_equal(pa, pb)


def test_zero_noise_draws_nothing_from_the_generator():
    env = FairNavEnv(_noisy())
    env.reset(seed=1)
    before = env._rng.bit_generator.state
    env.step({a: 0 for a in env.agents})
    assert env._rng.bit_generator.state == before


# ------------------------------------------------------------------------------ determinism
def test_same_seed_same_noisy_observations():
    sc = _noisy(ego_position=0.05, ego_velocity=0.05, relative_position=0.05,
                relative_velocity=0.05)
    a, b = _run(sc), _run(sc)
    for (oa, ra, _), (ob, rb, _) in zip(a, b, strict=True):
        _same_obs(oa, ob)
        assert ra == rb
    c = _run(sc, seed=4)
    assert not np.array_equal(a[0][0]["agent_0"]["ego"], c[0][0]["agent_0"]["ego"])


def test_noise_leaves_rewards_physics_and_metrics_true():
    sc = _noisy(ego_position=0.3, ego_velocity=0.3, relative_position=0.3, relative_velocity=0.3)
    clean, noisy = _run(load_scenario("nav3")), _run(sc)
    assert len(clean) == len(noisy)
    for (_, ra, pa), (_, rb, pb) in zip(clean, noisy, strict=True):
        assert ra == rb
        np.testing.assert_array_equal(pa, pb)


# ------------------------------------------------------------------------------ which parts
# part -> (key, index) it changes: ego columns or node columns of the non-ego rows.
CHANGES = {
    "ego_position": ("ego", slice(0, 2)),
    "ego_velocity": ("ego", slice(2, 4)),
    "relative_position": ("nodes", slice(0, 2)),
    "relative_velocity": ("nodes", slice(2, 4)),
}


@pytest.mark.parametrize("part", PARTS)
def test_each_part_changes_only_its_entries(part):
    # A clean env and a noisy one with the same seed: the noise is drawn after everything
    # else, so the state (and the clean part of every observation) is the same.
    clean, noisy = _run(load_scenario("nav3-walls")), _run(_noisy_walls(part))
    key, cols = CHANGES[part]
    changed = False
    for (oa, _, _), (ob, _, _) in zip(clean, noisy, strict=True):
        for name in oa:
            for k in KEYS:
                a, b = oa[name][k], ob[name][k]
                if k != key:
                    np.testing.assert_array_equal(a, b, err_msg=k)
                    continue
                if key == "ego":
                    rest = np.ones(a.shape[-1], dtype=bool)
                    rest[cols] = False
                    np.testing.assert_array_equal(a[rest], b[rest])
                    changed |= not np.array_equal(a[cols], b[cols])
                else:
                    rest = np.ones(a.shape[-1], dtype=bool)
                    rest[cols] = False
                    np.testing.assert_array_equal(a[:, rest], b[:, rest])
                    np.testing.assert_array_equal(a[0], b[0])  # the ego node stays 0
                    pad = oa[name]["node_mask"] == 0
                    np.testing.assert_array_equal(b[pad], 0.0)  # padding stays 0
                    changed |= not np.array_equal(a[:, cols], b[:, cols])
    assert changed


def _noisy_walls(part: str):
    return load_scenario("nav3-walls", observation__noise={part: 0.1})


# ------------------------------------------------------------------------------ statistics
@pytest.mark.parametrize("part", PARTS)
def test_empirical_std_matches_the_requested_std(part):
    std = 0.2
    clean_env, noisy_env = FairNavEnv(load_scenario("nav3")), FairNavEnv(_noisy(**{part: std}))
    key, cols = CHANGES[part]
    diffs = []
    for seed in range(60):
        a = clean_env.reset(seed=seed)[0]
        b = noisy_env.reset(seed=seed)[0]
        for name in a:
            if key == "ego":
                diffs.append((b[name]["ego"][cols] - a[name]["ego"][cols]).astype(np.float64))
            else:
                real = a[name]["node_mask"][1:] == 1
                d = b[name]["nodes"][1:, cols] - a[name]["nodes"][1:, cols]
                diffs.append(d[real].ravel().astype(np.float64))
    d = np.concatenate([x.ravel() for x in diffs])
    assert d.size >= 300
    assert abs(d.mean()) < 4 * std / math.sqrt(d.size)
    assert d.std() == pytest.approx(std, rel=0.1)


# ------------------------------------------------------------------------------ vector env
ALL_ON = {p: 0.07 for p in PARTS}


@pytest.mark.parametrize("num_envs", [1, 3])
def test_vector_env_equals_the_single_envs_with_noise_on(num_envs):
    assert _assert_same_run("nav3", steps=60, num_envs=num_envs, observation__noise=ALL_ON) > 0


def test_vector_env_noise_is_per_env_generator():
    sc = load_scenario("nav3", observation__noise=ALL_ON)
    obs = VectorEnv(sc, 2, seed=5).reset()
    single = FairNavEnv(sc)
    for k in range(2):
        o, _ = single.reset(seed=5 + 1000 * k)
        np.testing.assert_array_equal(obs["ego"][k], np.stack([o[a]["ego"] for a in o]))


def test_a_copy_mid_episode_continues_with_the_same_noise():
    import copy

    env = FairNavEnv(load_scenario("nav3", observation__noise=ALL_ON))
    env.reset(seed=2)
    for _ in range(3):
        env.step({a: 1 for a in env.agents})
    twin = copy.deepcopy(env)
    for _ in range(3):
        oa, ra, *_ = env.step({a: 3 for a in env.agents})
        ob, rb, *_ = twin.step({a: 3 for a in twin.agents})
        _same_obs(oa, ob)
        assert ra == rb
    _same_obs(env.reset()[0], twin.reset()[0])  # the generators continue alike


def test_dotted_override_and_spaces_hold_noisy_observations():
    sc = load_scenario("nav3", **{"observation.noise.ego_velocity": 0.5,
                                  "observation.noise.relative_position": 0.5})
    assert sc.observation.noise.ego_velocity == 0.5 and sc.observation.noise.active
    env = FairNavEnv(sc)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        assert all(env.observation_space(a).contains(obs[a]) for a in obs)
        obs, *_ = env.step({a: 1 for a in env.agents})

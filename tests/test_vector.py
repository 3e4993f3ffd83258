"""The vector env: the same trajectories as single envs, auto-reset, final observations, one
declared interface for the in-process and the subprocess env, the scenario resolved once."""

import sys
from dataclasses import fields

import numpy as np
import pytest
from loop_vector_env import LoopVectorEnv

import pymunk_fair
from pymunk_fair import scenario as scenario_mod
from pymunk_fair.observation import GraphSizes
from pymunk_fair.scenario import load_scenario
from pymunk_fair.vector import (
    OBS_KEYS,
    SubprocVectorEnv,
    VectorEnv,
    VectorEnvironment,
    VectorStep,
    make_vector_env,
)


def test_vector_matches_single_envs():
    vec = make_vector_env("nav3-walls", num_envs=3, seed=5)
    obs = vec.reset()
    singles = [pymunk_fair.parallel_env("nav3-walls") for _ in range(3)]
    single_obs = [e.reset(seed=5 + 1000 * k)[0] for k, e in enumerate(singles)]
    rng = np.random.default_rng(0)
    for _ in range(60):
        for k, e in enumerate(singles):
            for i, a in enumerate(e.possible_agents):
                if a in single_obs[k]:
                    np.testing.assert_array_equal(obs["ego"][k, i], single_obs[k][a]["ego"])
                    np.testing.assert_array_equal(obs["nodes"][k, i], single_obs[k][a]["nodes"])
        actions = rng.integers(0, 5, size=(3, 3))
        res = vec.step(actions)
        for k, e in enumerate(singles):
            names = e.possible_agents
            act = {a: int(actions[k, i]) if not e.finished[i] else 0 for i, a in enumerate(names)}
            o, r, *_ = e.step(act)
            for i, a in enumerate(names):
                assert res.reward[k, i] == pytest.approx(r[a])
            if not e.agents:
                assert res.ended[k]
                np.testing.assert_array_equal(res.final_obs["ego"][list(np.flatnonzero(res.ended)).index(k)],
                                              np.stack([o[a]["ego"] for a in names]))
                o, _ = e.reset()
            single_obs[k] = o
        obs = res.obs
    assert set(obs) == set(OBS_KEYS)


def test_auto_reset_and_metrics():
    vec = make_vector_env("nav3", num_envs=4, seed=0)
    vec.reset()
    ended = 0
    for _ in range(25):
        res = vec.step(np.zeros((4, 3), dtype=np.int64))
        ended += int(res.ended.sum())
        assert len(res.episode_metrics) == int(res.ended.sum())
    assert ended == 4  # every env hit the 25-step limit once
    assert res.truncated.all()
    assert res.episode_metrics[0]["time_fraction"] == 1.0
    assert (vec.step_count == 0).all()  # every env started its next episode


def test_bad_actions_shape_and_counts():
    vec = make_vector_env("nav3", num_envs=2)
    vec.reset()
    with pytest.raises(ValueError, match=r"actions: shape \(3, 3\), expected \(2, 3\)"):
        vec.step(np.zeros((3, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="^num_envs: expected at least 1, got 0$"):
        make_vector_env("nav3", num_envs=0)
    with pytest.raises(ValueError, match=r"^workers: expected 1..num_envs \(2\), got 3$"):
        make_vector_env("nav3", num_envs=2, workers=3)


def test_the_env_classes_take_a_resolved_scenario_only():
    for cls in (VectorEnv, SubprocVectorEnv):
        with pytest.raises(TypeError, match=rf"^{cls.__name__}: scenario must be a resolved "
                           r"Scenario, got str 'nav3'; make_vector_env"):
            cls("nav3", 2)


def _check_contract(env, num_envs: int) -> None:
    """``env`` satisfies VectorEnvironment, and its attributes and one step have the shapes
    and dtypes the contract states."""
    assert isinstance(env, VectorEnvironment)
    n = env.n_agents
    assert env.num_envs == num_envs and n == env.scenario.n_agents
    assert isinstance(env.sizes, GraphSizes) and isinstance(env.placement_retries, int)
    obs = env.reset()
    assert tuple(obs) == OBS_KEYS
    assert all(v.shape[:2] == (num_envs, n) for v in obs.values())
    res = env.step(np.zeros((num_envs, n), dtype=np.int64))
    assert isinstance(res, VectorStep)
    for name, shape in (("reward", (num_envs, n)), ("active", (num_envs, n)),
                        ("finished", (num_envs, n)), ("ended", (num_envs,)),
                        ("truncated", (num_envs,))):
        value = getattr(res, name)
        assert value.shape == shape, name
        assert value.dtype == (np.float32 if name == "reward" else np.bool_), name
    assert res.final_obs == {} and res.episode_metrics == []


def test_both_vector_envs_satisfy_the_protocol_and_agree():
    local = make_vector_env("nav3", num_envs=5, seed=2)
    remote = make_vector_env("nav3", num_envs=5, seed=2, workers=2)
    try:
        assert type(local) is VectorEnv and type(remote) is SubprocVectorEnv
        assert not isinstance(object(), VectorEnvironment)  # the check has teeth
        for env in (local, remote, LoopVectorEnv("nav3", 5, seed=2)):
            _check_contract(env, 5)
        assert remote.sizes == local.sizes and remote.scenario == local.scenario
        a, b = local.reset(), remote.reset()
        rng = np.random.default_rng(0)
        for _ in range(30):
            for k in a:
                np.testing.assert_array_equal(a[k], b[k])
            act = rng.integers(0, 5, size=(5, 3))
            ra, rb = local.step(act), remote.step(act)
            for f in fields(VectorStep):
                if f.name not in ("obs", "final_obs", "episode_metrics"):
                    np.testing.assert_array_equal(getattr(ra, f.name), getattr(rb, f.name))
            assert ra.final_obs.keys() == rb.final_obs.keys()
            for k in ra.final_obs:
                np.testing.assert_array_equal(ra.final_obs[k], rb.final_obs[k])
            assert ra.episode_metrics == rb.episode_metrics
            a, b = ra.obs, rb.obs
        assert remote.placement_retries == local.placement_retries
    finally:
        remote.close()


def test_the_scenario_is_loaded_once(monkeypatch):
    """make_vector_env resolves the scenario once and hands the Scenario down: no env, world
    or single env on the way loads it again (every module's load_scenario is counted)."""
    calls = []
    original = scenario_mod.load_scenario

    def counted(*args, **kwargs):
        calls.append(args[0])
        return original(*args, **kwargs)

    for name, module in list(sys.modules.items()):
        if name.split(".")[0] in ("pymunk_fair", "agents") and \
                getattr(module, "load_scenario", None) is original:
            monkeypatch.setattr(module, "load_scenario", counted)
    envs = make_vector_env("nav3", 4, seed=0, reward__variant="FA")
    envs.reset()
    envs.step(np.zeros((4, 3), dtype=np.int64))
    assert calls == ["nav3"]
    sc = load_scenario("formation-circle")
    calls.clear()
    make_vector_env(sc, 1).reset()
    assert calls == [sc]  # handed through as it is


def test_make_vector_env_applies_overrides():
    envs = make_vector_env("nav3", 2, **{"agents.count": 4, "goals.count": 4})
    assert envs.n_agents == 4 and envs.reset()["ego"].shape[:2] == (2, 4)

"""VectorEnv: the same trajectories as single envs, auto-reset, final observations."""

import numpy as np
import pytest

import pymunk_fair
from pymunk_fair.vector import OBS_KEYS, VectorEnv


def test_vector_matches_single_envs():
    vec = VectorEnv("nav3-walls", num_envs=3, seed=5)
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
    vec = VectorEnv("nav3", num_envs=4, seed=0)
    vec.reset()
    ended = 0
    for _ in range(25):
        res = vec.step(np.zeros((4, 3), dtype=np.int64))
        ended += int(res.ended.sum())
        assert len(res.episode_metrics) == int(res.ended.sum())
    assert ended == 4  # every env hit the 25-step limit once
    assert res.truncated.all()
    assert res.episode_metrics[0]["time_fraction"] == 1.0
    assert all(e.step_count == 0 for e in vec.envs)


def test_bad_actions_shape():
    vec = VectorEnv("nav3", num_envs=2)
    vec.reset()
    with pytest.raises(ValueError, match=r"actions: shape \(3, 3\), expected \(2, 3\)"):
        vec.step(np.zeros((3, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="num_envs"):
        VectorEnv("nav3", num_envs=0)


def test_subprocess_workers_give_the_same_results():
    from pymunk_fair.vector import SubprocVectorEnv

    local = VectorEnv("nav3", num_envs=5, seed=2)
    remote = SubprocVectorEnv("nav3", num_envs=5, seed=2, workers=2)
    try:
        a, b = local.reset(), remote.reset()
        rng = np.random.default_rng(0)
        for _ in range(30):
            for k in a:
                np.testing.assert_array_equal(a[k], b[k])
            act = rng.integers(0, 5, size=(5, 3))
            ra, rb = local.step(act), remote.step(act)
            np.testing.assert_array_equal(ra.reward, rb.reward)
            np.testing.assert_array_equal(ra.ended, rb.ended)
            assert ra.episode_metrics == rb.episode_metrics
            a, b = ra.obs, rb.obs
    finally:
        remote.close()

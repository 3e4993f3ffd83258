"""Copies of an env (pickle, copy, cloudpickle) continue bit for bit like the original."""

from __future__ import annotations

import copy
import json
import pickle
import warnings

import numpy as np
import pytest

import pymunk_fair


def _pickle(env):
    return pickle.loads(pickle.dumps(env))


def _cloudpickle(env):
    cloudpickle = pytest.importorskip("cloudpickle")
    return cloudpickle.loads(cloudpickle.dumps(env))


COPIERS = {"pickle": _pickle, "deepcopy": copy.deepcopy, "copy": copy.copy,
           "cloudpickle": _cloudpickle}

SCENARIOS = {
    "nav3": ("nav3", {}),
    "nav3-walls": ("nav3-walls", {}),
    # No bundled scenario has moving obstacles: two motion laws on bundled layouts.
    "nav3-circular": ("nav3", {"obstacles__motion__kind": "circular"}),
    "nav5-walls-linear": (
        "nav5-walls", {"obstacles__motion__kind": "linear", "obstacles__motion__velocity": [0.4, 0.1]}
    ),
    "formation-circle": ("formation-circle", {}),
    # Agents finish (their bodies turn kinematic) and leave the agent list early.
    "nav3-finishing": ("nav3", {"goals__threshold": 0.6, "episode__remove_finished": True}),
    "nav3-continuous": ("nav3-walls", {"agents__action": "continuous"}),
}


def _bits(value):
    """A comparable form of a step's output: exact bits of every array and float."""
    if isinstance(value, dict):
        return tuple((k, _bits(value[k])) for k in sorted(value))
    if isinstance(value, (tuple, list)):
        return tuple(_bits(v) for v in value)
    if isinstance(value, np.ndarray):
        return (str(value.dtype), value.shape, value.tobytes())
    if isinstance(value, float):
        return ("float", value.hex())
    return (type(value).__name__, repr(value))


def _actions(env, rng):
    if env.continuous:
        return {a: rng.uniform(-1.0, 1.0, 2).astype(np.float32) for a in env.agents}
    return {a: int(rng.integers(5)) for a in env.agents}


def _assert_same_future(original, twin, rng, steps=30):
    """Step both with the same random actions (resetting, unseeded, when an episode ends)."""
    for _ in range(steps):
        if not original.agents:
            assert not twin.agents
            assert _bits(original.reset()) == _bits(twin.reset())
            continue
        actions = _actions(original, rng)
        assert _bits(original.step(actions)) == _bits(twin.step(actions))
        assert _bits(original.state()) == _bits(twin.state())
        assert _bits(original.episode_metrics()) == _bits(twin.episode_metrics())
    assert original.agents == twin.agents


@pytest.mark.parametrize("copier", list(COPIERS))
@pytest.mark.parametrize("scenario", list(SCENARIOS))
@pytest.mark.parametrize("split", [0, 7])
def test_copy_continues_bit_for_bit(scenario, copier, split):
    name, overrides = SCENARIOS[scenario]
    env = pymunk_fair.parallel_env(name, **overrides)
    rng = np.random.default_rng(split)
    env.reset(seed=11)
    for _ in range(split):
        env.step(_actions(env, rng))
    twin = COPIERS[copier](env)
    assert twin is not env and twin.world is not env.world
    assert twin.step_count == env.step_count and twin.agents == env.agents
    _assert_same_future(env, twin, rng)


def _in_contact(env) -> bool:
    arbiters = []
    for body in env.world.agent_bodies:
        body.each_arbiter(arbiters.append)
    return bool(arbiters)


def test_copy_taken_during_contacts():
    """Copies taken while bodies touch: a pymunk space restored by pymunk's own pickling
    (bodies and cached arbiters) drifts from the next step here; the replay does not."""
    env = pymunk_fair.parallel_env("nav10-walls")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    copies = 0
    while copies < 3:
        env.step(_actions(env, rng))
        if not env.agents:
            env.reset()
        elif _in_contact(env):
            _assert_same_future(copy.deepcopy(env), _pickle(env), np.random.default_rng(copies))
            copies += 1


def test_pickling_does_not_disturb_the_original():
    reference = pymunk_fair.parallel_env("nav3-walls")
    env = pymunk_fair.parallel_env("nav3-walls")
    assert _bits(reference.reset(seed=4)) == _bits(env.reset(seed=4))
    rng_a, rng_b = np.random.default_rng(0), np.random.default_rng(0)
    for t in range(40):
        if t % 6 == 0:
            pickle.dumps(env)
            copy.deepcopy(env)
        if not reference.agents:
            assert _bits(reference.reset()) == _bits(env.reset())
            continue
        assert _bits(reference.step(_actions(reference, rng_a))) == _bits(
            env.step(_actions(env, rng_b))
        )


def test_copy_of_a_copy_and_of_a_later_episode():
    env = pymunk_fair.parallel_env("nav3-walls")
    rng = np.random.default_rng(1)
    env.reset(seed=2)
    while env.agents:  # a whole episode, then a few steps of the next, unseeded one
        env.step(_actions(env, rng))
    env.reset()
    for _ in range(5):
        env.step(_actions(env, rng))
    twin = copy.deepcopy(_pickle(env))
    _assert_same_future(env, twin, rng, steps=40)


def test_new_env_copies_keep_independent_streams():
    env = pymunk_fair.parallel_env("nav3")
    a, b = _pickle(env), copy.deepcopy(env)
    assert a.observation_space("agent_0") == env.observation_space("agent_0")
    # Unseeded: each copy draws fresh entropy (SuperSuit clones must not replay each other).
    assert _bits(a.reset()[0]) != _bits(b.reset()[0])
    # Seeded: a copy of a new env is the env.
    assert _bits(_pickle(env).reset(seed=5)) == _bits(env.reset(seed=5))


def test_ended_episode_copies():
    env = pymunk_fair.parallel_env("nav3")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    while env.agents:
        env.step(_actions(env, rng))
    twin = _pickle(env)
    assert twin.agents == []
    with pytest.raises(RuntimeError, match="after the episode ended"):
        twin.step({})
    assert _bits(env.episode_metrics()) == _bits(twin.episode_metrics())
    assert _bits(env.reset()) == _bits(twin.reset())  # the same random stream


def test_state_is_plain_data():
    env = pymunk_fair.parallel_env("nav3-walls", render_mode="rgb_array")
    env.reset(seed=0)
    env.step({a: 1 for a in env.agents})
    state = env.__getstate__()
    json.dumps(state["scenario"])
    assert state["render_mode"] == "rgb_array"
    assert state["episode"]["forces"].shape == (1, env.n_agents, 2)
    # Nothing of pymunk, pygame or cffi: the payload unpickles without pymunk_fair.world.
    blob = pickle.dumps(state)
    assert b"pymunk\n" not in blob and b"cffi" not in blob and b"pygame" not in blob


def test_aec_env_pickles():
    env = pymunk_fair.env("nav3")
    env.reset(seed=3)
    for _ in range(4):
        env.step(1)
    twin = _pickle(env)
    for _ in range(6):
        env.step(2)
        twin.step(2)
        assert _bits(env.last()) == _bits(twin.last())


def test_copy_renders_the_same_frame_with_trails():
    env = pymunk_fair.parallel_env("nav3", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(4):
        env.step({a: 1 for a in env.agents})
        env.render()
    twin = _pickle(env)
    assert twin._renderer is None  # no pygame state is copied
    for _ in range(2):  # steps before the copy first renders still extend its trails
        env.step({a: 3 for a in env.agents})
        twin.step({a: 3 for a in env.agents})
    assert np.array_equal(env.render(), twin.render())
    env.close()
    twin.close()


def test_replay_mismatch_warns():
    """An env whose world was stepped outside env.step cannot be replayed: say so."""
    env = pymunk_fair.parallel_env("nav3")
    env.reset(seed=0)
    env.world.step(np.ones((env.n_agents, 2)))
    with pytest.warns(RuntimeWarning, match="did not reproduce"):
        _pickle(env)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _pickle(env)


def test_supersuit_concat_of_a_reset_env():
    pytest.importorskip("stable_baselines3")
    ss = pytest.importorskip("supersuit")
    env = pymunk_fair.parallel_env("nav3", observation__mode="flat")
    env.reset(seed=0)
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
    n = 2 * env.n_agents
    obs = venv.reset()
    assert obs.shape == (n, env.flat_size) and obs.dtype == np.float32
    # Copies of a reset env continue its random stream: the same episodes until reseeded.
    half = env.n_agents
    assert np.array_equal(obs[:half], obs[half:])
    venv.venv.reset(seed=1)  # copy i gets seed 1 + i
    obs = venv.reset()
    assert not np.array_equal(obs[:half], obs[half:])
    rng = np.random.default_rng(0)
    for _ in range(30):  # past the 25-step episode: SuperSuit resets it
        obs, rewards, dones, infos = venv.step(rng.integers(5, size=n))
        assert obs.shape == (n, env.flat_size) and np.isfinite(obs).all()
        assert rewards.shape == (n,) and dones.shape == (n,) and len(infos) == n
    venv.close()

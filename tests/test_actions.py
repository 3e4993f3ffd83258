"""Bad actions raise ValueError naming the agent and the value, and leave the env unchanged."""

import copy
import math

import numpy as np
import pytest

import pymunk_fair


def _snapshot(env):
    return (
        env.world.agent_pos.copy(),
        env.world.agent_vel.copy(),
        env.path_length.copy(),
        env.step_count,
        list(env.agents),
        copy.deepcopy(env._rng.bit_generator.state),
    )


def _assert_same(a, b):
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (7, "7 is out of range"),
        (-1, "-1 is out of range"),
        (2.0, "is a float"),
        (math.nan, "is a float"),
        (True, "is a bool"),
        ("up", "is not an int"),
        (None, "is not an int"),
        (np.array([1, 2]), "shape (2,)"),
    ],
)
def test_bad_discrete_action(bad, fragment):
    env = pymunk_fair.parallel_env("nav3")
    env.reset(seed=0)
    env.step({a: 1 for a in env.agents})
    before = _snapshot(env)
    actions = {a: 0 for a in env.agents}
    actions["agent_1"] = bad
    with pytest.raises(ValueError, match="agent_1") as err:
        env.step(actions)
    assert fragment in str(err.value)
    assert len(str(err.value).splitlines()) == 1
    _assert_same(before, _snapshot(env))
    env.step({a: 0 for a in env.agents})  # still usable
    assert env.step_count == before[3] + 1


def test_numpy_integer_actions_are_fine():
    env = pymunk_fair.parallel_env("nav3")
    env.reset(seed=0)
    env.step({a: np.int64(1) for a in env.agents})
    env.step({a: np.array(2) for a in env.agents})


@pytest.mark.parametrize(
    "bad, fragment",
    [
        ([0.5, math.nan], "not finite"),
        ([0.5, math.inf], "not finite"),
        ([1.5, 0.0], "outside [-1, 1]"),
        ([0.1, 0.2, 0.3], "shape (3,)"),
        (0.5, "shape ()"),
        (["a", "b"], "dtype"),
    ],
)
def test_bad_continuous_action(bad, fragment):
    env = pymunk_fair.parallel_env("nav3", **{"agents.action": "continuous"})
    env.reset(seed=0)
    before = _snapshot(env)
    actions = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
    actions["agent_2"] = bad
    with pytest.raises(ValueError, match="agent_2") as err:
        env.step(actions)
    assert fragment in str(err.value)
    _assert_same(before, _snapshot(env))


def test_continuous_action_scales_force_like_discrete():
    cont = pymunk_fair.parallel_env("nav3", **{"agents.action": "continuous"})
    disc = pymunk_fair.parallel_env("nav3")
    cont.reset(seed=4)
    disc.reset(seed=4)
    cont.step({a: np.array([1.0, 0.0], dtype=np.float32) for a in cont.agents})
    disc.step({a: 1 for a in disc.agents})
    np.testing.assert_allclose(cont.world.agent_vel, disc.world.agent_vel, atol=1e-12)


def test_unknown_or_missing_agents():
    env = pymunk_fair.parallel_env("nav3")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="'agent_9' is not an agent of this env"):
        env.step({**{a: 0 for a in env.agents}, "agent_9": 0})
    with pytest.raises(ValueError, match="no action for live agent 'agent_0'"):
        env.step({"agent_1": 0, "agent_2": 0})
    with pytest.raises(ValueError, match="expected a dict"):
        env.step([0, 0, 0])


def test_step_before_reset_is_an_error():
    env = pymunk_fair.parallel_env("nav3")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step({})


def test_actions_for_removed_agents_are_ignored():
    env = pymunk_fair.parallel_env("nav3", episode__remove_finished=True, goals__threshold=0.6)
    env.reset(seed=0)
    removed = []
    for _ in range(25):
        if not env.agents:
            break
        names = list(env.agents)
        env.step({a: 0 for a in env.possible_agents})  # also for removed agents
        removed = [a for a in env.possible_agents if a not in env.agents]
        if removed and env.agents:
            break
    assert removed and env.agents, "no agent was removed while others remained"
    steps = env.step_count
    env.step({**{a: 0 for a in env.agents}, removed[0]: 1})  # ignored, not an error
    assert env.step_count == steps + 1
    with pytest.raises(ValueError, match="'agent_7' is not an agent of this env"):
        env.step({**{a: 0 for a in env.agents}, "agent_7": 0})
    assert names  # the loop ran

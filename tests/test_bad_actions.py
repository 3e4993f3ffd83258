"""A bad action is refused in the call that passed it, before anything moves: in the vector
env (the whole (B, N) array is checked first) and in the AEC env (checked on the turn of the
agent it belongs to)."""

from __future__ import annotations

import numpy as np
import pytest
from loop_vector_env import LoopVectorEnv

import pymunk_fair
from pymunk_fair.vector import make_vector_env


def _state(vec) -> list:
    return [(int(count), pos.copy()) for count, pos in zip(vec.step_count, vec.pos, strict=True)]


@pytest.mark.parametrize(
    ("actions", "fragment"),
    [
        (np.array([[0, 1, 2], [3, 4, 0], [1, 2, 7]]), r"actions\[2, 2\]: 7 is out of range"),
        (np.array([[0, 1, 2], [3, 4, 0], [1, 2, -1]]), r"actions\[2, 2\]: -1 is out of range"),
        (np.full((3, 3), 1.5), "got dtype float64"),
        (np.ones((3, 3), dtype=bool), "got dtype bool"),
        (np.full((3, 3), "1"), "got dtype <U1"),
        ([[0, 0, 0], [0, 0, 0], [0, 0, True]], r"actions\[2, 2\]: True \(bool\)"),
        ([[0, 0, 0], [0, 1.5, 0], [0, 0, 0]], r"actions\[1, 1\]: 1.5 \(float\)"),
        ([[0, 0, 0], [0, 0, 0], ["1", 0, 0]], r"actions\[2, 0\]: '1' \(str\)"),
    ],
)
def test_vector_env_checks_the_whole_array_first(actions, fragment):
    vec = make_vector_env("nav3", 3)
    vec.reset()
    vec.step(np.zeros((3, 3), dtype=np.int64))
    before = _state(vec)
    with pytest.raises(ValueError, match=fragment):
        vec.step(actions)
    for (count, pos), (count_now, pos_now) in zip(before, _state(vec), strict=True):
        assert count_now == count  # no env stepped, not even the ones before the bad entry
        np.testing.assert_array_equal(pos_now, pos)
    vec.step(np.ones((3, 3), dtype=np.int64))  # still usable
    assert vec.step_count.tolist() == [2, 2, 2]


@pytest.mark.parametrize("oracle", [False, True], ids=["vector", "loop-oracle"])
def test_the_vector_env_and_its_oracle_refuse_the_same_actions_alike(oracle):
    vec = LoopVectorEnv("nav3", 2) if oracle else make_vector_env("nav3", 2)
    vec.reset()
    with pytest.raises(ValueError, match=r"actions\[1, 0\]: '2' \(str\)"):
        vec.step([[0, 0, 0], ["2", 0, 0]])
    with pytest.raises(ValueError, match="got dtype float64"):
        vec.step(np.zeros((2, 3)))
    res = vec.step([[0, 1, 2], [3, 4, 0]])  # a plain list of ints is fine
    assert res.reward.shape == (2, 3)


@pytest.mark.parametrize(
    ("action", "fragment"),
    [(1.5, "is a float"), (True, "is a bool"), ("1", "is not an int"), (7, "out of range"),
     (None, "is not an int"), (np.array([1, 2]), "shape")],
)
def test_aec_env_refuses_a_bad_action_in_the_call_that_passed_it(action, fragment):
    env = pymunk_fair.env("nav3")
    env.reset(seed=0)
    env.step(0)  # agent_0 moved; agent_1 is next
    assert env.agent_selection == "agent_1"
    pos = env.unwrapped.world.agent_pos.copy()
    with pytest.raises(ValueError, match=f"action of agent_1: .*{fragment}"):
        env.step(action)
    assert env.agent_selection == "agent_1"  # still agent_1's turn, nothing stored
    env.step(1)
    env.step(2)  # the cycle completes with the good actions
    assert env.agent_selection == "agent_0"
    assert env.unwrapped.step_count == 1
    assert not np.array_equal(env.unwrapped.world.agent_pos, pos)


def test_aec_env_with_continuous_actions_checks_them_too():
    env = pymunk_fair.env("nav3", agents__action="continuous")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action of agent_0: .*outside"):
        env.step(np.array([2.0, 0.0], dtype=np.float32))
    env.step(np.array([0.5, 0.0], dtype=np.float32))
    assert env.agent_selection == "agent_1"

"""reward.assignment_timing: the optimal or fair assignment made once at reset and kept."""

import numpy as np
import pytest

import pymunk_fair
from agents.evaluate import eval_scenario
from pymunk_fair.assign import fair_assignment, optimal_assignment
from pymunk_fair.scenario import ScenarioError
from pymunk_fair.vector import make_vector_env


def _play(timing: str, assignment: str = "fair", steps: int = 30, envs: int = 6, seed: int = 5):
    sc = pymunk_fair.load_scenario("nav3", **{"reward.assignment": assignment,
                                              "reward.fairness_reward": assignment == "fair",
                                              "reward.variant": None,
                                              "reward.assignment_timing": timing})
    vec = make_vector_env(sc, envs, seed=seed)
    vec.reset()
    core = vec.core
    first = core.assigned.copy()
    rng = np.random.default_rng(0)
    assigned, rewards = [], []
    for _ in range(steps):
        out = vec.step(rng.integers(0, 5, (envs, sc.n_agents)))
        assigned.append(core.assigned.copy())
        rewards.append(out.reward)
    return sc, first, np.stack(assigned), np.stack(rewards)


@pytest.mark.parametrize("assignment, solver", [("fair", fair_assignment),
                                                ("optimal", optimal_assignment)])
def test_reset_assignment_is_the_resets_and_kept(assignment, solver):
    sc = pymunk_fair.load_scenario("nav3", **{"reward.variant": None,
                                              "reward.assignment": assignment,
                                              "reward.assignment_timing": "reset"})
    vec = make_vector_env(sc, 4, seed=11)
    vec.reset()
    core = vec.core
    for k in range(4):
        cost = np.linalg.norm(core.pos[k][:, None] - core.layouts[k].targets[None], axis=-1)
        np.testing.assert_array_equal(core.assigned[k], solver(cost))
    start = core.assigned.copy()
    rng = np.random.default_rng(1)
    for _ in range(20):  # random agents finish nothing in 20 steps of a 25-step episode
        vec.step(rng.integers(0, 5, (4, sc.n_agents)))
        np.testing.assert_array_equal(core.assigned, start)
        assert not core.finished.any()


def test_every_step_reassigns_and_reset_does_not():
    _, first, every, _ = _play("every_step")
    _, first_r, kept, _ = _play("reset")
    np.testing.assert_array_equal(first, first_r)  # the same reset, the same first map
    assert (every != first[None]).any()  # the per-step map moves with the agents
    # Within an episode (the first 24 steps, before the 25-step episodes end) it stays.
    assert (kept[:24] == first_r[None]).all()


def test_default_is_every_step_and_identical_to_it():
    default = pymunk_fair.load_scenario("nav3")
    assert default.reward.assignment_timing == "every_step"
    rng = np.random.default_rng(3)
    actions = rng.integers(0, 5, (25, 4, default.n_agents))
    runs = []
    for sc in (default, pymunk_fair.load_scenario(
            "nav3", **{"reward.assignment_timing": "every_step"})):
        vec = make_vector_env(sc, 4, seed=9)
        vec.reset()
        runs.append(np.stack([vec.step(a).reward for a in actions]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_reset_timing_is_deterministic_and_changes_rewards():
    _, _, a1, r1 = _play("reset")
    _, _, a2, r2 = _play("reset")
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(r1, r2)
    _, _, _, every = _play("every_step")
    assert not np.array_equal(r1, every)  # the distance term measures another goal


def test_fixed_assignment_of_the_single_env():
    env = pymunk_fair.FairNavEnv("nav3", **{"reward.assignment_timing": "reset"})
    env.reset(seed=2)
    np.testing.assert_array_equal(env.fixed_assignment, env._core.assigned[0])
    assert pymunk_fair.FairNavEnv("nav3").fixed_assignment is None


def test_evaluation_ignores_the_timing():
    sc = pymunk_fair.load_scenario("nav3", **{"reward.assignment_timing": "reset"})
    ev = eval_scenario(sc, 5, 3.0, 50)
    assert ev.reward.assignment == "none"
    assert ev.reward.assignment_timing == "every_step"


@pytest.mark.parametrize("overrides, fragment", [
    ({"reward.variant": "RA"}, "not 'random'"),
    ({"reward.variant": None, "reward.assignment": "none", "reward.fairness_reward": False},
     "not 'none'"),
    ({"goals.motion.kind": "circular"}, "static navigation goals"),
    ({"goals.appear.count": 1, "goals.appear.steps": [5], "goals.count": 4},
     "static navigation goals"),
    ({"reward.assignment_timing": "once"}, "assignment_timing"),
])
def test_refusals_name_the_field(overrides, fragment):
    over = {"reward.assignment_timing": "reset", **overrides}
    with pytest.raises(ScenarioError) as err:
        pymunk_fair.load_scenario("nav3", **over)
    message = str(err.value)
    assert "assignment_timing" in message and fragment in message
    assert "\n" not in message.strip()


def test_refused_with_a_formation():
    with pytest.raises(ScenarioError, match="assignment_timing.*static navigation goals"):
        pymunk_fair.load_scenario("formation-circle", **{"reward.assignment_timing": "reset"})

"""pymunk_fair.assign.batch: assign_goals, the step's one call, gives per env what the
reference solvers give on the active agents and free goals."""

import numpy as np
import pytest

from pymunk_fair.assign import (
    assign_goals,
    fair_assignment,
    optimal_assignment,
)


def _problems(seed: int, b: int = 6, n: int = 4, g: int = 5):
    rng = np.random.default_rng(seed)
    cost = rng.random((b, n, g))
    # Env k has its first k % n agents finished, holding goals g-1, g-2, ...
    active = np.ones((b, n), dtype=bool)
    held = np.full((b, n), -1, dtype=np.int64)
    for k in range(b):
        for i in range(k % n):
            active[k, i] = False
            held[k, i] = g - 1 - i
    return cost, active, held


@pytest.mark.parametrize("kind, solver", [("fair", fair_assignment),
                                          ("optimal", optimal_assignment)])
def test_finished_agents_keep_their_goals_and_the_rest_is_the_reference_answer(kind, solver):
    cost, active, held = _problems(0)
    got = assign_goals(kind, cost, active, held)
    for k in range(cost.shape[0]):
        rows = np.flatnonzero(active[k])
        free = np.setdiff1d(np.arange(cost.shape[2]), held[k][held[k] >= 0])
        want = held[k].copy()
        want[rows] = free[solver(cost[k][np.ix_(rows, free)])]
        np.testing.assert_array_equal(got[k], want, err_msg=f"env {k}")


@pytest.mark.parametrize("kind, solver", [("fair", fair_assignment),
                                          ("optimal", optimal_assignment)])
def test_without_masks_each_env_is_solved_alone(kind, solver):
    cost, _, _ = _problems(1)
    got = assign_goals(kind, cost)
    for k in range(cost.shape[0]):
        np.testing.assert_array_equal(got[k], solver(cost[k]))


def test_none_takes_the_nearest_free_goal_and_random_the_fixed_map():
    cost, active, held = _problems(2)
    nearest = assign_goals("none", cost, active, held)
    masked = cost.copy()
    for k in range(cost.shape[0]):
        masked[k][:, held[k][held[k] >= 0]] = np.inf
    np.testing.assert_array_equal(nearest, np.where(active, masked.argmin(axis=2), held))
    fixed = np.tile(np.arange(4), (cost.shape[0], 1))
    got = assign_goals("random", cost, active, held, fixed)
    np.testing.assert_array_equal(got, np.where(active, fixed, held))
    plain = assign_goals("random", cost, fixed=fixed)
    np.testing.assert_array_equal(plain, fixed)
    assert plain is not fixed


def test_bad_kind_and_random_without_its_map_are_refused():
    cost = np.zeros((1, 2, 2))
    with pytest.raises(ValueError, match="assignment kind: expected one of"):
        assign_goals("greedy", cost)
    with pytest.raises(ValueError, match="'random' needs the episode's fixed assignment"):
        assign_goals("random", cost)


def test_small_problems_are_enumerated_until_the_budget_then_solved_by_the_kernel(monkeypatch):
    """A new process enumerates small problems (numba's load is not worth it for a short run)
    until ENUMERATION_BUDGET is spent, then uses the compiled kernel; both give the reference
    answer, so the switch never changes a result."""
    from pymunk_fair.assign import _kernel, batch

    if not _kernel.AVAILABLE:
        pytest.skip("numba is not installed or PYMUNK_FAIR_NUMBA=0")
    kernel_calls = []
    real = _kernel.fair_assignment_distinct

    def counting(*args):
        kernel_calls.append(args[0].shape)
        return real(*args)

    monkeypatch.setattr(_kernel, "fair_assignment_distinct", counting)
    monkeypatch.setattr(_kernel, "loaded", lambda: False)  # as in a process that just started
    monkeypatch.setattr(batch, "_enumeration_spent", 0)
    per_call = 32 * 6 * 3 + 2000  # (32 problems x 6 maps x 3 agents) + a call's fixed cost
    monkeypatch.setattr(batch, "ENUMERATION_BUDGET", 3 * per_call)
    rng = np.random.default_rng(3)
    used_kernel = []
    for _ in range(6):
        cost = rng.random((32, 3, 3))
        got = batch.fair_assignment_batch(cost)
        used_kernel.append(bool(kernel_calls))
        for k in range(32):
            np.testing.assert_array_equal(got[k], fair_assignment(cost[k].copy()))
    assert used_kernel == [False, False, False, True, True, True]
    # Problems too large to enumerate go to the kernel at once.
    kernel_calls.clear()
    monkeypatch.setattr(batch, "_enumeration_spent", 0)
    batch.fair_assignment_batch(rng.random((2, 8, 8)))
    assert kernel_calls == [(2, 8, 8)]

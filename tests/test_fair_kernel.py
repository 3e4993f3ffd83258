"""The compiled fair assignment gives the reference solver's answer, and an env gives the same
results with and without numba."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from pymunk_fair import fair_assignment
from pymunk_fair.assign import _kernel as fair_kernel

pytestmark = pytest.mark.skipif(not fair_kernel.AVAILABLE, reason="numba is not installed")


def _brute_force(cost: np.ndarray) -> np.ndarray:
    """The injective map with the lexicographically smallest descending cost vector."""
    n, g = cost.shape
    best, best_key = None, None
    for goals in itertools.permutations(range(g), n):
        key = sorted(cost[np.arange(n), goals].tolist(), reverse=True)
        if best_key is None or key < best_key:
            best, best_key = goals, key
    return np.asarray(best)


def _solve(cost, active=None, free=None):
    b, n, g = cost.shape
    active = np.ones((b, n), bool) if active is None else active
    free = np.ones((b, g), bool) if free is None else free
    out = np.full((b, n), -7, dtype=np.int64)
    solved = fair_kernel.fair_assignment_distinct(cost, active, free, out)
    return out, solved


@pytest.mark.parametrize("shape", [(1, 1), (2, 5), (3, 3), (5, 7), (7, 7)])
def test_kernel_equals_brute_force(shape):
    rng = np.random.default_rng(shape[0] * 10 + shape[1])
    cost = rng.random((30, *shape))
    out, solved = _solve(cost)
    assert solved.all()
    for k in range(len(cost)):
        np.testing.assert_array_equal(out[k], _brute_force(cost[k]), err_msg=f"problem {k}")


@pytest.mark.parametrize("shape", [(10, 10), (10, 14), (20, 20), (40, 62)])
def test_kernel_equals_the_reference_solver(shape):
    rng = np.random.default_rng(shape[0] + shape[1])
    cost = rng.random((20, *shape)) * 3.0
    out, solved = _solve(cost)
    assert solved.all()
    for k in range(len(cost)):
        np.testing.assert_array_equal(out[k], fair_assignment(cost[k]), err_msg=f"problem {k}")


def test_kernel_solves_the_active_rows_on_the_free_columns_only():
    rng = np.random.default_rng(3)
    n, g = 8, 10
    cost = rng.random((25, n, g))
    active = rng.random((25, n)) < 0.6
    active[:, 0] = True
    free = np.ones((25, g), dtype=bool)
    for k in range(25):
        free[k, rng.permutation(g)[: int((~active[k]).sum())]] = False
    out, solved = _solve(cost, active, free)
    assert solved.all()
    for k in range(25):
        rows, cols = np.flatnonzero(active[k]), np.flatnonzero(free[k])
        want = cols[fair_assignment(cost[k][np.ix_(rows, cols)])]
        np.testing.assert_array_equal(out[k, rows], want)
        assert (out[k, ~active[k]] == -7).all()  # untouched


def test_kernel_hands_back_problems_with_equal_costs():
    rng = np.random.default_rng(4)
    cost = rng.random((4, 5, 5))
    cost[1, 2, 3] = cost[1, 0, 0]  # one tie in problem 1
    cost[3] = np.round(cost[3])  # many ties in problem 3
    out, solved = _solve(cost)
    np.testing.assert_array_equal(solved, [True, False, True, False])
    assert (out[[1, 3]] == -7).all()
    # A tie between a free and a masked-out entry does not count.
    active = np.ones((4, 5), dtype=bool)
    active[1, 2] = False
    _, solved = _solve(cost, active, None)
    assert solved[1]


def test_kernel_refuses_to_run_without_numba(monkeypatch):
    monkeypatch.setattr(fair_kernel, "AVAILABLE", False)
    with pytest.raises(RuntimeError, match="numba is not installed"):
        _solve(np.zeros((1, 2, 2)))


_RUN = """
import json, numpy as np
from pymunk_fair.assign import _kernel as fair_kernel
from pymunk_fair.vector import make_vector_env
out = {"numba": fair_kernel.AVAILABLE}
for scenario in ("nav3", "nav10"):  # without numba: the enumeration, then the Python solver
    env = make_vector_env(scenario, 3, seed=11)
    obs = env.reset()
    rng = np.random.default_rng(0)
    total = 0.0
    for _ in range(60):
        actions = rng.integers(0, 5, (3, env.n_agents))
        actions = np.where(obs["action_mask"][..., 1] == 1, actions, 0)
        step = env.step(actions)
        obs = step.obs
        total += float(np.abs(step.reward).sum()) + float(np.abs(obs["ego"]).sum())
    out[scenario] = repr(total)
print(json.dumps(out))
"""


def test_env_results_do_not_depend_on_numba():
    runs = []
    for flag in ("1", "0"):
        env = {**os.environ, "PYMUNK_FAIR_NUMBA": flag}
        done = subprocess.run([sys.executable, "-c", _RUN], env=env, capture_output=True,
                              text=True, check=True)
        runs.append(json.loads(done.stdout.strip().splitlines()[-1]))
    assert [r["numba"] for r in runs] == [True, False]
    assert runs[0]["nav3"] == runs[1]["nav3"]
    assert runs[0]["nav10"] == runs[1]["nav10"]

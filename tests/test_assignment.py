"""Tests for pymunk_fair.assign.solvers: random, min-sum optimal and lexicographic min-max fair."""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from pymunk_fair.assign.solvers import (
    _lexicographic_minmax,
    assignment_costs,
    fair_assignment,
    optimal_assignment,
    random_assignment,
)

# ---------------------------------------------------------------------------------------------
# Brute-force references
# ---------------------------------------------------------------------------------------------


@cache
def _injective_maps(n_agents: int, n_goals: int) -> np.ndarray:
    """Every injective map agents -> goals, shape (n_maps, n_agents)."""
    maps = np.array(list(itertools.permutations(range(n_goals), n_agents)), dtype=np.int64)
    return maps.reshape(-1, n_agents)


def _descending(values: np.ndarray) -> np.ndarray:
    return -np.sort(-np.asarray(values, dtype=np.float64), axis=-1)


def _brute_force_fair_vector(cost: np.ndarray) -> np.ndarray:
    """Lexicographically smallest descending-sorted cost vector over all injective maps."""
    n_agents, n_goals = cost.shape
    maps = _injective_maps(n_agents, n_goals)
    vectors = _descending(cost[np.arange(n_agents), maps])
    # np.lexsort uses its last key as the primary one, so feed the columns largest-first last.
    best = np.lexsort(vectors.T[::-1])[0]
    return vectors[best]


def _brute_force_min_sum(cost: np.ndarray) -> float:
    n_agents, n_goals = cost.shape
    maps = _injective_maps(n_agents, n_goals)
    return float(cost[np.arange(n_agents), maps].sum(axis=1).min())


def _assert_valid(assignment: np.ndarray, n_agents: int, n_goals: int) -> None:
    assert isinstance(assignment, np.ndarray)
    assert assignment.dtype == np.int64
    assert assignment.shape == (n_agents,)
    assert len(set(assignment.tolist())) == n_agents, "goal indices must be distinct"
    if n_agents:
        assert assignment.min() >= 0
        assert assignment.max() < n_goals


def _distance_matrix(rng: np.random.Generator, n_agents: int, n_goals: int) -> np.ndarray:
    """Euclidean agent-goal distances for positions uniform in [-1, 1]^2, as the env builds."""
    agents = rng.uniform(-1.0, 1.0, size=(n_agents, 2))
    goals = rng.uniform(-1.0, 1.0, size=(n_goals, 2))
    return np.linalg.norm(agents[:, None, :] - goals[None, :, :], axis=-1)


def _matrix(kind: str, rng: np.random.Generator, n_agents: int, n_goals: int) -> np.ndarray:
    shape = (n_agents, n_goals)
    if kind == "uniform":
        return rng.random(shape)
    if kind == "distance":
        return _distance_matrix(rng, n_agents, n_goals)
    if kind == "ints3":  # tie-heavy: three values only
        return rng.integers(0, 3, size=shape).astype(np.float64)
    if kind == "ints2":  # extreme ties: 0/1 matrix
        return rng.integers(0, 2, size=shape).astype(np.float64)
    if kind == "ints6":
        return rng.integers(-2, 4, size=shape).astype(np.float64)
    if kind == "rounded":  # floats with occasional ties
        return np.round(rng.random(shape), 1)
    raise AssertionError(kind)


# ---------------------------------------------------------------------------------------------
# random_assignment
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("n_agents", "n_goals"), [(1, 1), (3, 3), (5, 5), (3, 7), (0, 4)])
def test_random_assignment_is_injective(n_agents: int, n_goals: int) -> None:
    for seed in range(20):
        result = random_assignment(n_agents, n_goals, np.random.default_rng(seed))
        _assert_valid(result, n_agents, n_goals)


def test_random_assignment_reproducible_with_same_seed() -> None:
    first = random_assignment(6, 9, np.random.default_rng(123))
    second = random_assignment(6, 9, np.random.default_rng(123))
    np.testing.assert_array_equal(first, second)
    expected = np.random.default_rng(123).permutation(9)[:6]
    np.testing.assert_array_equal(first, expected)


def test_random_assignment_covers_all_permutations_over_seeds() -> None:
    seen = {tuple(random_assignment(3, 3, np.random.default_rng(seed)).tolist())
            for seed in range(300)}
    assert seen == set(itertools.permutations(range(3)))


def test_random_assignment_rectangular_uses_many_goals() -> None:
    used = set()
    for seed in range(200):
        result = random_assignment(2, 6, np.random.default_rng(seed))
        _assert_valid(result, 2, 6)
        used.update(result.tolist())
    assert used == set(range(6))


def test_random_assignment_advances_generator() -> None:
    rng = np.random.default_rng(5)
    draws = {tuple(random_assignment(4, 4, rng).tolist()) for _ in range(30)}
    assert len(draws) > 1


# ---------------------------------------------------------------------------------------------
# optimal_assignment
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n_agents", "n_goals"),
    [(1, 1), (2, 2), (3, 3), (4, 4), (5, 5), (6, 6), (1, 4), (2, 5), (3, 5), (4, 6), (5, 7)],
)
def test_optimal_assignment_matches_brute_force_min_sum(n_agents: int, n_goals: int) -> None:
    rng = np.random.default_rng(1000 + 10 * n_agents + n_goals)
    for kind in ("uniform", "distance", "ints3"):
        for _ in range(8):
            cost = _matrix(kind, rng, n_agents, n_goals)
            result = optimal_assignment(cost)
            _assert_valid(result, n_agents, n_goals)
            total = assignment_costs(cost, result).sum()
            assert total == pytest.approx(_brute_force_min_sum(cost), rel=1e-12, abs=1e-12)


def test_optimal_assignment_empty() -> None:
    result = optimal_assignment(np.zeros((0, 3)))
    _assert_valid(result, 0, 3)


# ---------------------------------------------------------------------------------------------
# fair_assignment against brute force
# ---------------------------------------------------------------------------------------------

SQUARE_CASES = {  # kind -> matrices per size n = 1..7
    "uniform": 10,
    "distance": 10,
    "rounded": 6,
    "ints3": 14,
    "ints2": 8,
    "ints6": 6,
}


@pytest.mark.parametrize("kind", sorted(SQUARE_CASES))
@pytest.mark.parametrize("n", range(1, 8))
def test_fair_assignment_matches_brute_force_square(n: int, kind: str) -> None:
    rng = np.random.default_rng([n, sorted(SQUARE_CASES).index(kind)])
    for _ in range(SQUARE_CASES[kind]):
        cost = _matrix(kind, rng, n, n)
        result = fair_assignment(cost)
        _assert_valid(result, n, n)
        np.testing.assert_array_equal(
            _descending(assignment_costs(cost, result)), _brute_force_fair_vector(cost)
        )


@pytest.mark.parametrize("kind", ["uniform", "distance", "ints3", "ints2"])
@pytest.mark.parametrize(
    ("n_agents", "n_goals"),
    [(1, 2), (1, 5), (2, 3), (2, 6), (3, 4), (3, 6), (4, 5), (4, 7), (5, 6), (5, 8), (6, 7)],
)
def test_fair_assignment_matches_brute_force_rectangular(
    n_agents: int, n_goals: int, kind: str
) -> None:
    rng = np.random.default_rng([n_agents, n_goals, len(kind)])
    for _ in range(4):
        cost = _matrix(kind, rng, n_agents, n_goals)
        result = fair_assignment(cost)
        _assert_valid(result, n_agents, n_goals)
        np.testing.assert_array_equal(
            _descending(assignment_costs(cost, result)), _brute_force_fair_vector(cost)
        )


@pytest.mark.parametrize("kind", ["uniform", "ints3", "ints2"])
def test_fair_core_is_exact_from_any_starting_matching(kind: str) -> None:
    """The solver must not rely on starting from the min-sum matching."""
    rng = np.random.default_rng(77)
    for _ in range(40):
        n_agents = int(rng.integers(1, 7))
        n_goals = n_agents + int(rng.integers(0, 3))
        cost = _matrix(kind, rng, n_agents, n_goals)
        start = rng.permutation(n_goals)[:n_agents].tolist()
        result = _lexicographic_minmax(cost, start)
        _assert_valid(result, n_agents, n_goals)
        np.testing.assert_array_equal(
            _descending(assignment_costs(cost, result)), _brute_force_fair_vector(cost)
        )


@pytest.mark.parametrize("value", [0.0, 2.5, -1.0])
def test_fair_assignment_constant_matrix(value: float) -> None:
    cost = np.full((5, 7), value)
    result = fair_assignment(cost)
    _assert_valid(result, 5, 7)
    np.testing.assert_array_equal(assignment_costs(cost, result), np.full(5, value))


def _bottleneck_value(cost: np.ndarray) -> float:
    """Smallest t such that a full matching exists using edges with cost <= t (independent)."""
    values = np.unique(cost)
    low, high = 0, len(values) - 1
    while low < high:
        middle = (low + high) // 2
        graph = csr_matrix((cost <= values[middle]).astype(np.int8))
        matched = maximum_bipartite_matching(graph, perm_type="column")
        if (matched >= 0).all():
            high = middle
        else:
            low = middle + 1
    return float(values[low])


@pytest.mark.parametrize(("n_agents", "n_goals"), [(20, 20), (30, 30), (25, 40)])
def test_fair_assignment_larger_problems_satisfy_necessary_conditions(
    n_agents: int, n_goals: int
) -> None:
    """Beyond brute-force sizes: optimal bottleneck, no improving 2-swap, beats min-sum."""
    rng = np.random.default_rng(n_agents * n_goals)
    for kind in ("distance", "ints3"):
        for _ in range(3):
            cost = _matrix(kind, rng, n_agents, n_goals)
            result = fair_assignment(cost)
            _assert_valid(result, n_agents, n_goals)
            fair_vector = _descending(assignment_costs(cost, result))
            assert fair_vector[0] == _bottleneck_value(cost)

            optimal_vector = _descending(assignment_costs(cost, optimal_assignment(cost)))
            differ = np.flatnonzero(fair_vector != optimal_vector)
            if differ.size:
                assert fair_vector[differ[0]] < optimal_vector[differ[0]]

            # Swapping the goals of two agents, or moving one agent to a free goal, must not
            # give a lexicographically smaller vector.
            unused = sorted(set(range(n_goals)) - set(result.tolist()))
            candidates = []
            for a, b in itertools.combinations(range(n_agents), 2):
                swapped = result.copy()
                swapped[[a, b]] = swapped[[b, a]]
                candidates.append(swapped)
            for a in range(n_agents):
                for goal in unused:
                    moved = result.copy()
                    moved[a] = goal
                    candidates.append(moved)
            vectors = _descending(cost[np.arange(n_agents), np.array(candidates)])
            smaller_rows = vectors[np.lexsort(vectors.T[::-1])[0]]
            first_diff = np.flatnonzero(smaller_rows != fair_vector)
            if first_diff.size:
                assert smaller_rows[first_diff[0]] > fair_vector[first_diff[0]]


# ---------------------------------------------------------------------------------------------
# fair_assignment: properties and hand-made examples
# ---------------------------------------------------------------------------------------------


def test_fair_assignment_is_deterministic_and_does_not_modify_input() -> None:
    rng = np.random.default_rng(3)
    for kind in ("distance", "ints3"):
        cost = _matrix(kind, rng, 8, 10)
        snapshot = cost.copy()
        first = fair_assignment(cost)
        second = fair_assignment(cost.copy())
        np.testing.assert_array_equal(first, second)
        np.testing.assert_array_equal(cost, snapshot)


def test_fair_assignment_accepts_lists_and_integer_arrays() -> None:
    cost = [[0, 4], [4, 5]]
    np.testing.assert_array_equal(fair_assignment(cost), [1, 0])
    np.testing.assert_array_equal(fair_assignment(np.array(cost, dtype=np.int32)), [1, 0])


def test_fair_assignment_empty() -> None:
    _assert_valid(fair_assignment(np.zeros((0, 0))), 0, 0)
    _assert_valid(fair_assignment(np.zeros((0, 5))), 0, 5)


def test_fair_differs_from_optimal_two_agents() -> None:
    # Keeping the diagonal costs 0 + 5 = 5 (max 5); swapping costs 4 + 4 = 8 (max 4).
    cost = np.array([[0.0, 4.0], [4.0, 5.0]])
    np.testing.assert_array_equal(optimal_assignment(cost), [0, 1])
    np.testing.assert_array_equal(fair_assignment(cost), [1, 0])


def test_fair_is_lexicographic_not_just_min_max() -> None:
    # Agent 0 pays 9 wherever it goes, so plain min-max (max = 9) accepts e.g. [2, 0, 1] with
    # costs (9, 0, 5).  Lexicographic min-max must also minimise the second largest cost: agent 0
    # takes goal 2 and agents 1 and 2 swap, costs (9, 4, 4).  Min-sum prefers (9, 0, 5).
    cost = np.array([[9.0, 9.0, 9.0], [0.0, 4.0, 9.0], [4.0, 5.0, 9.0]])
    np.testing.assert_array_equal(fair_assignment(cost), [2, 1, 0])
    np.testing.assert_array_equal(optimal_assignment(cost), [2, 0, 1])


def test_fair_paper_figure_two_layout() -> None:
    # Three agents in a row at the top, three goals stacked at the lower left (paper, Fig. 2).
    # Min-sum: leftmost agent takes the nearest (upper) goal and the rightmost the lower goal.
    # Fair: the rightmost (farthest) agent takes the upper goal, the leftmost the lower one.
    agents = np.array([[-0.6, 0.8], [0.0, 0.8], [0.6, 0.8]])
    goals = np.array([[-0.8, 0.2], [-0.8, -0.2], [-0.8, -0.6]])
    cost = np.linalg.norm(agents[:, None, :] - goals[None, :, :], axis=-1)
    np.testing.assert_array_equal(optimal_assignment(cost), [0, 1, 2])
    np.testing.assert_array_equal(fair_assignment(cost), [2, 1, 0])
    assert assignment_costs(cost, [2, 1, 0]).max() < assignment_costs(cost, [0, 1, 2]).max()


def test_fair_rectangular_example_picks_spare_goal() -> None:
    # Two agents, three goals: agent 1 is close only to goal 0, so agent 0 gives it up and takes
    # the spare goal 2; every other choice makes someone pay 10.
    cost = np.array([[1.0, 10.0, 3.0], [2.0, 10.0, 10.0]])
    result = fair_assignment(cost)
    np.testing.assert_array_equal(np.sort(assignment_costs(cost, result)), [2.0, 3.0])
    np.testing.assert_array_equal(result, [2, 0])


# ---------------------------------------------------------------------------------------------
# assignment_costs
# ---------------------------------------------------------------------------------------------


def test_assignment_costs_picks_entries() -> None:
    cost = np.arange(12, dtype=np.float64).reshape(3, 4)
    np.testing.assert_array_equal(assignment_costs(cost, np.array([3, 0, 2])), [3.0, 4.0, 10.0])
    assert assignment_costs(np.zeros((0, 2)), np.zeros(0, dtype=np.int64)).shape == (0,)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", [optimal_assignment, fair_assignment])
@pytest.mark.parametrize(
    "bad_cost",
    [
        np.zeros(3),
        np.zeros((2, 2, 2)),
        np.zeros((3, 2)),
        np.array([[0.0, np.nan], [1.0, 2.0]]),
        np.array([[0.0, np.inf], [1.0, 2.0]]),
        np.array([[0.0, -np.inf], [1.0, 2.0]]),
        [["a", "b"]],
    ],
    ids=["1d", "3d", "fewer-goals", "nan", "inf", "neg-inf", "strings"],
)
def test_solvers_reject_bad_cost(solver, bad_cost) -> None:
    with pytest.raises(ValueError, match="^cost "):
        solver(bad_cost)


def test_random_assignment_rejects_bad_counts() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="n_agents"):
        random_assignment(-1, 3, rng)
    with pytest.raises(ValueError, match="n_goals"):
        random_assignment(4, 3, rng)
    with pytest.raises(TypeError, match="n_agents"):
        random_assignment(2.0, 3, rng)
    with pytest.raises(TypeError, match="rng"):
        random_assignment(2, 3, 42)


def test_assignment_costs_rejects_bad_assignment() -> None:
    cost = np.zeros((3, 4))
    with pytest.raises(ValueError, match="assignment"):
        assignment_costs(cost, np.array([0, 1]))
    with pytest.raises(ValueError, match="assignment"):
        assignment_costs(cost, np.array([0, 1, 4]))
    with pytest.raises(ValueError, match="assignment"):
        assignment_costs(cost, np.array([0.0, 1.0, 2.0]))
    with pytest.raises(ValueError, match="cost"):
        assignment_costs(np.zeros(3), np.array([0, 1, 2]))

"""Fairness metric F, its reward, Jain's index and Gini against hand-computed values."""

import numpy as np
import pytest

from pymunk_fair.fairness import fairness_index, fairness_reward, gini, jain_index


def test_fairness_index_is_inverse_coefficient_of_variation():
    d = np.array([1.0, 2.0, 3.0])
    std = np.sqrt(2.0 / 3.0)  # population std
    assert fairness_index(d) == pytest.approx(2.0 / (std + 1e-4))
    assert fairness_index(d, epsilon=0.5) == pytest.approx(2.0 / (std + 0.5))
    assert fairness_index(np.zeros(4)) == 0.0
    # Equal distances: std 0, F = mean / epsilon (large: perfectly fair).
    assert fairness_index(np.full(3, 2.0)) == pytest.approx(2.0 / 1e-4)
    # Scale-free: multiplying every distance leaves F (almost) unchanged.
    assert fairness_index(10 * d) == pytest.approx(fairness_index(d), rel=1e-3)


def test_fairness_reward_shape():
    assert fairness_reward(5.0) == 0.0
    assert fairness_reward(0.0) == pytest.approx(np.tanh(-5.0))
    assert fairness_reward(100.0, scale=2.0) == pytest.approx(2.0)
    assert fairness_reward(6.0, scale=1.0, shift=5.0) == pytest.approx(np.tanh(1.0))


def test_jain_and_gini():
    assert jain_index(np.array([1.0, 1.0, 1.0])) == pytest.approx(1.0)
    assert jain_index(np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0 / 3.0)
    assert jain_index(np.zeros(3)) == 1.0
    assert gini(np.array([1.0, 1.0])) == 0.0
    assert gini(np.array([0.0, 0.0, 3.0])) == pytest.approx(2.0 / 3.0)
    assert gini(np.array([1.0, 3.0])) == pytest.approx(0.25)
    assert gini(np.zeros(3)) == 0.0


def test_fairness_indices_equal_the_scalar_index_row_by_row():
    from pymunk_fair.fairness import fairness_indices

    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7, 10, 17):
        d = rng.random((50, n)) * rng.integers(0, 3, (50, 1))  # some all-zero rows
        got = fairness_indices(d, 1e-4)
        assert got.shape == (50,)
        assert got.tolist() == [fairness_index(row, 1e-4) for row in d]

"""The straight-line bound on formation D (``agents.paper.distance_bound``): it is the least
matching by brute force, it is computed on the evaluation's own episodes, and no episode of a
trained model in which every agent finishes travels less."""

from __future__ import annotations

from itertools import permutations

import numpy as np
import pytest

import pymunk_fair
from agents.evaluate import eval_scenario, evaluate_policy, with_observation_of
from agents.paper.distance_bound import episode_bounds
from agents.policy import load_policy
from pymunk_fair.vector import make_vector_env

SEED = 100_000


def _brute_force(scenario: str, m: int, k: int) -> float:
    """Episode k's bound from a single env seeded SEED + 1000 k, every matching tried."""
    sc = eval_scenario(pymunk_fair.load_scenario(scenario), m, 2.0, 50)
    env = make_vector_env(sc, 1, seed=SEED + 1000 * k)
    env.reset()
    pos, slots = env.core.pos[0], env.core.layouts[0].targets
    best = min(sum(max(np.linalg.norm(pos[i] - slots[j]) - sc.goals.threshold, 0.0)
                   for i, j in enumerate(perm)) for perm in permutations(range(m)))
    env.close()
    return best


@pytest.mark.parametrize(("scenario", "m"), [("formation-circle", 3), ("formation-arrow", 5)])
def test_the_bound_is_the_least_matching_of_each_episode(scenario, m):
    bounds = episode_bounds(scenario, m, episodes=4, seed=SEED)
    want = [_brute_force(scenario, m, k) for k in range(4)]
    assert np.allclose(bounds, want, rtol=0, atol=1e-12)
    assert len(set(np.round(bounds, 9))) == 4  # four different episodes


def test_no_finished_episode_of_a_trained_model_travels_less():
    policy, payload = load_policy("models/formation-circle-fafr.pt")
    trained = pymunk_fair.scenario.Scenario.model_validate(payload["scenario"])
    sc = with_observation_of(trained, pymunk_fair.load_scenario("formation-circle"))
    res = evaluate_policy(policy, sc, episodes=6, seed=SEED, n_agents=5, world_size=2.0,
                          episode_length=50)
    bounds = episode_bounds("formation-circle", 5, episodes=6, seed=SEED)
    finished = [(e["total_distance"], b) for e, b in zip(res["episodes"], bounds, strict=True)
                if e["success_rate"] == 1.0]
    assert len(finished) >= 4
    for distance, bound in finished:
        assert bound <= distance < 1.5 * bound


def test_a_navigation_scenario_is_refused():
    with pytest.raises(ValueError, match="nav3: not a formation scenario"):
        episode_bounds("nav3", 3, episodes=1)


def test_the_table_gives_each_d_as_a_multiple_of_the_bound():
    from agents.paper.distance_bound import format_bounds
    from agents.paper.results_page import _bound_ranges

    data = {"cells": [{"shape": "circle", "agents": 3, "median": 2.0, "mean": 2.1,
                       "paper_d": {"OA": 1.0, "FA+FR": 3.0}}]}
    table = format_bounds(data, {("circle", 3): 2.5}).splitlines()
    assert table[2] == "| circle | 3 | 2.00 | 1.00 (0.50×, below) | – | 3.00 (1.50×) | " \
                       "2.50 (1.25×) |"
    assert "ours" not in format_bounds(data)
    (sentence, _) = _bound_ranges(data, {("circle", 3): 2.5})
    assert "1.25–1.25× the bound" in sentence and "from 0.50× to 1.50×" in sentence

"""How much of the fair assignment the nav models realise (``agents.paper.assignment_gap``):
the straight-line F is that of the reset's assignments on the evaluation's own episodes, and
the finishing goals agree with the evaluation's S."""

from __future__ import annotations

import json
from itertools import permutations

import numpy as np
import pytest

import pymunk_fair
from agents.evaluate import eval_scenario, evaluate_policy
from agents.paper import assignment_gap as gap
from agents.policy import load_policy
from pymunk_fair.fairness import fairness_index
from pymunk_fair.vector import make_vector_env

SEED = 1_000_000


def _episode(m: int, k: int):
    """Episode k's starts and goals from a single env seeded SEED + 1000 k."""
    sc = eval_scenario(pymunk_fair.load_scenario("nav3"), m, 3.0, 50)
    env = make_vector_env(sc, 1, seed=SEED + 1000 * k)
    env.reset()
    return env.core.pos[0].copy(), env.core.layouts[0].targets.copy()


def test_straight_lines_are_the_resets_min_sum_and_min_max():
    m, episodes = 6, 6
    f_oa, f_fa = [], []
    differ = in_view = 0
    for k in range(episodes):
        pos, goals = _episode(m, k)
        cost = np.maximum(np.linalg.norm(pos[:, None] - goals[None], axis=-1) - 0.05, 0.0)
        perms = [np.array(p) for p in permutations(range(m))]
        rows = np.arange(m)
        min_sum = min(perms, key=lambda p: cost[rows, p].sum())
        # Lexicographic min-max: the sorted costs, largest first, compared as tuples.
        min_max = min(perms, key=lambda p: tuple(sorted(cost[rows, p], reverse=True)))
        f_oa.append(fairness_index(cost[rows, min_sum]))
        f_fa.append(fairness_index(cost[rows, min_max]))
        for i in np.flatnonzero(min_max != min_sum):
            d = np.linalg.norm(pos[i] - goals, axis=1)
            differ += 1
            in_view += bool(np.argsort(d).tolist().index(min_max[i]) < 2
                            or d[min_max[i]] <= 1.0)  # nav3: 2 ego goal slots, radius 1
    got = gap.straight_line_fairness(m, SEED, episodes)
    assert got["oa"] == pytest.approx(np.median(f_oa), abs=1e-12)
    assert got["fa"] == pytest.approx(np.median(f_fa), abs=1e-12)
    assert got["ratio"] == pytest.approx(got["fa"] / got["oa"])
    assert (got["differ"], got["in_view"]) == (differ, in_view)
    assert differ > in_view > 0  # some see their fair goal, some do not
    # The two maps differ on some of these starts, so the two medians are checked apart.
    assert any(a != b for a, b in zip(f_oa, f_fa, strict=True))


def test_finishing_goals_match_the_evaluations_success():
    policy, _ = load_policy("models/nav3-fafr.pt")
    m, episodes = 3, 8
    counts = gap.finishing_goals("models/nav3-fafr.pt", m, SEED, episodes)
    res = evaluate_policy(policy, pymunk_fair.load_scenario("nav3"), episodes=episodes,
                          seed=SEED, n_agents=m, world_size=3.0, episode_length=50)
    # S is the share of agents on a goal at the episode's end: the same agents.
    success = sum(e["success_rate"] for e in res["episodes"]) * m
    assert counts["agents"] == m * episodes
    assert counts["finished"] == round(success)
    assert counts["at_both"] <= min(counts["at_fair"], counts["at_optimal"])
    assert counts["at_fair"] + counts["at_optimal"] - counts["at_both"] <= counts["finished"]
    assert counts["differ"] <= counts["finished"]


def test_the_command_writes_its_tables(tmp_path, capsys):
    out = tmp_path / "gap.json"
    result = gap.main(["models/nav3-oa.pt", "models/nav3-fafr.pt", "--agents", "3",
                       "--sets", "2", "--play-sets", "1", "--episodes", "3", "--out", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(result))
    cell = result["cells"][0]
    assert len(cell["ratios"]) == 2 and set(cell["models"]) == {"nav3-oa", "nav3-fafr"}
    text = capsys.readouterr().out
    assert "| 3 | nav3-fafr |" in text and "sets ≥ 1.15×" in text


@pytest.mark.parametrize("args, fragment", [
    (["models/missing.pt"], "models/missing.pt: no such model file"),
    (["models/nav3-oa.pt", "--agents", "3,x"], "--agents '3,x'"),
    (["models/nav3-oa.pt", "--sets", "2", "--play-sets", "3"], "play_sets 3"),
])
def test_bad_arguments_get_one_line(tmp_path, capsys, args, fragment):
    with pytest.raises(SystemExit):
        gap.main([*args, "--out", str(tmp_path / "x.json")])
    assert fragment in capsys.readouterr().err


def test_the_results_page_section(tmp_path):
    from agents.paper.results_page import _assignment_gap_section

    assert _assignment_gap_section(tmp_path) == []
    models = {"nav3-oa": {"agents": 30, "finished": 30, "at_fair": 12, "at_optimal": 24,
                          "at_both": 10, "differ": 16},
              "nav3-fafr": {"agents": 30, "finished": 30, "at_fair": 14, "at_optimal": 22,
                            "at_both": 10, "differ": 16}}
    data = {"models": ["models/nav3-oa.pt", "models/nav3-fafr.pt"],
            "labels": ["nav3-oa", "nav3-fafr"], "seeds": [1_000_000, 1_100_000],
            "play_sets": 1, "episodes": 10, "protocol": {},
            "cells": [{"agents": 3, "straight_oa_median": 2.0, "straight_fa_median": 2.8,
                       "ratios": [1.3, 1.5], "models": models, "differ": 18, "in_view": 9}]}
    (tmp_path / "nav-assignment-gap.json").write_text(json.dumps(data))
    text = "\n".join(_assignment_gap_section(tmp_path))
    assert "1.40–1.40× at the median" in text
    assert "| 3 | 2.00 | 2.80 | 1.300× | 1.400× | 1.500× | 2 of 2 | 30.0 % | 50.0 % |" in text
    # FA+FR: (14 - 10) / 16 on the fair goal, (22 - 10) / 16 on the min-sum one; OA: 2 / 16.
    assert "fair one for 25 % of its finishing agents at m = 3 (the OA model: 12 %)" in text
    assert "min-sum one for 75 %. It takes the min-sum goal 3.0 to 3.0 times" in text

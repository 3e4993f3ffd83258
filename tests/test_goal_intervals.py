"""The results page's goal tables: each numeric goal's 95 % interval over seeds x episodes."""

from __future__ import annotations

import numpy as np
import pytest

from agents.paper.results_page import _nav_goals, goal_interval, nav_goal_checks, ratio_interval


def test_ratio_interval_of_two_cells() -> None:
    rng = np.random.default_rng(0)
    a = (2.0 + 0.3 * rng.standard_normal((3, 100))).tolist()
    b = (1.6 + 0.3 * rng.standard_normal((3, 100))).tolist()
    value, lo, hi = ratio_interval(a, b, "mean")
    assert value == pytest.approx(np.mean(a) / np.mean(b))
    assert lo < value < hi and hi - lo < 0.2
    # Identical models: the ratio is 1 and, with shared episodes and seeds drawn alike, the
    # interval still has width (seeds are drawn on their own for each model).
    same, lo1, hi1 = ratio_interval(a, a, "median")
    assert same == pytest.approx(1.0) and lo1 < 1.0 < hi1
    # Deterministic: a fixed bootstrap seed.
    assert ratio_interval(a, b, "mean") == (value, lo, hi)
    with pytest.raises(ValueError, match="episode counts differ: 100 and 50"):
        ratio_interval(a, [row[:50] for row in b], "mean")


def _runs(values: dict[str, tuple[float, float, float]], seeds: int = 3) -> dict:
    """Runs of each variant whose 100 paper-protocol episodes at m = 3 have the given F, S, D
    plus seeded noise."""
    rng = np.random.default_rng(1)
    out = {}
    for variant, (f, s, d) in values.items():
        out[variant] = [{"evals": {"paper": {"by_m": {3: {"episodes": [
            {"fairness": f + 0.2 * rng.standard_normal(), "success_rate": float(rng.random() < s),
             "total_distance": d + 0.3 * rng.standard_normal()} for _ in range(100)]}}}}}
            for _ in range(seeds)]
    return out


def test_goal_table_with_intervals_and_the_misses_they_explain() -> None:
    runs = _runs({"RA": (1.5, 0.9, 5.0), "OA": (1.6, 0.99, 4.0), "FA": (1.7, 0.99, 4.1),
                  "FA+FR": (1.82, 0.985, 4.1)})
    means = {(3, v, k): float(np.mean([[x[m] for x in e["evals"]["paper"]["by_m"][3]["episodes"]]
                                        for e in entries])) * (100 if k == "success_mean" else 1)
             for v, entries in runs.items()
             for k, m in (("fairness_median", "fairness"), ("distance_median", "total_distance"),
                          ("success_mean", "success_rate"))}
    checks = {c["goal"]: c for c in nav_goal_checks(means, (3,))}
    got = goal_interval(checks["F(FA+FR) ≥ 1.15·F(OA)"], runs, "paper")
    assert got is not None and got[0] < checks["F(FA+FR) ≥ 1.15·F(OA)"]["value"] < got[1]
    assert goal_interval(checks["S(RA) the lowest"], runs, "paper") is None
    assert goal_interval(checks["F(FA+FR) ≥ 1.15·F(OA)"], runs, "other") is None
    table = "\n".join(_nav_goals(means, (3,), by_variant=runs))
    assert "| goal | m | ours | 95 % interval | met |" in table
    assert "| S(RA) the lowest | 3 | lowest: RA |  | yes |" in table
    # F: 1.82 / 1.6 = 1.14, a miss whose interval holds 1.15; the line names it.
    f_row = next(line for line in table.splitlines() if line.startswith("| F(FA+FR)"))
    assert f_row.endswith("| no |")
    assert "the bound inside the interval (F(FA+FR) ≥ 1.15·F(OA) at m = 3" in table
    # Without the runs, the table is the means' alone.
    assert _nav_goals(means, (3,))[0] == "| goal | m | ours | met |"

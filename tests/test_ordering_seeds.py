"""agents.paper.ordering_seeds: the paper's ordering counted over disjoint evaluation sets."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agents.paper import ordering_seeds as o
from agents.paper.results_page import nav_goal_checks

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [ROOT / "models" / f"nav3-{v}.pt" for v in ("ra", "oa", "fa", "fafr")]


def _row(m: int, variant: str, f: float, d: float, s: float, seed: int = 0) -> dict:
    return {"label": variant.lower(), "model": variant,
            "protocol": {"agents": m, "seed": seed, "episodes": 100, "name": "paper"},
            "summary": {"fairness_median": f, "distance_median": d, "success_mean": s}}


def _set(f_fr: float, s_fa: float = 0.99) -> list[dict]:
    return [_row(3, "RA", 1.5, 5.0, 0.90), _row(3, "OA", 1.6, 4.0, 0.995),
            _row(3, "FA", 1.7, 4.2, s_fa), _row(3, "FA+FR", f_fr, 4.2, 0.995)]


def test_sets_are_disjoint_and_above_every_set_used_for_a_choice() -> None:
    seeds = o.set_seeds(20, 100)
    episodes = [set(range(s, s + 1000 * 100, 1000)) for s in seeds]
    assert min(seeds) == 1_000_000
    assert all(not (a & b) for i, a in enumerate(episodes) for b in episodes[i + 1:])
    with pytest.raises(ValueError, match="sets 0"):
        o.set_seeds(0)
    with pytest.raises(ValueError, match="episodes 0"):
        o.set_seeds(3, 0)


def test_means_are_in_the_pages_units() -> None:
    means = o.means_of(_set(2.0))
    assert means[(3, "FA+FR", "success_mean")] == pytest.approx(99.5)
    assert means[(3, "OA", "fairness_median")] == 1.6
    with pytest.raises(ValueError, match="two OA models at m = 3"):
        o.means_of(_set(2.0) + [_row(3, "OA", 1.0, 1.0, 1.0)])


def test_each_goal_is_counted_over_the_sets() -> None:
    # Set 1: F ratio 2.0 / 1.6 = 1.25 (holds); set 2: 1.76 / 1.6 = 1.10 (fails), and there FA
    # has the lowest S instead of RA.
    result = o.ordering_over_sets({1: _set(2.0), 2: _set(1.76, s_fa=0.80)}, [3])
    goals = {g["goal"]: g for g in result["goals"]}
    f = goals["F(FA+FR) ≥ 1.15·F(OA)"]
    assert (f["sets"], f["met"]) == (2, 1)
    assert f["least"] == pytest.approx(1.10) and f["largest"] == pytest.approx(1.25)
    assert goals["S(RA) the lowest"]["counts"] == {"FA": 1, "RA": 1}
    assert goals["S(RA) the lowest"]["met"] == 1
    assert goals["D(FA+FR) ≤ 0.90·D(RA)"]["met"] == 2  # 4.2 / 5.0 = 0.84 on both
    assert goals["S(FA+FR) ≥ 99 %"]["met"] == 2
    # The same rules as the results page's goal table, set by set.
    page = nav_goal_checks(o.means_of(_set(1.76, s_fa=0.80)), (3,))
    assert {c["goal"]: c["met"] for c in page}["F(FA+FR) ≥ 1.15·F(OA)"] is False
    table = o.format_ordering(result)
    assert "| F(FA+FR) ≥ 1.15·F(OA) | 3 | 1 of 2 | 1.100× |" in table
    assert "lowest S: FA 1, RA 1" in table


def test_a_set_is_evaluated_once_and_then_read_from_the_cache(tmp_path) -> None:
    calls = []

    def fake(checkpoints, **kw):
        calls.append(kw)
        return [_row(m, v, 1.0, 1.0, 1.0, seed=kw["seed"]) | {"label": Path(c).stem}
                for m in kw["agents"] for c, v in zip(checkpoints, ("RA", "OA"), strict=True)]

    models = [tmp_path / "a.pt", tmp_path / "b.pt"]
    for m in models:
        m.write_bytes(b"")
    rows = o.evaluate_set(models, 1_000_000, 100, [3], tmp_path / "cache", evaluate=fake)
    assert calls == [{"agents": (3,), "episodes": 100, "seed": 1_000_000, "protocol": "paper",
                      "labels": ["a", "b"]}]
    again = o.evaluate_set(models, 1_000_000, 100, [3], tmp_path / "cache", evaluate=fake)
    assert again == rows and len(calls) == 1
    with pytest.raises(ValueError, match="seed-1000000.json: holds models"):
        o.evaluate_set(models[:1], 1_000_000, 100, [3], tmp_path / "cache", evaluate=fake)


def test_the_shipped_models_on_two_small_sets(tmp_path, capsys) -> None:
    out = tmp_path / "ordering.json"
    args = [*map(str, SHIPPED), "--sets", "2", "--episodes", "2", "--agents", "3",
            "--cache", str(tmp_path / "cache"), "--out", str(out)]
    result = o.main(args)
    assert json.loads(out.read_text()) == result
    assert result["seeds"] == [1_000_000, 1_002_000]
    assert {g["goal"] for g in result["goals"]} == {
        "F(FA+FR) ≥ 1.15·F(OA)", "D(FA+FR) ≤ 1.10·D(OA)", "D(FA+FR) ≤ 0.90·D(RA)",
        "S(RA) the lowest", "S(FA+FR) ≥ 99 %"}
    assert all(g["sets"] == 2 for g in result["goals"])
    cached = json.loads((tmp_path / "cache" / "seed-1002000.json").read_text())
    assert sorted(r["label"] for r in cached) == ["nav3-fa", "nav3-fafr", "nav3-oa", "nav3-ra"]
    assert "| S(FA+FR) ≥ 99 % | 3 |" in capsys.readouterr().out


def test_the_results_page_section(tmp_path) -> None:
    from agents.paper.results_page import _ordering_seeds_section

    assert _ordering_seeds_section(tmp_path) == []  # no measurement, no section
    result = o.ordering_over_sets(
        {1_000_000: _set(2.0), 1_100_000: _set(1.76), 1_200_000: _set(1.92)}, [3])
    result.update(models=["models/nav3-ra.pt", "models/nav3-fafr.pt"], episodes=100)
    (tmp_path / "nav-ordering-seeds.json").write_text(json.dumps(result))
    text = "\n".join(_ordering_seeds_section(tmp_path))
    assert "on 3 further disjoint sets of 100 episodes" in text
    assert "from 1,000,000 to 1,299,000" in text
    assert "--agents 3 --out" in text
    assert "| F(FA+FR) ≥ 1.15·F(OA) | 3 | 2 of 3 |" in text
    # The median of 1.25, 1.10 and 1.20, beside the paper's 2.09 / 1.86 at m = 3.
    assert "is 1.20× at m = 3" in text and "are 1.12× at the same m" in text
    # The reading follows the medians: 1.20 is no shortfall; 1.10 is one.
    assert "the gain is at least 1.15 at every m" in text
    low = o.ordering_over_sets({1_000_000: _set(1.76), 1_100_000: _set(1.72)}, [3])
    low.update(models=["models/nav3-ra.pt"], episodes=100)
    (tmp_path / "nav-ordering-seeds.json").write_text(json.dumps(low))
    assert "is below 1.15 on a typical set" in "\n".join(_ordering_seeds_section(tmp_path))


def _goal(goal: str, values: list[float], bound: float, at_least: bool, met: int) -> dict:
    return {"goal": goal, "m": 3, "sets": len(values), "met": met, "values": values,
            "bound": bound, "at_least": at_least}


def test_margins_of_a_goal_over_the_sets() -> None:
    import math
    import statistics

    result = {"goals": [
        _goal("F(FA+FR) ≥ 1.15·F(OA)", [1.10, 1.20, 1.30], 1.15, True, 2),
        _goal("D(FA+FR) ≤ 0.90·D(RA)", [0.80, 0.85, 0.90], 0.90, False, 3),
        _goal("S(FA+FR) ≥ 99 %", [98.0, 99.0, 100.0], 99.0, True, 2),
        _goal("D(FA+FR) ≤ 1.10·D(OA)", [1.0, 1.0], 1.10, False, 2),  # no spread: left out
        _goal("F(FA+FR) ≥ 1.15·F(OA)", [1.3], 1.15, True, 1) | {"m": 5},  # one set: left out
        {"goal": "S(RA) the lowest", "m": 3, "sets": 3, "met": 3, "counts": {"RA": 3}},
    ]}
    margins = o.goal_margins(result, paper={("F(FA+FR) ≥ 1.15·F(OA)", 3): 1.12})
    assert [(g["goal"], g["m"]) for g in margins] == [
        ("F(FA+FR) ≥ 1.15·F(OA)", 3), ("D(FA+FR) ≤ 0.90·D(RA)", 3), ("S(FA+FR) ≥ 99 %", 3)]
    f, d, s = margins
    z95 = statistics.NormalDist().inv_cdf(0.95)
    assert (f["mean"], f["sd"]) == (pytest.approx(1.2), pytest.approx(0.1))
    assert f["z"] == pytest.approx(0.5)
    assert f["expected"] == pytest.approx(3 * statistics.NormalDist().cdf(0.5))
    assert f["needed"] == pytest.approx(1.15 + z95 * 0.1)
    assert f["paper"] == 1.12 and "paper" not in d
    # An upper bound: the margin counts downwards and the needed mean lies below the bound.
    assert d["z"] == pytest.approx((0.90 - 0.85) / 0.05)
    assert d["needed"] == pytest.approx(0.90 - z95 * 0.05)
    # S: the spread scales as sqrt(p (1 - p)), 1 point at S = 99 %, so the needed S is where
    # the bound lies z95 of that narrower spread below it, and below 99 + z95 * 1.
    p = s["needed"] / 100
    spread = math.sqrt(p * (1 - p)) / math.sqrt(0.99 * 0.01)
    assert s["needed"] - z95 * spread == pytest.approx(99.0, abs=1e-6)
    assert 99.0 < s["needed"] < 99.0 + z95
    table = o.format_margins(margins)
    assert "| F(FA+FR) ≥ 1.15·F(OA) | 3 | 1.200× | 0.100× | +0.50 | 2.1 of 3 | 2 of 3 |" in table
    assert table.splitlines()[2].endswith("| 1.120× |")
    assert table.splitlines()[3].endswith("| |")  # no paper value for this goal


def test_the_results_page_gives_the_margins_and_the_papers_values(tmp_path) -> None:
    from agents.paper.results_page import _ordering_seeds_section

    result = o.ordering_over_sets(
        {1_000_000: _set(2.0), 1_100_000: _set(1.76), 1_200_000: _set(1.92)}, [3])
    result.update(models=["models/nav3-ra.pt"], episodes=100)
    f = next(g for g in result["goals"] if g["goal"].startswith("F("))
    assert f["values"] == pytest.approx([1.25, 1.10, 1.20]) and f["bound"] == 1.15
    (tmp_path / "nav-ordering-seeds.json").write_text(json.dumps(result))
    text = "\n".join(_ordering_seeds_section(tmp_path))
    assert "**How much margin each goal has.**" in text
    # The paper's nav table at m = 3: F 2.09 / 1.86 = 1.124, a miss. The fixture's D ratios
    # are the same on every set (no spread), so their goals have no margin row.
    assert "| 1.124× |" in text and "D(FA+FR) ≤ 0.90·D(RA) | 3 | 0.840×" not in text
    assert "misses" in text and "F(FA+FR) ≥ 1.15·F(OA) at m = 3: 1.124×" in text

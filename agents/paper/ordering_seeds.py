"""The paper's navigation ordering on many sets of evaluation episodes: how often each of its
goals holds for one set of models when only the evaluation episodes change.

The results page evaluates every model on one set of 100 episodes; a goal that holds there by
a small margin can fail on another set. This evaluates the same models (for instance the
shipped seed-0 models) under the paper protocol on ``--sets`` disjoint sets of episodes and
counts, for every goal of the page's goal table (:func:`agents.paper.results_page.nav_goal_checks`)
and every agent count, the sets on which it holds, with the least, median and largest value.

Set j's episode k is seeded ``1,000,000 + j * 1000 * episodes + 1000 k``: the sets are disjoint
from each other and from every episode the page, its second set and the protocol search use
(all seeded below 1,000,000), so none of them was used for any choice.

Run as::

    python -m agents.paper.ordering_seeds models/nav3-ra.pt models/nav3-oa.pt \\
        models/nav3-fa.pt models/nav3-fafr.pt --sets 20 --cache runs/ordering \\
        --out results/reproduce/nav-ordering-seeds.json

Each set's evaluation is kept in ``--cache`` (the JSON ``pymunk-fair eval --json`` writes), so
an interrupted run resumes; a cached file of other models or another protocol is refused.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..files import write_json
from ._measure import write_result
from .results_page import goal_value, nav_goal_checks

__all__ = ["FIRST_SET_SEED", "HOLD_SHARE", "evaluate_set", "format_margins", "format_ordering",
           "goal_margins", "means_of", "ordering_over_sets", "set_seeds"]

#: The seed of set 0's first episode.
FIRST_SET_SEED = 1_000_000
#: Keys of an evaluation summary the goals read, and the scale the page shows them in.
_KEYS = {"fairness_median": 1.0, "distance_median": 1.0, "success_mean": 100.0}


def set_seeds(sets: int, episodes: int = 100) -> list[int]:
    """The evaluation seeds of ``sets`` disjoint sets of ``episodes`` episodes each."""
    if sets < 1:
        raise ValueError(f"sets {sets}: expected at least 1")
    if episodes < 1:
        raise ValueError(f"episodes {episodes}: expected at least 1")
    return [FIRST_SET_SEED + j * 1000 * episodes for j in range(sets)]


def means_of(rows: Sequence[dict[str, Any]]) -> dict[tuple, float]:
    """``(m, variant, key) -> value`` of one set's evaluation rows (S in percent), the form
    :func:`~agents.paper.results_page.nav_goal_checks` reads. Two rows of one variant at one m
    (two models of the same variant) are refused: the goals compare one model per variant."""
    means: dict[tuple, float] = {}
    for row in rows:
        m, variant = int(row["protocol"]["agents"]), row["model"]
        for key, scale in _KEYS.items():
            if (m, variant, key) in means:
                raise ValueError(f"two {variant} models at m = {m}: evaluate one model per "
                                 "variant")
            means[(m, variant, key)] = scale * float(row["summary"][key])
    return means


def evaluate_set(checkpoints: Sequence[Path], seed: int, episodes: int, counts: Sequence[int],
                 cache: Path | None = None,
                 evaluate: Callable[..., list[dict[str, Any]]] | None = None
                 ) -> list[dict[str, Any]]:
    """The paper-protocol evaluation of ``checkpoints`` on the set seeded ``seed`` (one row per
    checkpoint and agent count), read from ``cache/seed-SEED.json`` when it is there."""
    from ..api import row_labels

    labels = row_labels(checkpoints, None)  # eval's own labels, as its --json records them
    path = None if cache is None else Path(cache) / f"seed-{seed}.json"
    if path is not None and path.is_file():
        rows = json.loads(path.read_text())
        got = sorted({r["label"] for r in rows})
        protocols = {(r["protocol"]["seed"], r["protocol"]["episodes"],
                      r["protocol"].get("name")) for r in rows}
        if got != sorted(labels) or protocols != {(seed, episodes, "paper")}:
            raise ValueError(f"{path}: holds models {got} on {sorted(protocols)}, not "
                             f"{sorted(labels)} on seed {seed}, {episodes} episodes, the paper "
                             "protocol; remove it or use another --cache")
        return rows
    if evaluate is None:
        from ..api import evaluate_checkpoints as evaluate
    rows = evaluate(list(checkpoints), agents=tuple(counts), episodes=episodes, seed=seed,
                    protocol="paper", labels=labels)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, rows)
    return rows


def ordering_over_sets(per_set: dict[int, Sequence[dict[str, Any]]],
                       counts: Sequence[int]) -> dict[str, Any]:
    """For every goal and m: on how many sets it holds, with the least, median and largest
    value (numeric goals) or how often each variant had the lowest S."""
    found: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for rows in per_set.values():
        for check in nav_goal_checks(means_of(rows), tuple(counts)):
            found.setdefault((check["goal"], check["m"]), []).append(check)
    goals = []
    for (goal, m), checks in found.items():
        entry: dict[str, Any] = {"goal": goal, "m": m, "sets": len(checks),
                                 "met": sum(c["met"] for c in checks)}
        values = [c["value"] for c in checks]
        if all(isinstance(v, float) for v in values):
            entry.update(least=min(values), median=statistics.median(values),
                         largest=max(values), values=values)
            if "bound" in checks[0]:
                entry.update(bound=checks[0]["bound"], at_least=checks[0]["at_least"])
        else:
            entry["counts"] = {v: values.count(v) for v in sorted(set(values))}
        goals.append(entry)
    return {"seeds": sorted(per_set), "agents": list(counts), "goals": goals}


def format_ordering(result: dict[str, Any]) -> str:
    """The table: one row per goal and m."""
    lines = ["| goal | m | sets where it holds | least | median | largest |",
             "|---|---|---|---|---|---|"]
    for g in result["goals"]:
        held = f"{g['met']} of {g['sets']}"
        if "counts" in g:
            lowest = ", ".join(f"{v} {n}" for v, n in g["counts"].items())
            lines.append(f"| {g['goal']} | {g['m']} | {held} | lowest S: {lowest} | | |")
            continue
        cells = " | ".join(goal_value(g["goal"], g[k]) for k in ("least", "median", "largest"))
        lines.append(f"| {g['goal']} | {g['m']} | {held} | {cells} |")
    return "\n".join(lines)


#: The share of sets on which a goal should hold for :func:`goal_margins`' "needed" value.
HOLD_SHARE = 0.95


def goal_margins(result: dict[str, Any],
                 paper: dict[tuple[str, int], float] | None = None) -> list[dict[str, Any]]:
    """How far each numeric goal of :func:`ordering_over_sets` is from holding on (almost)
    every set: one dict per goal and m with the mean and standard deviation of its value over
    the sets, the margin ``z`` (mean less the bound, in standard deviations, positive on the
    goal's side), the sets on which a normal spread of that mean and deviation would have it
    hold (``expected``) beside the sets where it held, and ``needed``: the mean a model must
    reach for the goal to hold on :data:`HOLD_SHARE` of the sets of this many episodes, the
    spread being the same. ``paper`` maps (goal, m) to the paper's own value, where its table
    gives one. Goals measured on fewer than 2 sets, or with no spread, are left out."""
    dist = statistics.NormalDist()
    z_hold = dist.inv_cdf(HOLD_SHARE)
    out = []
    for g in result["goals"]:
        values = g.get("values")
        if values is None or "bound" not in g or len(values) < 2:
            continue
        mean, sd = statistics.fmean(values), statistics.stdev(values)
        if sd == 0:
            continue
        side = 1.0 if g["at_least"] else -1.0
        z = side * (mean - g["bound"]) / sd
        if g["goal"].startswith("S(") and 0 < mean < 100:
            needed = _success_needed(mean, sd, g["bound"], z_hold)
        else:
            needed = g["bound"] + side * z_hold * sd
        entry = {"goal": g["goal"], "m": g["m"], "bound": g["bound"],
                 "at_least": g["at_least"], "sets": g["sets"], "met": g["met"],
                 "mean": mean, "sd": sd, "z": z, "expected": g["sets"] * dist.cdf(z),
                 "needed": needed}
        if paper is not None and (g["goal"], g["m"]) in paper:
            entry["paper"] = paper[(g["goal"], g["m"])]
        out.append(entry)
    return out


def _success_needed(mean: float, sd: float, bound: float, z_hold: float) -> float:
    """The S (percent) whose sets clear ``bound`` with margin ``z_hold``, where the spread of a
    success rate scales as sqrt(p (1 - p)) (binomial): at S = ``mean`` it is ``sd``. Found by
    bisection on [bound, 100]; near 100 % the spread narrows, so the same sd would overstate
    the S needed."""
    p = mean / 100
    k = sd / 100 / math.sqrt(p * (1 - p))
    lo, hi = bound / 100, 1.0
    for _ in range(60):
        mid = (lo + hi) / 2
        if mid - z_hold * k * math.sqrt(mid * (1 - mid)) < bound / 100:
            lo = mid
        else:
            hi = mid
    return 100 * hi


def format_margins(margins: Sequence[dict[str, Any]]) -> str:
    """:func:`goal_margins` as a table (S in percent, ratios with a ×)."""
    paper = any("paper" in g for g in margins)
    head = ("| goal | m | mean over the sets | standard deviation over the sets | margin (sd) "
            "| sets where it holds: expected | measured "
            f"| mean needed to hold on {100 * HOLD_SHARE:.0f} % of sets |"
            + (" the paper's value |" if paper else ""))
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for g in margins:

        def show(x: float, goal: str = g["goal"]) -> str:
            return goal_value(goal, x)

        row = (f"| {g['goal']} | {g['m']} | {show(g['mean'])} | {show(g['sd'])} | "
               f"{g['z']:+.2f} | {g['expected']:.1f} of {g['sets']} | {g['met']} of {g['sets']} "
               f"| {show(g['needed'])} |")
        if paper:
            row += f" {show(g['paper'])} |" if "paper" in g else " |"
        lines.append(row)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    doc = __doc__ or ""
    parser = argparse.ArgumentParser(description=" ".join(doc.split("\n\n")[0].split()))
    parser.add_argument("checkpoints", nargs="+", type=Path,
                        help="one model per variant (RA, OA, FA, FA+FR), files or run folders")
    parser.add_argument("--sets", type=int, default=20, help="sets of evaluation episodes")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per set")
    parser.add_argument("--agents", default="3,5,7,10", help="agent counts, comma separated")
    parser.add_argument("--cache", type=Path, help="folder keeping each set's evaluation")
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    args = parser.parse_args(argv)
    try:
        seeds = set_seeds(args.sets, args.episodes)
        counts = [int(x) for x in args.agents.split(",") if x.strip()]
    except ValueError as exc:
        parser.error(str(exc))
    for c in args.checkpoints:
        if not c.exists():
            parser.error(f"{c}: no such checkpoint or run folder")
    per_set = {s: evaluate_set(args.checkpoints, s, args.episodes, counts, args.cache)
               for s in seeds}
    result = ordering_over_sets(per_set, counts)
    result["models"] = [str(c) for c in args.checkpoints]
    result["episodes"] = args.episodes
    write_result(args.out, result, indent=1)
    print(format_ordering(result))
    print()
    print(format_margins(goal_margins(result)))
    return result


if __name__ == "__main__":
    main()

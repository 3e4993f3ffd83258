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
import statistics
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..files import write_json
from .results_page import nav_goal_checks

__all__ = ["FIRST_SET_SEED", "evaluate_set", "format_ordering", "means_of", "ordering_over_sets",
           "set_seeds"]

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
                         largest=max(values))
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
        unit = " %" if g["goal"].startswith("S(") else "×"
        digits = 1 if unit == " %" else 3
        cells = " | ".join(f"{g[k]:.{digits}f}{unit}" for k in ("least", "median", "largest"))
        lines.append(f"| {g['goal']} | {g['m']} | {held} | {cells} |")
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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(format_ordering(result))
    return result


if __name__ == "__main__":
    main()

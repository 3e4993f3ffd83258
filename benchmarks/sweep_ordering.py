"""Does any recipe of the sweep make the paper's navigation ordering hold on most evaluation sets?

Each RUN folder is a finished nav3 FA+FR ``pymunk-fair train`` run (the recipe sweep's,
``benchmarks/recipe_sweep.py``). Its final model (the folder's, as ``pymunk-fair eval`` reads
it) takes the place of the shipped FA+FR model beside the shipped RA, OA and FA models on the
ordering's 20 sets (``python -m agents.paper.ordering_seeds``: the paper protocol, set j's
episode k seeded 1,000,000 + 100,000 j + 1000 k), and the goals are counted as there::

    python benchmarks/sweep_ordering.py runs/sweep/*-s? --shipped-cache runs/ordering \\
        --cache runs/sweep-ordering --json benchmarks/results/sweep-ordering.json

``--shipped-cache`` is the ``--cache`` folder of an ``ordering_seeds`` run of the four
shipped models: the RA, OA and FA rows of a set are taken from it when it holds that set
(an evaluation is deterministic, so they are the rows this would compute), and only the run's
model is evaluated. Each run's sets are cached in ``--cache/RUN/``, so an interrupted
measurement continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

from agents.api import evaluate_checkpoints, row_labels
from agents.files import write_json
from agents.paper.ordering_seeds import evaluate_set, ordering_over_sets, set_seeds

SHIPPED = [Path("models/nav3-ra.pt"), Path("models/nav3-oa.pt"), Path("models/nav3-fa.pt")]
COUNTS = (3, 5, 7, 10)


def _evaluator(shipped_cache: Path | None):
    """An ``evaluate`` for :func:`evaluate_set` that reads the shipped models' rows of a set
    from ``shipped_cache`` when it holds them and evaluates the rest."""

    def evaluate(checkpoints, agents, episodes, seed, protocol, labels):
        kept: list[dict[str, Any]] = []
        path = None if shipped_cache is None else shipped_cache / f"seed-{seed}.json"
        if path is not None and path.is_file():
            shipped = set(row_labels(SHIPPED, None))
            kept = [r for r in json.loads(path.read_text()) if r["label"] in shipped]
        have = {r["label"] for r in kept}
        todo = [(c, label) for c, label in zip(checkpoints, labels, strict=True)
                if label not in have]
        rows = evaluate_checkpoints([c for c, _ in todo], agents=agents, episodes=episodes,
                                    seed=seed, protocol=protocol,
                                    labels=[label for _, label in todo]) if todo else []
        return kept + rows

    return evaluate


def measure(run: Path, cache: Path, shipped_cache: Path | None, sets: int = 20,
            episodes: int = 100) -> dict[str, Any]:
    """The ordering over ``sets`` sets with ``run``'s model as FA+FR."""
    models = [*SHIPPED, run]
    per_set = {s: evaluate_set(models, s, episodes, COUNTS, cache / run.name,
                               evaluate=_evaluator(shipped_cache))
               for s in set_seeds(sets, episodes)}
    result = ordering_over_sets(per_set, COUNTS)
    result["models"] = [m.as_posix() for m in models]
    return result


def summary(results: dict[str, dict[str, Any]]) -> str:
    """Per run: median F ratio (sets where it is ≥ 1.15) at each m, and FA+FR's S goals."""
    keys = [("F(FA+FR) ≥ 1.15·F(OA)", m) for m in COUNTS] + [("S(FA+FR) ≥ 99 %", 3),
                                                               ("S(FA+FR) ≥ 96 %", 10)]
    lines = ["| run | " + " | ".join(f"F ratio m = {m}" for m in COUNTS)
             + " | S m = 3 | S m = 10 |", "|---|" + "---|" * len(keys)]
    for name, result in results.items():
        goals = {(g["goal"], g["m"]): g for g in result["goals"]}
        cells = []
        for key in keys:
            g = goals[key]
            value = (f"{g['median']:.2f}×" if key[0].startswith("F")
                     else f"{g['median']:.1f} %")
            cells.append(f"{value} ({g['met']} of {g['sets']})")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    # Per variant: the mean over its seeds of the median F ratio at each m.
    variants: dict[str, list[dict[str, Any]]] = {}
    for name, result in results.items():
        variants.setdefault(name.rsplit("-s", 1)[0], []).append(result)
    lines += ["", "| variant | seeds | " + " | ".join(f"mean median F ratio m = {m}"
                                                     for m in COUNTS) + " |",
              "|---|---|" + "---|" * len(COUNTS)]
    for variant, rs in variants.items():
        means = []
        for m in COUNTS:
            meds = [next(g["median"] for g in r["goals"]
                         if g["goal"].startswith("F(FA+FR)") and g["m"] == m) for r in rs]
            means.append(f"{statistics.mean(meds):.3f}×")
        lines.append(f"| {variant} | {len(rs)} | " + " | ".join(means) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("runs", nargs="+", type=Path, help="finished nav3 FA+FR run folders")
    parser.add_argument("--cache", type=Path, required=True, help="folder of per-set caches")
    parser.add_argument("--shipped-cache", type=Path,
                        help="ordering_seeds --cache folder of the four shipped models")
    parser.add_argument("--json", type=Path, required=True, help="JSON file to write")
    parser.add_argument("--sets", type=int, default=20, help="sets of evaluation episodes")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per set")
    args = parser.parse_args(argv)
    if args.sets < 1 or args.episodes < 1:
        parser.error(f"--sets {args.sets} --episodes {args.episodes}: expected at least 1 each")
    for run in args.runs:
        if not (run / "result.json").is_file():
            parser.error(f"{run}: not a finished run folder (no result.json)")
    if args.shipped_cache is not None and not args.shipped_cache.is_dir():
        parser.error(f"--shipped-cache {args.shipped_cache}: no such folder")
    results = {}
    for run in args.runs:
        results[run.name] = measure(run, args.cache, args.shipped_cache, args.sets,
                                    args.episodes)
        write_json(args.json, results)  # as they come
        print(f"{run.name} done", file=sys.stderr, flush=True)
    print(summary(results))
    return results


if __name__ == "__main__":
    main()

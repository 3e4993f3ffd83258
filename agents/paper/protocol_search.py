"""Find an evaluation protocol the way the navigation one was found: the arena side, episode
length and D/T rule under which the paper's **OA** rows are matched.

The paper does not state its evaluation arena or episode length. For navigation, running the
authors' code with their shipped weights showed that its table needs a 3 x 3 arena and 50-step
episodes. For formations no weights ship, so this search evaluates our OA models over a grid of
arena sides and episode lengths, scores each cell by how far its median T and D (measured both
ways: at finishing, and at the first pass of the shape test) fall from the paper's OA rows at
the reference counts, and reports the cell with the smallest error. F is not scored: it is
what a model learns, not a property of the protocol.

The search uses its own episode seed (:data:`SEARCH_SEED`), so the episodes behind every
reported result (:data:`agents.paper.experiments.EVAL_SEED`) were never used for this choice.

Run as ``python -m agents.paper.protocol_search RUN_FOLDER ... --out FILE.json``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["SEARCH_SEED", "protocol_error", "search_protocol"]

#: Episode seed of the search (episode k: SEARCH_SEED + 1000 k); no result is reported on it.
SEARCH_SEED = 300_000

#: The grid searched: arena sides and episode lengths.
WORLD_SIZES = (2.0, 2.5, 3.0)
EPISODE_LENGTHS = (25, 50)
#: D/T rules: the summary keys of T and D under each.
RULES = {"finish": ("time_median", "distance_median"),
         "first_pass": ("pass_time_median", "pass_distance_median")}


def protocol_error(
    ours: dict[int, dict[str, float]], paper: dict[int, tuple[float, float]], rule: str
) -> float:
    """Mean relative error |ours / paper - 1| of median T and D over the agent counts.

    ``ours``: agent count -> an evaluation summary (median over seeds of each key);
    ``paper``: agent count -> the paper's (T, D); ``rule``: a key of :data:`RULES`.
    """
    t_key, d_key = RULES[rule]
    errors = []
    for m, (t_paper, d_paper) in paper.items():
        errors.append(abs(ours[m][t_key] / t_paper - 1.0))
        errors.append(abs(ours[m][d_key] / d_paper - 1.0))
    return float(sum(errors) / len(errors))


def search_protocol(
    run_folders: list[Path],
    table: str = "formation",
    variant: str = "OA",
    counts: tuple[int, ...] = (3, 5),
    episodes: int = 100,
    seed: int = SEARCH_SEED,
) -> dict[str, Any]:
    """Evaluate each run's ``final.pt`` on the grid; returns every cell's numbers and error.

    Every run must be of ``variant``; the cell's value of a metric is the mean over runs of
    each run's median.
    """
    import torch

    from pymunk_fair.scenario import Scenario

    from ..evaluate import evaluate_policy
    from ..policy import load_policy
    from .paper_results import PAPER_TABLES

    torch.set_num_threads(1)
    paper_rows = {m: PAPER_TABLES[table][(m, variant)] for m in counts}
    paper = {m: (row[2], row[3]) for m, row in paper_rows.items()}
    models = []
    for folder in run_folders:
        policy, payload = load_policy(Path(folder) / "final.pt")
        trained_on = Scenario.model_validate(payload["scenario"])
        if trained_on.reward.variant != variant:
            raise ValueError(f"{folder}: trained {trained_on.reward.variant}, expected {variant}")
        models.append((str(folder), policy, trained_on))
    keys = ("fairness_median", "success_mean", "shape_success_mean",
            *RULES["finish"], *RULES["first_pass"])
    cells = []
    for size in WORLD_SIZES:
        for length in EPISODE_LENGTHS:
            per_count: dict[int, dict[str, float]] = {}
            for m in counts:
                summaries = [
                    evaluate_policy(model, sc, episodes=episodes, seed=seed, n_agents=m,
                                    world_size=size, episode_length=length)["summary"]
                    for _, model, sc in models
                ]
                per_count[m] = {k: float(sum(s[k] for s in summaries) / len(summaries))
                                for k in keys}
            cells.append({
                "world_size": size, "episode_length": length,
                "by_count": {str(m): v for m, v in per_count.items()},
                "error": {rule: protocol_error(per_count, paper, rule) for rule in RULES},
            })
    best = min(((c, rule) for c in cells for rule in RULES), key=lambda x: x[0]["error"][x[1]])
    return {
        "table": table, "variant": variant, "counts": list(counts), "episodes": episodes,
        "seed": seed, "runs": [name for name, _, _ in models],
        "paper": {str(m): {"F": r[0], "S": r[1], "T": r[2], "D": r[3]}
                  for m, r in paper_rows.items()},
        "cells": cells,
        "best": {"world_size": best[0]["world_size"],
                 "episode_length": best[0]["episode_length"], "rule": best[1],
                 "error": best[0]["error"][best[1]]},
    }


def format_search(result: dict[str, Any]) -> str:
    """The search as a Markdown table: one row per cell and rule."""
    counts = result["counts"]
    head = "| arena | steps | D/T rule | " + " | ".join(
        f"T m={m} | D m={m}" for m in counts) + " | mean error |"
    lines = [head, "|" + "---|" * (4 + 2 * len(counts))]
    paper = result["paper"]
    lines.append("| paper | | | " + " | ".join(
        f"{paper[str(m)]['T']:.2f} | {paper[str(m)]['D']:.2f}" for m in counts) + " | |")
    for c in result["cells"]:
        for rule, (t_key, d_key) in RULES.items():
            vals = " | ".join(f"{c['by_count'][str(m)][t_key]:.2f} | "
                              f"{c['by_count'][str(m)][d_key]:.2f}" for m in counts)
            err = c["error"][rule]
            mark = " **(chosen)**" if (c["world_size"], c["episode_length"], rule) == (
                result["best"]["world_size"], result["best"]["episode_length"],
                result["best"]["rule"]) else ""
            lines.append(f"| {c['world_size']:g} x {c['world_size']:g} | {c['episode_length']} "
                         f"| {rule.replace('_', ' ')} | {vals} | {100 * err:.1f} %{mark} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from ._measure import measurement_main

    result = measurement_main(__doc__, "run folders holding final.pt",
                              lambda runs, episodes: search_protocol(runs, episodes=episodes),
                              format_search, argv)
    best = result["best"]
    print(f"chosen: {best['world_size']:g} x {best['world_size']:g} arena, "
          f"{best['episode_length']}-step episodes, D/T {best['rule']}, "
          f"mean error {100 * best['error']:.1f} %")


if __name__ == "__main__":
    main()

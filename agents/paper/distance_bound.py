"""The least total distance D any policy can score on the formation evaluation episodes: a
straight-line bound, to read the paper's formation D against.

An agent finishes within the goal threshold (0.05) of an expected position that no other agent
holds, so its path is at least its straight-line distance to that position less the threshold.
Summed over the agents, the least such total over all one-to-one matchings of agents to
expected positions (a min-sum assignment, ``scipy.optimize.linear_sum_assignment``) bounds D at
finishing from below, for every episode in which every agent finishes. The expected positions
are those of the reset (the fixed ring of ``formation.phase: agents``, the shapes' fixed
points).

The bound is computed on the very episodes of the results page (the formation protocol: a
2 x 2 arena, 50-step episodes, episode k seeded 100000 + 1000 k), so a paper D below its median
cannot be matched within 10 % by any policy on them: their starts lie farther from the shape
than the paper's did.

Run as ``python -m agents.paper.distance_bound --out FILE.json [--episodes 100]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ..protocols import PAPER_FORMATION
from ._measure import write_result
from .experiments import EVAL_SEED

__all__ = ["distance_bounds", "episode_bounds", "format_bounds"]

#: (shape, agent counts): the formation experiment's evaluations.
CELLS = (("circle", (3, 5, 7, 10)), ("line", (5,)), ("arrow", (5,)), ("infinity", (5,)))


def episode_bounds(scenario: str, n_agents: int, episodes: int = 100, seed: int = EVAL_SEED,
                   world_size: float = PAPER_FORMATION["world_size"],
                   episode_length: int = PAPER_FORMATION["episode_length"]) -> np.ndarray:
    """``(episodes,)`` straight-line bounds on D at finishing, episode k seeded
    ``seed + 1000 k`` exactly as :func:`agents.evaluate.evaluate_policy` seeds it."""
    from scipy.optimize import linear_sum_assignment

    import pymunk_fair
    from pymunk_fair.vector import make_vector_env

    from ..evaluate import eval_scenario

    sc = eval_scenario(pymunk_fair.load_scenario(scenario), n_agents, world_size,
                       episode_length)
    if sc.formation is None:
        raise ValueError(f"{scenario}: not a formation scenario")
    envs = make_vector_env(sc, episodes, seed=seed)
    envs.reset()
    core = envs.core
    bounds = np.empty(episodes)
    for k in range(episodes):
        gaps = np.linalg.norm(core.pos[k][:, None, :] - core.layouts[k].targets[None], axis=-1)
        rows, cols = linear_sum_assignment(gaps)
        bounds[k] = np.maximum(gaps[rows, cols] - sc.goals.threshold, 0.0).sum()
    envs.close()
    return bounds


def distance_bounds(episodes: int = 100, seed: int = EVAL_SEED) -> dict[str, Any]:
    """Median and mean bound of every cell of :data:`CELLS`, beside the paper's D."""
    from .paper_results import PAPER_TABLES

    paper = PAPER_TABLES["formation"]
    shapes = PAPER_TABLES["formation-shapes"]
    cells = []
    for shape, counts in CELLS:
        for m in counts:
            b = episode_bounds(f"formation-{shape}", m, episodes, seed)
            table = paper if shape == "circle" else shapes
            key = m if shape == "circle" else shape
            cells.append({
                "shape": shape, "agents": m, "median": float(np.median(b)),
                "mean": float(b.mean()),
                "paper_d": {v: table[(key, v)][3] for v in ("OA", "FA", "FA+FR")
                            if (key, v) in table},
            })
    return {"episodes": episodes, "seed": seed, **PAPER_FORMATION, "cells": cells}


def format_bounds(result: dict[str, Any],
                  ours: dict[tuple[str, int], float] | None = None) -> str:
    """The bounds beside the paper's D as a Markdown table; ``ours``: (shape, m) -> our
    FA+FR median D at finishing (the mean over seeds), shown as a last column when given."""
    head = "| shape | m | bound on D (median) | paper D (÷ bound): OA | FA | FA+FR |"
    rule = "|---|---|---|---|---|---|"
    if ours is not None:
        head, rule = head + " ours FA+FR D (÷ bound) |", rule + "---|"
    lines = [head, rule]

    def ratio(x: float | None, cell: dict[str, Any]) -> str:
        if x is None:
            return "–"
        below = ", below" if x < cell["median"] else ""
        return f"{x:.2f} ({x / cell['median']:.2f}×{below})"

    for c in result["cells"]:
        row = (f"| {c['shape']} | {c['agents']} | {c['median']:.2f} | "
               + " | ".join(ratio(c["paper_d"].get(v), c) for v in ("OA", "FA", "FA+FR"))
               + " |")
        if ours is not None:
            row += f" {ratio(ours.get((c['shape'], c['agents'])), c)} |"
        lines.append(row)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per cell")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes}: expected at least 1")
    result = distance_bounds(args.episodes)
    write_result(args.out, result, indent=1)
    print(format_bounds(result))


if __name__ == "__main__":
    main()

"""How much of the fair assignment's fairness the navigation models realise.

Two measurements on the ordering's evaluation sets (:mod:`agents.paper.ordering_seeds`: the
paper protocol, set j's episode k seeded ``1,000,000 + 100,000 j + 1000 k``):

* **Straight lines.** At every episode's reset, the min-sum (OA) and the lexicographic min-max
  (FA) assignments of the agents to the goals, each agent's path taken as its straight-line
  distance to its goal less the goal threshold. F of those distances, median over a set's
  episodes, and the ratio F(FA) / F(OA) per set: the fairness gain over OA that agents which
  went straight to the fair assignment of their starts would show.
* **Which goal each agent ends on.** Each model played greedily on the same episodes (no
  assignment at evaluation: an agent finishes on any free goal). Of the agents that finish,
  the share that finish on their goal of the reset's fair assignment and of its min-sum one.

Run as::

    python -m agents.paper.assignment_gap models/nav3-oa.pt models/nav3-fa.pt \\
        models/nav3-fafr.pt --out results/reproduce/nav-assignment-gap.json
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..protocols import PAPER
from ._measure import models_parser, nav_episodes, parse_models, write_result
from .ordering_seeds import set_seeds

__all__ = ["finishing_goals", "format_gap", "reset_assignments", "straight_line_fairness"]

def reset_assignments(core: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per env of a freshly reset core: the straight-line cost (B, N, G) (distance to each
    goal less the threshold, at least 0), and its min-sum and lexicographic min-max
    assignments, each (B, N)."""
    from pymunk_fair.assign import fair_assignment, optimal_assignment

    threshold = core.scenario.goals.threshold
    cost = np.stack([np.linalg.norm(core.pos[k][:, None, :] - core.layouts[k].targets[None],
                                    axis=-1) for k in range(core.num_envs)])
    cost = np.maximum(cost - threshold, 0.0)
    optimal = np.stack([optimal_assignment(c) for c in cost])
    fair = np.stack([fair_assignment(c) for c in cost])
    return cost, optimal, fair


def straight_line_fairness(n_agents: int, seed: int, episodes: int = 100) -> dict[str, float]:
    """Median F over the set's episodes of the straight-line distances under the reset's
    min-sum (``oa``) and fair (``fa``) assignments, their ratio, and the agents to which the
    two give different goals (``differ``), of them those that see their fair goal at the
    reset (``in_view``: in an ego goal slot or within the sensing radius)."""
    from pymunk_fair.fairness import fairness_indices

    sc, envs, _ = nav_episodes(n_agents, episodes, seed)
    cost, optimal, fair = reset_assignments(envs.core)
    rows = np.arange(n_agents)
    f_oa = fairness_indices(np.stack([c[rows, a] for c, a in zip(cost, optimal, strict=True)]))
    f_fa = fairness_indices(np.stack([c[rows, a] for c, a in zip(cost, fair, strict=True)]))
    oa, fa = float(np.median(f_oa)), float(np.median(f_fa))
    # In view at the reset: among the ego vector's goal slots (the nearest goals: none is
    # held yet) or a goal node of the agent's graph (within the sensing radius).
    distance = cost + sc.goals.threshold  # where the cost was not clipped at 0
    fair_distance = np.take_along_axis(distance, fair[:, :, None], axis=2)[:, :, 0]
    nearer = (distance < fair_distance[:, :, None]).sum(axis=2)
    in_view = (nearer < sc.observation.ego_goals) | (
        fair_distance <= sc.observation.sensing_radius)
    differ = fair != optimal
    return {"oa": oa, "fa": fa, "ratio": fa / oa, "differ": int(differ.sum()),
            "in_view": int((in_view & differ).sum())}


def finishing_goals(checkpoint: Path, n_agents: int, seed: int,
                    episodes: int = 100) -> dict[str, int]:
    """Counts over the set's agents: ``agents``, ``finished`` (on some goal when the episode
    ended), ``at_fair`` and ``at_optimal`` (finished on its goal of the reset's fair, or
    min-sum, assignment), ``at_both`` (on a goal both give it) and ``differ`` (finished, with
    two different goals in the two assignments)."""
    from ..evaluate import play_without_reset
    from ..policy import load_policy

    policy, _ = load_policy(checkpoint)
    _, envs, obs = nav_episodes(n_agents, episodes, seed)
    core = envs.core
    _, optimal, fair = reset_assignments(core)
    held = np.full((episodes, n_agents), -1, dtype=np.int64)
    running = np.ones(episodes, dtype=bool)
    # Each env's goals are read at the step its episode ends (no env is reset).
    for out in play_without_reset(policy, envs, obs):
        ended = running & (out.all_done | out.time_up)
        held[ended] = core.held[ended]
        running &= ~ended
        if not running.any():
            break
    done = held >= 0
    return {"agents": int(held.size), "finished": int(done.sum()),
            "at_fair": int((done & (held == fair)).sum()),
            "at_optimal": int((done & (held == optimal)).sum()),
            "at_both": int((done & (held == fair) & (held == optimal)).sum()),
            "differ": int((done & (fair != optimal)).sum())}


def assignment_gap(checkpoints: Sequence[Path], counts: Sequence[int], sets: int = 20,
                   play_sets: int = 5, episodes: int = 100,
                   labels: Sequence[str] | None = None) -> dict[str, Any]:
    """Straight-line F on ``sets`` ordering sets and the finishing goals of every model on
    the first ``play_sets`` of them, at every agent count (models named ``labels``, by
    default as ``pymunk-fair eval`` names them)."""
    from ..api import row_labels

    if not 1 <= play_sets <= sets:
        raise ValueError(f"play_sets {play_sets}: expected 1 to sets ({sets})")
    seeds = set_seeds(sets, episodes)
    labels = row_labels(checkpoints, labels)
    cells = []
    for m in counts:
        lines = [straight_line_fairness(m, s, episodes) for s in seeds]
        ratios = [line["ratio"] for line in lines]
        models = {}
        for label, path in zip(labels, checkpoints, strict=True):
            totals: dict[str, int] = {}
            for s in seeds[:play_sets]:
                for key, value in finishing_goals(Path(path), m, s, episodes).items():
                    totals[key] = totals.get(key, 0) + value
            models[label] = totals
        cells.append({
            "agents": m,
            "straight_oa_median": statistics.median(line["oa"] for line in lines),
            "straight_fa_median": statistics.median(line["fa"] for line in lines),
            "ratios": ratios, "models": models,
            "differ": sum(line["differ"] for line in lines),
            "in_view": sum(line["in_view"] for line in lines),
        })
    return {"models": [Path(p).as_posix() for p in checkpoints], "labels": labels,
            "seeds": seeds, "play_sets": play_sets, "episodes": episodes,
            "protocol": dict(PAPER), "cells": cells}


def format_gap(result: dict[str, Any], gain: float = 1.15) -> str:
    """Two Markdown tables: the straight-line F per m, and the models' finishing goals."""
    lines = ["| m | straight-line F, OA assignment | FA assignment | F(FA) / F(OA): least | "
             f"median | largest | sets ≥ {gain:g}× | agents whose two goals differ | of them "
             "seeing the fair goal at the reset |", "|---|---|---|---|---|---|---|---|---|"]
    for c in result["cells"]:
        r = c["ratios"]
        lines.append(f"| {c['agents']} | {c['straight_oa_median']:.2f} | "
                     f"{c['straight_fa_median']:.2f} | {min(r):.3f}× | "
                     f"{statistics.median(r):.3f}× | {max(r):.3f}× | "
                     f"{sum(x >= gain for x in r)} of {len(r)} | "
                     f"{100 * c['differ'] / (c['agents'] * len(r) * result['episodes']):.1f} % "
                     f"| {100 * c['in_view'] / max(c['differ'], 1):.1f} % |")
    lines += ["", "| m | model | agents finished | of them on their fair goal | on their "
              "min-sum goal | agents whose two goals differ: on the fair one | on the min-sum one |",
              "|---|---|---|---|---|---|---|"]
    for c in result["cells"]:
        for label in result["labels"]:
            t = c["models"][label]
            fin = max(t["finished"], 1)
            only_fair, only_opt = t["at_fair"] - t["at_both"], t["at_optimal"] - t["at_both"]
            differ = max(t["differ"], 1)
            lines.append(f"| {c['agents']} | {label} | {100 * t['finished'] / t['agents']:.1f} % "
                         f"| {100 * t['at_fair'] / fin:.1f} % | {100 * t['at_optimal'] / fin:.1f} "
                         f"% | {100 * only_fair / differ:.1f} % | {100 * only_opt / differ:.1f} % |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = models_parser(__doc__, "3,5,7,10", 100)
    parser.add_argument("--sets", type=int, default=20, help="sets for the straight lines")
    parser.add_argument("--play-sets", type=int, default=5,
                        help="of those, the first sets the models play")
    args, counts = parse_models(parser, argv)
    try:
        result = assignment_gap(args.checkpoints, counts, args.sets, args.play_sets,
                                args.episodes, args.labels)
    except ValueError as exc:
        parser.error(str(exc))
    write_result(args.out, result)
    print(format_gap(result))
    return result


if __name__ == "__main__":
    main()

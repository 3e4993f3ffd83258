"""Where large teams lose their success: the agents still unfinished during and at the end of
the ``scale`` experiment's episodes.

For a model deployed with m agents under the ``scale`` protocol (the paper protocol with the
arena grown to keep the density of 10 agents, 50-step episodes, ``observation.max_nodes`` 48,
episode k seeded 100000 + 1000 k, the results page's episodes), this plays the episodes and
records:

* the share of agents not yet finished after every 10 steps;
* for every agent still unfinished at the episode's end: its distance to the nearest goal
  that no agent holds (the goal its ego vector's first slot shows), whether another
  unfinished agent is nearer to that goal (the goal is *contested*: both cannot take it), and
  whether the goal lies beyond the sensing radius (not a node of its graph).

Run as::

    python -m agents.paper.scale_unfinished models/nav3-oa.pt models/nav3-fafr.pt \\
        --agents 100,200 --episodes 50 --out results/reproduce/scale-unfinished.json
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..protocols import paper_protocol
from ._measure import models_parser, nav_episodes, parse_models, write_result
from .experiments import EVAL_SEED, SCALE_MAX_NODES

__all__ = ["format_unfinished", "unfinished_agents"]

#: Every how many steps the unfinished share is recorded.
EVERY = 10


def unfinished_agents(checkpoint: Path, n_agents: int, episodes: int = 50,
                      seed: int = EVAL_SEED, batch_envs: int = 25) -> dict[str, Any]:
    """The unfinished agents of ``episodes`` scale-protocol episodes of ``checkpoint`` with
    ``n_agents`` agents, ``batch_envs`` episodes at a time (episode k seeded seed + 1000 k)."""
    from ..evaluate import play_without_reset
    from ..policy import load_policy

    if episodes < 1:
        raise ValueError(f"episodes {episodes}: expected at least 1")
    policy, _ = load_policy(checkpoint)
    cap = {"observation.max_nodes": SCALE_MAX_NODES}
    size, length = paper_protocol(False, n_agents)
    steps = list(range(EVERY, length + 1, EVERY))
    unfinished_at = np.zeros(len(steps))
    gaps: list[float] = []
    contested = beyond = 0
    done = 0
    while done < episodes:
        count = min(batch_envs, episodes - done)
        sc, envs, obs = nav_episodes(n_agents, count, seed + 1000 * done, cap)
        core = envs.core
        # Every episode lasts the full length (an env whose agents have all finished stays
        # frozen), and the last state is read before any reset.
        for t, _ in enumerate(play_without_reset(policy, envs, obs), start=1):
            if t in steps:
                unfinished_at[steps.index(t)] += float((~core.finished).sum())
            if t == length:
                break
        for k in range(count):
            active = np.flatnonzero(~core.finished[k])
            if active.size == 0:
                continue
            targets = core.layouts[k].targets
            free = np.setdiff1d(np.arange(len(targets)), core.held[k][core.held[k] >= 0])
            dist = np.linalg.norm(core.pos[k][active][:, None] - targets[free][None], axis=-1)
            nearest = dist.argmin(axis=1)
            for row, goal in enumerate(nearest):
                gap = float(dist[row, goal])
                gaps.append(gap)
                contested += bool((dist[:, goal] < gap).any())
                beyond += gap > sc.observation.sensing_radius
        done += count
    agents = episodes * n_agents
    return {"agents": n_agents, "episodes": episodes, "world_size": size,
            "episode_length": length, "steps": steps,
            "unfinished_share": (unfinished_at / agents).tolist(),
            "unfinished_at_end": len(gaps),
            "gap_median": float(np.median(gaps)) if gaps else None,
            "contested": contested, "beyond_sensing": beyond,
            "sensing_radius": sc.observation.sensing_radius}


def format_unfinished(result: dict[str, Any]) -> str:
    """The measurements as a Markdown table, one row per model and agent count."""
    steps = result["rows"][0]["steps"] if result["rows"] else []
    head = ("| m | model | " + " | ".join(f"unfinished after {t} steps" for t in steps)
            + " | unfinished at the end: median distance to the nearest free goal | that goal "
            "contested | beyond the sensing radius |")
    lines = [head, "|---|---|" + "---|" * (len(steps) + 3)]
    for row in result["rows"]:
        n = max(row["unfinished_at_end"], 1)
        gap = "–" if row["gap_median"] is None else f"{row['gap_median']:.2f}"
        lines.append(f"| {row['agents']} | {row['label']} | "
                     + " | ".join(f"{100 * x:.1f} %" for x in row["unfinished_share"])
                     + f" | {gap} | {100 * row['contested'] / n:.0f} % | "
                     f"{100 * row['beyond_sensing'] / n:.0f} % |")
    return "\n".join(lines)


def measure(checkpoints: Sequence[Path], counts: Sequence[int], episodes: int,
            labels: Sequence[str] | None = None) -> dict[str, Any]:
    """:func:`unfinished_agents` of every checkpoint at every count (rows named ``labels``,
    by default as ``pymunk-fair eval`` names them)."""
    from ..api import row_labels

    labels = row_labels(checkpoints, labels)
    rows = [{"label": label, "model": Path(path).as_posix(),
             **unfinished_agents(Path(path), m, episodes)}
            for m in counts for label, path in zip(labels, checkpoints, strict=True)]
    return {"seed": EVAL_SEED, "max_nodes": SCALE_MAX_NODES, "rows": rows}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args, counts = parse_models(models_parser(__doc__, "100,200", 50), argv)
    result = measure(args.checkpoints, counts, args.episodes, args.labels)
    write_result(args.out, result)
    print(format_unfinished(result))
    return result


if __name__ == "__main__":
    main()

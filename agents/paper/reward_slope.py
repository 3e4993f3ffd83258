"""How much the fairness reward still tells a team of m agents: the mean slope of
R_fair = λ·tanh(F − τ0) over the steps of its training episodes, for a range of shifts τ0.

The paper's R_fair pays λ·tanh(F − τ0) at every step, F the fairness (mean / std) of the
distances the agents have travelled so far. What it teaches depends on how much it changes
with F where the team's F lies: its slope λ·(1 − tanh²(F − τ0)). A larger team spreads its
distances more (its F is lower), so with the paper's τ0 = 5 the term might flatten towards
the constant −λ as teams grow, and a smaller τ0 would then give a large team the slope that
τ0 = 5 gives 3 agents. This measures the slope over the steps of training episodes for every
shift of a grid, so that the choice of τ0 for a team size rests on a measurement
(docs/training.md, "The fairness reward with more agents").

A model plays episodes of the scenario it was trained on, with ``m`` agents and goals (and
the arena and length given), under the training semantics (the scenario's assignment and
finishing rule), sampling its actions as training does. The episodes are seeded
``seed + 1000 k`` with a seed no evaluation of the results pages uses.

Run as::

    python -m agents.paper.reward_slope models/nav3-fafr.pt --agents 3,10 \\
        --world-size 2,3 --episode-length 25,50 --out results/reward-slope.json
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ._measure import models_parser, parse_models, write_result

__all__ = ["SHIFTS", "format_slopes", "matched_shift", "reward_slopes"]

#: The shifts τ0 measured (the paper's is 5).
SHIFTS = tuple(float(x) for x in np.arange(2.0, 7.01, 0.5))
#: Seed of the episodes (episode k: SEED + 1000 k); no results-page evaluation uses it.
SEED = 6_000_000


def reward_slopes(checkpoint: Path, n_agents: int, world_size: float, episode_length: int,
                  episodes: int = 50, seed: int = SEED,
                  shifts: tuple[float, ...] = SHIFTS) -> dict[str, Any]:
    """The fairness F of every step of ``episodes`` training episodes of ``checkpoint`` with
    ``n_agents`` agents (all played at once), and for each shift τ0 the mean over those steps
    of tanh(F − τ0) and of its slope 1 − tanh²(F − τ0) (λ = 1)."""
    from pymunk_fair.vector import make_vector_env

    from ..checkpoint import checkpoint_scenario
    from ..evaluate import play_without_reset
    from ..policy import load_policy

    if episodes < 1:
        raise ValueError(f"episodes {episodes}: expected at least 1")
    # A policy loaded here starts its sampling generator afresh, so a row does not depend on
    # which agent counts were measured before it (reusing one policy across counts would).
    policy, ckpt = load_policy(checkpoint, deterministic=False)
    sc = checkpoint_scenario(ckpt)
    over: dict[str, Any] = {**sc.agent_count_override(n_agents), "goals.count": n_agents,
                            "world.size": world_size, "episode.length": episode_length}
    sc = sc.override(**over)
    envs = make_vector_env(sc, episodes, seed=seed)
    obs = envs.reset()
    values = []
    for t, _ in enumerate(play_without_reset(policy, envs, obs), start=1):
        # Envs whose agents have all finished stay frozen; their F is the F they ended on,
        # the value their last rewarded step saw, so only the steps of running episodes count.
        running = ~envs.core.finished.all(axis=1)
        values.append(np.where(running, envs.core.fairness, np.nan))
        if t == episode_length:
            break
    f = np.stack(values)
    f = f[np.isfinite(f)]
    rows = []
    for tau in shifts:
        th = np.tanh(f - tau)
        rows.append({"shift": tau, "mean_reward": float(th.mean()),
                     "mean_slope": float((1.0 - th * th).mean()),
                     "above": float((f > tau).mean())})
    return {"agents": n_agents, "world_size": world_size, "episode_length": episode_length,
            "episodes": episodes, "seed": seed, "steps": int(f.size),
            "fairness_percentiles": dict(zip(("p10", "p50", "p90"),
                                             np.percentile(f, [10, 50, 90]).tolist(),
                                             strict=True)),
            "shifts": rows}


def matched_shift(reference: dict[str, Any], other: dict[str, Any],
                  reference_shift: float = 5.0) -> float:
    """The shift of ``other``'s grid whose mean slope is nearest to ``reference``'s at
    ``reference_shift``."""
    want = next(r["mean_slope"] for r in reference["shifts"] if r["shift"] == reference_shift)
    return min(other["shifts"], key=lambda r: abs(r["mean_slope"] - want))["shift"]


def format_slopes(result: dict[str, Any]) -> str:
    """One row per model and agent count: the median F of the steps, then the mean slope at
    every shift."""
    rows = result["rows"]
    if not rows:
        return ""
    shifts = [r["shift"] for r in rows[0]["shifts"]]
    lines = ["| model | m | arena | steps | median F | "
             + " | ".join(f"τ0 {s:g}" for s in shifts) + " |",
             "|---|---|---|---|---|" + "---|" * len(shifts)]
    for row in rows:
        lines.append(f"| {row['label']} | {row['agents']} | {row['world_size']:g} | "
                     f"{row['episode_length']} | {row['fairness_percentiles']['p50']:.2f} | "
                     + " | ".join(f"{r['mean_slope']:.3f}" for r in row["shifts"]) + " |")
    return "\n".join(lines)


def _per_count(text: str | None, counts: list[int], name: str, kind: type) -> list[Any]:
    """``text`` as one value per agent count (one value stands for all); None stays None."""
    if text is None:
        return [None] * len(counts)
    try:
        values = [kind(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"{name} {text!r}: expected numbers separated by commas") from None
    if len(values) == 1:
        values *= len(counts)
    if len(values) != len(counts):
        raise SystemExit(f"{name} {text!r}: expected one value or one per agent count "
                         f"({len(counts)})")
    return values


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = models_parser(__doc__, "3,10", 50)
    parser.add_argument("--world-size", help="arena side, one per agent count (default: the "
                        "model's training scenario's)")
    parser.add_argument("--episode-length", help="steps per episode, one per agent count "
                        "(default: the model's training scenario's)")
    parser.add_argument("--seed", type=int, default=SEED, help="seed of the episodes")
    args, counts = parse_models(parser, argv)
    sizes = _per_count(args.world_size, counts, "--world-size", float)
    lengths = _per_count(args.episode_length, counts, "--episode-length", int)
    from ..checkpoint import checkpoint_scenario, load_checkpoint

    rows = []
    for label, path in zip(args.labels, args.checkpoints, strict=True):
        own = checkpoint_scenario(load_checkpoint(path))
        for m, size, length in zip(counts, sizes, lengths, strict=True):
            rows.append({"label": label, "model": Path(path).as_posix(),
                         **reward_slopes(Path(path), m,
                                         own.world.size if size is None else size,
                                         own.episode.length if length is None else length,
                                         args.episodes, args.seed)})
    result = {"rows": rows}
    write_result(args.out, result)
    print(format_slopes(result))
    return result


if __name__ == "__main__":
    main()

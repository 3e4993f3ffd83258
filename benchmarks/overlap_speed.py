"""Training throughput with and without overlapped collection (``train.overlap``).

Usage::

    python benchmarks/overlap_speed.py --scenario nav3 --updates 40 --rounds 2
    python benchmarks/overlap_speed.py --curve SYNC_RUN OVERLAP_RUN --out CURVE.png

Trains ``--updates`` updates of the scenario's recipe (evaluations and checkpoints as rare as
the budget allows) synchronously and with ``train.overlap: true``, alternately, ``--rounds``
times each, in fresh temporary folders, and prints env-steps/s per run and the median ratio
overlap / synchronous. Wall time, so run it on a quiet machine: the overlapped run uses two
cores (the learner and the collecting subprocess), the synchronous one a single core.

``--curve`` instead plots the greedy evaluations (S and median F against env steps) of two
finished run folders (their ``result.json`` histories) into one figure.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

from agents.config import train_config
from agents.train import train
from pymunk_fair.scenario import load_scenario


def run(scenario: str, updates: int, overlap: bool, seed: int, envs: int | None = None) -> float:
    """Env-steps/s of one training run of ``updates`` updates (``envs``: the recipe's
    ``train.num_envs`` when None)."""
    sc = load_scenario(scenario)
    extra = {} if envs is None else {"num_envs": envs}
    cfg = train_config(sc, seed=seed, overlap=overlap, eval_every=0,
                       checkpoint_every=updates, **extra)
    cfg = cfg.model_copy(update={"total_steps": updates * cfg.steps_per_update})
    with tempfile.TemporaryDirectory() as out:
        return train(sc, cfg, Path(out)).env_steps_per_s


def plot_curves(runs: list[Path], out: Path) -> None:
    """S and median F of each run's evaluations against env steps, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_s, ax_f) = plt.subplots(1, 2, figsize=(9, 3.4))
    for run_dir, label in zip(runs, ("synchronous", "overlap"), strict=True):
        history = json.loads((run_dir / "result.json").read_text())["history"]
        steps = [h["env_steps"] / 1e6 for h in history]
        ax_s.plot(steps, [100 * h["success_mean"] for h in history], label=label)
        ax_f.plot(steps, [h["fairness_median"] for h in history], label=label)
    ax_s.set(xlabel="env steps (M)", ylabel="greedy S % (3 agents)")
    ax_f.set(xlabel="env steps (M)", ylabel="median F (3 agents)")
    ax_s.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="nav3")
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--envs", type=int, default=None,
                        help="train.num_envs (default: the recipe's)")
    parser.add_argument("--curve", nargs=2, type=Path, metavar=("SYNC_RUN", "OVERLAP_RUN"))
    parser.add_argument("--out", type=Path, default=Path("overlap-curve.png"))
    args = parser.parse_args()
    if args.curve:
        plot_curves(args.curve, args.out)
        return
    sync, over = [], []
    for r in range(args.rounds):
        sync.append(run(args.scenario, args.updates, False, args.seed, args.envs))
        over.append(run(args.scenario, args.updates, True, args.seed, args.envs))
        print(f"round {r + 1}: synchronous {sync[-1]:,.0f} env-steps/s, "
              f"overlap {over[-1]:,.0f} env-steps/s", flush=True)
    ratio = statistics.median(o / s for o, s in zip(over, sync, strict=True))
    print(f"{args.scenario}, {args.updates} updates: overlap / synchronous {ratio:.2f}x "
          f"(median of {args.rounds} rounds)")


if __name__ == "__main__":
    main()

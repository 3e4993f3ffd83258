"""Time to quality of finished training runs: minutes to S 95 % under the training protocol,
and to the paper's quality under the paper protocol.

Each RUN folder is a ``pymunk-fair train nav3`` run made with every checkpoint kept, e.g.::

    pymunk-fair train nav3 --seed 0 --out runs/ttq-s0 --set train.torch_threads=2 \\
        --set train.keep_checkpoints=100     # and --seed 1, --seed 2 into ttq-s1, ttq-s2
    python benchmarks/time_to_quality.py runs/ttq-s0 runs/ttq-s1 runs/ttq-s2 --json ttq.json

* **S 95 %**: the first of the trainer's own greedy evaluations (every ``train.eval_every``
  updates, 100 episodes of the training scenario) with S >= 95 %, and its wall time.
* **The paper's quality**: the first checkpoint of ``--every`` updates whose evaluation under
  the paper protocol (``pymunk-fair eval --protocol paper``, ``--episodes`` episodes, 100 by
  default, seeded ``--seed``; the default, 100000, is the results page's) has S >= 99 % at
  m = 3, S >= 96 % at m = 10 and median F at least the 5M-step recipe's (1.96 at m = 3, 1.24
  at m = 10: the median over its three seeds in docs/training.md). Its wall time is the
  trainer's at that update. The run's final model (``average-UPDATE.pt``, the tail average of
  its last checkpoints that the run hands over, or its last checkpoint when it made none) is
  evaluated too and counts at the run's end.

Each evaluation is cached as ``eval-paper-UPDATE-seed-SEED-episodes-N.json`` (``UPDATE``
``final`` for the final model) in its run folder.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from agents.checkpoint import final_model as final_model_of

#: Median F of the 5M-step recipe over its three training seeds (docs/training.md).
F_5M = {3: 1.96, 10: 1.24}


def evaluate(ckpt: Path, out: Path, seed: int, episodes: int = 100
             ) -> dict[int, dict[str, float]]:
    """Paper-protocol summaries at m = 3 and 10 of one checkpoint (cached in ``out``)."""
    if not out.is_file():
        subprocess.run([sys.executable, "-m", "agents.cli", "eval", str(ckpt), "--agents",
                        "3,10", "--episodes", str(episodes), "--seed", str(seed), "--protocol",
                        "paper", "--quiet", "--json", str(out)], check=True,
                       capture_output=True)
    return {r["protocol"]["agents"]: r["summary"] for r in json.loads(out.read_text())}


def meets_paper(by_m: dict[int, dict[str, float]]) -> bool:
    return (by_m[3]["success_mean"] >= 0.99 and by_m[10]["success_mean"] >= 0.96
            and by_m[3]["fairness_median"] >= F_5M[3]
            and by_m[10]["fairness_median"] >= F_5M[10])


def run_summary(run: Path, every: int, seed: int, episodes: int = 100) -> dict[str, Any]:
    result = json.loads((run / "result.json").read_text())
    history = result["history"]
    wall_at = {h["updates"]: h["wall_time_s"] for h in history}
    s95 = next((h for h in history if h["success_mean"] >= 0.95), None)
    checkpoints = []
    # Every ``every`` updates, and the run's last update (its final weights) when a run's
    # length is no multiple of ``every``.
    updates = list(range(every, result["updates"] + 1, every))
    if result["updates"] % every:
        updates.append(result["updates"])
    for update in updates:
        ckpt = run / f"ckpt-{update:07d}.pt"
        if ckpt.is_file():
            by_m = evaluate(ckpt, run / _cache(update, seed, episodes), seed, episodes)
            checkpoints.append({"updates": update, "minutes": wall_at.get(update, float("nan")) / 60,
                                "paper": {str(m): s for m, s in by_m.items()}})
    # The model the run hands over: the tail average when it made one, else its last checkpoint.
    final_model, final = None, final_model_of(run)
    if final is not None:
        # A last checkpoint shares the cache of its update's evaluation above.
        key = "final" if final.name.startswith("average-") else int(final.stem.split("-")[-1])
        by_m = evaluate(final, run / _cache(key, seed, episodes), seed, episodes)
        final_model = {"updates": result["updates"], "minutes": result["wall_time_s"] / 60,
                       "paper": {str(m): s for m, s in by_m.items()}}
    quality = next((c for c in [*checkpoints, *([final_model] if final_model else [])]
                    if meets_paper({int(m): s for m, s in c["paper"].items()})), None)
    return {"run": str(run), "seed": result.get("seed"), "env_steps": result["env_steps"],
            "minutes": result["wall_time_s"] / 60,
            "minutes_to_s95": s95["wall_time_s"] / 60 if s95 else None,
            "best_training_s": max((h["success_mean"] for h in history), default=0.0),
            "minutes_to_paper_quality": quality["minutes"] if quality else None,
            "updates_to_paper_quality": quality["updates"] if quality else None,
            "checkpoints": checkpoints, "final_model": final_model}


def _cache(update: int | str, seed: int, episodes: int) -> str:
    """The cache file of one evaluation; the seed and the episode count are in its name."""
    return f"eval-paper-{update}-seed-{seed}-episodes-{episodes}.json"


def _cell(s: dict[str, float] | None) -> str:
    if s is None:
        return "–"
    return (f"{s['fairness_median']:.2f} / {100 * s['success_mean']:.1f} / "
            f"{s['time_median']:.2f} / {s['distance_median']:.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--every", type=int, default=75, help="updates between checkpoints evaluated")
    ap.add_argument("--seed", type=int, default=100000, help="seed of the evaluation episodes")
    ap.add_argument("--episodes", type=int, default=100, help="evaluation episodes per m")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = [run_summary(run, args.every, args.seed, args.episodes) for run in args.runs]
    print("| run | minutes to S 95 % (training) | minutes to the paper's quality | final m=3 "
          "F / S % / T / D | final m=10 F / S % / T / D |")
    print("|---|---|---|---|---|")
    for r in rows:
        last = r["checkpoints"][-1]["paper"] if r["checkpoints"] else {}

        s95 = "not reached (best {:.1f} %)".format(100 * r["best_training_s"]) \
            if r["minutes_to_s95"] is None else f"{r['minutes_to_s95']:.1f}"
        quality = "not reached" if r["minutes_to_paper_quality"] is None \
            else f"{r['minutes_to_paper_quality']:.1f}"
        print(f"| {r['run']} ({r['minutes']:.1f} min) | {s95} | {quality} | "
              f"{_cell(last.get('3'))} | {_cell(last.get('10'))} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

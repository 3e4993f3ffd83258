"""The recipe sweep for time to quality: nav3 FA+FR trained with today's recipe and with
variants of it, 3 seeds each, every checkpoint kept, then scored by
``benchmarks/time_to_quality.py`` (steps and minutes to S 95 % in training, and to the paper's
quality under the paper protocol on episodes seeded 100000 + 1000 k).

    python benchmarks/recipe_sweep.py --out runs/sweep --jobs 2 --json sweep.json
    python benchmarks/recipe_sweep.py --out runs/sweep --variants lr-anneal,baseline

Runs are trained two at a time (one torch thread each) in ``OUT/VARIANT-sSEED``; rerunning
skips finished runs and resumes unfinished ones (``pymunk-fair train --resume``). Every run of
one invocation shares the machine the same way, so their wall times compare with each other,
not with a run alone on a quiet machine. The reward constants (lambda, tau0, R_goal, C) are the
paper's in every variant.

For wall times of runs alone (the time-to-quality table of docs/training.md), train one run at
a time on both cores and score afterwards, so no evaluation shares the machine with a run::

    python benchmarks/recipe_sweep.py --out runs/sitting --variants baseline,steps-2m \\
        --jobs 1 --threads 2 --train-only
    python benchmarks/recipe_sweep.py --out runs/sitting --variants baseline,steps-2m \\
        --no-train --seed 8000000 --json sitting.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from time_to_quality import run_summary  # noqa: E402

#: Variant name -> the ``--set`` overrides it adds to today's recipe.
VARIANTS: dict[str, tuple[str, ...]] = {
    "baseline": (),
    "lr-anneal": ("train.learning_rate_final=0",),
    "entropy-anneal": ("train.entropy_coef_final=0",),
    "both-anneal": ("train.learning_rate_final=0", "train.entropy_coef_final=0"),
    "envs-64": ("train.num_envs=64",),
    # The learner is most of an update: fewer passes or fewer, larger minibatches trade
    # learning per env step for wall time; more passes the other way round.
    "epochs-2": ("train.epochs=2",),
    "epochs-8": ("train.epochs=8",),
    "minibatches-2": ("train.minibatches=2",),
    # The same 3,200-step batch from half the envs over twice the steps: longer GAE horizons.
    "rollout-50": ("train.num_envs=64", "train.rollout_steps=50"),
    # The length that fits ten minutes on two torch threads alone (about 3,300 env-steps/s).
    "steps-2m": ("train.total_steps=2000000",),
}
SEEDS = (0, 1, 2)


def train_run(folder: Path, seed: int, sets: tuple[str, ...], steps: int | None = None,
              threads: int = 1) -> None:
    """Train (or resume) one run on ``threads`` torch threads; a finished run
    (``result.json``) is left as it is."""
    if (folder / "result.json").is_file():
        return
    resume = any(folder.glob("ckpt-*.pt"))
    cmd = [sys.executable, "-m", "agents.cli", "train", "nav3", "--seed", str(seed),
           "--out", str(folder), "--set", "train.keep_checkpoints=100",
           "--set", f"train.torch_threads={threads}"]
    for item in sets:
        cmd += ["--set", item]
    if steps is not None:
        cmd += ["--steps", str(steps)]
    if resume:
        cmd.append("--resume")
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "train.log", "a") as log:
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT,
                       env={**os.environ, "OMP_NUM_THREADS": str(threads)})


def summarise(out: Path, names: list[str], every: int, seed: int,
              seeds: tuple[int, ...] = SEEDS, episodes: int = 100) -> list[dict[str, Any]]:
    rows = []
    for name in names:
        for s in seeds:
            folder = out / f"{name}-s{s}"
            if (folder / "result.json").is_file():
                row = run_summary(folder, every, seed, episodes)
                row["variant"], row["seed"], row["sets"] = name, s, list(VARIANTS[name])
                steps_per_update = row["env_steps"] / json.loads(
                    (folder / "result.json").read_text())["updates"]
                updates = row["updates_to_paper_quality"]
                row["steps_to_paper_quality"] = (updates * steps_per_update
                                                 if updates is not None else None)
                rows.append(row)
    return rows


def _cell(s: dict[str, float]) -> str:
    return f"{100 * s['success_mean']:.1f} / {s['fairness_median']:.2f}"


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| variant | seed | run (min) | min to S 95 % (training) | min to the paper's "
             "quality | final m = 3 S % / F | final m = 10 S % / F |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        last = r["checkpoints"][-1]["paper"] if r["checkpoints"] else None
        s95 = (f"not reached (best {100 * r['best_training_s']:.1f} %)"
               if r["minutes_to_s95"] is None else f"{r['minutes_to_s95']:.1f}")
        quality = ("not reached" if r["minutes_to_paper_quality"] is None
                   else f"{r['minutes_to_paper_quality']:.1f}")
        finals = (f"{_cell(last['3'])} | {_cell(last['10'])}" if last else "– | –")
        lines.append(f"| {r['variant']} | {r['seed']} | {r['minutes']:.1f} | {s95} | "
                     f"{quality} | {finals} |")
    return "\n".join(lines)


def _full(s: dict[str, float]) -> str:
    return (f"{s['fairness_median']:.2f} / {100 * s['success_mean']:.1f} / "
            f"{s['time_median']:.2f} / {s['distance_median']:.2f}")


def final_model_table(rows: list[dict[str, Any]]) -> str:
    """One row per run: the goal's table, with each run's final model (its tail average, else
    its last checkpoint) under the paper protocol as F / S % / T / D."""
    lines = ["| variant | seed | run (min) | min to S 95 % (training) | min to the paper's "
             "quality | final model m = 3 F / S % / T / D | final model m = 10 F / S % / T / D |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        final = r.get("final_model")
        s95 = "not reached" if r["minutes_to_s95"] is None else f"{r['minutes_to_s95']:.1f}"
        quality = ("not reached" if r["minutes_to_paper_quality"] is None
                   else f"{r['minutes_to_paper_quality']:.1f}")
        finals = (f"{_full(final['paper']['3'])} | {_full(final['paper']['10'])}" if final
                  else "– | –")
        lines.append(f"| {r['variant']} | {r['seed']} | {r['minutes']:.1f} | {s95} | "
                     f"{quality} | {finals} |")
    return "\n".join(lines)


def variant_table(rows: list[dict[str, Any]]) -> str:
    """One row per variant: seeds reaching each target, and the means over its seeds of the
    final checkpoint's paper-protocol S and F and of the run's wall time."""
    lines = ["| variant | seeds | reach S 95 % (training) | reach the paper's quality | "
             "final m = 3 S % / F | final m = 10 S % / F | run (min) |",
             "|---|---|---|---|---|---|---|"]

    def mean(values: list[float]) -> float:
        return sum(values) / len(values)

    def final(runs: list[dict[str, Any]], m: str, key: str) -> float:
        return mean([r["checkpoints"][-1]["paper"][m][key] for r in runs])

    for name in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == name and r["checkpoints"]]
        if not mine:
            continue
        s95 = [r["minutes_to_s95"] for r in mine if r["minutes_to_s95"] is not None]
        quality = sum(r["minutes_to_paper_quality"] is not None for r in mine)
        reach = f"{len(s95)} of {len(mine)}" + (f" (mean {mean(s95):.1f} min)" if s95 else "")
        lines.append(
            f"| {name} | {len(mine)} | {reach} | {quality} of {len(mine)} | "
            f"{100 * final(mine, '3', 'success_mean'):.1f} / "
            f"{final(mine, '3', 'fairness_median'):.2f} | "
            f"{100 * final(mine, '10', 'success_mean'):.1f} / "
            f"{final(mine, '10', 'fairness_median'):.2f} | "
            f"{mean([r['minutes'] for r in mine]):.1f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/sweep"))
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help="comma-separated names of VARIANTS (default: all)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--every", type=int, default=75, help="updates between checkpoints scored")
    ap.add_argument("--seed", type=int, default=100000, help="seed of the evaluation episodes")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--no-train", action="store_true", help="only score finished runs")
    ap.add_argument("--steps", type=int, help="env steps per run (default: the recipe's)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per run")
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="training seeds")
    ap.add_argument("--episodes", type=int, default=100,
                    help="evaluation episodes per checkpoint and m")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="a train override added to every run (repeatable), e.g. "
                    "train.num_envs=64")
    ap.add_argument("--train-only", action="store_true",
                    help="train, and score nothing (score later with --no-train)")
    args = ap.parse_args()
    names = [n.strip() for n in args.variants.split(",") if n.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        ap.error(f"--variants: unknown {', '.join(unknown)}; known: {', '.join(VARIANTS)}")
    try:
        seeds = tuple(int(x) for x in args.seeds.split(",") if x.strip())
    except ValueError:
        ap.error(f"--seeds {args.seeds!r}: expected comma-separated integers")
    bad = [item for item in args.sets if "=" not in item or not item.startswith("train.")]
    if bad:
        ap.error(f"--set {bad[0]!r}: expected train.FIELD=VALUE")
    if not args.no_train:
        # Seed-major, so a sweep stopped early holds every variant on its first seeds.
        jobs = [(args.out / f"{n}-s{s}", s, (*VARIANTS[n], *args.sets))
                 for s in seeds for n in names]

        def train_and_score(job: tuple[Path, int, tuple[str, ...]]) -> None:
            # Scoring right after training keeps both cores busy (the evaluations are cached).
            train_run(*job, steps=args.steps, threads=args.threads)
            if not args.train_only:
                run_summary(job[0], args.every, args.seed, args.episodes)

        with ThreadPoolExecutor(args.jobs) as pool:
            list(pool.map(train_and_score, jobs))
        if args.train_only:
            return
    rows = summarise(args.out, names, args.every, args.seed, seeds, args.episodes)
    print(table(rows))
    print()
    print(variant_table(rows))
    print()
    print(final_model_table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

"""Does averaging a run's last checkpoints (``train.average_last``) beat its last checkpoint?

Each RUN folder is a finished ``pymunk-fair train`` run that kept at least as many checkpoints
as the largest K asked for (``--set train.keep_checkpoints=6``; the recipe sweep's runs keep
every checkpoint). For each run this evaluates its newest checkpoint and the mean of the
weights of its last K checkpoints for every K of ``--last``, under the paper protocol at
``--agents`` (``pymunk-fair eval --protocol paper``), all on the same episodes, and prints
per run and K the differences average minus last in S (points) and median F, with their mean
and standard error over the runs::

    python benchmarks/weight_averaging.py runs/sweep/*-s? --last 3,4,6 \\
        --json benchmarks/results/weight-averaging-sweep.json

The default episodes (500, seeded 4,000,000 + 1000 k) are used by no other measurement of
this package. Results are cached in ``--json`` as they come, so an interrupted measurement
continues where it stopped when rerun with the same arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from agents.api import evaluate_checkpoints
from agents.checkpoint import average_checkpoints, save_checkpoint
from agents.files import write_json

#: The seed of the first episode: far from every other evaluation set of the package.
SEED = 4_000_000


def scores(ckpt: Path, agents: list[int], episodes: int, seed: int) -> dict[str, dict]:
    """{m: {S %, F, T, D}} of one checkpoint under the paper protocol."""
    rows = evaluate_checkpoints([ckpt], agents=agents, episodes=episodes, seed=seed,
                                protocol="paper")
    return {str(r["protocol"]["agents"]): {
        "S": 100 * r["summary"]["success_mean"], "F": r["summary"]["fairness_median"],
        "T": r["summary"]["time_median"], "D": r["summary"]["distance_median"]} for r in rows}


def measure_run(run: Path, lasts: list[int], agents: list[int], episodes: int, seed: int,
                done: dict[str, Any]) -> dict[str, Any]:
    """The scores of ``run``'s newest checkpoint (``final``) and of each ``kK`` average;
    entries already in ``done`` are kept."""
    found = sorted(run.glob("ckpt-*.pt"))
    if len(found) < max(lasts):
        sys.exit(f"{run}: {len(found)} checkpoints, fewer than --last {max(lasts)} needs "
                 "(train with --set train.keep_checkpoints=N)")
    out = dict(done)
    if "final" not in out:
        out["final"] = {"checkpoints": [found[-1].name],
                        "scores": scores(found[-1], agents, episodes, seed)}
    for k in lasts:
        if f"k{k}" in out:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            path = save_checkpoint(Path(tmp) / "average.pt", average_checkpoints(found[-k:]))
            out[f"k{k}"] = {"checkpoints": [p.name for p in found[-k:]],
                            "scores": scores(path, agents, episodes, seed)}
    return out


def differences(results: dict[str, Any], k: int, m: str, key: str) -> list[float]:
    return [r[f"k{k}"]["scores"][m][key] - r["final"]["scores"][m][key]
            for r in results.values() if f"k{k}" in r]


def summary_table(results: dict[str, Any], lasts: list[int], agents: list[int]) -> str:
    """Per K: the mean and standard error over runs of average minus last, and how many
    runs' S rose, for S and F at each m."""
    head = "| K | runs |" + "".join(f" S % at m = {m} | F at m = {m} |" for m in agents)
    lines = [head, "|" + "---|" * (2 + 2 * len(agents))]
    for k in lasts:
        cells = []
        n = sum(f"k{k}" in r for r in results.values())
        for m in map(str, agents):
            for key, places in (("S", 2), ("F", 3)):
                d = differences(results, k, m, key)
                mean = statistics.mean(d)
                se = statistics.stdev(d) / math.sqrt(n) if n > 1 else float("nan")
                rose = f", up in {sum(x > 0 for x in d)}" if key == "S" else ""
                cells.append(f"{mean:+.{places}f} ± {se:.{places}f}{rose}")
        lines.append(f"| {k} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_table(results: dict[str, Any], lasts: list[int], agents: list[int]) -> str:
    """One row per run: S % / F of the last checkpoint and of each average, at each m."""
    kinds = ["final"] + [f"k{k}" for k in lasts]
    names = {"final": "last"} | {f"k{k}": f"mean of {k}" for k in lasts}
    head = "| run |" + "".join(f" {names[c]}, m = {m} |" for c in kinds for m in agents)
    lines = [head, "|" + "---|" * (1 + len(kinds) * len(agents))]
    for run, r in results.items():
        cells = [f"{r[c]['scores'][str(m)]['S']:.1f} / {r[c]['scores'][str(m)]['F']:.2f}"
                 for c in kinds for m in agents]
        lines.append(f"| {Path(run).name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished run folders")
    parser.add_argument("--last", default="3,4,6", help="the K to average, comma separated")
    parser.add_argument("--agents", default="3,10", help="agent counts, comma separated")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--json", type=Path, required=True, help="results (and cache)")
    args = parser.parse_args()
    lasts = sorted({int(k) for k in args.last.split(",")})
    agents = [int(m) for m in args.agents.split(",")]
    if min(lasts) < 2:
        sys.exit(f"--last {args.last}: each K must be 2 or more (1 is the last checkpoint)")
    protocol = {"agents": agents, "episodes": args.episodes, "seed": args.seed,
                "protocol": "paper"}
    saved = json.loads(args.json.read_text()) if args.json.is_file() else {}
    if saved and saved.get("protocol") != protocol:
        sys.exit(f"{args.json}: holds results of another protocol ({saved.get('protocol')}); "
                 "give another --json")
    results: dict[str, Any] = saved.get("runs", {})
    for run in args.runs:
        results[str(run)] = measure_run(run, lasts, agents, args.episodes, args.seed,
                                        results.get(str(run), {}))
        write_json(args.json, {"protocol": protocol, "runs": results})
        print(f"measured {run}", file=sys.stderr)
    chosen = {str(run): results[str(run)] for run in args.runs}
    print(run_table(chosen, lasts, agents))
    print()
    print(summary_table(chosen, lasts, agents))


if __name__ == "__main__":
    main()

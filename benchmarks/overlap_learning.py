"""Does overlapped collection (``train.overlap: true``) learn as much per env step as the
synchronous recipe? Both over the same training seeds, compared on what they learned.

For each seed it reads the synchronous run (``results/reproduce/nav/fafr-sK``, the nav
experiment's FA+FR) and the overlapped one (``results/overlap-sK``, made by
``pymunk-fair train nav3 --seed K --set train.overlap=true --out results/overlap-sK``) and
reports

* the env steps at which the greedy evaluations during training (training protocol, 100
  episodes) first reach S >= 95 %, and their S and F at the end;
* the final model under the paper protocol (3 x 3 arena, 50-step episodes, 100 episodes seeded
  100000 + 1000 k, no assignment) at m = 3 and 10: S, median F, median D.

Wall time is not compared here (``benchmarks/overlap_speed.py`` measures throughput on a
quiet machine); this is about learning per env step, which does not depend on the load.

Usage::

    python benchmarks/overlap_learning.py [--seeds 0,1,2] [--json benchmarks/results/overlap-learning.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from agents.checkpoint import checkpoint_scenario
from agents.evaluate import evaluate_policy
from agents.policy import load_policy

ROOT = Path(__file__).resolve().parents[1]


def _first_at(history: list[dict], level: float) -> int | None:
    return next((h["env_steps"] for h in history if h["success_mean"] >= level), None)


def _paper(checkpoint: Path) -> dict[int, dict[str, float]]:
    policy, payload = load_policy(checkpoint)
    sc = checkpoint_scenario(payload)
    out = {}
    for m in (3, 10):
        s = evaluate_policy(policy, sc, episodes=100, seed=100000, n_agents=m, world_size=3.0,
                            episode_length=50)["summary"]
        out[m] = {"S": 100 * s["success_mean"], "F": s["fairness_median"],
                  "D": s["distance_median"]}
    return out


def _row(kind: str, seed: int, folder: Path) -> dict:
    result = json.loads((folder / "result.json").read_text())
    history = result["history"]
    ckpt = folder / "final.pt" if (folder / "final.pt").is_file() else Path(result["checkpoint"])
    if not ckpt.is_absolute():
        ckpt = ROOT / ckpt
    return {"kind": kind, "seed": seed, "env_steps": result["env_steps"],
            "first_s95_env_steps": _first_at(history, 0.95),
            "final_greedy_S": 100 * history[-1]["success_mean"],
            "final_greedy_F": history[-1]["fairness_median"], "paper": _paper(ckpt)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        rows.append(_row("synchronous", seed, ROOT / f"results/reproduce/nav/fafr-s{seed}"))
        rows.append(_row("overlap", seed, ROOT / f"results/overlap-s{seed}"))
    print("| collection | seed | first greedy S >= 95 % at | greedy S / F at the end | "
          "m = 3: S / F / D | m = 10: S / F / D |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        first = f"{r['first_s95_env_steps']:,}" if r["first_s95_env_steps"] else "never"
        p3, p10 = r["paper"][3], r["paper"][10]
        print(f"| {r['kind']} | {r['seed']} | {first} | {r['final_greedy_S']:.1f} / "
              f"{r['final_greedy_F']:.2f} | {p3['S']:.1f} / {p3['F']:.2f} / {p3['D']:.2f} | "
              f"{p10['S']:.1f} / {p10['F']:.2f} / {p10['D']:.2f} |")
    for kind in ("synchronous", "overlap"):
        mine = [r for r in rows if r["kind"] == kind]
        means = {m: {k: float(np.mean([r["paper"][m][k] for r in mine])) for k in ("S", "F", "D")}
                 for m in (3, 10)}
        reached = sum(r["first_s95_env_steps"] is not None for r in mine)
        print(f"{kind}: mean over {len(mine)} seeds, m = 3: S {means[3]['S']:.1f} F "
              f"{means[3]['F']:.2f} D {means[3]['D']:.2f}; m = 10: S {means[10]['S']:.1f} F "
              f"{means[10]['F']:.2f} D {means[10]['D']:.2f}; {reached} of {len(mine)} reached "
              "greedy S >= 95 % during training")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()

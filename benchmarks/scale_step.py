"""Time per env step of a deployed team as it grows, with and without ``observation.max_nodes``.

The shipped nav3 FA+FR model plays the scale experiment's protocol (arena grown to keep the
density of 10 agents, 50-step episodes, greedy actions, policy inference included) at each
agent count, once with every graph padded to all entities (the default) and once with graphs
capped at ``--cap`` nodes. Both runs play the same episodes; the script checks that their
metrics are equal and that the cap cut no graph, then prints the milliseconds per env step and
the ratio. Runs alternate (uncapped, capped) per count so that a change in the machine's load
hits both alike; report the ratios, not the absolute times.

Usage::

    python benchmarks/scale_step.py [--agents 20,50,100,200] [--episodes 4] [--cap 48]
        [--json benchmarks/results/scale-step.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch

from agents.checkpoint import checkpoint_scenario
from agents.evaluate import evaluate_policy
from agents.policy import load_policy
from agents.protocols import density_world_size

MODEL = Path(__file__).resolve().parents[1] / "models" / "nav3-fafr.pt"


def play_scale(policy, scenario, m: int, episodes: int) -> dict:
    """``episodes`` episodes of the scale protocol with ``m`` agents (arena grown to keep the
    density of 10 agents, 50 steps, greedy, all batched), as ``evaluate_policy`` returns them."""
    return evaluate_policy(policy, scenario, episodes=episodes, seed=100000, n_agents=m,
                           world_size=density_world_size(3.0, m, 10), episode_length=50,
                           batch_envs=episodes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", default="20,50,100,200")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--cap", type=int, default=48)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy, payload = load_policy(MODEL)
    base = checkpoint_scenario(payload)
    rows = []
    for m in (int(v) for v in args.agents.split(",")):
        timings, results = {}, {}
        for label, cap in (("all entities", None), (f"max_nodes {args.cap}", args.cap)):
            sc = base.override(**{"observation.max_nodes": cap})
            started = time.perf_counter()
            out = play_scale(policy, sc, m, args.episodes)
            steps = sum(e["episode_step"] for e in out["episodes"])
            timings[label] = 1e3 * (time.perf_counter() - started) / steps
            results[label] = out
        plain, capped = results.values()
        same = plain["episodes"] == capped["episodes"]
        cut = capped["protocol"].get("graphs_cut", 0)
        full_ms, cap_ms = timings.values()
        rows.append({"agents": m, "ms_per_step_all_entities": full_ms,
                     "ms_per_step_capped": cap_ms, "speedup": full_ms / cap_ms,
                     "same_episodes": same, "graphs_cut": cut})
        print(f"m = {m:4d}: {full_ms:8.2f} ms per env step padded to every entity, "
              f"{cap_ms:7.2f} with max_nodes {args.cap} ({full_ms / cap_ms:.2f}x); "
              f"same episodes: {same}, graphs cut: {cut}", flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "episodes": args.episodes, "cap": args.cap, "machine": platform.processor() or
            platform.machine(), "torch_threads": 1, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()

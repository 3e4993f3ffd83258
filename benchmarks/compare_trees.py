"""Before against after: the same env workloads timed under two source trees, alternately.

Usage::

    git worktree add /tmp/before 87aef82          # any earlier commit
    python benchmarks/compare_trees.py /tmp/before . --rounds 3

Each workload runs in a fresh process whose ``PYTHONPATH`` points at one tree, so the two
versions of ``pymunk_fair`` never meet in one interpreter; the trees alternate in every round
so that a slow moment of the machine falls on both. A workload is either one env (random
actions, resets included), the vector env of B envs (``make_vector_env``, which every
version has), or a deployed team (``deployed:nav3:M``: the shipped nav3 FA+FR model playing
4 episodes of the scale protocol with M agents and ``observation.max_nodes: 48``, policy
inference included, as in ``benchmarks/scale_step.py``); the figure is env steps per second
of CPU time, and the table shows the median over rounds and the ratio after / before. A
deployed workload also compares the episodes both trees played: a change that only speeds the
code up must leave them equal, and the table says whether they were.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

#: (kind, scenario, size): size is the env steps of a single env, or B for the vector env.
WORKLOADS = [("single", "nav3", 3000), ("single", "nav10", 2000), ("batched", "nav3", 32),
             ("batched", "nav3", 128), ("batched", "nav10", 32)]


def workload(kind: str, name: str, size: int) -> float | list:
    """Env steps per CPU second of one workload (run inside the child process).

    A deployed workload returns ``[steps per CPU second, digest of the episodes' metrics]``.
    """
    import numpy as np

    if kind == "deployed":
        import hashlib

        import torch
        from scale_step import play_scale  # this script's folder; agents from the tree's

        from agents.checkpoint import checkpoint_scenario
        from agents.policy import load_policy

        torch.set_num_threads(1)
        policy, payload = load_policy(Path("models") / f"{name}-fafr.pt")
        scenario = checkpoint_scenario(payload).override(**{"observation.max_nodes": 48})
        start = time.process_time()
        out = play_scale(policy, scenario, size, 4)
        seconds = time.process_time() - start
        steps = sum(e["episode_step"] for e in out["episodes"])
        digest = hashlib.sha256(json.dumps(out["episodes"], sort_keys=True,
                                           default=str).encode()).hexdigest()[:12]
        return [steps / seconds, digest]
    if kind == "single":
        from pymunk_fair.env import parallel_env

        env = parallel_env(name)
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        start = time.process_time()
        for _ in range(size):
            if not env.agents:
                env.reset(seed=int(rng.integers(1 << 30)))
            env.step({a: int(rng.integers(5)) for a in env.agents})
        return size / (time.process_time() - start)
    from pymunk_fair.vector import make_vector_env

    envs = make_vector_env(name, size, seed=0)
    envs.reset()
    steps = max(10, 6000 // size)
    actions = np.random.default_rng(0).integers(0, 5, (steps, size, envs.n_agents))
    start = time.process_time()
    for t in range(steps):
        envs.step(actions[t])
    return steps * size / (time.process_time() - start)


def _run(tree: Path, kind: str, name: str, size: int) -> float | list:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, __file__, "--child", kind, name, str(size)], env=env,
                         cwd=tree, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", nargs="?", type=Path, help="source tree of the old code")
    parser.add_argument("after", nargs="?", type=Path, help="source tree of the new code")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--workloads", default=None,
                        help="comma-separated KIND:SCENARIO:SIZE (default: the built-in list), "
                             "e.g. batched:nav10:128,single:nav10:2000")
    parser.add_argument("--child", nargs=3, metavar=("KIND", "SCENARIO", "SIZE"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        kind, name, size = args.child
        print(json.dumps(workload(kind, name, int(size))))
        return
    if args.before is None or args.after is None:
        parser.error("give the two source trees: BEFORE AFTER")
    trees = {"before": args.before.resolve(), "after": args.after.resolve()}
    for tag, tree in trees.items():
        if not (tree / "pymunk_fair" / "__init__.py").is_file():
            parser.error(f"{tag} {tree}: no pymunk_fair package there")
    workloads = WORKLOADS
    if args.workloads:
        workloads = []
        for item in args.workloads.split(","):
            kind, name, size = item.split(":")
            if kind not in ("single", "batched", "deployed"):
                parser.error(f"--workloads {item}: KIND must be single, batched or deployed")
            workloads.append((kind, name, int(size)))
    speed: dict[tuple, dict[str, list[float]]] = {w: {"before": [], "after": []}
                                                  for w in workloads}
    digests: dict[tuple, set[str]] = {w: set() for w in workloads}
    for r in range(args.rounds):
        for w in workloads:
            for tag in (("before", "after") if r % 2 else ("after", "before")):
                got = _run(trees[tag], *w)
                if isinstance(got, list):
                    got, digest = got
                    digests[w].add(digest)
                speed[w][tag].append(got)
    print(f"env steps per CPU second, median of {args.rounds} alternating rounds")
    print("| workload | scenario | size | before | after | after / before | same episodes |")
    print("|---|---|---|---|---|---|---|")
    for (kind, name, size), s in speed.items():
        b, a = statistics.median(s["before"]), statistics.median(s["after"])
        what = {"single": f"{size} steps", "batched": f"{size} envs"}.get(kind, f"{size} agents")
        same = {0: "", 1: "yes"}.get(len(digests[(kind, name, size)]), "no")
        print(f"| {kind} | {name} | {what} | {b:,.0f} | {a:,.0f} | {a / b:.2f}× | {same} |")


if __name__ == "__main__":
    main()

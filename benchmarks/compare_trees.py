"""Before against after: the same env workloads timed under two source trees, alternately.

Usage::

    git worktree add /tmp/before 87aef82          # any earlier commit
    python benchmarks/compare_trees.py /tmp/before . --rounds 3

Each workload runs in a fresh process whose ``PYTHONPATH`` points at one tree, so the two
versions of ``pymunk_fair`` never meet in one interpreter; the trees alternate in every round
so that a slow moment of the machine falls on both. A workload is either one env (random
actions, resets included) or the vector env of B envs (``make_vector_env``, which every
version has); the figure is env steps per second of CPU time, and the table shows the median
over rounds and the ratio after / before.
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


def workload(kind: str, name: str, size: int) -> float:
    """Env steps per CPU second of one workload (run inside the child process)."""
    import numpy as np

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


def _run(tree: Path, kind: str, name: str, size: int) -> float:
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
            if kind not in ("single", "batched"):
                parser.error(f"--workloads {item}: KIND must be single or batched")
            workloads.append((kind, name, int(size)))
    speed: dict[tuple, dict[str, list[float]]] = {w: {"before": [], "after": []}
                                                  for w in workloads}
    for r in range(args.rounds):
        for w in workloads:
            for tag in (("before", "after") if r % 2 else ("after", "before")):
                speed[w][tag].append(_run(trees[tag], *w))
    print(f"env steps per CPU second, median of {args.rounds} alternating rounds")
    print("| workload | scenario | size | before | after | after / before |")
    print("|---|---|---|---|---|---|")
    for (kind, name, size), s in speed.items():
        b, a = statistics.median(s["before"]), statistics.median(s["after"])
        what = f"{size} steps" if kind == "single" else f"{size} envs"
        print(f"| {kind} | {name} | {what} | {b:,.0f} | {a:,.0f} | {a / b:.2f}× |")


if __name__ == "__main__":
    main()

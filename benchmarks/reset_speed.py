"""Time the parts of an episode reset: placement, building the pymunk world, the whole reset.

Usage::

    python benchmarks/reset_speed.py --scenarios nav3,nav10,nav3-walls,formation-circle

For each scenario, prints the median CPU time (µs) of one call of ``place`` (random layout),
``World.build`` (the episode's pymunk space, bodies moved in from the last episode) and
``Core.reset_env`` (both, plus the first distances, occupancy and assignment), over
``--repeats`` interleaved rounds of ``--calls`` calls each.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from pymunk_fair.assign import load_fair_kernel
from pymunk_fair.core import Core
from pymunk_fair.placement import place
from pymunk_fair.scenario import load_scenario
from pymunk_fair.world import World


def _per_call(fn, calls: int) -> float:
    start = time.process_time()
    for i in range(calls):
        fn(i)
    return (time.process_time() - start) / calls * 1e6


def reset_parts(name: str, calls: int, repeats: int, seed: int) -> dict[str, float]:
    """Median µs per call of placement, world build and the core's whole reset."""
    load_fair_kernel()  # time the steady state, not the first seconds' enumeration
    sc = load_scenario(name)
    rng = np.random.default_rng(seed)
    layouts = [place(sc, rng) for _ in range(64)]
    world = World(sc)
    world.build(layouts[0], rng)
    core = Core(sc, 1)
    core.reset_env(0, rng)
    parts = {
        "place": lambda i: place(sc, rng),
        "build": lambda i: world.build(layouts[i % len(layouts)], rng),
        "reset": lambda i: core.reset_env(0, rng),
    }
    times: dict[str, list[float]] = {k: [] for k in parts}
    for _ in range(repeats):
        for key, fn in parts.items():
            times[key].append(_per_call(fn, calls))
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="nav3,nav10,nav3-walls,formation-circle")
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print("| scenario | place µs | World.build µs | whole reset µs |")
    print("|---|---|---|---|")
    for name in args.scenarios.split(","):
        t = reset_parts(name, args.calls, args.repeats, args.seed)
        print(f"| {name} | {t['place']:.0f} | {t['build']:.0f} | {t['reset']:.0f} |")


if __name__ == "__main__":
    main()

"""Profile single-env steps of one scenario and print the top of the call tree.

Uses pyinstrument when it is installed (a statistical profiler with low overhead, so the tree
shows where a step's time really goes); otherwise falls back to cProfile sorted by cumulative
time. Actions are uniform random, drawn from a seeded generator, and finished episodes are
reset, exactly like ``pymunk_fair.bench``.

Usage::

    python benchmarks/profile_env.py nav3 --steps 20000
    python benchmarks/profile_env.py nav10-walls --steps 5000 --set reward.variant=OA
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from pymunk_fair.assign import load_fair_kernel
from pymunk_fair.env import parallel_env
from pymunk_fair.scenario import parse_set_option


def run_steps(env: Any, steps: int, seed: int) -> float:
    """Step ``env`` ``steps`` times under random actions; return the elapsed seconds."""
    env.reset(seed=seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    for k, a in enumerate(env.possible_agents):
        spaces[a].seed(seed + k)
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            env.reset(seed=int(rng.integers(2**31)))
        env.step({a: spaces[a].sample() for a in env.agents})
    return time.perf_counter() - start


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="nav3", help="bundled name or YAML path")
    parser.add_argument("--steps", type=int, default=10000, help="env steps to profile")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="scenario override, e.g. reward.variant=OA (repeatable)")
    parser.add_argument("--depth", type=int, default=40,
                        help="lines of the profile to print (cProfile) / tree depth hint")
    parser.add_argument("--cprofile", action="store_true", help="use cProfile even if "
                        "pyinstrument is installed")
    args = parser.parse_args(argv)
    overrides = dict(parse_set_option(text) for text in args.set)
    load_fair_kernel()  # profile the steady state, not the first seconds' enumeration
    env = parallel_env(args.scenario, **overrides)
    run_steps(env, 200, args.seed)  # warm-up: imports, caches, first-call costs

    try:
        if args.cprofile:
            raise ImportError
        from pyinstrument import Profiler
    except ImportError:
        import cProfile
        import pstats

        profiler = cProfile.Profile()
        profiler.enable()
        elapsed = run_steps(env, args.steps, args.seed)
        profiler.disable()
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(args.depth)
    else:
        profiler = Profiler(interval=0.0001)
        profiler.start()
        elapsed = run_steps(env, args.steps, args.seed)
        profiler.stop()
        print(profiler.output_text(unicode=False, color=False, show_all=False))
    print(f"{args.scenario}: {args.steps} steps in {elapsed:.2f} s under the profiler "
          f"({1e6 * elapsed / args.steps:.0f} us/step, profiler overhead included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

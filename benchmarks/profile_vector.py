"""Profile the vector env with pyinstrument: where a step of B envs goes.

Usage::

    python benchmarks/profile_vector.py --scenario nav3 --envs 32 --env-steps 8000

Random actions, resets included; prints pyinstrument's call tree (``pip install -e
'.[bench]'``). Divide a node's seconds by the env steps for µs per env step.
"""

from __future__ import annotations

import argparse

import numpy as np
from pyinstrument import Profiler

from pymunk_fair.assign import load_fair_kernel
from pymunk_fair.vector import make_vector_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="nav3")
    parser.add_argument("--envs", type=int, default=32)
    parser.add_argument("--env-steps", type=int, default=8000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    load_fair_kernel()  # profile the steady state, not the first seconds' enumeration
    envs = make_vector_env(args.scenario, args.envs, seed=args.seed)
    envs.reset()
    steps = max(1, args.env_steps // args.envs)
    actions = np.random.default_rng(args.seed).integers(0, 5, (steps, args.envs, envs.n_agents))
    profiler = Profiler(interval=0.0002)
    profiler.start()
    for t in range(steps):
        envs.step(actions[t])
    profiler.stop()
    print(f"{steps * args.envs} env steps of {args.scenario} in {args.envs} envs")
    print(profiler.output_text(unicode=False, show_all=False))


if __name__ == "__main__":
    main()

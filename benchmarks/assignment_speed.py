"""Time the goal-assignment functions on env-like cost matrices.

The env recomputes an assignment every step, so the number that matters is the per-call latency
on small matrices.  Cost matrices are Euclidean distances between agents and goals placed
uniformly in [-1, 1]^2 (square: as many goals as agents), like the env builds them.

Usage::

    python benchmarks/assignment_speed.py --repeats 500 --seed 0 --json results.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import scipy

from pymunk_fair.assign import _kernel as fair_kernel
from pymunk_fair.assign import (
    fair_assignment,
    fair_assignment_batch,
    optimal_assignment,
    random_assignment,
)

DEFAULT_NS = (3, 10, 50)
DEFAULT_REPEATS = 300
WARMUP_CALLS = 5
# Problems per call in the batched measurement (envs of a vector env).
BATCH = 128


def distance_costs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Agent-goal Euclidean distances, shape (n, n), for positions uniform in [-1, 1]^2."""
    agents = rng.uniform(-1.0, 1.0, size=(n, 2))
    goals = rng.uniform(-1.0, 1.0, size=(n, 2))
    return np.linalg.norm(agents[:, None, :] - goals[None, :, :], axis=-1)


def _median_call_us(call: Callable[[int], object], n_calls: int) -> float:
    """Median wall time in microseconds of ``call(k)`` for k = 0..n_calls-1, timed one by one.

    Timing each call separately (instead of a loop average) keeps a rare slow call, e.g. a
    garbage collection, from shifting the figure; the median is what a typical env step pays.
    """
    for index in range(min(WARMUP_CALLS, n_calls)):
        call(index)
    timings = np.empty(n_calls)
    clock = time.perf_counter_ns
    for index in range(n_calls):
        start = clock()
        call(index)
        timings[index] = clock() - start
    return float(np.median(timings)) / 1e3


def measure(
    ns: Sequence[int] = DEFAULT_NS, repeats: int = DEFAULT_REPEATS, seed: int = 0
) -> list[dict]:
    """Median per-call latency of the three assignment functions for each problem size.

    Parameters
    ----------
    ns : sequence of int
        Numbers of agents (= goals) to time.
    repeats : int
        Number of timed calls per function and size, each on a fresh random cost matrix.
    seed : int
        Seed of the generator producing the positions (and the random assignments).

    Returns
    -------
    list of dict
        One dict per size with keys ``n``, ``repeats``, ``random_us``, ``optimal_us``,
        ``fair_us`` (median microseconds per call), ``fair_over_optimal``, and the env's
        batched entry :func:`~pymunk_fair.assign.fair_assignment_batch` (the compiled kernel
        when numba is installed): ``batch1_us`` for one problem per call and ``batch_us``, per
        problem, for ``BATCH`` problems per call (``kernel``: whether numba ran).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    rng = np.random.default_rng(seed)
    results = []
    for n in ns:
        costs = [distance_costs(rng, n) for _ in range(repeats)]
        assign_rng = np.random.default_rng(seed)
        # Default arguments bind this iteration's values (the lambdas run inside the iteration
        # anyway, but this keeps them correct if the timing is ever deferred).
        random_us = _median_call_us(
            lambda _k, n=n, gen=assign_rng: random_assignment(n, n, gen), repeats
        )
        optimal_us = _median_call_us(lambda k, costs=costs: optimal_assignment(costs[k]), repeats)
        fair_us = _median_call_us(lambda k, costs=costs: fair_assignment(costs[k]), repeats)
        singles = [c[None] for c in costs]
        for k in range(repeats):  # the same answer as the reference solver, checked
            np.testing.assert_array_equal(fair_assignment_batch(singles[k])[0],
                                          fair_assignment(costs[k]))
        batch1_us = _median_call_us(lambda k, s=singles: fair_assignment_batch(s[k]), repeats)
        stacks = [np.stack([distance_costs(rng, n) for _ in range(BATCH)])
                  for _ in range(max(3, repeats // BATCH))]
        batch_us = _median_call_us(
            lambda k, st=stacks: fair_assignment_batch(st[k % len(st)]), repeats) / BATCH
        results.append(
            {
                "n": int(n),
                "repeats": int(repeats),
                "random_us": random_us,
                "optimal_us": optimal_us,
                "fair_us": fair_us,
                "fair_over_optimal": fair_us / optimal_us,
                "batch1_us": batch1_us,
                "batch_us": batch_us,
                "kernel": fair_kernel.AVAILABLE,
            }
        )
    return results


def format_table(results: list[dict]) -> str:
    """Render :func:`measure` results as a fixed-width text table."""
    header = (f"{'n':>4}  {'random µs':>10}  {'optimal µs':>11}  {'fair µs':>9}  "
              f"{'fair/opt':>8}  {'batch(1) µs':>11}  {f'batch({BATCH}) µs/problem':>22}")
    lines = [header, "-" * len(header)]
    for row in results:
        lines.append(
            f"{row['n']:>4}  {row['random_us']:>10.1f}  {row['optimal_us']:>11.1f}  "
            f"{row['fair_us']:>9.1f}  {row['fair_over_optimal']:>8.1f}  "
            f"{row['batch1_us']:>11.1f}  {row['batch_us']:>22.2f}"
        )
    kernel = results and results[0]["kernel"]
    lines.append("batch: pymunk_fair.assign.fair_assignment_batch, "
                 + ("compiled kernel (numba)" if kernel else "without numba"))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=DEFAULT_REPEATS,
                        help="timed calls per function and size (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default %(default)s)")
    parser.add_argument("--ns", type=int, nargs="+", default=list(DEFAULT_NS),
                        help="problem sizes n (agents = goals) (default %(default)s)")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH",
                        help="also write the results as JSON to PATH")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")

    results = measure(ns=args.ns, repeats=args.repeats, seed=args.seed)
    print(f"median per call over {args.repeats} matrices, seed {args.seed}, "
          f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}")
    print(format_table(results))
    if args.json is not None:
        payload = {
            "benchmark": "assignment_speed",
            "seed": args.seed,
            "repeats": args.repeats,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "machine": platform.machine(),
            "results": results,
        }
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

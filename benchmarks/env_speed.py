"""Single-env steps/s of pymunk-fair nav<N> against MPE2 simple_spread<N>, in one run.

Random actions, one env, resets included (see :func:`pymunk_fair.bench.env_speed_report`).
Both envs are timed in the same process, so the ratio is meaningful on any machine; the
absolute numbers are not. MPE2 is optional (``pip install -e '.[bench]'``).

Usage::

    python benchmarks/env_speed.py --steps 3000 --repeats 5 --agents 3,10 --json speed.json
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from pymunk_fair.bench import env_speed_report, parse_counts


def _agent_counts(text: str) -> list[int]:
    try:
        return parse_counts(text, "--agents")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements; the best counts")
    parser.add_argument("--agents", type=_agent_counts, default=[3, 10],
                        help="comma-separated agent counts (default 3,10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="also write the results as JSON to FILE")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be at least 1")
    report = env_speed_report(args.agents, steps=args.steps, repeats=args.repeats, seed=args.seed)
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Agent-steps/s of many envs stepped together: the batched env, the loop over single envs and
VMAS ``navigation`` on CPU (same agent count), all in one run.

Random actions, resets included (see :func:`pymunk_fair.bench.vector_speed_report`). VMAS is
optional (``pip install -e '.[bench]'``).

Usage::

    python benchmarks/vector_speed.py --envs 1,8,32,128 --scenarios nav3,nav10 --json vec.json
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from pymunk_fair.bench import parse_counts, vector_speed_report


def _counts(text: str) -> list[int]:
    try:
        return parse_counts(text, "--envs")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=_counts, default=[1, 8, 32, 128])
    parser.add_argument("--scenarios", default="nav3,nav10", help="comma-separated scenarios")
    parser.add_argument("--env-steps", type=int, default=4000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements; the best counts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, metavar="FILE")
    args = parser.parse_args(argv)
    if args.env_steps < 1 or args.repeats < 1:
        parser.error("--env-steps and --repeats must be at least 1")
    names = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    report = vector_speed_report(names, args.envs, env_steps=args.env_steps,
                                 repeats=args.repeats, seed=args.seed)
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

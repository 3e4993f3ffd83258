"""The command line shared by the measurement modules (``python -m agents.paper.protocol_search``,
``agents.paper.fen_readings``, ``agents.paper.formation_options``): inputs, ``--out FILE.json`` and
``--episodes``; the result is written as JSON and printed as a Markdown table."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any


def measurement_main(doc: str, inputs_help: str, run: Callable[[list[Path], int], Any],
                     table: Callable[[Any], str], argv: list[str] | None = None,
                     many: bool = True) -> Any:
    """Parse ``argv``, ``run(inputs, episodes)``, write its JSON to ``--out``, print
    ``table(result)``; returns the result. ``many``: one or more inputs, else exactly one."""
    parser = argparse.ArgumentParser(description=" ".join(doc.strip().split("\n\n")[0].split()))
    parser.add_argument("inputs", nargs="+" if many else 1, type=Path, help=inputs_help)
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per evaluation")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes}: expected at least 1")
    result = run(args.inputs, args.episodes)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(table(result))
    return result

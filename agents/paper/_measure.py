"""The command line shared by the measurement modules (``python -m agents.paper.protocol_search``,
``agents.paper.fen_readings``, ``agents.paper.formation_options``): inputs, ``--out FILE.json`` and
``--episodes``; the result is written as JSON and printed as a Markdown table. Those that play
model files at several agent counts (``agents.paper.assignment_gap``,
``agents.paper.scale_unfinished``) build theirs with :func:`models_parser` and
:func:`parse_models`, and play their episodes from :func:`nav_episodes`."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..files import write_json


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
    write_result(args.out, result, indent=1)
    print(table(result))
    return result


def write_result(path: Path, result: Any, indent: int = 2) -> None:
    """Write a measurement's ``result`` as JSON to ``path`` (atomically), making its folder
    first: ``--out`` may name a folder that does not exist yet."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, result, indent=indent)


def models_parser(doc: str, agents: str, episodes: int) -> argparse.ArgumentParser:
    """A parser of model files, ``--agents`` (default ``agents``), ``--episodes`` (default
    ``episodes``) and ``--out FILE.json``; add options of your own, then :func:`parse_models`."""
    parser = argparse.ArgumentParser(description=" ".join(doc.strip().split("\n\n")[0].split()))
    parser.add_argument("checkpoints", nargs="+", type=Path, help="model files to play")
    parser.add_argument("--agents", default=agents, help="agent counts, comma-separated")
    parser.add_argument("--episodes", type=int, default=episodes, help="episodes per evaluation")
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    parser.add_argument("--label", help="row labels, one per model, comma separated "
                        "(default: the file names, as pymunk-fair eval names its rows)")
    return parser


def parse_models(parser: argparse.ArgumentParser,
                 argv: list[str] | None) -> tuple[argparse.Namespace, list[int]]:
    """The parsed arguments (``labels``: the row label of each model) and the agent counts; a
    bad count list, ``--episodes`` below 1, a missing model file or bad ``--label`` ends the
    command with one line naming it."""
    args = parser.parse_args(argv)
    try:
        counts = [int(x) for x in args.agents.split(",")]
    except ValueError:
        parser.error(f"--agents {args.agents!r}: expected integers separated by commas")
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes}: expected at least 1")
    for path in args.checkpoints:
        if not path.is_file():
            parser.error(f"{path}: no such model file")
    from ..api import InputError, row_labels

    try:
        args.labels = row_labels(args.checkpoints, args.label)
    except InputError as exc:
        parser.error(str(exc))
    return args, counts


def nav_episodes(n_agents: int, count: int, seed: int,
                 overrides: dict[str, Any] | None = None) -> tuple[Any, Any, dict[str, Any]]:
    """``count`` nav3 episodes with ``n_agents`` agents under the paper protocol
    (:func:`agents.protocols.paper_protocol`: above 10 agents the arena grown to keep the
    density of 10) and ``overrides``, reset: the scenario, the vector env (episode k seeded
    seed + 1000 k, as :func:`agents.evaluate.evaluate_policy` seeds them) and its
    observations."""
    import pymunk_fair
    from pymunk_fair.vector import make_vector_env

    from ..evaluate import eval_scenario
    from ..protocols import paper_protocol

    size, length = paper_protocol(False, n_agents)
    sc = eval_scenario(pymunk_fair.load_scenario("nav3"), n_agents, size, length)
    if overrides:
        sc = sc.override(**overrides)
    envs = make_vector_env(sc, count, seed=seed)
    return sc, envs, envs.reset()

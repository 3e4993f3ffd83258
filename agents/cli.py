"""The ``pymunk-fair`` command line.

It sits on top of both packages (``pymunk_fair`` never imports ``agents``); torch is imported
only inside the commands that need it. Bad input exits with code 2 and one line on stderr.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Fair multi-agent navigation on a pymunk world: validate, bench, render, train, eval.",
    pretty_exceptions_enable=False,
)


def _fail(message: str) -> None:
    typer.echo(message, err=True)
    raise typer.Exit(code=2)


def _overrides(sets: list[str] | None) -> dict:
    from pymunk_fair.scenario import parse_set_option

    out = {}
    for item in sets or []:
        key, value = parse_set_option(item)
        out[key] = value
    return out


SetOption = Annotated[
    Optional[list[str]],  # noqa: UP045 - typer needs Optional here
    typer.Option("--set", help="Override a scenario field, e.g. --set reward.fairness_lambda=2."),
]


@app.command()
def validate(
    scenario: Annotated[str, typer.Argument(help="Scenario YAML file or bundled name.")],
    set_: SetOption = None,
    seeds: Annotated[int, typer.Option(help="Trial placements to run (seeds 0..N-1).")] = 3,
) -> None:
    """Check a scenario file: prints ``ok`` or one line naming the field at fault (exit 2)."""
    from pymunk_fair.placement import place
    from pymunk_fair.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(scenario, **_overrides(set_))
        import numpy as np

        for seed in range(seeds):
            place(sc, np.random.default_rng(seed))
    except ScenarioError as exc:
        msg = str(exc)
        label = str(scenario)
        _fail(msg if msg.startswith(label) else f"{label}: {msg}")
    typer.echo("ok")


@app.command()
def scenarios() -> None:
    """List the bundled scenarios (loadable by name)."""
    from pymunk_fair.scenario import bundled_scenarios, load_scenario

    for name in bundled_scenarios():
        typer.echo(f"{name:22s} {load_scenario(name).description}")


@app.command()
def bench(
    steps: Annotated[int, typer.Option(help="Env steps per measurement.")] = 2000,
    agents: Annotated[str, typer.Option(help="Agent counts, comma separated.")] = "3,10",
    repeats: Annotated[int, typer.Option(help="Repeats; the best is reported.")] = 3,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Write results as JSON.")] = None,  # noqa: UP045
) -> None:
    """Single-env steps/s with random actions (full observations, FA every step), and MPE2
    simple_spread at the same agent counts in the same run when mpe2 is installed."""
    from pymunk_fair.bench import env_speed_report

    try:
        counts = [int(x) for x in agents.split(",") if x.strip()]
    except ValueError:
        _fail(f"--agents {agents}: expected comma-separated integers")
    results = env_speed_report(counts, steps=steps, repeats=repeats, seed=seed, echo=typer.echo)
    if json_out is not None:
        json_out.write_text(json.dumps(results, indent=2))
        typer.echo(f"wrote {json_out}")


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()

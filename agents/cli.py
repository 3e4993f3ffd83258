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


@app.command()
def render(
    scenario: Annotated[str, typer.Argument(help="Scenario YAML file or bundled name.")],
    out: Annotated[
        Optional[Path],  # noqa: UP045 - typer needs Optional here
        typer.Option("--out", help="Video to write: FILE.mp4 or FILE.gif."),
    ] = None,
    trajectory: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--trajectory", help="Figure of the first episode: FILE.png (.pdf, .svg)."),
    ] = None,
    checkpoint: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--checkpoint", help="Trained policy (arrives with the trainer)."),
    ] = None,
    policy: Annotated[
        str, typer.Option(help="Without a checkpoint: random (legal actions) or greedy (scripted).")
    ] = "random",
    steps: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Steps per episode at most (default: the episode length)."),
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes, one after the other.")] = 1,
    seed: Annotated[int, typer.Option(help="Seeds the env and the random policy.")] = 0,
    fps: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(help="Frames per second (default: the scenario's render.fps)."),
    ] = None,
    hold: Annotated[float, typer.Option(help="GIF: extra seconds on the last frame.")] = 0.0,
    set_: SetOption = None,
) -> None:
    """Render episodes to a video (--out) and/or a trajectory figure (--trajectory).

    Frame size, camera and what is drawn come from the scenario's render block, e.g.
    --set render.width=400 --set render.show_edges=true.
    """
    from pymunk_fair.scenario import ScenarioError, load_scenario

    if checkpoint is not None:
        _fail("--checkpoint: trained policies arrive with the trainer (issue 4)")
    if out is None and trajectory is None:
        _fail("render: nothing to write; give --out FILE.mp4|FILE.gif and/or --trajectory FILE.png")
    if out is not None and out.suffix.lower() not in (".mp4", ".gif"):
        _fail(f"--out {out}: expected a .mp4 or .gif file")
    if trajectory is not None and trajectory.suffix.lower() not in (".png", ".pdf", ".svg"):
        _fail(f"--trajectory {trajectory}: expected a .png, .pdf or .svg file")
    if policy not in ("random", "greedy"):
        _fail(f"--policy {policy}: expected random or greedy")
    if steps is not None and steps < 1:
        _fail(f"--steps {steps}: expected at least 1")
    if episodes < 1:
        _fail(f"--episodes {episodes}: expected at least 1")
    if fps is not None and not fps > 0:
        _fail(f"--fps {fps}: expected a positive number")
    if hold < 0:
        _fail(f"--hold {hold}: expected 0 or more seconds")
    try:
        sc = load_scenario(scenario, **_overrides(set_))
        if steps is not None and steps > sc.episode.length:
            # Asking for more steps than an episode has means a longer episode.
            sc = sc.override(**{"episode.length": steps})
    except ScenarioError as exc:
        msg = str(exc)
        _fail(msg if msg.startswith(str(scenario)) else f"{scenario}: {msg}")

    import pymunk_fair
    from pymunk_fair.trajectory import TrajectoryRecorder, plot_trajectory, record_episode
    from pymunk_fair.video import greedy_policy, random_policy, record_video

    env = pymunk_fair.parallel_env(sc, render_mode="rgb_array" if out is not None else None)
    act = random_policy(env, seed) if policy == "random" else greedy_policy(env)
    record = None
    try:
        if out is not None:
            recorder = TrajectoryRecorder()

            def keep_first(e: object, episode: int, step: int) -> None:
                if episode == 0:
                    (recorder.start if step == 0 else recorder.record)(e)

            n = record_video(env, act, out, episodes=episodes, fps=fps, seed=seed,
                             max_steps=steps, progress=True, hold_last_s=hold,
                             on_step=keep_first if trajectory is not None else None)
            r = sc.render
            typer.echo(f"wrote {out} ({n} frames, {r.width}x{r.height})")
            if trajectory is not None:
                record = recorder.result()
        elif trajectory is not None:
            record = record_episode(env, act, seed=seed, max_steps=steps)
    except (OSError, RuntimeError) as exc:
        _fail(f"render: {exc}".splitlines()[0])
    finally:
        env.close()
    if trajectory is not None and record is not None:
        plot_trajectory(record, trajectory)
        typer.echo(f"wrote {trajectory} ({record.steps} steps)")


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()

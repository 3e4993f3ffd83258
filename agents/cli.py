"""The ``pymunk-fair`` command line.

It sits on top of both packages (``pymunk_fair`` never imports ``agents``). Each command
parses its options, makes one call into :mod:`agents.api` (validate, render, train, eval),
:mod:`pymunk_fair.bench` (bench) or the paper application :mod:`agents.paper` (reproduce),
and prints what comes back; torch is imported only inside the commands that need it. Bad
input exits with code 2 and one line on stderr.
"""

from __future__ import annotations

import errno
import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from .files import write_json


class _FlagOption(TyperOption):
    """An option whose help shows no value placeholder when it is a flag (typer's rich help
    prints ``--vector <bool>``, which invites ``--vector true``)."""

    def display_type_rich(self, ctx):
        return None if self.is_flag else super().display_type_rich(ctx)


class _Argument(TyperArgument):
    """An argument named in capitals in usage lines (``SCENARIO``, ``[EXPERIMENTS]...``)
    rather than typer's ``{scenario}``."""

    def _usage_display_name(self) -> str:
        name = self.metavar or (self.name or "").upper()
        name = name if self.required else f"[{name}]"
        return f"{name}..." if self.nargs != 1 else name

    def get_error_hint(self, *ctx) -> str:  # click passes ctx, typer's vendored click not
        return f"'{self.metavar or (self.name or '').upper()}'"  # as in the usage line


class _PlainHelp:
    """Mixin for the app and its commands: their parameters, --help included, render through
    :class:`_FlagOption` and :class:`_Argument` (typer offers no hook for the classes it
    builds parameters with, so they are re-classed here; both only change help text)."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        for param in params:
            if type(param) is TyperOption:
                param.__class__ = _FlagOption
            elif type(param) is TyperArgument:
                param.__class__ = _Argument
        return params


def _unwrap(text: str) -> str:
    """A docstring with each paragraph on one line: typer's rich help keeps the line breaks of
    all paragraphs but the first, so a docstring wrapped at 100 columns would break
    mid-sentence in an 80-column terminal."""
    import inspect

    paragraphs = inspect.cleandoc(text).split("\n\n")
    return "\n\n".join(" ".join(line.strip() for line in p.splitlines()) for p in paragraphs)


class _Command(_PlainHelp, TyperCommand):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.help:
            self.help = _unwrap(self.help)


class _Group(_PlainHelp, TyperGroup):
    pass


app = typer.Typer(
    cls=_Group,
    add_completion=False,
    no_args_is_help=True,
    help="Fair multi-agent navigation on a pymunk world: validate, bench, render, train, eval.",
    pretty_exceptions_enable=False,
)


def _fail(message: str) -> None:
    typer.echo(message, err=True)
    raise typer.Exit(code=2)


def _fail_scenario(scenario: object, exc: Exception) -> None:
    """Exit 2 with the error, prefixed with the scenario unless the message names it already."""
    from .api import scenario_error

    _fail(str(scenario_error(scenario, exc)))


def _need_learning(command: str) -> None:
    """Exit 2 with one line where the learning side (the ``train`` extra) is not installed:
    the env installs alone, and these commands need torch."""
    from importlib.util import find_spec

    # find_spec, not an import: importing torch takes seconds, and an error in the options
    # should not wait for it.
    if find_spec("torch") is None:
        _fail(f"{command} needs the learning side, which is not installed (torch): "
              "pip install 'pymunk-fair[train]' (on CPU machines install torch from "
              "PyTorch's CPU index first, as the README shows)")


def _check_seed(seed: int | None, option: str = "--seed") -> None:
    if seed is not None and seed < 0:
        _fail(f"{option} {seed}: expected 0 or more (numpy seeds are non-negative)")


def _check_output(path: Path | None, option: str) -> None:
    """Refuse an output path that cannot be written before any work is done, so that a long
    run never ends in a traceback with its results lost."""
    if path is None:
        return
    import os

    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        _fail(f"{option} {path}: is a folder; expected a file name")
    if not parent.is_dir():
        _fail(f"{option} {path}: the folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        _fail(f"{option} {path}: not writable")


def _agent_counts(text: str, option: str = "--agents") -> list[int]:
    """``--agents 3,5,7`` (or another count option) as positive ints, or exit 2 naming it."""
    from pymunk_fair.bench import parse_counts

    try:
        return parse_counts(text, option)
    except ValueError as exc:
        _fail(str(exc))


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


#: validate's --seeds at most: each trial is a reset and 20 steps (a second or so for the
#: largest scenarios), so this bounds validate to minutes.
MAX_TRIAL_SEEDS = 1000


@app.command(cls=_Command)
def validate(
    scenario: Annotated[str, typer.Argument(help="Scenario YAML file or bundled name.")],
    set_: SetOption = None,
    seeds: Annotated[int, typer.Option(
        help="Trial episodes (reset and 20 random steps, values checked finite), seeds 0..N-1 "
             "(1 to 1,000)."
    )] = 3,
) -> None:
    """Check a scenario file: prints "ok", or one line naming the field at fault (exit 2)."""
    from .api import InputError, validate_scenario

    if not 1 <= seeds <= MAX_TRIAL_SEEDS:
        _fail(f"--seeds {seeds}: expected 1 to {MAX_TRIAL_SEEDS:,} trial episodes")
    try:
        validate_scenario(scenario, _overrides(set_), seeds)
    except InputError as exc:
        _fail(str(exc))
    typer.echo("ok")


@app.command(cls=_Command)
def scenarios() -> None:
    """List the bundled scenarios (loadable by name)."""
    from pymunk_fair.scenario import bundled_scenarios, load_scenario

    for name in sorted(bundled_scenarios(), key=_natural_key):
        typer.echo(f"{name:22s} {load_scenario(name).description}")


def _natural_key(name: str) -> list:
    """Sort key with digit runs compared as numbers: nav2, nav3, nav10 (not nav10, nav2)."""
    import re

    return [(0, int(part), "") if part.isdigit() else (1, 0, part)
            for part in re.split(r"(\d+)", name) if part]


@app.command(cls=_Command)
def bench(
    steps: Annotated[int, typer.Option(help="Env steps per measurement.")] = 2000,
    agents: Annotated[str, typer.Option(help="Agent counts, comma separated.")] = "3,10",
    repeats: Annotated[int, typer.Option(help="Repeats; the best is reported.")] = 3,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Write results as JSON.")] = None,  # noqa: UP045
    vector: Annotated[bool, typer.Option(
        "--vector", help="Many envs at once: the vector env vs VMAS navigation.")] = False,
    envs: Annotated[str, typer.Option(help="--vector: env counts, comma separated.")] = "1,8,32,128,512,1024",
    scenarios: Annotated[str, typer.Option(help="--vector: scenarios, comma separated.")] = "nav3,nav10",
    env_steps: Annotated[int, typer.Option(help="--vector: env steps per measurement.")] = 4000,
) -> None:
    """Measure env speed against MPE2 or VMAS, timed in the same run.

    Default: steps/s of one env with random actions (full observations, FA every step),
    beside MPE2 simple_spread with the same agent counts when mpe2 is installed.

    With --vector: agent-steps/s of many envs stepped together in the vector env, beside
    VMAS navigation (CPU, same agent count) when vmas is installed.
    """
    from pymunk_fair.bench import env_speed_report, vector_speed_report

    _check_seed(seed)
    _check_output(json_out, "--json")
    if repeats < 1:
        _fail(f"--repeats {repeats}: expected at least 1")
    if steps < 1:
        _fail(f"--steps {steps}: expected at least 1")
    if vector:
        if env_steps < 1:
            _fail(f"--env-steps {env_steps}: expected at least 1")
        names = [s.strip() for s in scenarios.split(",") if s.strip()]
        from pymunk_fair.scenario import ScenarioError, load_scenario

        for name in names:
            try:
                load_scenario(name)
            except ScenarioError as exc:
                _fail_scenario(name, exc)
        results = vector_speed_report(names, _agent_counts(envs, "--envs"), env_steps=env_steps,
                                      repeats=repeats, seed=seed, echo=typer.echo)
    else:
        results = env_speed_report(_agent_counts(agents), steps=steps, repeats=repeats,
                                   seed=seed, echo=typer.echo)
    if json_out is not None:
        write_json(json_out, results)
        typer.echo(f"wrote {json_out}")


@app.command(cls=_Command)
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
        typer.Option("--checkpoint", help="Trained policy: a checkpoint file or run folder."),
    ] = None,
    policy: Annotated[
        str, typer.Option(help="Without a checkpoint: random (legal actions) or greedy (scripted).")
    ] = "random",
    steps: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Steps per episode at most (default: the episode length)."),
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes, one after the other.")] = 1,
    agents: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Agents (default: the scenario's count), with as many goals on "
                     "navigation scenarios; a trained policy runs with any count."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seeds the env and the random policy.")] = 0,
    fps: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(help="Frames per second (default: the scenario's render.fps)."),
    ] = None,
    hold: Annotated[float, typer.Option(help="GIF: extra seconds on the last frame.")] = 0.0,
    training_semantics: Annotated[
        bool,
        typer.Option("--training-semantics",  # a lone flag: a --no- twin is cut at 80 columns
                     help="With --checkpoint: keep the scenario's training assignment and "
                     "finishing rule instead of the evaluation semantics."),
    ] = False,
    set_: SetOption = None,
) -> None:
    """Render episodes to a video (--out) and/or a trajectory figure (--trajectory).

    Frame size, camera and what is drawn come from the scenario's render block, e.g.
    --set render.width=400 --set render.show_edges=true.
    """
    from .api import InputError, render_episode

    if checkpoint is not None:
        _need_learning("render --checkpoint")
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
    if agents is not None and agents < 1:
        _fail(f"--agents {agents}: expected at least 1")
    if fps is not None and not fps > 0:
        _fail(f"--fps {fps}: expected a positive number")
    import math

    if not math.isfinite(hold) or hold < 0:
        _fail(f"--hold {hold}: expected 0 or more seconds")
    if fps is not None and (not math.isfinite(fps) or fps <= 0):
        _fail(f"--fps {fps}: expected a positive number of frames per second")
    _check_seed(seed)
    _check_output(out, "--out")
    _check_output(trajectory, "--trajectory")
    try:
        result = render_episode(
            scenario, out, trajectory, checkpoint=checkpoint, policy=policy, steps=steps,
            episodes=episodes, agents=agents, seed=seed, fps=fps, hold=hold,
            training_semantics=training_semantics, sets=_overrides(set_))
    except InputError as exc:
        _fail(str(exc))
    if out is not None:
        width, height = result.size
        typer.echo(f"wrote {out} ({result.frames} frames, {width}x{height})")
    if trajectory is not None and result.record is not None:
        m = result.record.metrics
        typer.echo(f"wrote {trajectory} ({result.record.steps} steps; F {m['fairness']:.3f}, "
                   f"S {100 * m['success_rate']:.1f} %, D {m['total_distance']:.3f})"
                   if {"fairness", "success_rate", "total_distance"} <= set(m)
                   else f"wrote {trajectory} ({result.record.steps} steps)")


@app.command(cls=_Command)
def train(
    scenario: Annotated[str, typer.Argument(help="Scenario YAML file or bundled name.")],
    steps: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Env steps to train (default: the scenario's train.total_steps), "
                     "rounded up to whole updates of num_envs x rollout_steps env steps "
                     "(3,200 unless the train block says otherwise): --steps 20000 runs 7 "
                     "updates, 22,400 steps; train's first line says so."),
    ] = None,
    out: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="Run folder for checkpoints and logs (default: runs/SCENARIO)."),
    ] = None,
    seed: Annotated[Optional[int], typer.Option(help="Seed (default: train.seed).")] = None,  # noqa: UP045
    device: Annotated[
        Optional[str], typer.Option(help="cpu or cuda (default: train.device).")  # noqa: UP045
    ] = None,
    resume: Annotated[bool, typer.Option(help="Continue from the newest checkpoint in --out.")] = False,
    workers: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Ray actors collecting rollouts; 0 in-process (default: train.workers)."),
    ] = None,
    ray_address: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Ray cluster for --workers: auto or HOST:PORT (default: a local Ray)."),
    ] = None,
    set_: SetOption = None,
    json_out: Annotated[
        Optional[Path], typer.Option("--json", help="Write the run summary as JSON.")  # noqa: UP045
    ] = None,
) -> None:
    """Train the shared GNN policy with MAPPO (checkpoints, TensorBoard logs, progress bar).

    --workers N collects the rollouts on N Ray actors (docs/scaling.md).
    """
    _need_learning("train")
    from .api import InputError, prepare_training

    if device is not None and device not in ("cpu", "cuda"):
        _fail(f"--device {device}: expected cpu or cuda")
    _check_seed(seed)
    _check_output(json_out, "--json")
    if out is not None and out.exists() and not out.is_dir():
        _fail(f"--out {out}: is a file; expected a run folder")
    if workers is not None and workers < 0:
        _fail(f"--workers {workers}: expected 0 (in-process) or more Ray workers")
    try:
        run = prepare_training(scenario, out, steps=steps, seed=seed, device=device,
                               resume=resume, workers=workers, ray_address=ray_address,
                               sets=_overrides(set_))
    except InputError as exc:
        _fail(str(exc))

    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .checkpoint import CheckpointError
    from .files import FolderBusy
    from .train import TrainingError, resumed_line

    cfg = run.config
    columns = (
        TextColumn("[bold]{task.description}"), BarColumn(),
        TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
        TextColumn("{task.fields[sps]:,.0f} steps/s"), TimeElapsedColumn(), TimeRemainingColumn(),
        TextColumn("S {task.fields[s]}  F {task.fields[f]}"),
    )
    with _progress(columns) as bar:
        task = bar.add_task(f"train {run.scenario.name}", total=cfg.total_steps, sps=0.0,
                            s="-", f="-")

        def on_update(info: dict) -> None:
            ev = info.get("last_eval") or {}
            s = ev.get("success_mean", info.get("episode/success_rate"))
            f = ev.get("fairness_median", info.get("episode/fairness"))
            bar.update(task, completed=info["env_steps"], total=info["total_steps"],
                       sps=info["env_steps_per_s"],
                       s="-" if s is None else f"{100 * s:.1f}%",
                       f="-" if f is None else f"{f:.2f}")

        def on_start(started) -> None:  # the first lines, once set-up errors are ruled out
            if started.checkpoint is not None:
                bar.console.print(resumed_line(started.checkpoint, cfg), highlight=False,
                                  markup=False, soft_wrap=True)  # one line, however long
            elif cfg.init_from is not None:
                bar.console.print(f"starting from the weights of {cfg.init_from}",
                                  highlight=False, markup=False, soft_wrap=True)
            bar.console.print(_steps_line(cfg), highlight=False, markup=False)

        try:
            result = run.run(progress=on_update, on_start=on_start, holder="pymunk-fair train",
                             warn=lambda line: bar.console.print(line, highlight=False,
                                                                 markup=False))
        except (CheckpointError, TrainingError, InputError, FolderBusy) as exc:
            bar.live.transient = True  # the error line replaces the progress display
            bar.stop()
            _fail(f"--out {exc}" if isinstance(exc, FolderBusy) else str(exc))
        except OSError:  # a full disk: main() prints one line naming the file
            bar.live.transient = True
            bar.stop()
            raise
    summary = {
        "scenario": run.scenario.name, "out": str(run.out), "env_steps": result.env_steps,
        "updates": result.updates, "wall_time_s": round(result.wall_time_s, 1),
        "env_steps_per_s": round(result.env_steps_per_s, 1),
        "checkpoint": str(result.checkpoint), "last_eval": result.last_eval,
    }
    typer.echo(json.dumps(summary, indent=2))
    if json_out is not None:
        write_json(json_out, summary)


def _steps_line(cfg) -> str:
    """What ``train`` will run: the train loop rounds total_steps up to whole updates
    (agents/train.py: ``ceil(total_steps / steps_per_update)`` updates)."""
    import math

    per_update = cfg.steps_per_update
    updates = math.ceil(cfg.total_steps / per_update)
    runs = updates * per_update
    plan = f"{updates:,} update{'s' if updates != 1 else ''} of {per_update:,}"
    if cfg.target_success is not None:
        plan += f"; fewer if an evaluation reaches S {cfg.target_success:g}"
    if runs == cfg.total_steps:
        return f"{runs:,} steps will run ({plan})"
    return f"{cfg.total_steps:,} steps requested: {runs:,} will run ({plan})"


def _progress(columns: tuple, quiet: bool = False):
    """The progress display of train, eval and reproduce: rich, on stderr (stdout keeps the
    results); ``quiet`` turns it off."""
    from rich.console import Console
    from rich.progress import Progress

    return Progress(*columns, console=Console(stderr=True), disable=quiet)


@app.command(name="eval", cls=_Command)
def eval_(
    checkpoints: Annotated[list[Path], typer.Argument(help="Checkpoint file(s) or run folder(s).")],
    scenario: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Scenario to evaluate on (default: the one it was trained on), "
                     "with the observation block the model was trained with."),
    ] = None,
    agents: Annotated[str, typer.Option(help="Agent counts, comma separated.")] = "3,5,7,10",
    episodes: Annotated[int, typer.Option(help="Episodes per agent count.")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of the evaluation episodes.")] = 0,
    protocol: Annotated[
        str,
        typer.Option(help="scenario: the scenario's arena and episode length; paper: the "
                     "paper's protocol for the scenario (navigation and walls 3 x 3, 50 steps; "
                     "formations 2 x 2, 50 steps; above 10 agents the arena grows to keep the "
                     "density of 10). --world-size and --episode-length override either."),
    ] = "scenario",
    world_size: Annotated[
        Optional[float], typer.Option(help="Arena side (default: the scenario's).")  # noqa: UP045
    ] = None,
    episode_length: Annotated[
        Optional[int], typer.Option(help="Steps per episode (default: the scenario's).")  # noqa: UP045
    ] = None,
    json_out: Annotated[
        Optional[Path], typer.Option("--json", help="Write all results as JSON.")  # noqa: UP045
    ] = None,
    plot: Annotated[
        Optional[Path], typer.Option(help="Violin plots of F and D per agent count (PNG).")  # noqa: UP045
    ] = None,
    video: Annotated[
        Optional[Path], typer.Option(help="Folder for one mp4 per checkpoint and agent count.")  # noqa: UP045
    ] = None,
    label: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Row labels, one per checkpoint in order, comma separated, e.g. "
                     "--label 'FA+FR seed 0,FA+FR seed 1' (default: each checkpoint's file "
                     "name, e.g. nav3-fafr, or its run folder's name)."),
    ] = None,
    quiet: Annotated[
        bool, typer.Option("--quiet", help="Hide the progress display (shown on stderr).")
    ] = False,
    set_: SetOption = None,
) -> None:
    """Evaluate checkpoints as the paper does (no assignment, any free goal, greedy actions).

    One row per checkpoint and agent count, labelled with the checkpoint's file name or
    --label; --json records each row's label, its reward variant (model) and checkpoint.
    """
    from rich.markup import escape
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    _need_learning("eval")
    from .api import InputError, prepare_evaluation

    counts = _agent_counts(agents)
    if protocol not in ("scenario", "paper"):
        _fail(f"--protocol {protocol}: expected scenario or paper")
    if episodes < 1:
        _fail(f"--episodes {episodes}: expected at least 1")
    _check_seed(seed)
    _check_output(json_out, "--json")
    _check_output(plot, "--plot")
    if video is not None and video.exists() and not video.is_dir():
        _fail(f"--video {video}: is a file; expected a folder")
    try:  # every checkpoint and evaluation scenario is checked before the first episode
        evaluation = prepare_evaluation(
            checkpoints, scenario=scenario, agents=counts, episodes=episodes, seed=seed,
            protocol=protocol, world_size=world_size, episode_length=episode_length,
            labels=label, sets=_overrides(set_) if set_ else None, video=video)
    except InputError as exc:
        _fail(str(exc))
    from .report import eval_tables, labelled_rows, violin_plot

    columns = (
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("episodes"), TimeElapsedColumn(), TimeRemainingColumn(),
    )
    with _progress(columns, quiet) as bar:
        task = bar.add_task("eval", total=evaluation.total_episodes)
        try:
            runs = evaluation.run(
                progress=lambda n: bar.advance(task, n),
                on_row=lambda name, m: bar.update(
                    task, description=escape(f"eval {name}, {m} agents")))
        except InputError as exc:
            _fail(str(exc))
        bar.update(task, description="eval")
    # The table and plots show the labels, in the order the checkpoints were given, and the
    # table each row's variant beside its label.
    typer.echo(eval_tables(runs))
    if json_out is not None:
        write_json(json_out, runs)
        typer.echo(f"wrote {json_out}")
    if plot is not None:
        violin_plot(labelled_rows(runs), plot)
        typer.echo(f"wrote {plot}")


#: average's --last at most: far above any keep_checkpoints a run uses.
MAX_AVERAGED = 1000


@app.command(cls=_Command)
def average(
    checkpoints: Annotated[list[Path], typer.Argument(
        help="One run folder, or checkpoint files of one network and scenario.")],
    last: Annotated[int, typer.Option(
        help="With a run folder: how many of its newest ckpt-*.pt to average (those of the "
             "second half of its updates).")] = 3,
    out: Annotated[Optional[Path], typer.Option(  # noqa: UP045
        help="File to write (default with a run folder: its average-N.pt, which becomes the "
             "folder's final model; needed with files).")] = None,
) -> None:
    """Average the weights of a run's last checkpoints into one model (train.average_last
    does it at the end of training; docs/training.md)."""
    _need_learning("average")
    from .checkpoint import (
        CheckpointError,
        average_checkpoints,
        load_checkpoint,
        save_checkpoint,
        write_average,
    )

    if not 1 <= last <= MAX_AVERAGED:
        _fail(f"--last {last}: expected 1 to {MAX_AVERAGED:,} checkpoints")
    folder = checkpoints[0] if len(checkpoints) == 1 and checkpoints[0].is_dir() else None
    if folder is None:
        for path in checkpoints:
            if path.is_dir():
                _fail(f"{path}: is a folder; give one run folder alone, or checkpoint files")
        if out is None:
            _fail("--out: needed when averaging checkpoint files (where to write the model)")
    _check_output(out, "--out")
    try:
        written = (write_average(folder, last, out) if folder is not None
                   else save_checkpoint(out, average_checkpoints(checkpoints)))
    except CheckpointError as exc:
        _fail(str(exc))
    sources = load_checkpoint(written)["averaged_from"]
    names = ", ".join(f"{s['checkpoint']} (update {s['updates']:,})" for s in sources)
    typer.echo(f"wrote {written}: the mean of the weights of {names}")


@app.command(cls=_Command)
def reproduce(
    experiments: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Argument(help="nav, walls, formation, fen, example, or all.", show_default=False),
    ] = None,
    seeds: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Training seeds per model (0 .. N-1); default 3."),
    ] = None,
    jobs: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Runs trained at once, one process each; default 2 (with "
                     "--ray-address: as many as the cluster's CPUs allow)."),
    ] = None,
    ray_address: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Train each run as a Ray task: HOST:PORT or auto (a running "
                     "cluster; --out on a filesystem all nodes see) or local (a Ray on this "
                     "machine); docs/reproduce.md."),
    ] = None,
    cpus_per_run: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="CPUs each run's Ray task reserves (with --ray-address); default 1."),
    ] = None,
    out: Annotated[Path, typer.Option(help="Sweep folder: one sub-folder per run.")] = Path(
        "runs/reproduce"),
    steps: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Env steps per run (default: each scenario's train.total_steps)."),
    ] = None,
    agents: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Evaluate only these agent counts (quick checks), e.g. 3,5."),
    ] = None,
    episodes: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(help="Episodes per evaluation (default 100, as the paper)."),
    ] = None,
    variants: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Only these models, comma separated, e.g. OA,FA+FR (default: all)."),
    ] = None,
    report: Annotated[
        bool, typer.Option("--report", help="Regenerate the results page from --out.")
    ] = False,
    page: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="Results page written by --report (default: OUT/results.md, its "
                     "figures in OUT/media); the committed page is --page docs/results.md."),
    ] = None,
    readme: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="README whose marked navigation table --report refreshes."),
    ] = None,
    set_: SetOption = None,
) -> None:
    """Train and evaluate the paper's experiments, or write the results page (--report).

    Rerunning skips finished runs and resumes unfinished ones. --report writes the results
    page (tables beside the paper's, figures).

    --ray-address trains the runs as Ray tasks on a cluster, with the same folders, resuming
    and progress display (docs/reproduce.md).
    """
    _need_learning("reproduce")
    from pymunk_fair.scenario import ScenarioError

    from .files import FolderBusy
    from .paper.reproduce import ReproduceError

    names = list(experiments or [])
    if not names and not report:
        _fail("reproduce: name an experiment (nav, walls, formation, fen, example, all) "
              "or pass --report")
    if not names:  # --report alone reads --out: options that train or evaluate do nothing
        given = [flag for flag, value in (("--seeds", seeds), ("--jobs", jobs),
                                          ("--ray-address", ray_address),
                                          ("--cpus-per-run", cpus_per_run),
                                          ("--steps", steps), ("--agents", agents),
                                          ("--episodes", episodes), ("--variants", variants),
                                          ("--set", set_)) if value is not None]
        if given:
            _fail(f"{given[0]}: has no effect with --report alone (it only reads --out); "
                  "name the experiments to train or evaluate them first")
    seeds = 3 if seeds is None else seeds
    if ray_address is None and jobs is None:
        jobs = 2
    if seeds < 1:
        _fail(f"--seeds {seeds}: expected at least 1")
    if jobs is not None and jobs < 1:
        _fail(f"--jobs {jobs}: expected at least 1")
    if cpus_per_run is not None and ray_address is None:
        _fail(f"--cpus-per-run {cpus_per_run}: needs --ray-address (local runs are one "
              "process each, --jobs of them at once)")
    if steps is not None and steps < 1:
        _fail(f"--steps {steps}: expected at least 1")
    if episodes is not None and episodes < 1:
        _fail(f"--episodes {episodes}: expected at least 1")
    counts = tuple(_agent_counts(agents)) if agents else None
    chosen = tuple(v.strip() for v in variants.split(",")) if variants else None
    if names:
        from .paper.reproduce import reproduce as reproduce_experiments

        try:
            failures = reproduce_experiments(
                names, out, seeds=seeds, jobs=jobs, sets=_overrides(set_), steps=steps,
                agents=counts, episodes=episodes, variants=chosen,
                holder="pymunk-fair reproduce", ray_address=ray_address,
                cpus_per_run=1 if cpus_per_run is None else cpus_per_run,
                progress=lambda plans: _sweep_progress(plans, jobs, ray_address,
                                                       cpus_per_run or 1))
        except FolderBusy as exc:
            _fail(f"--out {exc}")
        except (ReproduceError, ScenarioError) as exc:
            _fail(str(exc))
        for line in failures:
            typer.echo(line, err=True)
        if failures:
            raise typer.Exit(code=1)
    if report:
        from .paper.results_page import write_results_page

        try:
            written = write_results_page(out, page, readme=readme)
        except ReproduceError as exc:
            _fail(str(exc))
        typer.echo(f"wrote {written.page}")
        if written.beyond is not None:
            typer.echo(f"wrote {written.beyond}")
        if written.readme_updated:
            typer.echo(f"updated the navigation table of {readme}")
        elif readme is not None:
            typer.echo(f"{readme}: no navigation runs or no table markers; left as it is",
                       err=True)


@contextmanager
def _sweep_progress(plans: list, jobs: int | None, ray_address: str | None = None,
                    cpus_per_run: int = 1) -> Iterator[Callable[[dict], None] | None]:
    """The sweep's progress display (stderr): first a line of what is to do and where, then
    runs done, each active run's steps and the ETA; yields the sweep's status callback."""
    from rich.progress import BarColumn, TextColumn, TimeRemainingColumn

    pending = [p for p in plans if not p.done()]
    to_train = sum(not p.trained() for p in pending)
    to_eval = len(pending) - to_train  # trained already, an evaluation missing
    todo = ", ".join(part for part in (f"{to_train} to train" if to_train else "",
                                        f"{to_eval} trained, to evaluate" if to_eval else "")
                     if part) or "nothing to do"
    if ray_address is None:
        where = f"{jobs} at once"
    else:
        cluster = "a local Ray" if ray_address == "local" else f"the Ray cluster at {ray_address}"
        where = (f"Ray tasks on {cluster}, {cpus_per_run} CPU{'s' if cpus_per_run > 1 else ''} "
                 f"each{f', at most {jobs} at once' if jobs else ''}")
    typer.echo(f"{len(plans)} runs, {len(plans) - len(pending)} done already, {todo}"
               f"{f' ({where})' if pending else ''}", err=True)
    if not pending:
        yield None
        return
    columns = (TextColumn("{task.description}"), BarColumn(),
               TextColumn("{task.completed:,.0f}/{task.total:,.0f}"),
               TextColumn("{task.fields[rate]}"), TimeRemainingColumn())
    with _progress(columns) as bar:
        sweep = bar.add_task("runs done", total=len(plans), completed=len(plans) - len(pending),
                             rate="")
        tasks: dict[str, int] = {}

        def on_status(status: dict) -> None:
            bar.update(sweep, completed=status["done"])
            live = {a["label"] for a in status["active"]}
            for label in list(tasks):
                if label not in live:
                    bar.remove_task(tasks.pop(label))
            for a in status["active"]:
                if a["label"] not in tasks:
                    tasks[a["label"]] = bar.add_task(a["label"], total=a["total_steps"], rate="")
                rate = "evaluating" if a.get("phase") == "eval" else \
                    f"{a['env_steps_per_s']:,.0f} steps/s"
                bar.update(tasks[a["label"]], completed=a["env_steps"], total=a["total_steps"],
                           rate=rate)

        yield on_status


#: Errors of the file system that a user can mend (space, permissions): one line, exit 2.
_USER_OS_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EFBIG,
                   errno.ENAMETOOLONG)


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)
    except OSError as exc:
        if exc.errno not in _USER_OS_ERRORS:
            raise
        where = f" {exc.filename}" if exc.filename else ""
        typer.echo(f"pymunk-fair: cannot write{where}: {exc.strerror}; files written "
                   "before are kept", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()

"""The ``pymunk-fair`` command line.

It sits on top of both packages (``pymunk_fair`` never imports ``agents``); torch is imported
only inside the commands that need it. Bad input exits with code 2 and one line on stderr.
"""

from __future__ import annotations

import errno
import json
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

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
    msg, label = str(exc), str(scenario)
    _fail(msg if msg.startswith(label) else f"{label}: {msg}")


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
    from pymunk_fair.scenario import ScenarioError, load_scenario

    from .config import train_config

    if not 1 <= seeds <= MAX_TRIAL_SEEDS:
        _fail(f"--seeds {seeds}: expected 1 to {MAX_TRIAL_SEEDS:,} trial episodes")
    try:
        sc = load_scenario(scenario, **_overrides(set_))
        try:
            train_config(sc)  # the train: block, exactly as `train` reads it
        except ScenarioError as exc:  # "name: train.field: ..." -> "FILE: train.field: ..."
            raise ScenarioError(str(exc).removeprefix(f"{sc.name}: ")) from None
        for seed in range(seeds):
            _trial_episode(sc, seed)
    except ScenarioError as exc:
        _fail_scenario(scenario, exc)
    typer.echo("ok")


def _trial_episode(sc, seed: int, steps: int = 20) -> None:
    """Reset ``sc`` with ``seed`` and take up to ``steps`` random actions; ScenarioError when a
    body cannot be placed or an observation or reward is not finite."""
    import numpy as np

    from pymunk_fair.env import FairNavEnv
    from pymunk_fair.scenario import ScenarioError

    def check(values, step: int) -> None:
        for value in values:
            for arr in (value.values() if isinstance(value, dict) else [value]):
                if not np.all(np.isfinite(np.asarray(arr, dtype=np.float64))):
                    raise ScenarioError(f"{sc.name}: step {step} with seed {seed} gives a "
                                        "non-finite observation or reward")

    env = FairNavEnv(sc)
    obs, _ = env.reset(seed=seed)
    check(obs.values(), 0)
    rng = np.random.default_rng(seed)
    continuous = sc.agents.action == "continuous"
    for step in range(1, min(steps, sc.episode.length) + 1):
        if not env.agents:
            break
        actions = {a: rng.uniform(-1.0, 1.0, 2).astype(np.float32) if continuous
                   else int(rng.integers(5)) for a in env.agents}
        obs, rewards, _, _, _ = env.step(actions)
        check([*obs.values(), *rewards.values()], step)
    env.close()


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
        "--vector", help="Many envs at once: the batched env vs the loop vs VMAS navigation.")] = False,
    envs: Annotated[str, typer.Option(help="--vector: env counts, comma separated.")] = "1,8,32,128,512,1024",
    scenarios: Annotated[str, typer.Option(help="--vector: scenarios, comma separated.")] = "nav3,nav10",
    env_steps: Annotated[int, typer.Option(help="--vector: env steps per measurement.")] = 4000,
) -> None:
    """Measure env speed against MPE2 or VMAS, timed in the same run.

    Default: steps/s of one env with random actions (full observations, FA every step),
    beside MPE2 simple_spread with the same agent counts when mpe2 is installed.

    With --vector: agent-steps/s of many envs stepped together, beside the loop over single
    envs and VMAS navigation (CPU, same agent count) when vmas is installed.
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


def _one_torch_thread() -> None:
    """Greedy rollouts are many tiny forward passes. On 2 cores a second torch thread gains a
    few percent while the machine is idle (an evaluation took 7.6 s against 8.1 s) and makes
    it several times slower while the other core is busy (the README's evaluation took 12
    minutes beside a training run instead of 2), so eval and render use one thread; the
    greedy actions, and so the rows, are the same either way."""
    import torch

    torch.set_num_threads(1)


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
    from pymunk_fair.scenario import ScenarioError, load_scenario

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
        sc = load_scenario(scenario, **_overrides(set_))
        if steps is not None and steps > sc.episode.length:
            # Asking for more steps than an episode has means a longer episode.
            sc = sc.override(**{"episode.length": steps})
        if agents is not None:  # as eval's --agents: the count, and as many goals if navigating
            count = {"agents.count": agents, "agents.points": None}
            if sc.formation is None:
                count.update({"goals.count": agents, "goals.points": None})
            try:
                sc = sc.override(**count)
            except ScenarioError as exc:
                _fail(f"--agents {agents}: {exc}")
    except ScenarioError as exc:
        _fail_scenario(scenario, exc)

    import pymunk_fair
    from pymunk_fair.trajectory import TrajectoryRecorder, plot_trajectory, record_episode
    from pymunk_fair.video import greedy_policy, random_policy, record_video

    env = pymunk_fair.parallel_env(sc, render_mode="rgb_array" if out is not None else None)
    if checkpoint is not None:
        from .checkpoint import CheckpointError
        from .policy import check_policy_fits, load_policy

        _one_torch_thread()

        try:
            act, payload = load_policy(checkpoint)
            check_policy_fits(payload, sc)
        except CheckpointError as exc:
            _fail(str(exc))
        if not training_semantics:
            # A trained policy is shown as it is deployed (paper 3.3): no assignment, an agent
            # finishes on any free goal.
            from .evaluate import eval_scenario

            env.close()
            env = pymunk_fair.parallel_env(
                eval_scenario(sc), render_mode="rgb_array" if out is not None else None
            )
    else:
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
        m = record.metrics
        typer.echo(f"wrote {trajectory} ({record.steps} steps; F {m['fairness']:.3f}, "
                   f"S {100 * m['success_rate']:.1f} %, D {m['total_distance']:.3f})"
                   if {"fairness", "success_rate", "total_distance"} <= set(m)
                   else f"wrote {trajectory} ({record.steps} steps)")


@app.command(cls=_Command)
def train(
    ctx: typer.Context,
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
    from pymunk_fair.scenario import ScenarioError, load_scenario

    from .checkpoint import CheckpointError
    from .config import train_config

    if device is not None and device not in ("cpu", "cuda"):
        _fail(f"--device {device}: expected cpu or cuda")
    _check_seed(seed)
    _check_output(json_out, "--json")
    if out is not None and out.exists() and not out.is_dir():
        _fail(f"--out {out}: is a file; expected a run folder")
    if workers is not None and workers < 0:
        _fail(f"--workers {workers}: expected 0 (in-process) or more Ray workers")
    try:
        sc = load_scenario(scenario, **_overrides(set_))
        extra = {}
        if workers is not None:
            extra["workers"] = workers
        if ray_address is not None:
            extra["ray_address"] = ray_address
        if steps is not None:
            extra["total_steps"] = steps
        if seed is not None:
            extra["seed"] = seed
        if device is not None:
            extra["device"] = device
        cfg = train_config(sc, **extra)
    except ScenarioError as exc:
        _fail_scenario(scenario, exc)
    if cfg.workers:
        from .ray_workers import RAY_MISSING, split_envs

        try:
            import ray  # noqa: F401
        except ImportError:
            _fail(RAY_MISSING)
        try:
            split_envs(cfg.num_envs, cfg.workers)
        except ValueError as exc:
            _fail(str(exc))
        if cfg.env_workers:
            _fail(f"--workers {cfg.workers}: Ray workers step their envs in-process; "
                  "set train.env_workers=0")
    elif ray_address is not None:
        _fail("--ray-address: needs --workers N (Ray workers) as well")
    if cfg.device == "cuda":  # before anything is written (the trainer checks it again)
        import torch

        if not torch.cuda.is_available():
            _fail("--device cuda: CUDA is not available on this machine")
    run_dir = out if out is not None else Path("runs") / sc.name
    _hold_folder(ctx, run_dir, "--out", "pymunk-fair train")  # one training per run folder
    if run_dir.exists() and not resume and any(run_dir.glob("ckpt-*.pt")):
        _fail(f"--out {run_dir}: holds checkpoints already; pass --resume or another --out")

    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from .train import TrainingError, resume_checkpoint
    from .train import train as run_training

    ckpt = None
    if resume:  # a checkpoint that cannot be resumed: one line, before anything is printed
        import torch

        from .policy import build_model
        from .train import RunningMeanStd, restore_training_state

        try:
            ckpt = resume_checkpoint(run_dir, sc, cfg)
            scratch = build_model(sc, cfg)  # restored into throwaway objects: a dry run
            restore_training_state(ckpt, scratch, torch.optim.Adam(scratch.parameters()),
                                   RunningMeanStd())
        except (CheckpointError, TrainingError) as exc:
            _fail(str(exc))
    logger = None
    try:
        from .train import TensorBoardLog

        logger = TensorBoardLog(run_dir / "tb")
    except ImportError:  # tensorboard is a dependency; keep training if it is broken
        typer.echo("tensorboard is not importable; logging to stdout only", err=True)
    columns = (
        TextColumn("[bold]{task.description}"), BarColumn(),
        TextColumn("{task.completed:,.0f}/{task.total:,.0f} steps"),
        TextColumn("{task.fields[sps]:,.0f} steps/s"), TimeElapsedColumn(), TimeRemainingColumn(),
        TextColumn("S {task.fields[s]}  F {task.fields[f]}"),
    )
    with _progress(columns) as bar:
        task = bar.add_task(f"train {sc.name}", total=cfg.total_steps, sps=0.0, s="-", f="-")

        def on_update(info: dict) -> None:
            ev = info.get("last_eval") or {}
            s = ev.get("success_mean", info.get("episode/success_rate"))
            f = ev.get("fairness_median", info.get("episode/fairness"))
            bar.update(task, completed=info["env_steps"], total=info["total_steps"],
                       sps=info["env_steps_per_s"],
                       s="-" if s is None else f"{100 * s:.1f}%",
                       f="-" if f is None else f"{f:.2f}")

        def on_start() -> None:  # the first lines, once set-up errors are ruled out
            if ckpt is not None:
                from .train import resumed_line

                bar.console.print(resumed_line(ckpt, cfg), highlight=False, markup=False,
                                  soft_wrap=True)  # one line, however long its path
            bar.console.print(_steps_line(cfg), highlight=False, markup=False)

        try:
            result = run_training(sc, cfg, run_dir, resume=resume, checkpoint=ckpt,
                                  progress=on_update, logger=logger, on_start=on_start)
        except (CheckpointError, TrainingError) as exc:
            bar.live.transient = True  # the error line replaces the progress display
            bar.stop()
            _fail(str(exc))
        except OSError:  # a full disk: main() prints one line naming the file
            bar.live.transient = True
            bar.stop()
            raise
        finally:
            if logger is not None:
                logger.close()
    summary = {
        "scenario": sc.name, "out": str(run_dir), "env_steps": result.env_steps,
        "updates": result.updates, "wall_time_s": round(result.wall_time_s, 1),
        "env_steps_per_s": round(result.env_steps_per_s, 1),
        "checkpoint": str(result.checkpoint), "last_eval": result.last_eval,
    }
    typer.echo(json.dumps(summary, indent=2))
    if json_out is not None:
        write_json(json_out, summary)


def _hold_folder(ctx: typer.Context, folder: Path, option: str, what: str) -> None:
    """Lock ``folder`` (:func:`agents.files.folder_lock`) until the command ends, or exit 2
    with one line when another live process holds it."""
    from .files import FolderBusy, folder_lock

    try:
        ctx.with_resource(folder_lock(folder, what))
    except FolderBusy as exc:
        _fail(f"{option} {exc}")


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

    from pymunk_fair.scenario import ScenarioError, load_scenario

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
    labels = _row_labels(checkpoints, label)

    from .checkpoint import CheckpointError  # torch: only once the options are known good
    from .evaluate import eval_scenario, evaluate_policy, with_observation_of
    from .policy import check_policy_fits, load_policy
    from .report import violin_plot
    _one_torch_thread()
    # Every checkpoint and evaluation scenario is checked before the first episode runs.
    loaded = []
    for ck in checkpoints:
        try:
            policy, payload = load_policy(ck)
            trained_on = _scenario_from_payload(payload)  # validated even with --scenario
            # Another scenario keeps the observation the model was trained with.
            base = with_observation_of(trained_on, load_scenario(scenario)) if scenario \
                else trained_on
            base = base.override(**_overrides(set_)) if set_ else base
            check_policy_fits(payload, base)
        except (CheckpointError, ScenarioError) as exc:
            _fail(str(exc))
        for m in counts:
            try:
                eval_scenario(base, m, *_eval_protocol(protocol, base, m, world_size,
                                                       episode_length))
            except ScenarioError as exc:
                _fail(f"--agents {m}: {exc}")
        loaded.append((ck, policy, payload, base))
    runs = []
    columns = (
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("episodes"), TimeElapsedColumn(), TimeRemainingColumn(),
    )
    with _progress(columns, quiet) as bar:
        task = bar.add_task("eval", total=len(loaded) * len(counts) * episodes)
        for name, (ck, policy, payload, base) in zip(labels, loaded, strict=True):
            for m in counts:
                bar.update(task, description=escape(f"eval {name}, {m} agents"))
                size_m, length_m = _eval_protocol(protocol, base, m, world_size, episode_length)
                try:
                    res = evaluate_policy(policy, base, episodes=episodes, seed=seed,
                                          n_agents=m, world_size=size_m,
                                          episode_length=length_m,
                                          progress=lambda n: bar.advance(task, n))
                except ScenarioError as exc:
                    _fail(f"--agents {m}: {exc}")
                res["protocol"]["name"] = protocol
                res["label"] = name
                res["model"] = _variant(payload, ck)
                res["checkpoint"] = payload["path"]
                runs.append(res)
                if video is not None:
                    import pymunk_fair
                    from pymunk_fair.video import record_video

                    video.mkdir(parents=True, exist_ok=True)
                    sc = eval_scenario(base, m, size_m, length_m)
                    env = pymunk_fair.parallel_env(sc, render_mode="rgb_array")
                    record_video(env, policy, video / f"{_file_part(name)}-{m}agents.mp4",
                                 episodes=1, seed=seed)
                    env.close()
        bar.update(task, description="eval")
    # The table and plots show the labels, in the order the checkpoints were given, and the
    # table each row's variant beside its label.
    rows = [{**r, "model": r["label"], "variant": r["model"]} for r in runs]
    typer.echo(_eval_table(rows))
    if json_out is not None:
        write_json(json_out, runs)
        typer.echo(f"wrote {json_out}")
    if plot is not None:
        violin_plot(rows, plot)
        typer.echo(f"wrote {plot}")


def _eval_protocol(
    protocol: str, base: Any, m: int, world_size: float | None, episode_length: int | None
) -> tuple[float | None, int | None]:
    """eval's (arena side, episode length) for m agents: --world-size/--episode-length where
    given, else the paper protocol's (``--protocol paper``) or the scenario's (None)."""
    if protocol != "paper":
        return world_size, episode_length
    from .experiments import paper_protocol

    size, length = paper_protocol(base.formation is not None, m)
    return (world_size if world_size is not None else size,
            episode_length if episode_length is not None else length)


def _row_labels(checkpoints: list[Path], given: str | None) -> list[str]:
    """eval's row labels: --label split on commas (one per checkpoint), else each checkpoint's
    file stem (a run folder's name), made unique with the parent folder where two clash."""
    if given is not None:
        labels = [x.strip() for x in given.split(",")]
        if any(not x for x in labels):
            _fail(f"--label {given}: an empty label; expected one name per checkpoint")
        if len(labels) != len(checkpoints):
            _fail(f"--label {given}: {len(labels)} label{'s' if len(labels) != 1 else ''} for "
                  f"{len(checkpoints)} checkpoint{'s' if len(checkpoints) != 1 else ''}; "
                  "expected one per checkpoint, comma separated")
        twice = next((x for x in labels if labels.count(x) > 1), None)
        if twice is not None:
            _fail(f"--label {given}: {twice!r} given twice; each checkpoint needs its own row")
        return labels
    paths = [Path(c) for c in checkpoints]
    stems = [(p.resolve().name if p.is_dir() else p.stem) or str(p) for p in paths]
    labels = [f"{p.resolve().parent.name}/{stem}" if stems.count(stem) > 1 else stem
              for p, stem in zip(paths, stems, strict=True)]
    seen: dict[str, int] = {}
    for i, x in enumerate(labels):  # the same checkpoint given twice
        seen[x] = seen.get(x, 0) + 1
        if seen[x] > 1:
            labels[i] = f"{x} #{seen[x]}"
    return labels


def _eval_table(rows: list[dict]) -> str:
    """The paper-format table of ``eval``, one per scenario, its protocol line naming it."""
    from .report import results_table

    names = list(dict.fromkeys(r["protocol"].get("scenario", "") for r in rows))
    tables = []
    for name in names:
        table = results_table([r for r in rows if r["protocol"].get("scenario", "") == name],
                              in_order=True)
        if name:
            named = f"Protocol: scenario {name}, "
            table = table.replace("Protocol: ", named)
            if named not in table:  # results_table worded otherwise: say it above the table
                table = f"Scenario: {name}\n{table}"
        tables.append(table)
    return "\n\n".join(tables)


def _file_part(label: str) -> str:
    """A label as part of a file name (FA+FR -> FApFR, a/b -> a_b)."""
    import re

    return re.sub(r"[^\w.-]+", "_", label.replace("+", "p"))


@app.command(cls=_Command)
def reproduce(
    ctx: typer.Context,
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
        typer.Option(help="Runs trained at once, one process each; default 2."),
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
    """
    from pymunk_fair.scenario import ScenarioError

    from .experiments import EXPERIMENTS
    from .reproduce import ReproduceError, plan_runs, run_sweep

    names = list(experiments or [])
    if names == ["all"]:
        names = list(EXPERIMENTS)
    if not names and not report:
        _fail("reproduce: name an experiment (nav, walls, formation, fen, example, all) "
              "or pass --report")
    if not names:  # --report alone reads --out: options that train or evaluate do nothing
        given = [flag for flag, value in (("--seeds", seeds), ("--jobs", jobs),
                                          ("--steps", steps), ("--agents", agents),
                                          ("--episodes", episodes), ("--variants", variants),
                                          ("--set", set_)) if value is not None]
        if given:
            _fail(f"{given[0]}: has no effect with --report alone (it only reads --out); "
                  "name the experiments to train or evaluate them first")
    seeds = 3 if seeds is None else seeds
    jobs = 2 if jobs is None else jobs
    if seeds < 1:
        _fail(f"--seeds {seeds}: expected at least 1")
    if jobs < 1:
        _fail(f"--jobs {jobs}: expected at least 1")
    if steps is not None and steps < 1:
        _fail(f"--steps {steps}: expected at least 1")
    if episodes is not None and episodes < 1:
        _fail(f"--episodes {episodes}: expected at least 1")
    counts = tuple(_agent_counts(agents)) if agents else None
    chosen = tuple(v.strip() for v in variants.split(",")) if variants else None
    if chosen is not None:
        known = {v for n in names for v in EXPERIMENTS[n].variants} if names and all(
            n in EXPERIMENTS for n in names) else None
        bad = [v for v in chosen if known is not None and v not in known]
        if bad:
            _fail(f"--variants {variants}: {bad[0]!r} is not a model of "
                  f"{', '.join(names)} (expected {', '.join(sorted(known))})")
    if names:
        if "fen" in names:
            import importlib.util

            if importlib.util.find_spec("agents.fen") is None:
                _fail("reproduce fen: the FEN baseline (agents/fen.py) is not in this install")
        _hold_folder(ctx, out, "--out", "pymunk-fair reproduce")  # one sweep per folder
        try:
            plans = plan_runs(names, out, seeds, _overrides(set_), steps, counts, episodes,
                              chosen)
        except (ReproduceError, ScenarioError) as exc:
            _fail(str(exc))
        failures = _run_sweep_with_progress(plans, jobs, run_sweep)
        for line in failures:
            typer.echo(line, err=True)
        if failures:
            raise typer.Exit(code=1)
    if report:
        from .results_page import write_results_page

        if page is None:  # inside the sweep: never over the committed docs/results.md
            page = out / "results.md"
        if not out.is_dir():
            _fail(f"--out {out}: no such sweep folder; train one with "
                  "pymunk-fair reproduce EXPERIMENT --out FOLDER first")
        page.parent.mkdir(parents=True, exist_ok=True)
        write_results_page(out, page, page.parent / "media")
        typer.echo(f"wrote {page}")
        if readme is not None:
            from .results_page import update_readme

            if not readme.is_file():
                _fail(f"--readme {readme}: no such file")
            if update_readme(out, readme):
                typer.echo(f"updated the navigation table of {readme}")
            else:
                typer.echo(f"{readme}: no navigation runs or no table markers; left as it is",
                           err=True)


def _run_sweep_with_progress(plans: list, jobs: int, run_sweep) -> list[str]:
    """One progress display for the sweep (stderr): runs done, each active run's steps, ETA."""
    from rich.progress import BarColumn, TextColumn, TimeRemainingColumn

    pending = [p for p in plans if not p.done()]
    to_train = sum(not p.trained() for p in pending)
    to_eval = len(pending) - to_train  # trained already, an evaluation missing
    todo = ", ".join(part for part in (f"{to_train} to train" if to_train else "",
                                        f"{to_eval} trained, to evaluate" if to_eval else "")
                     if part) or "nothing to do"
    typer.echo(f"{len(plans)} runs, {len(plans) - len(pending)} done already, {todo}"
               f"{f' ({jobs} at once)' if pending else ''}", err=True)
    if not pending:
        return []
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

        return run_sweep(plans, jobs, on_status)


def _scenario_from_payload(payload: dict):
    from .checkpoint import checkpoint_scenario

    return checkpoint_scenario(payload)


def _variant(payload: dict, path: Path) -> str:
    """The paper variant a checkpoint was trained with (FEN, RA, OA, FA, FA+FR), else the
    checkpoint's file name: the ``model`` of eval's JSON rows."""
    from pymunk_fair.scenario import REWARD_VARIANTS, RewardConfig

    if payload.get("algorithm") == "fen":
        return "FEN"
    name = RewardConfig.model_validate(payload["scenario"].get("reward", {})).variant_name
    return name if name in REWARD_VARIANTS else Path(path).stem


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

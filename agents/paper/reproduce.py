"""Run the paper's experiments: train every run of a sweep, evaluate it, skip what is done.

Each run is a folder ``OUT/GROUP/VARIANT-sSEED`` holding ``run.json`` (what it trains: the
resolved scenario and train config), the trainer's checkpoints and ``result.json``,
``final.pt`` (the finished model), and one ``eval-NAME.json`` per evaluation protocol. Running a
sweep again skips finished runs and evaluations, resumes unfinished runs from their newest
checkpoint, and refuses a folder whose ``run.json`` says it trains something else.

Runs train in separate processes (``jobs`` at once, one torch thread each). Every process
writes ``progress.json`` after each update; the parent reads those files to draw one progress
display for the sweep.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import shlex
import shutil
import time
import traceback
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import config_conflict
from ..files import folder_lock, write_json
from .experiments import EXPERIMENTS, EvalSpec, Experiment, RunSpec

__all__ = ["ReproduceError", "RunPlan", "evaluate_run", "plan_runs", "reproduce", "run_sweep"]

#: Per-episode metrics kept in the eval JSON (for violins and intervals); the rest is summary.
EPISODE_KEYS = ("fairness", "success_rate", "time_fraction", "total_distance",
                "collisions_total", "shape_success", "shape_time_fraction",
                "first_pass_distance", "first_pass_time_fraction", "first_pass_fairness")

#: glibc settings that make the graph network on CPU up to 3.5x faster (fewer page faults).
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": "1000000000", "MALLOC_TRIM_THRESHOLD_": "1000000000"}


class ReproduceError(ValueError):
    """A sweep cannot run as asked (unknown experiment, a folder holding another run)."""


@dataclass
class RunPlan:
    """A run of the sweep with what it needs: its spec, folder, resolved config, evaluations."""

    spec: RunSpec
    folder: Path
    config: dict[str, Any]
    evals: list[EvalSpec]

    @property
    def label(self) -> str:
        return str(self.spec.folder)

    def trained(self) -> bool:
        return (self.folder / "final.pt").is_file()

    def missing_evals(self) -> list[EvalSpec]:
        return [e for e in self.evals if not (self.folder / f"eval-{e.name}.json").is_file()]

    def done(self) -> bool:
        return self.trained() and not self.missing_evals()


def _resolve(spec: RunSpec, sets: dict[str, Any], steps: int | None) -> dict[str, Any]:
    """The run's scenario and train config as plain JSON (what ``run.json`` records)."""
    from pymunk_fair.scenario import apply_overrides, load_scenario

    scenario_sets = {k: v for k, v in sets.items() if not k.startswith("train.")}
    train_sets = {k[len("train."):]: v for k, v in sets.items() if k.startswith("train.")}
    sc = load_scenario(spec.scenario, **{**spec.scenario_overrides, **scenario_sets})
    train_sets["seed"] = spec.seed
    if steps is not None:
        train_sets["total_steps"] = steps
    if spec.algorithm == "fen":
        from ..fen import FenBudget, FenConfig

        # FEN has its own config (agents/fen.py): budget fields (seed, total_steps, ...) live
        # in its budget block; everything else is a dotted FenConfig field.
        data: dict[str, Any] = {}
        for key, value in train_sets.items():
            if key.split(".")[0] in FenBudget.model_fields:
                key = f"budget.{key}"
            apply_overrides(data, {key: value})
        cfg = FenConfig.model_validate(data)
    else:
        from ..config import train_config

        cfg = train_config(sc, **train_sets)
    return {"spec": {"group": spec.group, "scenario": spec.scenario, "variant": spec.variant,
                     "seed": spec.seed, "algorithm": spec.algorithm},
            "scenario": sc.model_dump(mode="json"), "train": cfg.model_dump(mode="json")}


def plan_runs(
    experiments: list[str],
    out: Path,
    seeds: int,
    sets: dict[str, Any] | None = None,
    steps: int | None = None,
    agents: tuple[int, ...] | None = None,
    episodes: int | None = None,
    variants: tuple[str, ...] | None = None,
) -> list[RunPlan]:
    """The runs the experiments need, each once, with the evaluations every experiment asks.

    ``sets``: dotted overrides for every run (``train.num_envs``, ``reward.goal_reward``);
    ``steps``: total env steps per run; ``agents``/``episodes``: restrict every evaluation to
    these counts / this many episodes (quick checks); ``variants``: only these models. Raises ReproduceError when a run folder
    exists with another ``run.json``.
    """
    from dataclasses import replace

    plans: dict[str, RunPlan] = {}
    for name in experiments:
        if name not in EXPERIMENTS:
            raise ReproduceError(
                f"experiment {name!r}: expected one of {', '.join(EXPERIMENTS)} or all")
        exp: Experiment = EXPERIMENTS[name]
        evals = list(exp.evals)
        if agents is not None:
            evals = [replace(e, agents=tuple(m for m in e.agents if m in agents) or agents[:1])
                     for e in evals]
        if episodes is not None:
            evals = [replace(e, episodes=episodes) if e.kind == "metrics" else e for e in evals]
        for spec in exp.runs(seeds, variants):
            key = str(spec.folder)
            if key not in plans:
                folder = out / spec.folder
                plans[key] = RunPlan(spec, folder, _resolve(spec, sets or {}, steps), [])
            known = {e.name for e in plans[key].evals}
            plans[key].evals.extend(e for e in evals if e.name not in known)
    for plan in plans.values():
        recorded = plan.folder / "run.json"
        if recorded.is_file():
            old = json.loads(recorded.read_text())
            where = config_conflict(old, plan.config)
            if where is not None:
                flags = _options_of(old, plan.config)
                repeat = (f"repeat the options it was trained with ({' '.join(flags)})"
                          if flags else "repeat the --steps and --set it was trained with")
                raise ReproduceError(
                    f"{recorded}: this folder trained another configuration ({where} differs); "
                    f"{repeat}, or use another --out")
    return list(plans.values())


def _differences(old: Any, new: Any, path: str = "") -> list[tuple[str, Any]]:
    """Every dotted path where a recorded config differs from a new one, with its recorded
    value (keys on one side only are no difference, as in :func:`config_conflict`)."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for key in old if key in new
                for d in _differences(old[key], new[key], f"{path}.{key}" if path else key)]
    return [] if old == new else [(path, old)]


def _options_of(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The ``--steps``/``--set`` options that make a sweep plan the recorded run again."""

    def value(v: Any) -> str:
        text = v if isinstance(v, str) else json.dumps(v)
        return shlex.quote(str(text).replace(" ", ""))

    flags = []
    for path, recorded in _differences(old, new):
        section, _, field = path.partition(".")
        if path in ("train.total_steps", "train.budget.total_steps"):
            flags.append(f"--steps {recorded}")
        elif section == "train":
            flags.append(f"--set train.{field.removeprefix('budget.')}={value(recorded)}")
        elif section == "scenario":
            flags.append(f"--set {field}={value(recorded)}")
    return list(dict.fromkeys(flags))


# ------------------------------------------------------------------------------- one run


def _write_json(path: Path, data: Any) -> None:
    write_json(path, data, indent=1)  # one space: the committed results stay diffable


def evaluate_run(plan: RunPlan, evals: list[EvalSpec] | None = None) -> None:
    """Evaluate ``final.pt`` of a trained run under each protocol; writes ``eval-NAME.json``."""
    from pymunk_fair.scenario import Scenario, load_scenario

    from ..evaluate import evaluate_policy, with_observation_of
    from ..policy import load_policy

    ckpt = plan.folder / "final.pt"
    policy, payload = load_policy(ckpt)  # MAPPO or FEN
    trained_on = Scenario.model_validate(payload["scenario"])
    for spec in evals if evals is not None else plan.missing_evals():
        if spec.kind == "example":
            metrics, record = example_episode(policy, trained_on)
            _write_json(plan.folder / f"eval-{spec.name}.json", {
                "eval": spec.name, "caption": EXAMPLE_EPISODE["caption"],
                "spec": plan.config["spec"], "checkpoint": str(ckpt),
                "env_steps": payload["counters"]["env_steps"], "results": [],
                "metrics": metrics, "record": record_to_json(record),
            })
            continue
        if spec.scenario is None:
            base = trained_on
        else:
            # Another shape: its own world, formation and placement, with the observation the
            # model was trained on.
            base = with_observation_of(trained_on, load_scenario(spec.scenario))
        results = []
        for m in spec.agents:
            res = evaluate_policy(
                policy, base, episodes=spec.episodes, seed=spec.seed, n_agents=m,
                world_size=spec.world_size_for(m, base.world.size),
                episode_length=spec.episode_length,
            )
            res["episodes"] = [{k: e[k] for k in EPISODE_KEYS if k in e} for e in res["episodes"]]
            results.append(res)
        _write_json(plan.folder / f"eval-{spec.name}.json", {
            "eval": spec.name, "caption": spec.caption, "spec": plan.config["spec"],
            "checkpoint": str(ckpt), "env_steps": payload["counters"]["env_steps"],
            "results": results,
        })


def _train_and_evaluate(folder: str, plan_data: dict[str, Any], evals: list[dict]) -> None:
    """Child-process entry: train (or resume) the run, then evaluate it."""
    import torch

    torch.set_num_threads(1)
    path = Path(folder)
    plan = RunPlan(RunSpec(**plan_data["spec"]), path, plan_data, [EvalSpec(**e) for e in evals])
    progress_file = path / "progress.json"

    def progress(info: dict[str, Any]) -> None:
        _write_json(progress_file, {
            "env_steps": info["env_steps"], "total_steps": info["total_steps"],
            "env_steps_per_s": info.get("env_steps_per_s", 0.0), "time": time.time(),
            "last_eval": info.get("last_eval"),
        })

    with folder_lock(path, "pymunk-fair reproduce run"):  # one process per run folder
        _train_then_evaluate(plan, plan_data, progress)


def _train_then_evaluate(plan: RunPlan, plan_data: dict[str, Any],
                         progress: Callable[[dict[str, Any]], None]) -> None:
    from pymunk_fair.scenario import Scenario

    from ..checkpoint import latest_checkpoint

    path = plan.folder
    if not plan.trained():
        sc = Scenario.model_validate(plan_data["scenario"])
        resume = latest_checkpoint(path) is not None
        if plan.spec.algorithm == "fen":
            from ..fen import FenConfig, train_fen

            result = train_fen(sc, FenConfig.model_validate(plan_data["train"]), path,
                               resume=resume, progress=progress)
        else:
            from ..config import TrainConfig
            from ..train import train

            result = train(sc, TrainConfig.model_validate(plan_data["train"]), path,
                           resume=resume, progress=progress)
        shutil.copyfile(result.checkpoint, path / ".final.pt")
        os.replace(path / ".final.pt", path / "final.pt")
    evaluate_run(plan)


def _child(folder: str, plan_data: dict[str, Any], evals: list[dict]) -> None:
    try:
        _train_and_evaluate(folder, plan_data, evals)
    except BaseException as exc:  # the parent reports it in one line; the traceback is kept
        (Path(folder) / "error.txt").write_text(traceback.format_exc())
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise SystemExit(f"{folder}: {first}") from None


# ------------------------------------------------------------------------------- the sweep


def _run_context() -> Any:
    """Where the runs' processes come from. A fork server that has imported torch and the
    trainer once, where the platform has one: each run then starts in a fraction of a second
    instead of importing them again (about 2 s a run on a 2-core machine). Elsewhere fresh interpreters ("spawn"). Either way each run sets its
    own seeds and torch threads, so the results are the same."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["agents.paper.reproduce", "agents.train"])
    return ctx


def run_sweep(
    plans: list[RunPlan],
    jobs: int = 1,
    on_status: Callable[[dict[str, Any]], None] | None = None,
    poll_s: float = 1.0,
) -> list[str]:
    """Train and evaluate every plan that is not done, ``jobs`` processes at a time.

    ``on_status`` is called about every ``poll_s`` with ``{"done", "total", "active": [{label,
    env_steps, total_steps, env_steps_per_s}]}``. Returns one line per failed run (empty when
    all succeeded); a failed run keeps its checkpoints and ``error.txt`` and resumes next time.
    """
    for key, value in MALLOC_ENV.items():  # inherited by the child processes
        os.environ.setdefault(key, value)
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        # A plain `kill` stops the sweep like Ctrl-C does: children are stopped, not orphaned.
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    todo = [p for p in plans if not p.done()]
    total = len(plans)
    done = total - len(todo)
    ctx = _run_context()
    active: list[tuple[RunPlan, Any]] = []
    failures: list[str] = []
    try:
        while todo or active:
            while todo and len(active) < max(1, jobs):
                plan = todo.pop(0)
                plan.folder.mkdir(parents=True, exist_ok=True)
                if not (plan.folder / "run.json").is_file():  # it records what was trained
                    _write_json(plan.folder / "run.json", plan.config)
                (plan.folder / "error.txt").unlink(missing_ok=True)
                proc = ctx.Process(
                    target=_child, name=plan.label,
                    args=(str(plan.folder), plan.config,
                          [e.__dict__ for e in plan.missing_evals()] if plan.trained()
                          else [e.__dict__ for e in plan.evals]),
                )
                proc.start()
                active.append((plan, proc))
            # Back as soon as a run ends (or after poll_s, for the status line).
            mp_connection.wait([proc.sentinel for _, proc in active], timeout=poll_s)
            still = []
            for plan, proc in active:
                if proc.is_alive():
                    still.append((plan, proc))
                    continue
                proc.join()
                if proc.exitcode == 0 and plan.done():
                    done += 1
                else:
                    err = plan.folder / "error.txt"
                    last = err.read_text().strip().splitlines()[-1] if err.is_file() else \
                        f"exit code {proc.exitcode}"
                    failures.append(f"{plan.label}: {last}")
            active = still
            if on_status is not None:
                on_status({"done": done, "total": total, "failed": len(failures),
                           "active": [_active_status(p) for p, _ in active]})
    finally:
        for _, proc in active:  # Ctrl-C: stop the children; their checkpoints stay
            if proc.is_alive():
                proc.terminate()
                proc.join(10)
    return failures


#: What :func:`reproduce` tells of a sweep: given the plans, a context manager around the
#: sweep that yields the status callback of :func:`run_sweep` (or None).
SweepProgress = Callable[[list[RunPlan]],
                         AbstractContextManager[Callable[[dict[str, Any]], None] | None]]


def reproduce(
    experiments: Sequence[str],
    out: Path | str = Path("runs/reproduce"),
    *,
    seeds: int = 3,
    jobs: int = 2,
    sets: dict[str, Any] | None = None,
    steps: int | None = None,
    agents: Sequence[int] | None = None,
    episodes: int | None = None,
    variants: Sequence[str] | None = None,
    holder: str = "reproduce",
    progress: SweepProgress | None = None,
) -> list[str]:
    """Train and evaluate the paper's ``experiments`` (names of :data:`EXPERIMENTS`, or
    ``["all"]``) into the sweep folder ``out``, as ``pymunk-fair reproduce`` does; finished
    runs are skipped and unfinished ones resumed.

    ``seeds`` training seeds per model, ``jobs`` runs at once; ``sets``, ``steps``,
    ``agents``, ``episodes`` and ``variants`` as in :func:`plan_runs`. The sweep folder is
    locked while it runs (its lock file names ``holder``; :class:`agents.files.FolderBusy`
    when another live process holds it). Returns one line per failed run (empty when all
    succeeded). :class:`ReproduceError` for an unknown experiment or model, or a folder that
    trained another configuration.
    """
    from ..files import folder_lock

    names = list(EXPERIMENTS) if list(experiments) == ["all"] else list(experiments)
    chosen = tuple(variants) if variants is not None else None
    if chosen is not None and names and all(n in EXPERIMENTS for n in names):
        known = {v for n in names for v in EXPERIMENTS[n].variants}
        bad = [v for v in chosen if v not in known]
        if bad:
            raise ReproduceError(
                f"--variants {','.join(chosen)}: {bad[0]!r} is not a model of "
                f"{', '.join(names)} (expected {', '.join(sorted(known))})")
    out = Path(out)
    with folder_lock(out, holder):  # one sweep per folder
        plans = plan_runs(names, out, seeds, sets, steps,
                          tuple(agents) if agents is not None else None, episodes, chosen)
        if progress is None:
            return run_sweep(plans, jobs)
        with progress(plans) as on_status:
            return run_sweep(plans, jobs, on_status)


def total_steps(config: dict[str, Any]) -> int:
    """Env steps a run's recorded config trains (FEN keeps them in its budget block)."""
    train = config["train"]
    return int(train["total_steps"] if "total_steps" in train else train["budget"]["total_steps"])


def _active_status(plan: RunPlan) -> dict[str, Any]:
    total = total_steps(plan.config)
    info = {"label": plan.label, "env_steps": 0, "total_steps": total, "env_steps_per_s": 0.0}
    path = plan.folder / "progress.json"
    if plan.trained():
        info["env_steps"] = total
        info["phase"] = "eval"
        return info
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return info
    info.update({k: data[k] for k in ("env_steps", "total_steps", "env_steps_per_s") if k in data})
    info["phase"] = "train"
    return info


# ------------------------------------------------------------------------------- the example

#: The single shared episode of the ``example`` experiment (the paper's Fig. 2 setting: agents
#: start in the upper half, goals lie in the lower left), under evaluation semantics.
EXAMPLE_EPISODE: dict[str, Any] = {
    "caption": "3 × 3 arena, 50 steps, agents start at the top, goals at the bottom left, "
               "obstacles placed with seed 7",
    "seed": 7,
    "world_size": 3.0,
    "episode_length": 50,
    "agents": [[-0.9, 1.2], [0.3, 1.3], [1.2, 1.0]],
    "goals": [[-1.2, -0.5], [-0.7, -1.1], [-0.2, -0.7]],
}


def example_episode(policy: Any, trained_on: Any) -> tuple[dict[str, float], Any]:
    """Run a greedy policy on :data:`EXAMPLE_EPISODE` (evaluation semantics); returns the
    episode's metrics and its :class:`~pymunk_fair.trajectory.EpisodeRecord`."""
    import pymunk_fair
    from pymunk_fair.trajectory import record_episode

    from ..evaluate import eval_scenario

    ex = EXAMPLE_EPISODE
    sc = eval_scenario(trained_on, 3, ex["world_size"], ex["episode_length"])
    sc = sc.override(**{"agents.points": ex["agents"], "goals.points": ex["goals"],
                        "goals.count": None, "agents.count": None})
    env = pymunk_fair.parallel_env(sc)
    record = record_episode(env, policy, seed=ex["seed"])
    metrics = env.episode_metrics()
    env.close()
    return metrics, record


def record_to_json(record: Any) -> dict[str, Any]:
    """An EpisodeRecord as plain JSON values (arrays as nested lists)."""
    import dataclasses

    import numpy as np

    return {f.name: (getattr(record, f.name).tolist()
                     if isinstance(getattr(record, f.name), np.ndarray)
                     else getattr(record, f.name)) for f in dataclasses.fields(record)}


def record_from_json(data: dict[str, Any]) -> Any:
    """The inverse of :func:`record_to_json`."""
    import dataclasses

    import numpy as np

    from pymunk_fair.trajectory import EpisodeRecord

    kinds = {f.name: f.type for f in dataclasses.fields(EpisodeRecord)}
    return EpisodeRecord(**{k: (np.asarray(v) if "ndarray" in str(kinds[k]) else
                                (tuple(v) if isinstance(v, list) and k == "view" else v))
                            for k, v in data.items()})

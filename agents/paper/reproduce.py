"""Run the paper's experiments: train every run of a sweep, evaluate it, skip what is done.

Each run is a folder ``OUT/GROUP/VARIANT-sSEED`` holding ``run.json`` (what it trains: the
resolved scenario and train config), the trainer's checkpoints and ``result.json``,
``final.pt`` (the finished model), and one ``eval-NAME.json`` per evaluation protocol. Running a
sweep again skips finished runs and evaluations, resumes unfinished runs from their newest
checkpoint, and refuses a folder whose ``run.json`` says it trains something else.

Runs train in separate processes (``jobs`` at once, one torch thread each), or, with
``ray_address``, as Ray tasks on a cluster whose nodes all see the sweep folder; either way
each run is one call of the same function (:func:`_train_and_evaluate`). Every run writes
``progress.json`` after each update; the sweep's process reads those files to draw one
progress display for the sweep.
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
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import config_conflict
from ..files import FolderBusy, folder_lock, write_json
from ..ray_cluster import RAY_INSTALL, check_reachable
from .experiments import EXPERIMENTS, EvalSpec, Experiment, RunSpec

__all__ = ["RAY_MAX_RETRIES", "RAY_MISSING", "ReproduceError", "RunPlan", "evaluate_run",
           "plan_runs", "reproduce", "run_sweep"]

#: Per-episode metrics kept in the eval JSON (for violins and intervals); the rest is summary.
#: With moving targets each result also keeps ``tracking_error_series`` (the per-step mean
#: over its episodes, for the tracking error over time; agents.evaluate.evaluate_policy).
EPISODE_KEYS = ("fairness", "fairness_jain", "fairness_gini", "fairness_maxmin",
                "success_rate", "time_fraction", "total_distance",
                "collisions_total", "shape_success", "shape_time_fraction",
                "first_pass_distance", "first_pass_time_fraction", "first_pass_fairness",
                "tracking_error", "tracking_error_final",
                "fairness_time", "fairness_energy", "energy_total")

#: glibc settings that make the graph network on CPU up to 3.5x faster (fewer page faults).
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": "1000000000", "MALLOC_TRIM_THRESHOLD_": "1000000000"}
#: Their ``mallopt`` parameters (M_MMAP_THRESHOLD, M_TRIM_THRESHOLD), for a process already
#: running.
_MALLOPT = {"MALLOC_MMAP_THRESHOLD_": -3, "MALLOC_TRIM_THRESHOLD_": -1}

RAY_MISSING = f"--ray-address needs Ray, which is not installed: {RAY_INSTALL}"

#: How many times Ray starts a run's task again when the process or the node running it dies;
#: the new attempt resumes the run from its newest checkpoint, like a rerun of the sweep. An
#: exception raised by the run itself is not retried (it would fail again): it is reported as
#: a failed run, as with ``jobs``.
RAY_MAX_RETRIES = 2

#: Seconds a Ray task waits for its run folder's lock before giving up: a retried task can
#: start before the process of the attempt that died has let go of it (on NFS the lock of a
#: dead client lasts until its lease expires, 90 s by default).
RAY_LOCK_WAIT_S = 120.0


class ReproduceError(ValueError):
    """A sweep cannot run as asked (unknown experiment, a folder holding another run)."""


@dataclass
class RunPlan:
    """A run of the sweep with what it needs: its spec, folder, resolved config, evaluations."""

    spec: RunSpec
    folder: Path
    config: dict[str, Any]
    evals: list[EvalSpec]
    needs: Path | None = None
    """The final model this run starts from (its base run's ``final.pt``), None for none:
    the sweep starts the run once that file exists."""

    @property
    def label(self) -> str:
        return str(self.spec.folder)

    def trained(self) -> bool:
        return (self.folder / "final.pt").is_file()

    def missing_evals(self) -> list[EvalSpec]:
        return [e for e in self.evals if not (self.folder / f"eval-{e.name}.json").is_file()]

    def done(self) -> bool:
        return self.trained() and not self.missing_evals()


def _resolve(spec: RunSpec, sets: dict[str, Any], steps: int | None,
             out: Path | None = None) -> dict[str, Any]:
    """The run's scenario and train config as plain JSON (what ``run.json`` records); a run
    with a base starts from ``out/BASE/final.pt`` (``train.init_from``)."""
    from pymunk_fair.scenario import apply_overrides, load_scenario

    scenario_sets = {k: v for k, v in sets.items() if not k.startswith("train.")}
    train_sets = {k[len("train."):]: v for k, v in sets.items() if k.startswith("train.")}
    sc = load_scenario(spec.scenario, **{**spec.scenario_overrides, **scenario_sets})
    train_sets["seed"] = spec.seed
    if spec.base is not None:
        train_sets["init_from"] = _base_model(spec, Path(out or ".")).as_posix()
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


def _base_model(spec: RunSpec, out: Path) -> Path:
    """The final model of ``spec``'s base run in the sweep folder ``out``."""
    return Path(out) / str(spec.base) / "final.pt"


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
                plans[key] = RunPlan(spec, folder, _resolve(spec, sets or {}, steps, out), [],
                                     None if spec.base is None else _base_model(spec, out))
            known = {e.name for e in plans[key].evals}
            plans[key].evals.extend(e for e in evals if e.name not in known)
    for plan in plans.values():
        if (plan.needs is not None and str(plan.spec.base) not in plans
                and not plan.needs.is_file() and not plan.trained()):
            raise ReproduceError(
                f"{plan.label}: starts from {plan.needs}, which is not trained and not in this "
                f"sweep; train {plan.spec.base} first (its experiment) or use another --out")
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
    from pymunk_fair.scenario import Scenario, apply_overrides, load_scenario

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
        if spec.overrides:
            data = base.model_dump(mode="json")
            apply_overrides(data, dict(spec.overrides))
            base = Scenario.model_validate(data)
        results = []
        for m in spec.agents:
            started = time.perf_counter()
            res = evaluate_policy(
                policy, base, episodes=spec.episodes, seed=spec.seed, n_agents=m,
                world_size=spec.world_size_for(m, base.world.size),
                episode_length=spec.episode_length, batch_envs=spec.batch_envs,
            )
            if spec.timed:
                import torch

                # Policy inference included: the time a deployed team of m agents takes.
                res["timing"] = {"wall_time_s": time.perf_counter() - started,
                                 "env_steps": int(sum(e["episode_step"] for e in res["episodes"])),
                                 "torch_threads": torch.get_num_threads()}
            res["episodes"] = [{k: e[k] for k in EPISODE_KEYS if k in e} for e in res["episodes"]]
            results.append(res)
        _write_json(plan.folder / f"eval-{spec.name}.json", {
            "eval": spec.name, "caption": spec.caption, "spec": plan.config["spec"],
            "checkpoint": str(ckpt), "env_steps": payload["counters"]["env_steps"],
            "results": results,
        })


def _train_and_evaluate(folder: str, plan_data: dict[str, Any], evals: list[dict],
                        lock_wait_s: float = 0.0) -> None:
    """One run of the sweep, in the process that trains it (a local child process or a Ray
    task): train (or resume) the run, then evaluate it, holding the run folder's lock (waiting
    up to ``lock_wait_s`` for it)."""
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

    with _run_lock(path, lock_wait_s):  # one process per run folder
        _train_then_evaluate(plan, plan_data, progress)


@contextmanager
def _run_lock(folder: Path, wait_s: float) -> Iterator[None]:
    """The run folder's lock; while another process holds it, tried again every second for
    up to ``wait_s`` (then :class:`FolderBusy`)."""
    deadline = time.monotonic() + wait_s
    with ExitStack() as stack:
        while True:
            try:
                stack.enter_context(folder_lock(folder, "pymunk-fair reproduce run"))
                break
            except FolderBusy:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(1.0)
        yield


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


def _record_failure(folder: str) -> str:
    """Keep the traceback of the exception being handled in the run's ``error.txt``; returns
    its last line (what the sweep reports)."""
    text = traceback.format_exc()
    (Path(folder) / "error.txt").write_text(text)
    return text.strip().splitlines()[-1]


def _child(folder: str, plan_data: dict[str, Any], evals: list[dict]) -> None:
    """A local run's process (``jobs``)."""
    try:
        _train_and_evaluate(folder, plan_data, evals)
    except BaseException as exc:  # the parent reports it in one line; the traceback is kept
        _record_failure(folder)
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise SystemExit(f"{folder}: {first}") from None


def _ray_task(folder: str, plan_data: dict[str, Any], evals: list[dict]) -> str | None:
    """A run's Ray task (``ray_address``): None when the run is trained and evaluated, else
    the last line of its ``error.txt``. Returned rather than raised, so that Ray does not
    retry a run that fails by itself; a task whose process dies is retried
    (:data:`RAY_MAX_RETRIES`)."""
    _set_malloc_options()
    try:
        _train_and_evaluate(folder, plan_data, evals, lock_wait_s=RAY_LOCK_WAIT_S)
    except Exception:
        return _record_failure(folder)
    return None


def _set_malloc_options() -> None:
    """:data:`MALLOC_ENV` applied to this process with glibc's ``mallopt`` (a Ray worker is
    started by its node, not by the sweep; a per-task ``runtime_env`` with these variables
    would add seconds to every run's start). Settings in the node's environment win; without
    glibc nothing is done."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc
        return
    for key, param in _MALLOPT.items():
        if key not in os.environ:
            mallopt(param, int(MALLOC_ENV[key]))


# ------------------------------------------------------------------------------- the sweep


def _run_context() -> Any:
    """Where the runs' processes come from. A fork server that has imported torch and the
    trainer once, where the platform has one: each run then starts in a fraction of a second
    instead of importing them again (about 2 s a run on a 2-core machine, and as much again
    for ``torch._dynamo``, which torch imports when the first optimiser is made). Elsewhere
    fresh interpreters ("spawn"). Either way each run sets its own seeds and torch threads,
    so the results are the same."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["agents.paper.reproduce", "agents.train", "torch._dynamo"])
    return ctx


class _LocalRuns:
    """``jobs`` runs at once, each in a process of its own (:func:`_child`)."""

    def __init__(self, jobs: int | None) -> None:
        for key, value in MALLOC_ENV.items():  # inherited by the child processes
            os.environ.setdefault(key, value)
        self.jobs = max(1, jobs or 2)
        self.ctx = _run_context()

    def capacity(self) -> int:
        return self.jobs

    def start(self, plan: RunPlan, evals: list[dict]) -> Any:
        proc = self.ctx.Process(target=_child, name=plan.label,
                                args=(str(plan.folder), plan.config, evals))
        proc.start()
        return proc

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        mp_connection.wait([proc.sentinel for proc in handles], timeout=timeout)
        return [proc for proc in handles if not proc.is_alive()]

    def outcome(self, plan: RunPlan, proc: Any) -> str | None:
        proc.join()
        if proc.exitcode == 0 and plan.done():
            return None
        err = plan.folder / "error.txt"
        return err.read_text().strip().splitlines()[-1] if err.is_file() else \
            f"exit code {proc.exitcode}"

    def stop(self, handles: list[Any]) -> None:
        for proc in handles:  # Ctrl-C: stop the children; their checkpoints stay
            if proc.is_alive():
                proc.terminate()
                proc.join(10)


class _RayRuns:
    """Each run a Ray task (:func:`_ray_task`) of ``cpus_per_run`` CPUs, in a fresh worker
    process (``max_calls=1``, as a local run has a process of its own), spread over the nodes;
    as many at once as the cluster has CPUs for (``jobs`` at most when given)."""

    def __init__(self, cpus_per_run: int, jobs: int | None) -> None:
        import ray

        self.ray = ray
        self.cpus_per_run = cpus_per_run
        self.jobs = jobs
        self.task = ray.remote(
            num_cpus=cpus_per_run, max_calls=1, max_retries=RAY_MAX_RETRIES,
            retry_exceptions=False, scheduling_strategy="SPREAD")(_ray_task)

    def capacity(self) -> int:
        if self.jobs:
            return self.jobs
        cpus = self.ray.cluster_resources().get("CPU", 0.0)  # the nodes alive now
        return max(1, int(cpus // self.cpus_per_run))

    def start(self, plan: RunPlan, evals: list[dict]) -> Any:
        # Absolute: a task's working directory is its node's, not this process's.
        return self.task.remote(str(plan.folder.absolute()), plan.config, evals)

    def wait(self, handles: list[Any], timeout: float) -> list[Any]:
        self.ray.wait(handles, num_returns=1, timeout=timeout)
        ready, _ = self.ray.wait(handles, num_returns=len(handles), timeout=0)
        return ready

    def outcome(self, plan: RunPlan, ref: Any) -> str | None:
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as exc:  # raised past _ray_task's own handler
            return f"its Ray task failed: {str(exc).strip().splitlines()[-1]}"
        except self.ray.exceptions.RayError as exc:  # its process died on every attempt
            return (f"its Ray task's process died ({type(exc).__name__}), on each of "
                    f"{RAY_MAX_RETRIES + 1} attempts; the run resumes when the sweep runs again")

    def stop(self, handles: list[Any]) -> None:
        for ref in handles:  # Ctrl-C: end the tasks' processes; their checkpoints stay
            try:
                self.ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - finished or gone already
                pass


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


@contextmanager
def _ray_session(address: str, cpus_per_run: int = 1,
                 jobs: int | None = None) -> Iterator[None]:
    """Ray connected for a sweep: to the cluster at ``address`` (``HOST:PORT`` or ``auto``), or
    a Ray of ``jobs`` x ``cpus_per_run`` CPUs started on this machine (``local``); a Ray
    already initialised in this process is used as it is. Disconnects at the end if it
    connected. :class:`ReproduceError` (one line) when Ray is missing, nothing answers at
    ``address``, or no node has ``cpus_per_run`` CPUs."""
    try:
        import ray
    except ImportError:
        raise ReproduceError(RAY_MISSING) from None
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "configure_logging": False}
        if address != "local":
            try:
                check_reachable(address)
            except RuntimeError as exc:  # one line naming --ray-address
                raise ReproduceError(str(exc)) from None
        try:
            if address == "local":  # a new Ray, even where this machine runs a cluster
                ray.init(address="local", num_cpus=max(1, jobs or 2) * cpus_per_run, **kwargs)
            else:
                ray.init(address=address, **kwargs)
        except ConnectionError as exc:  # Ray found no cluster
            if address == "auto":
                raise ReproduceError(
                    "--ray-address auto: no running Ray cluster on this machine (start one "
                    "with ray start --head, or give HOST:PORT)") from None
            raise ReproduceError(f"--ray-address {address}: {_first_line(exc)}") from None
        except Exception as exc:  # noqa: BLE001 - Ray's error, in one line
            raise ReproduceError(f"--ray-address {address}: {_first_line(exc)}") from None
        started = True
    try:
        largest = max((n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n["Alive"]),
                      default=0.0)
        if largest < cpus_per_run:
            raise ReproduceError(
                f"--cpus-per-run {cpus_per_run}: no node of the Ray cluster at {address} has "
                f"{cpus_per_run} CPUs (the largest has {largest:g})")
        yield
    finally:
        if started and ray.is_initialized():
            ray.shutdown()


def run_sweep(
    plans: list[RunPlan],
    jobs: int | None = None,
    on_status: Callable[[dict[str, Any]], None] | None = None,
    poll_s: float = 1.0,
    *,
    ray_address: str | None = None,
    cpus_per_run: int = 1,
) -> list[str]:
    """Train and evaluate every plan that is not done: ``jobs`` processes at a time (default
    2), or, with ``ray_address``, as Ray tasks of ``cpus_per_run`` CPUs each (as in
    :func:`reproduce`).

    ``on_status`` is called about every ``poll_s`` with ``{"done", "total", "active": [{label,
    env_steps, total_steps, env_steps_per_s}]}``. Returns one line per failed run (empty when
    all succeeded); a failed run keeps its checkpoints and ``error.txt`` and resumes next time.
    """
    import signal
    import threading

    todo = [p for p in plans if not p.done()]
    total = len(plans)
    done = total - len(todo)
    failures: list[str] = []
    if not todo:
        return failures
    if threading.current_thread() is threading.main_thread():
        # A plain `kill` stops the sweep like Ctrl-C does: children are stopped, not orphaned.
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    with ExitStack() as stack:
        runs: _LocalRuns | _RayRuns
        if ray_address is None:
            runs = _LocalRuns(jobs)
        else:
            stack.enter_context(_ray_session(ray_address, cpus_per_run, jobs))
            runs = _RayRuns(cpus_per_run, jobs)
        active: list[tuple[RunPlan, Any]] = []
        try:
            while todo or active:
                while todo and len(active) < runs.capacity():
                    # The first run whose base model (if any) is there; a base still training
                    # holds its fine-tuning runs back, a base that failed fails them.
                    ready = [p for p in todo if p.needs is None or p.needs.is_file()
                             or p.trained()]
                    if not ready:
                        if not active:
                            for plan in todo:
                                failures.append(f"{plan.label}: its base model {plan.needs} "
                                                "was not trained")
                            todo = []
                        break
                    plan = ready[0]
                    todo.remove(plan)
                    plan.folder.mkdir(parents=True, exist_ok=True)
                    if not (plan.folder / "run.json").is_file():  # it records what was trained
                        _write_json(plan.folder / "run.json", plan.config)
                    (plan.folder / "error.txt").unlink(missing_ok=True)
                    evals = plan.missing_evals() if plan.trained() else plan.evals
                    active.append((plan, runs.start(plan, [e.__dict__ for e in evals])))
                # Back as soon as a run ends (or after poll_s, for the status line).
                ended = runs.wait([handle for _, handle in active], poll_s)
                still = []
                for plan, handle in active:
                    if handle not in ended:
                        still.append((plan, handle))
                        continue
                    error = runs.outcome(plan, handle)
                    if error is None:
                        done += 1
                    else:
                        failures.append(f"{plan.label}: {error}")
                active = still
                if on_status is not None:
                    on_status({"done": done, "total": total, "failed": len(failures),
                               "active": [_active_status(p) for p, _ in active]})
        finally:
            runs.stop([handle for _, handle in active])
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
    jobs: int | None = None,
    sets: dict[str, Any] | None = None,
    steps: int | None = None,
    agents: Sequence[int] | None = None,
    episodes: int | None = None,
    variants: Sequence[str] | None = None,
    holder: str = "reproduce",
    progress: SweepProgress | None = None,
    ray_address: str | None = None,
    cpus_per_run: int = 1,
) -> list[str]:
    """Train and evaluate the paper's ``experiments`` (names of :data:`EXPERIMENTS`, or
    ``["all"]``) into the sweep folder ``out``, as ``pymunk-fair reproduce`` does; finished
    runs are skipped and unfinished ones resumed.

    ``seeds`` training seeds per model; ``sets``, ``steps``, ``agents``, ``episodes`` and
    ``variants`` as in :func:`plan_runs`. The sweep folder is locked while it runs (its lock
    file names ``holder``; :class:`agents.files.FolderBusy` when another live process holds
    it). Returns one line per failed run (empty when all succeeded). :class:`ReproduceError`
    for an unknown experiment or model, a folder that trained another configuration, or a bad
    ``jobs``, ``ray_address`` or ``cpus_per_run``.

    Without ``ray_address`` the runs train in ``jobs`` local processes at once (default 2).
    With ``ray_address`` each run is a Ray task reserving ``cpus_per_run`` CPUs: ``HOST:PORT``
    or ``auto`` join a running cluster (every node must see ``out`` at the same path) and run
    as many at once as its CPUs allow, ``jobs`` at most when given; ``local`` starts a Ray of
    ``jobs`` (default 2) x ``cpus_per_run`` CPUs on this machine. A Ray already initialised in
    this process is used as it is. Folders, resuming and progress are those of local runs.
    """
    from importlib.util import find_spec

    if jobs is not None and jobs < 1:
        raise ReproduceError(f"--jobs {jobs}: expected at least 1")
    if cpus_per_run < 1:
        raise ReproduceError(f"--cpus-per-run {cpus_per_run}: expected at least 1")
    if ray_address is None and cpus_per_run != 1:
        raise ReproduceError(f"--cpus-per-run {cpus_per_run}: needs --ray-address (local runs "
                             "are one process each, --jobs of them at once)")
    if ray_address is not None:
        if not ray_address.strip():
            raise ReproduceError("--ray-address: expected HOST:PORT, auto or local")
        if find_spec("ray") is None:  # before planning: the error comes at once
            raise ReproduceError(RAY_MISSING)
    names = list(EXPERIMENTS) if list(experiments) == ["all"] else list(experiments)
    chosen = tuple(variants) if variants is not None else None
    if chosen is not None and names and all(n in EXPERIMENTS for n in names):
        known = {v for n in names for v in EXPERIMENTS[n].all_variants}
        bad = [v for v in chosen if v not in known]
        if bad:
            raise ReproduceError(
                f"--variants {','.join(chosen)}: {bad[0]!r} is not a model of "
                f"{', '.join(names)} (expected {', '.join(sorted(known))})")
    out = Path(out)
    with folder_lock(out, holder):  # one sweep per folder
        plans = plan_runs(names, out, seeds, sets, steps,
                          tuple(agents) if agents is not None else None, episodes, chosen)
        with ExitStack() as stack:
            if ray_address is not None and not all(p.done() for p in plans):
                # Connected before the progress display starts: its errors are one line.
                stack.enter_context(_ray_session(ray_address, cpus_per_run, jobs))
            on_status = None if progress is None else stack.enter_context(progress(plans))
            return run_sweep(plans, jobs, on_status, ray_address=ray_address,
                             cpus_per_run=cpus_per_run)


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

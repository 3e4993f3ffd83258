"""MAPPO with a shared GNN policy, read top to bottom: rollout, GAE, PPO update, bookkeeping.

One update collects ``rollout_steps`` steps from ``num_envs`` envs (every agent of every env is
a sample of the shared policy), computes GAE per agent, and runs ``epochs`` x ``minibatches``
PPO steps over the agents that were active. Agents that had already finished are masked out of
every loss; an agent that finishes ends its own return (value 0 after it); an episode that hits
the time limit is bootstrapped with the value of its last observation.

The rollout itself is :func:`agents.rollout.collect_rollout`, run here on in-process envs or,
with ``train.workers`` > 0, on Ray actors (:mod:`agents.ray_workers`); the update is the same.
The PPO (loss, epochs driver, GAE) is :mod:`agents.ppo`, shared with FEN; this module picks the
minibatch iterator (samples, env steps or BPTT sequences) and owns resume, the env-seed rule
and the bookkeeping after each update, which FEN's trainer uses as well.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from pymunk_fair.scenario import Scenario
from pymunk_fair.vector import make_vector_env

from .checkpoint import (
    CheckpointError,
    final_model,
    latest_checkpoint,
    load_checkpoint,
    restoring,
    save_checkpoint,
    write_average,
)
from .config import TrainConfig, check_training_config, config_conflict
from .errors import TrainingError
from .evaluate import evaluate_policy
from .files import folder_lock, named_os_error, write_json
from .modeling import build_model
from .overlap import CollectorError, OverlapCollector
from .policy import TrainedPolicy
from .ppo import (
    Minibatch,
    NonFiniteLoss,
    Samples,
    compute_gae,
    explained_variance,
    loss_inputs,
    run_epochs,
    shuffled_minibatches,
)
from .rollout import RolloutBuffer, collect_rollout
from .running_stats import RunningMeanStd

__all__ = ["TensorBoardLog", "TrainResult", "TrainingError", "check_training_config",
           "finish_run", "resumed_line", "scheduled", "train"]


def resume_checkpoint(out_dir: Path, scenario: Scenario, cfg: Any,
                      algorithm: str = "mappo") -> dict[str, Any]:
    """The newest checkpoint in ``out_dir``, checked to have been written by ``algorithm``'s
    trainer (``mappo`` or ``fen``) for ``scenario`` with ``cfg`` (a TrainConfig or FenConfig;
    fields that only say where rollouts run may differ); TrainingError names the first field
    that differs, CheckpointError a missing, broken or other trainer's checkpoint."""
    # The newest training state, not the folder's final model (which may be an average).
    ckpt = load_checkpoint(latest_checkpoint(out_dir) or out_dir)
    written_by = ckpt.get("algorithm", "mappo")
    if written_by != algorithm:
        raise CheckpointError(f"{ckpt['path']}: not a {algorithm.upper()} checkpoint (algorithm "
                              f"{str(written_by)[:40]}); resume it with its own trainer or "
                              "start a new --out")
    where = (config_conflict(ckpt["scenario"], scenario.model_dump(mode="json"), "scenario")
             or config_conflict(_learning(ckpt["train"]), _learning(cfg.model_dump(mode="json")),
                                "train"))
    if where is not None:
        raise TrainingError(
            f"{ckpt['path']}: --resume with a different scenario or train config ({where} "
            "differs); resume with the same arguments or start a new --out"
        )
    return ckpt


def initial_weights(source: str | Path, model: Any, value_norm: RunningMeanStd) -> dict[str, Any]:
    """Load ``train.init_from``: a MAPPO checkpoint's weights and value normaliser into a new
    run's ``model`` and ``value_norm`` (its optimiser, torch RNG and counters are not read).
    Returns the checkpoint. CheckpointError for a missing, broken or FEN checkpoint;
    TrainingError (one line, naming the field) when its network differs from this run's."""
    ckpt = load_checkpoint(source)
    written_by = ckpt.get("algorithm", "mappo")
    if written_by != "mappo":
        raise CheckpointError(f"{ckpt['path']}: train.init_from needs a MAPPO checkpoint "
                              f"(algorithm {str(written_by)[:40]})")
    where = config_conflict(ckpt["network"], dict(model.cfg.__dict__), "network")
    if where is not None:
        raise TrainingError(
            f"train.init_from {ckpt['path']}: its {where} differs from this run's (the "
            "scenario's observation and train.network must give the same network)")
    with restoring(ckpt, "model"):
        model.load_state_dict(ckpt["model"])
    with restoring(ckpt, "value_norm"):
        value_norm.load_state_dict(ckpt["value_norm"])
    return ckpt


class Stateful(Protocol):
    """What a checkpoint holds the state of: an optimiser, a value normaliser, a module."""

    def state_dict(self) -> Any: ...

    def load_state_dict(self, state: Any) -> Any: ...


class StateGroup:
    """Several optimisers or normalisers saved and restored as one checkpoint field:
    ``StateGroup(controller=a, subpolicies=[b, c])`` has the state ``{"controller": a's,
    "subpolicies": [b's, c's]}`` (FEN's networks each have their own)."""

    def __init__(self, **parts: Stateful | list[Stateful]) -> None:
        self.parts = parts

    def state_dict(self) -> dict[str, Any]:
        return {name: [p.state_dict() for p in part] if isinstance(part, list)
                else part.state_dict() for name, part in self.parts.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name, part in self.parts.items():
            if isinstance(part, list):
                for p, s in zip(part, state[name], strict=True):
                    p.load_state_dict(s)
            else:
                part.load_state_dict(state[name])


def training_state(model: Stateful, optimizer: Stateful, value_norm: Stateful, updates: int,
                   env_steps: int, history: list[dict[str, float]]) -> dict[str, Any]:
    """The fields of a checkpoint that :func:`restore_training_state` reads back: weights,
    optimiser, value normaliser, torch's RNG, counters and the evaluations so far."""
    return {"model": model.state_dict(), "optimizer": optimizer.state_dict(),
            "value_norm": value_norm.state_dict(), "torch_rng": torch.get_rng_state(),
            "counters": {"updates": updates, "env_steps": env_steps}, "history": history}


def restore_training_state(ckpt: dict[str, Any], model: Stateful, optimizer: Stateful,
                           value_norm: Stateful) -> tuple[int, int, list[dict[str, float]]]:
    """Load a checkpoint's weights, optimiser, value normaliser and torch RNG state
    (``train --resume``; FEN passes :class:`StateGroup` s); CheckpointError names the field
    that does not fit. Returns the counters ``(updates, env_steps)`` and the history."""
    with restoring(ckpt, "model"):
        model.load_state_dict(ckpt["model"])
    with restoring(ckpt, "optimizer"):
        optimizer.load_state_dict(ckpt["optimizer"])
    with restoring(ckpt, "value_norm"):
        value_norm.load_state_dict(ckpt["value_norm"])
    with restoring(ckpt, "torch_rng"):
        torch.set_rng_state(ckpt["torch_rng"])
    return ckpt["counters"]["updates"], ckpt["counters"]["env_steps"], ckpt.get("history", [])


def env_seed(seed: int, updates_done: int) -> int:
    """The seed of a sitting's envs: from the run seed and the updates already done, so a
    resumed run draws fresh, reproducible episodes instead of replaying the first ones."""
    return seed + 7919 * updates_done


class TensorBoardLog:
    """A TensorBoard ``SummaryWriter`` for a run's ``tb/`` folder whose write failures (a full
    disk) are one OSError naming the event file, raised in the training thread.

    TensorBoard writes from a thread of its own; a failure there would print a traceback from
    that thread before the trainer sees it. The failure reaches us anyway (the writer raises
    it at the next call), so that thread's OSErrors are not printed.
    """

    def __init__(self, log_dir: Path) -> None:
        _quiet_tensorboard_threads()
        from torch.utils.tensorboard import SummaryWriter

        self.log_dir = Path(log_dir)
        self._failed = False
        try:
            self._writer = SummaryWriter(log_dir=str(self.log_dir))
        except OSError as exc:
            raise named_os_error(exc, self.log_dir) from None

    @property
    def event_file(self) -> Path:
        """The event file written (the log folder if TensorBoard does not say)."""
        writer = getattr(self._writer.file_writer, "event_writer", None)
        name = getattr(writer, "_file_name", None)
        return Path(name) if name else self.log_dir

    def _named(self, exc: OSError) -> OSError:
        self._failed = True
        return named_os_error(exc, self.event_file)

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        try:
            self._writer.add_scalar(tag, value, step)
        except OSError as exc:
            raise self._named(exc) from None

    def close(self) -> None:
        try:
            self._writer.flush()  # raises what the writer thread met (close would not)
            self._writer.close()
        except OSError as exc:
            if not self._failed:  # a failure already reported is not reported twice
                raise self._named(exc) from None


def _quiet_tensorboard_threads() -> None:
    """Leave TensorBoard's writer-thread OSErrors unprinted (:class:`TensorBoardLog`); every
    other thread's exception goes to the hook that was installed before. Idempotent."""
    import threading

    previous = threading.excepthook
    if getattr(previous, "_pymunk_fair", False):
        return

    def hook(args: Any) -> None:
        thread = type(args.thread).__name__ if args.thread is not None else ""
        if thread == "_AsyncWriterThread" and isinstance(args.exc_value, OSError):
            return
        previous(args)

    hook._pymunk_fair = True  # type: ignore[attr-defined]
    threading.excepthook = hook


def resumed_line(ckpt: dict[str, Any], cfg: TrainConfig) -> str:
    """What ``train --resume`` says first: the checkpoint, its update and env steps, and what
    is left to train."""
    counters = ckpt["counters"]
    total = math.ceil(cfg.total_steps / cfg.steps_per_update)
    left = max(total - counters["updates"], 0)
    return (f"resuming from {ckpt['path']}: update {counters['updates']:,}, "
            f"{counters['env_steps']:,} env steps; {left:,} of {total:,} updates to go")


@dataclass
class TrainResult:
    """What a run did: counters, wall time, the last evaluation, the checkpoint written."""

    env_steps: int
    updates: int
    wall_time_s: float
    env_steps_per_s: float
    last_eval: dict[str, float] | None
    checkpoint: Path | None
    history: list[dict[str, float]] = field(default_factory=list)


#: Train fields that say where rollouts are collected, not what is learned: a run may resume
#: with other values (and from checkpoints written before these fields existed).
PLACEMENT_FIELDS = ("workers", "ray_address")
#: Train fields that only say which model the run ends with (learning is the same whatever
#: they are): a run may resume with other values, too.
FINAL_MODEL_FIELDS = ("average_last",)


def _learning(train_dump: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in train_dump.items()
            if k not in PLACEMENT_FIELDS + FINAL_MODEL_FIELDS}


def sample_batches(buf: RolloutBuffer, samples: Samples, cfg: TrainConfig,
                   gen: torch.Generator, device: torch.device) -> Iterator[Minibatch]:
    """One epoch of a feed-forward, ego-critic policy: the active samples shuffled."""
    return shuffled_minibatches(samples.act.shape[0], cfg.minibatches, gen, device)


def env_step_batches(buf: RolloutBuffer, samples: Samples, cfg: TrainConfig,
                     gen: torch.Generator, device: torch.device) -> Iterator[Minibatch]:
    """One epoch of a team critic: whole env steps (``N`` consecutive rows each) shuffled;
    a minibatch whose agents had all finished is skipped."""
    t_len, b, n = buf.shape
    steps = torch.randperm(t_len * b, generator=gen)
    chunks = [(c[:, None] * n + torch.arange(n)).reshape(-1) for c in steps.chunk(cfg.minibatches)]
    for mb in chunks:
        mb = mb.to(device)
        weight = samples.weight[mb]
        if bool(weight.any()):
            yield Minibatch(mb, weight)


def sequence_batches(buf: RolloutBuffer, samples: Samples, cfg: TrainConfig,
                     gen: torch.Generator, device: torch.device) -> Iterator[Minibatch]:
    """One epoch of a recurrent policy: whole BPTT sequences (all ``N`` agents of an env)
    shuffled (:func:`sequence_minibatches`); padding rows weigh 0."""
    for rows, real, state, starts in sequence_minibatches(buf, cfg.chunk_length,
                                                          cfg.minibatches, gen, device):
        mb = rows.to(device)
        weight = samples.weight[mb] * real
        if bool(weight.any()):
            yield Minibatch(mb, weight, state, starts)


def sequence_minibatches(
    buf: Any, chunk_length: int, minibatches: int, gen: torch.Generator,
    device: torch.device | str,
) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]:
    """A recurrent policy's PPO minibatches: BPTT sequences of ``chunk_length`` steps.

    A sequence is one env's ``N`` agents over the steps ``c*L .. c*L+L-1`` of the rollout;
    the last one is padded past the rollout's end with repeats of its last step, which the
    losses skip. The sequences are shuffled with ``gen`` and split into ``minibatches``. Each
    minibatch is (rows, real, state, starts): its flat row indices into the ``(T, B, N)``
    buffer, step-major ``(L, K, N)``; ``real`` (same length, float 0/1), 0 on padding rows;
    the state ``(K*N, 2, hidden)`` stored at each sequence's first step; and ``starts``
    ``(L, K*N)``, True where an episode begins inside a sequence (the state is zeroed there),
    for :meth:`agents.networks.ActorCritic.sequence`.
    """
    t_len, b, n = buf.shape
    length = min(chunk_length, t_len)
    n_chunks = -(-t_len // length)
    seq = torch.randperm(b * n_chunks, generator=gen)
    env, chunk = seq // n_chunks, seq % n_chunks
    steps = chunk[None, :] * length + torch.arange(length)[:, None]  # (L, S) rollout steps
    real = steps < t_len
    steps = steps.clamp(max=t_len - 1)
    # A new episode begins at step t of a sequence (t > 0) when its env ended at t - 1.
    starts = torch.zeros_like(real)
    starts[1:] = torch.from_numpy(buf.end)[steps[:-1], env[None, :]]
    state = torch.from_numpy(buf.state)
    rows = (steps[..., None] * b + env[None, :, None]) * n + torch.arange(n)  # (L, S, N)
    out = []
    for part in torch.arange(len(seq)).chunk(minibatches):
        out.append((
            rows[:, part].reshape(-1),
            real[:, part, None].expand(-1, -1, n).reshape(-1).float().to(device),
            state[steps[0, part], env[part]].reshape(-1, *state.shape[3:]).to(device),
            starts[:, part, None].expand(-1, -1, n).reshape(length, -1).to(device),
        ))
    return out


@dataclass
class UpdateBook:
    """What a trainer does after every update (MAPPO here, FEN in agents/fen.py): evaluate every
    ``eval_every`` updates and after the last, log to ``logger``, checkpoint every
    ``checkpoint_every`` updates, after the last and when ``target_success`` is reached, and
    report progress. ``history`` holds the evaluations (its last one is the latest)."""

    budget: Any  #: a config with the RunFields (eval_every, checkpoint_every, ...)
    total_updates: int
    evaluate: Callable[[], dict[str, Any]]  #: one greedy evaluation (evaluate_policy's result)
    save: Callable[[int], Path]  #: writes the checkpoint of an update count
    history: list[dict[str, float]]
    logger: Any = None
    progress: Callable[[dict[str, Any]], None] | None = None
    checkpoint_path: Path | None = None

    @property
    def last_eval(self) -> dict[str, float] | None:
        return self.history[-1] if self.history else None

    def after_update(self, updates_done: int, env_steps: int, elapsed: float,
                     stats: dict[str, float]) -> bool:
        """Evaluate, log, save and report after update ``updates_done``; True when the target
        success is reached (training stops)."""
        budget = self.budget
        done_now = updates_done == self.total_updates
        if budget.eval_every and (updates_done % budget.eval_every == 0 or done_now):
            ev = self.evaluate()
            self.history.append({"updates": updates_done, "env_steps": env_steps,
                                 "wall_time_s": elapsed, **ev["summary"]})
            for key, value in ev["summary"].items():
                stats[f"eval/{key}"] = value
        if self.logger is not None:
            for key, value in stats.items():
                self.logger.add_scalar(key if "/" in key else f"train/{key}", value, env_steps)
        last = self.last_eval
        reached = (
            budget.target_success is not None and last is not None
            and last.get("updates") == updates_done
            and last["success_mean"] >= budget.target_success
        )
        if updates_done % budget.checkpoint_every == 0 or done_now or reached:
            self.checkpoint_path = self.save(updates_done)
        if self.progress is not None:
            self.progress({"updates": updates_done, "total_updates": self.total_updates,
                           "env_steps": env_steps,
                           "total_steps": self.total_updates * budget.steps_per_update,
                           **stats, "last_eval": last})
        return reached


def episode_stats(metrics: list[dict[str, float]]) -> dict[str, float]:
    """The mean ``episode/...`` metrics of the episodes that ended in a rollout (none: {})."""
    if not metrics:
        return {}
    return {f"episode/{key}": float(np.mean([m[key] for m in metrics]))
            for key in ("success_rate", "fairness", "time_fraction", "total_distance")}


def train(
    scenario: Scenario,
    cfg: TrainConfig,
    out_dir: Path,
    resume: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
    logger: Any = None,
    on_start: Callable[[], None] | None = None,
    checkpoint: dict[str, Any] | None = None,
) -> TrainResult:
    """Train ``scenario`` with ``cfg``, writing checkpoints to ``out_dir``.

    One training at a time per folder: ``out_dir`` is locked while it runs
    (:func:`agents.files.folder_lock`); :class:`~agents.files.FolderBusy` when another live
    process holds it.

    ``resume`` continues from the newest checkpoint in ``out_dir``; ``checkpoint`` is that
    checkpoint already read and checked by :func:`resume_checkpoint` (it implies ``resume``,
    and the file is not read a second time).

    ``progress`` is called after each update with a dict of counters and metrics; ``logger``
    is an object with ``add_scalar(tag, value, step)`` (a TensorBoard SummaryWriter);
    ``on_start`` is called once everything is set up (checkpoint restored, envs or Ray workers
    running), just before the first update, so that set-up errors come before any output.
    """
    with folder_lock(Path(out_dir), "training"):
        return _train(scenario, cfg, out_dir, resume, progress, logger, on_start, checkpoint)


def _train(
    scenario: Scenario,
    cfg: TrainConfig,
    out_dir: Path,
    resume: bool,
    progress: Callable[[dict[str, Any]], None] | None,
    logger: Any,
    on_start: Callable[[], None] | None,
    checkpoint: dict[str, Any] | None,
) -> TrainResult:
    """:func:`train`, with ``out_dir`` locked."""
    out_dir = Path(out_dir)
    check_training_config(cfg)
    device = torch.device(cfg.device)
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    model = build_model(scenario, cfg).to(device)
    recurrent = model.recurrent
    # The minibatch passes only: rollouts, evaluations and checkpoints use the module itself
    # (the compiled wrapper shares its parameters).
    learner = compiled_network(model) if cfg.compile else model
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.learning_rate, eps=cfg.adam_eps)
    value_norm = RunningMeanStd()
    updates_done, env_steps = 0, 0
    history: list[dict[str, float]] = []
    scenario_dump = scenario.model_dump(mode="json")
    train_dump = cfg.model_dump(mode="json")

    resume = resume or checkpoint is not None
    if resume:
        ckpt = resume_checkpoint(out_dir, scenario, cfg) if checkpoint is None else checkpoint
        updates_done, env_steps, history = restore_training_state(ckpt, model, optimizer,
                                                                  value_norm)
    elif cfg.init_from is not None:
        initial_weights(cfg.init_from, model, value_norm)

    seed = env_seed(cfg.seed, updates_done)
    b, t_len = cfg.num_envs, cfg.rollout_steps
    collector = envs = obs = None
    if cfg.workers:
        # Rollouts on Ray actors (agents/ray_workers.py); the update stays here.
        from .ray_workers import RayCollector

        try:
            collector = RayCollector(scenario, cfg, cfg.workers, seed, cfg.ray_address)
        except (RuntimeError, ValueError) as exc:  # no Ray, bad worker count: our own line
            raise TrainingError(str(exc).splitlines()[0]) from None
        except Exception as exc:  # noqa: BLE001 - Ray's errors (no cluster at the address, ...)
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise TrainingError(f"train.workers {cfg.workers}: Ray: {first}") from None
    elif cfg.overlap:
        # Rollouts in a subprocess, one update ahead of the learner (agents/overlap.py).
        try:
            collector = OverlapCollector(scenario, cfg, seed)
        except CollectorError as exc:
            raise TrainingError(str(exc)) from None
    else:
        envs = make_vector_env(scenario, cfg.num_envs, seed=seed, workers=cfg.env_workers)
        obs = envs.reset()
    if on_start is not None:
        on_start()

    total_updates = math.ceil(cfg.total_steps / cfg.steps_per_update)
    start = time.perf_counter()
    steps_at_start, updates_at_start = env_steps, updates_done
    stopped_at_target = False
    recent: list[dict[str, float]] = []
    rollout_state: np.ndarray | None = None  # a recurrent policy's state between rollouts
    # Minibatches, chosen once. The team critic needs every agent of an env step in the same
    # minibatch, finished ones included (their graphs feed the others' values; the losses skip
    # them); a recurrent policy needs every step of its sequences. Both keep every row and
    # weight the losses by the active mask instead of dropping rows.
    whole = recurrent or cfg.network.critic == "team"
    minibatches = (sequence_batches if recurrent
                   else env_step_batches if whole else sample_batches)

    def save(tag: int) -> Path:
        payload = {
            **training_state(model, optimizer, value_norm, updates_done, env_steps, history),
            "network": model.cfg.__dict__, "scenario": scenario_dump, "train": train_dump,
        }
        return save_checkpoint(out_dir / f"ckpt-{tag:07d}.pt", payload, keep=cfg.keep_checkpoints)

    def evaluate() -> dict[str, Any]:
        # Greedy, in eval mode (the update left training mode on; the next rollout sets eval).
        return evaluate_policy(TrainedPolicy(model), scenario, episodes=cfg.eval_episodes,
                               seed=10_000 + cfg.seed)

    book = UpdateBook(cfg, total_updates, history=history, save=save, logger=logger,
                      progress=progress, evaluate=evaluate)

    def denormalise(v: np.ndarray) -> np.ndarray:
        return (v * value_norm.std + value_norm.mean) if cfg.value_norm else v

    try:
        while updates_done < total_updates:
            model.eval()
            # ---------------------------------------------------------------- rollout
            if collector is None:
                buf, obs = collect_rollout(model, envs, obs, t_len, denormalise, device,
                                           state=rollout_state)
                rollout_state = buf.final_state
            else:
                try:
                    buf = collector.collect(
                        model, value_norm.state_dict() if cfg.value_norm else None, t_len,
                        updates_done)
                except CollectorError as exc:
                    raise TrainingError(
                        f"{exc}; last good checkpoint: {book.checkpoint_path}") from None
            recent.extend(buf.metrics)
            env_steps += b * t_len

            # ---------------------------------------------------------------- GAE
            adv = compute_gae(buf.rew, buf.val, buf.last_value, buf.active, buf.fin, buf.end,
                              buf.boot, cfg.gamma, cfg.gae_lambda)
            returns = adv + buf.val

            # ---------------------------------------------------------------- PPO update
            valid = np.flatnonzero(buf.active.reshape(-1))
            if cfg.value_norm:
                value_norm.update(returns.reshape(-1)[valid])
            rows = np.arange(buf.act.size) if whole else valid
            samples = Samples.of(
                {k: v.reshape(buf.act.size, *v.shape[3:])[rows] for k, v in buf.obs.items()},
                buf.act.reshape(-1)[rows], buf.logp.reshape(-1)[rows], adv.reshape(-1)[rows],
                returns.reshape(-1)[rows], buf.val.reshape(-1)[rows],
                value_norm if cfg.value_norm else None, device, adv_over=adv.reshape(-1)[valid],
                weight=buf.active.reshape(-1) if whole else None)
            model.train()
            gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + updates_done)
            learning_rate, entropy_coef = scheduled(cfg, updates_done, total_updates)
            if cfg.learning_rate_final is not None:
                for group in optimizer.param_groups:
                    group["lr"] = learning_rate
            try:
                stats = run_epochs(
                    model, optimizer, cfg, cfg.epochs,
                    partial(minibatches, buf, samples, cfg, gen, device),
                    partial(loss_inputs, learner, samples, team=buf.shape[2]),
                    entropy_coef if cfg.entropy_coef_final is not None else None)
            except NonFiniteLoss as exc:
                raise TrainingError(
                    f"non-finite loss at update {updates_done + 1} ({exc}); last good "
                    f"checkpoint: {book.checkpoint_path}") from None
            except Exception as exc:
                if cfg.compile and _compile_failure(exc):
                    raise TrainingError(f"train.compile: torch.compile failed "
                                        f"({_compile_failure_line(exc)}); set "
                                        "train.compile=false to train without it") from None
                raise
            if cfg.learning_rate_final is not None or cfg.entropy_coef_final is not None:
                stats["learning_rate"], stats["entropy_coef"] = learning_rate, entropy_coef
            stats["explained_variance"] = explained_variance(returns.reshape(-1)[valid],
                                                             buf.val.reshape(-1)[valid])
            updates_done += 1
            elapsed = time.perf_counter() - start
            stats["env_steps_per_s"] = (env_steps - steps_at_start) / max(elapsed, 1e-9)
            # Resets whose placement gave up and was redrawn (every vector env counts them;
            # the Ray and overlap collectors step envs of their own).
            if envs is not None:
                stats["placement_retries"] = float(envs.placement_retries)
            stats.update(episode_stats(recent))
            recent = []

            # ---------------------------------------------------------------- eval, log, save
            if book.after_update(updates_done, env_steps, elapsed, stats):
                stopped_at_target = True
                break

        wall = time.perf_counter() - start
    finally:
        if collector is not None:
            collector.close()
        else:
            envs.close()
    if book.checkpoint_path is None:  # a resumed run with no update left: it was finished
        final = final_model(out_dir)
    elif cfg.average_last > 1 and not stopped_at_target:
        # Tail averaging: the last checkpoints' mean scores higher S at 10 agents than the
        # last alone (docs/training.md, "Averaging the last checkpoints"). A run stopped at
        # its target ends with the checkpoint whose evaluation reached it.
        final = write_average(out_dir, cfg.average_last)
    else:
        final = book.checkpoint_path
    return finish_run(out_dir, env_steps, updates_done, wall, final, history,
                      (updates_at_start, steps_at_start) if resume else None)


#: The backend of ``train.compile`` (the tests swap in one that generates no C++).
COMPILE_BACKEND = "inductor"


def compiled_network(model: torch.nn.Module) -> torch.nn.Module:
    """``model`` under ``torch.compile`` with dynamic shapes: one compilation serves every
    minibatch size and edge count (docs/performance.md, "Fewer, larger operations")."""
    return torch.compile(model, dynamic=True, backend=COMPILE_BACKEND)


def _compile_failure(exc: BaseException) -> bool:
    """Whether ``exc`` came from torch.compile's tracing or code generation."""
    dynamo_error = getattr(getattr(torch, "_dynamo", None), "exc", None)
    base = getattr(dynamo_error, "TorchDynamoException", None)
    return base is not None and isinstance(exc, base)


def _compile_failure_line(exc: BaseException) -> str:
    """What failed, on one line: torch's first line (which backend) and, where torch wraps
    the backend's own error, that error's type and first line."""
    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    inner = getattr(exc, "inner_exception", None) or exc.__cause__
    if inner is not None:
        inner_first = (str(inner).strip().splitlines() or [""])[0]
        first = f"{first} {type(inner).__name__}: {inner_first}".strip()
    return first


def scheduled(cfg: TrainConfig, update: int, total_updates: int) -> tuple[float, float]:
    """(learning rate, entropy bonus) of update ``update`` (0-based) of ``total_updates``:
    each linear from its start value at the first update to its ``*_final`` value at the last,
    or constant where ``*_final`` is null. A resumed run continues the same schedule."""
    frac = update / max(total_updates - 1, 1)

    def linear(start: float, final: float | None) -> float:
        return start if final is None else start + (final - start) * min(frac, 1.0)

    return (linear(cfg.learning_rate, cfg.learning_rate_final),
            linear(cfg.entropy_coef, cfg.entropy_coef_final))


def finish_run(
    out_dir: Path,
    env_steps: int,
    updates: int,
    wall: float,
    checkpoint: Path | None,
    history: list[dict[str, float]],
    resumed_from: tuple[int, int] | None,
) -> TrainResult:
    """The run's TrainResult, also written to ``out_dir/result.json`` (every trainer here
    writes the same summary). ``wall``: seconds of this sitting; ``resumed_from``: (updates,
    env steps) at the start of a resumed sitting, None for a fresh run."""
    start_updates, start_steps = resumed_from or (0, 0)
    result = TrainResult(
        env_steps=env_steps, updates=updates, wall_time_s=wall,
        env_steps_per_s=(env_steps - start_steps) / max(wall, 1e-9),
        last_eval=history[-1] if history else None, checkpoint=checkpoint, history=history,
    )
    write_json(Path(out_dir) / "result.json", {
        "env_steps": env_steps, "updates": updates,
        "resumed_from": None if resumed_from is None else
        {"updates": start_updates, "env_steps": start_steps},
        "wall_time_s": wall, "env_steps_per_s": result.env_steps_per_s,
        "last_eval": result.last_eval, "checkpoint": str(checkpoint), "history": history,
    })
    return result


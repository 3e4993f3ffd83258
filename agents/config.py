"""The trainer's typed configuration: the scenario's ``train:`` block.

Defaults follow the reference MAPPO implementation's settings (its field descriptions give
the reference value) except where a measured choice on a 2-core CPU says otherwise; each such
field says so. Unknown keys are rejected.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pymunk_fair.scenario import Scenario, ScenarioError, apply_overrides

from .errors import TrainingError
from .ray_cluster import RAY_INSTALL

__all__ = ["RAY_MISSING", "NetworkFields", "PpoLossFields", "PpoOptimiserFields",
           "RolloutFields", "RunFields", "ScheduleFields", "TrainConfig", "check_training_config",
           "config_conflict", "split_envs", "train_config"]

RAY_MISSING = f"train.workers > 0 needs Ray, which is not installed: {RAY_INSTALL}"


class NetworkFields(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    embed_dim: int = Field(16, ge=1, description="Width of the embedding and attention layers.")
    heads: int = Field(3, ge=1, description="Attention heads per TransformerConv layer.")
    attention_layers: int = Field(
        1, ge=0, description="TransformerConv layers after the embedding layer (reference: 3)."
    )
    hidden: int = Field(64, ge=1, description="Width of the actor and critic MLPs.")
    share_encoder: bool = Field(
        True, description="One GNN encoder for actor and critic (reference: two copies)."
    )
    critic: Literal["ego", "team"] = Field(
        "ego", description="Critic input: the ego graph, or also the mean of its env's graphs."
    )
    recurrent: bool = Field(
        False, description="A GRU before the actor's and critic's output layers (reference: on)."
    )

    def to_network_config(self, node_dim: int, ego_dim: int, n_actions: int) -> Any:
        """The :class:`agents.networks.NetworkConfig` (imported here: torch is heavy and
        ``pymunk-fair validate`` checks train blocks without it)."""
        from .networks import NetworkConfig

        return NetworkConfig(
            node_dim=node_dim, ego_dim=ego_dim, n_actions=n_actions, **self.model_dump()
        )


class RunFields(BaseModel):
    """Seeding, threads, checkpoints and evaluations: the bookkeeping every trainer here
    shares (MAPPO's TrainConfig, FEN's budget)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    seed: int = Field(0, ge=0, description="Seed of envs, network initialisation and sampling.")
    torch_threads: int = Field(
        1, ge=0, description="torch.set_num_threads; 1: reproducible, and fastest when two runs "
        "share 2 cores; 2: about 1.5x faster alone (other weights); 0: torch's default."
    )
    checkpoint_every: int = Field(25, ge=1, description="Updates between checkpoints.")
    keep_checkpoints: int = Field(3, ge=1, description="Checkpoints kept (the newest ones).")
    eval_every: int = Field(25, ge=0, description="Updates between greedy evaluations (0: off).")
    eval_episodes: int = Field(100, ge=1, description="Episodes per evaluation during training.")
    target_success: float | None = Field(
        None, ge=0, le=1, description="Stop early once evaluation S reaches this (e.g. 0.95)."
    )


class PpoOptimiserFields(BaseModel):
    """How each rollout is optimised: Adam and the epochs x minibatches passes. Embedded by
    MAPPO's :class:`TrainConfig` and by FEN's budget (``agents.fen.FenBudget``); read by
    :func:`agents.ppo.run_epochs`."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    learning_rate: float = Field(
        2e-3, gt=0, description="Adam learning rate (reference 7e-4; 2e-3 learned nav3 3x faster)."
    )
    adam_eps: float = Field(1e-5, gt=0, description="Adam epsilon (reference 1e-5).")
    epochs: int = Field(
        4, ge=1, description="Passes over each rollout (reference 10; see docs/training.md)."
    )
    minibatches: int = Field(
        4, ge=1, description="Minibatches per pass (reference 1; see docs/training.md)."
    )


class PpoLossFields(BaseModel):
    """The PPO loss and its targets: clipped surrogate, clipped Huber value loss, entropy bonus,
    GAE, value normalisation and the gradient clip. Embedded by MAPPO's :class:`TrainConfig`
    and by FEN's ``ppo`` block (``agents.fen.FenPpoFields``); read by :func:`agents.ppo.ppo_loss`
    and :func:`agents.ppo.run_epochs`."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    clip: float = Field(0.2, gt=0, description="PPO ratio clip (reference 0.2).")
    value_clip: float | None = Field(0.2, description="Value clip around the old value; null: off.")
    entropy_coef: float = Field(0.01, ge=0, description="Entropy bonus (reference 0.01).")
    value_coef: float = Field(1.0, ge=0, description="Value-loss weight (reference 1).")
    gamma: float = Field(0.99, gt=0, le=1, description="Discount (reference 0.99).")
    gae_lambda: float = Field(0.95, ge=0, le=1, description="GAE lambda (reference 0.95).")
    huber_delta: float = Field(10.0, gt=0, description="Huber delta of the value loss (reference 10).")
    max_grad_norm: float = Field(10.0, gt=0, description="Gradient-norm clip (reference 10).")
    value_norm: bool = Field(True, description="Normalise value targets with running statistics.")


class RolloutFields(RunFields):
    """MAPPO's run size and where its rollouts run (the first part of :class:`TrainConfig`)."""

    total_steps: int = Field(
        1_200_000, ge=1, description="Env steps to train (reference 5M; docs/training.md)."
    )
    num_envs: int = Field(128, ge=1, description="Envs collected in parallel (reference 128).")
    env_workers: int = Field(
        0, ge=0, description="Subprocesses stepping the envs (0: in the training process)."
    )
    workers: int = Field(
        0, ge=0, description="Ray actors collecting rollouts, num_envs split evenly (0: in-process)."
    )
    overlap: bool = Field(
        False, description="Collect the next rollout in a subprocess during the update (a "
        "policy one update old; docs/performance.md)."
    )
    ray_address: str | None = Field(
        None, description="Ray cluster to join with workers > 0 (auto or HOST:PORT; null: local)."
    )
    rollout_steps: int = Field(25, ge=1, description="Steps per env per update (reference 25).")
    chunk_length: int = Field(
        10, ge=1, description="Steps per BPTT sequence of a recurrent policy (reference 10)."
    )
    init_from: str | None = Field(
        None, description="Start from this checkpoint's weights and value normaliser (a file, "
        "a run folder's final model or a shipped name such as nav3-fafr): fine-tuning. The "
        "optimiser, the counters and the schedules start afresh; null: random initialisation."
    )
    average_last: int = Field(
        3, ge=1, description="The final model: the mean of the weights of the last K "
        "checkpoints of the run's second half (K at most keep_checkpoints); 1: the last "
        "checkpoint alone, as runs before this field (docs/training.md)."
    )


class ScheduleFields(BaseModel):
    """Linear schedules over a MAPPO run's updates (off by default: constant, as the
    reference). Read by :func:`agents.train.scheduled`."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    learning_rate_final: float | None = Field(
        None, ge=0, description="Learning rate at the last update, reached linearly from "
        "learning_rate at the first; null: constant (the reference)."
    )
    entropy_coef_final: float | None = Field(
        None, ge=0, description="Entropy bonus at the last update, reached linearly from "
        "entropy_coef at the first; null: constant (the reference)."
    )


class TrainConfig(ScheduleFields, PpoLossFields, PpoOptimiserFields, RolloutFields):
    """MAPPO settings. Every field is overridable with ``--set train.FIELD=VALUE``.

    The fields sit flat (``train.clip``, ``train.epochs``), in the order run, rollout, optimiser,
    loss, device, network: the serialised config recorded by checkpoints and run folders.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    device: Literal["cpu", "cuda"] = Field("cpu", description="Torch device.")
    compile: bool = Field(
        False, description="Run the network's training passes under torch.compile (a "
        "feed-forward policy; needs a C++ compiler on CPU): a minibatch step 1.15-1.22x faster "
        "on nav3 and 1.5-1.8x on nav10, but each process compiles first (14 to 61 s measured) "
        "and runs of 1-2 minutes trained 0.80-1.01x as fast; the weights equal a run's without "
        "it within float error, not bit for bit (docs/performance.md)."
    )
    network: NetworkFields = Field(default_factory=NetworkFields, description="Policy sizes.")

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout_steps


#: What MAPPO runs recorded before a train field existed did, where today's default does
#: otherwise: their records lack the field, and the results page reads them with this value.
RECORDED_BEFORE: dict[str, Any] = {"average_last": 1}


def train_config(scenario: Scenario, **overrides: Any) -> TrainConfig:
    """The scenario's ``train:`` block validated, with dotted overrides (``epochs=4``).

    Raises ScenarioError with one line ``<scenario>: train.field: what is wrong``.
    """
    data = dict(scenario.train or {})
    apply_overrides(data, overrides)
    try:
        return TrainConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        loc = ".".join(str(p) for p in err["loc"])
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        raise ScenarioError(f"{scenario.name}: train.{loc}: {msg}") from None


def config_conflict(old: Any, new: Any, path: str = "") -> str | None:
    """The first dotted path where a recorded config and a new one disagree, or None.

    A key that only one side has is no conflict: it is a field added to (or dropped from) the
    schema since the record was written, at its default. Used to resume runs and sweeps
    across versions of this package.
    """
    if isinstance(old, dict) and isinstance(new, dict):
        for key in old:
            if key in new:
                found = config_conflict(old[key], new[key], f"{path}.{key}" if path else key)
                if found is not None:
                    return found
        return None
    return None if old == new else path


def split_envs(num_envs: int, workers: int) -> int:
    """Envs per Ray worker; ValueError with one line if ``num_envs`` does not split evenly."""
    if workers < 1:
        raise ValueError(f"train.workers: expected at least 1 Ray worker, got {workers}")
    if num_envs % workers:
        raise ValueError(
            f"train.num_envs {num_envs} is not divisible by train.workers {workers}; "
            "pick num_envs a multiple of workers"
        )
    return num_envs // workers


def check_training_config(cfg: TrainConfig) -> None:
    """Refuse a train block that cannot run on this machine, before anything is written: Ray
    workers without Ray, ``num_envs`` not split evenly over the workers, Ray workers with env
    workers, overlap with either, CUDA where there is none. :class:`TrainingError` with one
    line naming the field. :func:`agents.train.train` calls it first; the CLI calls it before
    ``--out`` exists. It imports neither torch (unless the device is CUDA) nor Ray, so a bad
    train block is refused in a fraction of a second."""
    if cfg.workers:
        if importlib.util.find_spec("ray") is None:
            raise TrainingError(RAY_MISSING)
        try:
            split_envs(cfg.num_envs, cfg.workers)
        except ValueError as exc:
            raise TrainingError(str(exc)) from None
    if cfg.average_last > cfg.keep_checkpoints:
        raise TrainingError(
            f"train.average_last {cfg.average_last} with train.keep_checkpoints "
            f"{cfg.keep_checkpoints}: the average needs that many checkpoints kept; set "
            f"train.keep_checkpoints={cfg.average_last} or more")
    if cfg.init_from is not None:
        from .shipped import resolve_checkpoint  # no torch: a quick refusal

        try:
            resolve_checkpoint(cfg.init_from)
        except FileNotFoundError as exc:
            raise TrainingError(f"train.init_from: {exc}") from None
    if cfg.workers and cfg.env_workers:
        raise TrainingError(
            f"train.env_workers {cfg.env_workers} with train.workers {cfg.workers}: Ray workers "
            "step their envs in-process; set train.env_workers=0")
    if cfg.overlap and (cfg.workers or cfg.env_workers):
        raise TrainingError(
            f"train.overlap with train.workers {cfg.workers} and train.env_workers "
            f"{cfg.env_workers}: overlap collects in one subprocess of its own; set both to 0")
    if cfg.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise TrainingError("--device cuda: CUDA is not available on this machine")
    if cfg.compile:
        if cfg.network.recurrent:
            raise TrainingError(
                "train.compile with train.network.recurrent: a recurrent policy's training "
                "pass loops over its steps, which torch.compile would unroll; set one to false")
        if cfg.device == "cpu" and not (os.environ.get("CXX") or any(
                shutil.which(c) for c in ("g++", "clang++", "c++"))):
            raise TrainingError(
                "train.compile: torch.compile needs a C++ compiler on CPU (g++, clang++ or "
                "$CXX) and none was found; install one or set train.compile=false")

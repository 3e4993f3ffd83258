"""One PPO for every trainer here: the loss, the epochs x minibatches driver, GAE and the
update statistics.

MAPPO (:mod:`agents.train`) and FEN's controller and sub-policies (:mod:`agents.fen`) differ
only in what a minibatch is and how a network reads it; both hand :func:`run_epochs` a
function that yields the minibatches of one epoch and a function that runs the network on
one minibatch. The loss itself, :func:`ppo_loss`, is a pure function of tensors and the
config block :class:`agents.config.PpoLossFields` (the settings live in :mod:`agents.config`,
which validates scenario files without importing torch).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import torch
from torch import Tensor, nn

from .config import PpoLossFields
from .modeling import obs_to_torch
from .networks import ActorCritic
from .running_stats import RunningMeanStd

__all__ = ["LossInputs", "Minibatch", "NonFiniteLoss", "Samples", "compute_gae",
           "explained_variance", "huber", "loss_inputs", "normalise_advantages",
           "normalised_values", "ppo_loss", "run_epochs", "shuffled_minibatches", "weighted_mean"]

#: The statistics of one update, averaged over its optimiser steps.
STAT_KEYS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")

Batch = TypeVar("Batch")


class NonFiniteLoss(ArithmeticError):
    """A minibatch's loss was NaN or infinite; ``policy_loss`` and ``value_loss`` say which
    part. The trainers turn it into their one-line TrainingError."""

    def __init__(self, policy_loss: float, value_loss: float) -> None:
        super().__init__(f"policy {policy_loss}, value {value_loss}")
        self.policy_loss, self.value_loss = policy_loss, value_loss


def weighted_mean(x: Tensor, weight: Tensor | None) -> Tensor:
    """Mean of ``x``, over the rows where ``weight`` is 1 when a weight is given."""
    return x.mean() if weight is None else (x * weight).sum() / weight.sum()


def huber(x: Tensor, delta: float) -> Tensor:
    """Elementwise Huber loss of the error ``x`` (quadratic within ``delta``, then linear)."""
    a = x.abs()
    return torch.where(a <= delta, 0.5 * x**2, delta * (a - 0.5 * delta))


@dataclass
class LossInputs:
    """One minibatch of ``M`` samples as the loss reads them, every tensor ``(M,)``.

    ``new_logp``, ``values`` and ``entropy`` come from the network being trained (with
    gradients); ``old_logp``, ``old_values`` (normalised value units), ``advantages``
    (normalised) and ``returns`` (normalised value units) from the rollout. ``weight``: None
    when every row counts, else 0/1 per row (rows of finished agents, padding past a
    rollout's end).
    """

    new_logp: Tensor
    old_logp: Tensor
    advantages: Tensor
    values: Tensor
    old_values: Tensor
    returns: Tensor
    entropy: Tensor
    weight: Tensor | None = None


def ppo_loss(inputs: LossInputs, cfg: PpoLossFields,
             entropy_coef: float | None = None) -> tuple[Tensor, dict[str, Tensor]]:
    """The PPO loss of one minibatch: ``policy + value_coef * value - entropy_coef * entropy``.

    The policy term is the clipped surrogate (ratio clipped to ``1 +- cfg.clip``); the value
    term the Huber loss (``cfg.huber_delta``) of the value against the return, with the
    clipped value's loss taken where worse when ``cfg.value_clip`` is set; every mean is
    weighted by ``inputs.weight``. ``entropy_coef`` overrides ``cfg.entropy_coef`` (FEN's
    controller has its own). Returns the scalar loss and the detached statistics
    ``policy_loss, value_loss, entropy, approx_kl, clip_fraction`` (scalar tensors).
    """
    w = inputs.weight
    log_ratio = inputs.new_logp - inputs.old_logp
    ratio = log_ratio.exp()
    a = inputs.advantages
    policy = -weighted_mean(torch.min(ratio * a, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a), w)
    value_loss = huber(inputs.values - inputs.returns, cfg.huber_delta)
    if cfg.value_clip is not None:
        clipped = inputs.old_values + (inputs.values - inputs.old_values).clamp(
            -cfg.value_clip, cfg.value_clip)
        value_loss = torch.max(value_loss, huber(clipped - inputs.returns, cfg.huber_delta))
    value_loss = weighted_mean(value_loss, w)
    entropy = weighted_mean(inputs.entropy, w)
    coef = cfg.entropy_coef if entropy_coef is None else entropy_coef
    loss = policy + cfg.value_coef * value_loss - coef * entropy
    with torch.no_grad():
        stats = {
            "policy_loss": policy.detach(), "value_loss": value_loss.detach(),
            "entropy": entropy.detach(),
            "approx_kl": weighted_mean((ratio - 1) - log_ratio, w),
            "clip_fraction": weighted_mean(((ratio - 1).abs() > cfg.clip).float(), w),
        }
    return loss, stats


def run_epochs(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    cfg: PpoLossFields,
    epochs: int,
    minibatches: Callable[[], Iterable[Batch]],
    forward: Callable[[Batch], LossInputs],
    entropy_coef: float | None = None,
) -> dict[str, float]:
    """``epochs`` passes of PPO steps: each pass calls ``minibatches()`` (it draws its own
    shuffle), and each minibatch it yields is run through ``forward`` (the network on that
    minibatch: :class:`LossInputs`), :func:`ppo_loss`, backward, the gradient-norm clip
    ``cfg.max_grad_norm`` over ``model``'s parameters and one ``optimizer`` step.

    Returns the statistics of :func:`ppo_loss` averaged over the steps taken (0 when none).
    Raises :class:`NonFiniteLoss` (before the step) when a loss is NaN or infinite.
    """
    sums = dict.fromkeys(STAT_KEYS, 0.0)
    steps = 0
    for _ in range(epochs):
        for batch in minibatches():
            loss, stats = ppo_loss(forward(batch), cfg, entropy_coef)
            if not torch.isfinite(loss):
                raise NonFiniteLoss(stats["policy_loss"].item(), stats["value_loss"].item())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            optimizer.step()
            for key in STAT_KEYS:
                sums[key] += float(stats[key])
            steps += 1
    return {k: v / max(steps, 1) for k, v in sums.items()}


@dataclass
class Samples:
    """One network's samples of one update as tensors on the training device, ``R`` rows:
    observations ``(R, ...)``; ``act``, ``logp``, ``adv`` (normalised), ``ret`` and ``old_v``
    (normalised value units): ``(R,)``; ``weight``: None (every row counts) or ``(R,)`` 0/1."""

    obs: dict[str, Tensor]
    act: Tensor
    logp: Tensor
    adv: Tensor
    ret: Tensor
    old_v: Tensor
    weight: Tensor | None = None

    @classmethod
    def of(
        cls,
        obs: dict[str, np.ndarray],
        act: np.ndarray,
        logp: np.ndarray,
        adv: np.ndarray,
        returns: np.ndarray,
        values: np.ndarray,
        norm: RunningMeanStd | None,
        device: torch.device | str = "cpu",
        adv_over: np.ndarray | None = None,
        weight: np.ndarray | None = None,
    ) -> Samples:
        """From arrays ``(R, ...)`` / ``(R,)``: ``returns`` and ``values`` in return units
        (normalised by ``norm`` here; None: kept), ``adv`` raw (standardised here by the
        statistics of ``adv_over``, default ``adv``), ``weight`` 0/1 or None."""

        def f32(x: np.ndarray) -> Tensor:
            return torch.from_numpy(np.asarray(x, dtype=np.float32)).to(device)

        return cls(
            obs=obs_to_torch(obs, device), act=torch.from_numpy(act).to(device),
            logp=torch.from_numpy(logp).to(device), adv=f32(normalise_advantages(adv, adv_over)),
            ret=f32(normalised_values(returns, norm)), old_v=f32(normalised_values(values, norm)),
            weight=None if weight is None else f32(weight),
        )


@dataclass
class Minibatch:
    """Rows of :class:`Samples` for one PPO step, their loss weights (None: all count) and,
    for a recurrent policy, the sequences' first states ``(K*N, 2, hidden)`` and episode
    starts ``(L, K*N)`` (:meth:`agents.networks.ActorCritic.sequence`)."""

    rows: Tensor
    weight: Tensor | None = None
    state: Tensor | None = None
    starts: Tensor | None = None


def shuffled_minibatches(count: int, minibatches: int, gen: torch.Generator,
                         device: torch.device | str = "cpu") -> Iterator[Minibatch]:
    """One epoch over ``count`` samples: a permutation drawn from ``gen``, in ``minibatches``
    parts."""
    for rows in torch.randperm(count, generator=gen).chunk(minibatches):
        yield Minibatch(rows.to(device))


def loss_inputs(model: ActorCritic, samples: Samples, mb: Minibatch,
                team: int | None = None) -> LossInputs:
    """``model`` on the rows ``mb`` of ``samples``: a recurrent policy over the minibatch's
    sequences, any other in one forward pass (``team``: agents per env, for a team critic)."""
    obs = {k: v[mb.rows] for k, v in samples.obs.items()}
    if mb.state is not None:
        logits, value = model.sequence(obs, mb.state, mb.starts, team=team)
    else:
        logits, value = model(obs, team=team)
    dist = torch.distributions.Categorical(logits=logits)
    return LossInputs(
        new_logp=dist.log_prob(samples.act[mb.rows]), old_logp=samples.logp[mb.rows],
        advantages=samples.adv[mb.rows], values=value, old_values=samples.old_v[mb.rows],
        returns=samples.ret[mb.rows], entropy=dist.entropy(), weight=mb.weight)


def normalise_advantages(adv: np.ndarray, over: np.ndarray | None = None) -> np.ndarray:
    """``adv`` standardised by the mean and std of ``over`` (default: ``adv`` itself; the
    trainers pass the active agents' advantages when ``adv`` also holds inactive rows)."""
    over = adv if over is None else over
    return (adv - over.mean()) / (over.std() + 1e-8)


def normalised_values(values: np.ndarray, norm: RunningMeanStd | None) -> np.ndarray:
    """Values or returns in the critic's normalised units (``norm`` None: unchanged)."""
    return values if norm is None else (values - norm.mean) / norm.std


def explained_variance(returns: np.ndarray, values: np.ndarray) -> float:
    """``1 - Var(returns - values) / Var(returns)`` of the samples ``(S,)``; 0 when the
    returns do not vary."""
    var = float(np.var(returns))
    return float(1 - np.var(returns - values) / var) if var > 0 else 0.0


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    last_value: np.ndarray,
    active: np.ndarray,
    finished: np.ndarray,
    ended: np.ndarray,
    bootstrap: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Generalised advantage estimates per agent, ``(T, B, N)``.

    ``rewards``, ``values``, ``active``, ``finished``, ``bootstrap``: (T, B, N); ``ended``:
    (T, B); ``last_value``: (B, N) value of the observation after the last step. An agent that
    finishes at step t has value 0 after it; an env that ends at t (time limit) continues with
    ``bootstrap[t]`` (the value of its last observation; 0 where not truncated) and the chain
    does not run into the next episode. Inactive entries (already finished) get 0.
    """
    t_len = rewards.shape[0]
    adv = np.zeros_like(rewards)
    gae = np.zeros_like(rewards[0])
    for t in reversed(range(t_len)):
        next_v = last_value if t == t_len - 1 else values[t + 1]
        end = ended[t][:, None]
        next_v = np.where(end, bootstrap[t], next_v)
        next_v = np.where(finished[t], 0.0, next_v)
        delta = rewards[t] + gamma * next_v - values[t]
        carry = ~(finished[t] | end)
        gae = delta + gamma * lam * carry * gae
        gae = np.where(active[t], gae, 0.0)
        adv[t] = gae
    return adv

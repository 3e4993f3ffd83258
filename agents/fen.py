"""FEN, the Fair-Efficient Network (Jiang & Lu 2019), on our env and the MAPPO model pieces.

Read top to bottom: settings, the fair-efficient reward, the networks, the greedy evaluation
policy, the rollout, the updates, the training loop, loading a checkpoint.

Every agent runs one **controller** and ``k`` **sub-policies**, all shared by every agent (one
set of weights for any agent count). Every ``period`` (T) steps of an episode the controller
picks a sub-policy index ``z`` per agent from its observation, and that sub-policy acts for the
next T steps. The controller is trained with PPO on the fair-efficient reward
``r_hat_i = (u_bar / c) / (eps + |u_i / u_bar - 1|)`` paid at the end of each period, where
``u_i`` is the agent's utility (its mean env reward in the episode so far, shifted to be
positive; :func:`episode_utilities`) and ``u_bar`` the mean utility of the agents of its env.
Sub-policy 0 is trained with PPO on the env reward; sub-policies 1..k-1 on the diversity reward
``log q(z | o')`` of a discriminator ``q`` that tells, from the ego vector of the observation
``o'`` an action led to, which sub-policy acted; ``q`` is trained by cross-entropy on the
rollouts' ``(o', z)`` pairs.

The controller and every sub-policy are :class:`agents.networks.ActorCritic` over the env's
padded graph observation (the controller with ``k`` outputs and no action mask). For a
sub-policy the end of a period is a cut like a time limit: its return is bootstrapped with its
own value of the observation where it stops acting. The controller is a semi-MDP with one step
per period; its chain ends when the episode ends (bootstrapped when cut by the time limit) or
when its agent finishes. A period still running when a rollout ends is carried over and
trained in the update where it completes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import Tensor, nn

from pymunk_fair.observation import ego_size, node_size
from pymunk_fair.scenario import Scenario
from pymunk_fair.vector import OBS_KEYS, make_vector_env

from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import NetworkFields, PpoLossFields, PpoOptimiserFields, RunFields
from .evaluate import evaluate_policy
from .modeling import flat_agents_to_torch, obs_to_torch
from .networks import ActorCritic, NetworkConfig
from .policy import stack_observations
from .ppo import (
    NonFiniteLoss,
    Samples,
    compute_gae,
    explained_variance,
    loss_inputs,
    run_epochs,
    shuffled_minibatches,
)
from .rollout import RolloutBuffer
from .running_stats import RunningMeanStd
from .train import (
    StateGroup,
    TrainingError,
    TrainResult,
    UpdateBook,
    env_seed,
    episode_stats,
    finish_run,
    restore_training_state,
    resume_checkpoint,
    training_state,
)

__all__ = [
    "Discriminator", "FenBudget", "FenConfig", "FenNetworks", "FenPolicy", "FenPpoFields", "controller_advantages",
    "default_utility_offset", "episode_utilities", "fair_efficient_reward", "load_fen_policy",
    "train_fen",
]

N_ACTIONS = 5


# ------------------------------------------------------------------------------------ settings
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class DiscriminatorFields(_Strict):
    """The discriminator q(z | o): an MLP from the ego vector to the sub-policy index."""

    hidden: int = Field(64, ge=1, description="Width of the discriminator's two hidden layers.")
    learning_rate: float = Field(1e-3, gt=0, description="Adam learning rate of the discriminator.")
    epochs: int = Field(1, ge=1, description="Passes over each rollout's (observation, z) pairs.")
    minibatches: int = Field(4, ge=1, description="Minibatches per pass.")


class FenPpoFields(PpoLossFields):
    """PPO constants shared by the controller and the sub-policies (MAPPO's defaults); the
    shared ones (``entropy_coef``, ``gamma``, ``gae_lambda``: the sub-policies') are
    :class:`agents.config.PpoLossFields`, and the controller, whose time step is a period,
    has its own entropy bonus, discount and lambda. ``max_grad_norm`` clips each network's
    gradient, ``value_norm`` gives each network its own normaliser."""

    controller_entropy_coef: float = Field(0.01, ge=0, description="Entropy bonus of the controller.")
    controller_gamma: float = Field(
        0.99, gt=0, le=1, description="Discount per period (the controller's time step)."
    )
    controller_gae_lambda: float = Field(0.95, ge=0, le=1, description="GAE lambda (controller).")


class FenRunSize(RunFields):
    """FEN's run size: the first part of :class:`FenBudget`."""

    total_steps: int = Field(
        1_200_000, ge=1, description="Env steps to train (the MAPPO recipe's budget)."
    )
    num_envs: int = Field(128, ge=1, description="Envs collected in parallel.")
    rollout_steps: int = Field(25, ge=1, description="Steps per env per update.")


class FenBudget(PpoOptimiserFields, FenRunSize):
    """How much is trained and how (field names and meanings as in ``agents.config.TrainConfig``;
    the optimiser is :class:`agents.config.PpoOptimiserFields`, for the controller and each
    sub-policy, with ``minibatches`` per network)."""

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.rollout_steps


class FenConfig(_Strict):
    """FEN settings; the published method gives the structure, these defaults are ours."""

    k: int = Field(4, ge=1, description="Sub-policies per agent (index 0: the env reward).")
    period: int = Field(10, ge=1, description="T: env steps a chosen sub-policy acts for.")
    c: float = Field(1.0, gt=0, description="c in r_hat = (u_bar / c) / (eps + |u_i / u_bar - 1|).")
    eps: float = Field(0.1, gt=0, description="eps in r_hat; caps r_hat at u_bar / (c eps).")
    utility_offset: float | None = Field(
        None, description="Added to the mean reward to make utilities positive; null: derived "
        "from the scenario (default_utility_offset)."
    )
    diversity_scale: float = Field(
        1.0, ge=0, description="Weight of log q(z | o) as the reward of sub-policies 1..k-1."
    )
    discriminator: DiscriminatorFields = Field(
        default_factory=DiscriminatorFields, description="The discriminator q(z | o)."
    )
    ppo: FenPpoFields = Field(default_factory=FenPpoFields, description="PPO constants.")
    budget: FenBudget = Field(default_factory=FenBudget, description="Run size and optimiser.")
    network: NetworkFields = Field(
        default_factory=NetworkFields, description="Sizes of controller and sub-policy networks."
    )


# ---------------------------------------------------------------------- fair-efficient reward
def default_utility_offset(scenario: Scenario) -> float:
    """The most negative reward a collision-free step can pay, as a positive number.

    ``distance_scale x arena diagonal`` (the distance term is at least ``-scale x diagonal``),
    plus ``|fairness_lambda|`` when the fairness reward is on (``lambda tanh(.) >= -|lambda|``).
    Shifting the mean reward by it gives every agent that has not collided a utility >= 0.
    """
    rw = scenario.reward
    offset = abs(rw.distance_scale) * math.sqrt(2.0) * scenario.world.size
    if rw.fairness_reward:
        offset += abs(rw.fairness_lambda)
    return float(offset)


def episode_utilities(reward_sum: np.ndarray, steps: np.ndarray, offset: float) -> np.ndarray:
    """Utilities ``u = max(0, offset + reward_sum / steps)``: ``(B, N)`` sums, ``(B,)`` steps.

    ``reward_sum`` is each agent's env reward summed over its episode so far and ``steps`` the
    episode's step count (a finished agent keeps counting steps at reward 0, the reward of
    standing on its goal). Returns ``(B, N)`` float64, never negative.
    """
    steps = np.maximum(np.asarray(steps, dtype=np.float64), 1.0)[..., None]
    return np.maximum(offset + np.asarray(reward_sum, dtype=np.float64) / steps, 0.0)


def fair_efficient_reward(utilities: np.ndarray, c: float = 1.0, eps: float = 0.1) -> np.ndarray:
    """FEN's controller reward ``r_hat_i = (u_bar / c) / (eps + |u_i / u_bar - 1|)``.

    ``utilities``: ``(..., N)``, the agents of one env on the last axis, non-negative. Returns
    ``(..., N)`` float64. ``u_bar`` is the mean over the last axis. Where ``u_bar <= 0`` (every
    agent at utility 0) the reward is 0: nothing efficient to pay for and no ratio to take.
    """
    u = np.asarray(utilities, dtype=np.float64)
    u_bar = u.mean(axis=-1, keepdims=True)
    positive = u_bar > 0
    safe = np.where(positive, u_bar, 1.0)
    reward = (safe / c) / (eps + np.abs(u / safe - 1.0))
    return np.where(positive, reward, 0.0)


def controller_advantages(
    reward: np.ndarray,
    value: np.ndarray,
    next_value: np.ndarray,
    successor: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """GAE over the controller's decisions, ``(R,)`` each, in the order they completed.

    ``next_value`` is the value after the decision's period (0 when its chain ended: agent
    finished or episode over; the value of the last observation when the time limit cut it;
    else the value of the next decision). ``successor`` is the index of the next decision of the
    same agent when it completed in the same rollout (always a later index), else -1.
    """
    adv = np.zeros(len(reward), dtype=np.float64)
    for r in reversed(range(len(reward))):
        delta = reward[r] + gamma * next_value[r] - value[r]
        nxt = successor[r]
        adv[r] = delta + (gamma * lam * adv[nxt] if nxt >= 0 else 0.0)
    return adv


# ------------------------------------------------------------------------------------ networks
class Discriminator(nn.Module):
    """q(z | o) from the ego vector: ``ego (S, D) -> log-probabilities (S, k)``."""

    def __init__(self, ego_dim: int, k: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(ego_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
            nn.Linear(hidden, k),
        )

    def forward(self, ego: Tensor) -> Tensor:
        return torch.log_softmax(self.net(ego), dim=-1)


def _controller_obs(obs: dict[str, Tensor]) -> dict[str, Tensor]:
    """The controller sees the whole observation but the env's action mask (it picks a z)."""
    return {k: v for k, v in obs.items() if k != "action_mask"}


class FenNetworks(nn.Module):
    """Controller (``ActorCritic`` with k outputs), k sub-policies and the discriminator.

    Observations are the env's padded Dict arrays as tensors with a leading batch ``S``
    (``agents.networks``); ``z`` is ``(S,)`` int64, the sub-policy of each row.
    """

    def __init__(self, sub: NetworkConfig, k: int, disc_hidden: int) -> None:
        super().__init__()
        ctrl = NetworkConfig(**{**sub.__dict__, "n_actions": k})
        self.k = k
        self.controller = ActorCritic(ctrl)
        self.subpolicies = nn.ModuleList(ActorCritic(sub) for _ in range(k))
        self.discriminator = Discriminator(sub.ego_dim, k, disc_hidden)

    @classmethod
    def for_scenario(cls, scenario: Scenario, cfg: FenConfig) -> FenNetworks:
        features = scenario.agents.groups is not None  # agent groups: physical parameters
        sub = cfg.network.to_network_config(
            node_dim=node_size(features),
            ego_dim=ego_size(scenario.observation.ego_goals, features), n_actions=N_ACTIONS,
        )
        return cls(sub, cfg.k, cfg.discriminator.hidden)

    def dump(self) -> dict[str, Any]:
        """Sizes as plain numbers (what :meth:`from_dump` rebuilds from)."""
        sub = self.subpolicies[0].cfg.__dict__
        return {"subpolicy": dict(sub), "k": self.k,
                "discriminator_hidden": self.discriminator.net[0].out_features}

    @classmethod
    def from_dump(cls, dump: dict[str, Any]) -> FenNetworks:
        return cls(NetworkConfig(**dump["subpolicy"]), int(dump["k"]),
                   int(dump["discriminator_hidden"]))

    def controller_forward(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Controller ``(logits (S, k), value (S,))``."""
        return self.controller(_controller_obs(obs))

    def act(self, obs: dict[str, Tensor], z: Tensor) -> tuple[Tensor, Tensor]:
        """Row i through sub-policy ``z[i]``: ``(masked logits (S, 5), value (S,))``."""
        s = z.shape[0]
        logits = torch.empty(s, N_ACTIONS, device=z.device)
        values = torch.empty(s, device=z.device)
        for j in torch.unique(z).tolist():
            idx = torch.nonzero(z == j)[:, 0]
            lg, v = self.subpolicies[j]({key: t[idx] for key, t in obs.items()})
            logits[idx] = lg
            values[idx] = v
        return logits, values

    def sub_logits(self, obs: dict[str, Tensor], z: Tensor) -> Tensor:
        """Masked logits ``(S, 5)`` of row i's sub-policy ``z[i]`` (actors only)."""
        logits = torch.empty(z.shape[0], N_ACTIONS, device=z.device)
        for j in torch.unique(z).tolist():
            idx = torch.nonzero(z == j)[:, 0]
            logits[idx] = self.subpolicies[j].logits({key: t[idx] for key, t in obs.items()})
        return logits

    def sub_values(self, obs: dict[str, Tensor], z: Tensor) -> Tensor:
        """Value ``(S,)`` of row i under sub-policy ``z[i]``'s critic."""
        values = torch.empty(z.shape[0], device=z.device)
        for j in torch.unique(z).tolist():
            idx = torch.nonzero(z == j)[:, 0]
            values[idx] = self.subpolicies[j].value({key: t[idx] for key, t in obs.items()})
        return values


# --------------------------------------------------------------------------- evaluation policy
class FenPolicy:
    """FEN as deployed: greedy controller choice held for ``period`` steps, greedy actions.

    An :class:`agents.policy.Policy` (what ``agents.evaluate.evaluate_policy`` is given): call
    :meth:`begin_episodes` when episodes start, then :meth:`act` (or :meth:`logits`) once per
    env step with all agents of all envs, env-major (``S = num_envs x n_agents``). The
    controller chooses at steps 0, T, 2T, ... after ``begin_episodes``; in between, each agent
    keeps its sub-policy. ``policy(observations)`` acts on one PettingZoo env's dict
    observations (greedy; call ``begin_episodes(1, n)`` at each episode start). Train or eval
    mode is that of :attr:`networks` (``load_fen_policy`` gives them in eval mode).
    """

    recurrent = False  #: the controller's choice is its only memory, reset by begin_episodes

    def __init__(self, networks: FenNetworks, period: int) -> None:
        self.networks = networks
        self.period = period
        self.choices: Tensor | None = None
        """``(S,)`` the sub-policy of every agent in the current period (None before a step)."""
        self.step = 0
        """Env steps since :meth:`begin_episodes`."""

    def begin_episodes(self, num_envs: int, n_agents: int) -> None:
        """New episodes start: the next :meth:`logits` call makes a fresh controller choice."""
        self.step = 0
        self.choices = None

    @torch.no_grad()
    def logits(self, obs: dict[str, Tensor]) -> Tensor:
        """Masked logits ``(S, 5)`` of each agent's current sub-policy; advances one step."""
        s = obs["ego"].shape[0]
        if self.choices is None or self.choices.shape[0] != s:
            self.step = 0
        if self.step % self.period == 0:
            ctrl_logits, _ = self.networks.controller_forward(obs)
            self.choices = ctrl_logits.argmax(-1)
        self.step += 1
        return self.networks.sub_logits(obs, self.choices)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Greedy actions ``(S,)`` for observation arrays ``(S, ...)``; advances one step."""
        return self.logits(obs_to_torch(obs)).argmax(-1).numpy()

    def __call__(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
        names = list(observations)
        if not names:
            return {}
        actions = self.act(stack_observations(observations))
        return {a: int(actions[i]) for i, a in enumerate(names)}


# ------------------------------------------------------------------------------------ rollout
@dataclass
class _Decisions:
    """The controller decisions that completed in one rollout, ``R`` of them, arrays ``(R,)``.

    obs: the observation of each decision, ``(R, ...)``; env, agent: whose decision it was;
    successor: see :func:`controller_advantages`.
    """

    obs: dict[str, np.ndarray]
    env: np.ndarray
    agent: np.ndarray
    z: np.ndarray
    logp: np.ndarray
    value: np.ndarray
    reward: np.ndarray
    next_value: np.ndarray
    successor: np.ndarray


class _Collector:
    """Steps the envs under FEN and keeps what outlives one rollout: the current observation,
    each env's episode step and each agent's reward sum (the utilities), which agents have
    finished, and each agent's current controller decision (obs, z, log-prob, value)."""

    def __init__(self, nets: FenNetworks, envs: Any, cfg: FenConfig, offset: float,
                 ctrl_norm: RunningMeanStd, sub_norms: list[RunningMeanStd]) -> None:
        self.nets, self.envs, self.cfg, self.offset = nets, envs, cfg, offset
        self.ctrl_norm, self.sub_norms = ctrl_norm, sub_norms
        self.obs = envs.reset()
        b, n = self.obs["ego"].shape[:2]
        self.b, self.n = b, n
        self.ep_step = np.zeros(b, dtype=np.int64)
        self.rew_sum = np.zeros((b, n), dtype=np.float64)
        self.done = np.zeros((b, n), dtype=bool)
        self.z = np.zeros((b, n), dtype=np.int64)
        self.pend_obs = {k: np.zeros_like(v) for k, v in self.obs.items()}
        self.pend_logp = np.zeros((b, n), dtype=np.float32)
        self.pend_value = np.zeros((b, n), dtype=np.float64)
        self.pend_sample = np.zeros((b, n), dtype=bool)
        self.pend_prev = np.full((b, n), -1, dtype=np.int64)
        with torch.no_grad():
            self._decide(np.arange(b))

    # -- values in return units ---------------------------------------------------------------
    def _denorm(self, v: np.ndarray, norm: RunningMeanStd) -> np.ndarray:
        return v * norm.std + norm.mean if self.cfg.ppo.value_norm else v

    def _sub_denorm(self, v: Tensor, z: np.ndarray) -> np.ndarray:
        """Sub-policy critic outputs ``(E*N,)`` as values ``(E, N)``, each by its z's normaliser."""
        v = v.numpy().reshape(z.shape).astype(np.float64)
        if not self.cfg.ppo.value_norm:
            return v
        mean = np.array([r.mean for r in self.sub_norms])[z]
        std = np.array([r.std for r in self.sub_norms])[z]
        return v * std + mean

    def _sub_values(self, obs: dict[str, np.ndarray], z: np.ndarray) -> np.ndarray:
        """Value ``(E, N)`` of observations ``(E, N, ...)`` under the sub-policies ``z (E, N)``."""
        v = self.nets.sub_values(flat_agents_to_torch(obs), torch.from_numpy(z.reshape(-1)))
        return self._sub_denorm(v, z)

    # -- the controller ------------------------------------------------------------------------
    def _decide(self, envs_idx: np.ndarray) -> None:
        """New controller choices for every agent of ``envs_idx`` on the current observation."""
        o = {k: self.obs[k][envs_idx] for k in OBS_KEYS}
        logits, value = self.nets.controller_forward(flat_agents_to_torch(o))
        dist = torch.distributions.Categorical(logits=logits)
        z = dist.sample()
        shape = (len(envs_idx), self.n)
        self.z[envs_idx] = z.view(shape).numpy()
        self.pend_logp[envs_idx] = dist.log_prob(z).view(shape).numpy()
        self.pend_value[envs_idx] = self._denorm(value.view(shape).numpy().astype(np.float64),
                                                 self.ctrl_norm)
        for k in OBS_KEYS:
            self.pend_obs[k][envs_idx] = o[k]
        self.pend_sample[envs_idx] = ~self.done[envs_idx]

    def _end_periods(self, period_end: np.ndarray, res: Any, ctrl_boot: np.ndarray,
                     rec: list[dict[str, np.ndarray]], successor: list[int]) -> None:
        """Pay r_hat for the periods that ended, record the decisions, choose again."""
        cfg = self.cfg
        e = np.flatnonzero(period_end)
        rhat = fair_efficient_reward(episode_utilities(self.rew_sum[e], self.ep_step[e],
                                                       self.offset), cfg.c, cfg.eps)
        ended = res.ended[e]
        terminated = (ended & ~res.truncated[e])[:, None] | self.done[e]
        truncated = res.truncated[e][:, None] & ~terminated
        continuing = ~terminated & ~ended[:, None]
        gone = e[ended]  # a new episode starts in these envs
        self.ep_step[gone] = 0
        self.rew_sum[gone] = 0.0
        self.done[gone] = False

        rows, cols = np.nonzero(self.pend_sample[e])
        bb = e[rows]
        start = len(successor)
        idx = start + np.arange(len(rows))
        chunk = {
            "obs": {k: self.pend_obs[k][bb, cols] for k in OBS_KEYS},
            "env": bb, "agent": cols, "z": self.z[bb, cols], "logp": self.pend_logp[bb, cols],
            "value": self.pend_value[bb, cols], "reward": rhat[rows, cols],
            "next_value": np.where(truncated[rows, cols], ctrl_boot[bb, cols], 0.0),
        }
        successor.extend([-1] * len(rows))
        prev = self.pend_prev[bb, cols]
        for p, i in zip(prev[prev >= 0].tolist(), idx[prev >= 0].tolist(), strict=True):
            successor[p] = i

        self._decide(e)
        cont = continuing[rows, cols]
        chunk["next_value"][cont] = self.pend_value[bb[cont], cols[cont]]
        self.pend_prev[e] = -1
        self.pend_prev[bb[cont], cols[cont]] = idx[cont]
        rec.append(chunk)

    # -- one rollout ---------------------------------------------------------------------------
    @torch.no_grad()
    def collect(self, t_len: int) -> tuple[RolloutBuffer, np.ndarray, np.ndarray, _Decisions]:
        """``t_len`` steps of every env. Returns the sub-policies' buffer (``(T, B, N)``; ``end``
        marks period ends as well as episode ends, ``boot`` the acting sub-policy's value where
        a period or the time limit cut it), the sub-policy index ``z (T, B, N)``, the ego vector
        each action led to ``(T, B, N, D)`` and the controller decisions completed."""
        b, n, period = self.b, self.n, self.cfg.period
        buffer = RolloutBuffer.zeros(self.obs, t_len)
        buf_obs, act, logp, val, rew = buffer.obs, buffer.act, buffer.logp, buffer.val, buffer.rew
        active, fin, end, boot, metrics = (buffer.active, buffer.fin, buffer.end, buffer.boot,
                                           buffer.metrics)
        z_buf = np.zeros((t_len, b, n), dtype=np.int64)
        next_ego = np.zeros((t_len, *self.obs["ego"].shape), dtype=np.float32)
        rec: list[dict[str, Any]] = []
        successor: list[int] = []
        self.pend_prev[:] = -1  # decisions of earlier rollouts are trained already

        for t in range(t_len):
            for k in OBS_KEYS:
                buf_obs[k][t] = self.obs[k]
            z_buf[t] = self.z
            logits, value = self.nets.act(flat_agents_to_torch(self.obs),
                                          torch.from_numpy(self.z.reshape(-1)))
            dist = torch.distributions.Categorical(logits=logits)
            action = dist.sample()
            act[t] = action.view(b, n).numpy()
            logp[t] = dist.log_prob(action).view(b, n).numpy()
            val[t] = self._sub_denorm(value, self.z)
            res = self.envs.step(act[t])
            rew[t], active[t], fin[t] = res.reward, res.active, res.finished
            self.done |= res.finished
            self.ep_step += 1
            self.rew_sum += res.reward
            period_end = res.ended | (self.ep_step % period == 0)
            end[t] = period_end
            next_ego[t] = res.obs["ego"]
            ctrl_boot = np.zeros((b, n), dtype=np.float64)
            ended_idx = np.flatnonzero(res.ended)
            if ended_idx.size:
                next_ego[t, ended_idx] = res.final_obs["ego"]
                trunc = res.truncated[ended_idx]
                if trunc.any():
                    rows = ended_idx[trunc]
                    final = {k: arr[trunc] for k, arr in res.final_obs.items()}
                    boot[t, rows] = self._sub_values(final, self.z[rows])
                    _, cv = self.nets.controller_forward(flat_agents_to_torch(final))
                    ctrl_boot[rows] = self._denorm(cv.numpy().reshape(len(rows), n),
                                                   self.ctrl_norm)
            cut = np.flatnonzero(period_end & ~res.ended)
            if cut.size:
                boot[t, cut] = self._sub_values({k: arr[cut] for k, arr in res.obs.items()},
                                                self.z[cut])
            metrics.extend(res.episode_metrics)
            self.obs = res.obs
            if period_end.any():
                self._end_periods(period_end, res, ctrl_boot, rec, successor)

        buffer.last_value = self._sub_values(self.obs, self.z).astype(np.float32)
        return buffer, z_buf, next_ego, _join_decisions(rec, successor, self.obs)


def _join_decisions(rec: list[dict[str, Any]], successor: list[int],
                    like: dict[str, np.ndarray]) -> _Decisions:
    if not rec:
        empty, none = np.zeros(0), np.zeros(0, dtype=np.int64)
        obs = {k: np.zeros((0, *v.shape[2:]), dtype=v.dtype) for k, v in like.items()}
        return _Decisions(obs, none, none, none, empty.astype(np.float32), empty, empty, empty,
                          none)
    cat = {key: np.concatenate([c[key] for c in rec]) for key in rec[0] if key != "obs"}
    obs = {k: np.concatenate([c["obs"][k] for c in rec]) for k in OBS_KEYS}
    return _Decisions(obs=obs, successor=np.asarray(successor, dtype=np.int64), **cat)


# ------------------------------------------------------------------------------------ updates
def _train_network(
    model: ActorCritic,
    optimizer: torch.optim.Optimizer,
    norm: RunningMeanStd,
    obs: dict[str, np.ndarray],
    act: np.ndarray,
    logp: np.ndarray,
    adv: np.ndarray,
    value: np.ndarray,
    cfg: FenConfig,
    entropy_coef: float,
    gen: torch.Generator,
    label: str,
    checkpoint: Path | None,
) -> dict[str, float]:
    """``epochs x minibatches`` PPO steps of one network (:func:`agents.ppo.run_epochs`) on
    its ``S`` samples: ``obs`` arrays ``(S, ...)``; ``act``, ``logp``, ``adv``, ``value``
    (return units) ``(S,)``. Returns the mean losses and diagnostics; a non-finite loss is a
    TrainingError naming ``label`` (the network and update) and the last good ``checkpoint``."""
    returns = adv + value
    if cfg.ppo.value_norm:
        norm.update(returns)
    samples = Samples.of(obs, act, logp, adv, returns, value,
                         norm if cfg.ppo.value_norm else None)
    try:
        stats = run_epochs(model, optimizer, cfg.ppo, cfg.budget.epochs,
                           partial(shuffled_minibatches, len(act), cfg.budget.minibatches, gen),
                           partial(loss_inputs, model, samples), entropy_coef)
    except NonFiniteLoss as exc:
        raise TrainingError(
            f"non-finite {label} ({exc}); last good checkpoint: {checkpoint}") from None
    stats["explained_variance"] = explained_variance(returns, value)
    return stats


def _train_discriminator(
    disc: Discriminator,
    optimizer: torch.optim.Optimizer,
    ego: Tensor,
    z: Tensor,
    cfg: DiscriminatorFields,
    gen: torch.Generator,
) -> dict[str, float]:
    """Cross-entropy steps on ``ego (S, D)`` -> ``z (S,)``; returns mean loss and accuracy."""
    loss_sum, acc_sum, steps = 0.0, 0.0, 0
    for _ in range(cfg.epochs):
        for mb in torch.randperm(z.shape[0], generator=gen).chunk(cfg.minibatches):
            logq = disc(ego[mb])
            loss = nn.functional.nll_loss(logq, z[mb])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            loss_sum += float(loss.detach())
            acc_sum += float((logq.argmax(-1) == z[mb]).float().mean())
            steps += 1
    return {"loss": loss_sum / max(steps, 1), "accuracy": acc_sum / max(steps, 1)}


# -------------------------------------------------------------------------------- training loop
def train_fen(
    scenario: Scenario,
    cfg: FenConfig,
    out_dir: Path,
    resume: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
    logger: Any = None,
) -> TrainResult:
    """Train FEN on ``scenario`` with ``cfg``, writing checkpoints and ``result.json`` to
    ``out_dir``. ``resume`` continues from the newest checkpoint there (same scenario and config
    only). ``progress`` gets a dict after every update (the keys ``agents.train.train`` passes);
    ``logger`` has ``add_scalar(tag, value, step)`` (a TensorBoard SummaryWriter)."""
    out_dir = Path(out_dir)
    budget, ppo = cfg.budget, cfg.ppo
    if budget.torch_threads:
        torch.set_num_threads(budget.torch_threads)
    torch.manual_seed(budget.seed)
    nets = FenNetworks.for_scenario(scenario, cfg)
    opt_ctrl = torch.optim.Adam(nets.controller.parameters(), lr=budget.learning_rate,
                                eps=budget.adam_eps)
    opt_subs = [torch.optim.Adam(p.parameters(), lr=budget.learning_rate, eps=budget.adam_eps)
                for p in nets.subpolicies]
    opt_disc = torch.optim.Adam(nets.discriminator.parameters(),
                                lr=cfg.discriminator.learning_rate)
    ctrl_norm = RunningMeanStd()
    sub_norms = [RunningMeanStd() for _ in range(cfg.k)]
    updates_done, env_steps = 0, 0
    history: list[dict[str, float]] = []
    scenario_dump = scenario.model_dump(mode="json")
    cfg_dump = cfg.model_dump(mode="json")
    offset = default_utility_offset(scenario) if cfg.utility_offset is None else cfg.utility_offset

    optimizers = StateGroup(controller=opt_ctrl, subpolicies=opt_subs, discriminator=opt_disc)
    value_norms = StateGroup(controller=ctrl_norm, subpolicies=sub_norms)
    if resume:
        ckpt = resume_checkpoint(out_dir, scenario, cfg, algorithm="fen")
        updates_done, env_steps, history = restore_training_state(ckpt, nets, optimizers,
                                                                  value_norms)

    envs = make_vector_env(scenario, budget.num_envs, seed=env_seed(budget.seed, updates_done))
    t_len, b = budget.rollout_steps, budget.num_envs
    total_updates = math.ceil(budget.total_steps / budget.steps_per_update)
    policy = FenPolicy(nets, cfg.period)
    start = time.perf_counter()
    steps_at_start, updates_at_start = env_steps, updates_done

    def save(tag: int) -> Path:
        payload = {
            "algorithm": "fen",
            **training_state(nets, optimizers, value_norms, updates_done, env_steps, history),
            "network": nets.dump(), "scenario": scenario_dump, "train": cfg_dump,
            "utility_offset": offset,
        }
        return save_checkpoint(out_dir / f"ckpt-{tag:07d}.pt", payload,
                               keep=budget.keep_checkpoints)

    def evaluate() -> dict[str, Any]:
        nets.eval()  # the update left them in training mode; the next rollout sets it anyway
        return evaluate_policy(policy, scenario, episodes=budget.eval_episodes,
                               seed=10_000 + budget.seed)

    book = UpdateBook(budget, total_updates, history=history, save=save, logger=logger,
                      progress=progress, evaluate=evaluate)

    try:
        collector = _Collector(nets, envs, cfg, offset, ctrl_norm, sub_norms)
        while updates_done < total_updates:
            nets.eval()
            # ---------------------------------------------------------------- rollout
            buf, z_buf, next_ego, dec = collector.collect(t_len)
            env_steps += b * t_len
            valid = buf.active.reshape(-1)
            z_flat = z_buf.reshape(-1)

            # ------------------------------------------ sub-policy rewards: env or diversity
            ego_t = torch.from_numpy(next_ego.reshape(-1, next_ego.shape[-1]))
            z_t = torch.from_numpy(z_flat)
            with torch.no_grad():
                logq = nets.discriminator(ego_t).gather(1, z_t[:, None])[:, 0].numpy()
            diversity = cfg.diversity_scale * logq.reshape(buf.rew.shape)
            rewards = np.where(z_buf == 0, buf.rew, diversity).astype(np.float32)
            adv = compute_gae(rewards, buf.val, buf.last_value, buf.active, buf.fin, buf.end,
                              buf.boot, ppo.gamma, ppo.gae_lambda)

            # ---------------------------------------------------------------- updates
            nets.train()
            gen = torch.Generator().manual_seed(budget.seed * 1_000_003 + updates_done)
            flat_obs = {k: v.reshape(-1, *v.shape[3:]) for k, v in buf.obs.items()}
            adv_f, val_f = adv.reshape(-1), buf.val.reshape(-1)
            sub_stats: list[dict[str, float]] = []
            usage: dict[str, float] = {}
            for j, (sub, opt) in enumerate(zip(nets.subpolicies, opt_subs, strict=True)):
                idx = np.flatnonzero(valid & (z_flat == j))
                usage[f"fen/usage_{j}"] = len(idx) / max(int(valid.sum()), 1)
                if idx.size == 0:
                    continue
                sub_stats.append(_train_network(
                    sub, opt, sub_norms[j], {k: v[idx] for k, v in flat_obs.items()},
                    buf.act.reshape(-1)[idx], buf.logp.reshape(-1)[idx], adv_f[idx],
                    val_f[idx], cfg, ppo.entropy_coef, gen,
                    f"sub-policy {j} loss at update {updates_done + 1}", book.checkpoint_path))
            stats: dict[str, float] = {}
            for key in sub_stats[0] if sub_stats else ():
                stats[key] = float(np.mean([s[key] for s in sub_stats]))
            if len(dec.z):
                c_adv = controller_advantages(dec.reward, dec.value, dec.next_value,
                                              dec.successor, ppo.controller_gamma,
                                              ppo.controller_gae_lambda)
                c_stats = _train_network(
                    nets.controller, opt_ctrl, ctrl_norm,
                    {k: v for k, v in dec.obs.items() if k != "action_mask"}, dec.z, dec.logp,
                    c_adv, dec.value, cfg, ppo.controller_entropy_coef, gen,
                    f"controller loss at update {updates_done + 1}", book.checkpoint_path)
                stats.update({f"controller/{k}": v for k, v in c_stats.items()})
                stats["controller/fair_reward"] = float(dec.reward.mean())
            stats["controller/decisions"] = float(len(dec.z))
            vidx = np.flatnonzero(valid)
            d_stats = _train_discriminator(nets.discriminator, opt_disc, ego_t[vidx], z_t[vidx],
                                           cfg.discriminator, gen)
            stats.update({f"discriminator/{k}": v for k, v in d_stats.items()})
            div = (z_flat != 0) & valid
            if div.any():
                stats["fen/diversity_reward"] = float(diversity.reshape(-1)[div].mean())
            stats.update(usage)
            updates_done += 1
            elapsed = time.perf_counter() - start
            stats["env_steps_per_s"] = (env_steps - steps_at_start) / max(elapsed, 1e-9)
            stats.update(episode_stats(buf.metrics))

            # ---------------------------------------------------------------- eval, log, save
            if book.after_update(updates_done, env_steps, elapsed, stats):
                break
        wall = time.perf_counter() - start
    finally:
        envs.close()

    return finish_run(out_dir, env_steps, updates_done, wall, book.checkpoint_path, history,
                      (updates_at_start, steps_at_start) if resume else None)


# ------------------------------------------------------------------------------------ loading
def load_fen_policy(path: str | Path) -> tuple[FenPolicy, dict[str, Any]]:
    """A FEN checkpoint (file, or run folder: its newest) as a greedy :class:`FenPolicy`.

    Returns ``(policy, checkpoint payload)``. Raises ``CheckpointError`` (one line) when the
    checkpoint is missing, broken, or not a FEN checkpoint.
    """
    ckpt = load_checkpoint(path)
    algorithm = ckpt.get("algorithm", "mappo")
    if algorithm != "fen":
        raise CheckpointError(f"{ckpt['path']}: not a FEN checkpoint (algorithm {algorithm}); "
                              "load it with agents.policy.load_policy")
    try:
        nets = FenNetworks.from_dump(ckpt["network"])
        nets.load_state_dict(ckpt["model"])
        period = int(ckpt["train"]["period"])
    except (TypeError, KeyError, ValueError, RuntimeError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f"{ckpt['path']}: incompatible FEN weights ({first})") from None
    return FenPolicy(nets.eval(), period), ckpt

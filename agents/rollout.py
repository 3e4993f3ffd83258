"""Rollout collection: ``t_len`` steps of a vector env under the current policy.

Shared by the trainer's in-process collection and by the Ray rollout workers
(``agents/ray_workers.py``), so both fill the same buffer the same way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from pymunk_fair.vector import OBS_KEYS

from .modeling import flat_agents_to_torch
from .networks import ActorCritic

__all__ = ["RolloutBuffer", "collect_rollout", "concat_buffers"]


@dataclass
class RolloutBuffer:
    """One rollout of ``T`` steps from ``B`` envs with ``N`` agents each (numpy arrays).

    obs: observation arrays ``(T, B, N, ...)`` (the observation each action was taken on);
    act (int64), logp, val (denormalised value), rew (float32): ``(T, B, N)``; active, fin:
    ``(T, B, N)`` bool (the agent acted / finished at that step); end: ``(T, B)`` bool (the
    episode ended at that step); boot: ``(T, B, N)`` float32, the value of the last observation
    of an episode cut by the time limit (0 elsewhere); last_value: ``(B, N)`` value of the
    observation after the last step; metrics: ``episode_metrics`` of the episodes that ended.
    A recurrent policy's buffer also has state: ``(T, B, N, 2, hidden)`` float32, each agent's
    state before the step (zero at an episode's first step), and final_state: ``(B, N, 2,
    hidden)``, the state after the last step (where the next rollout continues); both are None
    for a feed-forward policy.
    """

    obs: dict[str, np.ndarray]
    act: np.ndarray
    logp: np.ndarray
    val: np.ndarray
    rew: np.ndarray
    active: np.ndarray
    fin: np.ndarray
    end: np.ndarray
    boot: np.ndarray
    last_value: np.ndarray
    metrics: list[dict[str, float]] = field(default_factory=list)
    state: np.ndarray | None = None
    final_state: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(T, B, N)``."""
        return self.act.shape

    @classmethod
    def zeros(cls, obs: dict[str, np.ndarray], t_len: int) -> RolloutBuffer:
        """A zeroed buffer for ``t_len`` steps of the ``(B, N, ...)`` observations ``obs``."""
        b, n = next(iter(obs.values())).shape[:2]

        def steps(dtype: type) -> np.ndarray:
            return np.zeros((t_len, b, n), dtype=dtype)

        return cls(
            obs={k: np.zeros((t_len, *v.shape), dtype=v.dtype) for k, v in obs.items()},
            act=steps(np.int64), logp=steps(np.float32), val=steps(np.float32),
            rew=steps(np.float32), active=steps(bool), fin=steps(bool),
            end=np.zeros((t_len, b), dtype=bool), boot=steps(np.float32),
            last_value=np.zeros((b, n), dtype=np.float32),
        )


def collect_rollout(
    model: ActorCritic,
    envs: Any,
    obs: dict[str, np.ndarray],
    t_len: int,
    denormalise: Callable[[np.ndarray], np.ndarray],
    device: torch.device | str = "cpu",
    generator: torch.Generator | None = None,
    state: np.ndarray | None = None,
) -> tuple[RolloutBuffer, dict[str, np.ndarray]]:
    """Step ``envs`` (``make_vector_env``'s interface) ``t_len`` times from ``obs``.

    Actions are sampled from ``model``'s policy: from torch's global RNG when ``generator`` is
    None (what the in-process trainer does), else from ``generator``. ``denormalise`` maps the
    critic's output to value units (the trainer's value normaliser). Returns the buffer and
    the observations after the last step (where the next rollout continues). A recurrent
    policy continues from ``state`` ``(B, N, 2, hidden)`` (None: episodes that just began);
    the buffer's ``final_state`` is where the next rollout continues. An env that ends starts
    its next episode from a zero state.
    """
    buffer = RolloutBuffer.zeros(obs, t_len)
    b, n = buffer.end.shape[1], buffer.act.shape[2]
    buf_obs, buf_act, buf_logp, buf_val = buffer.obs, buffer.act, buffer.logp, buffer.val
    buf_rew, buf_active, buf_fin = buffer.rew, buffer.active, buffer.fin
    buf_end, buf_boot, metrics = buffer.end, buffer.boot, buffer.metrics
    recurrent = model.recurrent
    h: torch.Tensor | None = None  # a recurrent policy's state, (B * N, 2, hidden)
    if recurrent:
        h = (model.initial_state(b * n, device) if state is None
             else torch.from_numpy(state).reshape(b * n, *state.shape[2:]).to(device))
        buffer.state = np.zeros((t_len, b, n, *h.shape[1:]), dtype=np.float32)

    def values_of(o: dict[str, np.ndarray], rows_state: torch.Tensor | None) -> np.ndarray:
        flat = flat_agents_to_torch(o, device)
        if not recurrent:
            return denormalise(model.value(flat, team=n).cpu().numpy())
        return denormalise(model.step(flat, rows_state, team=n)[1].cpu().numpy())

    with torch.no_grad():
        for t in range(t_len):
            for k in OBS_KEYS:
                buf_obs[k][t] = obs[k]
            if h is not None:
                buffer.state[t] = h.view(b, n, *h.shape[1:]).cpu().numpy()
            logits, value, h = model.step(flat_agents_to_torch(obs, device), h, team=n)
            dist = torch.distributions.Categorical(logits=logits)
            if generator is None:
                action = dist.sample()
            else:  # what Categorical.sample does, from a generator of its own
                action = torch.multinomial(dist.probs, 1, True, generator=generator)[:, 0]
            buf_act[t] = action.view(b, n).cpu().numpy()
            buf_logp[t] = dist.log_prob(action).view(b, n).cpu().numpy()
            buf_val[t] = denormalise(value.view(b, n).cpu().numpy())
            res = envs.step(buf_act[t])
            buf_rew[t] = res.reward
            buf_active[t] = res.active
            buf_fin[t] = res.finished
            buf_end[t] = res.ended
            ended_idx = np.flatnonzero(res.ended)
            if res.truncated.any():
                ended_state = None
                if h is not None:  # the state after the episode's last step
                    ended_state = h.view(b, n, *h.shape[1:])[ended_idx].reshape(-1, *h.shape[1:])
                boot = values_of(res.final_obs, ended_state)  # (ended * N,)
                trunc_rows = res.truncated[ended_idx]
                buf_boot[t, ended_idx[trunc_rows]] = boot.reshape(len(ended_idx), n)[trunc_rows]
            if h is not None and len(ended_idx):  # their next episodes start afresh
                h = h.view(b, n, *h.shape[1:]).clone()
                h[torch.from_numpy(ended_idx).to(h.device)] = 0.0
                h = h.view(b * n, *h.shape[2:])
            metrics.extend(res.episode_metrics)
            obs = res.obs
        buffer.last_value = values_of(obs, h).reshape(b, n)
        if h is not None:
            buffer.final_state = h.view(b, n, *h.shape[1:]).cpu().numpy()
    return buffer, obs


def concat_buffers(parts: list[RolloutBuffer]) -> RolloutBuffer:
    """Buffers of disjoint env slices joined along the env axis, in the order given."""
    if len(parts) == 1:
        return parts[0]

    def cat(name: str, axis: int) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts], axis=axis)

    return RolloutBuffer(
        obs={k: np.concatenate([p.obs[k] for p in parts], axis=1) for k in parts[0].obs},
        act=cat("act", 1), logp=cat("logp", 1), val=cat("val", 1), rew=cat("rew", 1),
        active=cat("active", 1), fin=cat("fin", 1), end=cat("end", 1), boot=cat("boot", 1),
        last_value=cat("last_value", 0), metrics=[m for p in parts for m in p.metrics],
        state=None if parts[0].state is None else cat("state", 1),
        final_state=None if parts[0].final_state is None else cat("final_state", 0),
    )

"""The MAPPO model from a config, and observations as torch tensors: what the trainers, the
rollout and the evaluator share (no checkpoint loading here, so none of them imports
:mod:`agents.policy`, which dispatches to :mod:`agents.fen`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from pymunk_fair.observation import ego_size, node_size
from pymunk_fair.scenario import Scenario

from .config import TrainConfig
from .networks import ActorCritic

__all__ = ["build_model", "flat_agents_to_torch", "obs_to_torch"]


def build_model(scenario: Scenario, cfg: TrainConfig) -> ActorCritic:
    """An ActorCritic sized for ``scenario``'s observations (independent of the agent count)."""
    features = scenario.agents.groups is not None  # agent groups: physical parameters
    net = cfg.network.to_network_config(
        node_dim=node_size(features), ego_dim=ego_size(scenario.observation.ego_goals, features),
        n_actions=5,
    )
    return ActorCritic(net)


def obs_to_torch(obs: dict[str, Any], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Padded observation arrays (leading batch dim) as tensors; copies only across devices."""
    out = {}
    for key, value in obs.items():
        tensor = value if isinstance(value, torch.Tensor) else torch.from_numpy(np.asarray(value))
        out[key] = tensor.to(device)
    return out


def flat_agents_to_torch(
    obs: dict[str, np.ndarray], device: torch.device | str = "cpu"
) -> dict[str, torch.Tensor]:
    """Stacked vector-env observations ``(B, N, ...)`` as one batch ``(B*N, ...)`` of tensors."""
    return obs_to_torch({k: v.reshape(-1, *v.shape[2:]) for k, v in obs.items()}, device)

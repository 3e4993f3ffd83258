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

__all__ = ["build_model", "flat_agents_to_torch", "obs_to_torch", "trim_padding"]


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


def trim_padding(obs: dict[str, Any]) -> dict[str, Any]:
    """The padded observation batch ``(S, ...)`` cut to the nodes and edges some row uses.

    Without ``observation.max_nodes`` the env pads every graph to all entities (M = E nodes,
    N x (E - 1) edges), so with N agents a step's edge arrays grow as N^2 per agent while the
    graphs within the sensing radius stay small: at 200 agents each graph has 80,400 edge
    slots and a few dozen edges. Node and edge slots past the last one any row's mask marks
    are cut (views, no copy); the network computes only over masked nodes and edges, so its
    outputs are the same (``tests/test_max_nodes.py`` holds the logits to equality). A batch without ``node_mask`` /
    ``edge_mask`` is returned as it is.
    """
    if "node_mask" not in obs or "edge_mask" not in obs:
        return obs
    out = dict(obs)
    nodes_used = _used_prefix(obs["node_mask"])
    edges_used = _used_prefix(obs["edge_mask"])
    out["nodes"] = obs["nodes"][:, :nodes_used]
    out["node_mask"] = obs["node_mask"][:, :nodes_used]
    out["edge_index"] = obs["edge_index"][:, :, :edges_used]
    out["edge_attr"] = obs["edge_attr"][:, :edges_used]
    out["edge_mask"] = obs["edge_mask"][:, :edges_used]
    return out


def _used_prefix(mask: Any) -> int:
    """1 + the last column of ``mask`` (S, K) that any row marks (at least 1: node 0)."""
    used = np.flatnonzero(np.asarray(mask).any(axis=0))
    return max(int(used[-1]) + 1 if used.size else 0, 1)


def flat_agents_to_torch(
    obs: dict[str, np.ndarray], device: torch.device | str = "cpu"
) -> dict[str, torch.Tensor]:
    """Stacked vector-env observations ``(B, N, ...)`` as one batch ``(B*N, ...)`` of tensors."""
    return obs_to_torch({k: v.reshape(-1, *v.shape[2:]) for k, v in obs.items()}, device)

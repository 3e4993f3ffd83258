"""Building the model for a scenario, feeding it env observations, loading trained policies."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from pymunk_fair.observation import ego_size, node_size
from pymunk_fair.scenario import Scenario

from .checkpoint import CheckpointError, checkpoint_scenario, load_checkpoint
from .modeling import obs_to_torch, trim_padding
from .networks import ActorCritic, NetworkConfig

__all__ = ["Policy", "TrainedPolicy", "check_network", "check_policy_fits", "load_policy",
           "stack_observations"]


class Policy(Protocol):
    """A deployed policy as :func:`agents.evaluate.evaluate_policy` drives it: episodes of
    ``num_envs`` envs with ``n_agents`` agents each begin together; then one :meth:`act` per
    env step with every agent of every env, env-major (``S = num_envs x n_agents`` rows).
    Implemented by :class:`TrainedPolicy` (MAPPO) and :class:`agents.fen.FenPolicy`. Train or
    eval mode of the networks behind it is the caller's business."""

    @property
    def recurrent(self) -> bool:
        """Whether the policy keeps a state per agent between :meth:`act` calls."""
        ...

    def begin_episodes(self, num_envs: int, n_agents: int) -> None:
        """New episodes start in every env: forget what earlier steps left."""
        ...

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions ``(S,)`` int64 for padded observation arrays ``(S, ...)``; advances one step."""
        ...


def stack_observations(observations: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """A PettingZoo env's dict observations ``{agent: {key: array}}`` (at least one agent) as
    padded arrays ``(S, ...)``, rows in the dict's agent order; ValueError for observations
    that are not dicts (another ``observation.mode``)."""
    first = next(iter(observations.values()))
    if not isinstance(first, dict):
        raise ValueError("the graph policy needs dict observations (observation.mode: dict)")
    return {k: np.stack([o[k] for o in observations.values()]) for k in first}


class TrainedPolicy:
    """A checkpoint's actor as a callable: ``policy(obs_dict) -> {agent: action}`` (greedy).

    ``obs_dict`` is the PettingZoo env's observation dict (dict mode); one forward pass for all
    agents. ``deterministic=False`` samples from the policy instead. A recurrent policy
    (``network.recurrent``) keeps each agent's state between calls: call
    :meth:`begin_episodes` when an episode starts. Also a :class:`Policy` for batched
    evaluation (:meth:`act`); runs on the device of ``model``'s weights.
    """

    def __init__(self, model: ActorCritic, deterministic: bool = True, seed: int = 0) -> None:
        self.model = model.eval()
        self.deterministic = deterministic
        self.generator = torch.Generator().manual_seed(seed)
        self.device = next(model.parameters()).device
        self.states: dict[str, torch.Tensor] = {}
        """A recurrent policy's state of each agent seen since :meth:`begin_episodes`."""
        self.team: int | None = None
        """Agents per env of the batch :meth:`act` is given (from :meth:`begin_episodes`)."""
        self.batch_state: torch.Tensor | None = None
        """A recurrent policy's state of every row :meth:`act` is given, ``(S, 2, hidden)``."""

    @property
    def recurrent(self) -> bool:
        return self.model.recurrent

    def begin_episodes(self, num_envs: int = 1, n_agents: int | None = None) -> None:
        """A new episode starts: a recurrent policy forgets every agent's state (call it at
        each ``env.reset``; the package's video and trajectory recorders do). A feed-forward
        policy has no state, so this changes nothing for it."""
        self.states = {}
        self.team = n_agents
        self.batch_state = None

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions ``(S,)`` for every agent of the envs of :meth:`begin_episodes`, env-major;
        a recurrent policy's state runs on from the last call (zero after
        :meth:`begin_episodes`)."""
        t_obs = obs_to_torch(trim_padding(obs), self.device)
        if self.model.recurrent:
            state = self.batch_state
            if state is None:
                state = self.model.initial_state(t_obs["ego"].shape[0], self.device)
            logits, _, self.batch_state = self.model.step(t_obs, state, team=self.team)
        else:
            logits = self.model.logits(t_obs)
        return self._choose(logits)

    def _choose(self, logits: torch.Tensor) -> np.ndarray:
        if self.deterministic:
            return logits.argmax(-1).cpu().numpy()
        probs = torch.softmax(logits, -1)
        return torch.multinomial(probs.cpu(), 1, generator=self.generator)[:, 0].numpy()

    @torch.no_grad()
    def act_arrays(self, obs: dict[str, np.ndarray],
                   names: list[str] | None = None) -> np.ndarray:
        """Actions for a batch of padded observations ``(S, ...)`` -> ``(S,)`` int64.

        A recurrent policy keeps a state per row: ``names`` (length S) says whose rows they
        are (an agent not seen since :meth:`begin_episodes` starts from a zero state); it is
        required for a recurrent policy.
        """
        t_obs = obs_to_torch(trim_padding(obs), self.device)
        if self.model.recurrent:
            if names is None or len(names) != t_obs["ego"].shape[0]:
                raise ValueError("TrainedPolicy.act_arrays: a recurrent policy needs the name "
                                 "of every row's agent (names=...)")
            zero = self.model.initial_state(1, self.device)[0]
            state = torch.stack([self.states.get(a, zero) for a in names])
            logits, _, state = self.model.step(t_obs, state, team=len(names))  # one env
            self.states.update(zip(names, state, strict=True))
        else:
            logits = self.model.logits(t_obs)
        return self._choose(logits)

    def __call__(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
        names = list(observations)
        if not names:
            return {}
        actions = self.act_arrays(stack_observations(observations), names)
        return {a: int(actions[i]) for i, a in enumerate(names)}


def load_policy(path: str | Path, deterministic: bool = True) -> tuple[Policy, dict]:
    """Load a checkpoint as a greedy policy; returns (policy, checkpoint payload).

    A MAPPO checkpoint gives a :class:`TrainedPolicy`; a FEN checkpoint (``algorithm: fen``)
    gives an :class:`agents.fen.FenPolicy`. Both map a PettingZoo observation dict to actions
    and are a :class:`Policy` for :func:`agents.evaluate.evaluate_policy`.

    Before anything is built, the recorded scenario is validated like a scenario file and the
    recorded network is checked (:func:`check_network`): known fields within limits, and
    weights whose names and shapes are exactly those the network has. A CheckpointError (one
    line naming the file and the field) says what is wrong.
    """
    ckpt = load_checkpoint(path)
    algorithm = ckpt.get("algorithm", "mappo")
    if algorithm not in ("mappo", "fen"):
        raise CheckpointError(
            f"{ckpt['path']}: algorithm {str(algorithm)[:40]!r}, expected mappo or fen")
    checkpoint_scenario(ckpt)
    check_network(ckpt)
    if algorithm == "fen":
        from .fen import load_fen_policy

        return load_fen_policy(ckpt["path"])
    try:
        model = ActorCritic(NetworkConfig(**ckpt["network"]))
        model.load_state_dict(ckpt["model"])
    except (TypeError, RuntimeError, ValueError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f"{ckpt['path']}: incompatible weights ({first})") from None
    return TrainedPolicy(model, deterministic=deterministic), ckpt


#: Bounds of a recorded network's sizes: far above any network trained here (the recipe's
#: widths are 16 and 64), low enough that the shape check below stays cheap.
NETWORK_LIMITS: dict[str, tuple[int, int]] = {
    "node_dim": (1, 1024), "ego_dim": (1, 4096), "n_actions": (1, 64), "embed_dim": (1, 1024),
    "heads": (1, 64), "attention_layers": (0, 32), "hidden": (1, 4096),
}
_FEN_LIMITS: dict[str, tuple[int, int]] = {"k": (1, 64), "discriminator_hidden": (1, 4096)}
_NETWORK_CHOICES: dict[str, tuple] = {
    "share_encoder": (True, False), "recurrent": (True, False), "critic": ("ego", "team")}


def _network_config(path: Any, field: str, data: Any) -> NetworkConfig:
    """A recorded :class:`NetworkConfig` checked field by field (CheckpointError naming it)."""
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: field {field!r} is a {type(data).__name__}; expected a "
                              "mapping")
    known = set(NetworkConfig.__dataclass_fields__)
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise CheckpointError(f"{path}: incompatible weights ({field}.{unknown[0][:40]} is not "
                              f"a field of the network; expected {', '.join(sorted(known))})")
    for key, (lo, hi) in NETWORK_LIMITS.items():
        if key in data:
            value = data[key]
            if type(value) is not int or not lo <= value <= hi:
                raise CheckpointError(f"{path}: field '{field}.{key}' is {repr(value)[:40]}; "
                                      f"expected an integer in {lo}..{hi}")
    for key, allowed in _NETWORK_CHOICES.items():
        if key in data and not any(data[key] is a or (type(a) is str and data[key] == a)
                                   for a in allowed):
            raise CheckpointError(f"{path}: field '{field}.{key}' is {repr(data[key])[:40]}; "
                                  f"expected one of {', '.join(map(str, allowed))}")
    return NetworkConfig(**data)


def check_network(payload: dict[str, Any]) -> None:
    """Refuse a checkpoint whose recorded network is out of bounds or does not match its
    weights, before any network is built: the network is laid out on torch's ``meta`` device
    (shapes only, no memory), and its weight names and shapes must equal the file's. So a
    network of width 8,000 recorded beside small weights costs nothing to refuse."""
    path = payload.get("path", "checkpoint")
    network = payload["network"]
    if payload.get("algorithm", "mappo") == "fen":
        for key, (lo, hi) in _FEN_LIMITS.items():
            value = network.get(key)
            if type(value) is not int or not lo <= value <= hi:
                raise CheckpointError(f"{path}: field 'network.{key}' is {repr(value)[:40]}; "
                                      f"expected an integer in {lo}..{hi}")
        sub = _network_config(path, "network.subpolicy", network.get("subpolicy"))
        extra = sorted(set(network) - {"subpolicy", *_FEN_LIMITS})
        if extra:
            raise CheckpointError(f"{path}: field 'network.{str(extra[0])[:40]}' is not a "
                                  "field of the FEN networks")
        from .fen import FenNetworks

        def build() -> torch.nn.Module:
            return FenNetworks(sub, network["k"], network["discriminator_hidden"])
    else:
        cfg = _network_config(path, "network", network)

        def build() -> torch.nn.Module:
            return ActorCritic(cfg)
    try:
        with torch.device("meta"):
            expected = {k: tuple(v.shape) for k, v in build().state_dict().items()}
    except (TypeError, ValueError, RuntimeError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:120]
        raise CheckpointError(f"{path}: field 'network' describes no network ({first})") from None
    weights = payload["model"]
    missing = [k for k in expected if k not in weights]
    if missing:
        raise CheckpointError(f"{path}: incompatible weights (weight {missing[0][:80]!r} of "
                              "the recorded network is missing from 'model')")
    extra = [k for k in weights if k not in expected]
    if extra:
        raise CheckpointError(f"{path}: incompatible weights (weight {extra[0][:80]!r} in "
                              "'model' is not part of the recorded network)")
    for key, shape in expected.items():
        got = tuple(weights[key].shape)
        if got != shape:
            raise CheckpointError(f"{path}: incompatible weights (weight {key[:80]!r} has shape "
                                  f"{got}; the recorded network needs {shape})")


def check_policy_fits(payload: dict[str, Any], scenario: Scenario) -> None:
    """Refuse, in one line saying what differs, a checkpoint whose network cannot read
    ``scenario``'s observations or act in its action space.

    The graph policy reads dict observations with ``node_size`` features per node and an ego
    vector sized by ``observation.ego_goals`` (both with the agents' physical parameters when
    the scenario has ``agents.groups``), and picks one of 5 discrete actions; the agent count
    and arena may differ freely (the policy is shared and the graph has any size).
    """
    path = payload.get("path", "checkpoint")
    network = payload.get("network", {})
    net = network.get("subpolicy", network) if isinstance(network, dict) else {}
    features = scenario.agents.groups is not None
    want_node = node_size(features)
    if net.get("node_dim") is not None and net["node_dim"] != want_node:
        if net["node_dim"] == node_size(not features):
            had = "with" if not features else "without"
            has = "has" if features else "has no"
            raise CheckpointError(
                f"{path}: trained {had} agent groups ({net['node_dim']} features per graph "
                f"node); scenario {scenario.name} {has} agents.groups ({want_node}); evaluate "
                f"on a scenario that {'has' if not features else 'has no'} agents.groups")
        raise CheckpointError(f"{path}: trained with {net['node_dim']} features per graph node; "
                              f"this version's observations have {want_node}")
    want_ego = ego_size(scenario.observation.ego_goals, features)
    if net.get("ego_dim") is not None and net["ego_dim"] != want_ego:
        per_goal = ego_size(2) - ego_size(1)
        goals, rest = divmod(net["ego_dim"] - ego_size(0, features), per_goal)
        trained = f" (observation.ego_goals {goals})" if rest == 0 and goals > 0 else ""
        raise CheckpointError(
            f"{path}: trained with an ego vector of {net['ego_dim']}{trained}; scenario "
            f"{scenario.name} has observation.ego_goals {scenario.observation.ego_goals} "
            f"(ego vector of {want_ego}); evaluate on a scenario with the same ego_goals")
    if scenario.observation.mode != "dict":
        raise CheckpointError(f"{path}: the graph policy reads dict observations; scenario "
                              f"{scenario.name} has observation.mode {scenario.observation.mode}")
    if scenario.agents.action != "discrete":
        raise CheckpointError(f"{path}: the policy picks discrete actions; scenario "
                              f"{scenario.name} has agents.action {scenario.agents.action}")

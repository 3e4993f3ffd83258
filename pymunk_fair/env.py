"""The PettingZoo environment: N agents covering goals (or forming a shape) fairly.

``parallel_env(scenario, **overrides)`` gives a :class:`pettingzoo.ParallelEnv`; ``env(...)``
the AEC version. One ``numpy.random.Generator`` per env, seeded by ``reset(seed=...)``, drives
every random choice, and the pymunk space is single-threaded: the same seed and actions give
bit-identical trajectories.

Per step (paper eq. 4), for an agent i that had not finished before the step::

    r_i = -scale * dist(i, assigned goal) + R_fair + rho_i * R_goal - kappa_i * C

A finished agent is frozen where it finished, its only legal action is no-op and it earns 0.
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from .core import DIRECTIONS, N_ACTIONS, Core, CoreField
from .observation import GraphSizes, ObservationBatch, ego_size, node_size
from .scenario import Scenario, load_scenario

__all__ = [
    "FairNavEnv", "env", "parallel_env", "dict_observation_space", "FORMATION_INFO_KEYS", "INFO_KEYS",
    "TRACKING_INFO_KEYS",
]

#: Keys every agent's info dict carries at reset and at every step (numeric values only).
INFO_KEYS = (
    "finished",
    "assigned_goal",
    "held_goal",
    "path_length",
    "arrival_step",
    "collisions",
    "episode_step",
    "fairness",
    "success_rate",
    "time_fraction",
    "total_distance",
    "collisions_total",
    "jain_index",
    "gini",
    "path_length_max",
    "path_length_min",
    "fairness_time",
    "fairness_energy",
    "energy_total",
    "fairness_jain",
    "fairness_gini",
    "fairness_maxmin",
)

#: Keys formation scenarios add to every info dict (and to the episode metrics), at reset and
#: at every step; navigation scenarios do not have them. See docs/formations.md.
FORMATION_INFO_KEYS = (
    "shape_success", "shape_time_fraction",
    "first_pass_distance", "first_pass_time_fraction", "first_pass_fairness",
)


#: Keys scenarios with moving targets (``formation.landmark_motion``, ``goals.motion``) add to
#: every info dict and to the episode metrics: the tracking error, mean over the episode's
#: states so far and at the current step. See docs/formations.md.
TRACKING_INFO_KEYS = ("tracking_error", "tracking_error_final")


def dict_observation_space(scenario: Scenario, sizes: GraphSizes) -> spaces.Dict:
    """One agent's dict observation space (``observation.mode: dict``) for ``scenario`` with
    padded graph sizes ``sizes``: float32 ``ego``, ``nodes``, ``edge_attr``, int64
    ``edge_index``, int8 ``node_mask``, ``edge_mask`` and, for discrete actions,
    ``action_mask``; with ``agents.groups`` the ego vector and every node have the agents'
    physical parameters too. The PettingZoo env's spaces and the Gymnasium vector env's
    (:mod:`pymunk_fair.gym_vector`) are both built here."""
    features = scenario.agents.groups is not None  # the agents' physical parameters
    ego = ego_size(scenario.observation.ego_goals, features)
    m, emax = sizes.max_nodes, sizes.max_edges
    parts: dict[str, gymnasium.Space] = {
        "ego": spaces.Box(-np.inf, np.inf, (ego,), np.float32),
        "nodes": spaces.Box(-np.inf, np.inf, (m, node_size(features)), np.float32),
        "node_mask": spaces.MultiBinary(m),
        "edge_index": spaces.Box(0, max(m - 1, 0), (2, emax), np.int64),
        "edge_attr": spaces.Box(0.0, np.float32(scenario.observation.sensing_radius), (emax, 1),
                                np.float32),
        "edge_mask": spaces.MultiBinary(emax),
    }
    if scenario.agents.action == "discrete":
        parts["action_mask"] = spaces.MultiBinary(N_ACTIONS)
    return spaces.Dict(parts)


class FairNavEnv(ParallelEnv):
    """Fair multi-agent navigation / formation on a pymunk world (PettingZoo ParallelEnv).

    Parameters
    ----------
    scenario : bundled name (``"nav3"``), YAML path, or a :class:`Scenario`.
    render_mode : ``None``, ``"rgb_array"`` or ``"human"``.
    **overrides : scenario overrides, e.g. ``reward__assignment="optimal"``.

    Copying and pickling: ``pickle``, cloudpickle, ``copy.copy`` and ``copy.deepcopy`` work at
    any point (new, reset, mid-episode, ended). A copy carries the scenario as plain data, the
    render mode, the random generator's state and the current episode, as the generator's
    state when the episode was reset plus the forces of its steps; the copy rebuilds its pymunk
    world by replaying that episode, so for the same actions it gives bit for bit the same
    observations, rewards, flags and infos as the original, and the same random stream at
    later resets. (Replay, not a snapshot of the bodies: a pymunk space restored from a
    snapshot, pymunk's own pickling included, does not continue bit for bit while bodies touch.)
    The renderer, its window and pygame surfaces are not copied: a copy that renders opens its
    own, with the original's agent trails. Copies of a reset env share its random stream
    (reseed the ones that must differ); copies of a new env draw their own fresh entropy at
    their first unseeded reset. Attributes set on the env from outside are not copied.
    """

    metadata = {
        "name": "pymunk_fair_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario = "nav3",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        self.scenario = load_scenario(scenario, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r}: expected one of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        sc = self.scenario
        # The state and the step: a core of one world (the vector env's core has B of them).
        self._core = core = Core(sc, 1)
        self.n_agents = sc.n_agents
        self.n_targets = sc.n_goals
        self.is_formation = core.is_formation
        self.possible_agents = [f"agent_{i}" for i in range(self.n_agents)]
        self.agent_name_mapping = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.sizes = core.sizes
        self.world = core.worlds[0]
        self.continuous = sc.agents.action == "continuous"
        # Each agent's force of a unit action (one number for all without agent groups).
        self._forces = (core.force.tolist() if core.agent_groups
                        else [core.force] * self.n_agents)
        # Drawn from fresh entropy at the first unseeded reset, not here: copies of a new env
        # (SuperSuit's concat_vec_envs pickles one env N times) would otherwise share one stream.
        self._rng: np.random.Generator | None = None
        self._obs_spaces = {a: self._make_obs_space() for a in self.possible_agents}
        self._act_spaces = {a: self._make_action_space() for a in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, (self._state_size(),), np.float32)
        self._renderer = None
        self._ready = False
        # The current episode for copies (__getstate__): the generator's state when reset
        # began drawing and every step's forces; a copy's trails until it renders.
        self._episode_rng: dict[str, Any] | None = None
        self._episode_forces: list[np.ndarray] = []
        self._copied_trail: deque[np.ndarray] | None = None
        self._force_table = core.force_table  # row a: the force of discrete action a
        self._hit_threshold = core.hit_threshold
        self._live: set[str] = set()

    # ------------------------------------------------------------------------------ state
    # The episode's state lives in the core's arrays (row 0); these are views or values.
    path_length = CoreField(env0=True)
    finished = CoreField(env0=True)
    held = CoreField(env0=True)
    arrival_step = CoreField(env0=True)
    assigned = CoreField(env0=True)
    last_collisions = CoreField(env0=True)
    step_count = CoreField(env0=True, cast=int)
    collisions_total = CoreField(env0=True, cast=int)
    _n_finished = CoreField("n_finished", env0=True, cast=int)

    @property
    def layout(self):
        return self._core.layouts[0]

    @property
    def targets(self) -> np.ndarray:
        # The current ones (a turning ring's move at every step; others keep the layout's).
        return self._core.builder.targets[0]

    @property
    def landmarks(self) -> np.ndarray:
        # The current ones (a moving landmark's move at every step; others keep the layout's).
        if self._core._landmark_motion is not None:
            return self._core.landmarks_now[0]
        return self._core.layouts[0].landmarks

    @property
    def appeared(self) -> np.ndarray:
        """Which targets are there now (G,) bool: all of them, except with ``goals.appear``
        the goals whose step has not come yet (not observed, not assigned, not drawn)."""
        hidden = self._core.builder.hidden
        if hidden is None:
            return np.ones(self.n_targets, dtype=bool)
        return ~hidden[0]

    def tracking_series(self) -> np.ndarray:
        """The tracking error of every state of the episode so far, (steps + 1,) float64
        (the reset's first); scenarios with moving targets only (docs/formations.md)."""
        if not self._core.tracking:
            raise ValueError("tracking_series: the scenario's targets do not move (set "
                             "formation.landmark_motion or goals.motion)")
        return np.array(self._core.tracking_series[0], dtype=np.float64)

    @property
    def fixed_assignment(self) -> np.ndarray | None:
        """The episode's fixed map (N,): RA's random one, or with `reward.assignment_timing:
        reset` the map of the reset; None when the assignment is recomputed every step."""
        reward = self.scenario.reward
        if reward.assignment != "random" and reward.assignment_timing != "reset":
            return None
        return self._core.fixed_assignment[0]

    @property
    def shape_test(self):
        return self._core.shape_tests[0]

    shape_ok = CoreField(env0=True)
    shape_since = CoreField(env0=True, cast=int)

    # ------------------------------------------------------------------------------ spaces
    def _make_obs_space(self) -> gymnasium.Space:
        if self.scenario.observation.mode == "flat":
            return spaces.Box(-np.inf, np.inf, (self.flat_size,), np.float32)
        return dict_observation_space(self.scenario, self.sizes)

    def _make_action_space(self) -> gymnasium.Space:
        if self.continuous:
            return spaces.Box(-1.0, 1.0, (2,), np.float32)
        return spaces.Discrete(N_ACTIONS)

    @property
    def flat_size(self) -> int:
        """Length of the flat observation: ego + (M-1) neighbour nodes x 11 (15 with agent
        groups) + (M-1) mask."""
        m = self.sizes.max_nodes
        features = self._core.agent_groups
        return (ego_size(self.scenario.observation.ego_goals, features)
                + (m - 1) * (node_size(features) + 1))

    def observation_space(self, agent: str) -> gymnasium.Space:
        # Built once in __init__: the same object every call, as PettingZoo expects.
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.Space:
        return self._act_spaces[agent]

    def _state_size(self) -> int:
        n, g, o, w = self.n_agents, self.n_targets, self.scenario.n_obstacles, self.scenario.n_walls
        lm = self.sizes.n_goal_nodes if self.is_formation else 0
        return 5 * n + 3 * g + 2 * lm + 4 * o + 5 * w + 1

    # ------------------------------------------------------------------------------ reset
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        rng = self._rng
        self._episode_rng = rng.bit_generator.state
        self._episode_forces = []
        self._copied_trail = None
        self._core.reset_env(0, rng)
        self.agents = list(self.possible_agents)
        self._live = set(self.agents)
        self._ready = True
        self._step_fairness: float | None = None
        self._observe()
        if self._renderer is not None:
            self._renderer.reset(self)
        return self._obs_dict(self.agents), self._info_dict(self.agents)

    # ------------------------------------------------------------------------------ actions
    def _parse_actions(self, actions: Mapping[str, Any]) -> np.ndarray:
        """Validate every action first (the env is untouched on error); return forces (N, 2)."""
        if type(actions) is not dict and not isinstance(actions, Mapping):  # dict: no ABC check
            raise ValueError(f"actions: expected a dict agent -> action, got {type(actions).__name__}")
        live = self._live
        if not actions.keys() <= live:  # a set comparison in C; the loop finds the culprit
            # An action for an agent already removed (episode.remove_finished) is ignored like
            # a finished agent's: wrappers with fixed agent groups (TorchRL) keep sending one.
            mapping = self.agent_name_mapping
            for name in actions:
                if name not in live and name not in mapping:
                    raise ValueError(
                        f"actions: {name!r} is not an agent of this env (live: {sorted(live)})"
                    )
        finished = self.finished.tolist()
        mapping = self.agent_name_mapping
        if self.continuous:
            forces = np.zeros((self.n_agents, 2))
            for name in self.agents:
                i = mapping[name]
                if name not in actions:
                    if finished[i]:
                        continue
                    raise ValueError(f"actions: no action for live agent {name!r}")
                direction = self._parse_one(name, actions[name])
                if not finished[i]:  # a finished agent's valid action is a no-op
                    forces[i] = direction * self._forces[i]
            return forces
        # Discrete: collect action indices, then one table lookup (row 0, no-op, is zero).
        index = [0] * self.n_agents
        for name in self.agents:
            i = mapping[name]
            if name not in actions:
                if finished[i]:
                    continue
                raise ValueError(f"actions: no action for live agent {name!r}")
            action = actions[name]
            kind = type(action)
            # Fast path for the usual types (bool is its own type, so it is not caught here).
            if (kind is int or kind is np.int64) and 0 <= action < N_ACTIONS:
                a = int(action)
            else:
                a = self._parse_discrete(name, action)
            if not finished[i]:  # a finished agent's valid action is a no-op
                index[i] = a
        if self._core.agent_groups:  # row [i, a]: agent i's force of action a
            return self._force_table[self._core._agent_index, index]
        return self._force_table.take(index, axis=0)

    def _parse_one(self, name: str, action: Any) -> np.ndarray:
        """Validate one action; returns its direction (discrete) or clipped value (continuous)."""
        if not self.continuous:
            return DIRECTIONS[self._parse_discrete(name, action)]
        try:
            arr = np.asarray(action)
        except Exception:  # noqa: BLE001 - anything unconvertible is a type error here
            raise ValueError(f"action of {name}: {action!r} is not an array") from None
        if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
            raise ValueError(f"action of {name}: {action!r} has dtype {arr.dtype}, expected float")
        if arr.shape != (2,):
            raise ValueError(f"action of {name}: shape {arr.shape}, expected (2,)")
        arr = arr.astype(np.float64)
        if not np.isfinite(arr).all():
            raise ValueError(f"action of {name}: {arr.tolist()} is not finite")
        if (np.abs(arr) > 1.0 + 1e-6).any():
            raise ValueError(f"action of {name}: {arr.tolist()} is outside [-1, 1]")
        return np.clip(arr, -1.0, 1.0)

    def _parse_discrete(self, name: str, action: Any) -> int:
        """Validate one discrete action; returns its index 0..4."""
        if isinstance(action, (bool, np.bool_)):
            raise ValueError(f"action of {name}: {action!r} is a bool, expected an int in 0..4")
        if isinstance(action, np.ndarray):
            if action.shape != ():
                raise ValueError(f"action of {name}: shape {action.shape}, expected a scalar int")
            action = action[()]
        if isinstance(action, (float, np.floating)):
            raise ValueError(f"action of {name}: {action!r} is a float, expected an int in 0..4")
        if not isinstance(action, (int, np.integer)):
            raise ValueError(
                f"action of {name}: {action!r} ({type(action).__name__}) is not an int in 0..4"
            )
        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action of {name}: {a} is out of range 0..{N_ACTIONS - 1}")
        return a

    # ------------------------------------------------------------------------------ step
    def step(self, actions: Mapping[str, Any]):
        """Advance one step. Returns (observations, rewards, terminations, truncations, infos)."""
        if not self._ready or not self.agents:
            raise RuntimeError("step() called before reset() or after the episode ended")
        out = self._advance(self._parse_actions(actions))
        if self._renderer is not None:
            self._renderer.after_step(self)
        elif self._copied_trail is not None:
            self._copied_trail.append(self.world.agent_pos.copy())
        if self.render_mode == "human":
            self.render()
        return out

    def _advance(self, forces: np.ndarray):
        """The step with validated ``forces`` (N, 2), without rendering; recorded for copies."""
        self._episode_forces.append(forces)
        core = self._core
        acting = list(self.agents)
        out = core.step(forces[None])
        self._step_fairness = float(core.fairness[0])
        newly_list = out.newly[0].tolist()
        all_done = bool(out.all_done[0])
        time_up = bool(out.time_up[0])
        self._observe()
        obs = self._obs_dict(acting)
        infos = self._info_dict(acting, fairness=self._step_fairness)
        mapping = self.agent_name_mapping
        reward_list = out.reward[0].tolist()
        remove = self.scenario.episode.remove_finished
        rewards = {}
        terminations = {}
        truncations = {}
        for a in acting:
            i = mapping[a]
            rewards[a] = reward_list[i]
            terminated = all_done or (remove and newly_list[i])
            terminations[a] = terminated
            truncations[a] = time_up and not terminated
        self.agents = [a for a in acting if not (terminations[a] or truncations[a])]
        if len(self.agents) != len(acting):
            self._live = set(self.agents)
        return obs, rewards, terminations, truncations, infos

    # ------------------------------------------------------------------------------ outputs
    def _observe(self) -> None:
        """Observations of the current state (the core's distances are up to date: they are
        refreshed after every physics step and at reset)."""
        self.obs_batch: ObservationBatch = self._core.observe(rngs=(self._rng,)).row(0)
        self.action_masks = self._core.action_masks()[0]

    def _obs_dict(self, names: list[str]) -> dict[str, Any]:
        b = self.obs_batch
        mapping = self.agent_name_mapping
        if self.scenario.observation.mode == "flat":
            n = self.n_agents
            flat = np.concatenate(
                [b.ego, b.nodes[:, 1:].reshape(n, -1), b.node_mask[:, 1:].astype(np.float32)],
                axis=1,
            )
            return {a: flat[mapping[a]] for a in names}
        # Row views of this step's fresh arrays (nothing is shared with later steps); the
        # action masks are rows of one copy, independent of the infos' ones.
        ego, nodes, node_mask = b.ego, b.nodes, b.node_mask
        edge_index, edge_attr, edge_mask = b.edge_index, b.edge_attr, b.edge_mask
        masks = None if self.continuous else self.action_masks.copy()
        out: dict[str, Any] = {}
        for a in names:
            i = mapping[a]
            o = {
                "ego": ego[i],
                "nodes": nodes[i],
                "node_mask": node_mask[i],
                "edge_index": edge_index[i],
                "edge_attr": edge_attr[i],
                "edge_mask": edge_mask[i],
            }
            if masks is not None:
                o["action_mask"] = masks[i]
            out[a] = o
        return out

    def episode_metrics(self) -> dict[str, float]:
        """The paper's metrics (§4.2) for the episode so far; final at the episode's last step.

        fairness F on path lengths; success_rate S (fraction of agents finished on unique goals);
        time_fraction T (last arrival step / episode length, 1 if any agent has not arrived);
        total_distance D; collisions_total; Jain's index, Gini, max and min path length;
        every fairness measure ``reward.fairness`` can name: fairness_jain, fairness_gini and
        fairness_maxmin (min / max path length); cv is ``fairness``.
        Formations add S and T by shape test (:data:`FORMATION_INFO_KEYS`): shape_success, the
        fraction of agents whose current position passes the shape's success test, and
        shape_time_fraction, the first step s from which every agent passes at every step up
        to now, s / episode length (1 if some agent fails now). See docs/formations.md.
        """
        return self._metrics()

    def _metrics(self, fairness: float | None = None) -> dict[str, float]:
        """:meth:`episode_metrics`; ``fairness``: F of the current path lengths when the
        caller has it already (the step computes it for the reward)."""
        return self._core.metrics(0, fairness)

    def _info_dict(
        self, names: list[str], fairness: float | None = None
    ) -> dict[str, dict[str, Any]]:
        shared = self._metrics(fairness)
        # Python lists once instead of one numpy scalar access per agent and key.
        finished = self.finished.tolist()
        assigned = self.assigned.tolist()
        held = self.held.tolist()
        path_length = self.path_length.tolist()
        arrival = self.arrival_step.tolist()
        collisions = self.last_collisions.tolist()
        # Flat observations have no room for the mask, so it goes in the infos (one fresh copy,
        # a row per agent). Dict observations carry it already and the infos leave it out:
        # one place per mode (TorchRL's PettingZooWrapper fails when both have it).
        flat = self.scenario.observation.mode == "flat"
        masks = self.action_masks.copy() if flat and not self.continuous else None
        mapping = self.agent_name_mapping
        out = {}
        for a in names:
            i = mapping[a]
            info = {
                "finished": int(finished[i]),
                "assigned_goal": assigned[i],
                "held_goal": held[i],
                "path_length": path_length[i],
                "arrival_step": arrival[i],
                "collisions": collisions[i],
                **shared,
            }
            if masks is not None:
                info["action_mask"] = masks[i]
            out[a] = info
        return out

    def state(self) -> np.ndarray:
        """Global state: agents (pos, vel, finished), targets (pos, eta), landmarks, obstacles
        (pos, vel), walls (start, end, thickness), episode progress; float32 (see docs)."""
        w = self.world
        targets = self.targets
        appeared = self.appeared
        if not appeared.all():  # goals.appear: a goal not there yet is shown at (0, 0)
            targets = np.where(appeared[:, None], targets, 0.0)
        parts = [
            w.agent_pos.ravel(),
            w.agent_vel.ravel(),
            self.finished.astype(np.float64),
            targets.ravel(),
            self.obs_batch.eta,
        ]
        if self.is_formation:
            parts.append(self.landmarks.ravel())
        parts += [
            w.obstacle_pos.ravel(),
            w.obstacle_vel.ravel(),
            w.wall_starts.ravel(),
            w.wall_ends.ravel(),
            w.wall_thickness,
            [self.step_count / self.scenario.episode.length],
        ]
        return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts]).astype(
            np.float32
        )

    # ------------------------------------------------------------------------------ render
    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; nothing to draw")
            return None
        from .rendering import Renderer  # pygame is imported only when rendering is asked for

        if self._renderer is None:
            self._renderer = Renderer(self, mode=self.render_mode)
            if self._copied_trail is not None:  # a copy's first render: the original's trails
                self._renderer._trail.clear()
                self._renderer._trail.extend(self._copied_trail)
                self._copied_trail = None
        return self._renderer.render(self)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------------------ copies
    def __getstate__(self) -> dict[str, Any]:
        """Plain data for pickle and copy (see the class docstring): no pymunk or pygame."""
        state: dict[str, Any] = {
            "scenario": self.scenario.model_dump(mode="json"),
            "render_mode": self.render_mode,
            "rng": None if self._rng is None else self._rng.bit_generator.state,
            "episode": None,
        }
        if self._ready:
            forces = self._episode_forces
            trail = self._renderer._trail if self._renderer is not None else self._copied_trail
            w = self.world
            state["episode"] = {
                "rng": self._episode_rng,
                "forces": np.stack(forces) if forces else np.zeros((0, self.n_agents, 2)),
                "trail": None if trail is None else np.stack(trail),
                # What the replay must reproduce (checked by __setstate__).
                "step_count": self.step_count,
                "agent_pos": w.agent_pos.copy(),
                "agent_vel": w.agent_vel.copy(),
            }
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild from :meth:`__getstate__`'s data: a new world, the episode replayed."""
        FairNavEnv.__init__(
            self, Scenario.model_validate(state["scenario"]), render_mode=state["render_mode"]
        )
        episode = state["episode"]
        if episode is not None:
            self._rng = _generator(episode["rng"])
            FairNavEnv.reset(self)
            for forces in episode["forces"]:
                self._advance(forces)
            w = self.world
            if (
                self.step_count != episode["step_count"]
                or not np.array_equal(w.agent_pos, episode["agent_pos"])
                or not np.array_equal(w.agent_vel, episode["agent_vel"])
            ):
                warnings.warn(
                    "FairNavEnv copy: replaying the episode did not reproduce the original's "
                    "state (an env stepped outside env.step, or another pymunk build); the "
                    "copy continues from the replayed state",
                    RuntimeWarning,
                    stacklevel=2,
                )
            if episode["trail"] is not None:
                length = self.scenario.render.trail_length + 1
                self._copied_trail = deque(episode["trail"], maxlen=length)
        self._rng = None if state["rng"] is None else _generator(state["rng"])


def _generator(state: dict[str, Any]) -> np.random.Generator:
    """A numpy Generator in ``state`` (a ``bit_generator.state`` dict)."""
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def parallel_env(
    scenario: str | Scenario = "nav3", render_mode: str | None = None, **overrides: Any
) -> FairNavEnv:
    """A PettingZoo ParallelEnv for ``scenario`` (bundled name, YAML path or Scenario)."""
    return FairNavEnv(scenario, render_mode=render_mode, **overrides)


class _CheckedAEC(parallel_to_aec_wrapper):
    """PettingZoo's AEC conversion of :class:`FairNavEnv`, checking each action in the call
    that passes it: the conversion stores actions until the last agent of a cycle moves, so a
    bad one would otherwise surface on another agent's turn, after the others had moved."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if not (self.terminations.get(agent) or self.truncations.get(agent)):
            if agent not in self.env.agent_name_mapping:
                raise ValueError(f"step: {agent!r} is not an agent of this env")
            self.env._parse_one(agent, action)  # ValueError naming the agent; nothing changed
        super().step(action)


def env(scenario: str | Scenario = "nav3", render_mode: str | None = None, **overrides: Any):
    """The AEC (turn-based) PettingZoo env, wrapping :func:`parallel_env`. ``step(action)``
    refuses a bad action of the agent to move (ValueError) and leaves the env as it was."""
    par = parallel_env(scenario, render_mode=render_mode, **overrides)
    return OrderEnforcingWrapper(_CheckedAEC(par))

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

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from . import formation as formation_mod
from .assignment import fair_assignment, optimal_assignment, random_assignment
from .fairness import fairness_index, fairness_reward, gini, jain_index
from .geometry import closest_points_on_segments, pairwise_distances
from .observation import (
    NODE_DIM,
    GraphSizes,
    ObservationBatch,
    build_observations,
    ego_size,
)
from .placement import place
from .scenario import Scenario, load_scenario
from .world import World

__all__ = ["FairNavEnv", "env", "parallel_env", "INFO_KEYS", "N_ACTIONS"]

#: Discrete actions: 0 no-op, 1 +x, 2 -x, 3 +y, 4 -y.
N_ACTIONS = 5
_DIRECTIONS = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)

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
)


class FairNavEnv(ParallelEnv):
    """Fair multi-agent navigation / formation on a pymunk world (PettingZoo ParallelEnv).

    Parameters
    ----------
    scenario : bundled name (``"nav3"``), YAML path, or a :class:`Scenario`.
    render_mode : ``None``, ``"rgb_array"`` or ``"human"``.
    **overrides : scenario overrides, e.g. ``reward__assignment="optimal"``.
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
        self.n_agents = sc.n_agents
        self.n_targets = sc.n_goals
        self.is_formation = sc.formation is not None
        self.possible_agents = [f"agent_{i}" for i in range(self.n_agents)]
        self.agent_name_mapping = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        n_goal_nodes = (
            formation_mod.landmark_count(sc.formation) if self.is_formation else self.n_targets
        )
        self.sizes = GraphSizes(self.n_agents, n_goal_nodes, sc.n_obstacles, sc.n_walls)
        self.world = World(sc)
        self.continuous = sc.agents.action == "continuous"
        self._force = sc.world.force * sc.agents.mass
        self._rng = np.random.default_rng()
        self._obs_spaces = {a: self._make_obs_space() for a in self.possible_agents}
        self._act_spaces = {a: self._make_action_space() for a in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, (self._state_size(),), np.float32)
        self._renderer = None
        self._ready = False

    # ------------------------------------------------------------------------------ spaces
    def _make_obs_space(self) -> gymnasium.Space:
        sc = self.scenario
        ego = ego_size(sc.observation.ego_goals)
        m, emax = self.sizes.max_nodes, self.sizes.max_edges
        if sc.observation.mode == "flat":
            return spaces.Box(-np.inf, np.inf, (self.flat_size,), np.float32)
        parts: dict[str, gymnasium.Space] = {
            "ego": spaces.Box(-np.inf, np.inf, (ego,), np.float32),
            "nodes": spaces.Box(-np.inf, np.inf, (m, NODE_DIM), np.float32),
            "node_mask": spaces.MultiBinary(m),
            "edge_index": spaces.Box(0, max(m - 1, 0), (2, emax), np.int64),
            "edge_attr": spaces.Box(0.0, np.float32(sc.observation.sensing_radius), (emax, 1),
                                    np.float32),
            "edge_mask": spaces.MultiBinary(emax),
        }
        if not self.continuous:
            parts["action_mask"] = spaces.MultiBinary(N_ACTIONS)
        return spaces.Dict(parts)

    def _make_action_space(self) -> gymnasium.Space:
        if self.continuous:
            return spaces.Box(-1.0, 1.0, (2,), np.float32)
        return spaces.Discrete(N_ACTIONS)

    @property
    def flat_size(self) -> int:
        """Length of the flat observation: ego + (M-1) neighbour nodes x 11 + (M-1) mask."""
        m = self.sizes.max_nodes
        return ego_size(self.scenario.observation.ego_goals) + (m - 1) * (NODE_DIM + 1)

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
        sc = self.scenario
        rng = self._rng
        self.layout = place(sc, rng)
        self.world.build(self.layout, rng)
        self.targets = self.layout.targets
        self.landmarks = self.layout.landmarks
        n = self.n_agents
        self.step_count = 0
        self.path_length = np.zeros(n)
        self.finished = np.zeros(n, dtype=bool)
        self.held = np.full(n, -1, dtype=np.int64)
        self.arrival_step = np.full(n, -1, dtype=np.int64)
        self.collisions_total = 0
        self.last_collisions = np.zeros(n, dtype=np.int64)
        self.fixed_assignment = (
            random_assignment(n, self.n_targets, rng) if sc.reward.assignment == "random" else None
        )
        self.assigned = self._assign()
        self.agents = list(self.possible_agents)
        self._ready = True
        self._observe()
        if self._renderer is not None:
            self._renderer.reset(self)
        return self._obs_dict(self.agents), self._info_dict(self.agents)

    # ------------------------------------------------------------------------------ actions
    def _parse_actions(self, actions: Mapping[str, Any]) -> np.ndarray:
        """Validate every action first (the env is untouched on error); return forces (N, 2)."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions: expected a dict agent -> action, got {type(actions).__name__}")
        live = set(self.agents)
        for name in actions:
            if name not in live:
                raise ValueError(f"actions: {name!r} is not a live agent (live: {sorted(live)})")
        forces = np.zeros((self.n_agents, 2))
        for name in self.agents:
            i = self.agent_name_mapping[name]
            if name not in actions:
                if self.finished[i]:
                    continue
                raise ValueError(f"actions: no action for live agent {name!r}")
            direction = self._parse_one(name, actions[name])
            if not self.finished[i]:  # a finished agent's valid action is a no-op
                forces[i] = direction * self._force
        return forces

    def _parse_one(self, name: str, action: Any) -> np.ndarray:
        if self.continuous:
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
        return _DIRECTIONS[a]

    # ------------------------------------------------------------------------------ step
    def _free_targets(self) -> np.ndarray:
        free = np.ones(self.n_targets, dtype=bool)
        free[self.held[self.held >= 0]] = False
        return free

    def _assign(self) -> np.ndarray:
        """Target of every active agent under the scenario's assignment (-1 for finished ones)."""
        out = self.held.copy()
        active = np.flatnonzero(~self.finished)
        if active.size == 0:
            return out
        kind = self.scenario.reward.assignment
        if kind == "random":
            out[active] = self.fixed_assignment[active]
            return out
        free = np.flatnonzero(self._free_targets())
        cost = pairwise_distances(self.world.agent_pos[active], self.targets[free])
        if kind == "optimal":
            out[active] = free[optimal_assignment(cost)]
        elif kind == "fair":
            out[active] = free[fair_assignment(cost)]
        else:  # none: the nearest free target, no assignment
            out[active] = free[cost.argmin(axis=1)]
        return out

    def _collisions(self) -> np.ndarray:
        """Collisions of every agent at this step (count of agents, obstacles, walls touched)."""
        sc = self.scenario
        pos = self.world.agent_pos
        r = sc.agents.radius
        counts = np.zeros(self.n_agents, dtype=np.int64)
        d = pairwise_distances(pos, pos)
        np.fill_diagonal(d, np.inf)
        agent_hits = d < sc.collision.agent_factor * 2 * r
        counts += agent_hits.sum(axis=1)
        pairs = int(agent_hits.sum()) // 2
        obstacle_hits = wall_hits = 0
        if len(self.world.obstacle_pos):
            do = pairwise_distances(pos, self.world.obstacle_pos)
            hits = do < sc.collision.obstacle_factor * (r + sc.obstacles.radius)
            counts += hits.sum(axis=1)
            obstacle_hits = int(hits.sum())
        if len(self.world.wall_starts):
            _, dw = closest_points_on_segments(pos, self.world.wall_starts, self.world.wall_ends)
            gap = dw - self.world.wall_thickness[None, :] / 2.0 - r
            hits = gap < sc.collision.wall_margin
            counts += hits.sum(axis=1)
            wall_hits = int(hits.sum())
        self.collisions_total += pairs + obstacle_hits + wall_hits
        return counts

    def _finish(self, assigned: np.ndarray) -> np.ndarray:
        """Agents that finish at this step (bool (N,)); they take their target."""
        sc = self.scenario
        thr = sc.goals.threshold
        newly = np.zeros(self.n_agents, dtype=bool)
        active = np.flatnonzero(~self.finished)
        if active.size == 0:
            return newly
        pos = self.world.agent_pos
        if sc.episode.finish_on == "assigned":
            goal = assigned[active]
            d = np.linalg.norm(pos[active] - self.targets[goal], axis=1)
            hit = active[d < thr]
            newly[hit] = True
            self.held[hit] = assigned[hit]
            return newly
        # any_free_goal: closest agent-target pairs first, one agent per target.
        free = np.flatnonzero(self._free_targets())
        if free.size == 0:
            return newly
        d = pairwise_distances(pos[active], self.targets[free])
        cand_a, cand_g = np.nonzero(d < thr)
        order = np.lexsort((cand_g, cand_a, d[cand_a, cand_g]))
        taken: set[int] = set()
        for k in order:
            i, j = active[cand_a[k]], free[cand_g[k]]
            if newly[i] or j in taken:
                continue
            newly[i] = True
            self.held[i] = j
            taken.add(int(j))
        return newly

    def step(self, actions: Mapping[str, Any]):
        """Advance one step. Returns (observations, rewards, terminations, truncations, infos)."""
        if not self._ready or not self.agents:
            raise RuntimeError("step() called before reset() or after the episode ended")
        forces = self._parse_actions(actions)
        sc = self.scenario
        rw = sc.reward
        acting = list(self.agents)
        was_active = ~self.finished
        travelled = self.world.step(forces)
        self.path_length += np.where(was_active, travelled, 0.0)
        self.step_count += 1
        collisions = self._collisions()
        self.last_collisions = collisions
        assigned = self._assign()
        newly = self._finish(assigned)

        # Rewards of agents active at the start of the step (paper eq. 4).
        pos = self.world.agent_pos
        goal_of = np.where(newly, self.held, assigned)
        safe = np.where(goal_of >= 0, goal_of, 0)
        dist_term = -rw.distance_scale * np.linalg.norm(pos - self.targets[safe], axis=1)
        r_fair = 0.0
        if rw.fairness_reward:
            f = fairness_index(self.path_length, rw.fairness_epsilon)
            r_fair = fairness_reward(f, rw.fairness_lambda, rw.fairness_shift)
        kappa = collisions if rw.collision_mode == "count" else (collisions > 0).astype(np.float64)
        reward = dist_term + r_fair + newly * rw.goal_reward - kappa * rw.collision_penalty
        if rw.clip is not None:
            reward = np.clip(reward, rw.clip[0], rw.clip[1])
        reward = np.where(was_active, reward, 0.0)

        for i in np.flatnonzero(newly):
            self.world.freeze(int(i))
        self.finished |= newly
        self.arrival_step[newly] = self.step_count
        self.assigned = np.where(self.finished, self.held, assigned)

        all_done = bool(self.finished.all())
        time_up = self.step_count >= sc.episode.length
        self._observe()
        obs = self._obs_dict(acting)
        infos = self._info_dict(acting)
        rewards = {a: float(reward[self.agent_name_mapping[a]]) for a in acting}
        terminations = {}
        truncations = {}
        for a in acting:
            i = self.agent_name_mapping[a]
            removed_now = sc.episode.remove_finished and bool(newly[i])
            terminations[a] = all_done or removed_now
            truncations[a] = time_up and not terminations[a]
        self.agents = [a for a in acting if not (terminations[a] or truncations[a])]
        if self._renderer is not None:
            self._renderer.after_step(self)
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    # ------------------------------------------------------------------------------ outputs
    def _observe(self) -> None:
        sc = self.scenario
        goal_nodes = self.landmarks if self.is_formation else self.targets
        self.obs_batch: ObservationBatch = build_observations(
            agent_pos=self.world.agent_pos,
            agent_vel=self.world.agent_vel,
            held=self.held,
            targets=self.targets,
            goal_nodes=goal_nodes,
            goal_nodes_are_targets=not self.is_formation,
            obstacle_pos=self.world.obstacle_pos,
            obstacle_vel=self.world.obstacle_vel,
            wall_starts=self.world.wall_starts,
            wall_ends=self.world.wall_ends,
            sensing_radius=sc.observation.sensing_radius,
            ego_goals=sc.observation.ego_goals,
            sizes=self.sizes,
        )
        mask = np.ones((self.n_agents, N_ACTIONS), dtype=np.int8)
        mask[self.finished, 1:] = 0
        self.action_masks = mask

    def _obs_dict(self, names: list[str]) -> dict[str, Any]:
        b = self.obs_batch
        out: dict[str, Any] = {}
        flat = self.scenario.observation.mode == "flat"
        for a in names:
            i = self.agent_name_mapping[a]
            if flat:
                out[a] = np.concatenate(
                    [b.ego[i], b.nodes[i, 1:].reshape(-1), b.node_mask[i, 1:].astype(np.float32)]
                )
                continue
            o = {
                "ego": b.ego[i],
                "nodes": b.nodes[i],
                "node_mask": b.node_mask[i],
                "edge_index": b.edge_index[i],
                "edge_attr": b.edge_attr[i],
                "edge_mask": b.edge_mask[i],
            }
            if not self.continuous:
                o["action_mask"] = self.action_masks[i].copy()
            out[a] = o
        return out

    def episode_metrics(self) -> dict[str, float]:
        """The paper's metrics (§4.2) for the episode so far; final at the episode's last step.

        fairness F on path lengths; success_rate S (fraction of agents finished on unique goals);
        time_fraction T (last arrival step / episode length, 1 if any agent has not arrived);
        total_distance D; collisions_total; Jain's index, Gini, max and min path length.
        """
        d = self.path_length
        length = self.scenario.episode.length
        arrived = self.finished
        t = 1.0 if not arrived.all() else float(self.arrival_step.max()) / length
        metrics = {
            "episode_step": float(self.step_count),
            "fairness": fairness_index(d, self.scenario.reward.fairness_epsilon),
            "success_rate": float(arrived.mean()) if self.n_agents else 0.0,
            "time_fraction": t,
            "total_distance": float(d.sum()),
            "collisions_total": float(self.collisions_total),
            "jain_index": jain_index(d),
            "gini": gini(d),
            "path_length_max": float(d.max()) if d.size else 0.0,
            "path_length_min": float(d.min()) if d.size else 0.0,
        }
        if self.is_formation:
            ok = formation_mod.shape_success(
                self.scenario.formation, self.landmarks, self.world.agent_pos,
                expected=self.targets,
            )
            metrics["shape_success"] = float(np.mean(ok))
        return metrics

    def _info_dict(self, names: list[str]) -> dict[str, dict[str, Any]]:
        shared = self.episode_metrics()
        out = {}
        for a in names:
            i = self.agent_name_mapping[a]
            info = {
                "finished": int(self.finished[i]),
                "assigned_goal": int(self.assigned[i]),
                "held_goal": int(self.held[i]),
                "path_length": float(self.path_length[i]),
                "arrival_step": int(self.arrival_step[i]),
                "collisions": int(self.last_collisions[i]),
                **shared,
                "action_mask": self.action_masks[i].copy(),
            }
            out[a] = info
        return out

    def state(self) -> np.ndarray:
        """Global state: agents (pos, vel, finished), targets (pos, eta), landmarks, obstacles
        (pos, vel), walls (start, end, thickness), episode progress; float32 (see docs)."""
        w = self.world
        parts = [
            w.agent_pos.ravel(),
            w.agent_vel.ravel(),
            self.finished.astype(np.float64),
            self.targets.ravel(),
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
        return self._renderer.render(self)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(
    scenario: str | Scenario = "nav3", render_mode: str | None = None, **overrides: Any
) -> FairNavEnv:
    """A PettingZoo ParallelEnv for ``scenario`` (bundled name, YAML path or Scenario)."""
    return FairNavEnv(scenario, render_mode=render_mode, **overrides)


def env(scenario: str | Scenario = "nav3", render_mode: str | None = None, **overrides: Any):
    """The AEC (turn-based) PettingZoo env, wrapping :func:`parallel_env`."""
    return parallel_to_aec(parallel_env(scenario, render_mode=render_mode, **overrides))

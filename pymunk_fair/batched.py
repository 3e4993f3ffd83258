"""Many pymunk worlds stepped as one batch: the numpy work of a step runs once over all envs.

:class:`~pymunk_fair.vector.VectorEnv` steps ``B`` :class:`~pymunk_fair.env.FairNavEnv` objects
one after another, so every small numpy call of a step (distances, collisions, rewards, the
padded graphs) is paid ``B`` times. :class:`BatchedVectorEnv` keeps the state of all envs in
stacked arrays with a leading env axis and runs each of those operations once per step for
the whole batch. What cannot be batched stays a loop over envs:

* physics: each env owns its own ``pymunk.Space`` (stepped through ``pymunk.batch``);
* the fair assignment for more than a few agents (an exact combinatorial solver per env; up to
  6 agents the batch enumerates the injective maps at once, see :func:`fair_assignment_batch`),
  the optimal assignment (scipy), ``finish_on: any_free_goal`` and episode resets (placement
  and building the pymunk bodies, once per episode).

Results are **bit for bit** those of :class:`~pymunk_fair.vector.VectorEnv` with the same seed:
every batched array operation is the elementwise or per-row operation the single env runs
(``tests/test_batched.py`` checks observations, rewards, flags and episode metrics over many
steps of every bundled scenario). Scenarios the batch does not cover (continuous actions,
``episode.remove_finished``) are refused here; :func:`~pymunk_fair.vector.make_vector_env`
then falls back to :class:`~pymunk_fair.vector.VectorEnv`.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache
from typing import Any

import numpy as np

from .assignment import fair_assignment, optimal_assignment
from .env import _MASKS, N_ACTIONS, FairNavEnv, claim_free_goals
from .fairness import fairness_indices, fairness_reward
from .formation import shape_test_passes
from .observation import NODE_DIM
from .scenario import Scenario, load_scenario
from .vector import VectorStep, _check_actions, env_observation, stack_observations

__all__ = ["BatchedVectorEnv", "batch_supported", "fair_assignment_batch"]

# Largest (injective maps x agents) enumerated at once by fair_assignment_batch: 6 agents on
# 6 goals is 720 maps x 6; beyond that the per-env exact solver is cheaper.
MAX_ENUMERATION = 5000

_sum = np.add.reduce
_min = np.minimum.reduce


def batch_supported(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot run in :class:`BatchedVectorEnv` (None when it can)."""
    if scenario.agents.action != "discrete":
        return "agents.action must be discrete"
    if scenario.episode.remove_finished:
        return "episode.remove_finished is not supported by the batched env"
    if scenario.n_goals < 1:
        return "the batched env needs at least one goal"
    return None


@lru_cache(maxsize=32)
def _injective_maps(n_agents: int, n_goals: int) -> np.ndarray:
    """Every injective map agents -> goals, (P, N) int64, in lexicographic order."""
    maps = list(itertools.permutations(range(n_goals), n_agents))
    return np.asarray(maps, dtype=np.int64).reshape(len(maps), n_agents)


def fair_assignment_batch(cost: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
    """Lexicographic min-max fair assignment of a batch of problems, (B, N) goal indices.

    ``cost`` (B, N, G) with G >= N; ``allowed`` (B, N, G) bool, or None (everything allowed):
    a row with one allowed goal is pinned to it (a finished agent on the goal it holds) and
    does not count in the comparison. Every problem must have an injective map inside the
    allowed edges.

    The answer is :func:`~pymunk_fair.assignment.fair_assignment` of each problem restricted
    to the free rows and columns, whenever the allowed costs of that problem are pairwise
    distinct (then the optimum is unique); problems with equal costs are solved one by one
    with :func:`~pymunk_fair.assignment.fair_assignment` itself, so the result is always
    exactly the same as the per-env solver's.
    """
    cost = np.asarray(cost, dtype=np.float64)
    b, n, g = cost.shape
    if allowed is None:
        allowed = np.ones(cost.shape, dtype=bool)
    maps = _injective_maps(n, g)  # (P, N)
    pinned = _sum(allowed, axis=2) == 1  # rows whose goal is fixed
    # Pinned rows get distinct negative costs below every real one: the same in every valid
    # map, they sort to the end of the descending vector and never decide a comparison.
    masked = np.where(allowed, cost, np.inf)
    masked = np.where(pinned[:, :, None] & allowed, -1.0 - np.arange(n)[None, :, None], masked)
    per_map = masked[:, np.arange(n)[None, :], maps]  # (B, P, N)
    desc = np.sort(per_map, axis=2)[:, :, ::-1]
    candidate = np.ones(desc.shape[:2], dtype=bool)
    for c in range(n):
        column = desc[:, :, c]
        best = _min(np.where(candidate, column, np.inf), axis=1)
        candidate &= column == best[:, None]
    goals = maps[candidate.argmax(axis=1)]
    # Equal allowed costs (free rows only): the optimum may not be unique; solve exactly.
    free_cost = np.where(allowed & ~pinned[:, :, None], cost, np.nan).reshape(b, n * g)
    ordered = np.sort(free_cost, axis=1)  # NaN last
    ties = (ordered[:, 1:] == ordered[:, :-1]).any(axis=1)
    for k in np.flatnonzero(ties).tolist():
        rows = np.flatnonzero(~pinned[k])
        cols = np.flatnonzero(allowed[k, rows].any(axis=0)) if rows.size else rows
        if rows.size:
            goals[k, rows] = cols[fair_assignment(cost[k][np.ix_(rows, cols)])]
        for i in np.flatnonzero(pinned[k]).tolist():
            goals[k, i] = int(np.flatnonzero(allowed[k, i])[0])
    return goals


class BatchedVectorEnv:
    """``num_envs`` copies of a scenario in stacked arrays (same interface and results as
    :class:`~pymunk_fair.vector.VectorEnv`).

    Parameters
    ----------
    scenario : bundled name, YAML path or :class:`Scenario` (discrete actions, agents kept
        until the episode ends).
    num_envs : number of envs B.
    seed : base seed; env k starts from ``seed + 1000 k``.
    **overrides : scenario overrides.
    """

    def __init__(
        self, scenario: str | Scenario, num_envs: int, seed: int = 0, **overrides: Any
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: expected at least 1, got {num_envs}")
        self.scenario = sc = load_scenario(scenario, **overrides)
        reason = batch_supported(sc)
        if reason is not None:
            raise ValueError(f"BatchedVectorEnv: {reason}")
        self.envs = [FairNavEnv(sc) for _ in range(num_envs)]
        self.num_envs = b = num_envs
        self.n_agents = n = sc.n_agents
        self.seed = seed
        first = self.envs[0]
        self.sizes = first.sizes
        builder = first._obs_builder
        self.n_targets = g = first.n_targets
        self.k = builder.k
        self.radius = builder.radius
        self.nearest_free = builder.nearest_free
        self.g0, self.o0, self.w0 = builder.g0, builder.o0, builder.w0
        self.n_walls = builder.n_walls
        self.n_entities = e = builder.n_entities
        self.max_nodes = builder.max_nodes
        self.max_edges = builder.max_edges
        self.ego_width = builder.ego_width
        self.goal_nodes_are_targets = not first.is_formation
        self.moving_obstacles = first.world.moving_obstacles and sc.n_obstacles > 0
        self._force_table = first._force_table
        self._hit_threshold = first._hit_threshold
        rw = sc.reward
        self._assignment = rw.assignment
        self._enumerate = self._assignment == "fair" and math.perm(g, n) * n <= MAX_ENUMERATION
        # Stacked state (rows are written from each env's own reset).
        self.path_length = np.zeros((b, n))
        self.finished = np.zeros((b, n), dtype=bool)
        self.held = np.full((b, n), -1, dtype=np.int64)
        self.arrival_step = np.full((b, n), -1, dtype=np.int64)
        self.step_count = np.zeros(b, dtype=np.int64)
        self.collisions_total = np.zeros(b, dtype=np.int64)
        self.fixed_assignment = np.zeros((b, n), dtype=np.int64)
        self.pos = np.zeros((b, n, 2))
        self.vel = np.zeros((b, n, 2))
        # Scene: one point per distance column (agents, goal nodes, obstacles, [segment
        # placeholders], formation targets), and the segments' constants.
        scene = builder.reset(
            targets=np.zeros((g, 2)),
            goal_nodes=np.zeros((self.sizes.n_goal_nodes, 2)),
            goal_nodes_are_targets=self.goal_nodes_are_targets,
            obstacle_pos=np.zeros((sc.n_obstacles, 2)),
            obstacle_vel=np.zeros((sc.n_obstacles, 2)),
            wall_starts=np.zeros((self.n_walls, 2)),
            wall_ends=np.ones((self.n_walls, 2)),
        )
        self.seg_begin, self.seg_end, self.n_columns = scene.seg_begin, scene.seg_end, scene.n_columns
        self.target_cols = builder.target_cols
        w = self.n_walls
        self.points = np.zeros((b, self.n_columns, 2))
        self.starts = np.zeros((b, w, 2))
        self.seg = np.zeros((b, w, 2))
        self.length_sq = np.ones((b, w))
        self.wall_half = np.zeros((b, w))
        self.dist = np.zeros((b, n, self.n_columns))
        self.segment_points = np.zeros((b, n, w, 2))
        self.table = np.zeros((b, *builder._table.shape))
        self.targets = np.zeros((b, g, 2))
        self.targets_eta = np.zeros((b, g, 3))
        # Formations: each env's episode shape test (its segments; the band and the distance
        # range are the scenario's), the agents' pass flags, and the first step of the current
        # all-pass run (-1: none). The arrays are sized at the first reset (_adopt).
        self.is_formation = first.is_formation
        self._finish_needs_shape = self.is_formation and sc.formation.finish_requires_shape
        self.shape_starts: np.ndarray | None = None
        self.shape_ends: np.ndarray | None = None
        self.shape_ok = np.ones((b, n), dtype=bool)
        self.shape_since = np.full(b, -1, dtype=np.int64)
        # Index helpers.
        self._env_index = np.arange(b)
        self._agent_index = np.arange(n)
        self._local = np.arange(self.max_nodes)
        self._edge_slots = np.arange(self.max_edges)
        self._wall_offset = np.arange(n, dtype=np.int64)[:, None] * w
        self._edge_dist = np.full((b, n + 1, e + 1), np.inf)
        self._off_diag = np.broadcast_to(~np.eye(n, e, dtype=bool), (b, n, e))
        self._receiver_row = builder._receiver_row
        self._grids: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------------------ state
    def _adopt(self, k: int) -> None:
        """Copy env ``k``'s freshly reset episode into the stacked rows."""
        env = self.envs[k]
        world = env.world
        self.path_length[k] = 0.0
        self.finished[k] = False
        self.held[k] = -1
        self.arrival_step[k] = -1
        self.step_count[k] = 0
        self.collisions_total[k] = 0
        if env.fixed_assignment is not None:
            self.fixed_assignment[k] = env.fixed_assignment
        self.pos[k] = world.agent_pos
        self.vel[k] = world.agent_vel
        scene = env._scene
        self.points[k] = scene._points
        if self.n_walls:
            self.starts[k] = scene.starts
            self.seg[k] = scene._seg
            self.length_sq[k] = scene._length_sq
            self.wall_half[k] = env._wall_half[0]
        builder = env._obs_builder
        self.table[k] = builder._table
        self.targets[k] = builder.targets
        self.targets_eta[k] = builder._targets_eta
        if self.is_formation:
            test = env.shape_test
            if self.shape_starts is None:
                # Every episode of a scenario has the same number of segments.
                self.shape_starts = np.zeros((self.num_envs, *test.starts.shape))
                self.shape_ends = np.zeros((self.num_envs, *test.ends.shape))
                self._shape_rule = (test.band, test.low, test.high)
            self.shape_starts[k] = test.starts
            self.shape_ends[k] = test.ends
            self.shape_ok[k] = env.shape_ok
            self.shape_since[k] = env.shape_since

    def _sync_env(self, k: int) -> FairNavEnv:
        """Write the stacked episode state of env ``k`` back into it (for its metrics)."""
        env = self.envs[k]
        env.path_length = self.path_length[k].copy()
        env.finished = self.finished[k].copy()
        env.held = self.held[k].copy()
        env.arrival_step = self.arrival_step[k].copy()
        env.step_count = int(self.step_count[k])
        env._n_finished = int(_sum(self.finished[k]))
        env.collisions_total = int(self.collisions_total[k])
        if self.is_formation:
            env.shape_ok = self.shape_ok[k].copy()
            env.shape_since = int(self.shape_since[k])
        return env

    # ------------------------------------------------------------------------------ API
    def reset(self) -> dict[str, np.ndarray]:
        """Reset every env (env k with seed ``seed + 1000 k``); stacked observations."""
        for k, env in enumerate(self.envs):
            env.reset(seed=self.seed + 1000 * k)
            self._adopt(k)
        return stack_observations(self.envs)

    def step(self, actions: np.ndarray):
        """Step every env with ``actions`` (B, N) ints; ended envs are reset automatically."""
        actions = _check_actions(actions, self.num_envs, self.n_agents)
        sc = self.scenario
        rw = sc.reward
        b, n = self.num_envs, self.n_agents
        active = ~self.finished
        if actions.dtype.kind not in "iu":
            raise ValueError(f"actions: expected integers 0..{N_ACTIONS - 1}, got dtype {actions.dtype}")
        if actions.min() < 0 or actions.max() >= N_ACTIONS:
            bad = np.argwhere((actions < 0) | (actions >= N_ACTIONS))[0]
            raise ValueError(
                f"actions[{bad[0]}, {bad[1]}]: {actions[tuple(bad)]} is out of range "
                f"0..{N_ACTIONS - 1} (env {bad[0]}, agent_{bad[1]})"
            )
        # Finished agents are sent no-op, their only legal action.
        forces = self._force_table[np.where(active, actions, 0)]
        if self.moving_obstacles:  # obstacles follow their motion law substep by substep
            travelled = np.empty((b, n))
            for k, env in enumerate(self.envs):
                world = env.world
                travelled[k] = world.step(forces[k])
                self.pos[k] = world.agent_pos
                self.vel[k] = world.agent_vel
        else:
            travelled = self._step_physics(forces)
        self.path_length += travelled
        self.step_count += 1
        if self.moving_obstacles:
            o0, w0 = self.o0, self.w0
            for k, env in enumerate(self.envs):
                self.points[k, o0:w0] = env.world.obstacle_pos
                self.table[k, o0:w0, 0:2] = env.world.obstacle_pos
                self.table[k, o0:w0, 2:4] = env.world.obstacle_vel
                self.table[k, o0:w0, 4:6] = env.world.obstacle_pos
        self._update_distances()
        if self.is_formation:
            self._update_shape()
        self.collisions_total += self._collisions()
        target_dist = self.dist[:, :, self.target_cols]
        assigned = self._assign(target_dist, active)
        rows = self._env_index[:, None]
        # formation.finish_requires_shape: only agents that pass the shape test may finish.
        may_finish = active & self.shape_ok if self._finish_needs_shape else active
        if sc.episode.finish_on == "assigned":
            goal_dist = target_dist[rows, self._agent_index[None, :], assigned]
            newly = (goal_dist < sc.goals.threshold) & may_finish
            self.held = np.where(newly, assigned, self.held)
        else:
            newly = self._finish_any_free(target_dist, may_finish)
            goal_of = np.where(newly, self.held, assigned)
            safe = np.where(goal_of >= 0, goal_of, 0)
            goal_dist = target_dist[rows, self._agent_index[None, :], safe]

        # Rewards (paper eq. 4), as FairNavEnv.step computes them.
        dist_term = -rw.distance_scale * goal_dist
        r_fair = 0.0
        if rw.fairness_reward:
            fairness = fairness_indices(self.path_length, rw.fairness_epsilon)
            r_fair = np.array([
                fairness_reward(f, rw.fairness_lambda, rw.fairness_shift)
                for f in fairness.tolist()
            ])[:, None]
        kappa = self._last_collisions
        if rw.collision_mode != "count":
            kappa = (kappa > 0).astype(np.float64)
        reward = dist_term + r_fair + newly * rw.goal_reward - kappa * rw.collision_penalty
        if rw.clip is not None:
            reward = np.clip(reward, rw.clip[0], rw.clip[1])
        reward = np.where(active, reward, 0.0)

        if newly.any():
            for k, i in zip(*np.nonzero(newly), strict=True):
                self.envs[k].world.freeze(int(i))
                self.vel[k, i] = 0.0  # freezing zeroes the velocity the observation shows
            self.finished |= newly
            self.arrival_step = np.where(newly, self.step_count[:, None], self.arrival_step)
        n_finished = _sum(self.finished, axis=1)
        all_done = n_finished == n
        time_up = self.step_count >= sc.episode.length
        ended = all_done | time_up
        truncated = ended & ~all_done
        obs = self._observe()
        final_obs: dict[str, np.ndarray] = {}
        metrics: list[dict[str, float]] = []
        ended_idx = np.flatnonzero(ended).tolist()
        if ended_idx:
            final_obs = {key: v[ended_idx] for key, v in obs.items()}
            for k in ended_idx:
                metrics.append(self._sync_env(k).episode_metrics())
                self.envs[k].reset()
                self._adopt(k)
                for key, v in env_observation(self.envs[k]).items():
                    obs[key][k] = v
        return VectorStep(
            obs=obs,
            reward=reward.astype(np.float32),
            active=active,
            finished=newly,
            ended=ended,
            truncated=truncated,
            final_obs=final_obs,
            episode_metrics=metrics,
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------------------ step parts
    def _step_physics(self, forces: np.ndarray) -> np.ndarray:
        """World.step of every env, substep by substep: the pymunk calls stay one per env, the
        numpy work (speed clamp, path lengths) runs once for the batch. The same operations
        as World.step in the same order, so the same bits; returns the path lengths (B, N).
        """
        b, n = self.num_envs, self.n_agents
        first = self.envs[0].world
        substeps, h, max_speed = first.substeps, first.h, first.max_speed
        frozen = self.finished  # finished agents are exactly the frozen ones
        frozen_env = frozen.any(axis=1)
        any_frozen = bool(frozen_env.any())
        applied = forces * first.force_gain
        if any_frozen:
            applied[frozen] = 0.0
        hist = np.empty((substeps + 1, b, n, 4))
        hist[0, :, :, 0:2] = self.pos
        handles = []
        for k, env in enumerate(self.envs):
            w = env.world
            sel = w._agent_sel
            w._set_records[sel, 2:4] = applied[k]
            w._force_records[sel] = applied[k]
            handles.append((w, sel, w._set_records, w._set_io.set, w._force_io.set,
                            w.space.step, w._get_io.get, w._get_io.records))
        vel = self.vel
        push = [True] * b
        for s in range(1, substeps + 1):
            now = hist[s]
            for k, (w, sel, rec, set_all, set_force, space_step, get, data) in enumerate(handles):
                if push[k]:
                    rec[sel, 0:2] = vel[k]
                    set_all()
                else:
                    set_force()
                space_step(h)
                w.time += h
                get()
                now[k] = data[sel]
            vel = now[..., 2:4]
            speed = np.sqrt(vel[..., 0] * vel[..., 0] + vel[..., 1] * vel[..., 1])
            too_fast = speed > max_speed
            clamped = too_fast.any(axis=1)
            if clamped.any():
                vel[too_fast] *= (max_speed / speed[too_fast])[:, None]
            if any_frozen:
                vel[frozen] = 0.0
                clamped |= frozen_env
            push = clamped.tolist()
        step = hist[1:, :, :, 0:2] - hist[:-1, :, :, 0:2]
        step *= step
        lengths = np.sqrt(step[..., 0] + step[..., 1])
        travelled = lengths.cumsum(axis=0)[-1]
        if any_frozen:
            travelled[frozen] = 0.0
        # Fresh arrays every step; each world's arrays are rows of them (freezing an agent
        # zeroes its world's velocity row, which is this batch's row too).
        self.pos = hist[-1, :, :, 0:2].copy()
        self.vel = hist[-1, :, :, 2:4].copy()
        for k, env in enumerate(self.envs):
            env.world.agent_pos = self.pos[k]
            env.world.agent_vel = self.vel[k]
        return travelled

    def _update_distances(self) -> None:
        """SceneDistances.update for every env at once (the same elementwise operations)."""
        pos = self.pos
        pts = self.points
        pts[:, : self.n_agents] = pos
        diff = pos[:, :, None, :] - pts[:, None, :, :]
        diff *= diff
        dist = np.sqrt(diff[..., 0] + diff[..., 1])
        if self.n_walls:
            starts = self.starts[:, None]
            seg = self.seg[:, None]
            rel = pos[:, :, None, :] - starts
            prod = rel * seg
            t = prod[..., 0] + prod[..., 1]
            t /= self.length_sq[:, None, :]
            np.maximum(t, 0.0, out=t)
            np.minimum(t, 1.0, out=t)
            closest = t[..., None] * seg
            closest += starts
            gap = pos[:, :, None, :] - closest
            gap *= gap
            dist[:, :, self.seg_begin : self.seg_end] = np.sqrt(gap[..., 0] + gap[..., 1])
            self.segment_points = closest
        self.dist = dist

    def _update_shape(self) -> None:
        """FairNavEnv._update_shape for every env at once: the shape test of the agents'
        positions (the same elementwise operations on stacked segments) and the start of
        the all-pass run."""
        band, low, high = self._shape_rule
        self.shape_ok = ok = shape_test_passes(self.shape_starts, self.shape_ends, self.pos,
                                               band, low, high)
        all_ok = ok.all(axis=1)
        self.shape_since = np.where(
            all_ok, np.where(self.shape_since < 0, self.step_count, self.shape_since), -1
        )

    def _collisions(self) -> np.ndarray:
        """Collisions of this step per env (the collision total increment); keeps each agent's
        count in ``_last_collisions`` (B, N) for the reward."""
        n, w0 = self.n_agents, self.w0
        dist = self.dist
        hits = dist[:, :, :w0] < self._hit_threshold
        hits[:, self._agent_index, self._agent_index] = False
        counts = _sum(hits, axis=2, dtype=np.int64)
        agent_total = _sum(hits[:, :, :n].reshape(self.num_envs, -1), axis=1, dtype=np.int64)
        if self.n_walls:
            sc = self.scenario
            gap = dist[:, :, w0 : w0 + self.n_walls] - self.wall_half[:, None, :] - sc.agents.radius
            counts += _sum(gap < sc.collision.wall_margin, axis=2, dtype=np.int64)
        self._last_collisions = counts
        return agent_total // 2 + _sum(counts, axis=1) - agent_total

    def _assign(self, target_dist: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Every agent's target under the scenario's assignment (held target if finished)."""
        kind = self._assignment
        held = self.held
        if kind == "random":
            return np.where(active, self.fixed_assignment, held)
        occupied = np.zeros((self.num_envs, self.n_targets), dtype=bool)
        any_done = ~active.all(axis=1)
        if any_done.any():
            rows, cols = np.nonzero(held >= 0)
            occupied[rows, held[rows, cols]] = True
        if kind == "none":  # nearest free target
            masked = np.where(occupied[:, None, :], np.inf, target_dist)
            return np.where(active, masked.argmin(axis=2), held)
        if kind == "fair" and self._enumerate:
            allowed = active[:, :, None] & ~occupied[:, None, :]
            pinned = held >= 0
            if pinned.any():
                allowed |= pinned[:, :, None] & (
                    np.arange(self.n_targets)[None, None, :] == held[:, :, None]
                )
            return fair_assignment_batch(target_dist, allowed)
        solve = fair_assignment if kind == "fair" else optimal_assignment
        out = held.copy()
        for k in range(self.num_envs):
            if not any_done[k]:
                out[k] = solve(target_dist[k].copy())
                continue
            act = np.flatnonzero(active[k])
            free = np.flatnonzero(~occupied[k])
            out[k, act] = free[solve(target_dist[k][np.ix_(act, free)])]
        return out

    def _finish_any_free(self, target_dist: np.ndarray, active: np.ndarray) -> np.ndarray:
        """``finish_on: any_free_goal``, per env (:func:`~pymunk_fair.env.claim_free_goals`);
        ``active`` (B, N): the agents that may finish."""
        thr = self.scenario.goals.threshold
        newly = np.zeros_like(active)
        for k in range(self.num_envs):
            held = self.held[k]
            free_mask = np.ones(self.n_targets, dtype=bool)
            free_mask[held[held >= 0]] = False
            claim_free_goals(target_dist[k], np.flatnonzero(active[k]), np.flatnonzero(free_mask),
                             thr, newly[k], held)
        return newly

    def _observe(self) -> dict[str, np.ndarray]:
        """ObservationBuilder.build for every env at once (see its comments for the why)."""
        b, n, k, radius = self.num_envs, self.n_agents, self.k, self.radius
        m, e, g = self.max_nodes, self.n_entities, self.n_targets
        envs = self._env_index
        dist = self.dist
        dist_at = dist[:, :, self.target_cols]
        held = self.held
        holding = held >= 0

        eta = 1.0 - _min(dist_at, axis=1)  # (B, G)
        np.maximum(eta, 0.0, out=eta)
        occupied = np.zeros((b, g), dtype=bool)
        if holding.any():
            rows, cols = np.nonzero(holding)
            occupied[rows, held[rows, cols]] = True
            eta[occupied] = 1.0
        # Goal slots (observation._goal_slots over the batch).
        free_dist = np.where(occupied[:, None, :], np.inf, dist_at)
        nearest_free_d = _min(free_dist, axis=2)
        request = np.isfinite(nearest_free_d)
        if not self.nearest_free:
            request &= nearest_free_d >= radius
        key = dist_at.copy()
        if request.any():
            rb, ri = np.nonzero(request)
            key[rb, ri, free_dist[rb, ri].argmin(axis=1)] = -1.0
        if holding.any():
            rb, ri = np.nonzero(holding)
            key[rb, ri, held[rb, ri]] = -2.0
        order_g = key.argsort(axis=2, kind="stable")
        if k <= g:
            slots = order_g[:, :, :k]
        else:
            slots = np.full((b, n, k), -1, dtype=np.int64)
            slots[:, :, :g] = order_g
        targets_eta = self.targets_eta
        targets_eta[:, :, 2] = eta

        sub = np.zeros((b, n, NODE_DIM))
        sub[..., 0:2] = self.pos
        sub[..., 2:4] = self.vel
        sub[..., 4:6] = self.pos
        t = self.table
        t[:, :n, 0:4] = sub[..., 0:4]
        ego = np.empty((b, n, self.ego_width), dtype=np.float32)
        ego[..., 0:4] = sub[..., 0:4]
        ego_slots = ego[..., 4:].reshape(b, n, k, 3)
        if g >= k:
            slot_rows = targets_eta[envs[:, None, None], slots]  # (B, N, K, 3)
            np.subtract(slot_rows, sub[:, :, None, 4:7], out=ego_slots)
            t[:, :n, 4:7] = slot_rows[:, :, 0]
        else:
            valid = slots >= 0
            safe = np.where(valid, slots, 0)
            rel = self.targets[envs[:, None, None], safe] - self.pos[:, :, None, :]
            slot_eta = eta[envs[:, None, None], safe]
            rel[~valid] = 0.0
            slot_eta = np.where(valid, slot_eta, 1.0)
            ego_slots[..., 0:2] = rel
            ego_slots[..., 2] = slot_eta
            t[:, :n, 4:6] = np.where(
                valid[..., :1], self.targets[envs[:, None], safe[..., 0]], self.pos
            )
            t[:, :n, 6] = slot_eta[..., 0]
        if self.goal_nodes_are_targets and self.o0 > self.g0:
            t[:, self.g0 : self.o0, 6] = eta
        if self.n_walls:
            wall_rows = t[:, self.w0 :].reshape(b, n, self.n_walls, NODE_DIM)
            wall_rows[..., 0:2] = self.segment_points
            wall_rows[..., 4:6] = self.segment_points

        # Node lists.
        dist_e = dist[:, :, :e]
        in_range = dist_e < radius
        key = np.where(in_range, dist_e, np.inf)
        key[:, self._agent_index, self._agent_index] = -1.0
        order = key.argsort(axis=2, kind="stable")
        counts = _sum(in_range, axis=2, dtype=np.intp)
        node_mask = self._local < counts[..., None]
        mu = int(counts.max())
        rows = order[:, :, :mu]
        if self.n_walls:
            rows = np.where(rows >= self.w0, rows + self._wall_offset, rows)
        feats = t[envs[:, None, None], rows]
        feats -= sub[:, :, None, :]
        nodes = np.zeros((b, n, m, NODE_DIM), dtype=np.float32)
        np.copyto(nodes[:, :, :mu], feats, casting="same_kind", where=node_mask[:, :, :mu, None])

        # Edges.
        edge_dist = self._edge_dist
        np.copyto(edge_dist[:, :n, :e], dist_e, where=self._off_diag)
        sender = np.where(node_mask[:, :, :mu], order[:, :, :mu], e)
        receiver = self._receiver_row.take(sender)
        stride = (n + 1) * (e + 1)
        flat = (envs * stride)[:, None, None, None] + sender[:, :, :, None] + receiver[
            :, :, None, :
        ] * (e + 1)
        d_ab = edge_dist.take(flat)
        pair_ok = d_ab < radius
        grids = self._grids.get(mu)
        if grids is None:
            local = np.arange(mu, dtype=np.int64)
            shape = (b, n, mu, mu)
            grids = self._grids[mu] = (
                np.broadcast_to(local[:, None], shape),
                np.broadcast_to(local[None, :], shape),
            )
        n_edges = _sum(pair_ok.reshape(b, n, mu * mu), axis=2, dtype=np.intp)
        slot = self._edge_slots < n_edges[..., None]
        emax = self.max_edges
        edge_index = np.zeros((b, n, 2, emax), dtype=np.int64)
        edge_attr = np.zeros((b, n, emax, 1), dtype=np.float32)
        edge_index[:, :, 0][slot] = grids[0][pair_ok]
        edge_index[:, :, 1][slot] = grids[1][pair_ok]
        edge_attr.reshape(b, n, emax)[slot] = d_ab[pair_ok]
        return {
            "ego": ego,
            "nodes": nodes,
            "node_mask": node_mask.view(np.int8),
            "edge_index": edge_index,
            "edge_attr": edge_attr,
            "edge_mask": slot.view(np.int8),
            "action_mask": _MASKS[self.finished.view(np.uint8)],
        }


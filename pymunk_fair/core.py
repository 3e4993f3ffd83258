"""The step, written once: the state of B >= 1 worlds of one scenario in arrays with a leading
env axis, and each step's maths run once for all of them.

:class:`Core` is the single implementation of a step: physics (:func:`~pymunk_fair.world.step_worlds`),
distances, collisions, the goal assignment, finishing, rewards (paper eq. 4), occupancy and the
per-agent graphs (:class:`~pymunk_fair.observation.ObservationBuilder`). The PettingZoo env
(:class:`~pymunk_fair.env.FairNavEnv`) is a core with B = 1 plus the dict API; the vector env
(:class:`~pymunk_fair.vector.VectorEnv`) is the same core with B >= 1 and automatic resets.
What cannot be batched stays a loop over envs: each env owns its own ``pymunk.Space``;
episode resets (placement and building the bodies); the optimal assignment (scipy) and
``finish_on: any_free_goal``. The fair assignment of all envs is one compiled call
(:mod:`~pymunk_fair.fair_kernel`, see :func:`fair_assignment_batch`).

Per step, for an agent i that had not finished before the step::

    r_i = -scale * dist(i, assigned goal) + R_fair + rho_i * R_goal - kappa_i * C

A finished agent is frozen where it finished, its only legal action is no-op and it earns 0.
Every batched operation is elementwise or per row, so env k of a batch gives bit for bit what
it gives alone (``tests/test_batched.py``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from . import fair_kernel
from . import formation as formation_mod
from .assignment import fair_assignment, optimal_assignment, random_assignment
from .fairness import fairness_indices, fairness_reward, gini, jain_index
from .observation import GraphSizes, ObservationBatch, ObservationBuilder
from .placement import Layout, place_episode
from .scenario import Scenario
from .world import RecordBank, World, step_worlds

__all__ = [
    "N_ACTIONS",
    "OBS_KEYS",
    "Core",
    "CoreField",
    "StepResult",
    "claim_free_goals",
    "fair_assignment_batch",
    "fair_goals",
]

class CoreField:
    """A read-only attribute of a :class:`Core` wrapper that shows one of the core's state
    arrays: the whole (B, ...) array, or with ``env0`` the row of env 0 (the single env's
    state), turned into a Python value by ``cast`` when given.

    The wrapper holds its core in the attribute ``holder``. One line per field instead of a
    property each, and the values stay views of the core's arrays (the truth of the state).
    """

    def __init__(self, field: str | None = None, *, env0: bool = False,
                 cast: type | None = None, holder: str = "_core") -> None:
        self.field, self.env0, self.cast, self.holder = field, env0, cast, holder

    def __set_name__(self, owner: type, name: str) -> None:
        if self.field is None:
            self.field = name

    def __get__(self, obj: object, owner: type | None = None) -> Any:
        if obj is None:
            return self
        value = getattr(getattr(obj, self.holder), self.field)
        if self.env0:
            value = value[0]
        return value if self.cast is None else self.cast(value)

    def __set__(self, obj: object, value: object) -> None:
        raise AttributeError(f"{self.field} is the step core's state; it cannot be set")


#: Discrete actions: 0 no-op, 1 +x, 2 -x, 3 +y, 4 -y.
N_ACTIONS = 5
DIRECTIONS = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)
#: Action masks by finished flag: a finished agent may only no-op.
MASKS = np.array([[1, 1, 1, 1, 1], [1, 0, 0, 0, 0]], dtype=np.int8)
#: Keys of the stacked observation (the PettingZoo Dict observation's keys).
OBS_KEYS = ("ego", "nodes", "node_mask", "edge_index", "edge_attr", "edge_mask", "action_mask")

# Without numba: the largest (injective maps x agents) enumerated at once by fair_goals, 6
# agents on 6 goals is 720 maps x 6; beyond that the per-env exact solver is cheaper.
MAX_ENUMERATION = 5000

_sum = np.add.reduce
_min = np.minimum.reduce


@dataclass
class StepResult:
    """What :meth:`Core.step` returns (B envs, N agents): reward (B, N) float64; active (B, N):
    the agent had not finished before the step; newly (B, N): it finished at this step;
    all_done (B,): every agent has finished; time_up (B,): the episode length is reached."""

    reward: np.ndarray
    active: np.ndarray
    newly: np.ndarray
    all_done: np.ndarray
    time_up: np.ndarray


def claim_free_goals(
    target_dist: np.ndarray,
    active: np.ndarray,
    free: np.ndarray,
    threshold: float,
    newly: np.ndarray,
    held: np.ndarray,
) -> None:
    """``finish_on: any_free_goal``: active agents within ``threshold`` of a free target take
    it, closest agent-target pairs first (ties by agent, then target), one agent per target.

    ``target_dist`` (N, G); ``active``, ``free``: agent and target indices. Writes the
    finishers into ``newly`` (N,) bool and their targets into ``held`` (N,).
    """
    if active.size == 0 or free.size == 0:
        return
    d = target_dist[np.ix_(active, free)]
    cand_a, cand_g = np.nonzero(d < threshold)
    order = np.lexsort((cand_g, cand_a, d[cand_a, cand_g]))
    taken: set[int] = set()
    for k in order:
        i, j = active[cand_a[k]], free[cand_g[k]]
        if newly[i] or j in taken:
            continue
        newly[i] = True
        held[i] = j
        taken.add(int(j))


@lru_cache(maxsize=64)
def _all_true(*shape: int) -> np.ndarray:
    """An all-True bool array of ``shape`` (the masks of an unmasked problem), shared: no
    caller writes it (it stays writeable because numba compiles a second version of a kernel
    for read-only arrays)."""
    return np.ones(shape, dtype=bool)


@lru_cache(maxsize=32)
def _injective_maps(n_agents: int, n_goals: int) -> tuple[np.ndarray, np.ndarray]:
    """Every injective map agents -> goals, (P, N) int64, in lexicographic order, and the same
    maps as flat indices into a row-major (N, G) cost matrix."""
    maps = list(itertools.permutations(range(n_goals), n_agents))
    maps = np.asarray(maps, dtype=np.int64).reshape(len(maps), n_agents)
    return maps, np.arange(n_agents, dtype=np.int64)[None, :] * n_goals + maps


# Largest (problems x maps) whose lexicographic minimum is found with one np.lexsort; above
# it the column-by-column elimination is cheaper (both give the first minimal map).
MAX_LEXSORT = 1024


def fair_assignment_batch(cost: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
    """Lexicographic min-max fair assignment of a batch of problems, (B, N) goal indices.

    ``cost`` (B, N, G) with G >= N; ``allowed`` (B, N, G) bool, or None (everything allowed):
    a row with one allowed goal is pinned to it (a finished agent on the goal it holds) and
    does not count in the comparison; the other rows may take any goal that one of them is
    allowed. Every problem must have an injective map inside the allowed edges.

    The answer is always exactly :func:`~pymunk_fair.assignment.fair_assignment` of each problem
    restricted to its free rows and columns. Problems whose allowed costs are pairwise distinct
    (then the optimum is unique) are solved together: by the compiled kernel of
    :mod:`~pymunk_fair.fair_kernel` when numba is installed, else, up to a few agents, by
    enumerating every injective map at once. The rest (equal costs, or too many agents to
    enumerate without numba) are solved one by one with the reference solver itself.
    """
    cost = np.asarray(cost, dtype=np.float64)
    b, n, g = cost.shape
    goals = np.zeros((b, n), dtype=np.int64)
    if allowed is None:
        return fair_goals(cost, None, None, goals)
    pinned = _sum(allowed, axis=2) == 1  # rows whose goal is fixed
    pb, pi = np.nonzero(pinned)
    goals[pb, pi] = allowed[pb, pi].argmax(axis=1)
    return fair_goals(cost, ~pinned, (allowed & ~pinned[:, :, None]).any(axis=1), goals)


def fair_goals(
    cost: np.ndarray, active: np.ndarray | None, free: np.ndarray | None, goals: np.ndarray
) -> np.ndarray:
    """:func:`fair_assignment_batch` given as masks: ``cost`` (B, N, G) float64; ``active``
    (B, N) the rows to assign and ``free`` (B, G) the goals they may take (None: all);
    ``goals`` (B, N) int64 holds the goals of the other rows and receives the answer (it is
    returned)."""
    b, n, g = cost.shape
    if fair_kernel.AVAILABLE and g <= fair_kernel.MAX_GOALS:
        if active is None:
            active, free = _all_true(b, n), _all_true(b, g)
        unsolved = ~fair_kernel.fair_assignment_distinct(cost, active, free, goals)
    elif math.perm(g, n) * n <= MAX_ENUMERATION:
        unsolved = _enumerated_fair(cost, active, free, goals)
    else:
        unsolved = np.ones(b, dtype=bool)
    if not unsolved.any():
        return goals
    for k in np.flatnonzero(unsolved).tolist():
        if active is None:
            goals[k] = fair_assignment(cost[k].copy())
            continue
        rows = np.flatnonzero(active[k])
        if rows.size:
            cols = np.flatnonzero(free[k])
            goals[k, rows] = cols[fair_assignment(cost[k][np.ix_(rows, cols)])]
    return goals


def _enumerated_fair(
    cost: np.ndarray, active: np.ndarray | None, free: np.ndarray | None, goals: np.ndarray
) -> np.ndarray:
    """:func:`fair_goals` without numba: write the fair map of every problem with distinct
    free costs into ``goals`` by comparing all injective maps at once; returns the (B,) mask
    of the problems with equal costs (left to the caller)."""
    b, n, g = cost.shape
    maps, flat_maps = _injective_maps(n, g)  # (P, N)
    flat_cost = cost.reshape(b, n * g)
    if active is None:  # nothing pinned, nothing forbidden: the costs themselves
        per_map = flat_cost[:, flat_maps]  # (B, P, N)
        free_cost = flat_cost
    else:
        usable = active[:, :, None] & free[:, None, :]
        held = ~active[:, :, None] & (np.arange(g)[None, None, :] == goals[:, :, None])
        # Rows that keep their goal get distinct negative costs below every real one: the
        # same in every valid map, they sort to the end of the descending vector and never
        # decide a comparison.
        masked = np.where(usable, cost, np.inf)
        masked = np.where(held, -1.0 - np.arange(n)[None, :, None], masked)
        per_map = masked.reshape(b, n * g)[:, flat_maps]
        free_cost = np.where(usable, cost, np.nan).reshape(b, n * g)
    desc = np.sort(per_map, axis=2)[:, :, ::-1]
    # The lexicographically smallest descending vector, the first such map on ties.
    if b * len(maps) <= MAX_LEXSORT:
        # Stable: equal vectors keep map order, so the first row is the first minimal map.
        best_map = np.lexsort(desc.transpose(2, 0, 1)[::-1], axis=-1)[:, 0]
    else:
        candidate = np.ones(desc.shape[:2], dtype=bool)
        for c in range(n):
            column = desc[:, :, c]
            best = _min(np.where(candidate, column, np.inf), axis=1)
            candidate &= column == best[:, None]
        best_map = candidate.argmax(axis=1)
    goals[:] = maps[best_map]
    # Equal allowed costs (free rows only): the optimum may not be unique.
    ordered = np.sort(free_cost, axis=1)  # NaN last
    return (ordered[:, 1:] == ordered[:, :-1]).any(axis=1)


class Core:
    """B worlds of one scenario: state arrays with a leading env axis and the step.

    Env k is reset with :meth:`reset_env` (its own random generator: placement, obstacle
    phases and a random assignment are drawn from it); :meth:`step` advances every env with
    forces (B, N, 2); :meth:`observe` gives the observations of the current state.

    State (rows are envs): ``pos``/``vel`` (B, N, 2), ``path_length`` (B, N), ``finished``,
    ``held`` (target index or -1), ``arrival_step`` (-1: not arrived), ``assigned`` (every
    agent's target: the held one once finished), ``last_collisions`` (B, N); ``step_count``,
    ``collisions_total``, ``n_finished`` (B,); formations: ``shape_ok`` (B, N) and
    ``shape_since`` (B,) (first step of the current all-pass run, -1: none).
    """

    def __init__(self, scenario: Scenario, num_envs: int = 1) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: expected at least 1, got {num_envs}")
        self.scenario = sc = scenario
        self.num_envs = b = num_envs
        self.n_agents = n = sc.n_agents
        self.n_targets = g = sc.n_goals
        self.is_formation = sc.formation is not None
        n_goal_nodes = formation_mod.landmark_count(sc.formation) if self.is_formation else g
        self.sizes = GraphSizes(n, n_goal_nodes, sc.n_obstacles, sc.n_walls)
        # The worlds' pymunk.batch records live in one bank, so that each substep writes and
        # reads the agents of all worlds at once.
        bank = RecordBank(b, n)
        self.worlds = [World(sc, bank, k) for k in range(b)]
        bank.worlds = self.worlds
        first = self.worlds[0]
        self.moving_obstacles = first.moving_obstacles and sc.n_obstacles > 0
        self.force = sc.world.force * sc.agents.mass
        self.force_table = DIRECTIONS * self.force  # row a: the force of discrete action a
        self.builder = bd = ObservationBuilder(
            self.sizes, sc.observation.sensing_radius, sc.observation.ego_goals,
            sc.observation.first_goal, n_targets=g,
            goal_nodes_are_targets=not self.is_formation, num_envs=b,
        )
        r = sc.agents.radius
        # One collision threshold per distance column up to the walls (goal nodes: -inf).
        self.hit_threshold = np.full(bd.w0, -np.inf)
        self.hit_threshold[: bd.g0] = sc.collision.agent_factor * 2 * r
        # Each obstacle with its own radius (obstacle groups may differ).
        self.hit_threshold[bd.o0 : bd.w0] = sc.collision.obstacle_factor * (
            r + first.obstacle_radius
        )
        # An agent does not hit itself: False on the diagonal of the agent block.
        self._not_self = ~np.eye(n, bd.w0, dtype=bool)
        # Flat index of (env, agent, first target column) in the distances (B, N, C): a
        # target's distance is one take (the same elements as fancy indexing).
        self._target_base = (
            np.arange(b * n, dtype=np.int64).reshape(b, n) * bd.n_columns + bd.target_cols.start
        )
        self._finish_needs_shape = self.is_formation and sc.formation.finish_requires_shape
        # formation.phase: turning: the ring's expected positions follow the agents' smallest
        # polar angle at every step.
        form = sc.formation
        self._turning = self.is_formation and getattr(form, "phase", None) == "turning"
        self._ring_centre = np.zeros((b, 2))
        # observation.formation_target: assigned: slot 1 is a central min-sum assignment.
        self._assigned_target = (
            self.is_formation and sc.observation.formation_target == "assigned"
        )
        self.pos = np.zeros((b, n, 2))
        self.vel = np.zeros((b, n, 2))
        self.path_length = np.zeros((b, n))
        self.finished = np.zeros((b, n), dtype=bool)
        self.n_finished = np.zeros(b, dtype=np.int64)
        self.held = np.full((b, n), -1, dtype=np.int64)
        self.arrival_step = np.full((b, n), -1, dtype=np.int64)
        self.assigned = np.full((b, n), -1, dtype=np.int64)
        self.fixed_assignment = np.zeros((b, n), dtype=np.int64)
        self.last_collisions = np.zeros((b, n), dtype=np.int64)
        self.step_count = np.zeros(b, dtype=np.int64)
        self.collisions_total = np.zeros(b, dtype=np.int64)
        self.wall_half = np.zeros((b, sc.n_walls))
        self.shape_ok = np.ones((b, n), dtype=bool)
        self.shape_since = np.full(b, -1, dtype=np.int64)
        # The reference's formation metrics: each agent's first step on the shape (-1: not
        # yet) and its path length then.
        self.shape_first_step = np.full((b, n), -1, dtype=np.int64)
        self.shape_path_length = np.zeros((b, n))
        self.fairness: np.ndarray | None = None  # F of the last step's path lengths (B,)
        # Whether any agent of any env has finished: until then (most steps of most episodes)
        # every mask below is all-true or all-false, and the step skips the work they select.
        self.any_finished = False
        self.layouts: list[Layout | None] = [None] * b
        self.shape_tests: list[formation_mod.ShapeTest | None] = [None] * b
        self._shape_starts: np.ndarray | None = None
        self._shape_ends: np.ndarray | None = None
        self._env_index = np.arange(b)
        self._agent_index = np.arange(n)

    # ------------------------------------------------------------------------------ reset
    def reset_env(self, k: int, rng: np.random.Generator) -> None:
        """A new episode for env ``k``, drawn from ``rng`` (placement, the world's random
        obstacle phases, then a random assignment). A placement that gives up is retried with
        the generator's next draws (:func:`~pymunk_fair.placement.place_episode`); the
        layout's ``retries`` and the world's ``placement_retries`` count them."""
        sc = self.scenario
        n = self.n_agents
        layout = place_episode(sc, rng)
        world = self.worlds[k]
        world.build(layout, rng)
        self.layouts[k] = layout
        if sc.reward.assignment == "random":
            self.fixed_assignment[k] = random_assignment(n, self.n_targets, rng)
        self.path_length[k] = 0.0
        self.finished[k] = False
        self.n_finished[k] = 0
        self.held[k] = -1
        self.arrival_step[k] = -1
        self.last_collisions[k] = 0
        self.step_count[k] = 0
        self.collisions_total[k] = 0
        # The world's agent arrays are rows of the batch's from now on.
        self.pos[k] = world.agent_pos
        self.vel[k] = world.agent_vel
        world.agent_pos = self.pos[k]
        world.agent_vel = self.vel[k]
        self.wall_half[k] = world.wall_thickness / 2.0
        self.builder.reset_env(
            k,
            targets=layout.targets,
            goal_nodes=layout.landmarks if self.is_formation else layout.targets,
            obstacle_pos=world.obstacle_pos,
            obstacle_vel=world.obstacle_vel,
            wall_starts=world.wall_starts,
            wall_ends=world.wall_ends,
        )
        rows = slice(k, k + 1)
        dist = self.builder.update(self.pos[rows], rows)
        if self.is_formation:
            # The shape's success test for this episode (fixed landmarks, expected positions).
            test = formation_mod.shape_test(
                sc.formation, layout.landmarks, expected=layout.targets, n_agents=n
            )
            self.shape_tests[k] = test
            if self._shape_starts is None:  # every episode has the same number of segments
                self._shape_starts = np.zeros((self.num_envs, *test.starts.shape))
                self._shape_ends = np.zeros((self.num_envs, *test.ends.shape))
                self._shape_rule = (test.band, test.low, test.high)
            self._ring_centre[k] = layout.landmarks[0]
            self._shape_starts[k] = test.starts
            self._shape_ends[k] = test.ends
            ok = test.passes(world.agent_pos)
            self.shape_ok[k] = ok
            self.shape_since[k] = 0 if ok.all() else -1
            self.shape_first_step[k] = np.where(ok, 0, -1)
            self.shape_path_length[k] = 0.0
        target_dist = dist[:, :, self.builder.target_cols]
        self.any_finished = bool(self.n_finished.any())
        self.assigned[k] = self._assign(target_dist, ~self.finished[rows], rows, False)[0]

    # ------------------------------------------------------------------------------ step
    def step(self, forces: np.ndarray) -> StepResult:
        """Advance every env one step with ``forces`` (B, N, 2) (finished agents' are
        ignored). Updates the state; call :meth:`observe` for the observations."""
        sc = self.scenario
        rw = sc.reward
        any_finished = self.any_finished  # before this step
        active = ~self.finished
        self.pos, self.vel, travelled = step_worlds(
            self.worlds, forces, self.pos, self.vel, self.finished, any_finished
        )
        for k, world in enumerate(self.worlds):
            # Rows of the batch's fresh arrays (freezing an agent zeroes its world's velocity
            # row, which is the batch's row too).
            world.agent_pos = self.pos[k]
            world.agent_vel = self.vel[k]
        self.path_length += travelled
        self.step_count += 1
        if self.moving_obstacles:
            self.builder.set_obstacles(
                slice(None),
                np.stack([w.obstacle_pos for w in self.worlds]),
                np.stack([w.obstacle_vel for w in self.worlds]),
            )
        if self._turning:
            self.builder.set_targets(slice(None), formation_mod.ring_positions(
                self._ring_centre, sc.formation.radius, self.pos))
        dist = self.builder.update(self.pos)
        if self.is_formation:
            band, low, high = self._shape_rule
            self.shape_ok = ok = formation_mod.shape_test_passes(
                self._shape_starts, self._shape_ends, self.pos, band, low, high
            )
            self.shape_since = np.where(
                ok.all(axis=1),
                np.where(self.shape_since < 0, self.step_count, self.shape_since),
                -1,
            )
            first_pass = ok & (self.shape_first_step < 0)
            if first_pass.any():
                self.shape_first_step = np.where(
                    first_pass, self.step_count[:, None], self.shape_first_step
                )
                self.shape_path_length = np.where(
                    first_pass, self.path_length, self.shape_path_length
                )
        collisions = self._collisions(dist)
        target_dist = dist[:, :, self.builder.target_cols]
        assigned = self._assign(target_dist, active, slice(None), any_finished)
        # formation.finish_requires_shape: only agents that pass the shape test may finish.
        may_finish = active & self.shape_ok if self._finish_needs_shape else active
        if sc.episode.finish_on == "assigned":
            # Every agent's assigned target (a finished one's is the target it holds) is the
            # goal of its distance term, and finishing tests the same distance.
            goal_dist = dist.take(self._target_base + assigned)
            newly = (goal_dist < sc.goals.threshold) & may_finish
            any_new = bool(newly.any())
            if any_new:
                self.held = np.where(newly, assigned, self.held)
        else:
            newly = self._finish_any_free(target_dist, may_finish)
            any_new = bool(newly.any())
            goal_of = np.where(newly, self.held, assigned)
            safe = np.where(goal_of >= 0, goal_of, 0)
            goal_dist = dist.take(self._target_base + safe)

        # Rewards of agents active at the start of the step (paper eq. 4).
        dist_term = -rw.distance_scale * goal_dist
        # F of this step's path lengths (the infos' metrics reuse it).
        self.fairness = fairness = fairness_indices(self.path_length, rw.fairness_epsilon)
        r_fair = 0.0
        if rw.fairness_reward:
            r_fair = np.array([
                fairness_reward(f, rw.fairness_lambda, rw.fairness_shift)
                for f in fairness.tolist()
            ])[:, None]
        kappa = collisions
        if rw.collision_mode != "count":
            kappa = (kappa > 0).astype(np.float64)
        reward = dist_term + r_fair + newly * rw.goal_reward - kappa * rw.collision_penalty
        if rw.clip is not None:
            reward = np.clip(reward, rw.clip[0], rw.clip[1])
        if any_finished:
            reward = np.where(active, reward, 0.0)

        if any_new:
            for k, i in zip(*np.nonzero(newly), strict=True):
                self.worlds[k].freeze(int(i))  # zeroes the velocity row the observation shows
            self.finished |= newly
            self.arrival_step = np.where(newly, self.step_count[:, None], self.arrival_step)
            self.n_finished = _sum(self.finished, axis=1, dtype=np.int64)
            self.any_finished = True
        # (assigned is a fresh array: a finished agent's entry is the target it holds.)
        self.assigned = np.where(self.finished, self.held, assigned) if self.any_finished else assigned
        return StepResult(
            reward=reward,
            active=active,
            newly=newly,
            all_done=self.n_finished == self.n_agents,
            time_up=self.step_count >= sc.episode.length,
        )

    def _collisions(self, dist: np.ndarray) -> np.ndarray:
        """Collisions of every agent at this step (B, N): agents, obstacles and walls touched;
        adds each env's contacts to ``collisions_total``."""
        n, w0 = self.n_agents, self.builder.w0
        # Agents and obstacles in one comparison: a threshold per distance column (the
        # goal-node columns in between get -inf, they never hit).
        hits = dist[:, :, :w0] < self.hit_threshold
        hits &= self._not_self  # an agent does not hit itself
        touching = bool(hits.any())
        counts = _sum(hits, axis=2, dtype=np.int64)
        n_walls = self.sizes.n_walls
        if n_walls:
            sc = self.scenario
            gap = dist[:, :, w0 : w0 + n_walls] - self.wall_half[:, None, :] - sc.agents.radius
            near = gap < sc.collision.wall_margin
            if near.any():
                counts += _sum(near, axis=2, dtype=np.int64)
                touching = True
        self.last_collisions = counts
        if touching:  # (no contact anywhere: every count is 0, the totals stay)
            # Agent pairs are counted twice (the distances are symmetric), other contacts once.
            agent_total = _sum(hits[:, :, :n].reshape(self.num_envs, -1), axis=1, dtype=np.int64)
            self.collisions_total += agent_total // 2 + _sum(counts, axis=1) - agent_total
        return counts

    def _assign(
        self, target_dist: np.ndarray, active: np.ndarray, rows: slice, any_finished: bool,
        kind: str | None = None,
    ) -> np.ndarray:
        """Every agent's target under the scenario's assignment (or ``kind``; the held one if
        finished), for envs ``rows``; ``target_dist`` (B', N, G), ``active`` (B', N);
        ``any_finished``: some agent of these envs has finished (otherwise every agent is
        active and every target free, and the masks are skipped). Returns a fresh array."""
        kind = kind or self.scenario.reward.assignment
        if not any_finished:
            if kind == "random":
                return self.fixed_assignment[rows].copy()
            if kind == "none":
                return target_dist.argmin(axis=2)
            if kind == "fair":
                return fair_assignment_batch(target_dist)
            out = np.empty(target_dist.shape[:2], dtype=np.int64)
            for k in range(out.shape[0]):
                out[k] = optimal_assignment(target_dist[k].copy())
            return out
        held = self.held[rows]
        if kind == "random":
            return np.where(active, self.fixed_assignment[rows], held)
        b = held.shape[0]
        occupied = np.zeros((b, self.n_targets), dtype=bool)
        any_done = ~active.all(axis=1)
        hb, hi = np.nonzero(held >= 0)
        occupied[hb, held[hb, hi]] = True
        if kind == "none":  # nearest free target
            masked = np.where(occupied[:, None, :], np.inf, target_dist)
            return np.where(active, masked.argmin(axis=2), held)
        if kind == "fair":
            return fair_goals(target_dist, active, ~occupied, held.copy())
        out = held.copy()
        for k in range(b):
            if not any_done[k]:
                out[k] = optimal_assignment(target_dist[k].copy())
                continue
            act = np.flatnonzero(active[k])
            free = np.flatnonzero(~occupied[k])
            if act.size:
                out[k, act] = free[optimal_assignment(target_dist[k][np.ix_(act, free)])]
        return out

    def _finish_any_free(self, target_dist: np.ndarray, active: np.ndarray) -> np.ndarray:
        """``finish_on: any_free_goal``, per env (:func:`claim_free_goals`); ``active``
        (B, N): the agents that may finish."""
        thr = self.scenario.goals.threshold
        newly = np.zeros_like(active)
        for k in range(self.num_envs):
            held = self.held[k]
            free_mask = np.ones(self.n_targets, dtype=bool)
            free_mask[held[held >= 0]] = False
            claim_free_goals(target_dist[k], np.flatnonzero(active[k]), np.flatnonzero(free_mask),
                             thr, newly[k], held)
        return newly

    # ------------------------------------------------------------------------------ outputs
    def observe(self, rows: slice = slice(None)) -> ObservationBatch:
        """Observations of envs ``rows`` in their current state (leading env axis)."""
        first = self.observed_targets(rows) if self._assigned_target else None
        return self.builder.build(self.pos[rows], self.vel[rows], self.held[rows], rows, first)

    def observed_targets(self, rows: slice = slice(None)) -> np.ndarray:
        """Each agent's target under a central min-sum (Hungarian) assignment of the active
        agents to the free targets in the current state, the held one for a finished agent
        (B', N): the first goal slot of ``observation.formation_target: assigned``, whatever
        the reward's assignment."""
        finished = self.finished[rows]
        target_dist = self.builder.dist[rows][:, :, self.builder.target_cols]
        return self._assign(target_dist, ~finished, rows, bool(finished.any()), "optimal")

    def action_masks(self, rows: slice = slice(None)) -> np.ndarray:
        """Legal discrete actions (B', N, 5) int8: a finished agent may only no-op."""
        return MASKS[self.finished[rows].view(np.uint8)]

    def obs_dict(self, batch: ObservationBatch, rows: slice = slice(None)) -> dict[str, np.ndarray]:
        """The stacked observation keyed by :data:`OBS_KEYS` (B', N, ...)."""
        return {
            "ego": batch.ego, "nodes": batch.nodes, "node_mask": batch.node_mask,
            "edge_index": batch.edge_index, "edge_attr": batch.edge_attr,
            "edge_mask": batch.edge_mask, "action_mask": self.action_masks(rows),
        }

    def metrics(self, k: int, fairness: float | None = None) -> dict[str, float]:
        """The paper's metrics (§4.2) of env ``k``'s episode so far (see
        :meth:`~pymunk_fair.env.FairNavEnv.episode_metrics`); ``fairness``: F of the current
        path lengths when the caller has it already."""
        d = self.path_length[k]
        length = self.scenario.episode.length
        n = self.n_agents
        n_arrived = int(self.n_finished[k])
        t = 1.0 if n_arrived < n else float(self.arrival_step[k].max()) / length
        if fairness is None:
            fairness = float(fairness_indices(d[None], self.scenario.reward.fairness_epsilon)[0])
        lengths = d.tolist()
        metrics = {
            "episode_step": float(self.step_count[k]),
            "fairness": fairness,
            # count / n is exactly the float64 mean of the boolean flags.
            "success_rate": n_arrived / n if n else 0.0,
            "time_fraction": t,
            "total_distance": float(_sum(d)),
            "collisions_total": float(self.collisions_total[k]),
            "jain_index": jain_index(d),
            "gini": gini(d),
            "path_length_max": max(lengths) if lengths else 0.0,
            "path_length_min": min(lengths) if lengths else 0.0,
        }
        if self.is_formation:
            # By shape test: the fraction of agents whose current position passes the shape's
            # success test, and the first step from which every agent passes at every step up
            # to now, over the episode length (1 when some agent fails now).
            metrics["shape_success"] = self.shape_ok[k].tolist().count(True) / n
            since = int(self.shape_since[k])
            metrics["shape_time_fraction"] = 1.0 if since < 0 else since / length
            # At the first pass (the reference code's D and T): an agent's path length and
            # time stop at the first step its position passes the shape test; one that never
            # passed counts its whole path and makes T 1.
            first = self.shape_first_step[k]
            passed = first >= 0
            d_pass = np.where(passed, self.shape_path_length[k], d)
            metrics["first_pass_distance"] = float(_sum(d_pass))
            metrics["first_pass_time_fraction"] = (
                float(first.max()) / length if passed.all() else 1.0
            )
            metrics["first_pass_fairness"] = float(
                fairness_indices(d_pass[None], self.scenario.reward.fairness_epsilon)[0]
            )
        return metrics

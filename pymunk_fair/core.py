"""The step, written once: the state of B >= 1 worlds of one scenario in arrays with a leading
env axis, and each step's maths run once for all of them.

:class:`Core` is the single implementation of a step: physics (:func:`~pymunk_fair.world.step_worlds`),
distances, collisions, the goal assignment, finishing, rewards (paper eq. 4), occupancy and the
per-agent graphs (:class:`~pymunk_fair.observation.ObservationBuilder`). The PettingZoo env
(:class:`~pymunk_fair.env.FairNavEnv`) is a core with B = 1 plus the dict API; the vector env
(:class:`~pymunk_fair.vector.VectorEnv`) is the same core with B >= 1 and automatic resets.
What cannot be batched stays a loop over envs: each env owns its own ``pymunk.Space``;
episode resets (placement and building the bodies); the optimal assignment (scipy) and
``finish_on: any_free_goal``. The assignment of all envs is one call of
:func:`~pymunk_fair.assign.assign_goals` (the fair one is one compiled call).

Per step, for an agent i that had not finished before the step::

    r_i = -scale * dist(i, assigned goal) + R_fair + rho_i * R_goal - kappa_i * C

A finished agent is frozen where it finished, its only legal action is no-op and it earns 0.
Every batched operation is elementwise or per row, so env k of a batch gives bit for bit what
it gives alone (``tests/test_batched.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import formation as formation_mod
from .assign import assign_goals, claim_free_goals, optimal_assignment, random_assignment
from .fairness import (
    fairness_indices,
    gini,
    jain_index,
    maxmin_ratio,
    measure_indices,
    measure_reward,
)
from .motion import landmark_position, motion_positions
from .observation import (
    GraphSizes,
    ObservationBatch,
    ObservationBuilder,
    add_noise,
    agent_features,
)
from .placement import Layout, place_episode
from .scenario import Scenario
from .world import RecordBank, World, step_worlds

__all__ = [
    "N_ACTIONS",
    "OBS_KEYS",
    "Core",
    "CoreField",
    "StepResult",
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

_sum = np.add.reduce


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




class Core:
    """B worlds of one scenario: state arrays with a leading env axis and the step.

    Env k is reset with :meth:`reset_env` (its own random generator: placement, obstacle
    phases and a random assignment are drawn from it); :meth:`step` advances every env with
    forces (B, N, 2); :meth:`observe` gives the observations of the current state.

    State (rows are envs): ``pos``/``vel`` (B, N, 2), ``path_length`` (B, N), ``finished``,
    ``held`` (target index or -1), ``arrival_step`` (-1: not arrived), ``assigned`` (every
    agent's target: the held one once finished), ``last_collisions`` (B, N), ``energy``
    (B, N): sum over the agent's steps of |F| dt of its commanded force; ``step_count``,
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
        self.sizes = GraphSizes(n, n_goal_nodes, sc.n_obstacles, sc.n_walls,
                                sc.observation.max_nodes)
        # The worlds' pymunk.batch records live in one bank, so that each substep writes and
        # reads the agents of all worlds at once.
        bank = RecordBank(b, n)
        self.worlds = [World(sc, bank, k) for k in range(b)]
        bank.worlds = self.worlds
        first = self.worlds[0]
        self.moving_obstacles = first.moving_obstacles and sc.n_obstacles > 0
        # agents.groups: every agent its own radius, mass, speed clamp and force, and the
        # agents' physical parameters observed; without groups, the one set of today.
        self.agent_groups = hetero = sc.agents.groups is not None
        if hetero:
            # force (N,): each agent's force of a unit action; force_table (N, 5, 2): row
            # [i, a] the force of agent i's discrete action a.
            self.force = first.agent_max_force.copy()
            self.force_table = DIRECTIONS[None] * self.force[:, None, None]
        else:
            self.force = sc.world.force * sc.agents.mass
            self.force_table = DIRECTIONS * self.force  # row a: the force of discrete action a
        comm = sc.observation.communication
        self.builder = bd = ObservationBuilder(
            self.sizes, sc.observation.sensing_radius, sc.observation.ego_goals,
            sc.observation.first_goal, n_targets=g,
            goal_nodes_are_targets=not self.is_formation, num_envs=b,
            agent_features=agent_features(
                first.agent_radii, first.agent_masses, first.agent_max_speed,
                first.agent_max_force) if hetero else None,
            comm_range=comm.range, delay_steps=comm.delay_steps,
        )
        # observation.communication.drop_probability: None when 0 (nothing drawn).
        self._drop = comm.drop_probability if comm.drop_probability > 0 else None
        # One collision threshold per distance column up to the walls (goal nodes: -inf);
        # with agent groups one row per agent (N, columns), as each has its own radius.
        if hetero:
            r = first.agent_radii[:, None]
            self.hit_threshold = np.full((n, bd.w0), -np.inf)
            # factor x 2 x the mean radius: factor x (r_i + r_j), and bit for bit the
            # threshold without groups when the radii are equal.
            self.hit_threshold[:, : bd.g0] = sc.collision.agent_factor * 2 * (
                (r + first.agent_radii[None, :]) / 2)
            self._agent_radius_column = r  # the wall gaps' radius, per agent
        else:
            r = sc.agents.radius
            self.hit_threshold = np.full(bd.w0, -np.inf)
            self.hit_threshold[: bd.g0] = sc.collision.agent_factor * 2 * r
            self._agent_radius_column = r
        # Each obstacle with its own radius (obstacle groups may differ).
        self.hit_threshold[..., bd.o0 : bd.w0] = sc.collision.obstacle_factor * (
            r + first.obstacle_radius
        )
        # Effort: the energy of the actuation so far, sum over steps of |F| dt (B, N).
        self.energy = np.zeros((b, n))
        self._dt = sc.world.dt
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
        # observation.noise: (ego position, ego velocity, relative position, relative
        # velocity) standard deviations, None when all are 0 (nothing drawn).
        nz = sc.observation.noise
        self._noise = (
            (nz.ego_position, nz.ego_velocity, nz.relative_position, nz.relative_velocity)
            if nz.active else None
        )
        self._init_moving(sc, b, n, g)
        self.pos = np.zeros((b, n, 2))
        self.vel = np.zeros((b, n, 2))
        self.path_length = np.zeros((b, n))
        self.finished = np.zeros((b, n), dtype=bool)
        self.n_finished = np.zeros(b, dtype=np.int64)
        self.held = np.full((b, n), -1, dtype=np.int64)
        self.arrival_step = np.full((b, n), -1, dtype=np.int64)
        self.assigned = np.full((b, n), -1, dtype=np.int64)
        self.fixed_assignment = np.zeros((b, n), dtype=np.int64)
        # reward.assignment_timing: reset: the optimal or fair map of the reset, kept.
        self._assign_at_reset = sc.reward.assignment_timing == "reset"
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
        # reward.fairness: the measure in R_fair and its (threshold, slope), defaults filled.
        self._fair_measure = sc.reward.fairness
        self._fair_threshold, self._fair_slope = sc.reward.fairness_shaping()
        # Whether any agent of any env has finished: until then (most steps of most episodes)
        # every mask below is all-true or all-false, and the step skips the work they select.
        self.any_finished = False
        self.layouts: list[Layout | None] = [None] * b
        self.shape_tests: list[formation_mod.ShapeTest | None] = [None] * b
        self._shape_starts: np.ndarray | None = None
        self._shape_ends: np.ndarray | None = None
        self._shape_starts0: np.ndarray | None = None  # a moving landmark's at the reset
        self._shape_ends0: np.ndarray | None = None
        self._env_index = np.arange(b)
        self._agent_index = np.arange(n)

    def _init_moving(self, sc: Scenario, b: int, n: int, g: int) -> None:
        """State of moving and appearing targets (all off by default: nothing below is used
        and nothing is drawn unless the scenario asks for it)."""
        form = sc.formation
        #: Targets move (docs/formations.md): no agent finishes; success and the tracking
        #: error are measured at every step under a min-sum assignment.
        self.tracking = sc.targets_move
        self.leader = sc.has_leader
        #: The scripted leader's agent index (-1: none).
        self.leader_agent = li = form.landmark_motion.agent if self.leader else -1
        self._landmark_motion = (
            form.landmark_motion if form is not None and form.landmark_motion.moving else None)
        self._goal_motion = (
            sc.goals.motion if form is None and sc.goals.motion.kind != "static" else None)
        appear = sc.goals.appear
        self._appear = appear if form is None and appear.count else None
        # The agents that take targets and count in the metrics: all but a leader.
        self.followers: slice | np.ndarray = (
            np.delete(np.arange(n), li) if self.leader else slice(None))
        self.n_followers = sc.n_formation_agents if form is not None else n
        self.builder.leader_agent = li
        n_lm = self.sizes.n_goal_nodes if self.is_formation else 0
        if self._landmark_motion is not None:
            self.landmarks_now = np.zeros((b, n_lm, 2))
            self._landmarks0 = np.zeros((b, n_lm, 2))
            self._targets0 = np.zeros((b, g, 2))
            self._landmark_anchor = np.zeros((b, 2))
        if self._goal_motion is not None:
            self._goal_anchor = np.zeros((b, g, 2))
            self._goal_phase = np.zeros((b, g))
        if self._appear is not None:
            #: Step at which each goal appears (0: there from the reset).
            self.appear_step = np.zeros((b, g), dtype=np.int64)
            self.builder.hidden = np.zeros((b, g), dtype=bool)
        if self.tracking:
            self.on_target = np.zeros((b, n), dtype=bool)
            self.on_since = np.full(b, -1, dtype=np.int64)
            self.tracking_now = np.zeros(b)
            self.tracking_series: list[list[float]] = [[] for _ in range(b)]

    def _goal_positions(self, k: int, t: float) -> np.ndarray:
        """Env ``k``'s moving goals at time ``t`` (G, 2) (``goals.motion``, as obstacles)."""
        sc = self.scenario
        return motion_positions(self._goal_motion, self._goal_anchor[k], self._goal_phase[k],
                                t, sc.half_size, sc.goals.radius)

    def _move_targets(self, rows: slice) -> None:
        """Moving landmarks / goals of envs ``rows`` to where they are at their current step;
        the velocities the graph shows are their displacements over the step over dt."""
        sc = self.scenario
        dt = sc.world.dt
        envs = range(self.num_envs)[rows]
        bd = self.builder
        if self._landmark_motion is not None:
            if self.leader:
                # Landmark 0 is the leader itself (where physics put it); the rest of the
                # shape moves as it moved.
                now = self.pos[rows, self.leader_agent]
            else:
                motion, h = self._landmark_motion, sc.half_size
                now = np.stack([
                    landmark_position(motion, self._landmark_anchor[k],
                                      float(self.step_count[k]) * dt, h) for k in envs])
            shift = now - self._landmarks0[rows, 0]
            before = self.landmarks_now[rows].copy()
            moved = self._landmarks0[rows] + shift[:, None, :]
            moved[:, 0] = now  # landmark 0 exactly on its law (or the leader)
            self.landmarks_now[rows] = moved
            bd.move_goal_nodes(rows, moved, (moved - before) / dt)
            if self._turning:
                self._ring_centre[rows] = self.landmarks_now[rows, 0]
            else:
                bd.set_targets(rows, self._targets0[rows] + shift[:, None, :])
            self._shape_starts[rows] = self._shape_starts0[rows] + shift[:, None, :]
            self._shape_ends[rows] = self._shape_ends0[rows] + shift[:, None, :]
        if self._goal_motion is not None:
            before = bd.targets[rows].copy()
            now = np.stack([self._goal_positions(k, float(self.step_count[k]) * dt)
                            for k in envs])
            bd.set_targets(rows, now)
            bd.move_goal_nodes(rows, now, (now - before) / dt)

    def _track(self, rows: slice) -> None:
        """Tracking state of envs ``rows`` after the distances of this step: the min-sum
        assignment of the followers to the targets there (not yet appeared ones excluded),
        their mean distance (the tracking error) and who is on target."""
        sc = self.scenario
        bd = self.builder
        f = self.followers
        dist = bd.dist[rows][:, f, bd.target_cols]  # (B', N', G)
        hidden = bd.hidden[rows] if bd.hidden is not None else None
        assigned_dist = np.empty(dist.shape[:2])
        for j in range(dist.shape[0]):
            cols = np.arange(dist.shape[2]) if hidden is None else np.flatnonzero(~hidden[j])
            cost = dist[j][:, cols]
            goal = optimal_assignment(cost.copy())
            assigned_dist[j] = cost[np.arange(cost.shape[0]), goal]
        error = _sum(assigned_dist, axis=1) / assigned_dist.shape[1]
        on = assigned_dist < sc.goals.threshold
        if self._finish_needs_shape:
            on &= self.shape_ok[rows][:, f]
        self.on_target[rows, f] = on
        steps = self.step_count[rows]
        since = self.on_since[rows]
        self.on_since[rows] = np.where(on.all(axis=1), np.where(since < 0, steps, since), -1)
        self.tracking_now[rows] = error
        for j, k in enumerate(range(self.num_envs)[rows]):
            self.tracking_series[k].append(float(error[j]))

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
            if self.leader:  # the followers' map (the leader's entry is never read)
                self.fixed_assignment[k, self.followers] = random_assignment(
                    n - 1, self.n_targets, rng)
            elif self._appear is not None:  # among the goals there from the start
                self.fixed_assignment[k] = random_assignment(
                    n, self.n_targets - self._appear.count, rng)
            else:
                self.fixed_assignment[k] = random_assignment(n, self.n_targets, rng)
        targets = layout.targets
        if self._goal_motion is not None:
            motion = self._goal_motion
            self._goal_anchor[k] = layout.targets
            if motion.kind == "circular" and motion.random_phase:
                self._goal_phase[k] = rng.uniform(0.0, 2 * np.pi, self.n_targets)
            targets = self._goal_positions(k, 0.0)
        if self._appear is not None:
            appear = self._appear
            late = slice(self.n_targets - appear.count, None)
            if appear.steps is not None:
                self.appear_step[k, late] = appear.steps
            else:
                low, high = appear.between
                self.appear_step[k, late] = rng.integers(low, high + 1, appear.count)
            self.builder.hidden[k] = self.appear_step[k] > 0
        self.path_length[k] = 0.0
        self.energy[k] = 0.0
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
            targets=targets,
            goal_nodes=layout.landmarks if self.is_formation else targets,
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
                sc.formation, layout.landmarks, expected=layout.targets,
                n_agents=self.n_followers,
            )
            self.shape_tests[k] = test
            if self._shape_starts is None:  # every episode has the same number of segments
                self._shape_starts = np.zeros((self.num_envs, *test.starts.shape))
                self._shape_ends = np.zeros((self.num_envs, *test.ends.shape))
                self._shape_rule = (test.band, test.low, test.high)
            self._ring_centre[k] = layout.landmarks[0]
            self._shape_starts[k] = test.starts
            self._shape_ends[k] = test.ends
            if self._landmark_motion is not None:
                if self._shape_starts0 is None:
                    self._shape_starts0 = np.zeros_like(self._shape_starts)
                    self._shape_ends0 = np.zeros_like(self._shape_ends)
                self._shape_starts0[k] = test.starts
                self._shape_ends0[k] = test.ends
                self._landmarks0[k] = layout.landmarks
                self.landmarks_now[k] = layout.landmarks
                self._targets0[k] = layout.targets
                self._landmark_anchor[k] = layout.landmark_anchor
            ok = test.passes(world.agent_pos)
            if self.leader:
                ok[self.leader_agent] = True  # the leader takes no slot: it never fails
            self.shape_ok[k] = ok
            self.shape_since[k] = 0 if ok.all() else -1
            self.shape_first_step[k] = np.where(ok, 0, -1)
            self.shape_path_length[k] = 0.0
        target_dist = dist[:, :, self.builder.target_cols]
        self.any_finished = bool(self.n_finished.any())
        self.assigned[k] = self._assign(target_dist, ~self.finished[rows], rows, False)[0]
        if self._assign_at_reset:  # kept for the episode: _assign reads it as a fixed map
            self.fixed_assignment[k] = self.assigned[k]
        if self.tracking:
            self.tracking_series[k] = []
            self.on_target[k] = False
            self.on_since[k] = -1
            self._track(rows)

    # ------------------------------------------------------------------------------ step
    def step(self, forces: np.ndarray) -> StepResult:
        """Advance every env one step with ``forces`` (B, N, 2) (finished agents' are
        ignored). Updates the state; call :meth:`observe` for the observations."""
        sc = self.scenario
        rw = sc.reward
        any_finished = self.any_finished  # before this step
        active = ~self.finished
        if self.leader:
            # The leader is scripted: its action does not count (its force is dropped, its
            # reward is 0) and it is never active.
            forces = forces.copy()
            forces[:, self.leader_agent] = 0.0
            active[:, self.leader_agent] = False
        # Energy: |F| dt of the force each agent commands (before the physics' gain, which
        # only makes substeps match one integrator step); a finished agent applies none, nor
        # does a scripted leader (its force is dropped above).
        fx, fy = forces[..., 0], forces[..., 1]
        effort = np.sqrt(fx * fx + fy * fy) * self._dt
        self.energy += np.where(active, effort, 0.0) if any_finished else effort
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
        if self._landmark_motion is not None or self._goal_motion is not None:
            self._move_targets(slice(None))
        if self._appear is not None:
            self.builder.hidden = self.appear_step > self.step_count[:, None]
        if self._turning:
            self.builder.set_targets(slice(None), formation_mod.ring_positions(
                self._ring_centre, sc.formation.radius, self.pos[:, self.followers]))
        dist = self.builder.update(self.pos)
        if self.is_formation:
            band, low, high = self._shape_rule
            self.shape_ok = ok = formation_mod.shape_test_passes(
                self._shape_starts, self._shape_ends, self.pos, band, low, high
            )
            if self.leader:
                ok[:, self.leader_agent] = True  # the leader takes no slot: it never fails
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
        # reward.assignment_timing: reset: the map of the reset, read as a fixed map (as RA's).
        assigned = self._assign(target_dist, active, slice(None), any_finished,
                                "random" if self._assign_at_reset else None)
        # formation.finish_requires_shape: only agents that pass the shape test may finish.
        may_finish = active & self.shape_ok if self._finish_needs_shape else active
        if self.tracking:
            # Moving targets: nobody finishes (a frozen agent would be left behind); the
            # distance term measures each agent's assigned target (the leader's: none).
            newly = np.zeros_like(active)
            any_new = False
            safe = np.where(assigned >= 0, assigned, 0)
            goal_dist = dist.take(self._target_base + safe)
            if self.leader:
                goal_dist[:, self.leader_agent] = 0.0
        elif sc.episode.finish_on == "assigned":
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
        lengths = self.path_length[:, self.followers] if self.leader else self.path_length
        self.fairness = fairness = fairness_indices(lengths, rw.fairness_epsilon)
        r_fair = 0.0
        if rw.fairness_reward:
            measure = self._fair_measure
            # cv is F itself; the other measures are computed only when they are the reward's.
            values = fairness if measure == "cv" else measure_indices(lengths, measure)
            r_fair = np.array([
                measure_reward(m, measure, rw.fairness_lambda, self._fair_threshold,
                               self._fair_slope)
                for m in values.tolist()
            ])[:, None]
        kappa = collisions
        if rw.collision_mode != "count":
            kappa = (kappa > 0).astype(np.float64)
        reward = dist_term + r_fair + newly * rw.goal_reward - kappa * rw.collision_penalty
        if rw.clip is not None:
            reward = np.clip(reward, rw.clip[0], rw.clip[1])
        if any_finished or self.leader:
            reward = np.where(active, reward, 0.0)

        if any_new:
            for k in np.flatnonzero(newly.any(axis=1)).tolist():
                # zeroes the velocity rows the observation shows
                self.worlds[k].freeze(*np.flatnonzero(newly[k]).tolist())
            self.finished |= newly
            self.arrival_step = np.where(newly, self.step_count[:, None], self.arrival_step)
            self.n_finished = _sum(self.finished, axis=1, dtype=np.int64)
            self.any_finished = True
        # (assigned is a fresh array: a finished agent's entry is the target it holds.)
        self.assigned = np.where(self.finished, self.held, assigned) if self.any_finished else assigned
        if self.tracking:
            self._track(slice(None))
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
            gap = (dist[:, :, w0 : w0 + n_walls] - self.wall_half[:, None, :]
                   - self._agent_radius_column)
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
        fixed = self.fixed_assignment[rows]
        held = self.held[rows]
        if self.leader:  # the followers take the targets; the leader's entry is -1
            out = np.full(active.shape, -1, dtype=np.int64)
            f = self.followers
            out[:, f] = (assign_goals(kind, target_dist[:, f], fixed=fixed[:, f])
                         if not any_finished else
                         assign_goals(kind, target_dist[:, f], active[:, f], held[:, f],
                                      fixed[:, f]))
            return out
        if self._appear is not None:  # goals not yet appeared cannot be assigned
            blocked = self.builder.hidden[rows]
            if blocked.any():
                return assign_goals(kind, target_dist, active, held, fixed, blocked)
        if not any_finished:
            return assign_goals(kind, target_dist, fixed=fixed)
        return assign_goals(kind, target_dist, active, held, fixed)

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
    def observe(
        self, rows: slice = slice(None), rngs: Sequence[np.random.Generator | None] = ()
    ) -> ObservationBatch:
        """Observations of envs ``rows`` in their current state (leading env axis).

        With ``observation.noise`` or ``observation.communication.drop_probability`` on,
        ``rngs`` (one generator per env of ``rows``, in order: each env's own) draws first the
        dropped links (one ``random((N, N))`` draw per env, [receiver, sender], the diagonal
        unused), then the sensor noise (:func:`~pymunk_fair.observation.add_noise`); with both
        off nothing is drawn and ``rngs`` is not read. Only the observations change: the
        state, the rewards and everything the step decides stay true."""
        first = self.observed_targets(rows) if self._assigned_target else None
        if self._noise is not None or self._drop is not None:
            n_rows = len(self._env_index[rows])
            if len(rngs) != n_rows or any(r is None for r in rngs):
                switch = "observation.noise" if self._noise is not None else (
                    "observation.communication.drop_probability")
                raise ValueError(f"{switch} is on: observe() needs one generator per env of rows")
        link_up = None
        if self._drop is not None:
            n, p = self.n_agents, self._drop
            link_up = np.stack([rng.random((n, n)) >= p for rng in rngs])
        batch = self.builder.build(self.pos[rows], self.vel[rows], self.held[rows], rows, first,
                                   link_up=link_up, steps=self.step_count[rows])
        if self._noise is not None:
            add_noise(batch, self._noise, rngs)
        return batch

    def observed_targets(self, rows: slice = slice(None)) -> np.ndarray:
        """Each agent's target under a central min-sum (Hungarian) assignment of the active
        agents to the free targets in the current state, the held one for a finished agent
        (B', N): the first goal slot of ``observation.formation_target: assigned``, whatever
        the reward's assignment."""
        finished = self.finished[rows]
        target_dist = self.builder.dist[rows][:, :, self.builder.target_cols]
        return self._assign(target_dist, ~finished, rows, bool(finished.any()), "optimal")

    def action_forces(self, actions: np.ndarray) -> np.ndarray:
        """Forces (B, N, 2) of discrete ``actions`` (B, N) (finished agents are sent no-op,
        their only legal action), each agent's with its own force under agent groups."""
        acts = np.where(self.finished, 0, actions)
        if self.agent_groups:
            return self.force_table[self._agent_index, acts]
        return self.force_table[acts]

    def action_masks(self, rows: slice = slice(None)) -> np.ndarray:
        """Legal discrete actions (B', N, 5) int8: a finished agent, or a scripted leader,
        may only no-op."""
        masks = MASKS[self.finished[rows].view(np.uint8)]
        if self.leader:
            masks[:, self.leader_agent] = MASKS[1]
        return masks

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
        f = self.followers
        d = self.path_length[k, f] if self.leader else self.path_length[k]
        length = self.scenario.episode.length
        n = self.n_followers
        if self.tracking:
            # Moving targets: success and time by the min-sum assignment of this step (who is
            # on target now, and since when every follower has been).
            n_arrived = self.on_target[k, f].tolist().count(True)
            since = int(self.on_since[k])
            t = 1.0 if since < 0 else since / length
        else:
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
        # Effort fairness: F of every agent's time t_i (its arrival step over the episode
        # length, 1 while it has not arrived: T's rule per agent) and of its energy E_i; with
        # a scripted leader, of the followers only (as D and F).
        eps = self.scenario.reward.fairness_epsilon
        arrival = self.arrival_step[k, f] if self.leader else self.arrival_step[k]
        times = np.where(arrival >= 0, arrival / length, 1.0)
        energy = self.energy[k, f] if self.leader else self.energy[k]
        both = fairness_indices(np.stack([times, energy]), eps).tolist()
        metrics["fairness_time"] = both[0]
        metrics["fairness_energy"] = both[1]
        metrics["energy_total"] = float(_sum(energy))
        # Every measure reward.fairness can name (cv is "fairness"), whichever the reward uses.
        metrics["fairness_jain"] = metrics["jain_index"]
        metrics["fairness_gini"] = metrics["gini"]
        metrics["fairness_maxmin"] = maxmin_ratio(d)
        if self.is_formation:
            # By shape test: the fraction of agents whose current position passes the shape's
            # success test, and the first step from which every agent passes at every step up
            # to now, over the episode length (1 when some agent fails now).
            metrics["shape_success"] = self.shape_ok[k, f].tolist().count(True) / n
            since = int(self.shape_since[k])
            metrics["shape_time_fraction"] = 1.0 if since < 0 else since / length
            # At the first pass (the reference code's D and T): an agent's path length and
            # time stop at the first step its position passes the shape test; one that never
            # passed counts its whole path and makes T 1.
            first = self.shape_first_step[k, f]
            passed = first >= 0
            d_pass = np.where(passed, self.shape_path_length[k, f], d)
            metrics["first_pass_distance"] = float(_sum(d_pass))
            metrics["first_pass_time_fraction"] = (
                float(first.max()) / length if passed.all() else 1.0
            )
            metrics["first_pass_fairness"] = float(
                fairness_indices(d_pass[None], self.scenario.reward.fairness_epsilon)[0]
            )
        if self.tracking:
            # The tracking error: mean over the episode's states (the reset's included) and
            # at the current step.
            series = self.tracking_series[k]
            metrics["tracking_error"] = math.fsum(series) / len(series)
            metrics["tracking_error_final"] = series[-1]
        return metrics

"""The pymunk physics world: force-controlled double-integrator agents, obstacles and walls.

One env step of ``dt`` seconds is split into ``substeps`` pymunk steps. Velocity damping is
expressed through ``Space.damping`` (velocity retained per second), so a full env step keeps
``1 - damping`` of the velocity whatever the substep count. The applied force is scaled by
``n (1 - a) / (1 - r)`` (``r`` retained per step, ``a = r**(1/n)`` per substep) so that a held
action gives the same per-step velocity map as the reference integrator
``v <- r v + (F/m) dt``: its terminal speed is ``(F/m) dt / (1 - r)`` = 2.0 with the defaults.

Per-body Python access costs far more in pymunk than its physics, so state goes in and out
as float records (:mod:`pymunk_fair._pymunk_fast`, the only module that knows how) and the
numpy arrays held here are the truth between steps.
"""

from __future__ import annotations

import math

import numpy as np
import pymunk

from . import _pymunk_fast as pmf
from .limits import force_gain
from .motion import landmark_position, motion_positions
from .placement import Layout
from .scenario import Scenario

__all__ = ["RecordBank", "World", "step_worlds"]

# Largest number of agents (all envs together) whose speed test runs in Python floats.
_PYTHON_SPEED_TEST = 24
_AGENT_CATEGORY = 0b01
_OBSTACLE_CATEGORY = 0b10
# ShapeFilter is an immutable named tuple: one instance serves every shape.
_AGENT_FILTER = pymunk.ShapeFilter(categories=_AGENT_CATEGORY)
_OBSTACLE_FILTER = pymunk.ShapeFilter(categories=_OBSTACLE_CATEGORY)
# Bodies are created at the first episode and moved into every later episode's space (False:
# created anew every episode; the tests compare the two).
_REUSE_BODIES = True


class RecordBank:
    """The body records of the B worlds of a batch in three shared arrays.

    Row k of each array is world k's storage: ``set`` (B, R + 1, 4) vx, vy, fx, fy;
    ``force`` (B, R + 1, 2) fx, fy; ``get`` (B, R + 1, 4) px, py, vx, vy (R records and the
    spare one). ``agent_rec`` (B, N) is the record of every agent in its world, kept up to date
    by the worlds, and ``spaces`` each world's :class:`~pymunk_fair._pymunk_fast.SpaceRecords`.
    With them :func:`step_worlds` writes the forces and velocities of every world's agents, and
    reads their states back, with one numpy operation per substep instead of one per world;
    the pymunk calls stay one per world. The same records are copied, so the results are the
    same bit for bit. A world built alone has a bank of its own (B = 1).
    """

    def __init__(self, num_worlds: int, n_agents: int) -> None:
        self.num_worlds = num_worlds
        self.n_records: int | None = None
        self.agent_rec = np.zeros((num_worlds, n_agents), dtype=np.int64)
        self.spaces: list[pmf.SpaceRecords | None] = [None] * num_worlds
        # The agents' records as one slice shared by every world (the usual case: the same
        # bodies added in the same order, none frozen), else None. A count of the worlds whose
        # records are that slice keeps each update O(1).
        self.agent_slice: slice | None = None
        self._common: slice | None = None
        self._regular = [False] * num_worlds
        self._n_regular = 0
        self._n_bound = 0  # worlds whose records are set
        self._views: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.worlds: list[World] | None = None  # the batch's list, set by its owner

    def storage(self, k: int, n_records: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World ``k``'s storage for the set, force and get layouts (flat views)."""
        if self.n_records is None:
            self.n_records = n_records
            b = self.num_worlds
            self.set, self.force, self.get = (
                np.zeros((b, n_records + 1, pmf.float_stride(f)))
                for f in (pmf.SET, pmf.SET_FORCE, pmf.GET)
            )
            self._first_record = (np.arange(b, dtype=np.int64) * (n_records + 1))[:, None]
            self._set_rows = self.set.reshape(-1, self.set.shape[2])
            self._force_rows = self.force.reshape(-1, 2)
            self._get_rows = self.get.reshape(-1, self.get.shape[2])
        elif n_records != self.n_records:
            raise RuntimeError(
                f"RecordBank: world {k} has {n_records} bodies, the others {self.n_records}")
        return self.set[k].reshape(-1), self.force[k].reshape(-1), self.get[k].reshape(-1)

    @property
    def ready(self) -> bool:
        """Every world has bound its records (each has been built once)."""
        return self._n_bound == self.num_worlds

    def update(self, k: int, agent_rec: np.ndarray, agent_sel: slice | np.ndarray,
               space: pmf.SpaceRecords) -> None:
        """World ``k``'s agent records (index array and slice-or-index) and space records."""
        self.agent_rec[k] = agent_rec
        if self.spaces[k] is None:
            self._n_bound += 1
        self.spaces[k] = space
        sel = agent_sel if isinstance(agent_sel, slice) else None
        if self._common is None:
            self._common = sel
        regular = sel is not None and sel == self._common
        if regular != self._regular[k]:
            self._regular[k] = regular
            self._n_regular += 1 if regular else -1
        common = self._common if self._n_regular == self.num_worlds else None
        if common != self.agent_slice or self._views is None:
            # Views (B, N, stride) of that slice in the three arrays, made once.
            self._views = (None if common is None else
                           (self.set[:, common], self.force[:, common], self.get[:, common]))
        self.agent_slice = common

    def flat_agents(self) -> np.ndarray:
        """(B, N) row of every agent in the arrays flattened to (B * (R + 1), stride)."""
        return self._first_record + self.agent_rec

    # The agents' records of every world at once: views (B, N, stride) of one slice where
    # every world's agents are that run of records, else gathered by flat index.
    def write_forces(self, applied: np.ndarray) -> None:
        """Every agent's force (B, N, 2) into both layouts that carry forces."""
        views = self._views
        if self.agent_slice is not None:
            views[0][:, :, 2:4] = applied
            views[1][:] = applied
            return
        rows = self.flat_agents().ravel()
        flat = applied.reshape(-1, 2)
        self._set_rows[rows, 2:4] = flat
        self._force_rows[rows] = flat

    def write_velocities(self, vel: np.ndarray, worlds: np.ndarray | None) -> None:
        """The agents' velocities (B, N, 2) into the set layout, of the (B,) bool ``worlds``
        only, or of every world (None)."""
        views = self._views
        if self.agent_slice is not None:
            if worlds is None:
                views[0][:, :, 0:2] = vel
            else:
                views[0][worlds, :, 0:2] = vel[worlds]
        elif worlds is None:
            self._set_rows[self.flat_agents().ravel(), 0:2] = vel.reshape(-1, 2)
        else:
            self._set_rows[self.flat_agents()[worlds].ravel(), 0:2] = (
                vel[worlds].reshape(-1, 2))

    def read_states(self, out: np.ndarray) -> None:
        """Every agent's px, py, vx, vy just read into ``out`` (B, N, 4)."""
        views = self._views
        if self.agent_slice is not None:
            out[:] = views[2]
        else:
            out[:] = self._get_rows[self.flat_agents().ravel()].reshape(out.shape)


class World:
    """Physics of one scenario. Call :meth:`build` with a layout at every episode start.

    Public arrays (float64, world units, seconds):
    ``agent_pos``/``agent_vel`` (N, 2), ``obstacle_pos``/``obstacle_vel`` (O, 2),
    ``frozen`` (N,) bool, ``time`` (seconds since build). Per obstacle, fixed by the scenario
    (obstacles are numbered group after group): ``obstacle_radius`` (O,), ``obstacle_group``
    (O,) int (the index in ``scenario.obstacle_groups``) and ``obstacle_moving`` (O,) bool (a
    kinematic body following its group's motion; otherwise a static circle). Per agent, fixed
    by the scenario (agents are numbered group after group; without ``agents.groups`` every
    entry is the same): ``agent_group`` (N,) int, ``agent_radii``, ``agent_masses``,
    ``agent_max_speed`` and ``agent_max_force`` (N,) (the force of a unit action, newtons).
    """

    def __init__(
        self, scenario: Scenario, bank: RecordBank | None = None, index: int = 0
    ) -> None:
        w = scenario.world
        self.scenario = scenario
        # A batch's shared records (this world is row ``index``), else a bank of its own.
        if bank is None:
            bank, index = RecordBank(1, scenario.n_agents), 0
            bank.worlds = [self]
        self._bank = bank
        self._bank_index = index
        self.n_agents = scenario.n_agents
        self.n_obstacles = scenario.n_obstacles
        self.dt = w.dt
        self.substeps = w.substeps
        self.h = w.dt / w.substeps
        self.max_speed = w.max_speed
        self.agent_radius = scenario.agents.radius
        self.agent_mass = scenario.agents.mass
        # Per agent (agents are numbered group after group; without groups every entry is the
        # agents block's): group index, radius, mass, speed clamp and force of a unit action.
        kinds = scenario.agent_kinds
        self.agent_group = np.repeat(np.arange(len(kinds), dtype=np.int64),
                                     [k.count for k in kinds])
        self.agent_radii, self.agent_masses, self.agent_max_speed, self.agent_max_force = (
            np.array(values, dtype=np.float64)[self.agent_group]
            for values in zip(*[k[1:] for k in kinds], strict=True)
        )
        # Agent groups: the speed clamp is per agent ((N,), broadcast over the batch); without
        # them the one number, whose clamp is tested in Python floats when agents are few.
        if scenario.agents.groups is not None:
            self.max_speed = self.agent_max_speed
        groups = scenario.obstacle_groups
        counts = scenario.obstacle_counts
        self._groups = groups
        self.obstacle_group = np.repeat(np.arange(len(groups), dtype=np.int64), counts)
        self.obstacle_radius = np.array([g.radius for g in groups], dtype=np.float64)[
            self.obstacle_group]
        self.obstacle_moving = np.array(
            [g.motion.kind != "static" for g in groups], dtype=bool)[self.obstacle_group]
        # Slices of each group's obstacles, and the obstacle index of each kinematic body.
        ends = np.cumsum(counts).tolist()
        self._group_slices = [slice(e - c, e) for e, c in zip(ends, counts, strict=True)]
        self._moving_index = np.flatnonzero(self.obstacle_moving)
        self._all_moving = bool(self.obstacle_moving.all())
        self._smallest_obstacle = min(g.radius for g in groups)
        retained = 1.0 - w.damping
        self._space_damping = retained ** (1.0 / w.dt)
        # Force gain that makes n substeps equal one reference integrator step (see module doc).
        self.force_gain = force_gain(w.damping, w.substeps)
        self.moving_obstacles = any(g.motion.kind != "static" for g in groups)
        # formation.landmark_motion kind leader: agent ``leader_agent`` is a kinematic body
        # driven along the motion's path (its force is ignored), anchored at the layout's
        # landmark.
        self.leader = scenario.has_leader
        self._leader_motion = scenario.formation.landmark_motion if self.leader else None
        self.leader_agent = self._leader_motion.agent if self.leader else -1
        self.leader_time = 0.0
        self.space: pymunk.Space | None = None
        self.time = 0.0
        #: Failed placements retried before the episodes built so far (Layout.retries summed).
        self.placement_retries = 0
        #: Agents put back on their side of a wall (see :meth:`_keep_wall_sides`).
        self.wall_guard_count = 0

    # -----------------------------------------------------------------------------------------
    def build(self, layout: Layout, rng: np.random.Generator) -> None:
        """Set up the pymunk space of a new episode for ``layout``.

        Every episode gets a fresh ``pymunk.Space`` (no contact cache, body order or shape ids
        carried over, so episodes stay independent), but the bodies and shapes are created
        once, at the first episode, and moved into each new space: building pymunk objects
        costs about as much as the rest of a reset. They are reset to the state a new body
        has (position, zero velocity, force and angle; a frozen agent dynamic again) and added
        in the same order as at the first episode.
        """
        reuse = self.space is not None and _REUSE_BODIES
        if reuse:
            self.space.remove(*self._shapes, *self._bodies)
        space = pymunk.Space(threaded=False)
        space.iterations = 10
        # pymunk's default slop (0.1 world units) is two agent radii at our scale; allow a
        # small fraction of a radius only, so contacts look and count like contacts.
        space.collision_slop = 0.02 * min(float(self.agent_radii.min()), self._smallest_obstacle)
        space.damping = self._space_damping
        space.gravity = (0.0, 0.0)
        self.space = space
        # The step of this space as the physics step makes it (the C step on the fast path).
        self.space_step = pmf.space_stepper(space)
        self.time = 0.0

        self.obstacle_anchor = np.asarray(layout.obstacles, dtype=np.float64).reshape(-1, 2)
        # Per-obstacle motion parameters drawn once per episode (deterministic from rng),
        # group after group.
        phases = []
        for group, sl in zip(self._groups, self._group_slices, strict=True):
            motion, count = group.motion, sl.stop - sl.start
            if motion.kind == "circular" and motion.random_phase:
                phases.append(rng.uniform(0.0, 2 * math.pi, count))
            else:
                phases.append(np.zeros(count))
        self._phase = phases[0] if len(phases) == 1 else np.concatenate(phases)
        start_pos = (self._motion_positions(0.0) if len(self.obstacle_anchor)
                     else self.obstacle_anchor)
        self.wall_starts = np.asarray(layout.wall_starts, dtype=np.float64).reshape(-1, 2)
        self.wall_ends = np.asarray(layout.wall_ends, dtype=np.float64).reshape(-1, 2)
        self.wall_thickness = np.asarray(layout.wall_thickness, dtype=np.float64).reshape(-1)
        self.placement_retries += layout.retries
        if self.leader:
            self._leader_anchor = np.asarray(layout.landmark_anchor, dtype=np.float64)
            self.leader_time = 0.0
        # Moving obstacles are kinematic: nothing stops them, and one that meets a wall would
        # carry an agent caught in front of it through the wall. With both, every substep
        # keeps each agent's centre on its side of every wall.
        self._wall_guard = ((self.moving_obstacles and len(self.obstacle_anchor) > 0
                             or self.leader) and len(self.wall_starts) > 0)
        if self._wall_guard:
            seg = self.wall_ends - self.wall_starts
            self._wall_dir = seg
            length = np.hypot(seg[:, 0], seg[:, 1])
            self._wall_normal = (np.stack([-seg[:, 1], seg[:, 0]], axis=1)
                                 / np.where(length > 0.0, length, 1.0)[:, None])
            self._wall_offset = (self._wall_normal * self.wall_starts).sum(axis=1)
        if not reuse:
            self._create_bodies(len(start_pos), len(self.wall_starts))
        self._place_bodies(layout.agents, start_pos, moved=reuse)

        self.agent_pos = np.asarray(layout.agents, dtype=np.float64).reshape(-1, 2).copy()
        self.agent_vel = np.zeros_like(self.agent_pos)
        self.obstacle_pos = np.asarray(start_pos, dtype=np.float64).reshape(-1, 2).copy()
        self.obstacle_vel = np.zeros_like(self.obstacle_pos)
        self.frozen = np.zeros(self.n_agents, dtype=bool)
        self._any_frozen = False
        self._refresh_order(new_episode=True)

    def _create_bodies(self, n_obstacles: int, n_walls: int) -> None:
        """The pymunk bodies and shapes of every episode (their places are set per episode)."""
        radii = self.agent_radii.tolist()
        masses = self.agent_masses.tolist()
        self._moments = [pymunk.moment_for_circle(m, 0.0, r)
                         for m, r in zip(masses, radii, strict=True)]
        # One static body owns the static obstacles and the walls; a shape cannot move to
        # another body, so it cannot be a space's own static_body.
        self._static = pymunk.Body(body_type=pymunk.Body.STATIC)
        self.agent_bodies: list[pymunk.Body] = []
        self._agent_shapes: list[pymunk.Circle] = []
        for i in range(self.n_agents):
            if i == self.leader_agent:  # scripted: moved along its path, never pushed
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            else:
                body = pymunk.Body(masses[i], self._moments[i])
            shape = pymunk.Circle(body, radii[i])  # elasticity, friction: Chipmunk's default 0
            shape.filter = _AGENT_FILTER
            self.agent_bodies.append(body)
            self._agent_shapes.append(shape)
        self.obstacle_bodies: list[pymunk.Body] = []
        self._obstacle_shapes: list[pymunk.Circle] = []
        radii = self.obstacle_radius.tolist()
        for k, moving in enumerate(self.obstacle_moving.tolist()[:n_obstacles]):
            if moving:
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                self.obstacle_bodies.append(body)
            shape = pymunk.Circle(body if moving else self._static, radii[k])
            shape.filter = _OBSTACLE_FILTER
            self._obstacle_shapes.append(shape)
        self._wall_shapes = [pymunk.Segment(self._static, (0.0, 0.0), (1.0, 0.0), 0.0)
                             for _ in range(n_walls)]
        self._leader_body = self.agent_bodies[self.leader_agent] if self.leader else None
        self._bodies = [self._static, *self.agent_bodies, *self.obstacle_bodies]
        self._shapes = [*self._agent_shapes, *self._obstacle_shapes, *self._wall_shapes]
        # Body ids (fixed for a body's life) sorted, with the entity each is: agents 0..N-1,
        # then moving obstacles. Reading ``Body.id`` is a Python call per body, so the lookup
        # is made once here, not at every record refresh (one per frozen agent).
        ids = np.array([b.id for b in (*self.agent_bodies, *self.obstacle_bodies)],
                       dtype=np.uintp)
        by_id = np.argsort(ids, kind="stable")
        self._id_keys, self._id_entities = ids[by_id], by_id.astype(np.int64)

    def _place_bodies(self, agents: np.ndarray, obstacles: np.ndarray, moved: bool) -> None:
        """Move the bodies to this episode's places, in their new-body state, into the space
        (``moved``: they come from the last episode's space, so their bias is cleared)."""
        space = self.space
        space.add(self._static)
        masses, moments = self.agent_masses.tolist(), self._moments
        for i, (body, shape, (x, y)) in enumerate(zip(
                self.agent_bodies, self._agent_shapes,
                np.asarray(agents, dtype=np.float64).tolist(), strict=True)):
            if body.body_type != pymunk.Body.DYNAMIC and body is not self._leader_body:
                # frozen in the last episode
                body.body_type = pymunk.Body.DYNAMIC
                body.mass = masses[i]
                body.moment = moments[i]
            body.position = (x, y)
            body.velocity = (0.0, 0.0)
            body.force = (0.0, 0.0)
            body.angle = 0.0
            body.angular_velocity = 0.0
            if moved:
                pmf.clear_bias(body)
            space.add(body, shape)
        for shape, (x, y) in zip(self._obstacle_shapes, obstacles.tolist(), strict=True):
            body = shape.body
            if body is self._static:
                shape.unsafe_set_offset((x, y))
                space.add(shape)
            else:
                body.position = (x, y)
                body.velocity = (0.0, 0.0)
                body.angle = 0.0
                if moved:
                    pmf.clear_bias(body)
                space.add(body, shape)
        for seg, a, b, t in zip(self._wall_shapes, self.wall_starts.tolist(),
                                self.wall_ends.tolist(), self.wall_thickness.tolist(),
                                strict=True):
            seg.unsafe_set_endpoints(a, b)
            seg.unsafe_set_radius(t / 2.0)
            space.add(seg)

    def _refresh_order(self, new_episode: bool = False) -> None:
        """Map batch record order to agents / obstacles (the order changes with body types).

        At a new episode the bodies were added in the same order as at the first one, and
        none is frozen, so the record order is the first episode's: it is kept from then.
        """
        if new_episode and getattr(self, "_episode_order", None) is not None:
            (self._n_records, self._agent_rec, self._obst_rec,
             self._agent_sel) = self._episode_order
            self._records.bind(self.space)
            self._update_bank()
            return
        ids = pmf.body_ids(self.space)
        # Records: the bodies of the space plus one for the static body.
        self._n_records = len(ids)
        # order[rec]: the entity of record rec (-1: the static body, no entity).
        keys = self._id_keys
        at = np.minimum(np.searchsorted(keys, ids), max(len(keys) - 1, 0))
        order = (np.where(keys[at] == ids, self._id_entities[at], -1) if len(keys)
                 else np.full(len(ids), -1, dtype=np.int64))
        recs = np.arange(len(ids), dtype=np.int64)
        self._agent_rec = np.full(self.n_agents, -1, dtype=np.int64)
        self._obst_rec = np.full(len(self.obstacle_bodies), -1, dtype=np.int64)
        agent = (order >= 0) & (order < self.n_agents)
        self._agent_rec[order[agent]] = recs[agent]
        obstacle = order >= self.n_agents
        self._obst_rec[order[obstacle] - self.n_agents] = recs[obstacle]
        # Agents' records as a slice when they are consecutive and in order (the usual case
        # until an agent freezes): slicing is cheaper than fancy indexing, same values.
        first = int(self._agent_rec[0]) if self.n_agents else 0
        consecutive = np.array_equal(self._agent_rec, np.arange(first, first + self.n_agents))
        self._agent_sel: slice | np.ndarray = (
            slice(first, first + self.n_agents) if consecutive else self._agent_rec
        )
        # Three record layouts: (vx, vy, fx, fy) and (fx, fy) to set, (px, py, vx, vy) to get.
        # Zeroed at every refresh, as the record order may have changed; kept across
        # episodes while the number of records stays the same (it is fixed by the scenario).
        records = getattr(self, "_records", None)
        if records is None or records.n_records != self._n_records:
            storage = self._bank.storage(self._bank_index, self._n_records)
            records = self._records = pmf.SpaceRecords(self.space, self._n_records, storage)
        else:
            records.bind(self.space)
        self._set_records = records.set_records
        self._get_records = records.get_records
        if new_episode and _REUSE_BODIES:
            self._episode_order = (self._n_records, self._agent_rec, self._obst_rec,
                                   self._agent_sel)
        self._update_bank()

    def _update_bank(self) -> None:
        """Tell the record bank this world's agent records and space records."""
        self._bank.update(self._bank_index, self._agent_rec, self._agent_sel, self._records)

    # -----------------------------------------------------------------------------------------
    def _motion_positions(self, t: float) -> np.ndarray:
        """Positions of every obstacle at time ``t`` (seconds), shape (O, 2): each group's
        motion law (static obstacles stay at their anchors)."""
        groups = self._groups
        if len(groups) == 1:
            return self._group_positions(groups[0], self.obstacle_anchor, self._phase, t)
        out = self.obstacle_anchor.copy()
        for group, sl in zip(groups, self._group_slices, strict=True):
            if group.motion.kind != "static" and sl.stop > sl.start:
                out[sl] = self._group_positions(
                    group, self.obstacle_anchor[sl], self._phase[sl], t)
        return out

    def _group_positions(
        self, group, anchor: np.ndarray, phase: np.ndarray, t: float
    ) -> np.ndarray:
        """Positions at time ``t`` of the obstacles of one group anchored at ``anchor``."""
        return motion_positions(group.motion, anchor, phase, t, self.scenario.half_size,
                                group.radius)

    def leader_target(self, t: float) -> np.ndarray:
        """Where the scripted leader is at time ``t`` on its path (2,)."""
        return landmark_position(self._leader_motion, self._leader_anchor, t,
                                 self.scenario.half_size)

    # -----------------------------------------------------------------------------------------
    def step(self, forces: np.ndarray) -> np.ndarray:
        """Advance one env step with per-agent ``forces`` (N, 2) (newtons, before the gain).

        Frozen agents ignore their force. Returns the path length each agent travelled during
        the step (N,), integrated over substeps from actual displacements. This is
        :func:`step_worlds` of this world alone.
        """
        forces = np.asarray(forces, dtype=np.float64)
        pos, vel, travelled = step_worlds(
            [self], forces[None], self.agent_pos[None], self.agent_vel[None], self.frozen[None]
        )
        self.agent_pos = pos[0]
        self.agent_vel = vel[0]
        return travelled[0]

    def _push_obstacles(self) -> None:
        """Kinematic velocities that land the moving obstacles exactly on their motion law at
        the end of the next substep (0 for a static obstacle: its target is where it is)."""
        target = self._motion_positions(self.time + self.h)
        self.obstacle_vel = (target - self.obstacle_pos) / self.h
        rec = self._set_records
        if self._all_moving:
            rec[self._obst_rec, 0:2] = self.obstacle_vel
        else:
            rec[self._obst_rec, 0:2] = self.obstacle_vel[self._moving_index]

    def _read_obstacles(self) -> None:
        """Moving obstacles' positions from the records just read."""
        data = self._get_records
        if self._all_moving:
            self.obstacle_pos = data[self._obst_rec, 0:2].copy()
        else:
            pos = self.obstacle_pos.copy()
            pos[self._moving_index] = data[self._obst_rec, 0:2]
            self.obstacle_pos = pos

    def _keep_wall_sides(self, before: np.ndarray, now: np.ndarray) -> None:
        """Undo any substep move that took an agent's centre across a wall's midline.

        ``before`` (N, 4) and ``now`` (N, 4): px, py, vx, vy of every agent before and after
        the substep (``now`` is corrected in place). A substep moves a body along a straight
        line, so its centre crossed a wall's midline exactly when the segment from its old to
        its new centre meets the midline segment. Such an agent goes back to where it was
        with its velocity across that wall removed (all of it at two walls), and the solver's
        position correction is cleared, so the obstacle that pushed it passes over it instead.
        """
        p = before[:, 0:2]
        q = now[:, 0:2]
        normal, offset = self._wall_normal, self._wall_offset
        side_p = p @ normal.T - offset  # (N, W): signed distance of each centre to each line
        side_q = q @ normal.T - offset
        line = side_p * side_q <= 0.0
        if not line.any():  # the usual case: no centre changed sides of any wall's line
            return
        a, e = self.wall_starts, self._wall_dir
        d = q - p

        def cross(u, v):
            return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

        at_a = cross(d[:, None], a[None] - p[:, None])  # the walls' ends seen from the move
        at_b = cross(d[:, None], (a + e)[None] - p[:, None])
        crossed = line & (side_p != 0.0) & (at_a * at_b <= 0.0)
        if not crossed.any():
            return
        for i in np.flatnonzero(crossed.any(axis=1)).tolist():
            if i == self.leader_agent:  # the scripted leader keeps to its path
                continue
            walls = np.flatnonzero(crossed[i])
            vel = now[i, 2:4].copy()
            if len(walls) == 1:
                n = self._wall_normal[walls[0]]
                vel -= (vel @ n) * n
            else:
                vel[:] = 0.0
            now[i, 0:2] = before[i, 0:2]
            now[i, 2:4] = vel
            body = self.agent_bodies[i]
            body.position = (float(now[i, 0]), float(now[i, 1]))
            body.velocity = (float(vel[0]), float(vel[1]))
            pmf.clear_bias(body)
            self.wall_guard_count += 1

    def freeze(self, *agents: int) -> None:
        """Death masking: stop ``agents`` where they are; others cannot push them but still
        hit them. The record order is refreshed once for all of them (a body that changes type
        moves in the space's records)."""
        for agent in agents:
            body = self.agent_bodies[agent]
            body.body_type = pymunk.Body.KINEMATIC
            body.velocity = (0.0, 0.0)
            self.agent_vel[agent] = 0.0
            self.frozen[agent] = True
        if agents:
            self._any_frozen = True
            self._refresh_order()


def step_worlds(
    worlds: list[World],
    forces: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    frozen: np.ndarray,
    any_frozen: bool | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One env step of every world of a batch (one scenario): the only physics step.

    ``worlds``: the worlds of one :class:`RecordBank`, in its order (a world built alone is
    its own batch); ``forces`` (B, N, 2) newtons before the gain; ``pos``/``vel`` (B, N, 2):
    the agents' state before the step (the truth between steps); ``frozen`` (B, N) bool:
    agents that ignore their force and keep zero velocity; ``any_frozen``: whether some agent
    is frozen, when the caller knows (otherwise computed). The pymunk calls stay one per world
    and substep; the numpy work (speed clamp, path lengths) runs once for the batch. Returns
    fresh ``pos``, ``vel`` (B, N, 2) and the path length each agent travelled (B, N),
    integrated over substeps from actual displacements. Obstacles that move follow their
    motion law substep by substep (each world's ``obstacle_pos``/``obstacle_vel``).
    """
    b, n = forces.shape[:2]
    first = worlds[0]
    bank = _bank_of(worlds)
    substeps, h, max_speed = first.substeps, first.h, first.max_speed
    moving = first.moving_obstacles
    leader = first.leader
    if leader:
        vel = vel.copy()  # its leader column is rewritten every substep
    if any_frozen is None:
        any_frozen = bool(frozen.any())
    applied = forces * first.force_gain
    if any_frozen:
        frozen_env = frozen.any(axis=1)
        applied[frozen] = 0.0
    bank.write_forces(applied)  # pymunk resets forces after every step: they go every substep
    # hist[s]: (px, py, vx, vy) of every agent after substep s (hist[0]: before the step).
    hist = np.empty((substeps + 1, b, n, 4))
    hist[0, :, :, 0:2] = pos
    # pymunk holds the velocities we read back, except at the first substep and where a
    # clamp or a freeze changed ours (``changed`` (B,) bool, None: no world): only then are
    # they written, the other worlds only get their forces (the same values written again
    # would change nothing). Moving obstacles' velocities go into the same records, so with
    # them every world writes every substep.
    write_all = True
    changed: np.ndarray | None = None
    every_world, no_world = [True] * b, [False] * b
    for s in range(1, substeps + 1):
        if moving:  # kinematic velocities that land each obstacle on its motion law
            for w in worlds:
                w._push_obstacles()
            write_all = True
        if leader:  # the velocity that lands each leader on its path at the substep's end
            li = first.leader_agent
            before = hist[s - 1, :, li, 0:2]
            for k, w in enumerate(worlds):
                w.leader_time += h
                vel[k, li] = (w.leader_target(w.leader_time) - before[k]) / h
            write_all = True
        if write_all:
            bank.write_velocities(vel, None)
            full = every_world
            write_all = False
        elif changed is None:
            full = no_world
        else:
            bank.write_velocities(vel, changed)
            full = changed.tolist()
        pmf.substep_spaces(bank.spaces, full, h)
        now = hist[s]
        bank.read_states(now)
        if moving:
            _after_obstacle_substep(worlds, hist[s - 1], now, h)
        elif leader:
            for k, w in enumerate(worlds):
                if w._wall_guard:
                    w._keep_wall_sides(hist[s - 1, k], now[k])
        vel = now[..., 2:4]
        changed = _clamp_speeds(now, max_speed, python_test=b * n <= _PYTHON_SPEED_TEST)
        if any_frozen:
            vel[frozen] = 0.0
            changed = frozen_env if changed is None else changed | frozen_env
    if not moving:
        _advance_clocks(worlds, substeps, h)
    travelled = _path_lengths(hist)
    if any_frozen:
        travelled[frozen] = 0.0
    return hist[-1, :, :, 0:2].copy(), hist[-1, :, :, 2:4].copy(), travelled


def _bank_of(worlds: list[World]) -> RecordBank:
    """The record bank whose worlds are ``worlds``, in order, every one built; else an error."""
    bank = worlds[0]._bank
    if bank.worlds is not worlds and bank.worlds != list(worlds):
        raise ValueError("step_worlds: the worlds must be those of one RecordBank, in order")
    if not bank.ready:
        raise RuntimeError("step_worlds: every world must be built (World.build) first")
    return bank


def _clamp_speeds(
    states: np.ndarray, max_speed: float | np.ndarray, python_test: bool
) -> np.ndarray | None:
    """Scale every agent velocity faster than ``max_speed`` down to it, in place.

    ``states`` (B, N, 4): px, py, vx, vy; ``max_speed``: one number, or one per agent (N,)
    (agent groups). Returns the (B,) bool mask of the worlds with a clamped agent, or None
    when none was clamped. ``python_test``: few agents in all, so look for a fast one in
    Python floats first (cheaper than numpy calls there); sqrt(vx*vx + vy*vy) is the same
    IEEE arithmetic as numpy's, so it decides the same.
    """
    per_agent = isinstance(max_speed, np.ndarray)
    if python_test and not per_agent:
        values = states.ravel().tolist()  # px, py, vx, vy, px, py, ...
        for j in range(2, len(values), 4):
            vx = values[j]
            vy = values[j + 1]
            if math.sqrt(vx * vx + vy * vy) > max_speed:
                break
        else:
            return None
    vel = states[..., 2:4]
    speed = np.sqrt(vel[..., 0] * vel[..., 0] + vel[..., 1] * vel[..., 1])
    too_fast = speed > max_speed
    clamped = too_fast.any(axis=1)
    if not clamped.any():
        return None
    # Each clamped agent's own limit (agent groups); the same division as by one number.
    limit = np.broadcast_to(max_speed, speed.shape)[too_fast] if per_agent else max_speed
    vel[too_fast] *= (limit / speed[too_fast])[:, None]
    return clamped


def _after_obstacle_substep(
    worlds: list[World], before: np.ndarray, now: np.ndarray, h: float
) -> None:
    """A substep's end in worlds with moving obstacles: the clocks, the obstacles' positions
    read back, and agents kept on their side of every wall (``now`` (B, N, 4) corrected in
    place from ``before``)."""
    for k, w in enumerate(worlds):
        w.time += h
        w._read_obstacles()
        if w._wall_guard:
            w._keep_wall_sides(before[k], now[k])


def _advance_clocks(worlds: list[World], substeps: int, h: float) -> None:
    """Each world's ``time`` after ``substeps`` substeps of ``h`` (the same additions as one
    per substep)."""
    for w in worlds:
        t = w.time
        for _ in range(substeps):
            t += h
        w.time = t


def _path_lengths(hist: np.ndarray) -> np.ndarray:
    """Path length of every agent over a step (B, N) from its states after each substep
    ``hist`` (S + 1, B, N, 4): |displacement| of every substep, summed in substep order
    (cumsum is a running sum: the same additions as accumulating substep by substep)."""
    step = hist[1:, :, :, 0:2] - hist[:-1, :, :, 0:2]
    step *= step
    lengths = np.sqrt(step[..., 0] + step[..., 1])
    return lengths.cumsum(axis=0)[-1]

"""The pymunk physics world: force-controlled double-integrator agents, obstacles and walls.

One env step of ``dt`` seconds is split into ``substeps`` pymunk steps. Velocity damping is
expressed through ``Space.damping`` (velocity retained per second), so a full env step keeps
``1 - damping`` of the velocity whatever the substep count. The applied force is scaled by
``n (1 - a) / (1 - r)`` (``r`` retained per step, ``a = r**(1/n)`` per substep) so that a held
action gives the same per-step velocity map as the reference integrator
``v <- r v + (F/m) dt``: its terminal speed is ``(F/m) dt / (1 - r)`` = 2.0 with the defaults.

Per-body Python access costs far more in pymunk than its physics, so state goes in and out
through ``pymunk.batch`` (pinned pymunk version: the module is experimental) and the numpy
arrays held here are the truth between steps.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pymunk
import pymunk.batch as pb

from .limits import force_gain
from .placement import Layout
from .scenario import Scenario

__all__ = ["RecordBank", "World", "step_worlds"]

try:  # pymunk.batch's own cffi handles, to call its C iterators without per-call set-up
    from pymunk._chipmunk_cffi import ffi as _ffi
    from pymunk._chipmunk_cffi import lib as _lib

    _GET_FN = _ffi.addressof(_lib, "pmSpaceBodyGetIteratorFuncBatched")
    _SET_FN = _ffi.addressof(_lib, "pmSpaceBodySetIteratorFuncBatched")
    # Only for the pinned version whose batch.py these calls mirror line by line.
    _DIRECT = pymunk.version == "7.4.0" and hasattr(pb.Buffer, "_float_arr")
    # Bodies move from episode to episode only where their bias velocity can be cleared.
    _REUSE = hasattr(_lib, "cpBodyUpdatePosition")
except (ImportError, AttributeError):  # pragma: no cover - other pymunk builds
    _DIRECT = _REUSE = False

# Record layouts (floats per body): get (px, py, vx, vy); set (vx, vy, fx, fy); force (fx, fy).
_GET = pb.BodyFields.POSITION | pb.BodyFields.VELOCITY
_SET = pb.BodyFields.VELOCITY | pb.BodyFields.FORCE
_SET_FORCE = pb.BodyFields.FORCE
# Largest number of agents (all envs together) whose speed test runs in Python floats.
_PYTHON_SPEED_TEST = 24
_AGENT_CATEGORY = 0b01
_OBSTACLE_CATEGORY = 0b10
# ShapeFilter is an immutable named tuple: one instance serves every shape.
_AGENT_FILTER = pymunk.ShapeFilter(categories=_AGENT_CATEGORY)
_OBSTACLE_FILTER = pymunk.ShapeFilter(categories=_OBSTACLE_CATEGORY)


class _BodyRecords:
    """A numpy array of per-body float records, read or written with ``pymunk.batch``.

    ``pb.get_space_bodies`` / ``pb.set_space_bodies`` allocate a C struct and look the iterator
    up on every call; a step makes two such calls per substep. On the pinned pymunk version
    the same C iteration is run directly with the struct built once here (exactly what those
    functions do, see pymunk/batch.py); otherwise the public functions are used.

    ``get`` fills :attr:`records` in place: ``get_space_bodies`` appends into the buffer and
    grows it (realloc) when a push reaches the end of the storage, so the storage has one
    spare record and is never grown (numpy memory is never reallocated by C).
    """

    def __init__(
        self, space: pymunk.Space, fields: pb.BodyFields, n_records: int,
        storage: np.ndarray | None = None,
    ) -> None:
        stride = pb.get_body_layout(fields).float_stride
        self.n_records = n_records
        # ``storage``: a contiguous float64 view of (n_records + 1) * stride floats owned by a
        # RecordBank (one row of its array), else our own.
        self._storage = (np.zeros((n_records + 1) * stride, dtype=np.float64)
                         if storage is None else storage)
        self.records = self._storage[: n_records * stride].reshape(n_records, stride)
        self._fields = fields
        self._buf = pb.Buffer()
        self._buf.set_float_buf(self._storage)
        self._n_floats = n_records * stride
        if _DIRECT:
            data = _ffi.new("pmBatchedData *")
            data.fields = fields.value
            data.floatArray = self._buf._float_arr
            data.intArray = self._buf._int_arr
            self._data = data
        self.bind(space)

    def bind(self, space: pymunk.Space) -> None:
        """Serve ``space`` from now on (a new episode's space); records are zeroed."""
        self._space = space
        if _DIRECT:
            self._c_space = space._space
        self.records[:] = 0.0

    def get(self) -> None:
        """Read every body's fields into :attr:`records` (body iteration order)."""
        if _DIRECT:
            self._buf._float_arr.num = 0  # Buffer.clear()
            _lib.cpSpaceEachBody(self._c_space, _GET_FN, self._data)
        else:
            self._buf.clear()
            pb.get_space_bodies(self._space, self._fields, self._buf)

    def set(self) -> None:
        """Write :attr:`records` into every body (body iteration order)."""
        if _DIRECT:
            arr = self._buf._float_arr
            arr.num = 0  # the iterator reads from the start of the array
            _lib.cpSpaceEachBody(self._c_space, _SET_FN, self._data)
            arr.num = self._n_floats
        else:
            pb.set_space_bodies(self._space, self._fields, self._buf)


class RecordBank:
    """The ``pymunk.batch`` records of the B worlds of a batch in three shared arrays.

    Row k of each array is world k's storage: ``set`` (B, R + 1, 4) vx, vy, fx, fy;
    ``force`` (B, R + 1, 2) fx, fy; ``get`` (B, R + 1, 4) px, py, vx, vy (R records and the
    spare one). ``agent_rec`` (B, N) is the record of every agent in its world, kept up to date
    by the worlds. With them :func:`step_worlds` writes the forces and velocities of every
    world's agents, and reads their states back, with one numpy operation per substep instead
    of one per world; the pymunk calls stay one per world. The same records are copied, so
    the results are the same bit for bit.
    """

    def __init__(self, num_worlds: int, n_agents: int) -> None:
        self.num_worlds = num_worlds
        self.n_records: int | None = None
        self.agent_rec = np.zeros((num_worlds, n_agents), dtype=np.int64)
        # Per world: (C space, then array / C data / float count for set, force and get).
        self.handles: list[tuple | None] = [None] * num_worlds
        # The agents' records as one slice shared by every world (the usual case: the same
        # bodies added in the same order, none frozen), else None. A count of the worlds whose
        # records are that slice keeps each update O(1).
        self.agent_slice: slice | None = None
        self._common: slice | None = None
        self._regular = [False] * num_worlds
        self._n_regular = 0
        self._n_bound = 0  # worlds whose handles are set
        self.worlds: list[World] | None = None  # the batch's list, set by its owner

    def storage(self, k: int, n_records: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World ``k``'s storage for the set, force and get layouts (flat views)."""
        if self.n_records is None:
            self.n_records = n_records
            b = self.num_worlds
            self.set, self.force, self.get = (
                np.zeros((b, n_records + 1, pb.get_body_layout(f).float_stride))
                for f in (_SET, _SET_FORCE, _GET)
            )
            self._first_record = (np.arange(b, dtype=np.int64) * (n_records + 1))[:, None]
        elif n_records != self.n_records:
            raise RuntimeError(
                f"RecordBank: world {k} has {n_records} bodies, the others {self.n_records}")
        return self.set[k].reshape(-1), self.force[k].reshape(-1), self.get[k].reshape(-1)

    @property
    def ready(self) -> bool:
        """Every world has bound its records (each has been built once)."""
        return self._n_bound == self.num_worlds

    def update(self, k: int, agent_rec: np.ndarray, agent_sel: slice | np.ndarray,
               handles: tuple) -> None:
        """World ``k``'s agent records (index array and slice-or-index) and C handles."""
        self.agent_rec[k] = agent_rec
        if self.handles[k] is None:
            self._n_bound += 1
        self.handles[k] = handles
        sel = agent_sel if isinstance(agent_sel, slice) else None
        if self._common is None:
            self._common = sel
        regular = sel is not None and sel == self._common
        if regular != self._regular[k]:
            self._regular[k] = regular
            self._n_regular += 1 if regular else -1
        self.agent_slice = self._common if self._n_regular == self.num_worlds else None

    def flat_agents(self) -> np.ndarray:
        """(B, N) row of every agent in the arrays flattened to (B * (R + 1), stride)."""
        return self._first_record + self.agent_rec


def _clear_bias(body: pymunk.Body) -> None:
    """Zero the body's bias velocities, as in a new body.

    Chipmunk's solver leaves the position-correction (bias) velocity of a step's contacts in
    the body, to be used by the next step's position update; pymunk has no setter for it. A
    position update of zero seconds uses it and zeroes it without moving anything
    (p + (v + v_bias) * 0 = p), so a body moved into a new episode starts as a new one.
    """
    _lib.cpBodyUpdatePosition(body._body, 0.0)


class World:
    """Physics of one scenario. Call :meth:`build` with a layout at every episode start.

    Public arrays (float64, world units, seconds):
    ``agent_pos``/``agent_vel`` (N, 2), ``obstacle_pos``/``obstacle_vel`` (O, 2),
    ``frozen`` (N,) bool, ``time`` (seconds since build). Per obstacle, fixed by the scenario
    (obstacles are numbered group after group): ``obstacle_radius`` (O,), ``obstacle_group``
    (O,) int (the index in ``scenario.obstacle_groups``) and ``obstacle_moving`` (O,) bool (a
    kinematic body following its group's motion; otherwise a static circle).
    """

    def __init__(
        self, scenario: Scenario, bank: RecordBank | None = None, index: int = 0
    ) -> None:
        w = scenario.world
        self.scenario = scenario
        # A batch's shared records (this world is row ``index``), or None: records of its own.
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
        reuse = self.space is not None and _REUSE
        if reuse:
            self.space.remove(*self._shapes, *self._bodies)
        space = pymunk.Space(threaded=False)
        space.iterations = 10
        # pymunk's default slop (0.1 world units) is two agent radii at our scale; allow a
        # small fraction of a radius only, so contacts look and count like contacts.
        space.collision_slop = 0.02 * min(self.agent_radius, self._smallest_obstacle)
        space.damping = self._space_damping
        space.gravity = (0.0, 0.0)
        self.space = space
        # Space.step's Python part checks new bodies' masses and runs the additions, removals
        # and callbacks queued during a step; this package queues none and validates masses
        # in the scenario, so on the pinned version the C step is called directly (same
        # physics, without about a microsecond of Python per substep).
        self.space_step = (partial(_lib.cpSpaceStep, space._space) if _DIRECT
                           else space.step)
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
        # Moving obstacles are kinematic: nothing stops them, and one that meets a wall would
        # carry an agent caught in front of it through the wall. With both, every substep
        # keeps each agent's centre on its side of every wall.
        self._wall_guard = (self.moving_obstacles and len(self.obstacle_anchor) > 0
                            and len(self.wall_starts) > 0)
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
        r = self.agent_radius
        self._moment = pymunk.moment_for_circle(self.agent_mass, 0.0, r)
        # One static body owns the static obstacles and the walls; a shape cannot move to
        # another body, so it cannot be a space's own static_body.
        self._static = pymunk.Body(body_type=pymunk.Body.STATIC)
        self.agent_bodies: list[pymunk.Body] = []
        self._agent_shapes: list[pymunk.Circle] = []
        for _ in range(self.n_agents):
            body = pymunk.Body(self.agent_mass, self._moment)
            shape = pymunk.Circle(body, r)  # elasticity and friction: Chipmunk's default 0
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
        self._bodies = [self._static, *self.agent_bodies, *self.obstacle_bodies]
        self._shapes = [*self._agent_shapes, *self._obstacle_shapes, *self._wall_shapes]

    def _place_bodies(self, agents: np.ndarray, obstacles: np.ndarray, moved: bool) -> None:
        """Move the bodies to this episode's places, in their new-body state, into the space
        (``moved``: they come from the last episode's space, so their bias is cleared)."""
        space = self.space
        space.add(self._static)
        mass, moment = self.agent_mass, self._moment
        for body, shape, (x, y) in zip(self.agent_bodies, self._agent_shapes,
                                       np.asarray(agents, dtype=np.float64).tolist(),
                                       strict=True):
            if body.body_type != pymunk.Body.DYNAMIC:  # frozen in the last episode
                body.body_type = pymunk.Body.DYNAMIC
                body.mass = mass
                body.moment = moment
            body.position = (x, y)
            body.velocity = (0.0, 0.0)
            body.force = (0.0, 0.0)
            body.angle = 0.0
            body.angular_velocity = 0.0
            if moved:
                _clear_bias(body)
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
                    _clear_bias(body)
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
            for io in self._ios:
                io.bind(self.space)
            self._update_bank()
            return
        id_buf = pb.Buffer()
        pb.get_space_bodies(self.space, pb.BodyFields.BODY_ID, id_buf)
        ids = np.frombuffer(id_buf.int_buf(), dtype=np.uintp)
        index = {b.id: i for i, b in enumerate(self.agent_bodies)}
        index.update({b.id: self.n_agents + k for k, b in enumerate(self.obstacle_bodies)})
        # Records: the bodies of the space plus one for the static body.
        self._n_records = len(ids)
        order = np.array([index.get(int(i), -1) for i in ids], dtype=np.int64)
        self._agent_rec = np.full(self.n_agents, -1, dtype=np.int64)
        self._obst_rec = np.full(len(self.obstacle_bodies), -1, dtype=np.int64)
        for rec, who in enumerate(order):
            if 0 <= who < self.n_agents:
                self._agent_rec[who] = rec
            elif who >= self.n_agents:
                self._obst_rec[who - self.n_agents] = rec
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
        ios = getattr(self, "_ios", None)
        if ios is None or ios[0].n_records != self._n_records:
            storage = ((None, None, None) if self._bank is None
                       else self._bank.storage(self._bank_index, self._n_records))
            ios = tuple(_BodyRecords(self.space, f, self._n_records, st)
                        for f, st in zip((_SET, _SET_FORCE, _GET), storage, strict=True))
            self._ios = ios
        else:
            for io in ios:
                io.bind(self.space)
        self._set_io, self._force_io, self._get_io = ios
        self._set_records = self._set_io.records
        self._force_records = self._force_io.records
        if new_episode and _REUSE:
            self._episode_order = (self._n_records, self._agent_rec, self._obst_rec,
                                   self._agent_sel)
        self._update_bank()

    def _update_bank(self) -> None:
        """Tell the batch's record bank this world's agent records and C handles."""
        bank = self._bank
        if bank is None or not _DIRECT:
            return
        set_io, force_io, get_io = self._ios
        bank.update(self._bank_index, self._agent_rec, self._agent_sel, (
            set_io._c_space,
            set_io._buf._float_arr, set_io._data, set_io._n_floats,
            force_io._buf._float_arr, force_io._data, force_io._n_floats,
            get_io._buf._float_arr, get_io._data,
        ))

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
        motion = group.motion
        if motion.kind == "static" or len(anchor) == 0:
            return anchor
        if motion.kind == "linear":
            # Constant velocity folded into the arena (a triangle wave bounces off its edges).
            lo = -self.scenario.half_size + group.radius
            span = 2.0 * (self.scenario.half_size - group.radius)
            raw = anchor + np.asarray(motion.velocity) * t - lo
            period = 2.0 * span
            folded = np.mod(raw, period)
            return lo + np.where(folded > span, period - folded, folded)
        if motion.kind == "circular":
            ang = phase + 2.0 * math.pi * t / motion.period
            return anchor + motion.radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        # waypoints: a closed polyline of absolute points, every obstacle offset from the
        # first point by its anchor so that several obstacles follow the same shape.
        pts = np.asarray(motion.points, dtype=np.float64)
        loop = np.vstack([pts, pts[:1]])
        seg_len = np.linalg.norm(np.diff(loop, axis=0), axis=1)
        total = seg_len.sum()
        s = np.mod(motion.speed * t, total)
        k = int(np.searchsorted(np.cumsum(seg_len), s, side="right"))
        k = min(k, len(seg_len) - 1)
        before = s - (np.cumsum(seg_len)[k] - seg_len[k])
        frac = before / seg_len[k] if seg_len[k] > 0 else 0.0
        point = loop[k] + frac * (loop[k + 1] - loop[k])
        return anchor - pts[0] + point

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
        data = self._get_io.records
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
            if _REUSE:
                _clear_bias(body)
            self.wall_guard_count += 1

    def freeze(self, agent: int) -> None:
        """Death masking: stop ``agent`` where it is; others cannot push it but still hit it."""
        body = self.agent_bodies[agent]
        body.body_type = pymunk.Body.KINEMATIC
        body.velocity = (0.0, 0.0)
        self.agent_vel[agent] = 0.0
        self.frozen[agent] = True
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

    ``forces`` (B, N, 2) newtons before the gain; ``pos``/``vel`` (B, N, 2): the agents' state
    before the step (the truth between steps); ``frozen`` (B, N) bool: agents that ignore
    their force and keep zero velocity; ``any_frozen``: whether some agent is frozen, when the
    caller knows (otherwise computed). The pymunk calls stay one per world and substep
    (``pymunk.batch`` records); the numpy work (speed clamp, path lengths) runs once for the
    batch. Returns fresh ``pos``, ``vel`` (B, N, 2) and the path length each agent travelled
    (B, N), integrated over substeps from actual displacements. Obstacles that move follow
    their motion law substep by substep (each world's ``obstacle_pos``/``obstacle_vel``).
    """
    b, n = forces.shape[:2]
    first = worlds[0]
    substeps, h, max_speed = first.substeps, first.h, first.max_speed
    moving = first.moving_obstacles
    if any_frozen is None:
        any_frozen = bool(frozen.any())
    applied = forces * first.force_gain
    if any_frozen:
        frozen_env = frozen.any(axis=1)
        applied[frozen] = 0.0
    # Few agents in all: the speed test runs in Python floats (cheaper than numpy calls there);
    # sqrt(vx*vx + vy*vy) is the same IEEE arithmetic, so it decides exactly as numpy does.
    python_test = b * n <= _PYTHON_SPEED_TEST
    no_push = [False] * b
    # hist[s]: (px, py, vx, vy) of every agent after substep s (hist[0]: before the step).
    # Path lengths are computed from it once per step instead of once per substep.
    hist = np.empty((substeps + 1, b, n, 4))
    hist[0, :, :, 0:2] = pos
    bank = first._bank
    # A batch whose records share one bank: the agents' records of all worlds are written and
    # read with one numpy operation per substep (moving obstacles keep the per-world path).
    banked = (_DIRECT and not moving and bank is not None and bank.worlds is worlds
              and bank.ready)
    if banked:
        common = bank.agent_slice
        if common is not None:  # views (B, N, stride) of every world's agent records
            set_view, get_view = bank.set[:, common], bank.get[:, common]
            set_view[:, :, 2:4] = applied
            bank.force[:, common] = applied
        else:  # some world's agents are not one run of records: gather by index
            flat = bank.flat_agents()  # (B, N)
            flat_all = flat.ravel()
            set_rows = bank.set.reshape(-1, bank.set.shape[2])
            get_rows = bank.get.reshape(-1, bank.get.shape[2])
            flat_applied = applied.reshape(b * n, 2)
            set_rows[flat_all, 2:4] = flat_applied
            bank.force.reshape(-1, 2)[flat_all] = flat_applied
        handles = bank.handles
        each_body, c_step = _lib.cpSpaceEachBody, _lib.cpSpaceStep
    else:
        handles = []
        for k, w in enumerate(worlds):
            sel = w._agent_sel
            w._set_records[sel, 2:4] = applied[k]
            w._force_records[sel] = applied[k]
            handles.append((w, sel, w._set_records, w._set_io.set, w._force_io.set,
                            w.space_step, w._get_io.get, w._get_io.records))
    # The velocities pymunk holds equal ours except at the first substep, after a clamp,
    # with frozen agents or moving obstacles: only then do they need pushing; otherwise only
    # the forces (which pymunk resets after every step) are set. Writing the same values
    # again would change nothing.
    push = [True] * b
    # The same as a (B,) mask for the bank's writes; None: every world (the first substep).
    push_mask: np.ndarray | None = None
    any_push = True
    for s in range(1, substeps + 1):
        now = hist[s]
        if banked:
            if any_push:
                if common is not None:
                    if push_mask is None:
                        set_view[:, :, 0:2] = vel
                    else:
                        set_view[push_mask, :, 0:2] = vel[push_mask]
                elif push_mask is None:
                    set_rows[flat_all, 0:2] = vel.reshape(b * n, 2)
                else:
                    set_rows[flat[push_mask].ravel(), 0:2] = vel[push_mask].reshape(-1, 2)
            for k, (c_space, set_arr, set_data, set_n, force_arr, force_data, force_n,
                    get_arr, get_data) in enumerate(handles):
                # What _BodyRecords.set / .get and World.space_step do, inlined.
                if push[k]:
                    set_arr.num = 0
                    each_body(c_space, _SET_FN, set_data)
                    set_arr.num = set_n
                else:
                    force_arr.num = 0
                    each_body(c_space, _SET_FN, force_data)
                    force_arr.num = force_n
                c_step(c_space, h)
                get_arr.num = 0
                each_body(c_space, _GET_FN, get_data)
            if common is not None:
                now[:] = get_view
            else:
                now[:] = get_rows[flat_all].reshape(b, n, 4)
        else:
            for k, (w, sel, rec, set_all, set_force, space_step, get, data) in enumerate(
                    handles):
                if moving:
                    w._push_obstacles()
                if push[k] or moving:
                    rec[sel, 0:2] = vel[k]
                    set_all()
                else:
                    set_force()
                space_step(h)
                w.time += h
                get()
                now[k] = data[sel]
                if moving:
                    w._read_obstacles()
                    if w._wall_guard:
                        w._keep_wall_sides(hist[s - 1, k], now[k])
        vel = now[..., 2:4]
        # Speed clamp: sqrt(vx*vx + vy*vy) is the numpy norm of each velocity, bit for bit.
        fast = True
        if python_test:
            fast = False
            values = now.ravel().tolist()  # px, py, vx, vy, px, py, ...
            for j in range(2, 4 * b * n, 4):
                vx = values[j]
                vy = values[j + 1]
                if math.sqrt(vx * vx + vy * vy) > max_speed:
                    fast = True
                    break
        if fast:
            speed = np.sqrt(vel[..., 0] * vel[..., 0] + vel[..., 1] * vel[..., 1])
            too_fast = speed > max_speed
            clamped = too_fast.any(axis=1)
            if clamped.any():
                vel[too_fast] *= (max_speed / speed[too_fast])[:, None]
        if any_frozen:
            vel[frozen] = 0.0
            push_mask = (clamped | frozen_env) if fast else frozen_env
        elif fast:
            push_mask = clamped
        else:  # nothing clamped, nothing frozen: no world pushes
            push, any_push = no_push, False
            continue
        push = push_mask.tolist()
        any_push = bool(push_mask.any())
    if banked:
        for w in worlds:  # the same additions as once per substep in the loop
            t = w.time
            for _ in range(substeps):
                t += h
            w.time = t
    # Path length: |displacement| of every substep, summed in substep order (cumsum is a
    # running sum: the same additions as accumulating substep by substep).
    step = hist[1:, :, :, 0:2] - hist[:-1, :, :, 0:2]
    step *= step
    lengths = np.sqrt(step[..., 0] + step[..., 1])
    travelled = lengths.cumsum(axis=0)[-1]
    if any_frozen:
        travelled[frozen] = 0.0
    return hist[-1, :, :, 0:2].copy(), hist[-1, :, :, 2:4].copy(), travelled

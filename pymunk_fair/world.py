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

import numpy as np
import pymunk
import pymunk.batch as pb

from .placement import Layout
from .scenario import Scenario

__all__ = ["World"]

_GET = pb.BodyFields.BODY_ID | pb.BodyFields.POSITION | pb.BodyFields.VELOCITY
_SET = pb.BodyFields.VELOCITY | pb.BodyFields.FORCE
_AGENT_CATEGORY = 0b01
_OBSTACLE_CATEGORY = 0b10


class World:
    """Physics of one scenario. Call :meth:`build` with a layout at every episode start.

    Public arrays (float64, world units, seconds):
    ``agent_pos``/``agent_vel`` (N, 2), ``obstacle_pos``/``obstacle_vel`` (O, 2),
    ``frozen`` (N,) bool, ``time`` (seconds since build).
    """

    def __init__(self, scenario: Scenario) -> None:
        w = scenario.world
        self.scenario = scenario
        self.n_agents = scenario.n_agents
        self.n_obstacles = scenario.n_obstacles
        self.dt = w.dt
        self.substeps = w.substeps
        self.h = w.dt / w.substeps
        self.max_speed = w.max_speed
        self.agent_radius = scenario.agents.radius
        self.agent_mass = scenario.agents.mass
        self.obstacle_radius = scenario.obstacles.radius
        retained = 1.0 - w.damping
        self._space_damping = retained ** (1.0 / w.dt)
        per_substep = retained ** (1.0 / w.substeps)
        # Force gain that makes n substeps equal one reference integrator step (see module doc).
        self.force_gain = (
            1.0 if retained == 1.0 else w.substeps * (1.0 - per_substep) / (1.0 - retained)
        )
        self.moving_obstacles = scenario.obstacles.motion.kind != "static"
        self.space: pymunk.Space | None = None
        self.time = 0.0

    # -----------------------------------------------------------------------------------------
    def build(self, layout: Layout, rng: np.random.Generator) -> None:
        """Create a fresh pymunk space for ``layout`` (a new space keeps episodes independent)."""
        space = pymunk.Space(threaded=False)
        space.iterations = 10
        space.damping = self._space_damping
        space.gravity = (0.0, 0.0)
        self.space = space
        self.time = 0.0
        r = self.agent_radius
        moment = pymunk.moment_for_circle(self.agent_mass, 0.0, r)
        self.agent_bodies: list[pymunk.Body] = []
        for x, y in layout.agents:
            body = pymunk.Body(self.agent_mass, moment)
            body.position = (float(x), float(y))
            shape = pymunk.Circle(body, r)
            shape.elasticity = 0.0
            shape.friction = 0.0
            shape.filter = pymunk.ShapeFilter(categories=_AGENT_CATEGORY)
            space.add(body, shape)
            self.agent_bodies.append(body)

        self.obstacle_anchor = np.asarray(layout.obstacles, dtype=np.float64).reshape(-1, 2)
        self.obstacle_bodies: list[pymunk.Body] = []
        motion = self.scenario.obstacles.motion
        n_obs = len(self.obstacle_anchor)
        # Per-obstacle motion parameters drawn once per episode (deterministic from rng).
        if motion.kind == "circular":
            self._phase = (
                rng.uniform(0.0, 2 * math.pi, n_obs) if motion.random_phase else np.zeros(n_obs)
            )
        else:
            self._phase = np.zeros(n_obs)
        start_pos = self._motion_positions(0.0) if n_obs else self.obstacle_anchor
        for x, y in start_pos:
            if self.moving_obstacles:
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                body.position = (float(x), float(y))
                shape = pymunk.Circle(body, self.obstacle_radius)
                space.add(body, shape)
                self.obstacle_bodies.append(body)
            else:
                shape = pymunk.Circle(space.static_body, self.obstacle_radius, (float(x), float(y)))
                space.add(shape)
            shape.elasticity = 0.0
            shape.friction = 0.0
            shape.filter = pymunk.ShapeFilter(categories=_OBSTACLE_CATEGORY)

        self.wall_starts = np.asarray(layout.wall_starts, dtype=np.float64).reshape(-1, 2)
        self.wall_ends = np.asarray(layout.wall_ends, dtype=np.float64).reshape(-1, 2)
        self.wall_thickness = np.asarray(layout.wall_thickness, dtype=np.float64).reshape(-1)
        for a, b, t in zip(self.wall_starts, self.wall_ends, self.wall_thickness, strict=True):
            seg = pymunk.Segment(space.static_body, tuple(a), tuple(b), float(t) / 2.0)
            seg.elasticity = 0.0
            seg.friction = 0.0
            space.add(seg)

        self.agent_pos = np.asarray(layout.agents, dtype=np.float64).reshape(-1, 2).copy()
        self.agent_vel = np.zeros_like(self.agent_pos)
        self.obstacle_pos = np.asarray(start_pos, dtype=np.float64).reshape(-1, 2).copy()
        self.obstacle_vel = np.zeros_like(self.obstacle_pos)
        self.frozen = np.zeros(self.n_agents, dtype=bool)
        self._buf = pb.Buffer()
        self._refresh_order()

    def _refresh_order(self) -> None:
        """Map batch record order to agents / obstacles (the order changes with body types)."""
        self._buf.clear()
        pb.get_space_bodies(self.space, pb.BodyFields.BODY_ID, self._buf)
        ids = np.frombuffer(self._buf.int_buf(), dtype=np.uintp)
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
        self._set_records = np.zeros((self._n_records, 4), dtype=np.float64)
        self._set_buf = pb.Buffer()
        self._set_buf.set_float_buf(self._set_records.reshape(-1))

    # -----------------------------------------------------------------------------------------
    def _motion_positions(self, t: float) -> np.ndarray:
        """Positions of moving obstacles at time ``t`` (seconds), shape (O, 2)."""
        motion = self.scenario.obstacles.motion
        anchor = self.obstacle_anchor
        if motion.kind == "static" or len(anchor) == 0:
            return anchor
        if motion.kind == "linear":
            # Constant velocity folded into the arena (a triangle wave bounces off its edges).
            lo = -self.scenario.half_size + self.obstacle_radius
            span = 2.0 * (self.scenario.half_size - self.obstacle_radius)
            raw = anchor + np.asarray(motion.velocity) * t - lo
            period = 2.0 * span
            folded = np.mod(raw, period)
            return lo + np.where(folded > span, period - folded, folded)
        if motion.kind == "circular":
            ang = self._phase + 2.0 * math.pi * t / motion.period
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
        the step (N,), integrated over substeps from actual displacements.
        """
        rec = self._set_records
        agent_rec = self._agent_rec
        travelled = np.zeros(self.n_agents)
        applied = forces * self.force_gain
        applied[self.frozen] = 0.0
        rec[:] = 0.0
        rec[agent_rec, 2:4] = applied
        buf = self._buf
        for _ in range(self.substeps):
            rec[agent_rec, 0:2] = self.agent_vel
            if self.moving_obstacles:
                target = self._motion_positions(self.time + self.h)
                # Kinematic velocity that lands exactly on the motion law at the substep's end.
                self.obstacle_vel = (target - self.obstacle_pos) / self.h
                rec[self._obst_rec, 0:2] = self.obstacle_vel
            pb.set_space_bodies(self.space, _SET, self._set_buf)
            self.space.step(self.h)
            self.time += self.h
            buf.clear()
            pb.get_space_bodies(self.space, _GET, buf)
            data = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(-1, 4)
            new_pos = data[agent_rec, 0:2]
            travelled += np.linalg.norm(new_pos - self.agent_pos, axis=1)
            self.agent_pos = new_pos.copy()
            vel = data[agent_rec, 2:4].copy()
            speed = np.linalg.norm(vel, axis=1)
            too_fast = speed > self.max_speed
            if too_fast.any():
                vel[too_fast] *= (self.max_speed / speed[too_fast])[:, None]
            vel[self.frozen] = 0.0
            self.agent_vel = vel
            if self.moving_obstacles:
                self.obstacle_pos = data[self._obst_rec, 0:2].copy()
        travelled[self.frozen] = 0.0
        return travelled

    def freeze(self, agent: int) -> None:
        """Death masking: stop ``agent`` where it is; others cannot push it but still hit it."""
        body = self.agent_bodies[agent]
        body.body_type = pymunk.Body.KINEMATIC
        body.velocity = (0.0, 0.0)
        self.agent_vel[agent] = 0.0
        self.frozen[agent] = True
        self._refresh_order()

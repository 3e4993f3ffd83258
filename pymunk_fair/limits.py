"""Bounds on what a scenario may ask for, and the rule that keeps bodies from tunnelling.

A scenario is input from a stranger. Every number in it is finite and inside a range in
which the world can be built, reset and stepped with finite observations and rewards; every
count is small enough that an env fits in memory and a step takes well under a second. The
limits are stated here once and quoted in the error messages.

Sizes measured for ``nav3`` scaled to N agents, N goals and N/3 obstacles (arena side grown to
keep the density): 100 agents hold 0.35 GB and step in 0.05 s; 200 agents hold 2.1 GB and step
in 0.24 s; 300 agents hold 6.9 GB. The padded graph observation grows with the cube of the
number of bodies, hence the limit on agents, goals and obstacles together.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field

__all__ = [
    "Coordinate",
    "MAX_AGENTS",
    "MAX_BODIES",
    "MAX_COORDINATE",
    "MAX_GOALS",
    "MAX_OBSTACLES",
    "MAX_WALLS",
    "MAX_WAYPOINTS",
    "Point",
    "TUNNELLING_MARGIN",
    "force_gain",
    "has_bool",
    "substep_travel",
    "tunnelling_problem",
]

MAX_AGENTS = 200
MAX_GOALS = 400
MAX_OBSTACLES = 200
MAX_BODIES = 500  # agents + goals + obstacles
MAX_WALLS = 200
MAX_WAYPOINTS = 1000
#: Largest absolute coordinate, and largest length, in world units.
MAX_COORDINATE = 1.0e4

Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
Point = tuple[Coordinate, Coordinate]


def has_bool(value: Any) -> bool:
    """Whether ``value`` is a bool or a list/tuple holding one (at any depth): fields that
    take numbers refuse ``true``/``false`` with it (pydantic would read them as 1 and 0)."""
    if isinstance(value, bool):
        return True
    if isinstance(value, (list, tuple)):
        return any(has_bool(v) for v in value)
    return False


def force_gain(damping: float, substeps: int) -> float:
    """Gain on the applied force that makes ``substeps`` damped pymunk substeps equal one
    reference integrator step ``v <- (1 - damping) v + (F/m) dt`` (see :mod:`pymunk_fair.world`)."""
    retained = 1.0 - damping
    if retained == 1.0:
        return 1.0
    return substeps * (1.0 - retained ** (1.0 / substeps)) / (1.0 - retained)


def substep_travel(dt: float, substeps: int, speed: float, accel: float, damping: float) -> float:
    """Farthest a body moves in one substep: the speed clamp acts at the end of a substep, so
    the force adds up to ``accel * gain * h`` to ``speed`` before the position moves."""
    h = dt / substeps
    return (speed + accel * force_gain(damping, substeps) * h) * h


#: Share of the geometric tunnelling distance a body may travel in one substep.
TUNNELLING_MARGIN = 0.75


def tunnelling_problem(
    dt: float,
    substeps: int,
    max_speed: float,
    accel: float,
    damping: float,
    obstacle_speed: float,
    agent_radius: float,
    thinnest_wall: float | None,
    obstacle_radius: float | None,
) -> str | None:
    """None when no body can tunnel, else one sentence saying what breaks the rule and the fix.

    A circle of radius ``r`` that is not yet touching a wall of thickness ``t`` crosses the
    wall's midline in one substep, and is then pushed out on the far side, only if it moves
    more than ``r + t/2`` in that substep; against an obstacle of radius ``r_o`` the distance is
    ``r + r_o``. Once in contact the solver removes the velocity into the wall, so the
    approach substep is the only danger. The rule keeps the farthest travel of one substep
    (:func:`substep_travel`) below ``TUNNELLING_MARGIN`` = 3/4 of those distances:

    - walls: travel at ``max(v_agent, v_obstacle)`` (a moving obstacle can push an agent into
      a wall at its own speed) ``<= 3/4 (r + t_min / 2)``;
    - obstacles: travel at ``v_agent + v_obstacle`` ``<= 3/4 (r + r_o)``;

    ``v_agent`` is ``world.max_speed``, ``accel`` the largest acceleration of an action
    (``world.force``, times sqrt 2 for continuous actions), ``v_obstacle`` the fastest speed of
    the obstacle motion, ``thinnest_wall`` None without walls and ``obstacle_radius`` None
    without obstacles. With obstacle groups the scenario passes the fastest motion of any
    group and the smallest radius of any group (the worst pair, whether or not one group has
    both).
    """
    checks = []
    if thinnest_wall is not None:
        checks.append((max(max_speed, obstacle_speed), agent_radius + thinnest_wall / 2.0,
                       f"agents.radius {agent_radius:g} + half the thinnest wall "
                       f"{thinnest_wall:g}", "a wall"))
    if obstacle_radius is not None:
        checks.append((max_speed + obstacle_speed, agent_radius + obstacle_radius,
                       f"agents.radius {agent_radius:g} + obstacles.radius {obstacle_radius:g}",
                       "an obstacle"))
    for speed, distance, what, through in checks:
        bound = TUNNELLING_MARGIN * distance
        travel = substep_travel(dt, substeps, speed, accel, damping)
        if travel > bound:
            needed = next((n for n in range(substeps + 1, 65)
                           if substep_travel(dt, n, speed, accel, damping) <= bound), None)
            fix = (f"use world.substeps >= {needed}" if needed is not None
                   else "lower world.max_speed, world.force or the obstacle speed")
            return (f"{substeps} substep(s) of a {dt:g} s step let a body move up to "
                    f"{travel:.4g} per substep, more than 3/4 of ({what}) = {bound:.4g}, so "
                    f"it could pass through {through}; {fix}, or use larger bodies or "
                    f"thicker walls")
    return None

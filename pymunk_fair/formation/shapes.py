"""The ``formation:`` block: one pydantic model per shape, chosen by its ``shape`` tag.

Each model holds a shape's parameters and the checks that need nothing but the block itself
(landmark count, line ends, curve expressions finite over their range). The geometry of the
expected positions is :mod:`pymunk_fair.formation.positions`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator

from ..expressions import compile_expression, constant_value
from ..limits import MAX_AGENTS, MAX_COORDINATE, MAX_WAYPOINTS, Point, has_bool
from .curves import curve_points

__all__ = [
    "ArrowFormation",
    "CircleFormation",
    "CurveFormation",
    "FormationConfig",
    "InfinityFormation",
    "LandmarkMotion",
    "LineFormation",
    "MAX_T",
    "PointsFormation",
    "check_agent_count",
    "landmark_count",
    "parse_formation",
]


#: Largest magnitude of a curve parameter bound.
MAX_T = 1.0e6


class LandmarkMotion(BaseModel):
    """``formation.landmark_motion``: how the landmarks (and with them every expected position)
    move during an episode; ``kind: static`` (the default) keeps them still."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    kind: Literal["static", "linear", "circular", "waypoints", "leader"] = Field(
        default="static",
        description="static; linear (constant velocity); circular (a circle at constant speed); "
        "waypoints (a polyline at constant speed); leader (agent 'agent' is scripted along "
        "'path' and is landmark 0).",
    )
    agent: int = Field(
        default=0, ge=0, lt=MAX_AGENTS,
        description="leader: the index of the leader agent (it takes no formation slot).",
    )
    path: Literal["linear", "circular", "waypoints"] = Field(
        default="circular", description="leader: the path the leader is driven along.",
    )
    velocity: Point = Field(
        default=(0.0, 0.0), description="linear: velocity in world units per second.",
    )
    at_edge: Literal["bounce", "stop"] = Field(
        default="bounce",
        description="linear: at the arena's edge (shrunk by margin), bounce off it or stop there.",
    )
    margin: float = Field(
        default=0.0, ge=0.0, le=MAX_COORDINATE,
        description="linear: landmark 0 keeps this far inside the arena's edge (world units).",
    )
    centre: Point | None = Field(
        default=None, description="circular: the circle's centre; None: the placed landmark 0.",
    )
    radius: float = Field(
        default=0.3, gt=0.0, le=MAX_COORDINATE, description="circular: the circle's radius.",
    )
    period: float = Field(
        default=20.0, gt=0.0, le=1.0e6, description="circular: seconds per revolution.",
    )
    clockwise: bool = Field(default=False, description="circular: turn clockwise.")
    phase: float = Field(
        default=0.0, ge=-MAX_T, le=MAX_T,
        description="circular: angle of landmark 0 on the circle at the start (radians).",
    )
    points: list[Point] = Field(
        default_factory=list, max_length=MAX_WAYPOINTS,
        description="waypoints: the path's points; it is shifted to start at landmark 0.",
    )
    speed: float = Field(
        default=0.1, gt=0.0, le=MAX_COORDINATE,
        description="waypoints: speed along the path (world units per second).",
    )
    at_end: Literal["loop", "stop"] = Field(
        default="loop",
        description="waypoints: after the last point, go back to the first and repeat, or stop.",
    )

    @field_validator("agent", "velocity", "margin", "centre", "radius", "period", "phase",
                     "points", "speed", mode="before")
    @classmethod
    def _no_bools(cls, value: Any) -> Any:
        if has_bool(value):
            raise ValueError("expected a number, got a boolean")
        return value

    @model_validator(mode="after")
    def _check_motion(self) -> LandmarkMotion:
        if self.law == "waypoints":
            if len(self.points) < 2:
                raise ValueError("waypoints motion needs at least 2 points")
            if all(p == self.points[0] for p in self.points[1:]):
                raise ValueError("waypoints motion needs at least 2 distinct points")
        return self

    @property
    def moving(self) -> bool:
        """Whether the landmarks move (every kind but static)."""
        return self.kind != "static"

    @property
    def law(self) -> str:
        """The motion law landmark 0 follows: the kind, or a leader's path."""
        return self.path if self.kind == "leader" else self.kind

    @property
    def top_speed(self) -> float:
        """The fastest landmark 0 (or the leader) moves, in world units per second."""
        kind = self.law
        if kind == "static":
            return 0.0
        if kind == "linear":
            return math.hypot(*self.velocity)
        if kind == "circular":
            return 2.0 * math.pi * self.radius / self.period
        return self.speed


class _FormationBase(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    landmarks: list[Point] | None = Field(
        default=None,
        description="Fixed landmark points in world units; None lets the env place them.",
    )
    landmark_region_scale: float = Field(
        default=0.5,
        gt=0.0,
        le=1.0,
        description="Random landmarks are drawn uniformly in this fraction of the arena half-size.",
    )
    landmark_min_spacing: float = Field(
        default=0.105,
        ge=0.0,
        le=MAX_COORDINATE,
        description="Minimum distance between randomly placed landmarks (world units).",
    )
    finish_requires_shape: bool = Field(
        default=True,
        description="An agent finishes only if it also passes the shape's success test.",
    )
    landmark_motion: LandmarkMotion = Field(
        default_factory=LandmarkMotion,
        description="Motion of the landmarks (and expected positions); static by default.",
    )

    @model_validator(mode="after")
    def _check_landmark_count(self) -> _FormationBase:
        if self.landmarks is not None and len(self.landmarks) != landmark_count(self):
            raise ValueError(
                f"shape {getattr(self, 'shape', '?')!r} needs exactly "
                f"{landmark_count(self)} landmark(s), got {len(self.landmarks)}"
            )
        return self


class CircleFormation(_FormationBase):
    """Ring of radius ``radius`` around landmark 0."""

    shape: Literal["circle"] = Field(default="circle", description="Shape tag.")
    radius: float = Field(
        default=0.5, gt=0.0, le=MAX_COORDINATE, description="Ring radius (world units)."
    )
    phase: Literal["agents", "random", "turning"] | float = Field(
        default="agents",
        description=(
            "Angle of expected position 0: 'agents' = smallest agent polar angle at reset, "
            "'turning' = the same recomputed at every step (the reference's ring), "
            "'random' = U(0, 2pi), or a fixed angle in radians."
        ),
    )
    tolerance: float = Field(
        default=0.05,
        gt=0.0,
        lt=1.0,
        description="Relative band: success iff (1-tol)R < |p - centre| < (1+tol)R.",
    )


class LineFormation(_FormationBase):
    """Evenly spaced points on the segment from landmark 0 to landmark 1."""

    shape: Literal["line"] = Field(default="line", description="Shape tag.")
    length: float | Literal["arena"] = Field(
        default=1.6, description="Segment length (world units), or 'arena': 0.8 x world.size "
        "(the reference's rule: the line grows with the arena)."
    )
    start: Point | None = Field(
        default=(-0.9, 0.9),
        description="Fixed landmark 0 (line start); None lets the env place it at random.",
    )
    end_margin: float = Field(
        default=0.05,
        ge=0.0,
        le=MAX_COORDINATE,
        description="The far end must lie this far inside the arena on every side.",
    )
    tolerance: float = Field(
        default=0.1, gt=0.0, le=MAX_COORDINATE, description="Success iff distance to the segment <= tolerance."
    )

    @field_validator("length")
    @classmethod
    def _check_length(cls, value: float | str) -> float | str:
        if isinstance(value, float) and not 0.0 < value <= MAX_COORDINATE:
            raise ValueError(f"{value:g}: expected a length in (0, {MAX_COORDINATE:g}] or 'arena'")
        return value

    @model_validator(mode="after")
    def _check_fixed_ends(self) -> LineFormation:
        # Both ends fixed make start/length meaningless; say so instead of silently ignoring.
        if self.landmarks is None:
            return self
        clash = {"start", "length"} & self.model_fields_set
        if clash:
            raise ValueError(
                f"give either 'landmarks' (both ends fixed) or {sorted(clash)}, not both"
            )
        if self.landmarks[0] == self.landmarks[1]:
            raise ValueError("the two line landmarks must be distinct points")
        return self


class ArrowFormation(_FormationBase):
    """Downward-opening V with its tip at landmark 0."""

    shape: Literal["arrow"] = Field(default="arrow", description="Shape tag.")
    spacing: float = Field(
        default=0.1, gt=0.0, le=MAX_COORDINATE,
        description="Agent k sits spacing*(k+1) from the tip (world units).",
    )
    half_angle: float | None = Field(
        default=None,
        ge=0.0,
        le=math.pi,
        description="Angle of each arm from straight down (radians); None = U(0, pi/2) per episode.",
    )
    tolerance: float = Field(
        default=0.1, gt=0.0, le=MAX_COORDINATE, description="Success iff distance to the nearer arm <= tolerance."
    )


class InfinityFormation(_FormationBase):
    """Lemniscate (figure of eight) centred on landmark 0."""

    shape: Literal["infinity"] = Field(default="infinity", description="Shape tag.")
    half_width: float = Field(
        default=0.5,
        gt=0.0,
        le=MAX_COORDINATE,
        description="Scale R of the curve (world units); the drawn figure spans x in +-1.5R.",
    )
    tolerance: float = Field(
        default=0.1,
        gt=0.0,
        description="Success iff distance to a lobe-circle centre <= lobe radius + tolerance.",
    )


class PointsFormation(_FormationBase):
    """User-listed offsets from landmark 0, one per agent."""

    shape: Literal["points"] = Field(default="points", description="Shape tag.")
    points: list[Point] = Field(
        default_factory=lambda: [(0.0, 0.0)],
        min_length=1,
        max_length=MAX_AGENTS,
        description="Offsets from landmark 0 (world units); exactly one per agent.",
    )
    tolerance: float = Field(
        default=0.05, gt=0.0, le=MAX_COORDINATE, description="Success iff distance to the nearest point <= tolerance."
    )


class CurveFormation(_FormationBase):
    """User-defined parametric curve ``(x(t), y(t))`` as offsets from landmark 0."""

    shape: Literal["curve"] = Field(default="curve", description="Shape tag.")
    x: str = Field(default="0.5*cos(t)", description="x offset as an expression in t.")
    y: str = Field(default="0.5*sin(t)", description="y offset as an expression in t.")
    t_range: tuple[float, float] = Field(
        default=(0.0, 2.0 * math.pi),
        description="Parameter interval [t0, t1]; numbers or constant expressions like '2*pi'.",
    )
    closed: bool = Field(
        default=True,
        description="Closed: N samples in [t0, t1) (end excluded); open: end included.",
    )
    tolerance: float = Field(
        default=0.05, gt=0.0, le=MAX_COORDINATE, description="Success iff distance to the curve <= tolerance."
    )
    samples: int = Field(
        default=512, ge=8, le=100_000, description="Polyline resolution used by the success test."
    )

    @field_validator("x", "y")
    @classmethod
    def _check_expression(cls, value: str) -> str:
        compile_expression(value)  # raises ValueError naming the expression
        return value

    @field_validator("t_range", mode="before")
    @classmethod
    def _parse_t_range(cls, value: Any) -> Any:
        if isinstance(value, (list, tuple)):
            return [constant_value(v, "t_range entry") for v in value]
        return value

    @model_validator(mode="after")
    def _check_curve(self) -> CurveFormation:
        t0, t1 = self.t_range
        if t0 == t1:
            raise ValueError("t_range must have t0 != t1")
        if max(abs(t0), abs(t1)) > MAX_T:
            raise ValueError(f"t_range entries must lie within +-{MAX_T:g}")
        # Catch expressions that are valid syntax but blow up on this range (log of negative
        # numbers, overflowing powers) at load time rather than mid-episode.
        dense = curve_points(self.x, self.y, self.t_range, self.closed, self.samples)
        if not np.all(np.isfinite(dense)):
            raise ValueError(
                f"curve x={self.x!r}, y={self.y!r} gives non-finite values on t_range {self.t_range}"
            )
        return self


FormationConfig = Annotated[
    CircleFormation
    | LineFormation
    | ArrowFormation
    | InfinityFormation
    | PointsFormation
    | CurveFormation,
    Field(discriminator="shape"),
]
"""The ``formation:`` block of a scenario: one of the shape models, chosen by ``shape``."""

_ADAPTER: TypeAdapter[Any] = TypeAdapter(FormationConfig, config=ConfigDict(title="formation"))


def parse_formation(data: Any) -> FormationConfig:
    """Validate a ``formation:`` mapping (e.g. from YAML) into the matching shape model."""
    return _ADAPTER.validate_python(data)


def landmark_count(cfg: FormationConfig) -> int:
    """Number of landmarks the shape needs: 2 for the line (its ends), 1 otherwise."""
    return 2 if cfg.shape == "line" else 1


def check_agent_count(cfg: FormationConfig, n_agents: int) -> None:
    """Raise ``ValueError`` if the shape cannot be laid out for ``n_agents`` agents.

    ``points`` needs exactly one offset per agent; every shape needs at least one agent.
    """
    if n_agents < 1:
        raise ValueError(f"a formation needs at least one agent, got {n_agents}")
    if isinstance(cfg, PointsFormation) and len(cfg.points) != n_agents:
        raise ValueError(
            f"formation.points lists {len(cfg.points)} point(s) but the scenario has "
            f"{n_agents} agent(s); give exactly one offset per agent"
        )

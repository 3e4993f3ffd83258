"""The scenario schema: one pydantic model per block, and :class:`Scenario`, the whole file.

A scenario has the top-level blocks ``world``, ``agents``, ``goals``, ``obstacles``,
``walls``, ``formation``, ``observation``, ``reward``, ``collision``, ``episode``, ``render``
and an optional ``train`` block. ``train`` belongs to whatever trains on the scenario: the
environment stores it as a plain mapping, passes it on and never reads it. Every block and
field has a default, so ``{}`` is a valid scenario (three agents, three goals, three
obstacles: the paper's training setting). Unknown keys and non-finite numbers are refused.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Literal, NamedTuple

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    field_validator,
    model_validator,
)

from ..fairness import DEFAULT_SLOPES, DEFAULT_THRESHOLDS
from ..formation import FormationConfig, slot_clash
from ..limits import (
    MAX_AGENTS,
    MAX_BODIES,
    MAX_COORDINATE,
    MAX_GOALS,
    MAX_OBSTACLES,
    MAX_WALLS,
    MAX_WAYPOINTS,
    Point,
    has_bool,
    tunnelling_problem,
)
from .errors import FieldError, ScenarioError

__all__ = [
    "AGENT_GROUP_FIELDS",
    "AgentGroupConfig",
    "AgentKind",
    "AgentsConfig",
    "AppearConfig",
    "CollisionConfig",
    "CommunicationConfig",
    "EpisodeConfig",
    "GoalsConfig",
    "MAX_DELAY_STEPS",
    "MAX_REWARD",
    "MotionConfig",
    "NoiseConfig",
    "OBSTACLE_TAGS",
    "REWARD_VARIANTS",
    "RenderConfig",
    "ObservationConfig",
    "ObstaclesConfig",
    "RewardConfig",
    "Scenario",
    "WallSegment",
    "WallsConfig",
    "WorldConfig",
    "scale_group_counts",
]

Box = tuple[Point, Point]
#: Largest length (radius, thickness, spacing) in world units.
_LONG = MAX_COORDINATE
#: Largest magnitude of a reward term.
MAX_REWARD = 1.0e6
#: Largest ``observation.communication.delay_steps`` (the env keeps this many past states).
MAX_DELAY_STEPS = 20
#: Largest slope of the fairness reward's tanh: at 1e4 a change of 1e-4 in a measure already
#: moves the term by most of lambda.
MAX_FAIRNESS_SLOPE = 1.0e4
#: A number and nothing else: a bool or a string such as "0.5" is refused (an int is taken).
StrictNumber = Annotated[float, Strict()]


class _Strict(BaseModel):
    # Non-finite numbers are refused everywhere: an infinite mass or NaN lambda would pass
    # the range checks and then crash pymunk or poison every reward.
    model_config = ConfigDict(
        extra="forbid", validate_assignment=False, frozen=False, allow_inf_nan=False
    )


def _check_box(box: Box | None, what: str) -> None:
    if box is not None and not (box[0][0] < box[1][0] and box[0][1] < box[1][1]):
        raise ValueError(f"{what} must be [[x_low, y_low], [x_high, y_high]] with low < high")


def _check_finite(values: Any, what: str) -> None:
    flat: list[float] = []

    def walk(v: Any) -> None:
        if isinstance(v, (list, tuple)):
            for x in v:
                walk(x)
        elif isinstance(v, float):
            flat.append(v)

    walk(values)
    if any(not math.isfinite(x) for x in flat):
        raise ValueError(f"{what} must be finite numbers")


class WorldConfig(_Strict):
    size: float = Field(
        2.0, gt=0, le=1000, description="Arena side length; the arena is [-size/2, size/2]^2."
    )
    dt: float = Field(0.1, gt=0, le=1.0, description="Duration of one env step in seconds.")
    substeps: int = Field(4, ge=1, le=64, description="Physics substeps per env step (no tunnelling).")
    damping: float = Field(
        0.25, ge=0, lt=1, description="Fraction of velocity lost per env step (reference 0.25)."
    )
    max_speed: float = Field(
        2.0, gt=0, le=1000, description="Speed clamp in world units per second."
    )
    force: float = Field(
        5.0, gt=0, le=1e4,
        description="Force per unit action and unit mass (reference sensitivity 5).",
    )
    bounds: Literal["none", "walls"] = Field(
        "none", description="'walls' closes the arena with four static walls; 'none' is unbounded."
    )
    bound_thickness: float = Field(
        0.1, gt=0, le=100, description="Thickness of the boundary walls."
    )


class MotionConfig(_Strict):
    """Motion of a kinematic (moving) obstacle, relative to its placed position."""

    kind: Literal["static", "linear", "circular", "waypoints"] = Field(
        "static", description="static; linear (constant velocity, bounces off the arena edge); "
        "circular (orbit around the placed position); waypoints (loop through points)."
    )
    velocity: Point = Field((0.0, 0.0), description="linear: velocity in world units per second.")
    radius: float = Field(0.2, gt=0, le=_LONG, description="circular: orbit radius.")
    period: float = Field(5.0, gt=0, le=1e6, description="circular: seconds per revolution.")
    random_phase: bool = Field(True, description="circular: start at a random angle.")
    points: list[Point] = Field(
        default_factory=list, max_length=MAX_WAYPOINTS, description="waypoints: absolute points."
    )
    speed: float = Field(0.5, gt=0, le=_LONG, description="waypoints: speed along the path.")

    @model_validator(mode="after")
    def _check(self) -> MotionConfig:
        if self.kind == "waypoints" and len(self.points) < 2:
            raise ValueError("waypoints motion needs at least 2 points")
        _check_finite([self.velocity, self.points], "motion values")
        return self

    @property
    def top_speed(self) -> float:
        """The fastest an obstacle with this motion moves (world units per second)."""
        if self.kind == "linear":
            return math.hypot(*self.velocity)
        if self.kind == "circular":
            return 2.0 * math.pi * self.radius / self.period
        if self.kind == "waypoints":
            return self.speed
        return 0.0


class _Placed(_Strict):
    _max_count: ClassVar[int] = MAX_AGENTS
    count: int | None = Field(None, ge=1, description="Number of bodies; defaults per block.")
    points: list[Point] | None = Field(None, description="Fixed positions instead of random ones.")
    region: Box | None = Field(
        None, description="Random placement box [[x0, y0], [x1, y1]] in world units."
    )
    region_scale: float = Field(
        1.0, gt=0, le=10, description="Without 'region': the box is region_scale x the arena."
    )
    radius: float = Field(0.05, gt=0, le=100, description="Body radius in world units.")
    min_spacing: float = Field(
        0.0, ge=0, le=_LONG, description="Minimum centre distance between two of them."
    )

    @model_validator(mode="after")
    def _check(self) -> _Placed:
        _check_box(self.region, "region")
        _check_finite([self.points, self.region], "points and region")
        limit = self._max_count
        if self.count is not None and self.count > limit:
            raise FieldError("count", f"{self.count} is more than the limit of {limit}")
        if self.points is not None:
            if len(self.points) > limit:
                raise FieldError("points", f"{len(self.points)} points, more than the limit "
                                           f"of {limit}")
            if len(self.points) == 0:
                raise ValueError("points must not be empty")
            if self.count is not None and self.count != len(self.points):
                raise ValueError(
                    f"count {self.count} does not match the {len(self.points)} listed points"
                )
        return self

    def resolved_count(self, default: int) -> int:
        if self.points is not None:
            return len(self.points)
        return default if self.count is None else self.count


class AgentGroupConfig(_Strict):
    """One group of alike agents in ``agents.groups``; a parameter left out takes the value
    every agent has without groups (``agents.radius``, ``agents.mass``, ``world.max_speed``,
    ``world.force`` x the group's mass). Numbers are strict: a boolean or a string is refused
    (YAML's ``true`` is no count)."""

    name: str | None = Field(
        None, max_length=64, description="Label of the group (for people; nothing reads it)."
    )
    count: int = Field(
        ge=1, le=MAX_AGENTS, strict=True, description="Number of agents in the group."
    )
    radius: float | None = Field(
        None, gt=0, le=100, strict=True,
        description="Body radius in world units; null: agents.radius.",
    )
    mass: float | None = Field(
        None, ge=1e-3, le=1e3, strict=True, description="Mass; null: agents.mass."
    )
    max_speed: float | None = Field(
        None, gt=0, le=1000, strict=True,
        description="Speed clamp in world units per second; null: world.max_speed.",
    )
    max_force: float | None = Field(
        None, gt=0, le=1e7, strict=True,
        description="Force of a unit action (newtons); null: world.force x the group's mass.",
    )


#: The physical parameters of an agent, in the order of :class:`AgentKind` after ``count``.
AGENT_GROUP_FIELDS = ("radius", "mass", "max_speed", "max_force")


class AgentKind(NamedTuple):
    """The resolved parameters of one group of agents (or of every agent, without groups)."""

    count: int
    radius: float
    mass: float
    max_speed: float
    max_force: float


def scale_group_counts(counts: list[int], total: int) -> list[int]:
    """Group sizes for ``total`` agents in the proportions of ``counts`` (deterministic).

    Largest remainder: group k gets the whole part of its quota ``total * c_k / sum(c)``
    (exact integer arithmetic), and the agents left over go one each to the largest remaining
    fractions (ties: the earlier group). Then every group keeps at least one agent where
    possible (a kind of agent that vanished would no longer be evaluated): while a group has
    none and another has two or more, the largest group (ties: the later one) gives the
    first empty group one. So ``total == sum(counts)`` gives ``counts`` back, and only a
    ``total`` below the number of groups leaves some groups at 0 (the later, smaller ones).
    ``total`` below 0 is a ValueError.
    """
    if total < 0 or not counts or min(counts) < 1:
        raise ValueError(f"cannot share {total} agents among groups of {counts}")
    whole = sum(counts)
    shares = [divmod(total * c, whole) for c in counts]  # exact integer quotas
    out = [q for q, _ in shares]
    left = total - sum(out)
    by_remainder = sorted(range(len(counts)), key=lambda k: (-shares[k][1], k))
    for k in by_remainder[:left]:
        out[k] += 1
    while 0 in out and max(out) >= 2:
        donor = max(range(len(out)), key=lambda j: (out[j], j))
        out[donor] -= 1
        out[out.index(0)] = 1
    return out


class AgentsConfig(_Placed):
    _max_count: ClassVar[int] = MAX_AGENTS
    count: int | None = Field(
        3, ge=1,
        description=f"Number of agents (at most {MAX_AGENTS}); with groups, their sum.",
    )
    mass: float = Field(1.0, ge=1e-3, le=1e3, description="Agent mass.")
    min_spacing: float = Field(
        0.105, ge=0, le=_LONG,
        description="Minimum spawn distance between agents (at least 2 x radius).",
    )
    obstacle_clearance: float = Field(
        0.2, ge=0, le=_LONG,
        description="Minimum spawn distance from an obstacle centre (reference 0.2).",
    )
    action: Literal["discrete", "continuous"] = Field(
        "discrete", description="discrete: 5 actions (no-op, +x, -x, +y, -y); continuous: Box(-1,1,(2,))."
    )
    groups: list[AgentGroupConfig] | None = Field(
        None, min_length=1, max_length=MAX_AGENTS,
        description="Agent groups, each with its own count, radius, mass, max_speed and "
        "max_force; null: every agent alike.",
    )

    @model_validator(mode="before")
    @classmethod
    def _count_from_groups(cls, data: Any) -> Any:
        # With groups and no count, the count is their sum (a dump then carries it, so an
        # override round trip keeps agreeing); a count given is checked against it below.
        if not isinstance(data, dict) or not isinstance(data.get("groups"), (list, tuple)):
            return data
        counts = [g.get("count") if isinstance(g, dict) else getattr(g, "count", None)
                  for g in data["groups"]]
        if data.get("count") is None and all(
                type(c) is int and 1 <= c <= MAX_AGENTS for c in counts) and counts:
            data = {**data, "count": sum(counts)}
        return data

    @model_validator(mode="after")
    def _check_groups(self) -> AgentsConfig:
        if self.groups is not None:
            total = sum(g.count for g in self.groups)
            if total > MAX_AGENTS:
                raise FieldError("groups", f"{total} agents in {len(self.groups)} groups, "
                                 f"more than the limit of {MAX_AGENTS}")
            if self.count != total:
                counts = " + ".join(str(g.count) for g in self.groups)
                raise FieldError("count", f"{self.count} does not match the {total} agents "
                                 f"of agents.groups ({counts}); make agents.count their sum "
                                 f"or leave it out")
        return self


class AppearConfig(_Strict):
    """Goals that appear during an episode: the last ``count`` goals are hidden at first."""

    count: int = Field(
        0, ge=0, le=MAX_GOALS,
        description="How many goals (the last ones) appear during the episode (0: off).",
    )
    steps: list[int] | None = Field(
        None, max_length=MAX_GOALS,
        description="The step at which each of them appears (one per goal, each >= 1).",
    )
    between: tuple[int, int] | None = Field(
        None,
        description="Instead of steps: each appears at a step drawn uniformly in [low, high] "
        "(inclusive) from the env's generator at reset.",
    )

    @field_validator("count", "steps", "between", mode="before")
    @classmethod
    def _no_bools(cls, value: Any) -> Any:
        if has_bool(value):
            raise ValueError("expected a number, got a boolean")
        return value

    @model_validator(mode="after")
    def _check(self) -> AppearConfig:
        if self.count == 0:
            if self.steps is not None or self.between is not None:
                raise FieldError("count", "is 0 (off), so steps and between must not be set")
            return self
        if (self.steps is None) == (self.between is None):
            raise ValueError(f"count {self.count}: give either steps (one per goal) or "
                             f"between [low, high], not both or neither")
        if self.steps is not None:
            if len(self.steps) != self.count:
                raise FieldError("steps", f"lists {len(self.steps)} step(s) but count is "
                                 f"{self.count}")
            if min(self.steps) < 1:
                raise FieldError("steps", f"{min(self.steps)}: a goal appears at step 1 or "
                                 f"later (step 0 is the reset)")
        if self.between is not None:
            low, high = self.between
            if not 1 <= low <= high:
                raise FieldError("between", f"[{low}, {high}]: expected 1 <= low <= high")
        return self

    @property
    def latest(self) -> int:
        """The latest step at which a goal can appear (0 when off)."""
        if self.count == 0:
            return 0
        return max(self.steps) if self.steps is not None else self.between[1]


class GoalsConfig(_Placed):
    _max_count: ClassVar[int] = MAX_GOALS
    count: int | None = Field(
        None, ge=1,
        description=f"Number of goals; defaults to the number of agents (at most {MAX_GOALS}).",
    )
    region_scale: float = Field(
        0.8, gt=0, le=10, description="Goals lie in 0.8 x arena (reference)."
    )
    min_spacing: float = Field(
        0.12, ge=0, le=_LONG, description="Minimum distance between goals (reference 1.2*2r)."
    )
    obstacle_clearance: float = Field(
        0.2, ge=0, le=_LONG, description="Minimum distance from an obstacle centre."
    )
    threshold: float = Field(
        0.05, gt=0, le=100, description="An agent within this distance of a goal has reached it."
    )
    motion: MotionConfig = Field(
        default_factory=MotionConfig,
        description="static, or moving goals (each anchored at its placed position).",
    )
    appear: AppearConfig = Field(
        default_factory=AppearConfig, description="Goals that appear during the episode.",
    )


class ObstaclesConfig(_Placed):
    _max_count: ClassVar[int] = MAX_OBSTACLES
    count: int | None = Field(
        3, ge=0, description=f"Number of obstacles (0 for none, at most {MAX_OBSTACLES})."
    )
    region_scale: float = Field(
        0.8, gt=0, le=10, description="Obstacles lie in 0.8 x arena (reference)."
    )
    motion: MotionConfig = Field(default_factory=MotionConfig, description="static or moving.")


def _obstacles_tag(value: Any) -> str:
    """Union tag of ``obstacles:``: a list is a list of groups, anything else one block."""
    return "groups" if isinstance(value, (list, tuple)) else "block"


#: pydantic's tags of the two forms of ``obstacles:``; error paths leave them out.
OBSTACLE_TAGS = ("block", "groups")

#: ``obstacles:`` is one block (every obstacle alike) or a list of groups, each a block.
Obstacles = Annotated[
    Annotated[ObstaclesConfig, Tag("block")]
    | Annotated[list[ObstaclesConfig], Field(max_length=MAX_OBSTACLES), Tag("groups")],
    Discriminator(_obstacles_tag),
]


class WallSegment(_Strict):
    start: Point = Field(description="Segment start in world units.")
    end: Point = Field(description="Segment end in world units.")
    thickness: float = Field(0.1, gt=0, le=100, description="Wall thickness.")

    @model_validator(mode="after")
    def _check(self) -> WallSegment:
        _check_finite([self.start, self.end], "wall start and end")
        if self.start == self.end:
            raise ValueError("wall start and end must differ")
        return self


class WallsConfig(_Strict):
    random_count: int = Field(
        0, ge=0, le=MAX_WALLS,
        description="Random walls as in the paper's congestion setting (reference: 2).",
    )
    position: tuple[float, float] = Field(
        (0.2, 0.9), description="Random walls sit at +-U(a, b) x half-size across the arena."
    )
    half_length: tuple[float, float] = Field(
        (0.1, 0.4), description="Random wall half-length U(a, b) x half-size."
    )
    thickness: float = Field(0.1, gt=0, le=100, description="Random wall thickness.")
    segments: list[WallSegment] = Field(
        default_factory=list, max_length=MAX_WALLS, description="Listed static walls."
    )
    clearance: float = Field(
        0.01, ge=0, le=100, description="Gap kept between a spawned body's surface and any wall."
    )

    @model_validator(mode="after")
    def _check(self) -> WallsConfig:
        for name in ("position", "half_length"):
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi <= 10):
                raise ValueError(f"{name} must be [low, high] with 0 <= low <= high <= 10")
        return self


class NoiseConfig(_Strict):
    """Gaussian sensor noise on the observations: one standard deviation per part (0: off)."""

    ego_position: float = Field(
        0.0, ge=0, le=_LONG, description="Std of the noise on the ego's own position (world units)."
    )
    ego_velocity: float = Field(
        0.0, ge=0, le=_LONG,
        description="Std of the noise on the ego's own velocity (world units per second).",
    )
    relative_position: float = Field(
        0.0, ge=0, le=_LONG,
        description="Std of the noise on every graph node's relative position (world units).",
    )
    relative_velocity: float = Field(
        0.0, ge=0, le=_LONG,
        description="Std of the noise on every graph node's relative velocity "
        "(world units per second).",
    )

    @property
    def active(self) -> bool:
        """Whether any part is noisy."""
        return any(
            (self.ego_position, self.ego_velocity, self.relative_position, self.relative_velocity)
        )


class CommunicationConfig(_Strict):
    """Limited communication: which other agents an agent hears from, and how late (off by
    default: every agent within the sensing radius, at every step, without delay)."""

    range: float | None = Field(
        None, ge=0, le=_LONG,
        description="Agents hear only from agents closer than this (world units; null: no "
        "limit beyond the sensing radius; 0: no other agents at all).",
    )
    drop_probability: float = Field(
        0.0, ge=0, le=1,
        description="Probability that each receiver/sender link is dropped, drawn "
        "independently at every step (0: never, 1: always).",
    )
    delay_steps: int = Field(
        0, ge=0, le=MAX_DELAY_STEPS,
        description="Steps by which what an agent hears about another agent is late "
        "(0: current).",
    )

    @model_validator(mode="before")
    @classmethod
    def _refuse_bools(cls, data: Any) -> Any:
        # A bool is an int to pydantic: `range: true` would silently mean 1.
        if isinstance(data, dict):
            for key in ("range", "drop_probability", "delay_steps"):
                if isinstance(data.get(key), bool):
                    raise FieldError(key, f"expected a number, got {data[key]!r}")
        return data

    @property
    def active(self) -> bool:
        """Whether the observations differ from unlimited, instant, lossless communication."""
        return self.range is not None or self.drop_probability > 0 or self.delay_steps > 0


class ObservationConfig(_Strict):
    sensing_radius: float = Field(
        1.0, gt=0, le=_LONG, description="Entities closer than this are graph nodes."
    )
    ego_goals: int = Field(2, ge=1, le=8, description="Nearest goals in the ego vector.")
    max_nodes: int | None = Field(
        None, ge=2, le=100_000, strict=True,
        description="Nodes per graph at most: the ego and the nearest others within the "
        "sensing radius (null: every entity; the padded arrays then grow with the entities).",
    )
    first_goal: Literal["nearest", "nearest_free", "uncontested"] = Field(
        "nearest_free",
        description="Slot 1: nearest target (request if none free in range), nearest free one, "
        "or nearest free one that no sensed active agent is nearer to (uncontested).",
    )
    formation_target: Literal["nearest_free", "assigned"] = Field(
        "nearest_free",
        description="Formations, slot 1: the nearest free expected position, or the agent's "
        "entry in a central min-sum assignment of the expected positions (every step).",
    )
    mode: Literal["dict", "flat"] = Field(
        "dict", description="dict: padded graph arrays + ego + action_mask; flat: one Box."
    )
    noise: NoiseConfig = Field(
        default_factory=NoiseConfig, description="Gaussian sensor noise (std per part; 0: off)."
    )
    communication: CommunicationConfig = Field(
        default_factory=CommunicationConfig,
        description="Limited communication between agents (range, link drops, delay; off).",
    )


#: The paper's four model variants (§3.2.5) as (assignment, fairness_reward).
REWARD_VARIANTS = {
    "RA": ("random", False),
    "OA": ("optimal", False),
    "FA": ("fair", False),
    "FA+FR": ("fair", True),
}


class RewardConfig(_Strict):
    variant: Literal["RA", "OA", "FA", "FA+FR"] | None = Field(
        None, description="Paper model variant; sets assignment and fairness_reward together."
    )
    assignment: Literal["random", "optimal", "fair", "none"] = Field(
        "fair", description="RA, OA, FA; 'none': distance to the nearest free goal (ablation)."
    )
    assignment_timing: Literal["every_step", "reset"] = Field(
        "every_step",
        description="optimal, fair: recomputed from the current positions at every step (the "
        "paper's), or computed once at reset and kept for the episode.",
    )
    fairness_reward: bool = Field(True, description="Add R_fair = lambda*tanh(F - tau0) (FA+FR).")
    fairness_lambda: float = Field(
        1.0, ge=-MAX_REWARD, le=MAX_REWARD, description="lambda, scale of the fairness reward."
    )
    fairness_shift: float = Field(
        5.0, ge=-MAX_REWARD, le=MAX_REWARD, description="tau0, shift of the fairness reward."
    )
    fairness_epsilon: float = Field(
        1e-4, gt=0, le=1, description="epsilon in F = mean/(std + epsilon)."
    )
    fairness: Literal["cv", "jain", "gini", "maxmin"] = Field(
        "cv", description="Measure m in R_fair: cv (the paper's F), jain, gini or maxmin "
        "(min/max distance)."
    )
    fairness_threshold: StrictNumber | None = Field(
        None, ge=0, le=1,
        description="jain, gini, maxmin: m where R_fair is 0; null: m at CV 0.2 "
        "(cv uses fairness_shift).",
    )
    fairness_slope: StrictNumber | None = Field(
        None, gt=0, le=MAX_FAIRNESS_SLOPE,
        description="k in lambda*tanh(k*(m - threshold)); null: the measure's default.",
    )
    goal_reward: float = Field(
        30.0, ge=-MAX_REWARD, le=MAX_REWARD, description="R_goal, paid once when an agent finishes."
    )
    collision_penalty: float = Field(
        30.0, ge=-MAX_REWARD, le=MAX_REWARD, description="C, penalty when an agent collides."
    )
    collision_mode: Literal["any", "count"] = Field(
        "any", description="any: kappa in {0,1} (paper); count: one C per collision (reference)."
    )
    distance_scale: float = Field(
        1.0, ge=-MAX_REWARD, le=MAX_REWARD,
        description="Scale of the -distance-to-assigned-goal term.",
    )
    clip: tuple[float, float] | None = Field(
        None, description="Optional [low, high] clip of the total reward (reference [-60, 31])."
    )

    @model_validator(mode="before")
    @classmethod
    def _apply_variant(cls, data: Any) -> Any:
        if not isinstance(data, dict) or data.get("variant") is None:
            return data
        variant = data["variant"]
        if variant not in REWARD_VARIANTS:
            return data  # the Literal check reports it
        assignment, fair_reward = REWARD_VARIANTS[variant]
        for key, want in (("assignment", assignment), ("fairness_reward", fair_reward)):
            if key in data and data[key] != want:
                raise ValueError(
                    f"variant {variant} means {key}={want!r}, but {key} is {data[key]!r};"
                    f" set one of them"
                )
        return {**data, "assignment": assignment, "fairness_reward": fair_reward}

    @property
    def variant_name(self) -> str:
        """RA, OA, FA, FA+FR, or a description of a non-paper combination."""
        for name, (assignment, fair_reward) in REWARD_VARIANTS.items():
            if (self.assignment, self.fairness_reward) == (assignment, fair_reward):
                return name
        if self.assignment == "none" and not self.fairness_reward:
            return "no assignment"
        return f"{self.assignment}{'+FR' if self.fairness_reward else ''}"

    @model_validator(mode="after")
    def _check(self) -> RewardConfig:
        if self.clip is not None and not self.clip[0] < self.clip[1]:
            raise ValueError("clip must be [low, high] with low < high")
        if self.assignment_timing == "reset" and self.assignment not in ("optimal", "fair"):
            # random is drawn at reset already; none (the nearest free goal) has no assignment.
            raise FieldError("assignment_timing", f"'reset' is for assignment optimal or fair, "
                             f"not {self.assignment!r}")
        # Each measure has one threshold field: a second one would be ignored without a word.
        if self.fairness == "cv" and self.fairness_threshold is not None:
            raise FieldError("fairness_threshold", "is for jain, gini and maxmin; the threshold "
                             "of cv is fairness_shift (tau0)")
        default_shift = RewardConfig.model_fields["fairness_shift"].default
        if self.fairness != "cv" and self.fairness_shift != default_shift:
            raise FieldError("fairness_shift", f"is tau0 of cv; with fairness: {self.fairness} "
                             "set fairness_threshold instead")
        return self

    def fairness_shaping(self) -> tuple[float, float]:
        """(threshold, slope) of R_fair = lambda * tanh(slope * (m - threshold)) for this
        measure m, the defaults filled in (pymunk_fair.fairness: DEFAULT_THRESHOLDS,
        DEFAULT_SLOPES)."""
        if self.fairness == "cv":
            threshold = self.fairness_shift
        elif self.fairness_threshold is None:
            threshold = DEFAULT_THRESHOLDS[self.fairness]
        else:
            threshold = self.fairness_threshold
        slope = DEFAULT_SLOPES[self.fairness] if self.fairness_slope is None else self.fairness_slope
        return threshold, slope


class CollisionConfig(_Strict):
    agent_factor: float = Field(
        1.05, gt=0, le=100, description="Agents collide when closer than factor x (r_i + r_j)."
    )
    obstacle_factor: float = Field(
        2.0, gt=0, le=100,
        description="Agent-obstacle collision when closer than factor x (r_a + r_o).",
    )
    wall_margin: float = Field(
        0.001, ge=0, le=100, description="Agent-wall contact when the surface gap is below this."
    )


class EpisodeConfig(_Strict):
    length: int = Field(25, ge=1, le=100_000, description="Steps per episode (truncation).")
    finish_on: Literal["assigned", "any_free_goal"] = Field(
        "assigned",
        description="assigned: training semantics; any_free_goal: evaluation semantics (paper 3.3).",
    )
    remove_finished: bool = Field(
        False, description="Remove finished agents from env.agents (default: masked to no-op)."
    )


class RenderConfig(_Strict):
    """How ``render()`` draws the world (never used unless a render_mode is set)."""

    width: int = Field(700, ge=16, le=4096, description="Frame width in pixels.")
    height: int = Field(700, ge=16, le=4096, description="Frame height in pixels.")
    view: Box | None = Field(
        None, description="World box shown [[x0, y0], [x1, y1]]; default: arena plus margin."
    )
    margin: float = Field(0.25, ge=0, description="Default view: arena grown by this fraction.")
    show_sensing: bool = Field(False, description="Draw each agent's sensing radius.")
    show_edges: bool = Field(False, description="Draw the graph edges of every agent.")
    trail_length: int = Field(25, ge=0, description="Steps of fading trail behind each agent.")
    show_overlay: bool = Field(True, description="Text overlay: step, F so far, finished count.")
    fps: int = Field(10, ge=1, le=240, description="Frames per second for videos and human mode.")

    @model_validator(mode="after")
    def _check(self) -> RenderConfig:
        _check_box(self.view, "view")
        return self


def _spawn_overlap(sc: Scenario) -> tuple[str, str] | None:
    """(field, message) when agents could start overlapping each other or outside a walled
    arena, else None. Overlapping bodies are pushed apart by the solver at any speed, which
    can carry an agent through a wall; so random agents keep at least two radii between
    centres, and listed ones must be at least that far apart and, with walls, inside."""
    agents = sc.agents
    # With groups every agent is placed as if it had the largest radius of any group.
    r = sc.largest_agent_radius
    least = 2.0 * r
    which = "agents.radius" if agents.groups is None else "the largest group radius"
    if agents.points is None:
        if agents.min_spacing < least:
            return ("agents.min_spacing",
                    f"{agents.min_spacing:g} is less than 2 x {which} = {least:g}, so "
                    f"agents could start overlapping (and push each other through walls); "
                    f"use at least {least:g}")
        return None
    pts = [(float(x), float(y)) for x, y in agents.points]
    if sc.world.bounds == "walls":
        h = sc.half_size
        for i, (x, y) in enumerate(pts):
            if not (abs(x) < h and abs(y) < h):
                return ("agents.points", f"point {i} ({x:g}, {y:g}) lies outside the walled "
                        f"arena [-{h:g}, {h:g}]^2")
    # Sweep along x: only points within 2r in x can be closer than 2r.
    order = sorted(range(len(pts)), key=lambda i: pts[i])
    close = least * (1.0 - 1e-9)  # touching is not overlapping
    for a, i in enumerate(order):
        xi, yi = pts[i]
        for j in order[a + 1:]:
            xj, yj = pts[j]
            if xj - xi >= close:
                break
            dist = math.hypot(xj - xi, yj - yi)
            if dist < close:
                i0, j0 = sorted((i, j))
                return ("agents.points", f"points {i0} and {j0} are {dist:.3g} apart, closer "
                        f"than 2 x {which} = {least:g} (the agents would start "
                        f"overlapping)")
    return None


def _moving_problem(sc: Scenario) -> tuple[str, str] | None:
    """(field, message) when the moving or appearing targets cannot work, else None."""
    goals = sc.goals
    form = sc.formation
    h = sc.half_size
    if form is not None:
        if goals.motion.kind != "static":
            return ("goals.motion", "moves navigation goals; a formation has no goals (move "
                    "its landmarks with formation.landmark_motion)")
        if goals.appear.count:
            return ("goals.appear", "makes navigation goals appear; a formation has no goals")
        motion = form.landmark_motion
        if motion.law == "linear" and motion.margin >= h:
            return ("formation.landmark_motion.margin", f"{motion.margin:g} is not less than "
                    f"the arena's half-size {h:g}")
        if motion.kind == "leader":
            n = sc.n_agents
            if n < 2:
                return ("formation.landmark_motion.kind", "leader needs at least 2 agents "
                        "(one leads, the others form the shape)")
            if motion.agent >= n:
                return ("formation.landmark_motion.agent", f"{motion.agent} is not an agent "
                        f"index: agents.count is {n} (indices 0 to {n - 1})")
            if sc.agents.points is not None:
                return ("agents.points", "cannot be listed with a leader: the leader starts "
                        "on its path and the others are placed around it")
            if motion.top_speed > sc.world.max_speed:
                return ("formation.landmark_motion", f"the leader's speed {motion.top_speed:g} "
                        f"is more than world.max_speed {sc.world.max_speed:g}: no agent could "
                        f"keep up with it")
        return None
    appear = goals.appear
    if appear.count:
        n_goals, n_agents = sc.n_goals, sc.n_agents
        if n_goals - appear.count < n_agents:
            return ("goals.appear.count", f"{appear.count} of {n_goals} goals appear later, "
                    f"leaving {n_goals - appear.count} at the start for {n_agents} agents (each "
                    f"agent needs its own goal at every step)")
        if appear.latest > sc.episode.length:
            return ("goals.appear", f"a goal appears at step {appear.latest}, after the "
                    f"episode's last step {sc.episode.length}")
    return None


class Scenario(_Strict):
    """A complete scenario. Build with :func:`load_scenario`; every field has a default."""

    name: str = Field("custom", description="Scenario name.")
    description: str = Field("", description="One-line description.")
    world: WorldConfig = Field(default_factory=WorldConfig)
    agents: AgentsConfig = Field(default_factory=AgentsConfig)
    goals: GoalsConfig = Field(default_factory=GoalsConfig)
    obstacles: Obstacles = Field(
        default_factory=ObstaclesConfig,
        description="One block, or a list of groups (each with its own count, radius, "
        "placement and motion).",
    )
    walls: WallsConfig = Field(default_factory=WallsConfig)
    formation: FormationConfig | None = Field(
        None, description="Formation shape; when set, expected positions replace goals."
    )
    observation: ObservationConfig = Field(default_factory=ObservationConfig)
    reward: RewardConfig = Field(default_factory=RewardConfig)
    collision: CollisionConfig = Field(default_factory=CollisionConfig)
    episode: EpisodeConfig = Field(default_factory=EpisodeConfig)
    render: RenderConfig = Field(default_factory=RenderConfig)
    train: dict[str, Any] | None = Field(
        None, description="The trainer's settings: stored and passed on, never read here."
    )

    @model_validator(mode="after")
    def _check(self) -> Scenario:
        groups = self.obstacle_groups
        if not groups:
            raise FieldError("obstacles", "an empty list of groups; give at least one group "
                             "(count: 0 for no obstacles)")
        if len(groups) > 1 and self.n_obstacles > MAX_OBSTACLES:
            raise FieldError("obstacles", f"{self.n_obstacles} obstacles in {len(groups)} "
                             f"groups, more than the limit of {MAX_OBSTACLES}")
        n_agents = self.n_agents
        bodies = n_agents + self.n_goals + self.n_obstacles
        if bodies > MAX_BODIES:
            raise FieldError("agents.count", f"{n_agents} agents, {self.n_goals} goals and "
                             f"{self.n_obstacles} obstacles make {bodies} bodies, more than the "
                             f"limit of {MAX_BODIES}")
        if self.n_walls > MAX_WALLS:
            raise FieldError("walls", f"{self.n_walls} walls, more than the limit of {MAX_WALLS}")
        quarter = self.world.size / 4.0
        sized = [("agents", self.agents), ("goals", self.goals)]
        sized += [(f"agents.groups.{k}", g) for k, g in enumerate(self.agents.groups or ())
                  if g.radius is not None]
        sized += [(path, group) for path, group in zip(self._group_paths(), groups, strict=True)]
        for path, block in sized:
            radius = block.radius
            if radius > quarter:
                raise FieldError(f"{path}.radius", f"{radius:g} is more than a quarter of "
                                 f"world.size {self.world.size:g} ({quarter:g})")
        if self.agents.groups is not None and self.has_leader:
            # The leader is a kinematic body driven along its path: a group's mass, speed clamp
            # and force would not apply to it, and other agent counts could not keep the
            # leader's group while scaling the groups in proportion.
            raise FieldError("agents.groups", "cannot be combined with formation."
                             "landmark_motion kind leader (the scripted leader has no mass, "
                             "speed clamp or force of its own); leave agents.groups out")
        problem = _spawn_overlap(self)
        if problem is not None:
            raise FieldError(*problem)
        diagonal = math.sqrt(2.0) if self.agents.action == "continuous" else 1.0
        # Several groups: the fastest motion against the smallest obstacle (the worst case).
        placed = [g for g in groups if g.resolved_count(3)]
        # A scripted leader is a kinematic body that other agents meet like a moving obstacle.
        kinematic_speed = max(g.motion.top_speed for g in groups)
        if self.has_leader:
            kinematic_speed = max(kinematic_speed, self.formation.landmark_motion.top_speed)
        # Agent groups: each kind of agent with its own speed, acceleration and radius.
        for k, kind in enumerate(self.agent_kinds):
            accel = (self.world.force if self.agents.groups is None
                     else kind.max_force / kind.mass)
            problem = tunnelling_problem(
                self.world.dt, self.world.substeps, kind.max_speed,
                accel * diagonal, self.world.damping,
                kinematic_speed, kind.radius,
                self.thinnest_wall, min(g.radius for g in placed) if placed else None,
            )
            if problem is not None:
                if self.agents.groups is not None:  # the rule's radius is the group's
                    problem = problem.replace("agents.radius", f"agents.groups.{k}.radius")
                raise FieldError("world.substeps", problem)
        if self.formation is None:
            if self.n_goals < n_agents:
                raise FieldError(
                    "goals.count",
                    f"{self.n_goals} is smaller than agents.count {n_agents}"
                    " (each agent needs its own goal)"
                )
        problem = _moving_problem(self)
        if problem is not None:
            raise FieldError(*problem)
        if self.reward.assignment_timing == "reset" and (
                self.formation is not None or self.goals.appear.count or self.targets_move):
            # An assignment kept from the reset needs the targets of the reset: every target
            # there, where it stays, and no formation slots that turn or follow a landmark.
            raise FieldError("reward.assignment_timing",
                             "'reset' needs static navigation goals (no formation, goals.motion "
                             "or goals.appear)")
        obs = self.observation
        comm = obs.communication
        if obs.first_goal == "uncontested" and (
                comm.range is not None or comm.drop_probability > 0 or comm.delay_steps > 0):
            # The contest reads the other agents' true current positions: with limited
            # communication an agent would use what it cannot hear.
            raise FieldError("observation.first_goal",
                             "'uncontested' needs full communication (observation.communication "
                             "off)")
        if self.formation is None and self.observation.formation_target != "nearest_free":
            raise FieldError("observation.formation_target",
                             f"{self.observation.formation_target!r} needs a formation block")
        if self.formation is not None:
            if self.goals.count is not None or self.goals.points is not None:
                raise ValueError(
                    "goals.count/points cannot be set with a formation: expected positions"
                    " (one per agent) are the goals"
                )
            points = getattr(self.formation, "points", None)
            n_slots = self.n_formation_agents
            if self.formation.shape == "points" and points is not None and len(points) != n_slots:
                who = (f"agents.count is {n_agents} (the leader takes no slot)"
                       if self.has_leader else f"agents.count is {n_agents}")
                raise FieldError("formation.points", f"has {len(points)} points but {who}")
            clash = slot_clash(self.formation, self.n_formation_agents, self.largest_agent_radius)
            if clash is not None:
                raise FieldError(f"formation.{self.formation.shape}", clash)
        return self

    # Derived sizes used by the env to build fixed-shape spaces.
    @property
    def n_agents(self) -> int:
        return self.agents.resolved_count(3)

    @property
    def agent_kinds(self) -> list[AgentKind]:
        """The resolved parameters of each agent group in order (agents are numbered group
        after group); without groups one kind, every agent's."""
        ag, w = self.agents, self.world
        if ag.groups is None:
            return [AgentKind(self.n_agents, ag.radius, ag.mass, w.max_speed, w.force * ag.mass)]
        kinds = []
        for g in ag.groups:
            mass = ag.mass if g.mass is None else g.mass
            kinds.append(AgentKind(
                g.count,
                ag.radius if g.radius is None else g.radius,
                mass,
                w.max_speed if g.max_speed is None else g.max_speed,
                # The default force gives the group the acceleration world.force of every
                # agent without groups (the same product as the env's force without them).
                w.force * mass if g.max_force is None else g.max_force,
            ))
        return kinds

    @property
    def largest_agent_radius(self) -> float:
        """The largest radius of any agent (``agents.radius`` without groups)."""
        return max(kind.radius for kind in self.agent_kinds)

    def agent_count_override(self, count: int) -> dict[str, Any]:
        """Overrides that run this scenario with ``count`` agents at random places: the count
        and, with agent groups, every group's count scaled to it in its proportion
        (:func:`scale_group_counts`); a group left with no agent (only when ``count`` is
        below the number of groups) is dropped."""
        over: dict[str, Any] = {"agents.count": count, "agents.points": None}
        groups = self.agents.groups
        if groups is not None:
            try:
                sizes = scale_group_counts([g.count for g in groups], count)
            except ValueError as exc:
                raise ScenarioError(f"agents.groups: {exc}") from None
            over["agents.groups"] = [{**g.model_dump(mode="json"), "count": c}
                                     for g, c in zip(groups, sizes, strict=True) if c > 0]
        return over

    @property
    def n_goals(self) -> int:
        """Number of targets agents must cover (goals, or expected positions of a formation)."""
        if self.formation is not None:
            return self.n_formation_agents
        return self.goals.resolved_count(self.n_agents)

    @property
    def has_leader(self) -> bool:
        """A formation whose landmark 0 is a scripted leader agent
        (``formation.landmark_motion.agent``)."""
        return self.formation is not None and self.formation.landmark_motion.kind == "leader"

    @property
    def n_formation_agents(self) -> int:
        """Agents that take a formation slot: every agent, or all but the leader."""
        return self.n_agents - 1 if self.has_leader else self.n_agents

    @property
    def targets_move(self) -> bool:
        """The targets move during an episode (a moving landmark or moving goals): agents do
        not finish, and success is measured at every step (docs/formations.md)."""
        if self.formation is not None:
            return self.formation.landmark_motion.moving
        return self.goals.motion.kind != "static"

    @property
    def obstacle_groups(self) -> list[ObstaclesConfig]:
        """The obstacle groups in order: ``[obstacles]`` for one block, else the list."""
        obstacles = self.obstacles
        return [obstacles] if isinstance(obstacles, ObstaclesConfig) else list(obstacles)

    @property
    def obstacle_counts(self) -> list[int]:
        """Number of obstacles of each group (obstacles are numbered group after group)."""
        return [g.resolved_count(3) for g in self.obstacle_groups]

    def _group_paths(self) -> list[str]:
        """Field path of each group for messages: ``obstacles`` or ``obstacles.K``."""
        if isinstance(self.obstacles, ObstaclesConfig):
            return ["obstacles"]
        return [f"obstacles.{k}" for k in range(len(self.obstacles))]

    @property
    def n_obstacles(self) -> int:
        return sum(self.obstacle_counts)

    @property
    def n_walls(self) -> int:
        bounds = 4 if self.world.bounds == "walls" else 0
        return self.walls.random_count + len(self.walls.segments) + bounds

    @property
    def thinnest_wall(self) -> float | None:
        """Thickness of the thinnest wall in the scenario, None without walls."""
        thicknesses = [seg.thickness for seg in self.walls.segments]
        if self.walls.random_count:
            thicknesses.append(self.walls.thickness)
        if self.world.bounds == "walls":
            thicknesses.append(self.world.bound_thickness)
        return min(thicknesses) if thicknesses else None

    @property
    def half_size(self) -> float:
        return self.world.size / 2.0

    def override(self, **overrides: Any) -> Scenario:
        """A copy with overrides applied (``reward__assignment='optimal'`` or dotted keys)."""
        # Imported here: both modules import this one.
        from .loading import scenario_from_data
        from .overrides import apply_overrides

        data = self.model_dump(mode="python", exclude_unset=False)
        apply_overrides(data, overrides)
        return scenario_from_data(data, f"<{self.name}>")

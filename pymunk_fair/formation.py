"""Formation shapes: configuration, expected positions and per-agent success tests.

A formation (paper §4.5) has one or two *landmarks* -- physical points in the arena that the
environment places and shows to the agents as ``goal`` nodes -- and one *expected position* per
agent, generated from the shape around the landmark(s). Agents cover the expected positions the
way they cover goals in navigation. Each shape also has a per-agent success test (paper §4.5.1).

Constants follow the reference implementation (reference-facts §5); the definitions follow the
paper where the two disagree. Everything here is pure numpy: no pymunk, no torch. Per-episode
randomness comes only from the ``numpy.random.Generator`` passed in, so an env seeded once is
reproducible.

Typical use by the environment, once per episode::

    n_lm = landmark_count(cfg)
    landmarks = ...  # fixed cfg.landmarks, or drawn by the env (line: start + second_landmark)
    expected = expected_positions(cfg, landmarks, n_agents, rng, agent_positions)
    test = shape_test(cfg, landmarks, expected=expected)   # the episode's success test
    ...
    ok = test.passes(agent_positions)   # = shape_success(cfg, landmarks, pos, expected=...)
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator

from .limits import MAX_AGENTS, MAX_COORDINATE, Point

__all__ = [
    "ALLOWED_FUNCTIONS",
    "ArrowFormation",
    "CircleFormation",
    "CurveFormation",
    "FormationConfig",
    "InfinityFormation",
    "LineFormation",
    "PointsFormation",
    "ShapeTest",
    "check_agent_count",
    "close_slots",
    "compile_expression",
    "expected_positions",
    "first_pass_metrics",
    "infinity_lobes",
    "landmark_count",
    "line_length",
    "parse_formation",
    "ring_positions",
    "second_landmark",
    "shape_success",
    "shape_test",
    "shape_test_passes",
    "shape_time_fraction",
    "slot_clash",
    "slot_problem",
]


# --------------------------------------------------------------------------------------------
# Safe expression evaluator for user-defined curves
# --------------------------------------------------------------------------------------------

#: Functions a curve expression may call (all take exactly one argument).
ALLOWED_FUNCTIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "sin": np.sin,
    "cos": np.cos,
    "tan": np.tan,
    "sqrt": np.sqrt,
    "abs": np.abs,
    "exp": np.exp,
    "log": np.log,
    "arcsin": np.arcsin,
    "arccos": np.arccos,
    "arctan": np.arctan,
    "tanh": np.tanh,
    "sinh": np.sinh,
    "cosh": np.cosh,
}
_CONSTANTS: dict[str, float] = {"pi": math.pi, "e": math.e}
_BINARY_OPS: dict[type[ast.operator], Callable[[Any, Any], Any]] = {
    ast.Add: np.add,
    ast.Sub: np.subtract,
    ast.Mult: np.multiply,
    ast.Div: np.divide,
    ast.Pow: np.power,
}
# A YAML field is never legitimately this long; the cap also keeps the recursive compiler far
# from Python's recursion limit.
_MAX_EXPRESSION_CHARS = 1000

_Evaluator = Callable[[dict[str, np.ndarray]], Any]


class _ExpressionError(ValueError):
    pass


def _compile_node(node: ast.AST, variables: frozenset[str]) -> _Evaluator:
    """Turn one whitelisted AST node into a closure; anything else raises ``_ExpressionError``.

    We interpret the tree ourselves instead of calling ``eval``: nothing outside the whitelist
    can ever execute, whatever the string contains.
    """
    if isinstance(node, ast.Constant):
        # bool is an int subclass and complex is a number, but neither belongs in a coordinate.
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise _ExpressionError(f"constant {node.value!r} is not a real number")
        # Floats, not Python ints: 9**9**9 must overflow to inf at once instead of building a
        # gigantic integer.
        value = float(node.value)
        return lambda env: value
    if isinstance(node, ast.Name):
        if node.id in variables:
            name = node.id
            return lambda env: env[name]
        if node.id in _CONSTANTS:
            value = _CONSTANTS[node.id]
            return lambda env: value
        allowed = ", ".join(sorted(variables | _CONSTANTS.keys()))
        raise _ExpressionError(f"unknown name {node.id!r} (allowed names: {allowed})")
    if isinstance(node, ast.BinOp):
        op = _BINARY_OPS.get(type(node.op))
        if op is None:
            raise _ExpressionError(
                f"operator {type(node.op).__name__} is not allowed (allowed: + - * / **)"
            )
        left = _compile_node(node.left, variables)
        right = _compile_node(node.right, variables)
        return lambda env: op(left(env), right(env))
    if isinstance(node, ast.UnaryOp):
        operand = _compile_node(node.operand, variables)
        if isinstance(node.op, ast.USub):
            return lambda env: np.negative(operand(env))
        if isinstance(node.op, ast.UAdd):
            return operand
        raise _ExpressionError(f"unary operator {type(node.op).__name__} is not allowed")
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in ALLOWED_FUNCTIONS:
            what = node.func.id if isinstance(node.func, ast.Name) else ast.unparse(node.func)
            allowed = ", ".join(ALLOWED_FUNCTIONS)
            raise _ExpressionError(f"call to {what!r} is not allowed (allowed: {allowed})")
        if node.keywords or len(node.args) != 1:
            raise _ExpressionError(f"{node.func.id}() takes exactly one positional argument")
        func = ALLOWED_FUNCTIONS[node.func.id]
        arg = _compile_node(node.args[0], variables)
        return lambda env: func(arg(env))
    if isinstance(node, ast.Attribute):
        raise _ExpressionError("attribute access is not allowed")
    raise _ExpressionError(f"{type(node).__name__} is not allowed")


@lru_cache(maxsize=256)
def _compile_cached(expr: str, variables: frozenset[str]) -> _Evaluator:
    if len(expr) > _MAX_EXPRESSION_CHARS:
        raise _ExpressionError(f"longer than {_MAX_EXPRESSION_CHARS} characters")
    try:
        tree = ast.parse(expr.strip(), mode="eval")
    except SyntaxError as exc:
        raise _ExpressionError(f"not a valid expression ({exc.msg})") from None
    try:
        return _compile_node(tree.body, variables)
    except RecursionError:
        raise _ExpressionError("nested too deeply") from None


def compile_expression(expr: str, variables: tuple[str, ...] = ("t",)) -> Callable[..., np.ndarray]:
    """Compile a whitelisted arithmetic expression into a numpy function.

    Allowed: numbers, the given variable names, ``pi``, ``e``, ``+ - * / **``, unary minus/plus
    and one-argument calls to :data:`ALLOWED_FUNCTIONS`. Anything else (attributes, other names,
    subscripts, lambdas, ...) raises ``ValueError`` naming the expression.

    Returns ``f(**values) -> np.ndarray``; with ``variables=("t",)``, ``f(t=array)`` evaluates
    element-wise and a constant expression gives a 0-d result (broadcast it yourself).
    """
    if not isinstance(expr, str):
        raise ValueError(f"expression must be a string, got {type(expr).__name__}")
    try:
        evaluator = _compile_cached(expr, frozenset(variables))
    except _ExpressionError as exc:
        raise ValueError(f"invalid expression {expr!r}: {exc}") from None

    def run(**values: Any) -> np.ndarray:
        missing = set(variables) - values.keys()
        if missing:
            raise TypeError(f"missing value(s) for {sorted(missing)} in {expr!r}")
        env = {k: np.asarray(v, dtype=float) for k, v in values.items()}
        return np.asarray(evaluator(env), dtype=float)

    return run


def _constant_value(value: Any, what: str) -> float:
    """A YAML number, or a constant expression string such as ``"2*pi"``."""
    if isinstance(value, str):
        result = float(compile_expression(value, variables=())())
        if not math.isfinite(result):
            raise ValueError(f"{what} {value!r} is not finite")
        return result
    return value


# --------------------------------------------------------------------------------------------
# Configuration models
# --------------------------------------------------------------------------------------------


#: Largest magnitude of a curve parameter bound.
MAX_T = 1.0e6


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
            return [_constant_value(v, "t_range entry") for v in value]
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
        dense = _curve_points(self.x, self.y, self.t_range, self.closed, self.samples)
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


# --------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------


def _as_points(array: Any, name: str) -> np.ndarray:
    out = np.asarray(array, dtype=float)
    if out.ndim != 2 or out.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got {out.shape}")
    return out


def _min_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest of a set of segments.

    points (..., N, 2); a, b (..., M, 2) segment ends, with the same leading axes (or none)
    -> (..., N). A degenerate segment (a = b) is the point a, and the distance to it is
    exactly sqrt(dx^2 + dy^2) of ``point - a``. Only elementwise operations and a min over
    the segment axis, so a stack of problems (leading axes) gives bit for bit the answers of
    each problem on its own: the batched env relies on this.
    """
    dx = b[..., 0] - a[..., 0]  # (..., M)
    dy = b[..., 1] - a[..., 1]
    length_sq = dx * dx + dy * dy
    rx = points[..., :, None, 0] - a[..., None, :, 0]  # (..., N, M)
    ry = points[..., :, None, 1] - a[..., None, :, 1]
    dx, dy, length_sq = dx[..., None, :], dy[..., None, :], length_sq[..., None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (rx * dx + ry * dy) / length_sq
    s = np.where(length_sq > 0.0, np.clip(s, 0.0, 1.0), 0.0)
    gx = rx - s * dx
    gy = ry - s * dy
    return np.sqrt(gx * gx + gy * gy).min(axis=-1)


def _curve_t_values(t_range: tuple[float, float], closed: bool, n: int) -> np.ndarray:
    # Closed curves: the end equals the start, so excluding it keeps the samples distinct.
    return np.linspace(t_range[0], t_range[1], n, endpoint=not closed)


def _eval_curve(x: str, y: str, t: np.ndarray) -> np.ndarray:
    with np.errstate(all="ignore"):
        xs = np.broadcast_to(compile_expression(x)(t=t), t.shape)
        ys = np.broadcast_to(compile_expression(y)(t=t), t.shape)
    return np.stack([xs, ys], axis=-1)


@lru_cache(maxsize=64)
def _curve_points(
    x: str, y: str, t_range: tuple[float, float], closed: bool, samples: int
) -> np.ndarray:
    """Dense polyline vertices of a curve, offsets from landmark 0; read-only.

    Open: (samples, 2) with both ends included. Closed: (samples + 1, 2), the first vertex
    repeated at the end, so the loop is closed even when the curve does not return to its
    start over t_range.
    """
    pts = _eval_curve(x, y, _curve_t_values(t_range, closed, samples))
    if closed:
        pts = np.concatenate([pts, pts[:1]])
    pts.setflags(write=False)
    return pts


def infinity_lobes(cfg: InfinityFormation) -> tuple[np.ndarray, float]:
    """Lobe-circle offsets from the centre and their radius, for the paper's success test.

    The curve is x(t) = 1.5R sin t / (1 + cos^2 t), y(t) = 2R sin t cos t / (1 + cos^2 t).
    x(t) passes through 0 at t = 0 and t = pi (the crossing at the centre) and
    dx/dt is proportional to cos t (1 + cos^2 t + 2 sin^2 t), which vanishes only at
    cos t = 0: the right lobe (t in (0, pi)) spans x in [0, 1.5R], peaking at t = pi/2, and the
    left lobe mirrors it. Each lobe is approximated by the circle over its x-extent: centre at
    x = +-0.75R, radius 0.75R. (Its y half-height, max |y| = R/sqrt(2) ~ 0.71R, is close to
    0.75R, so the circle is a fair stand-in.)

    Returns (offsets (2, 2), radius).
    """
    lobe_extent = 1.5 * cfg.half_width  # max of x(t), at t = pi/2
    radius = 0.5 * lobe_extent
    offsets = np.array([[radius, 0.0], [-radius, 0.0]])
    return offsets, radius


def _infinity_points(half_width: float, t: np.ndarray) -> np.ndarray:
    denom = 1.0 + np.cos(t) ** 2
    x = 1.5 * half_width * np.sin(t) / denom
    y = 2.0 * half_width * np.sin(t) * np.cos(t) / denom
    return np.stack([x, y], axis=-1)


def _arrow_directions(half_angle: float) -> np.ndarray:
    """Unit vectors (2, 2) of the + arm (even agents) and the - arm (odd agents)."""
    s, c = math.sin(half_angle), math.cos(half_angle)
    return np.array([[s, -c], [-s, -c]])


# --------------------------------------------------------------------------------------------
# Public functions
# --------------------------------------------------------------------------------------------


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


def line_length(cfg: LineFormation, half_size: float) -> float:
    """The line's length in an arena of half-size ``half_size``: ``cfg.length``, or with
    ``length: arena`` 0.8 x the arena side (the reference's 0.8 x world size)."""
    return 1.6 * half_size if cfg.length == "arena" else float(cfg.length)


def ring_positions(centres: np.ndarray, radius: float, agent_pos: np.ndarray) -> np.ndarray:
    """Circle expected positions (B, N, 2) of B envs whose ring starts at the agents' smallest
    polar angle about ``centres`` (B, 2) (in [0, 2pi)), ``agent_pos`` (B, N, 2): the rule of
    ``phase: agents`` at reset, and of ``phase: turning`` at every step."""
    rel = agent_pos - centres[:, None, :]
    phase = np.mod(np.arctan2(rel[..., 1], rel[..., 0]), 2.0 * math.pi).min(axis=1)
    n = agent_pos.shape[1]
    theta = phase[:, None] + 2.0 * math.pi * np.arange(n) / n
    return centres[:, None, :] + radius * np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def second_landmark(
    cfg: LineFormation, start: Any, rng: np.random.Generator, half_size: float
) -> np.ndarray:
    """Far end (landmark 1) of a line that starts at ``start`` (2,).

    Draws a direction theta ~ U(0, 2pi) and, as the reference does, turns it in 5 degree steps
    until the end ``start + length (cos theta, sin theta)`` fits; unlike the reference (which
    only asks |x|, |y| < world size, i.e. twice the arena) the end must lie inside the arena
    ``[-half_size, half_size]^2`` shrunk by ``cfg.end_margin``.

    Returns the end point (2,). Raises ``ValueError`` if none of the 72 directions fits (a start
    near the centre cannot fit a long line); placement then draws a new start.
    """
    start = np.asarray(start, dtype=float).reshape(2)
    limit = half_size - cfg.end_margin
    length = line_length(cfg, half_size)
    theta0 = rng.uniform(0.0, 2.0 * math.pi)
    step = math.radians(5.0)
    for k in range(72):
        theta = theta0 + k * step
        end = start + length * np.array([math.cos(theta), math.sin(theta)])
        if np.all(np.abs(end) <= limit):
            return end
    raise ValueError(
        f"no direction fits a line of length {length:g} from {tuple(start)} inside "
        f"[-{limit}, {limit}]^2; choose another start or a shorter line"
    )


def expected_positions(
    cfg: FormationConfig,
    landmarks: Any,
    n_agents: int,
    rng: np.random.Generator | None = None,
    agent_positions: Any = None,
) -> np.ndarray:
    """Expected positions (n_agents, 2) of the formation for this episode.

    ``landmarks`` (L, 2) with L = :func:`landmark_count`. ``rng`` is used only for the random
    parts (arrow ``half_angle: null``, circle ``phase: random``); ``agent_positions`` (N, 2) only
    for circle ``phase: agents``. Call once per episode, at reset, and keep the result.
    """
    check_agent_count(cfg, n_agents)
    landmarks = _as_points(landmarks, "landmarks")
    if landmarks.shape[0] < landmark_count(cfg):
        raise ValueError(f"shape {cfg.shape!r} needs {landmark_count(cfg)} landmark(s)")
    centre = landmarks[0]
    k = np.arange(n_agents)

    if isinstance(cfg, CircleFormation):
        if cfg.phase in ("agents", "turning"):
            if agent_positions is None:
                raise ValueError("circle phase 'agents' needs agent_positions")
            rel = _as_points(agent_positions, "agent_positions") - centre
            # Smallest polar angle in [0, 2pi), the reference's rule. The reference redoes this
            # every step so the ring turns with the agents; we fix it at reset so the targets
            # are stable within an episode.
            phase = float(np.min(np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2.0 * math.pi)))
        elif cfg.phase == "random":
            phase = _require_rng(rng, "circle phase 'random'").uniform(0.0, 2.0 * math.pi)
        else:
            phase = float(cfg.phase)
        theta = phase + 2.0 * math.pi * k / n_agents
        return centre + cfg.radius * np.stack([np.cos(theta), np.sin(theta)], axis=-1)

    if isinstance(cfg, LineFormation):
        end = landmarks[1]
        if n_agents == 1:
            return centre[None, :].copy()
        # start + k * length/(N-1) * direction, with length and direction taken from the two
        # landmarks so fixed ends and drawn ends are treated alike.
        frac = k / (n_agents - 1)
        return centre + frac[:, None] * (end - centre)

    if isinstance(cfg, ArrowFormation):
        if cfg.half_angle is None:
            half_angle = _require_rng(rng, "arrow half_angle None").uniform(0.0, math.pi / 2)
        else:
            half_angle = cfg.half_angle
        dirs = _arrow_directions(half_angle)
        return centre + cfg.spacing * (k + 1)[:, None] * dirs[k % 2]

    if isinstance(cfg, InfinityFormation):
        n_right = n_agents // 2
        # Reference sampling: floor(N/2) values on the right lobe in [0, pi - 0.1) and the rest
        # on the left lobe in [pi + 0.5, 2pi), both ends excluded. (The reference wraps t to
        # [-pi, pi); the curve is 2pi-periodic, so the points are the same.)
        t = np.concatenate(
            [
                np.linspace(0.0, math.pi - 0.1, n_right, endpoint=False),
                np.linspace(math.pi + 0.5, 2.0 * math.pi, n_agents - n_right, endpoint=False),
            ]
        )
        return centre + _infinity_points(cfg.half_width, t)

    if isinstance(cfg, PointsFormation):
        return centre + np.asarray(cfg.points, dtype=float)

    if isinstance(cfg, CurveFormation):
        t = _curve_t_values(cfg.t_range, cfg.closed, n_agents)
        return centre + _eval_curve(cfg.x, cfg.y, t)

    raise TypeError(f"not a formation config: {type(cfg).__name__}")


#: Expected positions closer than (1 - this) x 2 agent radii are refused: slots exactly two
#: radii apart (a line of length 0.2 for 3 agents of radius 0.05) must not fail on rounding.
_SLOT_TOLERANCE = 1e-9


def close_slots(positions: Any, min_distance: float) -> tuple[int, int, float] | None:
    """The first pair ``(i, j, distance)`` (i < j, in row order) of ``positions`` (N, 2) closer
    than ``min_distance``; None when every pair keeps it."""
    pts = np.asarray(positions, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return None
    diff = pts[:, None, :] - pts[None, :, :]
    dist = np.sqrt((diff * diff).sum(axis=-1))
    close = np.triu(dist < min_distance * (1.0 - _SLOT_TOLERANCE), k=1)
    if not close.any():
        return None
    i, j = (int(v) for v in np.argwhere(close)[0])
    return i, j, float(dist[i, j])


def _point_text(p: np.ndarray) -> str:
    return "(" + ", ".join(repr(round(float(v), 3) + 0.0) for v in p) + ")"


def slot_problem(positions: Any, agent_radius: float) -> str | None:
    """None when the expected ``positions`` (N, 2) are at least two agent radii apart, else
    one sentence naming the first pair that is not: two agents cannot both sit on it."""
    pts = np.asarray(positions, dtype=float).reshape(-1, 2)
    found = close_slots(pts, 2.0 * agent_radius)
    if found is None:
        return None
    i, j, d = found
    a, b = _point_text(pts[i]), _point_text(pts[j])
    where = a if a == b else f"{a} and {b}"
    return (f"expected positions {i} and {j} are {d:.3f} apart at {where}, closer than "
            f"2 x agents.radius = {2.0 * agent_radius:g}")


def _fixed_positions(cfg: FormationConfig, n_agents: int) -> np.ndarray | None:
    """Expected positions that do not depend on the episode, else None.

    With fixed ``landmarks``, the positions themselves; otherwise offsets from landmark 0
    (for a shape whose distances do not depend on where its landmark lies). A circle's phase
    turns the ring without changing distances: a phase chosen per episode is taken as 0. A
    line between random landmarks and an arrow with a random half angle are not fixed.
    """
    if isinstance(cfg, ArrowFormation) and cfg.half_angle is None:
        return None
    if isinstance(cfg, CircleFormation) and isinstance(cfg.phase, str):
        cfg = cfg.model_copy(update={"phase": 0.0})
    if cfg.landmarks is not None:
        landmarks = np.asarray(cfg.landmarks, dtype=float)
    elif isinstance(cfg, LineFormation):
        return None
    else:
        landmarks = np.zeros((landmark_count(cfg), 2))
    return expected_positions(cfg, landmarks, n_agents)


def slot_clash(cfg: FormationConfig, n_agents: int, agent_radius: float) -> str | None:
    """:func:`slot_problem` of the shape's expected positions where they are known before an
    episode (see ``_fixed_positions``); the rest are checked at placement."""
    positions = _fixed_positions(cfg, n_agents)
    return None if positions is None else slot_problem(positions, agent_radius)


@dataclass(frozen=True)
class ShapeTest:
    """One episode's success test of a shape, reduced to segments and a distance range.

    ``d`` is an agent's distance to the nearest segment (``starts[m]`` to ``ends[m]``; a
    segment with equal ends is a point). ``band`` (circle): the agent passes iff
    ``low < d < high``; otherwise iff ``d <= high``. Built once per episode by
    :func:`shape_test`, so the per-step test is :func:`shape_test_passes` and nothing else.
    """

    starts: np.ndarray  # (M, 2)
    ends: np.ndarray  # (M, 2)
    band: bool
    low: float
    high: float

    def passes(self, positions: Any) -> np.ndarray:
        """Per-agent success, bool (N,), of ``positions`` (N, 2)."""
        return shape_test_passes(
            self.starts, self.ends, _as_points(positions, "positions"), self.band, self.low,
            self.high,
        )


def shape_test_passes(
    starts: np.ndarray,
    ends: np.ndarray,
    positions: np.ndarray,
    band: bool,
    low: float,
    high: float,
) -> np.ndarray:
    """The test of a :class:`ShapeTest` for ``positions`` (..., N, 2) -> bool (..., N).

    ``starts``/``ends`` (..., M, 2) may carry the same leading axes as ``positions`` (one
    episode's segments per env of a batch); the answer for each is bit for bit the answer of
    that problem alone.
    """
    d = _min_segment_distance(positions, starts, ends)
    if band:
        return (low < d) & (d < high)
    return d <= high


def shape_test(
    cfg: FormationConfig,
    landmarks: Any,
    *,
    expected: Any = None,
    n_agents: int | None = None,
) -> ShapeTest:
    """The per-agent success test (paper §4.5.1) of this episode's shape as a :class:`ShapeTest`.

    ``landmarks`` (L, 2) as for :func:`expected_positions`. ``expected`` (M, 2) is this
    episode's expected positions; only the arrow needs it, and only with ``half_angle: null``
    (the drawn angle is read back from expected position 0). The arrow's arm lengths follow
    the number of expected positions (``expected``'s rows, else ``n_agents``).

    * circle: the centre as a point, band ``(1 - tol) R < d < (1 + tol) R``;
    * line: the segment between the two landmarks, ``d <= tol``;
    * arrow: the two arms from the tip, ``d <= tol``;
    * infinity: the two lobe-circle centres (:func:`infinity_lobes`) as points,
      ``d <= lobe radius + tol``;
    * points: the points, ``d <= tol``;
    * curve: the ``samples``-point polyline, ``d <= tol``.
    """
    landmarks = _as_points(landmarks, "landmarks")
    centre = landmarks[0]
    inf = -math.inf

    if isinstance(cfg, CircleFormation):
        pts = centre[None, :].copy()
        return ShapeTest(pts, pts.copy(), True, (1.0 - cfg.tolerance) * cfg.radius,
                         (1.0 + cfg.tolerance) * cfg.radius)

    if isinstance(cfg, LineFormation):
        return ShapeTest(landmarks[0:1].copy(), landmarks[1:2].copy(), False, inf, cfg.tolerance)

    if isinstance(cfg, ArrowFormation):
        if cfg.half_angle is not None:
            half_angle = cfg.half_angle
        elif expected is not None:
            first = _as_points(expected, "expected")[0] - centre
            # Expected position 0 lies on the + arm along (sin a, -cos a).
            half_angle = math.atan2(first[0], -first[1])
        else:
            raise ValueError("arrow with half_angle None needs this episode's expected positions")
        if expected is not None:
            n = _as_points(expected, "expected").shape[0]
        elif n_agents is not None:
            n = n_agents
        else:
            raise ValueError("arrow success test needs expected positions or n_agents")
        dirs = _arrow_directions(half_angle)
        # Each arm runs from the tip to its farthest expected position plus one spacing, so an
        # agent a little beyond the last slot still counts. Agent k (k even: + arm, odd: - arm)
        # sits at spacing*(k+1); an arm with no agent (the - arm for N = 1) is one spacing long.
        last_plus = n - 1 if (n - 1) % 2 == 0 else n - 2
        last_minus = n - 1 if (n - 1) % 2 == 1 else n - 2
        lengths = np.array(
            [
                cfg.spacing * (last + 2) if last >= 0 else cfg.spacing
                for last in (last_plus, last_minus)
            ]
        )
        ends = centre + lengths[:, None] * dirs
        return ShapeTest(np.stack([centre, centre]), ends, False, inf, cfg.tolerance)

    if isinstance(cfg, InfinityFormation):
        offsets, radius = infinity_lobes(cfg)
        pts = centre + offsets
        return ShapeTest(pts, pts.copy(), False, inf, radius + cfg.tolerance)

    if isinstance(cfg, PointsFormation):
        pts = centre + np.asarray(cfg.points, dtype=float)
        return ShapeTest(pts, pts.copy(), False, inf, cfg.tolerance)

    if isinstance(cfg, CurveFormation):
        verts = centre + _curve_points(cfg.x, cfg.y, cfg.t_range, cfg.closed, cfg.samples)
        return ShapeTest(verts[:-1].copy(), verts[1:].copy(), False, inf, cfg.tolerance)

    raise TypeError(f"not a formation config: {type(cfg).__name__}")


def shape_success(
    cfg: FormationConfig,
    landmarks: Any,
    positions: Any,
    *,
    expected: Any = None,
) -> np.ndarray:
    """Per-agent formation success (paper §4.5.1): bool array (N,) for ``positions`` (N, 2).

    ``landmarks`` (L, 2) as for :func:`expected_positions`. ``expected`` (M, 2) is this
    episode's expected positions; only the arrow needs it, and only with ``half_angle: null``
    (the drawn angle is read back from expected position 0). The arrow's arm lengths follow
    the number of expected positions (``expected``'s rows, else ``positions``' rows). The
    test itself is :func:`shape_test`'s.
    """
    positions = _as_points(positions, "positions")
    test = shape_test(cfg, landmarks, expected=expected, n_agents=positions.shape[0])
    return test.passes(positions)


def shape_time_fraction(passes: Any, episode_length: int) -> float:
    """The episode fraction T by shape test, from a whole record of shape-test results.

    ``passes`` (S + 1, N) bool: row t is every agent's shape test after step t (row 0 at
    reset), up to the current step S. If some agent fails at step S the answer is 1.0;
    otherwise it is s / ``episode_length``, where s is the first step from which every agent
    passes at every step up to S. The env computes the same number step by step (its
    ``shape_time_fraction`` metric); this is the definition, for recorded trajectories.
    """
    passes = np.asarray(passes, dtype=bool)
    if passes.ndim != 2 or passes.shape[0] < 1:
        raise ValueError(f"passes must have shape (steps + 1, n_agents), got {passes.shape}")
    all_pass = passes.all(axis=1)
    if not all_pass[-1]:
        return 1.0
    failing = np.flatnonzero(~all_pass)
    since = 0 if failing.size == 0 else int(failing[-1]) + 1
    return since / episode_length


def first_pass_metrics(
    passes: Any, path_lengths: Any, episode_length: int
) -> tuple[np.ndarray, float]:
    """Per-agent distance and the episode fraction T at the first pass of the shape test
    (the reference code's formation D and T), from a whole record.

    ``passes`` (S + 1, N) bool as in :func:`shape_time_fraction`; ``path_lengths`` (S + 1, N):
    every agent's path length after step t. An agent's distance is its path length at the
    first step its shape test passes (its current one if it never passed); T is the latest
    first-pass step over ``episode_length``, or 1.0 if some agent never passed. The env
    keeps the same numbers step by step (``first_pass_distance`` is the sum of the
    distances, ``first_pass_time_fraction`` is T).
    """
    passes = np.asarray(passes, dtype=bool)
    lengths = np.asarray(path_lengths, dtype=np.float64)
    if passes.ndim != 2 or passes.shape[0] < 1 or lengths.shape != passes.shape:
        raise ValueError(f"passes and path_lengths must both have shape (steps + 1, n_agents), "
                         f"got {passes.shape} and {lengths.shape}")
    passed = passes.any(axis=0)
    first = passes.argmax(axis=0)  # first True row (0 where none: masked below)
    columns = np.arange(passes.shape[1])
    distances = np.where(passed, lengths[first, columns], lengths[-1])
    t = float(first.max()) / episode_length if passed.all() else 1.0
    return distances, t


def _require_rng(rng: np.random.Generator | None, what: str) -> np.random.Generator:
    if rng is None:
        raise ValueError(f"{what} needs a numpy Generator (rng) for its per-episode draw")
    return rng

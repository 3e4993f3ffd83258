"""Formation shapes: expected positions, success tests and finishing in the envs (the
shape models' own validation: tests/test_formation_shapes.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from loop_vector_env import LoopVectorEnv

import pymunk_fair
from pymunk_fair import formation
from pymunk_fair.formation import (
    ArrowFormation,
    CircleFormation,
    CurveFormation,
    FormationConfig,
    InfinityFormation,
    LineFormation,
    PointsFormation,
    expected_positions,
    infinity_lobes,
    parse_formation,
    second_landmark,
    shape_success,
)
from pymunk_fair.scenario import load_scenario
from pymunk_fair.vector import make_vector_env

N_AGENTS = [1, 3, 5, 7, 10]
HALF_SIZE = 1.0  # default arena [-1, 1]^2


def _landmarks(cfg: FormationConfig, rng: np.random.Generator) -> np.ndarray:
    """What the env does, minus obstacle checks: fixed points, or a draw in the region."""
    if cfg.landmarks is not None:
        return np.asarray(cfg.landmarks, dtype=float)
    if isinstance(cfg, LineFormation):
        start = np.asarray(cfg.start, dtype=float)
        return np.stack([start, second_landmark(cfg, start, rng, HALF_SIZE)])
    return rng.uniform(-1.0, 1.0, (1, 2)) * cfg.landmark_region_scale * HALF_SIZE


def _episode(cfg: FormationConfig, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    landmarks = _landmarks(cfg, rng)
    agents = rng.uniform(-1.0, 1.0, (n, 2))
    expected = expected_positions(cfg, landmarks, n, rng, agents)
    return landmarks, agents, expected


def _success(cfg, landmarks, positions, expected):
    ok = shape_success(cfg, landmarks, positions, expected=expected)
    assert ok.dtype == bool and ok.shape == (len(positions),)
    return ok


def _points_cfg(n: int) -> PointsFormation:
    pts = [(0.1 * i, -0.05 * i * i) for i in range(n)]
    return PointsFormation(points=pts)


# ------------------------------------------------------------------------------------ circle


@pytest.mark.parametrize("n", N_AGENTS)
def test_circle_positions_on_ring_and_succeed(n: int) -> None:
    cfg = CircleFormation()
    landmarks, agents, expected = _episode(cfg, n, seed=n)
    centre = landmarks[0]
    assert expected.shape == (n, 2)
    rel = expected - centre
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), cfg.radius, rtol=0, atol=1e-12)
    # Evenly spaced angles, counter-clockwise from expected position 0.
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    steps = np.mod(np.diff(ang), 2 * math.pi)
    np.testing.assert_allclose(steps, 2 * math.pi / n, atol=1e-12)
    assert _success(cfg, landmarks, expected, expected).all()
    # Off the band: inside, outside, at the centre.
    off = centre + np.array([[0.8 * cfg.radius, 0.0], [0.0, 1.2 * cfg.radius], [0.0, 0.0]])
    assert not _success(cfg, landmarks, off, expected).any()


def test_circle_band_is_relative_and_strict() -> None:
    cfg = CircleFormation(radius=0.5, tolerance=0.05)
    lm = np.zeros((1, 2))
    r = np.array([0.474, 0.476, 0.524, 0.526])
    ok = shape_success(cfg, lm, np.stack([r, np.zeros(4)], axis=1))
    assert ok.tolist() == [False, True, True, False]


@pytest.mark.parametrize("n", N_AGENTS)
def test_circle_phase_agents_uses_smallest_polar_angle(n: int) -> None:
    cfg = CircleFormation()
    rng = np.random.default_rng(100 + n)
    centre = np.array([[0.2, -0.1]])
    agents = rng.uniform(-1.0, 1.0, (n, 2))
    expected = expected_positions(cfg, centre, n, rng, agents)
    rel_agents = agents - centre[0]
    theta_min = np.min(np.mod(np.arctan2(rel_agents[:, 1], rel_agents[:, 0]), 2 * math.pi))
    rel0 = expected[0] - centre[0]
    assert math.isclose(np.mod(math.atan2(rel0[1], rel0[0]), 2 * math.pi), theta_min, abs_tol=1e-12)


def test_circle_phase_fixed_and_random() -> None:
    lm = np.zeros((1, 2))
    fixed = expected_positions(CircleFormation(phase=math.pi / 2), lm, 4)
    np.testing.assert_allclose(fixed[0], [0.0, 0.5], atol=1e-12)
    a = expected_positions(CircleFormation(phase="random"), lm, 4, np.random.default_rng(3))
    b = expected_positions(CircleFormation(phase="random"), lm, 4, np.random.default_rng(3))
    c = expected_positions(CircleFormation(phase="random"), lm, 4, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    with pytest.raises(ValueError, match="agent_positions"):
        expected_positions(CircleFormation(), lm, 4, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rng"):
        expected_positions(CircleFormation(phase="random"), lm, 4)


# -------------------------------------------------------------------------------------- line


@pytest.mark.parametrize("n", N_AGENTS)
def test_line_positions_collinear_even_and_succeed(n: int) -> None:
    cfg = LineFormation()
    landmarks, _, expected = _episode(cfg, n, seed=n)
    start, end = landmarks
    assert expected.shape == (n, 2)
    np.testing.assert_allclose(expected[0], start)
    np.testing.assert_allclose(np.linalg.norm(end - start), cfg.length)
    if n > 1:
        np.testing.assert_allclose(expected[-1], end, atol=1e-12)
        direction = (end - start) / np.linalg.norm(end - start)
        rel = expected - start
        cross = rel[:, 0] * direction[1] - rel[:, 1] * direction[0]
        np.testing.assert_allclose(cross, 0.0, atol=1e-12)
        gaps = np.linalg.norm(np.diff(expected, axis=0), axis=1)
        np.testing.assert_allclose(gaps, cfg.length / (n - 1), atol=1e-12)
    assert _success(cfg, landmarks, expected, expected).all()
    direction = (end - start) / cfg.length
    normal = np.array([-direction[1], direction[0]])
    mid = 0.5 * (start + end)
    off = np.stack(
        [
            mid + 0.2 * normal,  # beside the line
            end + 0.3 * direction,  # on the infinite line but past the end: the segment rule
            start - 0.3 * direction,
        ]
    )
    assert not _success(cfg, landmarks, off, expected).any()


def test_line_far_end_inside_arena() -> None:
    cfg = LineFormation()
    limit = HALF_SIZE - cfg.end_margin
    for seed in range(300):
        end = second_landmark(cfg, cfg.start, np.random.default_rng(seed), HALF_SIZE)
        assert np.all(np.abs(end) <= limit + 1e-12)
        assert math.isclose(np.linalg.norm(end - np.asarray(cfg.start)), cfg.length)


def test_line_no_fitting_direction_raises() -> None:
    # From the centre every point of a 1.6 line's end circle leaves [-0.95, 0.95]^2.
    with pytest.raises(ValueError, match="no direction fits"):
        second_landmark(LineFormation(), (0.0, 0.0), np.random.default_rng(0), HALF_SIZE)


def test_line_fixed_landmarks() -> None:
    cfg = parse_formation({"shape": "line", "landmarks": [[0, 0], [0.4, 0.3]]})
    exp = expected_positions(cfg, cfg.landmarks, 3)
    np.testing.assert_allclose(exp, [[0, 0], [0.2, 0.15], [0.4, 0.3]])


# ------------------------------------------------------------------------------------- arrow


@pytest.mark.parametrize("half_angle", [None, 0.4])
@pytest.mark.parametrize("n", N_AGENTS)
def test_arrow_positions_on_arms_and_succeed(n: int, half_angle: float | None) -> None:
    cfg = ArrowFormation(half_angle=half_angle)
    landmarks, _, expected = _episode(cfg, n, seed=n)
    tip = landmarks[0]
    assert expected.shape == (n, 2)
    rel = expected - tip
    k = np.arange(n)
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), cfg.spacing * (k + 1), atol=1e-12)
    # Angle from straight down: +a for even k, -a for odd k, all the same a.
    from_down = np.arctan2(rel[:, 0], -rel[:, 1])
    a = from_down[0]
    if half_angle is None:
        assert 0.0 <= a <= math.pi / 2
    else:
        assert math.isclose(a, half_angle)
    np.testing.assert_allclose(from_down, np.where(k % 2 == 0, a, -a), atol=1e-12)
    assert _success(cfg, landmarks, expected, expected).all()
    off = tip + np.array([[0.0, 0.3], [0.0, 0.5], [0.6, 0.6], [-0.6, 0.6]])  # above the tip
    assert not _success(cfg, landmarks, off, expected).any()


def test_arrow_success_geometry() -> None:
    cfg = ArrowFormation(half_angle=math.pi / 4, tolerance=0.1)
    tip = np.zeros((1, 2))
    exp = expected_positions(cfg, tip, 5)  # + arm: 0.1, 0.3, 0.5; - arm: 0.2, 0.4
    down_right = np.array([math.sin(math.pi / 4), -math.cos(math.pi / 4)])
    down_left = down_right * [-1, 1]
    normal = np.array([down_right[1], -down_right[0]]) * -1
    pts = np.stack(
        [
            0.3 * down_right + 0.09 * normal,  # near the + arm
            0.65 * down_right,  # past the last slot (0.5) by > tol, but near the end (0.6)
            0.75 * down_right,  # beyond the extended arm end (0.6) by more than tol
            0.55 * down_left,  # - arm: last slot 0.4, extended to 0.5
            0.65 * down_left,  # beyond the - arm end by more than tol
            np.array([0.0, -0.5]),  # between the arms, ~0.35 from each
        ]
    )
    ok = shape_success(cfg, tip, pts, expected=exp)
    assert ok.tolist() == [True, True, False, True, False, False]


def test_arrow_random_angle_needs_expected_and_is_reproducible() -> None:
    cfg = ArrowFormation()
    tip = np.zeros((1, 2))
    with pytest.raises(ValueError, match="expected positions"):
        shape_success(cfg, tip, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="rng"):
        expected_positions(cfg, tip, 3)
    a = expected_positions(cfg, tip, 5, np.random.default_rng(7))
    b = expected_positions(cfg, tip, 5, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------------- infinity


def _reference_t(n: int) -> np.ndarray:
    right = n // 2
    return np.concatenate(
        [
            np.linspace(0, math.pi - 0.1, right, endpoint=False),
            np.linspace(math.pi + 0.5, 2 * math.pi, n - right, endpoint=False),
        ]
    )


@pytest.mark.parametrize("n", N_AGENTS)
def test_infinity_positions_on_curve_and_succeed(n: int) -> None:
    cfg = InfinityFormation()
    landmarks, _, expected = _episode(cfg, n, seed=n)
    r = cfg.half_width
    assert expected.shape == (n, 2)
    rel = expected - landmarks[0]
    # Implicit form: with u = x / 1.5R and v = y / 2R the curve is the unit lemniscate of
    # Bernoulli (u^2 + v^2)^2 = u^2 - v^2 (the parametrisation is the standard one shifted by
    # pi/2), an independent check of the parametric formula.
    u, v = rel[:, 0] / (1.5 * r), rel[:, 1] / (2 * r)
    np.testing.assert_allclose((u**2 + v**2) ** 2, u**2 - v**2, atol=1e-12)
    t = _reference_t(n)
    np.testing.assert_allclose(u, np.sin(t) / (1 + np.cos(t) ** 2), atol=1e-12)
    np.testing.assert_allclose(v, np.sin(t) * np.cos(t) / (1 + np.cos(t) ** 2), atol=1e-12)
    assert _success(cfg, landmarks, expected, expected).all()
    off = landmarks[0] + np.array([[0.0, 0.8], [1.25, 0.0], [-1.25, 0.0], [0.0, -0.6]])
    assert not _success(cfg, landmarks, off, expected).any()


def test_infinity_lobes_match_curve() -> None:
    cfg = InfinityFormation(half_width=0.4)
    offsets, radius = infinity_lobes(cfg)
    t = np.linspace(0, 2 * math.pi, 20001)
    x = 1.5 * cfg.half_width * np.sin(t) / (1 + np.cos(t) ** 2)
    assert math.isclose(radius, 0.5 * x.max(), rel_tol=1e-6)
    np.testing.assert_allclose(offsets, [[x.max() / 2, 0], [x.min() / 2, 0]], atol=1e-6)
    # The threshold is the lobe radius plus the tolerance, around either centre.
    lm = np.zeros((1, 2))
    edge = radius + cfg.tolerance
    pts = np.array([[offsets[0, 0] + edge - 1e-9, 0], [offsets[1, 0] - edge - 1e-6, 0]])
    assert shape_success(cfg, lm, pts).tolist() == [True, False]


# ------------------------------------------------------------------------------------ points


@pytest.mark.parametrize("n", N_AGENTS)
def test_points_positions_and_success(n: int) -> None:
    cfg = _points_cfg(n)
    landmarks, _, expected = _episode(cfg, n, seed=n)
    np.testing.assert_allclose(expected, landmarks[0] + np.asarray(cfg.points))
    assert _success(cfg, landmarks, expected, expected).all()
    off = expected + np.array([0.0, cfg.tolerance * 1.5])
    # Shifted points can land near another point; keep only those that do not.
    d = np.linalg.norm(off[:, None] - expected[None], axis=-1).min(axis=1)
    assert not _success(cfg, landmarks, off[d > cfg.tolerance], expected).any()


# ------------------------------------------------------------------------------------- curve


@pytest.mark.parametrize("closed", [True, False])
@pytest.mark.parametrize("n", N_AGENTS)
def test_curve_positions_equal_expression_and_succeed(n: int, closed: bool) -> None:
    cfg = CurveFormation(x="0.4*cos(t)", y="0.25*sin(2*t) + 0.1*t/pi", closed=closed)
    landmarks, _, expected = _episode(cfg, n, seed=n)
    t = np.linspace(0, 2 * math.pi, n, endpoint=not closed)
    want = np.stack([0.4 * np.cos(t), 0.25 * np.sin(2 * t) + 0.1 * t / math.pi], axis=1)
    np.testing.assert_allclose(expected, landmarks[0] + want, atol=1e-12)
    assert _success(cfg, landmarks, expected, expected).all()
    off = landmarks[0] + np.array([[0.0, 0.0 + 0.6], [0.9, 0.0], [0.0, -0.5]])
    assert not _success(cfg, landmarks, off, expected).any()


def test_curve_success_between_samples_and_closing() -> None:
    # A semicircle declared closed is closed by its chord, an open one is not.
    lm = np.zeros((1, 2))
    kw = {"x": "0.5*cos(t)", "y": "0.5*sin(t)", "t_range": (0.0, "pi")}
    closed = CurveFormation(closed=True, **kw)
    opened = CurveFormation(closed=False, **kw)
    pts = np.array([[0.0, 0.0], [0.5 * math.cos(1.234), 0.5 * math.sin(1.234) + 0.04]])
    assert shape_success(closed, lm, pts).tolist() == [True, True]
    assert shape_success(opened, lm, pts).tolist() == [False, True]


# ----------------------------------------------------------------------------- shared checks


SHAPES = [
    CircleFormation(),
    CircleFormation(phase="random"),
    LineFormation(),
    ArrowFormation(),
    InfinityFormation(),
    CurveFormation(x="0.3*cos(t)", y="0.2*sin(t)"),
]


@pytest.mark.parametrize("cfg", SHAPES, ids=lambda c: c.shape)
def test_seed_reproducibility(cfg: FormationConfig) -> None:
    for n in N_AGENTS:
        a = _episode(cfg, n, seed=42)
        b = _episode(cfg, n, seed=42)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


# ----------------------------------------------------------- shape tests as episode metrics


def _shape_cases():
    """(cfg, n) for every shape, with on-shape positions that are not on an expected one."""
    return [
        (CircleFormation(), 3),
        (CircleFormation(phase="random"), 5),
        (LineFormation(), 3),
        (LineFormation(), 5),
        (ArrowFormation(), 3),
        (ArrowFormation(half_angle=0.6), 5),
        (InfinityFormation(), 3),
        (InfinityFormation(), 5),
        (_points_cfg(3), 3),
        (CurveFormation(x="0.4*cos(t)", y="0.25*sin(2*t)"), 4),
    ]


def _on_shape(cfg: FormationConfig, landmarks, expected) -> np.ndarray:
    """One position per agent that passes the shape test; off the expected positions by more
    than the goal threshold (0.05) wherever the shape allows it (not for ``points``)."""
    n = len(expected)
    centre = landmarks[0]
    k = np.arange(n)
    if isinstance(cfg, CircleFormation):  # mid-arc between neighbouring slots
        rel = expected - centre
        theta = np.arctan2(rel[:, 1], rel[:, 0]) + math.pi / n
        return centre + cfg.radius * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    if isinstance(cfg, LineFormation):  # along the segment between slots, a little aside
        end = landmarks[1]
        direction = (end - centre) / np.linalg.norm(end - centre)
        normal = np.array([-direction[1], direction[0]])
        frac = (k % (n - 1) + 0.5) / (n - 1)  # midway between neighbouring slots
        return centre + frac[:, None] * (end - centre) + 0.05 * normal
    if isinstance(cfg, ArrowFormation):  # on an arm, halfway between two slots of that arm
        first = expected[0] - centre
        a = math.atan2(first[0], -first[1])
        dirs = np.array([[math.sin(a), -math.cos(a)], [-math.sin(a), -math.cos(a)]])
        return centre + cfg.spacing * (k + 2)[:, None] * dirs[k % 2]
    if isinstance(cfg, InfinityFormation):  # near the lobe-circle centres
        offsets, _ = infinity_lobes(cfg)
        return centre + offsets[k % 2] + np.stack([np.zeros(n), 0.02 * k], axis=1)
    if isinstance(cfg, PointsFormation):  # only the points themselves pass
        return expected + np.array([0.03, 0.0])
    if isinstance(cfg, CurveFormation):  # the curve between two samples
        t = np.linspace(0.0, 2 * math.pi, n, endpoint=False) + math.pi / n
        return centre + np.stack([0.4 * np.cos(t), 0.25 * np.sin(2 * t)], axis=1)
    raise TypeError(cfg)


# Rows: steps 0 (reset) .. 10; columns: agents (a fourth and fifth agent copy agent 0).
_PATTERN = np.array(
    [
        [0, 0, 0],
        [1, 0, 0],
        [1, 1, 0],
        [1, 1, 1],  # every agent passes from step 3 ...
        [1, 1, 1],
        [1, 0, 1],  # ... until agent 1 leaves the shape at step 5
        [1, 1, 1],  # and every agent passes again from step 6 to the end
        [1, 1, 1],
        [1, 1, 1],
        [1, 1, 1],
        [1, 1, 1],
    ],
    dtype=bool,
)


def _trajectory(pattern: np.ndarray, on: np.ndarray, off: np.ndarray) -> np.ndarray:
    n = len(on)
    cols = [min(i, pattern.shape[1] - 1) if i < pattern.shape[1] else 0 for i in range(n)]
    mask = pattern[:, cols]
    return np.where(mask[..., None], on[None], off[None])


@pytest.mark.parametrize("case", range(len(_shape_cases())), ids=lambda i: _shape_cases()[i][0].shape)
def test_shape_metrics_on_known_trajectories(case: int) -> None:
    cfg, n = _shape_cases()[case]
    landmarks, _, expected = _episode(cfg, n, seed=case)
    test = formation.shape_test(cfg, landmarks, expected=expected)
    on = _on_shape(cfg, landmarks, expected)
    off = np.repeat(landmarks[:1] + 3.0, n, axis=0)  # far outside every shape
    assert test.passes(on).all() and not test.passes(off).any()
    np.testing.assert_array_equal(test.passes(on), _success(cfg, landmarks, on, expected))
    if not isinstance(cfg, PointsFormation):
        # The two measures disagree here: on the shape, yet off every expected position.
        gap = np.linalg.norm(on[:, None] - expected[None], axis=-1).min(axis=1)
        assert (gap > 0.05).all()

    length = 10
    traj = _trajectory(_PATTERN, on, off)
    passes = np.stack([test.passes(p) for p in traj])
    assert formation.shape_time_fraction(passes, length) == pytest.approx(0.6)  # from step 6
    assert passes[-1].mean() == 1.0  # shape_success at the end
    # Up to step 4 the run started at step 3; at step 5 agent 1 fails: T = 1.
    assert formation.shape_time_fraction(passes[:5], length) == pytest.approx(0.3)
    assert formation.shape_time_fraction(passes[:6], length) == 1.0
    # Agent 2 off the shape at the end: T = 1 and shape_success (n - 1) / n or less.
    ending = _PATTERN.copy()
    ending[-1, 2] = False
    passes = np.stack([test.passes(p) for p in _trajectory(ending, on, off)])
    assert formation.shape_time_fraction(passes, length) == 1.0
    assert passes[-1].mean() < 1.0
    # In the shape from the reset on: T = 0.
    still = np.stack([test.passes(on)] * (length + 1))
    assert formation.shape_time_fraction(still, length) == 0.0
    with pytest.raises(ValueError, match="shape"):
        formation.shape_time_fraction(np.ones(3, dtype=bool), length)


def test_shape_test_circle_band_is_open_at_its_exact_edges() -> None:
    cfg = CircleFormation(radius=0.5, tolerance=0.05)
    test = formation.shape_test(cfg, np.zeros((1, 2)))
    assert test.band and (test.low, test.high) == (0.95 * 0.5, 1.05 * 0.5)
    r = np.array([test.low, np.nextafter(test.low, 1), np.nextafter(test.high, 0), test.high])
    assert test.passes(np.stack([np.zeros(4), r], axis=1)).tolist() == [False, True, True, False]
    line = formation.shape_test(LineFormation(), [[0.0, 0.0], [1.0, 0.0]])
    edge = np.array([[0.5, line.high], [0.5, np.nextafter(line.high, 1)]])
    assert line.passes(edge).tolist() == [True, False]  # the others include their edge


@pytest.mark.parametrize(
    "cfg", [LineFormation(), ArrowFormation(), InfinityFormation(), CircleFormation()],
    ids=lambda c: c.shape,
)
def test_which_shape_tests_the_goal_threshold_implies(cfg: FormationConfig) -> None:
    """Within 0.05 of an expected position implies the line, arrow and infinity tests with
    their default tolerances; the circle's band (+-0.025) is narrower, so it does not."""
    angles = np.linspace(0.0, 2 * math.pi, 64, endpoint=False)
    ring = 0.0499 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    failures = 0
    for n in N_AGENTS:
        for seed in range(5):
            landmarks, _, expected = _episode(cfg, n, seed=seed)
            near = (expected[:, None, :] + ring[None]).reshape(-1, 2)
            ok = formation.shape_test(cfg, landmarks, expected=expected).passes(near)
            failures += int((~ok).sum())
    if isinstance(cfg, CircleFormation):
        assert failures > 0
    else:
        assert failures == 0


# ------------------------------------------------------------------ finishing in the envs

# Circle of radius 0.5 about (0, 0), slot k at angle 2 pi k / 3. Agent 0 is 0.04 from slot 0
# but at radius 0.46, outside the band 0.475..0.525; agent 1 is 0.02 from slot 1, at radius
# 0.52, inside the band; agent 2 is far from every slot.
_SLOT1 = np.array([math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)])
_HAND_BUILT = {
    "formation.landmarks": [[0.0, 0.0]],
    "formation.phase": 0.0,
    "agents.count": None,
    "agents.points": [[0.46, 0.0], (0.52 * _SLOT1).tolist(), [-0.6, -0.6]],
}


def _hand_built(finish_on: str, requires: bool | None) -> dict:
    extra = {"episode.finish_on": finish_on}
    if requires is not None:
        extra["formation.finish_requires_shape"] = requires
    return {**_HAND_BUILT, **extra}


@pytest.mark.parametrize("finish_on", ["assigned", "any_free_goal"])
@pytest.mark.parametrize("requires", [None, True, False], ids=["default", "true", "false"])
def test_circle_agent_near_a_slot_but_off_the_band_does_not_finish(finish_on, requires):
    overrides = _hand_built(finish_on, requires)
    env = pymunk_fair.parallel_env("formation-circle", **overrides)
    _, infos = env.reset(seed=0)
    c = env.landmarks[0]
    np.testing.assert_allclose(env.targets[:2], [[0.5, 0.0], 0.5 * _SLOT1], atol=1e-12)
    dist = np.linalg.norm(env.world.agent_pos[:2] - env.targets[:2], axis=1)
    radius = np.linalg.norm(env.world.agent_pos - c, axis=1)
    assert (dist < env.scenario.goals.threshold).all()  # both within 0.05 of their slot
    assert radius[0] < 0.475 < radius[1] < 0.525  # only agent 1 inside the band
    assert infos["agent_0"]["shape_success"] == pytest.approx(1 / 3)
    want = [requires is False, True, False]
    for _ in range(3):  # no-ops: nobody moves, so nothing changes after the first step
        _, _, _, _, infos = env.step({a: 0 for a in env.agents})
        assert [infos[a]["finished"] for a in env.possible_agents] == want
    assert infos["agent_0"]["success_rate"] == pytest.approx(sum(want) / 3)
    assert infos["agent_0"]["shape_success"] == pytest.approx(1 / 3)
    assert infos["agent_0"]["shape_time_fraction"] == 1.0

    # The batched env and the loop over single envs finish the same agents.
    dunder = {k.replace(".", "__"): v for k, v in overrides.items()}
    batch = make_vector_env("formation-circle", 2, **dunder)
    loop = LoopVectorEnv("formation-circle", 2, **dunder)
    batch.reset()
    loop.reset()
    zeros = np.zeros((2, 3), dtype=np.int64)
    res_b, res_l = batch.step(zeros), loop.step(zeros)
    np.testing.assert_array_equal(res_b.finished, [want, want])
    np.testing.assert_array_equal(res_l.finished, [want, want])
    np.testing.assert_array_equal(batch.shape_ok, [[False, True, False]] * 2)


def test_finished_agents_pass_the_shape_test_in_long_runs():
    """With the default (finish_requires_shape: true) every finished agent is inside the
    circle's band, in both finishing semantics; without it some finish outside."""
    outside = {}
    for requires in (True, False):
        for finish_on in ("assigned", "any_free_goal"):
            env = pymunk_fair.parallel_env(
                "formation-circle", **{"episode.finish_on": finish_on,
                                       "formation.finish_requires_shape": requires}
            )
            rng = np.random.default_rng(1)
            count = finished = 0
            for episode in range(6):
                obs, _ = env.reset(seed=episode)
                while env.agents:
                    obs, *_ = env.step({a: _greedy(obs[a]["ego"], rng) for a in env.agents})
                ok = env.shape_test.passes(env.world.agent_pos)
                count += int((env.finished & ~ok).sum())
                finished += int(env.finished.sum())
            assert finished > 0
            outside[requires, finish_on] = count
    assert outside[True, "assigned"] == outside[True, "any_free_goal"] == 0
    assert outside[False, "assigned"] + outside[False, "any_free_goal"] > 0


def _greedy(ego: np.ndarray, rng: np.random.Generator) -> int:
    """Towards the first goal slot, braking ahead of it (a no-op step keeps 3/4 of the
    velocity, so an agent coasts about 0.4 x its speed), with some noise."""
    if rng.random() < 0.1:
        return int(rng.integers(5))
    dx = float(ego[4]) - 0.4 * float(ego[2])
    dy = float(ego[5]) - 0.4 * float(ego[3])
    if max(abs(dx), abs(dy)) < 0.01:
        return 0
    if abs(dx) > abs(dy):
        return 1 if dx > 0 else 2
    return 3 if dy > 0 else 4


FORMATION_SCENARIOS = ["formation-circle", "formation-line", "formation-arrow",
                       "formation-infinity"]


@pytest.mark.parametrize("requires", [True, False])
@pytest.mark.parametrize("scenario", FORMATION_SCENARIOS)
def test_env_shape_metrics_equal_the_definition_on_its_trajectory(scenario, requires):
    """shape_success and shape_time_fraction in the infos, at every step, are the offline
    definitions applied to the trajectory so far."""
    env = pymunk_fair.parallel_env(scenario, **{"formation.finish_requires_shape": requires})
    length = env.scenario.episode.length
    rng = np.random.default_rng(3)
    below_one = 0
    first_pass_seen = False
    for episode in range(8):
        obs, infos = env.reset(seed=100 + episode)
        sc = env.scenario.formation
        history = []
        lengths = []
        while True:
            ok = shape_success(sc, env.landmarks, env.world.agent_pos, expected=env.targets)
            history.append(ok)
            lengths.append(env._core.path_length[0].copy())
            passes = np.stack(history)
            info = infos[next(iter(infos))]
            assert info["shape_success"] == pytest.approx(ok.mean(), abs=0)
            assert info["shape_time_fraction"] == formation.shape_time_fraction(passes, length)
            # The reference's D and T: path length and time frozen at the first pass.
            d_pass, t_pass = formation.first_pass_metrics(passes, np.stack(lengths), length)
            assert info["first_pass_time_fraction"] == t_pass
            assert info["first_pass_distance"] == pytest.approx(d_pass.sum(), rel=1e-12)
            assert info["first_pass_distance"] <= info["total_distance"] + 1e-12
            if ok.all() or t_pass < 1.0:
                first_pass_seen = True
            metrics = env.episode_metrics()
            assert metrics["shape_time_fraction"] == info["shape_time_fraction"]
            assert metrics["shape_success"] == info["shape_success"]
            if requires:  # finished agents are frozen inside the shape
                assert info["shape_success"] >= info["success_rate"]
                assert info["shape_time_fraction"] <= info["time_fraction"]
            if not env.agents:
                break
            obs, _, _, _, infos = env.step({a: _greedy(obs[a]["ego"], rng) for a in env.agents})
        below_one += info["shape_time_fraction"] < 1.0
    assert first_pass_seen  # some episode has every agent pass, so T < 1 at first pass
    if requires or scenario != "formation-circle":
        assert below_one > 0  # the runs reach the shape, so T < 1 is exercised
    else:  # agents freeze within 0.05 of a slot, most of them off the band: T stays 1
        assert below_one == 0


def test_shape_time_fraction_restarts_when_an_agent_leaves_the_shape():
    """A scripted circle episode: every agent on the ring (mid-arc, so nobody finishes) from
    the reset, agent 0 pushed out at step 1, back in the band at step 7."""
    ang = np.array([1, 3, 5]) * math.pi / 3
    overrides = {
        "formation.landmarks": [[0.0, 0.0]],
        "formation.phase": 0.0,
        "agents.count": None,
        "agents.points": (0.5 * np.stack([np.cos(ang), np.sin(ang)], axis=1)).tolist(),
    }
    script = [3, 0, 4] + [0] * 22  # agent 0: +y, coast, -y, then no-ops to the end (25 steps)
    env = pymunk_fair.parallel_env("formation-circle", **overrides)
    _, infos = env.reset(seed=0)
    seen = [(infos["agent_0"]["shape_success"], infos["agent_0"]["shape_time_fraction"])]
    for a0 in script:
        _, _, _, _, infos = env.step({"agent_0": a0, "agent_1": 0, "agent_2": 0})
        seen.append((infos["agent_0"]["shape_success"], infos["agent_0"]["shape_time_fraction"]))
    assert not env.agents and not env.finished.any()
    assert seen[0] == (1.0, 0.0) and seen[1] == (1.0, 0.0)  # in the band from the reset on
    for t in range(2, 7):  # agent 0 off the band (radius > 0.525): T = 1
        assert seen[t] == (pytest.approx(2 / 3), 1.0), t
    for t in range(7, 26):  # all back in the band from step 7: T = 7 / 25
        assert seen[t] == (1.0, 7 / 25), t

    # The batched env and the loop report the same episode metrics at the episode's end.
    dunder = {k.replace(".", "__"): v for k, v in overrides.items()}
    batch = make_vector_env("formation-circle", 2, **dunder)
    loop = LoopVectorEnv("formation-circle", 2, **dunder)
    batch.reset()
    loop.reset()
    for t, a0 in enumerate(script):
        actions = np.zeros((2, 3), dtype=np.int64)
        actions[:, 0] = a0
        res_b, res_l = batch.step(actions), loop.step(actions)
        if t < len(script) - 1:
            np.testing.assert_array_equal(batch.shape_since, [0, 0] if t < 1 else
                                          ([-1, -1] if t < 6 else [7, 7]))
    assert res_b.episode_metrics == res_l.episode_metrics
    assert [m["shape_time_fraction"] for m in res_b.episode_metrics] == [7 / 25] * 2
    assert [m["shape_success"] for m in res_b.episode_metrics] == [1.0] * 2


def _hungarian_targets(pos: np.ndarray, targets: np.ndarray, finished: np.ndarray,
                       held: np.ndarray) -> np.ndarray:
    """The definition of formation_target: assigned, per env: min-sum matching of the active
    agents to the targets no finished agent holds; a finished agent keeps its target."""
    from scipy.optimize import linear_sum_assignment

    out = held.copy()
    act = np.flatnonzero(~finished)
    free = np.setdiff1d(np.arange(len(targets)), held[finished])
    cost = np.linalg.norm(pos[act, None] - targets[None, free], axis=2)
    rows, cols = linear_sum_assignment(cost)
    out[act[rows]] = free[cols]
    return out


@pytest.mark.parametrize("finish_on", ["assigned", "any_free_goal"])
def test_assigned_formation_target_is_the_central_min_sum_assignment(finish_on):
    """observation.formation_target: assigned: slot 1 of the ego vector and the goal feature
    of every agent node is the agent's target in a min-sum assignment over the expected
    positions, recomputed from every agent's position at every step (finished agents keep
    theirs), whatever the reward's assignment."""
    sc = load_scenario("formation-circle", **{
        "observation.formation_target": "assigned", "reward.variant": "FA+FR",
        "episode.finish_on": finish_on, "agents.count": 5})
    envs = make_vector_env(sc, 4, seed=11)
    obs = envs.reset()
    core = envs.core
    rng = np.random.default_rng(0)
    checked = finished_seen = differs = 0
    for _ in range(60):
        for k in range(4):
            pos, targets = core.pos[k], core.builder.targets[k]
            want = _hungarian_targets(pos, targets, core.finished[k], core.held[k])
            first = obs["ego"][k, :, 4:6].astype(np.float64) + pos
            assert np.allclose(first, targets[want], atol=1e-5)
            # The agent's own node in another agent's graph carries the same target.
            nodes = obs["nodes"][k]
            assert np.allclose(nodes[:, 0, 4:6] + pos, targets[want], atol=1e-5)
            nearest = np.linalg.norm(pos[:, None] - targets[None], axis=2).argmin(axis=1)
            differs += int((nearest != want).any())
            finished_seen += int(core.finished[k].any())
            checked += 1
        actions = np.stack([[_greedy(obs["ego"][k, i], rng) for i in range(5)]
                            for k in range(4)])
        obs = envs.step(actions).obs
    assert checked == 240 and finished_seen and differs  # both cases and a real difference


def test_assigned_formation_target_batch_equals_single_env():
    """Env k of a batch gives the observations of the PettingZoo env seeded alike."""
    over = {"observation.formation_target": "assigned"}
    envs = make_vector_env(load_scenario("formation-circle", **over), 3, seed=5)
    obs = envs.reset()
    single = pymunk_fair.parallel_env("formation-circle", **over)
    s_obs, _ = single.reset(seed=5 + 1000 * 2)
    for a, agent in enumerate(single.agents):
        assert np.array_equal(obs["ego"][2, a], s_obs[agent]["ego"])
        assert np.array_equal(obs["nodes"][2, a], s_obs[agent]["nodes"])


def test_assigned_formation_target_needs_a_formation():
    with pytest.raises(ValueError, match="observation.formation_target"):
        load_scenario("nav3", **{"observation.formation_target": "assigned"})


def test_turning_ring_follows_the_agents_smallest_polar_angle():
    """phase: turning recomputes the ring at every step (the reference's rule); phase: agents
    keeps the ring of the reset; both start from the same ring."""
    turning = pymunk_fair.parallel_env("formation-circle", **{"formation.phase": "turning"})
    fixed = pymunk_fair.parallel_env("formation-circle")
    obs, _ = turning.reset(seed=4)
    fixed.reset(seed=4)
    assert np.array_equal(turning.targets, fixed.targets)
    start = fixed.targets.copy()
    rng = np.random.default_rng(1)
    moved = 0
    for _ in range(15):
        actions = {a: int(rng.integers(5)) for a in turning.agents}
        obs, *_ = turning.step(actions)
        fixed.step(actions)
        pos = turning.world.agent_pos
        centre = turning.landmarks[0]
        want = formation.ring_positions(centre[None], 0.5, pos[None])[0]
        assert np.allclose(turning.targets, want, atol=1e-12)
        angles = np.mod(np.arctan2(*(pos - centre).T[::-1]), 2 * np.pi)
        assert np.isclose(np.mod(np.arctan2(*(want[0] - centre)[::-1]), 2 * np.pi), angles.min())
        first = obs[turning.agents[0]]["ego"][4:6] + pos[0]
        assert np.min(np.linalg.norm(want - first, axis=1)) < 1e-5  # slot 1 is a ring point
        moved += not np.allclose(turning.targets, start)
        assert np.array_equal(fixed.targets, start)
    assert moved


def test_line_length_arena_is_the_reference_rule():
    for size in (2.0, 3.0):
        sc = load_scenario("formation-line", **{"formation.length": "arena", "world.size": size})
        env = pymunk_fair.parallel_env(sc)
        env.reset(seed=2)
        ends = env.landmarks
        assert np.linalg.norm(ends[1] - ends[0]) == pytest.approx(0.8 * size)
    with pytest.raises(ValueError, match="formation"):
        load_scenario("formation-line", **{"formation.length": -1.0})

"""Formation shapes: configuration, expected positions and per-agent success tests.

A formation (paper §4.5) has one or two *landmarks* -- physical points in the arena that the
environment places and shows to the agents as ``goal`` nodes -- and one *expected position* per
agent, generated from the shape around the landmark(s). Agents cover the expected positions the
way they cover goals in navigation. Each shape also has a per-agent success test (paper §4.5.1).

Modules: :mod:`~pymunk_fair.formation.shapes` (the ``formation:`` block, one pydantic model per
shape), :mod:`~pymunk_fair.formation.positions` (the geometry of the expected positions),
:mod:`~pymunk_fair.formation.slots` (expected positions two agents cannot share) and
:mod:`~pymunk_fair.formation.success` (the shape tests and the metrics read from them); this
package exports their public names. Everything here is pure numpy: no pymunk, no torch.
Per-episode randomness comes only from the ``numpy.random.Generator`` passed in, so an env
seeded once is reproducible.

Typical use by the environment, once per episode::

    n_lm = landmark_count(cfg)
    landmarks = ...  # fixed cfg.landmarks, or drawn by the env (line: start + second_landmark)
    expected = expected_positions(cfg, landmarks, n_agents, rng, agent_positions)
    test = shape_test(cfg, landmarks, expected=expected)   # the episode's success test
    ...
    ok = test.passes(agent_positions)   # = shape_success(cfg, landmarks, pos, expected=...)
"""

from .positions import (
    expected_positions,
    infinity_lobes,
    line_length,
    ring_positions,
    second_landmark,
)
from .shapes import (
    ArrowFormation,
    CircleFormation,
    CurveFormation,
    FormationConfig,
    InfinityFormation,
    LandmarkMotion,
    LineFormation,
    PointsFormation,
    check_agent_count,
    landmark_count,
    parse_formation,
)
from .slots import close_slots, slot_clash, slot_problem
from .success import (
    ShapeTest,
    first_pass_metrics,
    shape_success,
    shape_test,
    shape_test_passes,
    shape_time_fraction,
)

__all__ = [
    "ArrowFormation",
    "CircleFormation",
    "CurveFormation",
    "FormationConfig",
    "InfinityFormation",
    "LandmarkMotion",
    "LineFormation",
    "PointsFormation",
    "ShapeTest",
    "check_agent_count",
    "close_slots",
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

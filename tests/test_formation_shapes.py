"""The formation: block's shape models: parsing, defaults, validation and refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import BaseModel, ValidationError

from pymunk_fair.formation import (
    ArrowFormation,
    CircleFormation,
    CurveFormation,
    FormationConfig,
    InfinityFormation,
    LineFormation,
    PointsFormation,
    check_agent_count,
    expected_positions,
    landmark_count,
    parse_formation,
)
from pymunk_fair.scenario import load_scenario


def test_points_count_must_match_agents() -> None:
    cfg = PointsFormation(points=[(0, 0), (0.1, 0)])
    check_agent_count(cfg, 2)
    with pytest.raises(ValueError, match="2 point.*3 agent"):
        check_agent_count(cfg, 3)
    with pytest.raises(ValueError, match="one offset per agent"):
        expected_positions(cfg, np.zeros((1, 2)), 3)
    with pytest.raises(ValueError, match="at least one agent"):
        check_agent_count(CircleFormation(), 0)


def test_curve_t_range_accepts_constant_expressions() -> None:
    cfg = parse_formation({"shape": "curve", "t_range": ["-pi/2", "3*pi/2"]})
    assert cfg.t_range == pytest.approx((-math.pi / 2, 3 * math.pi / 2))


def test_landmark_count() -> None:
    assert landmark_count(LineFormation()) == 2
    for cfg in (CircleFormation(), ArrowFormation(), InfinityFormation(), CurveFormation()):
        assert landmark_count(cfg) == 1


def test_parse_all_shapes_and_defaults() -> None:
    for shape, cls in [
        ("circle", CircleFormation),
        ("line", LineFormation),
        ("arrow", ArrowFormation),
        ("infinity", InfinityFormation),
        ("points", PointsFormation),
        ("curve", CurveFormation),
    ]:
        cfg = parse_formation({"shape": shape})
        assert isinstance(cfg, cls)
        for name, field in cls.model_fields.items():
            assert field.description, f"{cls.__name__}.{name} lacks a description"
    assert parse_formation({"shape": "circle"}).radius == 0.5
    assert parse_formation({"shape": "line"}).start == (-0.9, 0.9)


def test_union_embeds_in_a_model() -> None:
    class Scenario(BaseModel):
        formation: FormationConfig | None = None

    s = Scenario.model_validate({"formation": {"shape": "curve", "x": "0.1*t"}})
    assert isinstance(s.formation, CurveFormation)
    with pytest.raises(ValidationError) as err:
        Scenario.model_validate({"formation": {"shape": "curve", "x": "t.real"}})
    assert err.value.errors()[0]["loc"] == ("formation", "curve", "x")


@pytest.mark.parametrize("shape", ["circle", "line", "arrow", "infinity", "points", "curve"])
def test_unknown_keys_rejected(shape: str) -> None:
    with pytest.raises(ValidationError, match="radiuss") as err:
        parse_formation({"shape": shape, "radiuss": 1.0})
    assert err.value.errors()[0]["type"] == "extra_forbidden"


@pytest.mark.parametrize(
    "field, expr",
    [
        ("x", "__import__('os')"),
        ("y", "t.real"),
        ("x", "open(t)"),
        ("y", "t[0]"),
        ("x", "(lambda: 1)()"),
        ("x", "sin(t, 2)"),
        ("y", "sin(x=t)"),
        ("x", "t if t else 1"),
        ("x", "t < 1"),
        ("y", "True"),
        ("x", "1j"),
        ("x", "'a'"),
        ("y", "sin(t"),
        ("x", "u + 1"),
        ("x", "t // 2"),
        ("y", "np.sin(t)"),
    ],
)
def test_bad_expressions_rejected_with_field(field: str, expr: str) -> None:
    with pytest.raises(ValidationError) as err:
        parse_formation({"shape": "curve", field: expr})
    errors = err.value.errors()
    assert errors[0]["loc"] == ("curve", field)
    assert repr(expr) in errors[0]["msg"] or expr in errors[0]["msg"]
    assert f"curve.{field}" in str(err.value)


def test_non_finite_curve_rejected() -> None:
    with pytest.raises(ValidationError, match="non-finite"):
        parse_formation({"shape": "curve", "x": "log(t - 10)"})
    with pytest.raises(ValidationError, match="non-finite"):
        parse_formation({"shape": "curve", "x": "9**9**9"})


@pytest.mark.parametrize(
    "data",
    [
        {"shape": "circle", "tolerance": 1.5},
        {"shape": "circle", "radius": -1},
        {"shape": "circle", "phase": "sometimes"},
        {"shape": "line", "landmarks": [[0, 0]]},
        {"shape": "line", "landmarks": [[0, 0], [0, 0]]},
        {"shape": "line", "landmarks": [[0, 0], [1, 0]], "start": [0, 0]},
        {"shape": "arrow", "landmarks": [[0, 0], [1, 0]]},
        {"shape": "arrow", "spacing": 0},
        {"shape": "points", "points": []},
        {"shape": "curve", "t_range": [1, 1]},
        {"shape": "curve", "t_range": [0, "2*t"]},
        {"shape": "triangle"},
        {"radius": 0.5},
    ],
)
def test_invalid_configs_rejected(data: dict) -> None:
    with pytest.raises(ValidationError):
        parse_formation(data)


def test_finish_requires_shape_is_a_validated_option() -> None:
    for shape in ("circle", "line", "arrow", "infinity", "points", "curve"):
        assert parse_formation({"shape": shape}).finish_requires_shape is True
    assert parse_formation({"shape": "circle", "finish_requires_shape": False}) \
        .finish_requires_shape is False
    with pytest.raises(ValidationError, match="finish_requires_shape"):
        parse_formation({"shape": "circle", "finish_requires_shape": "maybe"})
    sc = load_scenario("formation-circle", formation__finish_requires_shape=False)
    assert sc.formation.finish_requires_shape is False

"""The safe expression compiler of curve expressions (``formation.curve``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pymunk_fair.expressions import ALLOWED_FUNCTIONS, compile_expression, constant_value


def test_compile_expression_functions() -> None:
    t = np.linspace(0.1, 0.9, 5)
    f = compile_expression("sqrt(abs(-t)) + exp(log(t)) - arcsin(t) + arccos(t) * arctan(t)")
    want = np.sqrt(t) + t - np.arcsin(t) + np.arccos(t) * np.arctan(t)
    np.testing.assert_allclose(f(t=t), want)
    g = compile_expression("tanh(t) + sinh(t) - cosh(t) + tan(t) + e**-t + +pi")
    np.testing.assert_allclose(
        g(t=t), np.tanh(t) + np.sinh(t) - np.cosh(t) + np.tan(t) + np.e**-t + np.pi
    )
    assert float(compile_expression("2*pi", variables=())()) == pytest.approx(2 * math.pi)
    with pytest.raises(ValueError, match="'os.system'"):
        compile_expression("os.system('x')")


def test_every_allowed_function_is_callable_by_name() -> None:
    t = np.array([0.25, 0.5])
    for name, func in ALLOWED_FUNCTIONS.items():
        np.testing.assert_array_equal(compile_expression(f"{name}(t)")(t=t), func(t))


def test_constant_expression_is_zero_dimensional() -> None:
    assert compile_expression("1 + 2", variables=())().shape == ()
    assert compile_expression("3")(t=np.zeros(4)).shape == ()  # broadcast by the caller


def test_missing_variable_is_named() -> None:
    f = compile_expression("t + u", variables=("t", "u"))
    with pytest.raises(TypeError, match=r"missing value\(s\) for \['u'\] in 't \+ u'"):
        f(t=1.0)


@pytest.mark.parametrize(
    "expr, why",
    [
        ("t" + " + t" * 400, "longer than 1000 characters"),
        ("-" * 999 + "t", "nested too deeply"),  # 1000 characters, each a level
        ("t +", "not a valid expression"),
        ("x", "unknown name 'x' \\(allowed names: e, pi, t\\)"),
        ("t % 2", "operator Mod is not allowed"),
        ("not t", "unary operator Not is not allowed"),
    ],
)
def test_refused_expressions_say_why(expr: str, why: str) -> None:
    with pytest.raises(ValueError, match="invalid expression .*: " + why):
        compile_expression(expr)


def test_expression_must_be_a_string() -> None:
    with pytest.raises(ValueError, match="expression must be a string, got int"):
        compile_expression(3)  # type: ignore[arg-type]


def test_constant_value() -> None:
    assert constant_value("2*pi", "t_range entry") == pytest.approx(2 * math.pi)
    assert constant_value(1.5, "t_range entry") == 1.5
    with np.errstate(over="ignore"), pytest.raises(ValueError, match=r"'9\*\*9\*\*9' is not finite"):
        constant_value("9**9**9", "t_range entry")
    with pytest.raises(ValueError, match="unknown name 't'"):
        constant_value("2*t", "t_range entry")

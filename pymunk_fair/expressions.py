"""A safe compiler of arithmetic expressions, for user-defined curves in scenario files.

A scenario file is input from a stranger, so its expressions (``formation.curve.x``, ``y`` and
``t_range``) are never given to ``eval``: :func:`compile_expression` parses the text, accepts
only a whitelist of nodes (numbers, named variables, ``pi``, ``e``, ``+ - * / **``, unary
signs and one-argument calls to :data:`ALLOWED_FUNCTIONS`) and turns the tree into numpy
closures. Pure numpy; nothing else is imported.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np

__all__ = ["ALLOWED_FUNCTIONS", "compile_expression", "constant_value"]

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


def constant_value(value: Any, what: str) -> float:
    """A YAML number, or a constant expression string such as ``"2*pi"``."""
    if isinstance(value, str):
        result = float(compile_expression(value, variables=())())
        if not math.isfinite(result):
            raise ValueError(f"{what} {value!r} is not finite")
        return result
    return value

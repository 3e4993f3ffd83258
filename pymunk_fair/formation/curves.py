"""Sampling of a user-defined parametric curve ``(x(t), y(t))`` (the ``curve`` shape).

The expressions are compiled by :func:`pymunk_fair.expressions.compile_expression`; the
results are offsets from the formation's landmark 0, shape (n, 2).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..expressions import compile_expression

__all__ = ["curve_points", "curve_t_values", "eval_curve"]


def curve_t_values(t_range: tuple[float, float], closed: bool, n: int) -> np.ndarray:
    """``n`` parameter values (n,) evenly spread over ``t_range``; a closed curve leaves out
    the end."""
    # Closed curves: the end equals the start, so excluding it keeps the samples distinct.
    return np.linspace(t_range[0], t_range[1], n, endpoint=not closed)


def eval_curve(x: str, y: str, t: np.ndarray) -> np.ndarray:
    """Points (n, 2) of the curve with coordinate expressions ``x``, ``y`` at ``t`` (n,); a
    constant expression is broadcast, and NaN or infinity comes back as it is (no warning)."""
    with np.errstate(all="ignore"):
        xs = np.broadcast_to(compile_expression(x)(t=t), t.shape)
        ys = np.broadcast_to(compile_expression(y)(t=t), t.shape)
    return np.stack([xs, ys], axis=-1)


@lru_cache(maxsize=64)
def curve_points(
    x: str, y: str, t_range: tuple[float, float], closed: bool, samples: int
) -> np.ndarray:
    """Dense polyline vertices of a curve, offsets from landmark 0; read-only.

    Open: (samples, 2) with both ends included. Closed: (samples + 1, 2), the first vertex
    repeated at the end, so the loop is closed even when the curve does not return to its
    start over t_range.
    """
    pts = eval_curve(x, y, curve_t_values(t_range, closed, samples))
    if closed:
        pts = np.concatenate([pts, pts[:1]])
    pts.setflags(write=False)
    return pts

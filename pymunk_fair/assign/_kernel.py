"""Compiled lexicographic min-max fair assignment for a batch of problems with distinct costs.

:func:`~pymunk_fair.assign.solvers.fair_assignment` is the reference solver: exact for any costs,
written in Python, about 45 µs per 10 x 10 problem. The step recomputes the fair assignment of
every env at every step, which made it the largest part of a batched 10-agent step. This
module runs the same descent in one numba kernel for all envs of a batch.

The kernel only answers problems whose costs are pairwise distinct (float distances between
moving bodies practically always are). Then the lexicographic optimum is unique, so the kernel
and the reference solver return the same map whatever order they explore edges in, and the
results do not depend on whether numba is installed. Problems with equal costs are reported
back and the caller solves them with the reference solver.

The descent, for one problem made square with dummy rows (goals no real agent takes): keep a
perfect matching and a set of allowed edges, and walk the real edges from the largest cost down.
An edge the matching does not use is dropped. An edge it uses is dropped too, and the matching
is re-routed along an alternating path around it; if no such path exists, every remaining
perfect matching needs the edge, so its agent and goal are fixed. When every agent is fixed the
matching is the fair assignment. Allowed edges are bit masks, one int64 per row, so a problem
may have at most 62 goals (larger ones go to the reference solver).

numba is a dependency of the package (about 210 MB installed, with llvmlite). Where it cannot
be installed, or with the environment variable ``PYMUNK_FAIR_NUMBA=0``, :data:`AVAILABLE` is
False and the callers use the Python path (the reference solver, or an enumeration of every
injective map up to 6 agents), with the same results. The first call in a process compiles
the kernel (a few seconds) and caches the machine code next to this file, so later processes
load it in about 0.8 s of CPU (numba's import included); the batch enumerates small problems
until a process has spent about that much on them, so that short runs skip that load.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Any

import numpy as np

__all__ = ["AVAILABLE", "DISABLED", "MAX_GOALS", "fair_assignment_distinct", "loaded"]

# Bit masks are int64 and bit 63 is the sign: 62 goals keep every mask positive.
MAX_GOALS = 62

#: The environment variable ``PYMUNK_FAIR_NUMBA=0`` turns the kernel off.
DISABLED = os.environ.get("PYMUNK_FAIR_NUMBA", "1") == "0"
#: Whether the kernel runs: numba is installed and the kernel is not :data:`DISABLED`.
#: numba itself is imported at the first call (importing it costs about 0.3 s).
AVAILABLE = not DISABLED and importlib.util.find_spec("numba") is not None
_compiled: Any = None


def _reroute(allowed, col_of_row, row_of_col, start, target, blocked, n_cols, parent, queue):
    """Breadth-first search for an alternating path from ``start`` (unmatched) to ``target``
    (free) over allowed edges, never entering ``blocked`` columns; flips the matching along it.
    False (nothing changed) proves every perfect matching of the allowed edges uses the edge
    ``start`` -> ``target`` that was just dropped."""
    target_bit = np.int64(1) << target
    seen = blocked
    head = 0
    tail = 1
    queue[0] = start
    while head < tail:
        row = queue[head]
        head += 1
        fresh = allowed[row] & ~seen
        if fresh == 0:
            continue
        if fresh & target_bit:
            col = target
            while True:
                previous = col_of_row[row]
                col_of_row[row] = col
                row_of_col[col] = row
                if row == start:
                    return True
                col = previous
                row = parent[col]
        seen |= fresh
        for col in range(n_cols):
            if fresh & (np.int64(1) << col):
                parent[col] = row
                queue[tail] = row_of_col[col]
                tail += 1
    return False


def _solve_batch(cost, active, free, out, solved):
    """For every problem b: the fair map of the active rows onto the free columns of
    ``cost[b]`` written into ``out[b]`` (other rows untouched) and ``solved[b] = True``, or
    ``solved[b] = False`` (``out[b]`` untouched) when two of those costs are equal."""
    n_problems, n_agents, n_goals = cost.shape
    rows = np.empty(n_agents, dtype=np.int64)
    cols = np.empty(n_goals, dtype=np.int64)
    values = np.empty(n_agents * n_goals, dtype=np.float64)
    col_of_row = np.empty(n_goals, dtype=np.int64)
    row_of_col = np.empty(n_goals, dtype=np.int64)
    allowed = np.empty(n_goals, dtype=np.int64)
    fixed = np.empty(n_goals, dtype=np.bool_)
    parent = np.empty(n_goals, dtype=np.int64)
    queue = np.empty(n_goals + 1, dtype=np.int64)
    for b in range(n_problems):
        n_rows = 0
        for i in range(n_agents):
            if active[b, i]:
                rows[n_rows] = i
                n_rows += 1
        n_cols = 0
        for j in range(n_goals):
            if free[b, j]:
                cols[n_cols] = j
                n_cols += 1
        solved[b] = True
        if n_rows == 0:
            continue
        n_values = n_rows * n_cols
        for i in range(n_rows):
            for j in range(n_cols):
                values[i * n_cols + j] = cost[b, rows[i], cols[j]]
        order = np.argsort(values[:n_values])
        tied = False
        for k in range(1, n_values):
            if values[order[k]] == values[order[k - 1]]:
                tied = True
                break
        if tied:
            solved[b] = False
            continue
        full = (np.int64(1) << n_cols) - 1
        for j in range(n_cols):
            col_of_row[j] = j
            row_of_col[j] = j
            allowed[j] = full
            fixed[j] = False
        blocked = np.int64(0)
        n_open = n_rows
        for k in range(n_values - 1, -1, -1):  # largest cost first
            i = order[k] // n_cols
            j = order[k] % n_cols
            if fixed[i]:
                continue
            allowed[i] &= ~(np.int64(1) << j)
            if col_of_row[i] != j:
                continue
            if not _reroute(allowed, col_of_row, row_of_col, i, j, blocked, n_cols, parent,
                            queue):
                fixed[i] = True
                blocked |= np.int64(1) << j
                n_open -= 1
                if n_open == 0:
                    break
        for i in range(n_rows):
            out[b, rows[i]] = cols[col_of_row[i]]


def loaded() -> bool:
    """Whether this process has compiled or loaded the kernel already (numba imported)."""
    return _compiled is not None


def _kernel() -> Any:
    """The compiled :func:`_solve_batch` (compiled, or loaded from numba's cache, once)."""
    global _compiled, _reroute
    if _compiled is None:
        import numba

        # _solve_batch calls the module global _reroute: it must be the compiled one first.
        _reroute = numba.njit(cache=True, nogil=True)(_reroute)
        _compiled = numba.njit(cache=True, nogil=True)(_solve_batch)
    return _compiled


def fair_assignment_distinct(
    cost: np.ndarray, active: np.ndarray, free: np.ndarray, out: np.ndarray
) -> np.ndarray:
    """Solve every problem of a batch whose costs are distinct, in one compiled call.

    Parameters
    ----------
    cost : numpy.ndarray, shape (B, N, G), float64
        Finite costs (distances) of agent i of problem b to goal j.
    active : numpy.ndarray, shape (B, N), bool
        The agents to assign; the others keep their entry of ``out``.
    free : numpy.ndarray, shape (B, G), bool
        The goals they may take; each problem needs at least as many free goals as active
        agents, and at most :data:`MAX_GOALS` of them.
    out : numpy.ndarray, shape (B, N), int64
        Written in place: for a solved problem, the goal of each active agent.

    Returns
    -------
    numpy.ndarray
        ``(B,)`` bool: True where the problem was solved; False where two of its costs (active
        rows, free columns) are equal, so that the caller solves it with the reference solver
        (``out[b]`` is then unchanged).

    Raises
    ------
    RuntimeError
        If numba is not available (check :data:`AVAILABLE` first).
    """
    if not AVAILABLE:
        raise RuntimeError("fair assignment kernel: numba is not installed or PYMUNK_FAIR_NUMBA=0 is set")
    solved = np.empty(cost.shape[0], dtype=np.bool_)
    _kernel()(
        np.ascontiguousarray(cost, dtype=np.float64),
        np.ascontiguousarray(active, dtype=np.bool_),
        np.ascontiguousarray(free, dtype=np.bool_),
        out,
        solved,
    )
    return solved

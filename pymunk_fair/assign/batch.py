"""The fair assignment of a batch of problems, and the one entry the step calls.

:func:`assign_goals` gives every agent of B envs its goal under the scenario's assignment
(random, optimal, fair or none) at a step; :func:`fair_assignment_batch` is the fair one
for a batch of cost matrices. Both give, problem by problem, exactly what the reference
solvers of :mod:`~pymunk_fair.assign.solvers` give: the batch is an implementation detail
(one compiled call, or one enumeration of every injective map), never a different answer.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache

import numpy as np

from . import _kernel
from .solvers import fair_assignment, optimal_assignment

__all__ = ["ENUMERATION_BUDGET", "KINDS", "assign_goals", "fair_assignment_batch", "fair_goals",
           "load_fair_kernel"]

#: The assignments a scenario may ask for (``reward.assignment``).
KINDS = ("random", "optimal", "fair", "none")

# Without numba: the largest (injective maps x agents) enumerated at once by fair_goals, 6
# agents on 6 goals is 720 maps x 6; beyond that the per-env exact solver is cheaper.
MAX_ENUMERATION = 5000

_sum = np.add.reduce
_min = np.minimum.reduce


@lru_cache(maxsize=64)
def _all_true(*shape: int) -> np.ndarray:
    """An all-True bool array of ``shape`` (the masks of an unmasked problem), shared: no
    caller writes it (it stays writeable because numba compiles a second version of a kernel
    for read-only arrays)."""
    return np.ones(shape, dtype=bool)


@lru_cache(maxsize=32)
def _injective_maps(n_agents: int, n_goals: int) -> tuple[np.ndarray, np.ndarray]:
    """Every injective map agents -> goals, (P, N) int64, in lexicographic order, and the same
    maps as flat indices into a row-major (N, G) cost matrix."""
    maps = list(itertools.permutations(range(n_goals), n_agents))
    maps = np.asarray(maps, dtype=np.int64).reshape(len(maps), n_agents)
    return maps, np.arange(n_agents, dtype=np.int64)[None, :] * n_goals + maps


# Where both the kernel and the enumeration can solve a problem, a process enumerates until
# it has done about this much work, counted as (problems x maps x agents) plus 2,000 per call
# (a call's fixed cost, about 30 us, at about 16 ns per unit on the 2-core reference machine):
# about 0.5 s. Importing numba and loading the cached kernel costs about 0.8 s of CPU in a new
# process, which a short one (validate, a few evaluation episodes, a test) never wins back;
# a training run passes the budget within seconds and then runs on the kernel, which is 2-3x
# faster per call at 3 agents and 30x at 6. Both give exactly the reference solver's answer,
# so which one ran never changes a result.
ENUMERATION_BUDGET = 30_000_000
_enumeration_spent = 0

# Largest (problems x maps) whose lexicographic minimum is found with one np.lexsort; above
# it the column-by-column elimination is cheaper (both give the first minimal map).
MAX_LEXSORT = 1024


def load_fair_kernel() -> bool:
    """Load the compiled fair-assignment kernel now (numba's import and its cached machine
    code, about 0.8 s of CPU) instead of enumerating small problems first: for runs that will
    outlast :data:`ENUMERATION_BUDGET` anyway and for timings of the steady state (the
    trainer and the benchmarks call it). Returns whether the kernel is available; results
    are the same either way."""
    if _kernel.AVAILABLE:
        _kernel._kernel()
    return _kernel.AVAILABLE


def fair_assignment_batch(cost: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
    """Lexicographic min-max fair assignment of a batch of problems, (B, N) goal indices.

    ``cost`` (B, N, G) with G >= N; ``allowed`` (B, N, G) bool, or None (everything allowed):
    a row with one allowed goal is pinned to it (a finished agent on the goal it holds) and
    does not count in the comparison; the other rows may take any goal that one of them is
    allowed. Every problem must have an injective map inside the allowed edges.

    The answer is always exactly :func:`~pymunk_fair.assign.solvers.fair_assignment` of each problem
    restricted to its free rows and columns. Problems whose allowed costs are pairwise distinct
    (then the optimum is unique) are solved together: by the compiled kernel of
    :mod:`~pymunk_fair.assign._kernel` when numba is installed (after the first
    :data:`ENUMERATION_BUDGET` of small problems, or at once after :func:`load_fair_kernel`),
    else, up to a few agents, by enumerating every injective map at once. The rest (equal
    costs, or too many agents to enumerate without numba) are solved one by one with the
    reference solver itself.
    """
    cost = np.asarray(cost, dtype=np.float64)
    b, n, g = cost.shape
    goals = np.zeros((b, n), dtype=np.int64)
    if allowed is None:
        return fair_goals(cost, None, None, goals)
    pinned = _sum(allowed, axis=2) == 1  # rows whose goal is fixed
    pb, pi = np.nonzero(pinned)
    goals[pb, pi] = allowed[pb, pi].argmax(axis=1)
    return fair_goals(cost, ~pinned, (allowed & ~pinned[:, :, None]).any(axis=1), goals)


def fair_goals(
    cost: np.ndarray, active: np.ndarray | None, free: np.ndarray | None, goals: np.ndarray
) -> np.ndarray:
    """:func:`fair_assignment_batch` given as masks: ``cost`` (B, N, G) float64; ``active``
    (B, N) the rows to assign and ``free`` (B, G) the goals they may take (None: all);
    ``goals`` (B, N) int64 holds the goals of the other rows and receives the answer (it is
    returned)."""
    global _enumeration_spent
    b, n, g = cost.shape
    maps_x_agents = math.perm(g, n) * n
    enumerable = maps_x_agents <= MAX_ENUMERATION
    if _kernel.AVAILABLE and g <= _kernel.MAX_GOALS and not (
            enumerable and not _kernel.loaded() and _enumeration_spent < ENUMERATION_BUDGET):
        if active is None:
            active, free = _all_true(b, n), _all_true(b, g)
        unsolved = ~_kernel.fair_assignment_distinct(cost, active, free, goals)
    elif enumerable:
        _enumeration_spent += b * maps_x_agents + 2000
        unsolved = _enumerated_fair(cost, active, free, goals)
    else:
        unsolved = np.ones(b, dtype=bool)
    if not unsolved.any():
        return goals
    for k in np.flatnonzero(unsolved).tolist():
        if active is None:
            goals[k] = fair_assignment(cost[k].copy())
            continue
        rows = np.flatnonzero(active[k])
        if rows.size:
            cols = np.flatnonzero(free[k])
            goals[k, rows] = cols[fair_assignment(cost[k][np.ix_(rows, cols)])]
    return goals


def _enumerated_fair(
    cost: np.ndarray, active: np.ndarray | None, free: np.ndarray | None, goals: np.ndarray
) -> np.ndarray:
    """:func:`fair_goals` without numba: write the fair map of every problem with distinct
    free costs into ``goals`` by comparing all injective maps at once; returns the (B,) mask
    of the problems with equal costs (left to the caller)."""
    b, n, g = cost.shape
    maps, flat_maps = _injective_maps(n, g)  # (P, N)
    flat_cost = cost.reshape(b, n * g)
    if active is None:  # nothing pinned, nothing forbidden: the costs themselves
        per_map = flat_cost[:, flat_maps]  # (B, P, N)
        free_cost = flat_cost
    else:
        usable = active[:, :, None] & free[:, None, :]
        held = ~active[:, :, None] & (np.arange(g)[None, None, :] == goals[:, :, None])
        # Rows that keep their goal get distinct negative costs below every real one: the
        # same in every valid map, they sort to the end of the descending vector and never
        # decide a comparison.
        masked = np.where(usable, cost, np.inf)
        masked = np.where(held, -1.0 - np.arange(n)[None, :, None], masked)
        per_map = masked.reshape(b, n * g)[:, flat_maps]
        free_cost = np.where(usable, cost, np.nan).reshape(b, n * g)
    desc = np.sort(per_map, axis=2)[:, :, ::-1]
    # The lexicographically smallest descending vector, the first such map on ties.
    if b * len(maps) <= MAX_LEXSORT:
        # Stable: equal vectors keep map order, so the first row is the first minimal map.
        best_map = np.lexsort(desc.transpose(2, 0, 1)[::-1], axis=-1)[:, 0]
    else:
        candidate = np.ones(desc.shape[:2], dtype=bool)
        for c in range(n):
            column = desc[:, :, c]
            best = _min(np.where(candidate, column, np.inf), axis=1)
            candidate &= column == best[:, None]
        best_map = candidate.argmax(axis=1)
    goals[:] = maps[best_map]
    # Equal allowed costs (free rows only): the optimum may not be unique.
    ordered = np.sort(free_cost, axis=1)  # NaN last
    return (ordered[:, 1:] == ordered[:, :-1]).any(axis=1)


def assign_goals(
    kind: str,
    cost: np.ndarray,
    active: np.ndarray | None = None,
    held: np.ndarray | None = None,
    fixed: np.ndarray | None = None,
    blocked: np.ndarray | None = None,
) -> np.ndarray:
    """Every agent's goal under the assignment ``kind`` in each of B envs: the one call the
    step makes.

    Parameters
    ----------
    kind : {"random", "optimal", "fair", "none"}
        ``random``: the episode's fixed map ``fixed``; ``optimal``: min-sum; ``fair``:
        lexicographic min-max; ``none``: each agent's nearest free goal (ties may share).
    cost : numpy.ndarray, shape (B, N, G), float64
        Distance of agent i of env b to goal j.
    active : numpy.ndarray, shape (B, N), bool, optional
        Agents still to assign. None: every agent is active and every goal free (no agent has
        finished; the masks are skipped).
    held : numpy.ndarray, shape (B, N), int64, optional
        With ``active``: the goal each finished agent holds (it keeps it, and no active agent
        may take it); the entries of active agents are ignored.
    fixed : numpy.ndarray, shape (B, N), int64, optional
        The episode's random assignment; needed for ``kind="random"`` only.
    blocked : numpy.ndarray, shape (B, G), bool, optional
        With ``active``: goals no agent may take (goals not yet appeared, ``goals.appear``),
        as if held; the random map must avoid them itself. Every env must keep at least as
        many goals neither blocked nor held as it has active agents.

    Returns
    -------
    numpy.ndarray
        ``(B, N)`` int64, a fresh array: the goal of every agent (a finished agent's is the
        one it holds).

    Raises
    ------
    ValueError
        If ``kind`` is not one of :data:`KINDS`, or ``random`` is asked without ``fixed``.
    """
    if kind not in KINDS:
        raise ValueError(f"assignment kind: expected one of {list(KINDS)}, got {kind!r}")
    if kind == "random" and fixed is None:
        raise ValueError("assignment kind 'random' needs the episode's fixed assignment")
    if active is None:
        if kind == "random":
            return fixed.copy()
        if kind == "none":
            return cost.argmin(axis=2)
        if kind == "fair":
            return fair_assignment_batch(cost)
        out = np.empty(cost.shape[:2], dtype=np.int64)
        for k in range(out.shape[0]):
            out[k] = optimal_assignment(cost[k].copy())
        return out
    if kind == "random":
        return np.where(active, fixed, held)
    b, _, g = cost.shape
    # A goal is occupied when a finished agent holds it (active agents' entries are -1).
    occupied = np.zeros((b, g), dtype=bool)
    any_done = ~active.all(axis=1)
    hb, hi = np.nonzero(held >= 0)
    occupied[hb, held[hb, hi]] = True
    if blocked is not None:
        occupied |= blocked
        any_done = any_done | blocked.any(axis=1)
    if kind == "none":  # nearest free goal
        masked = np.where(occupied[:, None, :], np.inf, cost)
        return np.where(active, masked.argmin(axis=2), held)
    if kind == "fair":
        return fair_goals(cost, active, ~occupied, held.copy())
    out = held.copy()
    for k in range(b):
        if not any_done[k]:
            out[k] = optimal_assignment(cost[k].copy())
            continue
        act = np.flatnonzero(active[k])
        free = np.flatnonzero(~occupied[k])
        if act.size:
            out[k, act] = free[optimal_assignment(cost[k][np.ix_(act, free)])]
    return out

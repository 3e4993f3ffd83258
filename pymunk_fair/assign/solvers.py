"""Goal assignment of agents to goals: random, min-sum optimal and lexicographic min-max fair.

The paper (section 3.2.2) rewards each agent by its distance to an assigned goal and recomputes the
assignment every environment step, so these functions are called once per step with a small
``(n_agents, n_goals)`` cost matrix (typically Euclidean distances, ``n_goals >= n_agents``).

Every function returns an ``int64`` array of shape ``(n_agents,)`` holding the goal (column) index
of each agent (row); the indices are distinct.

``fair_assignment`` solves the *lexicographic* min-max problem exactly: among all injective
assignments it returns one whose assigned costs, sorted in descending order, form the
lexicographically smallest vector.  Plain min-max (minimise only the largest cost) leaves every
other agent's cost arbitrary; the lexicographic refinement makes the answer well defined and is
what "minimise the largest cost, fix it, repeat" means.
"""

from __future__ import annotations

import functools
import operator

import numpy as np

__all__ = [
    "assignment_costs",
    "fair_assignment",
    "optimal_assignment",
    "random_assignment",
]


def linear_sum_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's min-sum assignment of a (N, G) cost matrix: (rows, columns) of the optimum."""
    return _scipy_linear_sum_assignment()(cost)


@functools.cache
def _scipy_linear_sum_assignment():
    # Imported at the first assignment, not with the package: importing scipy.optimize takes
    # about 0.5 s (it loads scipy.linalg and the linear programming solvers), which every
    # process that imports pymunk_fair would pay, most of them never assigning.
    from scipy.optimize import linear_sum_assignment as solve

    return solve


def _validated_cost(cost: np.ndarray, *, require_finite: bool) -> np.ndarray:
    """Return ``cost`` as a float64 2-D array with ``n_goals >= n_agents`` or raise ValueError."""
    try:
        matrix = np.asarray(cost, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cost must be a numeric array, got {type(cost).__name__}") from exc
    if matrix.ndim != 2:
        raise ValueError(f"cost must be 2-D (n_agents, n_goals), got shape {matrix.shape}")
    if matrix.shape[1] < matrix.shape[0]:
        raise ValueError(
            f"cost must have n_goals >= n_agents (columns >= rows), got shape {matrix.shape}"
        )
    if require_finite and not np.isfinite(matrix).all():
        raise ValueError("cost must contain only finite values, found NaN or inf")
    return matrix


def _validated_count(value: int, name: str) -> int:
    """Return ``value`` as a non-negative Python int or raise (TypeError/ValueError naming it)."""
    try:
        count = operator.index(value)
    except TypeError as exc:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}") from exc
    if count < 0:
        raise ValueError(f"{name} must be >= 0, got {count}")
    return count


def random_assignment(n_agents: int, n_goals: int, rng: np.random.Generator) -> np.ndarray:
    """Assign agents to distinct goals uniformly at random.

    Parameters
    ----------
    n_agents : int
        Number of agents, ``>= 0``.
    n_goals : int
        Number of goals, ``>= n_agents``.
    rng : numpy.random.Generator
        Source of randomness; the same generator state gives the same assignment.

    Returns
    -------
    numpy.ndarray
        ``int64`` array of shape ``(n_agents,)``: a uniformly random injective map from agents to
        goals, ``rng.permutation(n_goals)[:n_agents]``.

    Raises
    ------
    ValueError
        If ``n_agents < 0`` or ``n_goals < n_agents``.
    TypeError
        If the counts are not integers or ``rng`` is not a ``numpy.random.Generator``.
    """
    n_agents = _validated_count(n_agents, "n_agents")
    try:
        n_goals = operator.index(n_goals)
    except TypeError as exc:
        raise TypeError(f"n_goals must be an integer, got {type(n_goals).__name__}") from exc
    if n_goals < n_agents:
        raise ValueError(f"n_goals must be >= n_agents ({n_agents}), got {n_goals}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return rng.permutation(n_goals)[:n_agents].astype(np.int64, copy=False)


def optimal_assignment(cost: np.ndarray) -> np.ndarray:
    """Assign agents to distinct goals minimising the total cost (linear sum assignment).

    Parameters
    ----------
    cost : array_like, shape (n_agents, n_goals)
        Finite cost of sending each agent (row) to each goal (column); ``n_goals >= n_agents``.

    Returns
    -------
    numpy.ndarray
        ``int64`` array of shape ``(n_agents,)`` with the goal index of each agent; the indices are
        distinct and ``sum(cost[i, result[i]])`` is minimal.

    Raises
    ------
    ValueError
        If ``cost`` is not 2-D, has fewer goals than agents, or holds NaN/inf entries.
    """
    matrix = _validated_cost(cost, require_finite=True)
    if matrix.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    # With rows <= columns scipy returns the rows in order 0..n_agents-1, so the column array
    # is already indexed by agent.
    _, goal_of_agent = linear_sum_assignment(matrix)
    return goal_of_agent.astype(np.int64, copy=False)


def assignment_costs(cost: np.ndarray, assignment: np.ndarray) -> np.ndarray:
    """Cost each agent pays under an assignment: ``cost[i, assignment[i]]``.

    Parameters
    ----------
    cost : array_like, shape (n_agents, n_goals)
        Cost matrix, ``n_goals >= n_agents``.
    assignment : array_like of int, shape (n_agents,)
        Goal index of each agent, each in ``[0, n_goals)``.

    Returns
    -------
    numpy.ndarray
        ``float64`` array of shape ``(n_agents,)``.

    Raises
    ------
    ValueError
        If ``cost`` is not a valid cost matrix or ``assignment`` has the wrong shape, a non-integer
        dtype or out-of-range entries.
    """
    matrix = _validated_cost(cost, require_finite=False)
    goals = np.asarray(assignment)
    n_agents, n_goals = matrix.shape
    if goals.shape != (n_agents,):
        raise ValueError(f"assignment must have shape ({n_agents},), got {goals.shape}")
    if n_agents == 0:
        return np.empty(0, dtype=np.float64)
    if not np.issubdtype(goals.dtype, np.integer):
        raise ValueError(f"assignment must hold integer goal indices, got dtype {goals.dtype}")
    if goals.min() < 0 or goals.max() >= n_goals:
        raise ValueError(f"assignment entries must lie in [0, {n_goals}), got {goals.tolist()}")
    return matrix[np.arange(n_agents), goals]


def fair_assignment(cost: np.ndarray) -> np.ndarray:
    """Assign agents to distinct goals by exact lexicographic min-max fairness.

    Among all injective assignments, returns one whose vector of assigned costs, sorted in
    descending order, is lexicographically smallest: the largest cost is as small as possible,
    then the second largest, and so on.  Ties (equal cost values) are handled exactly.

    Parameters
    ----------
    cost : array_like, shape (n_agents, n_goals)
        Finite cost of sending each agent (row) to each goal (column); ``n_goals >= n_agents``.

    Returns
    -------
    numpy.ndarray
        ``int64`` array of shape ``(n_agents,)`` with the goal index of each agent; the indices are
        distinct.  The result is deterministic for a given matrix.

    Raises
    ------
    ValueError
        If ``cost`` is not 2-D, has fewer goals than agents, or holds NaN/inf entries.

    Notes
    -----
    Comparing descending-sorted cost vectors lexicographically is the same as comparing, from the
    largest distinct value down, how many assigned edges carry that value (fewer is better).  The
    solver therefore walks the distinct values in descending order, keeping a perfect matching
    ``M`` and the set of still allowed edges, so that every perfect matching inside the allowed
    set is optimal for all values processed so far:

    * values above the largest matched (unprocessed) cost are unused by ``M``, so all their edges
      are dropped at once;
    * a value carried by a single allowed edge ``e`` (always the case for distinct floats) is
      dropped if an alternating path re-matches ``e``'s agent without it, otherwise ``e`` is in
      every remaining perfect matching and its agent and goal are fixed;
    * a value carried by several allowed edges is settled by a 0/1 linear sum assignment that
      minimises how many of them are used; the edges with non-zero reduced cost under an optimal
      dual are dropped, which by complementary slackness keeps exactly the optimal matchings.

    Rectangular problems are padded with dummy agents that can take any goal at a cost below every
    real one, so they never influence the real levels.
    """
    matrix = _validated_cost(cost, require_finite=True)
    if matrix.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    _, start_goals = linear_sum_assignment(matrix)
    return _lexicographic_minmax(matrix, start_goals.tolist())


def _lexicographic_minmax(matrix: np.ndarray, start_goals: list[int]) -> np.ndarray:
    """Core of :func:`fair_assignment`; ``start_goals`` is any injective map of the real rows.

    The problem is made square with ``n_goals - n_agents`` dummy rows.  Allowed edges are kept as
    one Python-int bitmask per row (bit ``j`` set: edge to column ``j`` allowed) because the
    alternating-path searches on ~10x10 graphs are dominated by per-call overhead, which plain int
    operations keep far below that of small numpy calls.
    """
    n_agents, n_cols = matrix.shape
    dummy_rows = list(range(n_agents, n_cols))

    col_of_row = list(start_goals)
    taken = set(col_of_row)
    col_of_row.extend(col for col in range(n_cols) if col not in taken)
    row_of_col = [0] * n_cols
    for row, col in enumerate(col_of_row):
        row_of_col[col] = row

    allowed_bits = [(1 << n_cols) - 1] * n_cols

    # Real edges by decreasing cost, grouped by equal cost.  A cursor walks the groups once: the
    # first group holding an edge of the current matching M is the largest unsettled level, and
    # every group passed before it is unused by M, so its edges are dropped (using none of them is
    # optimal).  This finds the level and does the bulk drop in O(1) amortised work per edge.
    negated = -matrix.ravel()
    order = np.argsort(negated, kind="stable")
    ascending_negated = negated[order]
    sorted_costs = (-ascending_negated).tolist()
    sorted_rows, sorted_cols = np.divmod(order, n_cols)
    sorted_rows = sorted_rows.tolist()
    sorted_cols = sorted_cols.tolist()
    n_edges = len(sorted_costs)
    # group_end[k]: index just past the last edge with the same cost as edge k.
    group_end = np.searchsorted(ascending_negated, ascending_negated, side="right").tolist()

    open_rows = list(range(n_agents))  # real rows not fixed yet
    is_fixed_row = [False] * n_cols
    fixed_cols_bits = 0
    cursor = 0

    while open_rows and cursor < n_edges:
        level = sorted_costs[cursor]
        level_end = group_end[cursor]
        if level_end == cursor + 1:
            # Fast path, the usual one for float distances: a level made of one edge.
            top_row = sorted_rows[cursor]
            top_col = sorted_cols[cursor]
            if col_of_row[top_row] != top_col or is_fixed_row[top_row]:
                allowed_bits[top_row] &= ~(1 << top_col)
                cursor = level_end
                continue
        else:
            top_row = -1
            for index in range(cursor, level_end):
                row = sorted_rows[index]
                if col_of_row[row] == sorted_cols[index] and not is_fixed_row[row]:
                    top_row = row
                    break
            if top_row < 0:
                for index in range(cursor, level_end):
                    allowed_bits[sorted_rows[index]] &= ~(1 << sorted_cols[index])
                cursor = level_end
                continue

        top_col = col_of_row[top_row]
        if level_end - cursor == 1 or _count_open_edges(
            sorted_rows, sorted_cols, cursor, level_end,
            allowed_bits, is_fixed_row, fixed_cols_bits,
        ) == 1:
            # The edge leaves the allowed set whatever happens: either M is re-routed around
            # it, or it is essential and its row is fixed (fixed rows are never searched again).
            # Either way the level then has no allowed open edge and the next pass drops it.
            allowed_bits[top_row] &= ~(1 << top_col)
            if not _reroute(allowed_bits, col_of_row, row_of_col, top_row, top_col,
                            fixed_cols_bits):
                open_rows.remove(top_row)
                is_fixed_row[top_row] = True
                fixed_cols_bits |= 1 << top_col
            continue

        if not _settle_tied_level(matrix, open_rows + dummy_rows, col_of_row, row_of_col,
                                  allowed_bits, level):
            break  # lowest remaining level: its count is forced, nothing is left to choose
        # Levels the cursor has passed are never revisited, so the edges a tie step keeps stay
        # allowed for good.
        cursor = level_end

    return np.asarray(col_of_row[:n_agents], dtype=np.int64)


def _count_open_edges(
    sorted_rows: list[int],
    sorted_cols: list[int],
    begin: int,
    end: int,
    allowed_bits: list[int],
    is_fixed_row: list[bool],
    fixed_cols_bits: int,
) -> int:
    """Number of allowed edges in ``[begin, end)`` of the sorted list between open rows and
    unfixed columns (edges touching a fixed row or column can be in no remaining matching)."""
    count = 0
    for index in range(begin, end):
        row = sorted_rows[index]
        col_bit = 1 << sorted_cols[index]
        if not is_fixed_row[row] and not fixed_cols_bits & col_bit and allowed_bits[row] & col_bit:
            count += 1
    return count


def _reroute(
    allowed_bits: list[int],
    col_of_row: list[int],
    row_of_col: list[int],
    start_row: int,
    target_col: int,
    blocked_cols_bits: int,
) -> bool:
    """Re-match ``start_row`` after its edge to ``target_col`` was removed from the allowed set.

    Breadth-first search for an alternating path from ``start_row`` (now unmatched) to
    ``target_col`` (now free) over allowed edges, skipping columns in ``blocked_cols_bits``.  On
    success the matching is flipped along the path and True is returned; on failure nothing
    changes, which proves every perfect matching in the allowed set uses the removed edge.
    """
    target_bit = 1 << target_col
    seen_bits = blocked_cols_bits
    parent_row: dict[int, int] = {}
    frontier = [start_row]
    while frontier:
        next_frontier = []
        for row in frontier:
            fresh = allowed_bits[row] & ~seen_bits
            if not fresh:
                continue
            if fresh & target_bit:
                col = target_col
                while True:
                    previous_col = col_of_row[row]
                    col_of_row[row] = col
                    row_of_col[col] = row
                    if row == start_row:
                        return True
                    col = previous_col
                    row = parent_row[col]
            seen_bits |= fresh
            while fresh:
                lowest = fresh & -fresh
                col = lowest.bit_length() - 1
                fresh ^= lowest
                parent_row[col] = row
                next_frontier.append(row_of_col[col])
        frontier = next_frontier
    return False


def _settle_tied_level(
    matrix: np.ndarray,
    rows: list[int],
    col_of_row: list[int],
    row_of_col: list[int],
    allowed_bits: list[int],
    level: float,
) -> bool:
    """Restrict the allowed set to matchings using as few edges of cost ``level`` as possible.

    ``rows`` are the unfixed rows (real ones first, then dummies); their matched columns are
    exactly the unfixed columns.  Returns False, changing nothing, when ``level`` is the lowest
    level among allowed real edges: every perfect matching then uses the same number of its
    edges, so there is nothing to choose.
    """
    n_real = matrix.shape[0]
    cols = [col_of_row[row] for row in rows]
    size = len(rows)
    allowed = np.array(
        [[(allowed_bits[row] >> col) & 1 for col in cols] for row in rows], dtype=bool
    )
    n_open_real = sum(1 for row in rows if row < n_real)
    sub_cost = np.full((size, size), -np.inf)
    sub_cost[:n_open_real] = matrix[np.ix_(rows[:n_open_real], cols)]

    # Allowed real edges above `level` lie on settled levels, so `level` is the lowest level left
    # exactly when no allowed real edge is cheaper.
    if sub_cost[:n_open_real][allowed[:n_open_real]].min() >= level:
        return False

    # 0/1 weights count the edges of this level; +inf forbids disallowed edges.  The current
    # matching (the diagonal here) is feasible, so scipy always finds a finite optimum.
    weight = np.where(allowed, (sub_cost == level).astype(np.float64), np.inf)
    _, sigma = linear_sum_assignment(weight)

    # Optimal dual via shortest paths over columns: moving from column sigma[i] to column j costs
    # weight[i, j] - weight[i, sigma[i]].  The optimum has no negative cycle, so Bellman-Ford
    # converges within `size` rounds; all numbers are small integers, hence exact in float64.
    matched_weight = weight[np.arange(size), sigma]
    step = np.empty_like(weight)
    step[sigma] = weight - matched_weight[:, None]
    col_potential = np.zeros(size)
    for _ in range(size):
        relaxed = np.minimum(col_potential, (col_potential[:, None] + step).min(axis=0))
        if np.array_equal(relaxed, col_potential):
            break
        col_potential = relaxed
    row_potential = matched_weight - col_potential[sigma]
    reduced = weight - row_potential[:, None] - col_potential[None, :]
    # Complementary slackness: a perfect matching is optimal iff all its edges are tight.
    tight = allowed & (reduced == 0)

    for index, row in enumerate(rows):
        bits = 0
        for sub_col in np.flatnonzero(tight[index]).tolist():
            bits |= 1 << cols[sub_col]
        allowed_bits[row] = bits
        col = cols[sigma[index]]
        col_of_row[row] = col
        row_of_col[col] = row
    return True

"""Goals claimed on arrival: ``finish_on: any_free_goal`` (the paper's evaluation)."""

from __future__ import annotations

import numpy as np

__all__ = ["claim_free_goals"]


def claim_free_goals(
    target_dist: np.ndarray,
    active: np.ndarray,
    free: np.ndarray,
    threshold: float,
    newly: np.ndarray,
    held: np.ndarray,
) -> None:
    """``finish_on: any_free_goal``: active agents within ``threshold`` of a free target take
    it, closest agent-target pairs first (ties by agent, then target), one agent per target.

    ``target_dist`` (N, G); ``active``, ``free``: agent and target indices. Writes the
    finishers into ``newly`` (N,) bool and their targets into ``held`` (N,).
    """
    if active.size == 0 or free.size == 0:
        return
    d = target_dist[np.ix_(active, free)]
    cand_a, cand_g = np.nonzero(d < threshold)
    order = np.lexsort((cand_g, cand_a, d[cand_a, cand_g]))
    taken: set[int] = set()
    for k in order:
        i, j = active[cand_a[k]], free[cand_g[k]]
        if newly[i] or j in taken:
            continue
        newly[i] = True
        held[i] = j
        taken.add(int(j))

"""Goal assignment: which goal each agent's reward measures, recomputed at every step.

* :mod:`~pymunk_fair.assign.solvers`: the reference solvers of one ``(n_agents, n_goals)``
  cost matrix, :func:`random_assignment`, :func:`optimal_assignment` (min-sum) and
  :func:`fair_assignment` (exact lexicographic min-max), and :func:`assignment_costs`.
* :mod:`~pymunk_fair.assign.batch`: a batch of B problems, :func:`fair_assignment_batch`, and
  :func:`assign_goals`, the one call the step makes (finished agents keep their goals).
* :mod:`~pymunk_fair.assign.claim`: :func:`claim_free_goals`, goals taken on arrival
  (``finish_on: any_free_goal``).

The batch runs the fair assignment of all problems in one compiled numba kernel (a private
module) where numba is installed; without it, or with ``PYMUNK_FAIR_NUMBA=0``, a Python path
gives the same results. A process enumerates small problems until it has spent about 0.5 s
on them, so that a short one never pays numba's load (about 0.8 s); the trainer and the
benchmarks call :func:`load_fair_kernel` first.
"""

from .batch import KINDS, assign_goals, fair_assignment_batch, load_fair_kernel
from .claim import claim_free_goals
from .solvers import assignment_costs, fair_assignment, optimal_assignment, random_assignment

__all__ = [
    "KINDS",
    "assign_goals",
    "assignment_costs",
    "claim_free_goals",
    "fair_assignment",
    "fair_assignment_batch",
    "load_fair_kernel",
    "optimal_assignment",
    "random_assignment",
]

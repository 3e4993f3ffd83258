"""Evaluation protocols: the arena side and episode length an evaluation runs with.

The paper states neither for its evaluations; :data:`PAPER` (navigation and walls) and
:data:`PAPER_FORMATION` (formations) are the ones its tables need (docs/results.md says how
each was found). ``pymunk-fair eval --protocol paper`` and the paper's experiments
(:mod:`agents.paper.experiments`) both read them from here.
"""

from __future__ import annotations

import math

__all__ = ["PAPER", "PAPER_DENSITY_FROM", "PAPER_FORMATION", "density_world_size",
           "paper_protocol"]

PAPER = dict(world_size=3.0, episode_length=50)  # the protocol the paper's numbers need
#: The formation protocol the paper's circle table needs (found by agents.paper.protocol_search
#: on the OA models; docs/results.md shows the search).
PAPER_FORMATION = dict(world_size=2.0, episode_length=50)
#: Above this many agents the paper protocols grow the arena to keep its agent density.
PAPER_DENSITY_FROM = 10


def density_world_size(size: float, n_agents: int, density_from: int | None) -> float:
    """Arena side ``size`` for ``n_agents`` agents: above ``density_from`` agents it grows by
    sqrt(n_agents / density_from), so that agents per unit area stay those of density_from
    agents (None: never grows). Rounded to 6 decimals."""
    if density_from is not None and n_agents > density_from:
        size *= math.sqrt(n_agents / density_from)
    return round(size, 6)


def paper_protocol(is_formation: bool, n_agents: int) -> tuple[float, int]:
    """The paper protocol's (arena side, episode length) for ``n_agents`` agents: navigation
    and walls 3 x 3 and 50 steps, formations :data:`PAPER_FORMATION`; above
    :data:`PAPER_DENSITY_FROM` agents the side grows by sqrt(m / 10)."""
    base = PAPER_FORMATION if is_formation else PAPER
    return (density_world_size(float(base["world_size"]), n_agents, PAPER_DENSITY_FROM),
            int(base["episode_length"]))

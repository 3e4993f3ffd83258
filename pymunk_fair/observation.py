"""Observations (paper §3.2.4): goal occupancy, the ego vector and one graph per agent.

Everything is computed once per step for all agents with numpy, so nothing depends on the
order in which agents are observed. The layout of every array is documented field by field
in ``docs/observations.md``; ``tests/test_observation_doc.py`` checks the document against the
constants below so that the two cannot drift.

Entities, in this order: agents (N), goal nodes (G': the goals, or a formation's landmarks),
obstacles (O), walls (W). E = N + G' + O + W.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import closest_points_on_segments, pairwise_distances

__all__ = [
    "EGO_FIELDS",
    "ENTITY_TYPES",
    "NODE_FIELDS",
    "ObservationBatch",
    "GraphSizes",
    "build_observations",
    "ego_size",
    "goal_occupancy",
]

#: Entity types, in the order of the one-hot ``type_*`` node columns.
ENTITY_TYPES = ("agent", "goal", "obstacle", "wall")

#: Node feature columns (all relative to the ego agent, world units and units per second).
NODE_FIELDS = (
    "rel_pos_x",
    "rel_pos_y",
    "rel_vel_x",
    "rel_vel_y",
    "rel_goal_x",
    "rel_goal_y",
    "eta",
    "type_agent",
    "type_goal",
    "type_obstacle",
    "type_wall",
)
NODE_DIM = len(NODE_FIELDS)


def EGO_FIELDS(ego_goals: int) -> tuple[str, ...]:  # noqa: N802 - reads as a constant table
    """Ego vector columns for ``ego_goals`` goal slots (2 by default: 10 columns)."""
    fields = ["pos_x", "pos_y", "vel_x", "vel_y"]
    for k in range(1, ego_goals + 1):
        fields += [f"goal{k}_rel_x", f"goal{k}_rel_y", f"goal{k}_eta"]
    return tuple(fields)


def ego_size(ego_goals: int) -> int:
    return 4 + 3 * ego_goals


@dataclass(frozen=True)
class GraphSizes:
    """Fixed padded sizes of the per-agent graph arrays."""

    n_agents: int
    n_goal_nodes: int
    n_obstacles: int
    n_walls: int

    @property
    def n_entities(self) -> int:
        return self.n_agents + self.n_goal_nodes + self.n_obstacles + self.n_walls

    @property
    def max_nodes(self) -> int:
        """Ego plus every other entity: E."""
        return self.n_entities

    @property
    def max_edges(self) -> int:
        """Edges only point at agents: at most N agents x (E - 1) senders."""
        return self.n_agents * (self.n_entities - 1)


@dataclass
class ObservationBatch:
    """Observations of all N agents at one step (float32 unless stated).

    ego (N, 4+3K); nodes (N, M, 11); node_mask (N, M) int8; edge_index (N, 2, Emax) int64
    (row 0 sender, row 1 receiver, local node indices, node 0 = ego); edge_attr (N, Emax, 1)
    distance; edge_mask (N, Emax) int8; node_entity (N, M) int64 entity index of each node
    (-1 padding); goal_slots (N, K) int64 target index in each ego goal slot (-1 none);
    eta (G,) float64 occupancy of every target.
    """

    ego: np.ndarray
    nodes: np.ndarray
    node_mask: np.ndarray
    edge_index: np.ndarray
    edge_attr: np.ndarray
    edge_mask: np.ndarray
    node_entity: np.ndarray
    goal_slots: np.ndarray
    eta: np.ndarray


def goal_occupancy(
    agent_pos: np.ndarray, targets: np.ndarray, held: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy eta of every target and the agent-target distances.

    eta_j = clip(1 - d_min_j, 0, 1) with d_min_j the distance of the closest agent to target j,
    and eta_j = 1 while a finished agent holds target j (``held`` (N,) target index or -1).

    Returns ``eta`` (G,) and ``dist`` (N, G).
    """
    dist = pairwise_distances(agent_pos, targets)
    if targets.shape[0] == 0:
        return np.zeros(0), dist
    eta = np.clip(1.0 - dist.min(axis=0), 0.0, 1.0) if agent_pos.shape[0] else np.zeros(len(targets))
    holders = held[held >= 0]
    eta[holders] = 1.0
    return eta, dist


def _goal_slots(
    dist: np.ndarray, occupied: np.ndarray, held: np.ndarray, sensing_radius: float, k: int
) -> np.ndarray:
    """Target index in each of the K ego goal slots of every agent, (N, K), -1 when missing.

    Slots hold the nearest targets. When no unoccupied target is within the sensing radius, the
    first slot holds the nearest unoccupied target anywhere (the paper's request). A finished
    agent's first slot is the target it holds.
    """
    n, g = dist.shape
    slots = np.full((n, k), -1, dtype=np.int64)
    if g == 0 or n == 0:
        return slots
    key = dist.copy()
    free_dist = np.where(occupied[None, :], np.inf, dist)
    nearest_free = free_dist.argmin(axis=1)
    nearest_free_d = free_dist[np.arange(n), nearest_free]
    request = np.isfinite(nearest_free_d) & (nearest_free_d >= sensing_radius)
    rows = np.flatnonzero(request)
    key[rows, nearest_free[rows]] = -1.0
    done = np.flatnonzero(held >= 0)
    key[done, held[done]] = -2.0
    order = np.argsort(key, axis=1, kind="stable")
    take = min(k, g)
    slots[:, :take] = order[:, :take]
    return slots


def build_observations(
    *,
    agent_pos: np.ndarray,
    agent_vel: np.ndarray,
    held: np.ndarray,
    targets: np.ndarray,
    goal_nodes: np.ndarray,
    goal_nodes_are_targets: bool,
    obstacle_pos: np.ndarray,
    obstacle_vel: np.ndarray,
    wall_starts: np.ndarray,
    wall_ends: np.ndarray,
    sensing_radius: float,
    ego_goals: int,
    sizes: GraphSizes,
) -> ObservationBatch:
    """Build every agent's ego vector and padded graph at once (see ``docs/observations.md``).

    ``targets`` (G, 2) are what agents must cover (goals, or expected positions);
    ``goal_nodes`` (G', 2) are the goal-type graph nodes (the goals themselves in navigation,
    the landmarks in a formation, where ``goal_nodes_are_targets`` is False).
    """
    n = agent_pos.shape[0]
    eta, dist_ag = goal_occupancy(agent_pos, targets, held)
    # Occupied = held by a finished agent (eta is then exactly 1 by definition).
    occupied = np.zeros(len(targets), dtype=bool)
    occupied[held[held >= 0]] = True
    slots = _goal_slots(dist_ag, occupied, held, sensing_radius, ego_goals)

    # Ego vector: own position and velocity (global), then K x (relative goal, eta).
    ego = np.zeros((n, ego_size(ego_goals)), dtype=np.float64)
    ego[:, 0:2] = agent_pos
    ego[:, 2:4] = agent_vel
    valid = slots >= 0
    safe = np.where(valid, slots, 0)
    if len(targets):
        rel = targets[safe] - agent_pos[:, None, :]
        slot_eta = eta[safe]
    else:
        rel = np.zeros((n, ego_goals, 2))
        slot_eta = np.zeros((n, ego_goals))
    rel[~valid] = 0.0
    slot_eta = np.where(valid, slot_eta, 1.0)  # a missing slot looks occupied: nothing to reach
    ego[:, 4::3] = rel[:, :, 0]
    ego[:, 5::3] = rel[:, :, 1]
    ego[:, 6::3] = slot_eta

    # Each agent's goal as shown to others: its first slot (itself when nothing is left).
    first_valid = valid[:, 0]
    agent_goal = np.where(first_valid[:, None], targets[safe[:, 0]] if len(targets) else agent_pos,
                          agent_pos)
    agent_goal_eta = np.where(first_valid, slot_eta[:, 0], 1.0)

    # Entity table (absolute positions/velocities as seen from each agent for walls).
    n_goal_nodes = goal_nodes.shape[0]
    n_obs = obstacle_pos.shape[0]
    n_walls = wall_starts.shape[0]
    e = sizes.n_entities
    g0, o0, w0 = n, n + n_goal_nodes, n + n_goal_nodes + n_obs

    # dist[i, e]: distance from agent i to entity e (walls: to the closest centre-line point).
    dist = np.empty((n, e))
    dist[:, :n] = pairwise_distances(agent_pos, agent_pos)
    if n_goal_nodes:
        dist[:, g0:o0] = dist_ag if goal_nodes_are_targets else pairwise_distances(agent_pos, goal_nodes)
    if n_obs:
        dist[:, o0:w0] = pairwise_distances(agent_pos, obstacle_pos)
    if n_walls:
        wall_point, wall_dist = closest_points_on_segments(agent_pos, wall_starts, wall_ends)
        dist[:, w0:] = wall_dist
    else:
        wall_point = np.zeros((n, 0, 2))

    # Absolute features per (ego, entity): position, velocity, goal, eta, type.
    pos = np.empty((n, e, 2))
    vel = np.zeros((n, e, 2))
    goal = np.empty((n, e, 2))
    ent_eta = np.zeros((n, e))
    pos[:, :n] = agent_pos[None]
    vel[:, :n] = agent_vel[None]
    goal[:, :n] = agent_goal[None]
    ent_eta[:, :n] = agent_goal_eta[None]
    if n_goal_nodes:
        pos[:, g0:o0] = goal_nodes[None]
        goal[:, g0:o0] = goal_nodes[None]
        ent_eta[:, g0:o0] = (eta if goal_nodes_are_targets else np.zeros(n_goal_nodes))[None]
    if n_obs:
        pos[:, o0:w0] = obstacle_pos[None]
        vel[:, o0:w0] = obstacle_vel[None]
        goal[:, o0:w0] = obstacle_pos[None]
    if n_walls:
        pos[:, w0:] = wall_point
        goal[:, w0:] = wall_point
    ent_type = np.zeros(e, dtype=np.int64)
    ent_type[g0:o0] = 1
    ent_type[o0:w0] = 2
    ent_type[w0:] = 3

    # Node lists: ego first, then entities within the sensing radius by distance.
    in_range = dist < sensing_radius
    idx = np.arange(n)
    in_range[idx, idx] = False
    key = np.where(in_range, dist, np.inf)
    key[idx, idx] = -1.0
    order = np.argsort(key, axis=1, kind="stable")  # (N, E)
    counts = in_range.sum(axis=1) + 1
    m = sizes.max_nodes
    node_mask = np.arange(m)[None, :] < counts[:, None]
    node_entity = np.where(node_mask, order[:, :m], -1)

    rows = idx[:, None]
    nodes = np.zeros((n, m, NODE_DIM), dtype=np.float64)
    ent = order[:, :m]
    nodes[:, :, 0:2] = pos[rows, ent] - agent_pos[:, None, :]
    nodes[:, :, 2:4] = vel[rows, ent] - agent_vel[:, None, :]
    nodes[:, :, 4:6] = goal[rows, ent] - agent_pos[:, None, :]
    nodes[:, :, 6] = ent_eta[rows, ent]
    nodes[:, :, 7:11] = np.eye(4)[ent_type[ent]]
    nodes[~node_mask] = 0.0

    # Edges a -> b inside each ego graph: the receiver b is an agent; the sender a is any node
    # within the sensing radius of b. Agent pairs get both directions, other entities one way.
    recv_agent = ent < n  # (N, M)
    recv = np.where(recv_agent, ent, 0)
    # d_ab[i, a, b] = distance from the agent at node b to the entity at node a.
    d_ab = dist[recv[:, None, :], ent[:, :, None]]
    pair_ok = (
        node_mask[:, :, None]
        & node_mask[:, None, :]
        & recv_agent[:, None, :]
        & (d_ab < sensing_radius)
    )
    local = np.arange(m)
    pair_ok[:, local, local] = False
    ego_i, flat = np.nonzero(pair_ok.reshape(n, m * m))
    n_edges = np.bincount(ego_i, minlength=n)
    starts = np.concatenate([[0], np.cumsum(n_edges)[:-1]])
    rank = np.arange(len(flat)) - np.repeat(starts, n_edges)
    emax = sizes.max_edges
    edge_index = np.zeros((n, 2, emax), dtype=np.int64)
    edge_attr = np.zeros((n, emax, 1), dtype=np.float64)
    edge_mask = np.zeros((n, emax), dtype=np.int8)
    a_node, b_node = np.divmod(flat, m)
    edge_index[ego_i, 0, rank] = a_node
    edge_index[ego_i, 1, rank] = b_node
    edge_attr[ego_i, rank, 0] = d_ab[ego_i, a_node, b_node]
    edge_mask[ego_i, rank] = 1

    return ObservationBatch(
        ego=ego.astype(np.float32),
        nodes=nodes.astype(np.float32),
        node_mask=node_mask.astype(np.int8),
        edge_index=edge_index,
        edge_attr=edge_attr.astype(np.float32),
        edge_mask=edge_mask,
        node_entity=node_entity,
        goal_slots=slots,
        eta=eta,
    )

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

from .geometry import SceneDistances, pairwise_distances

__all__ = [
    "EGO_FIELDS",
    "FIRST_GOAL_RULES",
    "ENTITY_TYPES",
    "NODE_FIELDS",
    "ObservationBatch",
    "GraphSizes",
    "ObservationBuilder",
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

#: Rules for the first ego goal slot (``observation.first_goal``): "nearest" is the nearest
#: target, unless no unoccupied target is within the sensing radius (then the nearest
#: unoccupied one: the paper's request); "nearest_free" is always the nearest unoccupied target
#: (the authors' code, which skips a nearest goal that a finished agent holds).
FIRST_GOAL_RULES = ("nearest", "nearest_free")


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
    dist: np.ndarray,
    occupied: np.ndarray,
    held: np.ndarray,
    sensing_radius: float,
    k: int,
    any_held: bool | None = None,
    nearest_free: bool = False,
) -> np.ndarray:
    """Target index in each of the K ego goal slots of every agent, (N, K), -1 when missing.

    Slots hold the nearest targets. When no unoccupied target is within the sensing radius, the
    first slot holds the nearest unoccupied target anywhere (the paper's request); with
    ``nearest_free`` it always does (the authors' code: a held nearest goal is skipped). A
    finished agent's first slot is the target it holds. ``any_held`` (whether some agent holds
    a target) lets the caller skip a reduction it already knows the answer to.
    """
    n, g = dist.shape
    if g == 0 or n == 0:
        return np.full((n, k), -1, dtype=np.int64)
    if any_held is None:
        any_held = bool((held >= 0).any())
    # With nothing occupied every distance is finite and the sort key only changes for
    # requests; the shortcuts below skip numpy calls that would not change the result.
    free_dist = np.where(occupied[None, :], np.inf, dist) if any_held else dist
    nearest_free_d = _min(free_dist, axis=1)
    request = np.ones(n, dtype=bool) if nearest_free else nearest_free_d >= sensing_radius
    if any_held:
        request &= np.isfinite(nearest_free_d)
    if any_held or True in request.tolist():
        rows = request.nonzero()[0]
        key = dist.copy()
        key[rows, free_dist[rows].argmin(axis=1)] = -1.0  # the request goes first
        if any_held:
            done = (held >= 0).nonzero()[0]
            key[done, held[done]] = -2.0  # ... unless the agent holds a target
    else:
        key = dist
    order = key.argsort(axis=1, kind="stable")  # ties by target index
    if k <= g:
        return order[:, :k]
    slots = np.full((n, k), -1, dtype=np.int64)
    slots[:, :g] = order
    return slots


def _local_grids(n: int, mu: int) -> tuple[np.ndarray, np.ndarray]:
    """Sender and receiver local node index of every (ego, a, b) pair, each (n, mu, mu)."""
    local = np.arange(mu, dtype=np.int64)
    shape = (n, mu, mu)
    return (
        np.broadcast_to(local[None, :, None], shape).copy(),
        np.broadcast_to(local[None, None, :], shape).copy(),
    )


# ufunc reductions called directly: ndarray.min/sum/any are Python-level wrappers around
# them (same result, more overhead), which matters at a few microseconds per step.
_min = np.minimum.reduce
_sum = np.add.reduce


class ObservationBuilder:
    """Builds every agent's observation at once; per-episode constants are set up at reset.

    The env keeps one builder: :meth:`reset` (once per episode) lays out the entity table and
    returns the :class:`~pymunk_fair.geometry.SceneDistances` whose distances the env also uses
    for collisions, the assignment and rewards; :meth:`build` (once per step) turns those
    distances into an :class:`ObservationBatch`. :func:`build_observations` runs the same two
    calls, so the env and the standalone function cannot disagree.

    Entity table: one row of absolute node features per entity (position, velocity, goal,
    eta, one-hot type); a wall's position depends on the viewer, so each wall has one row per
    agent, after all other entities. A node is its entity's row minus the ego's
    (position, velocity, position, 0, ...) and nothing else, which is the documented layout.
    Every feature is the same float64 operation as the plain per-agent definition, rounded
    once to float32, so the result does not depend on this layout.
    """

    def __init__(
        self, sizes: GraphSizes, sensing_radius: float, ego_goals: int,
        first_goal: str = "nearest_free",
    ) -> None:
        if first_goal not in FIRST_GOAL_RULES:
            raise ValueError(f"first_goal {first_goal!r}: expected one of {FIRST_GOAL_RULES}")
        self.sizes = sizes
        self.radius = float(sensing_radius)
        self.nearest_free = first_goal == "nearest_free"
        self.k = int(ego_goals)
        n, m, e = sizes.n_agents, sizes.max_nodes, sizes.n_entities
        # Plain attributes: GraphSizes' properties cost a Python call each time.
        self.n_agents, self.n_entities, self.max_nodes = n, e, m
        self.max_edges = sizes.max_edges
        self.ego_width = ego_size(self.k)
        self.g0 = n
        self.o0 = n + sizes.n_goal_nodes
        self.w0 = self.o0 + sizes.n_obstacles
        self.n_walls = sizes.n_walls
        # Index helpers that depend on sizes only (built once, sliced every step).
        self._diag = (np.arange(n), np.arange(n))
        self._local = np.arange(m)
        self._edge_slots = np.arange(self.max_edges)
        self._wall_offset = np.arange(n, dtype=np.int64)[:, None] * self.n_walls
        # Ego row of every agent: (px, py, vx, vy, px, py, 0, 0, 0, 0, 0). A node is its
        # entity's table row minus this; columns 4:7 minus a target's (x, y, eta) row give
        # the ego's (relative goal, eta).
        self._sub = np.zeros((n, NODE_DIM))
        # Agent-to-entity distances bordered by +inf: row n for receivers that are no agent,
        # column E for padding senders, and +inf on the diagonal (no edge from a node to
        # itself), so that one comparison with R selects the edges.
        self._edge_dist = np.full((n + 1, e + 1), np.inf)
        self._off_diag = ~np.eye(n, e, dtype=bool)
        # Entity index -> its row in _edge_dist as a receiver: agents themselves, anything
        # else (and the padding index E) the +inf row n.
        self._receiver_row = np.full(e + 1, n, dtype=np.int64)
        self._receiver_row[:n] = np.arange(n)
        self._local_grids: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        table = np.zeros((self.w0 + n * self.n_walls, NODE_DIM))
        table[: self.g0, 7] = 1.0
        table[self.g0 : self.o0, 8] = 1.0
        table[self.o0 : self.w0, 9] = 1.0
        table[self.w0 :, 10] = 1.0
        self._table = table
        self._wall_rows = table[self.w0 :].reshape(n, self.n_walls, NODE_DIM)

    def reset(
        self,
        *,
        targets: np.ndarray,
        goal_nodes: np.ndarray,
        goal_nodes_are_targets: bool,
        obstacle_pos: np.ndarray,
        obstacle_vel: np.ndarray,
        wall_starts: np.ndarray,
        wall_ends: np.ndarray,
        static_obstacles: bool = False,
    ) -> SceneDistances:
        """Set this episode's fixed entities; returns the distance table to update per step.

        ``static_obstacles``: obstacle positions and velocities never change this episode, so
        their table rows are written here only.
        """
        self.targets = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
        goal_nodes = np.asarray(goal_nodes, dtype=np.float64).reshape(-1, 2)
        self.goal_nodes_are_targets = goal_nodes_are_targets
        self.static_obstacles = static_obstacles
        self.n_targets = len(self.targets)
        # (x, y, eta) of every target; eta is refreshed every step.
        self._targets_eta = np.zeros((self.n_targets, 3))
        self._targets_eta[:, 0:2] = self.targets
        t = self._table
        t[self.g0 : self.o0, 0:2] = goal_nodes
        t[self.g0 : self.o0, 2:4] = 0.0
        t[self.g0 : self.o0, 4:6] = goal_nodes
        t[self.g0 : self.o0, 6] = 0.0  # landmarks: eta 0 (goals get theirs every step)
        self._write_obstacles(obstacle_pos, obstacle_vel)
        # Distance columns: agents | goal nodes | obstacles | walls [| targets of a formation].
        scene = SceneDistances(
            self.n_agents,
            np.concatenate([goal_nodes, np.asarray(obstacle_pos, dtype=np.float64).reshape(-1, 2)]),
            wall_starts,
            wall_ends,
            np.zeros((0, 2)) if goal_nodes_are_targets else self.targets,
        )
        # Where the agent-target block sits among the distance columns.
        e = self.n_entities
        self.target_cols = (
            slice(self.g0, self.o0) if goal_nodes_are_targets else slice(e, e + self.n_targets)
        )
        return scene

    def _write_obstacles(self, obstacle_pos: np.ndarray, obstacle_vel: np.ndarray) -> None:
        if self.w0 > self.o0:
            t = self._table
            t[self.o0 : self.w0, 0:2] = obstacle_pos
            t[self.o0 : self.w0, 2:4] = obstacle_vel
            t[self.o0 : self.w0, 4:6] = obstacle_pos

    def build(
        self,
        scene: SceneDistances,
        agent_pos: np.ndarray,
        agent_vel: np.ndarray,
        held: np.ndarray,
        obstacle_pos: np.ndarray,
        obstacle_vel: np.ndarray,
    ) -> ObservationBatch:
        """All observations for the state whose distances ``scene`` holds (see the module doc)."""
        n, k, radius = self.n_agents, self.k, self.radius
        m, e, g = self.max_nodes, self.n_entities, self.n_targets
        dist = scene.dist
        dist_at = dist[:, self.target_cols]

        # Occupancy eta (as goal_occupancy): 1 - d_min can never exceed 1, so clipping it to
        # [0, 1] is the maximum with 0.
        any_held = max(held.tolist()) >= 0
        if g:
            eta = 1.0 - _min(dist_at, axis=0)
            np.maximum(eta, 0.0, out=eta)
        else:
            eta = np.zeros(0)
        if any_held or not g or k > g:
            occupied = np.zeros(g, dtype=bool)
            if any_held:
                holders = held[held >= 0]
                eta[holders] = 1.0
                occupied[holders] = True
            slots = _goal_slots(dist_at, occupied, held, radius, k, any_held, self.nearest_free)
        else:
            # _goal_slots' common case inline (nothing occupied, every slot filled): the
            # nearest targets, unless a request must come first.
            request = _min(dist_at, axis=1) >= radius
            if True in request.tolist():
                slots = _goal_slots(dist_at, np.zeros(g, dtype=bool), held, radius, k, False)
            else:
                slots = dist_at.argsort(axis=1, kind="stable")[:, :k]
        targets_eta = self._targets_eta
        targets_eta[:, 2] = eta

        sub = self._sub
        sub[:, 0:2] = agent_pos
        sub[:, 2:4] = agent_vel
        sub[:, 4:6] = agent_pos
        t = self._table
        t[:n, 0:4] = sub[:, 0:4]

        # Ego vector: own position and velocity (global), then K x (relative goal, eta).
        ego = np.empty((n, self.ego_width), dtype=np.float32)
        ego[:, 0:4] = sub[:, 0:4]
        ego_slots = ego[:, 4:].reshape(n, k, 3)  # a view: splits the contiguous last axis
        if g >= k:  # every slot holds a target
            slot_rows = targets_eta[slots]  # (N, K, 3): x, y, eta
            np.subtract(slot_rows, sub[:, None, 4:7], out=ego_slots)
            # Each agent's goal as shown to others: its first slot.
            t[:n, 4:7] = slot_rows[:, 0]
        else:
            valid = slots >= 0
            safe = np.where(valid, slots, 0)
            if g:
                rel = self.targets[safe] - agent_pos[:, None, :]
                slot_eta = eta[safe]
            else:
                rel = np.zeros((n, k, 2))
                slot_eta = np.zeros((n, k))
            rel[~valid] = 0.0
            slot_eta = np.where(valid, slot_eta, 1.0)  # a missing slot looks occupied
            ego_slots[:, :, 0:2] = rel
            ego_slots[:, :, 2] = slot_eta
            # Each agent's goal as shown to others: its first slot (itself when none).
            t[:n, 4:6] = (
                np.where(valid[:, :1], self.targets[safe[:, 0]], agent_pos) if g else agent_pos
            )
            t[:n, 6] = slot_eta[:, 0]

        # Entity table rows that change every step.
        if self.goal_nodes_are_targets and self.o0 > self.g0:
            t[self.g0 : self.o0, 6] = eta
        if not self.static_obstacles:
            self._write_obstacles(obstacle_pos, obstacle_vel)
        if self.n_walls:
            self._wall_rows[:, :, 0:2] = scene.segment_points
            self._wall_rows[:, :, 4:6] = scene.segment_points

        # Node lists: ego first, then entities within the sensing radius by distance (ties by
        # entity index: stable sort). d(i, i) = 0 < R, so the count includes the ego.
        dist_e = dist[:, :e]
        in_range = dist_e < radius
        key = np.where(in_range, dist_e, np.inf)
        key[self._diag] = -1.0
        order = key.argsort(axis=1, kind="stable")  # (N, E); E == M
        counts = _sum(in_range, axis=1, dtype=np.intp)
        node_mask = self._local < counts[:, None]
        node_entity = np.where(node_mask, order, -1)

        # Only the first mu = max(counts) nodes of any graph exist; the rest is padding.
        mu = max(counts.tolist())
        rows = order[:, :mu]
        if self.n_walls:  # a wall's row depends on the viewer
            rows = np.where(rows >= self.w0, rows + self._wall_offset, rows)
        feats = t.take(rows, axis=0)
        feats -= sub[:, None, :]
        nodes = np.zeros((n, m, NODE_DIM), dtype=np.float32)
        # float64 differences rounded once to float32 (as astype); padding stays 0.
        np.copyto(nodes[:, :mu], feats, casting="same_kind", where=node_mask[:, :mu, None])

        # Edges a -> b inside each ego graph: the receiver b is an agent; the sender a is any
        # node within the sensing radius of b.
        edge_dist = self._edge_dist
        np.copyto(edge_dist[:n, :e], dist_e, where=self._off_diag)  # the diagonal stays inf
        sender = np.where(node_mask[:, :mu], order[:, :mu], e)  # padding -> the +inf column
        receiver = self._receiver_row.take(sender)  # not an agent -> the +inf row
        # d_ab[i, a, b] = distance from the agent at node b to the entity at node a (a flat
        # take: cheaper than two-array fancy indexing, same elements).
        d_ab = edge_dist.take(sender[:, :, None] + receiver[:, None, :] * (e + 1))
        pair_ok = d_ab < radius
        grids = self._local_grids.get(mu)
        if grids is None:
            grids = self._local_grids[mu] = _local_grids(n, mu)
        n_edges = _sum(pair_ok.reshape(n, mu * mu), axis=1, dtype=np.intp)
        # Boolean indexing lists the edges ego by ego, each in row-major (a, b) order, and
        # boolean assignment fills the slots in that same order.
        slot = self._edge_slots < n_edges[:, None]
        emax = self.max_edges
        edge_index = np.zeros((n, 2, emax), dtype=np.int64)
        edge_attr = np.zeros((n, emax, 1), dtype=np.float32)
        edge_index[:, 0][slot] = grids[0][pair_ok]
        edge_index[:, 1][slot] = grids[1][pair_ok]
        edge_attr.reshape(n, emax)[slot] = d_ab[pair_ok]

        return ObservationBatch(
            ego=ego,
            nodes=nodes,
            node_mask=node_mask.view(np.int8),
            edge_index=edge_index,
            edge_attr=edge_attr,
            edge_mask=slot.view(np.int8),
            node_entity=node_entity,
            goal_slots=slots,
            eta=eta,
        )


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
    first_goal: str = "nearest_free",
) -> ObservationBatch:
    """Build every agent's ego vector and padded graph at once (see ``docs/observations.md``).

    ``targets`` (G, 2) are what agents must cover (goals, or expected positions);
    ``goal_nodes`` (G', 2) are the goal-type graph nodes (the goals themselves in navigation,
    the landmarks in a formation, where ``goal_nodes_are_targets`` is False).

    One-shot form of :class:`ObservationBuilder` (the env keeps a builder across steps).
    """
    builder = ObservationBuilder(sizes, sensing_radius, ego_goals, first_goal)
    scene = builder.reset(
        targets=targets,
        goal_nodes=goal_nodes,
        goal_nodes_are_targets=goal_nodes_are_targets,
        obstacle_pos=obstacle_pos,
        obstacle_vel=obstacle_vel,
        wall_starts=wall_starts,
        wall_ends=wall_ends,
        static_obstacles=True,
    )
    agent_pos = np.asarray(agent_pos, dtype=np.float64)
    scene.update(agent_pos)
    return builder.build(scene, agent_pos, agent_vel, np.asarray(held), obstacle_pos, obstacle_vel)

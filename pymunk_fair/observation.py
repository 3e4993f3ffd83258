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

from .geometry import _segment_constants, pairwise_distances

__all__ = [
    "AGENT_FEATURE_FIELDS",
    "AGENT_FEATURE_SCALE",
    "EGO_FIELDS",
    "FIRST_GOAL_RULES",
    "ENTITY_TYPES",
    "NODE_FIELDS",
    "ObservationBatch",
    "GraphSizes",
    "ObservationBuilder",
    "add_noise",
    "agent_features",
    "ego_size",
    "goal_occupancy",
    "node_fields",
    "node_size",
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

#: With ``agents.groups``: an agent's physical parameters, appended to every node (0 on a
#: node that is no agent) and to the ego vector (the agent's own), each divided by its
#: :data:`AGENT_FEATURE_SCALE` entry.
AGENT_FEATURE_FIELDS = ("radius", "mass", "max_speed", "max_force")
#: The divisors: the schema's defaults for an agent (agents.radius 0.05, agents.mass 1,
#: world.max_speed 2, world.force 5 x mass 1), so a default agent reads 1 in every column and
#: the same body reads the same numbers in every scenario.
AGENT_FEATURE_SCALE = (0.05, 1.0, 2.0, 5.0)


def node_fields(agent_features: bool = False) -> tuple[str, ...]:
    """Node feature columns; ``agent_features``: with the agents' physical parameters."""
    return NODE_FIELDS + (AGENT_FEATURE_FIELDS if agent_features else ())


def node_size(agent_features: bool = False) -> int:
    """Features per graph node: 11, or 15 with the agents' physical parameters."""
    return len(node_fields(agent_features))


def agent_features(
    radius: np.ndarray, mass: np.ndarray, max_speed: np.ndarray, max_force: np.ndarray
) -> np.ndarray:
    """The observed physical parameters (N, 4) of agents with these (N,) parameters: each
    divided by its :data:`AGENT_FEATURE_SCALE` entry."""
    values = np.stack([np.asarray(v, dtype=np.float64)
                       for v in (radius, mass, max_speed, max_force)], axis=1)
    return values / np.asarray(AGENT_FEATURE_SCALE)

#: Rules for the first ego goal slot (``observation.first_goal``): "nearest" is the nearest
#: target, unless no unoccupied target is within the sensing radius (then the nearest
#: unoccupied one: the paper's request); "nearest_free" is always the nearest unoccupied target
#: (the authors' code, which skips a nearest goal that a finished agent holds); "uncontested"
#: is the nearest of the agent's :data:`UNCONTESTED_CANDIDATES` nearest unoccupied targets
#: that no other active agent within its sensing radius is nearer to (the nearest unoccupied
#: one when all are contested), so that agents which see each other stop chasing one goal.
FIRST_GOAL_RULES = ("nearest", "nearest_free", "uncontested")
#: ``first_goal: uncontested``: how many of its nearest unoccupied targets an agent considers.
UNCONTESTED_CANDIDATES = 4
#: From this many entities on, a graph's node list partitions the distances before sorting the
#: nearest (the same lists as one stable sort of all; only faster when few are in range).
_PARTITION_FROM = 64


def _stable_order(key: np.ndarray, k: int) -> np.ndarray:
    """``key.argsort(axis=2, kind="stable")`` (B, N, G), or with many targets only its first
    ``k`` columns (B, N, k), all the goal slots read.

    The first k come from k passes of argmin, each masking its pick: argmin returns the
    first of equal minima, the tie rule of the stable sort, so the columns are the sort's.
    Masking with +inf needs finite keys; others take the full sort."""
    g = key.shape[2]
    if g < _PARTITION_FROM or k >= g or not np.isfinite(key).all():
        return key.argsort(axis=2, kind="stable")
    key = key.copy()
    out = np.empty((*key.shape[:2], k), dtype=np.intp)
    for j in range(k):
        pick = key.argmin(axis=2)
        out[..., j] = pick
        if j + 1 < k:
            np.put_along_axis(key, pick[..., None], np.inf, axis=2)
    return out


def EGO_FIELDS(ego_goals: int, agent_features: bool = False) -> tuple[str, ...]:  # noqa: N802
    """Ego vector columns for ``ego_goals`` goal slots (2 by default: 10 columns), then with
    ``agent_features`` the agent's own physical parameters (reads as a constant table)."""
    fields = ["pos_x", "pos_y", "vel_x", "vel_y"]
    for k in range(1, ego_goals + 1):
        fields += [f"goal{k}_rel_x", f"goal{k}_rel_y", f"goal{k}_eta"]
    if agent_features:
        fields += AGENT_FEATURE_FIELDS
    return tuple(fields)


def ego_size(ego_goals: int, agent_features: bool = False) -> int:
    """Length of the ego vector: 4 + 3 K, plus 4 with the agents' physical parameters."""
    return 4 + 3 * ego_goals + (len(AGENT_FEATURE_FIELDS) if agent_features else 0)


@dataclass(frozen=True)
class GraphSizes:
    """Fixed padded sizes of the per-agent graph arrays."""

    n_agents: int
    n_goal_nodes: int
    n_obstacles: int
    n_walls: int
    node_cap: int | None = None
    """``observation.max_nodes``: nodes per graph at most (None: every entity)."""

    @property
    def n_entities(self) -> int:
        return self.n_agents + self.n_goal_nodes + self.n_obstacles + self.n_walls

    @property
    def max_nodes(self) -> int:
        """Ego plus every other entity: E; at most ``node_cap``."""
        e = self.n_entities
        return e if self.node_cap is None else min(e, self.node_cap)

    @property
    def max_edges(self) -> int:
        """Edges only point at agents: at most min(N, M) agent nodes x (M - 1) senders, so
        N x (E - 1) without a cap."""
        m = self.max_nodes
        return min(self.n_agents, m) * (m - 1)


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

    def row(self, k: int) -> ObservationBatch:
        """Env ``k`` of a batch with a leading env axis (views)."""
        return ObservationBatch(
            self.ego[k], self.nodes[k], self.node_mask[k], self.edge_index[k],
            self.edge_attr[k], self.edge_mask[k], self.node_entity[k], self.goal_slots[k],
            self.eta[k],
        )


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


# ufunc reductions called directly: ndarray.min/sum/any are Python-level wrappers around
# them (same result, more overhead), which matters at a few microseconds per step.
_min = np.minimum.reduce
_sum = np.add.reduce

Rows = slice
_ALL = slice(None)


class ObservationBuilder:
    """Distances and observations of B envs of one scenario at once (leading env axis).

    The single place where the step's distances and observations are computed: the
    PettingZoo env is B = 1 and the batched vector env B > 1. :meth:`reset_env` (once per
    episode of env k) lays out that env's entity table and fixed distance points;
    :meth:`update` (once per step) computes every agent's distance to every entity, which the
    step also uses for collisions, the assignment, finishing and rewards; :meth:`build` turns
    them into an
    :class:`ObservationBatch` whose arrays have a leading env axis.

    Distance columns (:attr:`dist` (B, N, C)): agents (N) | goal nodes (G') | obstacles (O) |
    walls (W, the distance to the closest point of each) [| targets of a formation (G)].
    Every entry is the same float64 operations as :func:`~pymunk_fair.geometry.pairwise_distances`
    and :func:`~pymunk_fair.geometry.closest_points_on_segments` for that pair.

    Entity table: one row of absolute node features per entity (position, velocity, goal,
    eta, one-hot type); a wall's position depends on the viewer, so each wall has one row per
    agent, after all other entities. A node is its entity's row minus the ego's
    (position, velocity, position, 0, ...) and nothing else, which is the documented layout.
    Every feature is the same float64 operation as the plain per-agent definition, rounded
    once to float32, so the result does not depend on this layout (nor on B: every batched
    operation is elementwise or per row).

    Methods taking ``rows`` (a slice of env indices, default all) work on those envs only
    (an auto-reset computes the new episode's first observation of one env).

    Limited communication (``observation.communication``, see :meth:`build`): ``comm_range``
    (None: no limit beyond the sensing radius) and ``delay_steps`` (0: current states); the
    dropped links of a step come with each :meth:`build` call.
    """

    def __init__(
        self, sizes: GraphSizes, sensing_radius: float, ego_goals: int,
        first_goal: str = "nearest_free", *, n_targets: int,
        goal_nodes_are_targets: bool = True, num_envs: int = 1,
        agent_features: np.ndarray | None = None,
        comm_range: float | None = None, delay_steps: int = 0,
    ) -> None:
        if first_goal not in FIRST_GOAL_RULES:
            raise ValueError(f"first_goal {first_goal!r}: expected one of {FIRST_GOAL_RULES}")
        self.sizes = sizes
        self.radius = float(sensing_radius)
        self.nearest_free = first_goal in ("nearest_free", "uncontested")
        self.uncontested = first_goal == "uncontested"
        self.k = int(ego_goals)
        self.num_envs = b = int(num_envs)
        n, m, e = sizes.n_agents, sizes.max_nodes, sizes.n_entities
        # Plain attributes: GraphSizes' properties cost a Python call each time.
        self.n_agents, self.n_entities, self.max_nodes = n, e, m
        self.max_edges = sizes.max_edges
        # agent_features (N, F): every agent's observed physical parameters (agent groups),
        # extra node columns and the end of the ego vector; None: today's layout.
        self.agent_features = agent_features
        extra = 0 if agent_features is None else agent_features.shape[1]
        self.node_dim = nd = NODE_DIM + extra
        self.ego_width = ego_size(self.k) + extra
        self.g0 = n
        self.o0 = n + sizes.n_goal_nodes
        self.w0 = self.o0 + sizes.n_obstacles
        self.n_walls = w = sizes.n_walls
        self.n_targets = g = int(n_targets)
        self.goal_nodes_are_targets = goal_nodes_are_targets
        self.seg_begin, self.seg_end = self.w0, self.w0 + w
        self.n_columns = self.seg_end + (0 if goal_nodes_are_targets else g)
        # Where the agent-target block sits among the distance columns.
        self.target_cols = (
            slice(self.g0, self.o0) if goal_nodes_are_targets else slice(e, e + g)
        )
        # Index helpers that depend on sizes only (built once, sliced every step).
        self._agent_index = np.arange(n)
        self._local = np.arange(m)
        self._edge_slots = np.arange(self.max_edges)
        self._wall_offset = np.arange(n, dtype=np.int64)[:, None] * w
        # Agent-to-entity distances bordered by +inf: row n for receivers that are no agent,
        # column E for padding senders, and +inf on the diagonal (no edge from a node to
        # itself), so that one comparison with R selects the edges.
        self._edge_dist = np.full((b, n + 1, e + 1), np.inf)
        self._off_diag = ~np.eye(n, e, dtype=bool)
        # Entity index -> its row in _edge_dist as a receiver: agents themselves, anything
        # else (and the padding index E) the +inf row n.
        self._receiver_row = np.full(e + 1, n, dtype=np.int64)
        self._receiver_row[:n] = np.arange(n)
        table = np.zeros((b, self.w0 + n * w, nd))
        table[:, : self.g0, 7] = 1.0
        table[:, self.g0 : self.o0, 8] = 1.0
        table[:, self.o0 : self.w0, 9] = 1.0
        table[:, self.w0 :, 10] = 1.0
        if agent_features is not None:
            # Absolute, not relative to the ego: the ego's row is subtracted in columns 0-5
            # only, so a node shows the parameters of the agent it is (its own at node 0).
            table[:, : self.g0, NODE_DIM:] = agent_features
        self._table = table
        # Per-env episode constants (written by reset_env).
        self.points = np.zeros((b, self.n_columns, 2))
        self.starts = np.zeros((b, w, 2))
        self.seg = np.zeros((b, w, 2))
        self.length_sq = np.ones((b, w))
        self.targets = np.zeros((b, g, 2))
        self._targets_eta = np.zeros((b, g, 3))  # (x, y, eta); eta refreshed every build
        self.dist = np.zeros((b, n, self.n_columns))
        self.segment_points = np.zeros((b, n, w, 2))
        self.comm_range = None if comm_range is None else float(comm_range)
        self.delay_steps = d = int(delay_steps)
        if d:
            # The agents' rows of the entity table (position, velocity, goal, eta) of the last
            # d + 1 steps, a ring indexed by step % (d + 1), with the step each slot holds.
            self._history = np.zeros((b, d + 1, n, 7))
            self._history_step = np.full((b, d + 1), -1, dtype=np.int64)
            # The delayed rows are as wide as the table's (node_dim): the one-hot type and,
            # with agent groups, each agent's physical parameters, which do not change.
            self._delayed_rows = np.zeros((b, n, nd))
            self._delayed_rows[..., 7] = 1.0  # type_agent
            if agent_features is not None:
                self._delayed_rows[..., NODE_DIM:] = agent_features
        # goals.appear: (B, G) targets not yet appeared (None: every target is there). Their
        # distances are +inf, so no agent senses, is shown, is assigned or reaches them.
        self.hidden: np.ndarray | None = None
        #: ``observation.max_nodes``: graphs built so far that had more entities in range than
        #: the cap, so that their farthest were left out (always 0 without a cap).
        self.graphs_cut = 0
        # A formation's scripted leader (formation.landmark_motion.agent; -1: none) takes no
        # target: its target distances are +inf (no occupancy, assignment or tracking counts
        # it).
        self.leader_agent = -1

    def reset_env(
        self,
        k: int,
        *,
        targets: np.ndarray,
        goal_nodes: np.ndarray,
        obstacle_pos: np.ndarray,
        obstacle_vel: np.ndarray,
        wall_starts: np.ndarray,
        wall_ends: np.ndarray,
    ) -> None:
        """Set env ``k``'s fixed entities for its new episode."""
        if self.delay_steps:
            self._history_step[k] = -1  # nothing heard yet in this episode
        targets = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
        goal_nodes = np.asarray(goal_nodes, dtype=np.float64).reshape(-1, 2)
        self.targets[k] = targets
        self._targets_eta[k, :, 0:2] = targets
        t = self._table[k]
        t[self.g0 : self.o0, 0:2] = goal_nodes
        t[self.g0 : self.o0, 2:4] = 0.0
        t[self.g0 : self.o0, 4:6] = goal_nodes
        t[self.g0 : self.o0, 6] = 0.0  # landmarks: eta 0 (goals get theirs every step)
        pts = self.points[k]
        pts[self.g0 : self.o0] = goal_nodes
        if not self.goal_nodes_are_targets:
            pts[self.seg_end :] = targets
        self.set_obstacles(slice(k, k + 1), np.asarray(obstacle_pos, dtype=np.float64)[None],
                           np.asarray(obstacle_vel, dtype=np.float64)[None])
        if self.n_walls:
            starts = np.asarray(wall_starts, dtype=np.float64).reshape(-1, 2)
            seg, length_sq = _segment_constants(
                starts, np.asarray(wall_ends, dtype=np.float64).reshape(-1, 2)
            )
            self.starts[k] = starts
            self.seg[k] = seg
            self.length_sq[k] = length_sq

    def set_targets(self, rows: Rows, targets: np.ndarray) -> None:
        """Target positions (B', G, 2) of envs ``rows`` (a formation whose expected positions
        move: the turning ring); the next :meth:`update` measures distances to them."""
        self.targets[rows] = targets
        self._targets_eta[rows, :, 0:2] = targets
        if not self.goal_nodes_are_targets:
            self.points[rows, self.seg_end :] = targets

    def move_goal_nodes(self, rows: Rows, goal_pos: np.ndarray, goal_vel: np.ndarray) -> None:
        """Goal-node positions and velocities (B', G', 2) of envs ``rows``: moving goals, or a
        formation's moving landmarks (their targets move with :meth:`set_targets`)."""
        g0, o0 = self.g0, self.o0
        self.points[rows, g0:o0] = goal_pos
        t = self._table[rows]
        t[:, g0:o0, 0:2] = goal_pos
        t[:, g0:o0, 2:4] = goal_vel
        t[:, g0:o0, 4:6] = goal_pos

    def set_obstacles(self, rows: Rows, obstacle_pos: np.ndarray, obstacle_vel: np.ndarray) -> None:
        """Obstacle positions and velocities (B', O, 2) of envs ``rows`` (moving obstacles)."""
        if self.w0 > self.o0:
            o0, w0 = self.o0, self.w0
            self.points[rows, o0:w0] = obstacle_pos
            t = self._table[rows]
            t[:, o0:w0, 0:2] = obstacle_pos
            t[:, o0:w0, 2:4] = obstacle_vel
            t[:, o0:w0, 4:6] = obstacle_pos

    def update(self, pos: np.ndarray, rows: Rows = _ALL) -> np.ndarray:
        """Distances (B', N, C) of agents at ``pos`` (B', N, 2) in envs ``rows``; kept in
        :attr:`dist` (and the walls' closest points in :attr:`segment_points`)."""
        pts = self.points[rows]
        pts[:, : self.n_agents] = pos
        dist, closest = self._measure(pos, pts, rows)
        if self.n_walls:
            if rows == _ALL:
                self.segment_points = closest
            else:
                self.segment_points[rows] = closest
        if self.leader_agent >= 0 or self.hidden is not None:
            at_targets = dist[:, :, self.target_cols]  # a view
            if self.leader_agent >= 0:
                at_targets[:, self.leader_agent] = np.inf
            if self.hidden is not None:
                hidden = self.hidden[rows]
                at_targets[np.broadcast_to(hidden[:, None, :], at_targets.shape)] = np.inf
        if rows == _ALL:
            self.dist = dist
        else:
            self.dist[rows] = dist
        return dist

    def _measure(
        self, pos: np.ndarray, pts: np.ndarray, rows: Rows
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Distances (B', N, C') of agents at ``pos`` (B', N, 2) to the points ``pts``
        (B', C', 2) of envs ``rows``, the wall columns replaced by the distance to each wall's
        closest point; returns them and those points (B', N, W, 2) (None without walls)."""
        diff = pos[:, :, None, :] - pts[:, None, :, :]
        diff *= diff
        # (dx*dx) + (dy*dy), then sqrt: the same operations as pairwise_distances.
        dist = np.sqrt(diff[..., 0] + diff[..., 1])
        closest = None
        if self.n_walls:
            starts = self.starts[rows][:, None]
            seg = self.seg[rows][:, None]
            rel = pos[:, :, None, :] - starts
            prod = rel * seg
            t = prod[..., 0] + prod[..., 1]
            t /= self.length_sq[rows][:, None, :]
            np.maximum(t, 0.0, out=t)
            np.minimum(t, 1.0, out=t)
            closest = t[..., None] * seg
            closest += starts
            gap = pos[:, :, None, :] - closest
            gap *= gap
            dist[:, :, self.seg_begin : self.seg_end] = np.sqrt(gap[..., 0] + gap[..., 1])
        return dist, closest

    def _links_down(self, agent_dist: np.ndarray, link_up: np.ndarray | None) -> np.ndarray:
        """Which receiver/sender links carry nothing (..., N, N) for the agent-agent
        distances ``agent_dist`` (..., N, N): dropped (``link_up`` (B', N, N) False) or not
        closer than the communication range. Never a diagonal entry (the ego itself)."""
        down = np.zeros(agent_dist.shape, dtype=bool)
        if link_up is not None:
            down |= ~(link_up if agent_dist.ndim == 3 else link_up[:, None])
        if self.comm_range is not None:
            down |= agent_dist >= self.comm_range
        down[..., self._agent_index, self._agent_index] = False
        return down

    def _with_delayed_rows(self, t: np.ndarray, rows: Rows, steps: np.ndarray) -> np.ndarray:
        """Records the agents' current table rows (position, velocity, goal, eta) of envs
        ``rows`` at their ``steps`` and returns the entity table ``t`` followed by N rows: the
        agents as they were ``delay_steps`` steps ago (at step 0 of the episode before
        that)."""
        n, d = self.n_agents, self.delay_steps
        steps = np.asarray(steps, dtype=np.int64)
        envs = np.arange(t.shape[0])
        history, written = self._history[rows], self._history_step[rows]
        slot = steps % (d + 1)
        history[envs, slot] = t[:, :n, 0:7]
        written[envs, slot] = steps
        heard = np.maximum(steps - d, 0)
        heard_slot = heard % (d + 1)
        if (written[envs, heard_slot] != heard).any():
            # A step without a build leaves a hole in the ring: refuse rather than show a
            # state from another step.
            raise RuntimeError(
                "observation.communication.delay_steps: the observations of some step of "
                "this episode were not built, so the delayed state is unknown"
            )
        delayed = self._delayed_rows[rows].copy()
        delayed[..., 0:7] = history[envs, heard_slot]
        return np.concatenate([t, delayed], axis=1)

    def _delayed_distances(
        self, pos: np.ndarray, dist: np.ndarray, delayed_pos: np.ndarray, rows: Rows,
        link_up: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distances of each ego's graph when every other agent is at ``delayed_pos``
        (B', N, 2) and the ego at ``pos``: the ego's distances to the entities (B', N, E),
        and per ego graph the agent-to-entity distances (B', N, N + 1, E + 1) bordered by
        +inf like the shared ones (row N, column E, the diagonal), with the links that
        carry nothing at +inf."""
        n, e = self.n_agents, self.n_entities
        b = pos.shape[0]
        idx = self._agent_index
        pts = self.points[rows][:, :e].copy()
        pts[:, :n] = delayed_pos
        # Delayed agents to delayed agents and to the (current) other entities.
        late, _ = self._measure(delayed_pos, pts, rows)
        # cross[., i, j]: the ego i now to agent j then (the same operations both ways).
        diff = pos[:, :, None, :] - delayed_pos[:, None, :, :]
        diff *= diff
        cross = np.sqrt(diff[..., 0] + diff[..., 1])
        view = np.full((b, n, n + 1, e + 1), np.inf)
        view[:, :, :n, :e] = late[:, None]
        view[:, idx, idx, :n] = cross  # the ego's own row: to the delayed others ...
        view[:, idx, idx, n:e] = dist[:, :, n:e]  # ... and to the entities, from now
        view[:, idx, :n, idx] = cross.transpose(1, 0, 2)  # the others to the ego
        view[:, :, idx, idx] = np.inf  # no edge from a node to itself
        agents = view[:, :, :n, :n]
        agents[self._links_down(agents, link_up)] = np.inf
        seen = view[:, idx, idx, :e]  # (fancy indexing: a copy)
        seen[:, idx, idx] = 0.0
        return seen, view

    def _uncontested_targets(self, dist: np.ndarray, dist_at: np.ndarray, held: np.ndarray,
                             occupied: np.ndarray | None) -> np.ndarray:
        """``first_goal: uncontested``: each agent's first-slot target (B, N).

        Among an agent's :data:`UNCONTESTED_CANDIDATES` nearest unoccupied targets, the
        nearest that no other active agent within its sensing radius is nearer to (an equal
        distance goes to the lower agent index); the nearest unoccupied one when every
        candidate is contested, the nearest target when none is unoccupied, and for a finished
        agent the target it holds. Only what the agent senses decides: the positions of the
        agents in its sensing radius and the targets' positions."""
        b, n, g = dist_at.shape
        free_dist = dist_at if occupied is None else np.where(occupied[:, None, :], np.inf,
                                                                 dist_at)
        c = min(UNCONTESTED_CANDIDATES, g)
        cand = free_dist.argsort(axis=2, kind="stable")[:, :, :c]  # (B, N, C), ties by index
        cand_d = np.take_along_axis(free_dist, cand, axis=2)
        # rival[b, i, c, j]: agent j's distance to agent i's candidate c.
        rival = dist_at.transpose(0, 2, 1)[np.arange(b)[:, None, None], cand]
        active = held < 0
        sensed = (dist[:, :, :n] < self.radius) & active[:, None, :]
        sensed[:, self._agent_index, self._agent_index] = False
        lower = self._agent_index[None, :] < self._agent_index[:, None]  # [i, j]: j < i
        nearer = (rival < cand_d[..., None]) | (
            (rival == cand_d[..., None]) & lower[None, :, None, :])
        contested = (nearer & sensed[:, :, None, :]).any(axis=3)  # (B, N, C)
        ok = ~contested & np.isfinite(cand_d)
        pick = np.where(ok.any(axis=2), ok.argmax(axis=2), 0)
        first = np.take_along_axis(cand, pick[..., None], axis=2)[..., 0]
        none_free = ~np.isfinite(cand_d[..., 0])
        if none_free.any():
            first = np.where(none_free, dist_at.argmin(axis=2), first)
        return np.where(active, first, held)

    def build(
        self, pos: np.ndarray, vel: np.ndarray, held: np.ndarray, rows: Rows = _ALL,
        first_target: np.ndarray | None = None, *, link_up: np.ndarray | None = None,
        steps: np.ndarray | None = None,
    ) -> ObservationBatch:
        """Observations of envs ``rows`` for agents at ``pos``/``vel`` (B', N, 2) holding
        ``held`` (B', N) (-1: none), from the distances of the last :meth:`update`.
        ``first_target`` (B', N): the target each agent's first goal slot shows (a central
        assignment, ``observation.formation_target: assigned``); the other slots are the
        nearest remaining targets. None: the first-goal rule of the constructor.

        Limited communication: ``link_up`` (B', N, N) bool, [env, receiver, sender], the
        links not dropped at this step (None: none dropped); ``steps`` (B',): each env's step
        in its episode (needed with ``delay_steps``; a build at every step of an episode
        records the states that later steps hear). An agent node j is in agent i's graph
        only if the link i <- j is up and the distance is below both the sensing radius and
        ``comm_range``; an agent-agent edge a -> b only if the link b <- a is up and the
        distance is below both. With a delay, every other agent is where it was
        ``delay_steps`` steps earlier (the episode's first state before that): its node
        features, and every distance to it (node order, ranges, edges, edge distances)."""
        n, k, radius = self.n_agents, self.k, self.radius
        m, e, g = self.max_nodes, self.n_entities, self.n_targets
        dist = self.dist[rows]
        b = dist.shape[0]
        envs = np.arange(b)
        dist_at = dist[:, :, self.target_cols]
        holding = held >= 0
        any_held = bool(holding.any())

        # Occupancy eta (as goal_occupancy): 1 - d_min can never exceed 1, so clipping it to
        # [0, 1] is the maximum with 0; a held target has eta 1.
        eta = 1.0 - _min(dist_at, axis=1)  # (B, G)
        np.maximum(eta, 0.0, out=eta)
        if any_held:
            occupied = np.zeros((b, g), dtype=bool)
            hb, hi = np.nonzero(holding)
            occupied[hb, held[hb, hi]] = True
            eta[occupied] = 1.0
        if g and first_target is None and self.uncontested:
            first_target = self._uncontested_targets(
                dist, dist_at, held, occupied if any_held else None)
        # Goal slots (_goal_slots over the batch): the nearest targets; when no unoccupied
        # target is within the sensing radius (with nearest_free: always), the nearest
        # unoccupied one goes first; a finished agent's first slot is the target it holds.
        if g and first_target is not None:
            # The given target first (a finished agent's is the one it holds), then the
            # nearest others (ties by target index).
            key = dist_at.copy()
            np.put_along_axis(key, first_target[..., None], -1.0, axis=2)
            order_g = _stable_order(key, k)
        elif g and not any_held:
            # Nothing occupied: the nearest target is the nearest unoccupied one, already
            # first in the stable order (argmin and a stable sort agree on ties), so a
            # request would not move it.
            order_g = _stable_order(dist_at, k)
        elif g:
            free_dist = np.where(occupied[:, None, :], np.inf, dist_at)
            nearest_free_d = _min(free_dist, axis=2)
            request = np.isfinite(nearest_free_d)
            if not self.nearest_free:
                request &= nearest_free_d >= radius
            key = dist_at.copy()
            if request.any():
                rb, ri = np.nonzero(request)
                key[rb, ri, free_dist[rb, ri].argmin(axis=1)] = -1.0  # the request goes first
            if any_held:
                key[hb, hi, held[hb, hi]] = -2.0  # ... unless the agent holds a target
            order_g = _stable_order(key, k)  # ties by target index
        else:
            order_g = np.zeros((b, n, 0), dtype=np.int64)
        if k <= g:
            slots = order_g[:, :, :k]  # (the first k columns are all _stable_order gives)
        else:
            slots = np.full((b, n, k), -1, dtype=np.int64)
            slots[:, :, :g] = order_g
        some_empty = False  # a slot of an agent with g >= k shows no target
        if self.hidden is not None and g:
            # A slot that would show a target not yet appeared is empty (as a missing one).
            hidden_rows = self.hidden[rows]
            shown_hidden = np.take_along_axis(
                np.broadcast_to(hidden_rows[:, None, :], (b, n, g)),
                np.where(slots >= 0, slots, 0), axis=2) & (slots >= 0)
            some_empty = bool(shown_hidden.any())
            if some_empty:
                slots = np.where(shown_hidden, -1, slots)
        if self.leader_agent >= 0:
            # A scripted leader takes no target: its slots are empty (its node's goal is
            # itself).
            slots = slots.copy()
            slots[:, self.leader_agent] = -1
            some_empty = True
        targets_eta = self._targets_eta[rows]
        targets_eta[:, :, 2] = eta

        nd = self.node_dim
        sub = np.zeros((b, n, nd))
        sub[..., 0:2] = pos
        sub[..., 2:4] = vel
        sub[..., 4:6] = pos
        t = self._table[rows]
        t[:, :n, 0:4] = sub[..., 0:4]
        # Ego vector: own position and velocity (global), then K x (relative goal, eta).
        ego = np.empty((b, n, self.ego_width), dtype=np.float32)
        ego[..., 0:4] = sub[..., 0:4]
        if self.agent_features is not None:
            ego[..., 4 + 3 * k :] = self.agent_features
        # A view: splits the contiguous goal columns.
        ego_slots = ego[..., 4 : 4 + 3 * k].reshape(b, n, k, 3)
        if g >= k and not some_empty:  # every slot holds a target
            # (B, N, K, 3): x, y, eta (a flat take: cheaper than fancy indexing with several
            # arrays, same elements).
            index = slots + (envs * g)[:, None, None] if b > 1 else slots
            slot_rows = targets_eta.reshape(b * g, 3).take(index, axis=0)
            np.subtract(slot_rows, sub[:, :, None, 4:7], out=ego_slots)
            # Each agent's goal as shown to others: its first slot.
            t[:, :n, 4:7] = slot_rows[:, :, 0]
        else:
            valid = slots >= 0
            safe = np.where(valid, slots, 0)
            if g:
                rel = self.targets[rows][envs[:, None, None], safe] - pos[:, :, None, :]
                slot_eta = eta[envs[:, None, None], safe]
                first = np.where(valid[..., :1], self.targets[rows][envs[:, None], safe[..., 0]],
                                 pos)
            else:
                rel = np.zeros((b, n, k, 2))
                slot_eta = np.zeros((b, n, k))
                first = pos
            rel[~valid] = 0.0
            slot_eta = np.where(valid, slot_eta, 1.0)  # a missing slot looks occupied
            ego_slots[..., 0:2] = rel
            ego_slots[..., 2] = slot_eta
            # Each agent's goal as shown to others: its first slot (itself when none).
            t[:, :n, 4:6] = first
            t[:, :n, 6] = slot_eta[..., 0]
        # Entity table rows that change every step.
        if self.goal_nodes_are_targets and self.o0 > self.g0:
            t[:, self.g0 : self.o0, 6] = eta
        if self.n_walls:
            wall_rows = t[:, self.w0 :].reshape(b, n, self.n_walls, nd)
            segment_points = self.segment_points[rows]
            wall_rows[..., 0:2] = segment_points
            wall_rows[..., 4:6] = segment_points

        dist_e = dist[:, :, :e]
        edge_dist = self._edge_dist[rows]
        np.copyto(edge_dist[:, :n, :e], dist_e, where=self._off_diag)  # the diagonal stays inf
        per_ego = False  # edge distances per ego graph (B, N, N + 1, E + 1), not shared
        if self.delay_steps:
            if steps is None:
                raise ValueError("observation.communication.delay_steps: build() needs steps")
            t = self._with_delayed_rows(t, rows, steps)
            dist_e, edge_dist = self._delayed_distances(pos, dist, t[:, -n:, 0:2], rows,
                                                        link_up)
            per_ego = True
        elif self.comm_range is not None or link_up is not None:
            dist_e = dist_e.copy()
            down = self._links_down(dist_e[:, :, :n], link_up)
            dist_e[:, :, :n][down] = np.inf
            edge_dist[:, :n, :n][down] = np.inf  # the same pairs as receiver, sender

        # Node lists: ego first, then entities within the sensing radius by distance (ties by
        # entity index: stable sort). d(i, i) = 0 < R, so the count includes the ego.
        in_range = dist_e < radius
        key = np.where(in_range, dist_e, np.inf)
        key[:, self._agent_index, self._agent_index] = -1.0
        counts = _sum(in_range, axis=2, dtype=np.intp)
        cut = False
        if m < e:  # observation.max_nodes: the ego and the nearest m - 1 others
            over = counts > m
            cut = bool(over.any())
            if cut:
                self.graphs_cut += int(over.sum())
                np.minimum(counts, m, out=counts)
        node_mask = self._local < counts[..., None]
        # Only the first mu = max(counts) nodes of any graph exist; the rest is padding.
        mu = int(counts.max())
        if e >= _PARTITION_FROM and mu < e and not cut:
            # Large teams: only the mu nearest entities of each row are read, and every row's
            # entities in range are among them (a row has at most mu), so partition, then sort
            # those by (distance, entity index): the stable full sort's first mu columns
            # wherever they are read (beyond a row's count they are masked).
            near = np.argpartition(key, mu - 1, axis=2)[:, :, :mu]
            by = np.lexsort((near, np.take_along_axis(key, near, axis=2)), axis=-1)
            order = np.take_along_axis(near, by, axis=2)  # (B, N, mu)
            node_entity = np.full((b, n, m), -1, dtype=order.dtype)
            np.copyto(node_entity[:, :, :mu], order, where=node_mask[:, :, :mu])
        else:
            order = key.argsort(axis=2, kind="stable")  # (B, N, E)
            node_entity = np.where(node_mask, order[:, :, :m], -1)
        sel = order[:, :, :mu]
        if self.n_walls:  # a wall's row depends on the viewer
            sel = np.where(sel >= self.w0, sel + self._wall_offset, sel)
        if self.delay_steps:  # other agents (never node 0): their delayed rows, after the table
            other_agent = sel < n
            other_agent[:, :, 0] = False
            sel = np.where(other_agent, sel + (t.shape[1] - n), sel)
        n_rows = t.shape[1]
        if b > 1:
            sel = sel + (envs * n_rows)[:, None, None]
        feats = t.reshape(b * n_rows, nd).take(sel, axis=0)
        feats -= sub[:, :, None, :]
        nodes = np.zeros((b, n, m, nd), dtype=np.float32)
        # float64 differences rounded once to float32 (as astype); padding stays 0.
        np.copyto(nodes[:, :, :mu], feats, casting="same_kind", where=node_mask[:, :, :mu, None])

        # Edges a -> b inside each ego graph: the receiver b is an agent; the sender a is any
        # node within the sensing radius of b.
        sender = np.where(node_mask[:, :, :mu], order[:, :, :mu], e)  # padding -> +inf column
        receiver = self._receiver_row.take(sender)  # not an agent -> the +inf row
        # d_ab[., i, a, b] = distance from the agent at node b to the entity at node a (a
        # flat take: cheaper than fancy indexing with several arrays, same elements).
        stride = (n + 1) * (e + 1)
        offset = receiver * (e + 1)
        if per_ego:
            offset += ((envs[:, None] * n + self._agent_index) * stride)[:, :, None]
        elif b > 1:
            offset += (envs * stride)[:, None, None]
        d_ab = edge_dist.take(sender[:, :, :, None] + offset[:, :, None, :])
        pair_ok = d_ab < radius
        n_edges = _sum(pair_ok.reshape(b, n, mu * mu), axis=2, dtype=np.intp)
        # The edges ego by ego, each in row-major (a, b) order (flat positions in the
        # (B, N, mu, mu) pair grid), and boolean assignment fills the slots in that order.
        hit = np.flatnonzero(pair_ok)
        pair, receiver_local = np.divmod(hit, mu)
        slot = self._edge_slots < n_edges[..., None]
        emax = self.max_edges
        edge_index = np.zeros((b, n, 2, emax), dtype=np.int64)
        edge_attr = np.zeros((b, n, emax, 1), dtype=np.float32)
        # Where each edge goes: graph r's j-th edge to slot j of row r. The same slots as a
        # boolean assignment with ``slot``, which would walk all N x Emax slots of every graph
        # (80,400 per graph at 200 agents) to write the few dozen edges. ``hit`` is sorted, so
        # each graph's edges are a run of it, starting at first_edge[r].
        graph = hit // (mu * mu)
        per_graph = n_edges.reshape(-1)
        first_edge = np.cumsum(per_graph) - per_graph
        j = np.arange(hit.size, dtype=np.int64) - first_edge[graph]
        place = graph * emax + j
        # edge_index rows: graph r's senders start at 2 r Emax, its receivers Emax later.
        at_sender = place + graph * emax
        flat_index = edge_index.reshape(-1)
        flat_index[at_sender] = pair % mu  # the sender's local index a
        flat_index[at_sender + emax] = receiver_local
        edge_attr.reshape(-1)[place] = d_ab.take(hit)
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


def add_noise(
    batch: ObservationBatch, std: tuple[float, float, float, float], rngs
) -> None:
    """Gaussian sensor noise added in place to ``batch`` (B envs, leading env axis).

    ``std``: the standard deviations of (ego position, ego velocity, relative position,
    relative velocity) (``observation.noise``); ``rngs``: one ``numpy.random.Generator`` per
    env of the batch, in order. Env k's draws all come from ``rngs[k]``, part by part in that
    order, each a fixed-shape ``normal`` draw ((N, 2) for the ego parts, (N, M - 1, 2) for
    the node parts, padding rows included, so the number of draws does not depend on how many
    entities are in range), and a part whose std is 0 draws nothing. Padding rows and node 0
    (the ego itself) stay 0; every other array (rel_goal, eta, types, edges, masks) is
    unchanged.
    """
    s_pos, s_vel, s_rpos, s_rvel = std
    for j, rng in enumerate(rngs):
        ego = batch.ego[j]
        n = ego.shape[0]
        if s_pos:
            ego[:, 0:2] += rng.normal(0.0, s_pos, (n, 2))
        if s_vel:
            ego[:, 2:4] += rng.normal(0.0, s_vel, (n, 2))
        if s_rpos or s_rvel:
            nodes = batch.nodes[j]
            real = batch.node_mask[j][:, 1:, None].astype(np.float64)
            shape = (n, nodes.shape[1] - 1, 2)
            if s_rpos:
                nodes[:, 1:, 0:2] += rng.normal(0.0, s_rpos, shape) * real
            if s_rvel:
                nodes[:, 1:, 2:4] += rng.normal(0.0, s_rvel, shape) * real

"""Observations against a deliberately simple reference implementation of the spec.

The reference below loops over agents and entities in plain Python (``math``, lists, sorting
tuples) and shares no code with ``pymunk_fair.observation``, so the vectorised builder and the
env can be optimised freely while this file pins down what they must produce:

* entities in order agents (N), goal nodes (goals, or a formation's landmarks), obstacles,
  walls; targets are the goals (or a formation's expected positions);
* eta_j = clip(1 - min_i |p_i - target_j|, 0, 1), and 1 while a finished agent holds j;
* ego goal slots: targets by ascending distance (ties by index); when no unoccupied target lies
  strictly within the sensing radius R, slot 1 is the nearest unoccupied target anywhere; a
  finished agent's slot 1 is its held target; missing slots are rel 0 and eta 1;
* graph of agent i: node 0 is the ego, then every other entity closer than R (walls: distance
  to the closest point of the centre line, which is also the wall's position), sorted by
  distance (ties by entity index); edges a -> b with b an agent node, a != b and
  distance(b, a) < R, in row-major (a, b) order of local node index.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pymunk_fair.env import parallel_env
from pymunk_fair.observation import GraphSizes, ObservationBatch, ObservationBuilder

ATOL = 1e-6  # float32 features: the reference computes in float64, then rounds once


# ------------------------------------------------------------------------------ reference
def _dist(p: tuple[float, float], q: tuple[float, float]) -> float:
    dx = p[0] - q[0]
    dy = p[1] - q[1]
    return math.sqrt(dx * dx + dy * dy)


def _closest_on_segment(
    p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]
) -> tuple[float, float]:
    sx, sy = b[0] - a[0], b[1] - a[1]
    length_sq = sx * sx + sy * sy
    t = 0.0 if length_sq == 0 else ((p[0] - a[0]) * sx + (p[1] - a[1]) * sy) / length_sq
    t = min(max(t, 0.0), 1.0)
    return (a[0] + t * sx, a[1] + t * sy)


def _pts(array: np.ndarray) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in np.asarray(array, dtype=np.float64).reshape(-1, 2)]


def reference_observations(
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
    first_goal: str = "nearest_free",
    formation_target: str = "nearest_free",
) -> dict[str, np.ndarray]:
    """Every agent's observation, one agent at a time, straight from the spec.
    ``formation_target: assigned``: slot 1 is the agent's target in a min-sum matching of the
    active agents to the free targets (a finished agent's is the one it holds)."""
    pos, vel, tgt = _pts(agent_pos), _pts(agent_vel), _pts(targets)
    gnodes, opos, ovel = _pts(goal_nodes), _pts(obstacle_pos), _pts(obstacle_vel)
    ws, we = _pts(wall_starts), _pts(wall_ends)
    held_l = [int(h) for h in held]
    n, g, k, r = len(pos), len(tgt), ego_goals, sensing_radius
    n_ent = n + len(gnodes) + len(opos) + len(ws)
    max_edges = n * (n_ent - 1)

    occupied = [False] * g
    for h in held_l:
        if h >= 0:
            occupied[h] = True
    eta = []
    for j in range(g):
        if occupied[j]:
            eta.append(1.0)
        else:
            d_min = min(_dist(p, tgt[j]) for p in pos)
            eta.append(min(max(1.0 - d_min, 0.0), 1.0))

    assigned = list(held_l)
    if formation_target == "assigned":
        from scipy.optimize import linear_sum_assignment

        active = [i for i in range(n) if held_l[i] < 0]
        free_targets = [j for j in range(g) if not occupied[j]]
        cost = np.array([[_dist(pos[i], tgt[j]) for j in free_targets] for i in active])
        if active:
            for a, c in zip(*linear_sum_assignment(cost), strict=True):
                assigned[active[a]] = free_targets[c]

    # Ego goal slots.
    slots: list[list[int]] = []
    for i in range(n):
        if formation_target == "assigned":
            by_dist = sorted(range(g), key=lambda j: (_dist(pos[i], tgt[j]), j))
            rest = [j for j in by_dist if j != assigned[i]]
            slots.append(([assigned[i]] + rest)[:k] + [-1] * max(0, k - g))
            continue
        by_dist = sorted(range(g), key=lambda j: (_dist(pos[i], tgt[j]), j))
        free = [j for j in by_dist if not occupied[j]]
        first: list[int] = []
        if held_l[i] >= 0:
            first.append(held_l[i])
        if free and (first_goal == "nearest_free" or not any(_dist(pos[i], tgt[j]) < r for j in free)):
            first.append(free[0])  # the request: nearest unoccupied target anywhere
        rest = [j for j in by_dist if j not in first]
        slots.append((first + rest)[:k] + [-1] * max(0, k - g))

    ego = np.zeros((n, 4 + 3 * k))
    agent_goal, agent_goal_eta = [], []
    for i in range(n):
        ego[i, 0:4] = [pos[i][0], pos[i][1], vel[i][0], vel[i][1]]
        for s, j in enumerate(slots[i]):
            if j >= 0:
                ego[i, 4 + 3 * s: 7 + 3 * s] = [tgt[j][0] - pos[i][0], tgt[j][1] - pos[i][1], eta[j]]
            else:
                ego[i, 4 + 3 * s: 7 + 3 * s] = [0.0, 0.0, 1.0]
        j = slots[i][0]
        agent_goal.append(tgt[j] if j >= 0 else pos[i])
        agent_goal_eta.append(eta[j] if j >= 0 else 1.0)

    def entity(i: int, e: int, viewer: int) -> tuple:
        """(distance from agent `viewer`, position, velocity, goal, eta, type) of entity e."""
        p = pos[viewer]
        if e < n:
            return _dist(p, pos[e]), pos[e], vel[e], agent_goal[e], agent_goal_eta[e], 0
        e -= n
        if e < len(gnodes):
            q = gnodes[e]
            node_eta = eta[e] if goal_nodes_are_targets else 0.0
            return _dist(p, q), q, (0.0, 0.0), q, node_eta, 1
        e -= len(gnodes)
        if e < len(opos):
            q = opos[e]
            return _dist(p, q), q, ovel[e], q, 0.0, 2
        e -= len(opos)
        q = _closest_on_segment(p, ws[e], we[e])
        return _dist(p, q), q, (0.0, 0.0), q, 0.0, 3

    nodes = np.zeros((n, n_ent, 11))
    node_mask = np.zeros((n, n_ent), dtype=np.int8)
    node_entity = np.full((n, n_ent), -1, dtype=np.int64)
    edge_index = np.zeros((n, 2, max_edges), dtype=np.int64)
    edge_attr = np.zeros((n, max_edges, 1))
    edge_mask = np.zeros((n, max_edges), dtype=np.int8)
    for i in range(n):
        near = []
        for e in range(n_ent):
            if e == i:
                continue
            d = entity(i, e, i)[0]
            if d < r:
                near.append((d, e))
        members = [i] + [e for _, e in sorted(near)]
        for local, e in enumerate(members):
            _, q, v, goal, node_eta, kind = entity(i, e, i)
            one_hot = [0.0] * 4
            one_hot[kind] = 1.0
            nodes[i, local] = [
                q[0] - pos[i][0], q[1] - pos[i][1],
                v[0] - vel[i][0], v[1] - vel[i][1],
                goal[0] - pos[i][0], goal[1] - pos[i][1],
                node_eta, *one_hot,
            ]
            node_mask[i, local] = 1
            node_entity[i, local] = e
        count = 0
        for a, ea in enumerate(members):
            for b, eb in enumerate(members):
                if a == b or eb >= n:
                    continue
                d = entity(i, ea, eb)[0]  # distance from the receiving agent b to sender a
                if d < r:
                    edge_index[i, :, count] = [a, b]
                    edge_attr[i, count, 0] = d
                    edge_mask[i, count] = 1
                    count += 1
    return {
        "ego": ego.astype(np.float32),
        "nodes": nodes.astype(np.float32),
        "node_mask": node_mask,
        "edge_index": edge_index,
        "edge_attr": edge_attr.astype(np.float32),
        "edge_mask": edge_mask,
        "node_entity": node_entity,
        "goal_slots": np.array(slots, dtype=np.int64).reshape(n, k),
        "eta": np.array(eta, dtype=np.float64),
    }


# ------------------------------------------------------------------------------ comparison
GRAPH_KEYS = ("ego", "nodes", "node_mask", "edge_index", "edge_attr", "edge_mask")


def _assert_same(got: np.ndarray, want: np.ndarray, what: str) -> None:
    got = np.asarray(got)
    assert got.shape == want.shape, f"{what}: shape {got.shape} != {want.shape}"
    assert got.dtype == want.dtype, f"{what}: dtype {got.dtype} != {want.dtype}"
    if want.dtype.kind == "f":
        np.testing.assert_allclose(got, want, rtol=0, atol=ATOL, err_msg=what)
    else:
        np.testing.assert_array_equal(got, want, err_msg=what)


def _assert_batch(batch, ref: dict[str, np.ndarray], what: str) -> None:
    for key in (*GRAPH_KEYS, "node_entity", "goal_slots", "eta"):
        _assert_same(getattr(batch, key), ref[key], f"{what}: {key}")


def _env_reference(env) -> dict[str, np.ndarray]:
    w = env.world
    sc = env.scenario
    return reference_observations(
        w.agent_pos, w.agent_vel, env.held, env.targets,
        env.landmarks if env.is_formation else env.targets, not env.is_formation,
        w.obstacle_pos, w.obstacle_vel, w.wall_starts, w.wall_ends,
        sc.observation.sensing_radius, sc.observation.ego_goals, sc.observation.first_goal,
        sc.observation.formation_target,
    )


def _assert_padding_zero(batch, what: str) -> None:
    """Masks are prefixes and everything past them is exactly zero (said outright, although
    the comparison with the reference already implies it)."""
    for i in range(batch.ego.shape[0]):
        k = int(batch.node_mask[i].sum())
        assert batch.node_mask[i, :k].all(), f"{what}: node mask of agent {i} is not a prefix"
        assert not batch.nodes[i, k:].any(), f"{what}: padded nodes of agent {i} not zero"
        assert (batch.node_entity[i, k:] == -1).all(), f"{what}: padded node entities"
        k = int(batch.edge_mask[i].sum())
        assert batch.edge_mask[i, :k].all(), f"{what}: edge mask of agent {i} is not a prefix"
        assert not batch.edge_index[i, :, k:].any(), f"{what}: padded edges of agent {i}"
        assert not batch.edge_attr[i, k:].any(), f"{what}: padded edge attrs of agent {i}"


def _assert_env_obs(env, obs: dict, what: str) -> None:
    ref = _env_reference(env)
    _assert_batch(env.obs_batch, ref, what)
    _assert_padding_zero(env.obs_batch, what)
    flat = env.scenario.observation.mode == "flat"
    for name, o in obs.items():
        i = env.agent_name_mapping[name]
        if flat:
            want = np.concatenate(
                [ref["ego"][i], ref["nodes"][i, 1:].reshape(-1),
                 ref["node_mask"][i, 1:].astype(np.float32)]
            )
            _assert_same(o, want, f"{what}: {name} flat")
            continue
        for key in GRAPH_KEYS:
            _assert_same(o[key], ref[key][i], f"{what}: {name}.{key}")
        if "action_mask" in o:
            mask = np.array([1, 0, 0, 0, 0] if env.finished[i] else [1] * 5, dtype=np.int8)
            _assert_same(o["action_mask"], mask, f"{what}: {name}.action_mask")


def _policy_actions(env, rng: np.random.Generator) -> dict:
    """Mostly head for the ego's first goal slot (so agents finish), sometimes act at random."""
    actions = {}
    for name in env.agents:
        i = env.agent_name_mapping[name]
        if env.finished[i]:
            actions[name] = np.zeros(2, np.float32) if env.continuous else 0
            continue
        rel = env.obs_batch.ego[i, 4:6].astype(np.float64)
        if env.continuous:
            a = rel / max(np.abs(rel).max(), 1e-9) if rng.random() < 0.8 else rng.uniform(-1, 1, 2)
            actions[name] = np.clip(a, -1, 1).astype(np.float32)
        elif rng.random() < 0.25:
            actions[name] = int(rng.integers(5))
        else:
            # Brake when fast along the axis, so an agent can settle onto a goal.
            vel = env.world.agent_vel[i]
            axis = int(np.argmax(np.abs(rel)))
            want = rel[axis] - 0.15 * vel[axis]
            actions[name] = (1 if want > 0 else 2) if axis == 0 else (3 if want > 0 else 4)
    return actions


ENV_CASES = [
    ("nav3", {}),
    ("nav10", {}),
    ("nav5-walls", {}),
    ("formation-circle", {}),
    ("formation-line", {}),
    ("nav10-walls", {"episode__finish_on": "any_free_goal"}),
    ("nav5", {"world__bounds": "walls", "observation__sensing_radius": 0.6}),
    ("nav3", {"goals__count": 5, "observation__ego_goals": 3}),
    ("nav3", {"observation__mode": "flat"}),
    ("nav3", {"agents__action": "continuous", "obstacles__motion__kind": "circular"}),
    ("nav3", {"observation__ego_goals": 4}),  # more slots than targets
    ("nav10", {"observation__first_goal": "nearest_free"}),
    ("formation-circle", {"observation__first_goal": "nearest_free"}),
    ("nav5-walls", {"obstacles__motion__kind": "linear", "obstacles__motion__velocity": [0.4, 0.1]}),
    ("formation-arrow", {}),
    ("formation-infinity", {"agents__count": 5}),
    # The bundled formations observe the assigned target; the nearest free one too.
    ("formation-circle", {"observation__formation_target": "nearest_free"}),
    ("formation-line", {"observation__formation_target": "nearest_free"}),
    ("formation-circle", {"observation__formation_target": "nearest_free",
                          "episode__finish_on": "any_free_goal", "agents__count": 6}),
]


@pytest.mark.parametrize(("scenario", "overrides"), ENV_CASES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_env_observations_match_reference(scenario: str, overrides: dict, seed: int) -> None:
    env = parallel_env(scenario, **overrides)
    rng = np.random.default_rng(1000 + seed)
    obs, _ = env.reset(seed=seed)
    _assert_env_obs(env, obs, f"{scenario} seed {seed} reset")
    saw_finished = False
    episode = 0
    for step in range(60):
        if not env.agents:
            episode += 1
            obs, _ = env.reset(seed=seed + 100 * episode)
            _assert_env_obs(env, obs, f"{scenario} seed {seed} reset {episode}")
            continue
        obs, _, _, _, infos = env.step(_policy_actions(env, rng))
        saw_finished |= any(info["finished"] for info in infos.values())
        _assert_env_obs(env, obs, f"{scenario} seed {seed} step {step}")
    if not env.is_formation or scenario == "formation-line":
        # The point of driving agents: graphs and slots with finished agents are checked too.
        assert saw_finished, "no agent finished: the states never exercised death masking"


def test_env_reaches_states_with_finished_agents() -> None:
    """Keep stepping until some agents are finished and others are not, then compare."""
    env = parallel_env("nav10")
    rng = np.random.default_rng(7)
    env.reset(seed=7)
    mixed = 0
    for _ in range(200):
        if not env.agents:
            env.reset(seed=int(rng.integers(1 << 30)))
            continue
        obs, _, _, _, infos = env.step(_policy_actions(env, rng))
        done = [info["finished"] for info in infos.values()]
        if any(done) and not all(done):
            mixed += 1
            _assert_env_obs(env, obs, "nav10 mixed")
    assert mixed > 5


# ------------------------------------------------------------------------------ direct states
def _random_state(rng: np.random.Generator, n: int, g: int, landmarks: int | None, o: int, w: int,
                  k: int, radius: float) -> dict:
    agent_pos = rng.uniform(-1.2, 1.2, (n, 2))
    targets = rng.uniform(-1.0, 1.0, (g, 2))
    held = np.full(n, -1, dtype=np.int64)
    n_done = int(rng.integers(0, min(n, g) + 1))
    done = rng.choice(n, n_done, replace=False)
    held[done] = rng.choice(g, n_done, replace=False)
    # A finished agent sits on (near) its target, as in the env.
    agent_pos[done] = targets[held[done]] + rng.uniform(-0.04, 0.04, (n_done, 2))
    agent_vel = rng.uniform(-2, 2, (n, 2))
    agent_vel[done] = 0.0
    starts = rng.uniform(-1, 1, (w, 2))
    ends = starts + rng.uniform(-0.8, 0.8, (w, 2))
    goal_nodes = targets if landmarks is None else rng.uniform(-1, 1, (landmarks, 2))
    return dict(
        agent_pos=agent_pos, agent_vel=agent_vel, held=held, targets=targets,
        goal_nodes=goal_nodes, goal_nodes_are_targets=landmarks is None,
        obstacle_pos=rng.uniform(-1, 1, (o, 2)), obstacle_vel=rng.uniform(-0.5, 0.5, (o, 2)),
        wall_starts=starts, wall_ends=ends, sensing_radius=radius, ego_goals=k,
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
    """One env's observations of one state, through the env's own :class:`ObservationBuilder`
    (B = 1): reset the env's entities, compute the distances, build. ``targets`` (G, 2) are
    what agents cover; ``goal_nodes`` (G', 2) the goal-type nodes (a formation's landmarks,
    where ``goal_nodes_are_targets`` is False)."""
    targets = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
    builder = ObservationBuilder(sizes, sensing_radius, ego_goals, first_goal,
                                 n_targets=len(targets),
                                 goal_nodes_are_targets=goal_nodes_are_targets)
    builder.reset_env(
        0,
        targets=targets,
        goal_nodes=goal_nodes,
        obstacle_pos=np.asarray(obstacle_pos, dtype=np.float64).reshape(-1, 2),
        obstacle_vel=np.asarray(obstacle_vel, dtype=np.float64).reshape(-1, 2),
        wall_starts=wall_starts,
        wall_ends=wall_ends,
    )
    agent_pos = np.asarray(agent_pos, dtype=np.float64).reshape(1, -1, 2)
    builder.update(agent_pos)
    agent_vel = np.asarray(agent_vel, dtype=np.float64).reshape(1, -1, 2)
    return builder.build(agent_pos, agent_vel, np.asarray(held).reshape(1, -1)).row(0)


def _check_direct(state: dict, what: str) -> None:
    sizes = GraphSizes(
        len(state["agent_pos"]), len(state["goal_nodes"]), len(state["obstacle_pos"]),
        len(state["wall_starts"]),
    )
    batch = build_observations(**state, sizes=sizes)
    _assert_batch(batch, reference_observations(**state), what)
    _assert_padding_zero(batch, what)


@pytest.mark.parametrize(
    ("n", "g", "landmarks", "o", "w", "k", "radius"),
    [
        (3, 3, None, 3, 0, 2, 1.0),
        (10, 10, None, 3, 2, 2, 1.0),
        (5, 7, None, 0, 4, 3, 0.7),
        (3, 3, 1, 0, 0, 2, 1.0),  # formation: one landmark
        (5, 5, 2, 2, 1, 2, 1.0),  # formation: two landmarks
        (4, 1, None, 1, 1, 2, 1.0),  # fewer targets than slots
        (1, 2, None, 2, 2, 2, 1.0),  # a single agent
        (6, 6, None, 2, 3, 2, 0.3),  # small radius: many requests, sparse graphs
        (8, 8, None, 4, 2, 8, 2.5),  # everything in range
    ],
)
@pytest.mark.parametrize("first_goal", ["nearest", "nearest_free"])
def test_build_observations_matches_reference(n, g, landmarks, o, w, k, radius, first_goal) -> None:
    rng = np.random.default_rng(n * 1000 + g * 100 + o * 10 + w)
    for trial in range(25):
        state = _random_state(rng, n, g, landmarks, o, w, k, radius)
        state["first_goal"] = first_goal
        _check_direct(state, f"trial {trial}")


def test_ties_broken_by_index() -> None:
    """Exactly representable grid positions make equal distances: ties go by entity index."""
    agent_pos = np.array([[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0], [0.0, 0.5]])
    targets = np.array([[0.0, -0.5], [0.25, 0.0], [-0.25, 0.0], [0.0, 0.25]])
    state = dict(
        agent_pos=agent_pos, agent_vel=np.array([[0.5, 0.0], [0.0, 0.0], [0.25, 0.25], [0.0, -1.0]]),
        held=np.full(4, -1, dtype=np.int64), targets=targets, goal_nodes=targets,
        goal_nodes_are_targets=True,
        obstacle_pos=np.array([[0.0, -0.25], [0.5, 0.5]]), obstacle_vel=np.zeros((2, 2)),
        wall_starts=np.array([[-1.0, 0.75]]), wall_ends=np.array([[1.0, 0.75]]),
        sensing_radius=0.75, ego_goals=3,
    )
    _check_direct(state, "ties")
    state["held"] = np.array([-1, 1, -1, -1], dtype=np.int64)
    _check_direct(state, "ties with a holder")


def test_request_slot_when_no_free_target_in_range() -> None:
    """All free targets beyond R: slot 1 is the nearest free one, even behind an occupied one."""
    state = dict(
        agent_pos=np.array([[0.0, 0.0], [0.3, 0.0]]), agent_vel=np.zeros((2, 2)),
        held=np.array([-1, 0], dtype=np.int64),
        targets=np.array([[0.3, 0.0], [1.5, 0.0], [-1.2, 0.0]]),
        goal_nodes=np.array([[0.3, 0.0], [1.5, 0.0], [-1.2, 0.0]]), goal_nodes_are_targets=True,
        obstacle_pos=np.zeros((0, 2)), obstacle_vel=np.zeros((0, 2)),
        wall_starts=np.zeros((0, 2)), wall_ends=np.zeros((0, 2)),
        sensing_radius=1.0, ego_goals=2,
    )
    ref = reference_observations(**state)
    assert ref["goal_slots"][0].tolist() == [2, 0]  # request first, then by distance
    assert ref["goal_slots"][1].tolist() == [0, 1]  # the holder: its target, then the request
    _check_direct(state, "request")


def test_nearest_free_first_slot_skips_a_held_nearest_goal() -> None:
    """A free goal in range but a held one nearer: "nearest" shows the held one first,
    "nearest_free" the free one (and the holder still sees its own goal first)."""
    targets = np.array([[0.2, 0.0], [0.6, 0.0], [-0.9, 0.0]])
    state = dict(
        agent_pos=np.array([[0.0, 0.0], [0.2, 0.01]]), agent_vel=np.zeros((2, 2)),
        held=np.array([-1, 0], dtype=np.int64), targets=targets, goal_nodes=targets,
        goal_nodes_are_targets=True,
        obstacle_pos=np.zeros((0, 2)), obstacle_vel=np.zeros((0, 2)),
        wall_starts=np.zeros((0, 2)), wall_ends=np.zeros((0, 2)),
        sensing_radius=1.0, ego_goals=2, first_goal="nearest",
    )
    assert reference_observations(**state)["goal_slots"][0].tolist() == [0, 1]
    _check_direct(state, "nearest")
    state["first_goal"] = "nearest_free"
    ref = reference_observations(**state)
    assert ref["goal_slots"][0].tolist() == [1, 0]
    assert ref["goal_slots"][1].tolist() == [0, 1]
    _check_direct(state, "nearest_free")

"""Heterogeneous agents (``agents.groups``): validation, physics per group, observed parameters,
effort metrics, the proportional rule for other agent counts, and the switch off = today."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
from loop_vector_env import LoopVectorEnv
from test_batched import _actions, _assert_same_run
from test_communication import _run as _comm_run

import pymunk_fair
from pymunk_fair.env import INFO_KEYS
from pymunk_fair.observation import (
    AGENT_FEATURE_FIELDS,
    AGENT_FEATURE_SCALE,
    NODE_DIM,
    agent_features,
    ego_size,
    node_size,
)
from pymunk_fair.scenario import (
    Scenario,
    ScenarioError,
    load_scenario,
    scale_group_counts,
    scenario_from_data,
)
from pymunk_fair.vector import make_vector_env

DOCS = Path(__file__).resolve().parents[1] / "docs"
MODELS = Path(__file__).resolve().parents[1] / "models"

FAST = {"name": "fast", "count": 2, "radius": 0.04, "mass": 0.5, "max_speed": 2.4,
        "max_force": 3.0}
SLOW = {"name": "slow", "count": 1, "radius": 0.07, "mass": 2.0, "max_speed": 1.5,
        "max_force": 7.5}


def _hetero(**agents) -> Scenario:
    """nav3's defaults with two groups (2 fast, 1 slow) and no obstacles in the way."""
    block = {"min_spacing": 0.15, "groups": [FAST, SLOW], **agents}
    return scenario_from_data({"agents": block, "obstacles": {"count": 0}})


def _open(groups: list[dict], points: list[list[float]], **extra) -> Scenario:
    """Agents at fixed points far apart, no obstacles, goals far away: free flight."""
    n = len(points)
    return scenario_from_data({
        "agents": {"count": n, "points": points, "min_spacing": 0.2, "groups": groups},
        "goals": {"count": n, "points": [[0.9, 0.9 - 0.3 * i] for i in range(n)]},
        "obstacles": {"count": 0},
        "episode": {"length": 40, "remove_finished": False},
        **extra,
    })


def _error(**agents) -> str:
    with pytest.raises(ScenarioError) as info:
        _hetero(**agents)
    return str(info.value)


# ---------------------------------------------------------------------------------------------
# Schema


def test_groups_resolve_in_order_and_count_defaults_to_their_sum():
    sc = _hetero()
    assert sc.n_agents == 3 and sc.agents.count == 3
    kinds = sc.agent_kinds
    assert [k.count for k in kinds] == [2, 1]
    assert kinds[0] == (2, 0.04, 0.5, 2.4, 3.0) and kinds[1] == (1, 0.07, 2.0, 1.5, 7.5)
    assert sc.largest_agent_radius == 0.07
    # A left-out parameter is the one of every agent without groups (force: per unit mass).
    plain = _hetero(groups=[{"count": 1}, {"count": 2, "mass": 3.0}])
    assert plain.agent_kinds[0] == (1, 0.05, 1.0, 2.0, 5.0)
    assert plain.agent_kinds[1] == (2, 0.05, 3.0, 2.0, 15.0)
    # The dump carries the count: checkpoints and overrides round trip.
    for mode in ("python", "json"):
        assert Scenario.model_validate(sc.model_dump(mode=mode)) == sc


@pytest.mark.parametrize(
    "agents, fragment",
    [
        ({"count": 4}, "agents.count: 4 does not match the 3 agents of agents.groups (2 + 1)"),
        ({"groups": [{**FAST, "count": True}, SLOW]},
         "agents.groups.0.count: Input should be a valid integer"),
        ({"groups": [{**FAST, "mass": True}, SLOW]},
         "agents.groups.0.mass: Input should be a valid number"),
        ({"groups": [FAST, {**SLOW, "max_speed": "fast"}]},
         "agents.groups.1.max_speed: Input should be a valid number"),
        ({"groups": [FAST, {**SLOW, "mass": -1.0}]},
         "agents.groups.1.mass: Input should be greater than or equal to 0.001"),
        ({"groups": [FAST, {**SLOW, "count": 0}]},
         "agents.groups.1.count: Input should be greater than or equal to 1"),
        ({"groups": [FAST, {**SLOW, "max_force": float("nan")}]},
         "agents.groups.1.max_force: Input should be a finite number"),
        ({"groups": [FAST, {**SLOW, "speed": 1.0}]},
         "agents.groups.1.speed: unknown key (expected one of: name, count, radius, mass, "
         "max_speed, max_force)"),
        ({"groups": []}, "agents.groups: List should have at least 1 item"),
        ({"groups": [{**FAST, "count": 150}, {**SLOW, "count": 150}]},
         "agents.count: 300 is more than the limit of 200"),
        ({"count": 3, "groups": [{**FAST, "count": 150}, {**SLOW, "count": 150}]},
         "agents.groups: 300 agents in 2 groups, more than the limit of 200"),
        ({"groups": [FAST, {**SLOW, "radius": 0.1}]},
         "agents.min_spacing: 0.15 is less than 2 x the largest group radius = 0.2"),
        ({"groups": [FAST, {**SLOW, "radius": 0.6}]}, "agents.groups.1.radius: 0.6 is more"),
    ],
)
def test_bad_groups_are_one_line_naming_the_field(agents, fragment):
    message = _error(**agents)
    assert "\n" not in message
    assert fragment in message, message


def test_tunnelling_is_checked_per_group_with_its_own_radius():
    # Fast enough only for the small group to pass through an obstacle in one substep.
    # 0.0695 per substep at 4 substeps: over 3/4 of 0.02 + 0.05, under 3/4 of 0.05 + 0.05.
    fast = {"count": 2, "radius": 0.02, "mass": 1.0, "max_speed": 2.6, "max_force": 6.5}
    with pytest.raises(ScenarioError, match=r"world.substeps: .*agents.groups.0.radius 0.02"):
        scenario_from_data({"agents": {"min_spacing": 0.15, "groups": [fast, SLOW]}})
    # The same group with nav3's radius fits.
    scenario_from_data({"agents": {"min_spacing": 0.15,
                                   "groups": [{**fast, "radius": 0.05}, SLOW]}})


def test_bundled_nav3_hetero_is_nav3_with_two_kinds():
    sc = load_scenario("nav3-hetero")
    assert "nav3-hetero" in pymunk_fair.bundled_scenarios()
    nav3 = load_scenario("nav3")
    assert [(k.count, k.mass > 1.0, k.max_speed > 2.0) for k in sc.agent_kinds] == [
        (2, False, True), (1, True, False)]
    assert sc.reward == nav3.reward and sc.episode == nav3.episode
    assert sc.world == nav3.world and sc.observation == nav3.observation
    assert sc.n_goals == nav3.n_goals and sc.n_obstacles == nav3.n_obstacles
    # Each kind's terminal speed under a held action is its max_speed.
    for k in sc.agent_kinds:
        terminal = k.max_force / k.mass * sc.world.dt / sc.world.damping
        assert terminal == pytest.approx(k.max_speed)


# ---------------------------------------------------------------------------------------------
# Other agent counts: the proportional rule


@pytest.mark.parametrize(
    "counts, total, expected",
    [
        ([2, 1], 3, [2, 1]),
        ([2, 1], 5, [3, 2]),    # quotas 3.33, 1.67: the leftover to the larger fraction
        ([2, 1], 7, [5, 2]),    # quotas 4.67, 2.33
        ([2, 1], 10, [7, 3]),   # quotas 6.67, 3.33
        ([2, 1], 2, [1, 1]),
        ([1, 1], 3, [2, 1]),    # equal fractions: the earlier group
        ([1, 1, 1], 4, [2, 1, 1]),
        ([10, 1, 1], 3, [1, 1, 1]),  # quotas 2.5, 0.25, 0.25: each group keeps one
        ([10, 1, 1], 2, [1, 1, 0]),  # fewer agents than groups: the later ones go empty
        ([2, 1], 1, [1, 0]),
    ],
)
def test_scale_group_counts(counts, total, expected):
    assert scale_group_counts(counts, total) == expected


def test_scaling_keeps_the_sum_one_each_and_the_proportions():
    rng = np.random.default_rng(0)
    for _ in range(300):
        counts = rng.integers(1, 12, rng.integers(1, 5)).tolist()
        total = int(rng.integers(len(counts), 60))
        out = scale_group_counts(counts, total)
        assert sum(out) == total and min(out) >= 1
        assert scale_group_counts(counts, total) == out  # deterministic
        assert scale_group_counts(counts, sum(counts)) == counts
        quota = np.array(counts) * total / sum(counts)
        # Largest remainder puts each group less than one agent from its quota; only groups
        # with a quota under 1 can need one more, each taken from a largest group.
        needy = int((quota < 1).sum())
        assert np.abs(np.array(out) - quota).max() < 1 + needy
        if needy == 0:
            assert np.abs(np.array(out) - quota).max() < 1


def test_eval_with_m_agents_scales_the_groups():
    from agents.evaluate import eval_scenario

    sc = load_scenario("nav3-hetero")
    for m, expected in [(3, [2, 1]), (5, [3, 2]), (10, [7, 3])]:
        ev = eval_scenario(sc, m)
        assert ev.n_agents == m and ev.n_goals == m
        assert [g.count for g in ev.agents.groups] == expected
        assert [k[1:] for k in ev.agent_kinds] == [k[1:] for k in sc.agent_kinds]
    one = eval_scenario(sc, 1)
    assert [g.name for g in one.agents.groups] == ["fast-light"] and one.n_agents == 1


# ---------------------------------------------------------------------------------------------
# Off: today's env, bit for bit

_TODAY_KEYS = ("finished", "assigned_goal", "held_goal", "path_length", "arrival_step",
               "collisions", "episode_step", "fairness", "success_rate", "time_fraction",
               "total_distance", "collisions_total", "jain_index", "gini", "path_length_max",
               "path_length_min")


def _feed(h, value) -> None:
    if isinstance(value, dict):
        for k in sorted(value):
            if isinstance(value[k], dict) or k.startswith("agent_") or k in _TODAY_KEYS:
                h.update(str(k).encode())
                _feed(h, value[k])
    elif isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode())
        h.update(value.tobytes())
    elif isinstance(value, (list, tuple)):
        for x in value:
            _feed(h, x)
    else:
        h.update(repr(value).encode())


def _today_digest(name: str, steps: int = 120, seed: int = 3) -> str:
    """Observations, rewards, ends, the infos' keys of before agent groups, state() and the
    generator's state after ``steps`` random steps."""
    env = pymunk_fair.parallel_env(name)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    _feed(h, env.reset(seed=seed))
    for _ in range(steps):
        if not env.agents:
            _feed(h, env.reset())
            continue
        for part in env.step({a: int(rng.integers(5)) for a in env.agents}):
            _feed(h, part)
        _feed(h, env.state())
    _feed(h, env._rng.bit_generator.state["state"])
    return h.hexdigest()[:16]


# Computed by this very function at the commit before agent groups (0fadd4f).
TODAY = {"nav3": "42ad43d69902d4e1", "nav3-walls": "58a7127a403d3844",
         "formation-line": "95d9798b556cef6c"}


@pytest.mark.parametrize("name", sorted(TODAY))
def test_without_groups_the_env_is_todays_bit_for_bit(name):
    assert _today_digest(name) == TODAY[name]


def test_without_groups_the_layout_is_todays():
    env = pymunk_fair.parallel_env("nav3")
    space = env.observation_space("agent_0")
    assert space["nodes"].shape[1] == NODE_DIM == node_size() == 11
    assert space["ego"].shape == (ego_size(2),) == (10,)
    assert env.scenario.agents.groups is None
    assert set(INFO_KEYS) >= {"fairness_time", "fairness_energy", "energy_total"}


# ---------------------------------------------------------------------------------------------
# Physics per group


def _run_open(sc: Scenario, actions: list[int], steps: int):
    """Velocities (steps, N, 2) and the env after holding ``actions`` for ``steps`` steps."""
    env = pymunk_fair.parallel_env(sc)
    env.reset(seed=0)
    vel = []
    for _ in range(steps):
        env.step({a: actions[i] for i, a in enumerate(env.possible_agents)})
        vel.append(env.world.agent_vel.copy())
    return np.array(vel), env


def test_each_group_keeps_its_own_max_speed():
    # Forces far above what the clamps allow: every group runs at its clamp.
    groups = [{"count": 1, "max_speed": 1.0, "max_force": 50.0},
              {"count": 1, "max_speed": 1.8, "max_force": 50.0},
              {"count": 1, "max_speed": 0.6, "mass": 3.0, "max_force": 150.0}]
    sc = _open(groups, [[-0.8, 0.6], [-0.8, 0.0], [-0.8, -0.6]],
               world={"substeps": 16})
    vel, _ = _run_open(sc, [1, 1, 1], 8)
    speed = np.linalg.norm(vel, axis=2)
    limit = np.array([1.0, 1.8, 0.6])
    assert (speed <= limit * (1 + 1e-12)).all()
    np.testing.assert_allclose(speed[-1], limit, rtol=1e-9)  # and each reaches its own


def test_heavier_agent_accelerates_less_under_the_same_force():
    groups = [{"count": 1, "mass": 1.0, "max_force": 2.0},
              {"count": 1, "mass": 4.0, "max_force": 2.0}]
    sc = _open(groups, [[-0.8, 0.5], [-0.8, -0.5]])
    vel, _ = _run_open(sc, [1, 1], 1)
    light, heavy = vel[0, 0, 0], vel[0, 1, 0]
    assert light > heavy > 0
    assert light / heavy == pytest.approx(4.0, rel=1e-9)  # dv = F / m dt
    assert light == pytest.approx(2.0 / 1.0 * sc.world.dt, rel=1e-9)


def test_energy_of_zero_action_is_zero_and_of_a_move_is_force_times_time():
    sc = _open([FAST, SLOW], [[-0.8, 0.5], [-0.8, 0.0], [-0.8, -0.5]])
    _, env = _run_open(sc, [0, 0, 0], 5)
    m = env.episode_metrics()
    assert m["energy_total"] == 0.0 and m["fairness_energy"] == 0.0
    _, env = _run_open(sc, [1, 3, 4], 5)
    energy = env._core.energy[0]
    np.testing.assert_allclose(energy, 5 * sc.world.dt * np.array([3.0, 3.0, 7.5]))
    m = env.episode_metrics()
    assert m["energy_total"] == pytest.approx(energy.sum())
    expected = energy.mean() / (energy.std() + sc.reward.fairness_epsilon)
    assert m["fairness_energy"] == pytest.approx(expected)


def test_continuous_actions_use_each_groups_force():
    sc = _open([FAST, SLOW], [[-0.8, 0.5], [-0.8, 0.0], [-0.8, -0.5]],
               agents={"count": 3, "points": [[-0.8, 0.5], [-0.8, 0.0], [-0.8, -0.5]],
                       "min_spacing": 0.2, "groups": [FAST, SLOW], "action": "continuous"})
    env = pymunk_fair.parallel_env(sc)
    env.reset(seed=0)
    act = np.array([0.6, -0.8])  # |a| = 1
    env.step({a: act for a in env.agents})
    dv = env.world.agent_vel
    for i, (force, mass) in enumerate([(3.0, 0.5), (3.0, 0.5), (7.5, 2.0)]):
        np.testing.assert_allclose(dv[i], act * force / mass * sc.world.dt, rtol=1e-9)
    np.testing.assert_allclose(env._core.energy[0], [0.3, 0.3, 0.75])


def test_time_fairness_is_f_of_the_arrival_times():
    env = make_vector_env("nav3-hetero", 1, seed=11)
    obs = env.reset()
    rng = np.random.default_rng(0)
    length = env.core.scenario.episode.length
    eps = env.core.scenario.reward.fairness_epsilon
    checked = partial = 0
    for _ in range(120):
        res = env.step(_actions(obs, rng))
        obs = res.obs
        if res.episode_metrics:  # a new episode has begun
            continue
        arrival = env.core.arrival_step[0]
        times = np.where(arrival >= 0, arrival / length, 1.0)
        m = env.core.metrics(0)
        assert m["fairness_time"] == pytest.approx(times.mean() / (times.std() + eps))
        checked += 1
        partial += bool(0 < (arrival >= 0).sum() < 3)
    assert checked > 50 and partial > 5  # some agents arrived, some not


# ---------------------------------------------------------------------------------------------
# Groups equal to the defaults: the same physics, a wider observation


def test_default_groups_move_exactly_as_no_groups():
    plain = load_scenario("nav3-walls")
    same = plain.override(**{"agents.groups": [{"count": 2}, {"count": 1, "mass": 1.0,
                                                              "radius": 0.05}]})
    a, b = pymunk_fair.parallel_env(plain), pymunk_fair.parallel_env(same)
    oa, _ = a.reset(seed=4)
    ob, _ = b.reset(seed=4)
    rng = np.random.default_rng(1)
    finished = 0
    for _ in range(100):
        if not a.agents:
            oa, _ = a.reset()
            ob, _ = b.reset()
        for name in oa:
            # Today's columns are equal; the 4 new ones read 1 on agent nodes, 0 elsewhere.
            np.testing.assert_array_equal(ob[name]["ego"][:10], oa[name]["ego"])
            np.testing.assert_array_equal(ob[name]["ego"][10:], 1.0)
            np.testing.assert_array_equal(ob[name]["nodes"][:, :11], oa[name]["nodes"])
            is_agent = ob[name]["nodes"][:, 7] == 1
            np.testing.assert_array_equal(ob[name]["nodes"][is_agent, 11:], 1.0)
            np.testing.assert_array_equal(ob[name]["nodes"][~is_agent, 11:], 0.0)
            for key in ("edge_index", "edge_attr", "node_mask", "edge_mask", "action_mask"):
                np.testing.assert_array_equal(ob[name][key], oa[name][key])
        # Mostly towards the slot-1 goal (agents finish and freeze), some random.
        stacked = {"ego": np.stack([oa[x]["ego"] for x in a.agents])}
        actions = dict(zip(a.agents, _actions(stacked, rng).tolist(), strict=True))
        oa, ra, ta, tra, ia = a.step(actions)
        ob, rb, tb, trb, ib = b.step(actions)
        assert ra == rb and ta == tb and tra == trb and ia == ib
        np.testing.assert_array_equal(a.world.agent_pos, b.world.agent_pos)
        np.testing.assert_array_equal(a.world.agent_vel, b.world.agent_vel)
        np.testing.assert_array_equal(a.state(), b.state())
        finished += sum(info["finished"] for info in ia.values())
    assert finished > 0


# ---------------------------------------------------------------------------------------------
# Observed parameters


def test_agents_observe_the_parameters_of_themselves_and_of_the_agents_they_see():
    env = pymunk_fair.parallel_env("nav3-hetero")
    obs, _ = env.reset(seed=2)
    space = env.observation_space("agent_0")
    assert space["nodes"].shape[1] == NODE_DIM + 4 == node_size(True)
    assert space["ego"].shape == (ego_size(2, True),) == (14,)
    kinds = np.array([[0.04, 0.5, 2.4, 3.0], [0.04, 0.5, 2.4, 3.0], [0.07, 2.0, 1.5, 7.5]])
    scaled = kinds / np.array(AGENT_FEATURE_SCALE)
    for i, name in enumerate(env.agents):
        o = obs[name]
        assert space.contains(o)
        np.testing.assert_allclose(o["ego"][10:], scaled[i], rtol=1e-6)
        np.testing.assert_allclose(o["nodes"][0, 11:], scaled[i], rtol=1e-6)
        # Which agent each agent node is: from its relative position.
        pos = env.world.agent_pos
        real = o["node_mask"] == 1
        for row in np.flatnonzero(real & (o["nodes"][:, 7] == 1)):
            where = pos[i] + o["nodes"][row, 0:2]
            j = int(np.argmin(np.linalg.norm(pos - where, axis=1)))
            np.testing.assert_allclose(o["nodes"][row, 11:], scaled[j], rtol=1e-6)
        np.testing.assert_array_equal(o["nodes"][real & (o["nodes"][:, 7] == 0), 11:], 0.0)
    flat = pymunk_fair.parallel_env("nav3-hetero", **{"observation.mode": "flat"})
    m = flat.sizes.max_nodes
    assert flat.observation_space("agent_0").shape == (14 + (m - 1) * 16,)
    f, _ = flat.reset(seed=2)
    np.testing.assert_array_equal(f["agent_0"][:14], obs["agent_0"]["ego"])
    np.testing.assert_array_equal(f["agent_0"][14 : 14 + (m - 1) * 15],
                                  obs["agent_0"]["nodes"][1:].ravel())


def test_observations_doc_lists_the_agent_features():
    doc = (DOCS / "observations.md").read_text()
    section = doc[doc.index("### Agent groups"):doc.index("### Edges")]
    rows = re.findall(r"^\| j = (\d) \| (\w+) \| the agent's .* / ([\d.]+) \|$", section, re.M)
    assert [(int(j), f, float(s)) for j, f, s in rows] == [
        (j, f, s) for j, (f, s) in enumerate(zip(AGENT_FEATURE_FIELDS, AGENT_FEATURE_SCALE,
                                                 strict=True))]


# ---------------------------------------------------------------------------------------------
# Determinism, vector env, placement


def test_same_seed_same_episode_and_another_seed_another():
    def run(seed: int) -> list:
        env = pymunk_fair.parallel_env("nav3-hetero")
        env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = []
        for _ in range(30):
            if not env.agents:
                env.reset()
            _, rew, *_ = env.step({a: int(rng.integers(5)) for a in env.agents})
            out.append((env.world.agent_pos.copy(), sorted(rew.items())))
        return out

    a, b, c = run(5), run(5), run(6)
    for (pa, ra), (pb, rb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(pa, pb)
        assert ra == rb
    assert not np.array_equal(a[0][0], c[0][0])


def test_vector_env_equals_single_envs_with_three_groups_and_walls():
    sc = load_scenario("nav3-walls").override(**{
        "agents.count": 4, "goals.count": 4, "agents.min_spacing": 0.15,
        "agents.groups": [{"count": 2, "radius": 0.04, "mass": 0.5, "max_force": 3.0,
                           "max_speed": 2.4},
                          {"count": 1, "radius": 0.07, "mass": 2.0, "max_speed": 1.5,
                           "max_force": 7.5},
                          {"count": 1}]})
    assert _assert_same_run(sc, steps=80, num_envs=3) > 0
    loop = LoopVectorEnv(sc, 2, seed=3)
    assert loop.envs[0].world.agent_group.tolist() == [0, 0, 1, 2]


@pytest.mark.parametrize("delay", [1, 3])
def test_delayed_agent_rows_keep_the_physical_columns(delay):
    # observation.communication.delay_steps with groups: every other agent's node is its row
    # of `delay` steps ago (relative to the ego now) and keeps its physical parameters.
    sc = load_scenario("nav3-hetero", observation__sensing_radius=3.0,
                       observation__communication={"delay_steps": delay})
    env, records = _comm_run(sc, steps=30)
    n = sc.n_agents
    w = env.world
    scaled = agent_features(w.agent_radii, w.agent_masses, w.agent_max_speed,
                            w.agent_max_force).astype(np.float32)
    assert len({tuple(r) for r in scaled.tolist()}) == 2  # two kinds really observed
    checked = stale = 0
    for t, now in enumerate(records):
        then = records[max(t - delay, 0)]
        for a, o in now["obs"].items():
            i = int(a.rsplit("_", 1)[1])
            nodes, entity = o["nodes"], now["entity"][i]
            assert nodes.shape[1] == node_size(True)
            np.testing.assert_array_equal(nodes[0, NODE_DIM:], scaled[i])
            np.testing.assert_array_equal(o["ego"][ego_size(2):], scaled[i])
            for local in range(1, len(entity)):
                j = int(entity[local])
                if not 0 <= j < n:
                    continue
                row = nodes[local]
                np.testing.assert_array_equal(
                    row[0:2], (then["pos"][j] - now["pos"][i]).astype(np.float32))
                np.testing.assert_array_equal(
                    row[2:4], (then["vel"][j] - now["vel"][i]).astype(np.float32))
                goal = env.targets[then["slots"][j, 0]]
                np.testing.assert_array_equal(
                    row[4:6], (goal - now["pos"][i]).astype(np.float32))
                assert row[6] == np.float32(then["eta"][then["slots"][j, 0]])
                np.testing.assert_array_equal(row[7:NODE_DIM], [1.0, 0.0, 0.0, 0.0])
                np.testing.assert_array_equal(row[NODE_DIM:], scaled[j])
                checked += 1
                stale |= not np.array_equal(
                    row[0:2], (now["pos"][j] - now["pos"][i]).astype(np.float32))
    assert checked > 60 and stale


@pytest.mark.parametrize("fields", [
    {"delay_steps": 2},
    {"range": 0.6, "drop_probability": 0.2, "delay_steps": 3},
], ids=str)
def test_vector_env_equals_single_envs_with_groups_and_communication_limits(fields):
    assert _assert_same_run("nav3-hetero", steps=60, num_envs=3,
                            observation__communication=fields) > 0


def test_placement_keeps_every_agent_apart_by_the_largest_radius():
    sc = load_scenario("nav3-hetero")
    from pymunk_fair.placement import place

    for seed in range(20):
        layout = place(sc, np.random.default_rng(seed))
        d = np.linalg.norm(layout.agents[:, None] - layout.agents[None], axis=2)
        assert d[~np.eye(3, dtype=bool)].min() >= 2 * sc.largest_agent_radius


def test_collisions_use_each_agents_radius():
    # Two agents 0.1 apart: touching for radii 0.05 + 0.05 (x 1.05), apart for 0.04 + 0.04.
    def hits(r0: float, r1: float) -> int:
        sc = scenario_from_data({
            "agents": {"count": 2, "points": [[0.0, 0.0], [0.1, 0.0]], "min_spacing": 0.1,
                       "groups": [{"count": 1, "radius": r0}, {"count": 1, "radius": r1}]},
            "goals": {"count": 2, "points": [[0.8, 0.8], [-0.8, 0.8]]},
            "obstacles": {"count": 0},
        })
        env = pymunk_fair.parallel_env(sc)
        env.reset(seed=0)
        _, _, _, _, infos = env.step({a: 0 for a in env.agents})
        return int(infos["agent_0"]["collisions"])

    assert hits(0.05, 0.05) == 1
    assert hits(0.04, 0.04) == 0
    assert hits(0.03, 0.05) == 0  # 1.05 x 0.08 = 0.084 < 0.1
    assert hits(0.045, 0.05) == 0  # 1.05 x 0.095 = 0.09975 < 0.1
    assert hits(0.05, 0.0499) == 1  # 1.05 x 0.0999 > 0.1


# ---------------------------------------------------------------------------------------------
# Policies


def test_policy_models_read_the_wider_features():
    torch = pytest.importorskip("torch")
    from agents.checkpoint import CheckpointError
    from agents.config import TrainConfig
    from agents.fen import FenConfig, FenNetworks
    from agents.modeling import build_model, obs_to_torch
    from agents.policy import check_policy_fits, load_policy

    sc = load_scenario("nav3-hetero")
    model = build_model(sc, TrainConfig())
    env = make_vector_env(sc, 2, seed=0)
    obs = env.reset()
    flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in obs.items()}
    with torch.no_grad():
        out = model(obs_to_torch(flat))
    assert out[0].shape[0] == 6
    # A model trained without groups is refused on nav3-hetero in one line, and still fits nav3.
    fen = FenNetworks.for_scenario(sc, FenConfig())
    with torch.no_grad():
        logits, _ = fen.act(obs_to_torch(flat), torch.zeros(6, dtype=torch.int64))
    assert logits.shape == (6, 5)
    _, payload = load_policy(MODELS / "nav3-fafr.pt")
    check_policy_fits(payload, load_scenario("nav3"))
    with pytest.raises(CheckpointError, match=r"trained without agent groups .* nav3-hetero "
                                              r"has agents.groups") as info:
        check_policy_fits(payload, sc)
    assert "\n" not in str(info.value)


def test_render_and_trajectory_draw_each_agents_radius(tmp_path):
    pytest.importorskip("pygame")
    pytest.importorskip("matplotlib")
    from pymunk_fair.trajectory import TrajectoryRecorder, plot_trajectory

    env = pymunk_fair.parallel_env("nav3-hetero", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    r = env._renderer
    assert frame.ndim == 3
    assert r._r_agents[0] == r._r_agents[1] < r._r_agents[2] == r._r_agent
    recorder = TrajectoryRecorder()
    recorder.start(env)
    env.step({a: 1 for a in env.agents})
    recorder.record(env)
    record = recorder.result()
    assert record.agent_radius == [0.04, 0.04, 0.07]
    plot_trajectory(record, tmp_path / "t.png", size_in=3.0, dpi=60)
    assert (tmp_path / "t.png").stat().st_size > 0
    env.close()


# ---------------------------------------------------------------------------------------------
# With a scripted leader (formation.landmark_motion kind leader)


@pytest.mark.parametrize("groups", [
    [{"count": 4}],
    [{"count": 1, "mass": 2.0}, {"count": 3}],
])
def test_groups_with_a_leader_are_refused_in_one_line_naming_the_field(groups):
    with pytest.raises(ScenarioError) as info:
        load_scenario("formation-circle-leader", agents__groups=groups)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("formation-circle-leader: agents.groups: cannot be combined "
                              "with formation.landmark_motion kind leader"), message
    # A moving landmark without a leader takes groups.
    moving = load_scenario("formation-circle-moving")
    with_groups = moving.override(**{"agents.groups": [{"count": moving.n_agents}]})
    assert with_groups.agents.groups is not None and with_groups.targets_move


def test_leader_is_left_out_of_the_effort_metrics():
    env = pymunk_fair.parallel_env("formation-circle-leader", **{
        "formation__landmark_motion__agent": 1})
    env.reset(seed=4)
    rng = np.random.default_rng(2)
    core = env._core
    for _ in range(12):
        actions = {a: int(rng.integers(1, 5)) for a in env.agents}  # every agent moves
        env.step(actions)
    energy = core.energy[0]
    assert energy[1] == 0.0  # the leader's force is dropped: it spends nothing
    followers = np.delete(energy, 1)
    assert (followers > 0).all()
    eps = env.scenario.reward.fairness_epsilon
    m = env.episode_metrics()
    assert m["energy_total"] == pytest.approx(float(followers.sum()))
    assert m["fairness_energy"] == pytest.approx(followers.mean() / (followers.std() + eps))
    # Over all four agents (the leader's 0 included) F would be much lower.
    assert m["fairness_energy"] > energy.mean() / (energy.std() + eps) * 2
    # Moving targets: nobody finishes, every follower's time is 1.
    assert m["fairness_time"] == pytest.approx(1.0 / eps)


def test_eval_of_a_leader_scenario_with_m_agents_keeps_the_leader():
    from agents.evaluate import eval_scenario

    sc = load_scenario("formation-circle-leader")
    ev = eval_scenario(sc, 6)
    assert ev.has_leader and ev.n_agents == 6 and ev.n_formation_agents == 5
    assert ev.agents.groups is None
    env = make_vector_env(ev, 2, seed=0)
    env.reset()
    res = env.step(np.zeros((2, 6), dtype=np.int64))
    assert not res.active[:, 0].any() and res.active[:, 1:].all()

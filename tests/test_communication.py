"""observation.communication: limited range, dropped links and delayed information about the
other agents; only the observations change, and the default is today's env bit for bit."""

from __future__ import annotations

import copy
import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from test_batched import _assert_same_run

from pymunk_fair.env import FairNavEnv
from pymunk_fair.scenario import (
    ScenarioError,
    apply_overrides,
    load_scenario,
    parse_set_option,
    scenario_from_data,
)
from pymunk_fair.vector import VectorEnv

FIELDS = ("range", "drop_probability", "delay_steps")


def _comm(name: str = "nav3", **fields):
    return load_scenario(name, observation__communication=fields)


def _run(scenario, steps: int = 30, seed: int = 3):
    """Per observation of a seeded episode with fixed random actions: the observations, the
    rewards, the true positions and velocities, the batch's goal slots and eta, and the
    generator's state just before the observation's draws."""
    env = FairNavEnv(scenario)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)

    def record(obs, rew, before):
        b = env.obs_batch
        return {
            "obs": obs, "rew": rew, "pos": env.world.agent_pos.copy(),
            "vel": env.world.agent_vel.copy(), "slots": b.goal_slots.copy(),
            "eta": b.eta.copy(), "entity": b.node_entity.copy(), "rng": before,
        }

    out = [record(obs, {}, None)]
    for _ in range(steps):
        if not env.agents:
            break
        actions = {a: int(rng.integers(0, 5)) for a in env.agents}
        # The step draws nothing before its observation: the generator's state here is the
        # one the link drops start from.
        before = copy.deepcopy(env._rng.bit_generator.state)
        obs, rew, *_ = env.step(actions)
        out.append(record(obs, rew, before))
    return env, out


def _same_obs(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        for key in a[name]:
            np.testing.assert_array_equal(a[name][key], b[name][key], err_msg=f"{name} {key}")


def _same_runs(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        _same_obs(x["obs"], y["obs"])
        assert x["rew"] == y["rew"]
        np.testing.assert_array_equal(x["pos"], y["pos"])


def _agent_nodes(record: dict, n: int) -> int:
    """Agent nodes other than the egos, over every agent's graph."""
    entity = record["entity"][:, 1:]
    return int(((entity >= 0) & (entity < n)).sum())


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("field, value, says", [
    ("range", -0.5, "greater than or equal to 0"),
    ("range", math.inf, "finite"),
    ("range", math.nan, "finite"),
    ("range", "far", "valid number"),
    ("range", True, "expected a number, got True"),
    ("drop_probability", -0.1, "greater than or equal to 0"),
    ("drop_probability", 1.5, "less than or equal to 1"),
    ("drop_probability", math.nan, "finite"),
    ("drop_probability", False, "expected a number, got False"),
    ("delay_steps", -1, "greater than or equal to 0"),
    ("delay_steps", 21, "less than or equal to 20"),
    ("delay_steps", 2.5, "valid integer"),
    ("delay_steps", True, "expected a number, got True"),
])
def test_bad_value_is_one_line_naming_the_field(field, value, says):
    with pytest.raises(ScenarioError) as err:
        scenario_from_data({"observation": {"communication": {field: value}}})
    message = str(err.value)
    assert "\n" not in message
    assert f"observation.communication.{field}:" in message and says in message


def test_unknown_key_is_refused_with_the_known_ones():
    with pytest.raises(ScenarioError) as err:
        scenario_from_data({"observation": {"communication": {"delay": 2}}})
    message = str(err.value)
    assert "\n" not in message and "observation.communication.delay: unknown key" in message
    assert all(f in message for f in FIELDS)


def test_default_is_off_and_the_limits_are_accepted():
    comm = load_scenario("nav3").observation.communication
    assert (comm.range, comm.drop_probability, comm.delay_steps) == (None, 0.0, 0)
    assert not comm.active
    edge = _comm(range=0.0, drop_probability=1.0, delay_steps=20).observation.communication
    assert edge.active and edge.range == 0.0 and edge.delay_steps == 20


def test_dotted_overrides_set_the_fields():
    sc = load_scenario("nav3", **{"observation.communication.range": 0.5,
                                  "observation.communication.delay_steps": 2})
    comm = sc.observation.communication
    assert comm.range == 0.5 and comm.delay_steps == 2 and comm.drop_probability == 0.0
    # As the CLI's --set reads them (YAML values): a number, and null for no limit.
    key, value = parse_set_option("observation.communication.range=0.5")
    assert load_scenario("nav3", **{key: value}).observation.communication.range == 0.5
    key, value = parse_set_option("observation.communication.range=null")
    assert load_scenario("nav3", **{key: value}).observation.communication.range is None
    with pytest.raises(ScenarioError, match="observation.communication.drop_probability:"):
        load_scenario("nav3", **{"observation.communication.drop_probability": 2})


def test_apply_overrides_and_scenario_override_take_the_dotted_keys():
    # apply_overrides on a scenario's plain data (as the CLI's --set and eval's overrides do),
    # merging into an existing block without dropping its other fields.
    data = {"observation": {"communication": {"drop_probability": 0.25}}}
    apply_overrides(data, {"observation.communication.range": 0.5,
                           "observation__communication__delay_steps": 3})
    comm = scenario_from_data(data).observation.communication
    assert (comm.range, comm.drop_probability, comm.delay_steps) == (0.5, 0.25, 3)
    # Scenario.override: a scenario loaded without the block (a trained model's) gets one.
    base = load_scenario("nav3")
    limited = base.override(**{"observation.communication.range": 0.0,
                               "observation.communication.drop_probability": 0.5})
    assert limited.observation.communication.range == 0.0
    assert limited.observation.communication.drop_probability == 0.5
    assert base.observation.communication.range is None  # the original is unchanged
    # A bad value is refused in one line naming the dotted field.
    for key, value, says in (("range", -1.0, "greater than or equal to 0"),
                             ("delay_steps", 30, "less than or equal to 20"),
                             ("drop_probability", True, "expected a number")):
        with pytest.raises(ScenarioError) as err:
            base.override(**{f"observation.communication.{key}": value})
        assert "\n" not in str(err.value)
        assert f"observation.communication.{key}:" in str(err.value) and says in str(err.value)


MODEL = Path(__file__).resolve().parents[1] / "models" / "nav3-fafr.pt"


def test_a_model_trained_without_limits_is_evaluated_with_them():
    pytest.importorskip("torch")
    from agents.api import InputError, prepare_evaluation

    def evaluate(sets):
        ev = prepare_evaluation([MODEL], agents=(3,), episodes=2, seed=7, sets=sets)
        return ev.loaded[0][4], ev.run()[0]["episodes"]

    trained, plain = evaluate(None)
    assert not trained.observation.communication.active  # trained with every agent heard
    sets = {"observation.communication.range": 0.0}
    base, alone = evaluate(sets)
    assert base.observation.communication.range == 0.0
    assert plain != alone  # the model acted on what it heard: hearing nobody changes it
    # Each limit runs, and the same limits give the same episodes.
    sets = {"observation.communication.range": 0.5,
            "observation.communication.drop_probability": 0.3,
            "observation.communication.delay_steps": 2}
    base, limited = evaluate(sets)
    assert (base.observation.communication.range, base.observation.communication.delay_steps,
            base.observation.communication.drop_probability) == (0.5, 2, 0.3)
    assert all(math.isfinite(e["fairness"]) for e in limited)
    assert evaluate(sets)[1] == limited
    with pytest.raises(InputError) as err:
        prepare_evaluation([MODEL], agents=(3,), episodes=1,
                           sets={"observation.communication.delay_steps": -1})
    assert "\n" not in str(err.value)
    assert "observation.communication.delay_steps:" in str(err.value)


# ------------------------------------------------------------------------------ off
def _digest(name: str, steps: int = 40, seed: int = 3) -> str:
    env = FairNavEnv(name)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    h = hashlib.sha256()
    for _ in range(steps):
        for a in sorted(obs):
            for k in sorted(obs[a]):
                h.update(np.ascontiguousarray(obs[a][k]).tobytes())
        if not env.agents:
            obs, _ = env.reset()
            continue
        obs, rew, *_ = env.step({a: int(rng.integers(0, 5)) for a in env.agents})
        h.update(np.array([rew[a] for a in sorted(rew)]).tobytes())
    h.update(env._rng.bit_generator.state["state"]["state"].to_bytes(16, "little"))
    return h.hexdigest()[:32]


# Recorded with the env as it was before observation.communication existed: observations,
# rewards and the generator's final state of seeded rollouts (episodes restarted when done).
RECORDED = {
    "nav3": "4bef4f1591762d2b2e05b5b07f17dcb8",
    "nav3-walls": "bf3a5a4aadc36d6026a35cff329d76fc",
    "nav10-walls": "9a79c0459a200982f8215a4e15d7a602",
    "formation-circle": "4570f3272651191b619e97e5ac28fa78",
}


@pytest.mark.parametrize("scenario", sorted(RECORDED))
def test_default_equals_the_env_before_the_switch_bit_for_bit(scenario):
    assert _digest(scenario) == RECORDED[scenario]


@pytest.mark.parametrize("scenario", ["nav3", "nav3-walls", "formation-circle"])
def test_explicit_off_block_equals_no_block(scenario):
    plain = load_scenario(scenario)
    off = load_scenario(scenario, observation__communication={
        "range": None, "drop_probability": 0.0, "delay_steps": 0})
    _same_runs(_run(plain)[1], _run(off)[1])


def test_off_and_range_and_delay_draw_nothing_from_the_generator():
    for fields in ({}, {"range": 0.3}, {"delay_steps": 4}):
        env = FairNavEnv(_comm(**fields))
        env.reset(seed=1)
        before = env._rng.bit_generator.state
        env.step({a: 0 for a in env.agents})
        assert env._rng.bit_generator.state == before, fields


def test_only_observations_change():
    clean = _run(load_scenario("nav3-walls"))[1]
    limited = _run(_comm("nav3-walls", range=0.4, drop_probability=0.5, delay_steps=3))[1]
    assert len(clean) == len(limited)
    differ = False
    for x, y in zip(clean, limited, strict=True):
        assert x["rew"] == y["rew"]
        np.testing.assert_array_equal(x["pos"], y["pos"])
        np.testing.assert_array_equal(x["vel"], y["vel"])
        for a in x["obs"]:  # the ego vector is the agent's own: unchanged
            np.testing.assert_array_equal(x["obs"][a]["ego"], y["obs"][a]["ego"])
            differ |= not np.array_equal(x["obs"][a]["nodes"], y["obs"][a]["nodes"])
    assert differ


# ------------------------------------------------------------------------------ range
def _non_agent_nodes(record: dict, n: int, agent: str, i: int) -> np.ndarray:
    """The rows of the nodes that are not other agents, in graph order."""
    entity = record["entity"][i]
    keep = (entity >= n) | (np.arange(len(entity)) == 0)
    keep &= entity >= 0
    return record["obs"][agent]["nodes"][keep]


@pytest.mark.parametrize("scenario", ["nav5", "nav3-walls", "formation-circle"])
def test_range_zero_leaves_no_agent_nodes_and_keeps_the_rest(scenario):
    base = load_scenario(scenario)
    n = base.n_agents
    clean = _run(base)[1]
    alone = _run(_comm(scenario, range=0.0))[1]
    assert sum(_agent_nodes(r, n) for r in clean) > 0  # the unlimited graphs had some
    for x, y in zip(clean, alone, strict=True):
        assert _agent_nodes(y, n) == 0
        for i, a in enumerate(y["obs"]):
            o = y["obs"][a]
            # Every edge points at the ego (the only agent node) from a non-agent entity.
            edges = o["edge_index"][:, o["edge_mask"] == 1]
            assert (edges[1] == 0).all() and (edges[0] > 0).all()
            # The goal, obstacle and wall nodes are those of the unlimited graph, in order.
            np.testing.assert_array_equal(
                _non_agent_nodes(y, n, a, i), _non_agent_nodes(x, n, a, i))
            np.testing.assert_array_equal(o["ego"], x["obs"][a]["ego"])


def test_range_beyond_the_arena_diagonal_equals_unlimited():
    # A sensing radius beyond the diagonal, so that the sensing radius does not hide what
    # the range would let through; boundary walls keep every agent inside the arena.
    big = {"observation__sensing_radius": 3.0, "world__bounds": "walls"}
    diagonal = 2.0 * math.sqrt(2.0)
    plain = load_scenario("nav5", **big)
    wide = load_scenario("nav5", **big, observation__communication={"range": diagonal})
    a, b = _run(plain)[1], _run(wide)[1]
    assert all(np.abs(r["pos"]).max() < 1.0 for r in a)
    _same_runs(a, b)
    # And a range just short of the largest agent distance does cut some agent out.
    gaps = [np.linalg.norm(r["pos"][:, None] - r["pos"][None], axis=2).max() for r in a]
    short = load_scenario("nav5", **big,
                          observation__communication={"range": min(gaps) * 0.99})
    n = plain.n_agents
    assert sum(_agent_nodes(r, n) for r in _run(short)[1]) < sum(_agent_nodes(r, n) for r in a)


def test_range_at_the_sensing_radius_equals_unlimited():
    # An agent node needs both radii: a range as long as the sensing radius changes nothing.
    _same_runs(_run(load_scenario("nav5"))[1], _run(_comm("nav5", range=1.0))[1])


def _positions_seen(record_now: dict, record_then: dict, ego: int) -> np.ndarray:
    """Every agent's position in agent ``ego``'s graph: the ego now, the others then."""
    seen = record_then["pos"].copy()
    seen[ego] = record_now["pos"][ego]
    return seen


def _reference_graph(env, now, then, ego, link_up, radius, comm_range):
    """The graph of agent ``ego`` by the documented rule, in plain Python (no walls): the
    entity order of its nodes and its edges {(sender entity, receiver entity): distance}."""
    n = env.n_agents
    agents = _positions_seen(now, then, ego)
    points = [tuple(p) for p in agents] + [tuple(p) for p in env.targets]
    points += [tuple(p) for p in env.world.obstacle_pos]

    def dist(a, b):
        return math.hypot(points[a][0] - points[b][0], points[a][1] - points[b][1])

    def hears(receiver, sender):  # an agent-agent link that carries something
        return bool(link_up[receiver, sender]) and dist(receiver, sender) < comm_range

    nodes = [ego] + sorted(
        (j for j in range(len(points)) if j != ego and dist(ego, j) < radius
         and (j >= n or hears(ego, j))),
        key=lambda j: (dist(ego, j), j))
    edges = {}
    for a in nodes:
        for b in nodes:
            if b < n and a != b and dist(b, a) < radius and (a >= n or hears(b, a)):
                edges[(a, b)] = dist(b, a)
    return nodes, edges


def _check_against_reference(scenario, delay: int, drop: float, steps: int = 25) -> int:
    env, records = _run(scenario, steps=steps)
    sc = env.scenario
    n, radius = sc.n_agents, sc.observation.sensing_radius
    comm_range = sc.observation.communication.range
    comm_range = math.inf if comm_range is None else comm_range
    checked = 0
    # Replay this episode's observations against the reference (the env is at its end, but
    # targets and static obstacles do not move).
    for t, now in enumerate(records):
        then = records[max(t - delay, 0)]
        link_up = np.ones((n, n), dtype=bool)
        if drop > 0:
            if now["rng"] is None:
                continue  # the reset's draws follow the placement (the vector tests cover it)
            # The step's observation draws first: one random((N, N)), [receiver, sender].
            gen = np.random.Generator(np.random.PCG64())
            gen.bit_generator.state = now["rng"]
            link_up = gen.random((n, n)) >= drop
        for i, a in enumerate(now["obs"]):
            o = now["obs"][a]
            nodes, edges = _reference_graph(env, now, then, i, link_up, radius, comm_range)
            entity = now["entity"][i]
            assert entity[: len(nodes)].tolist() == nodes, (t, a)
            assert (entity[len(nodes):] == -1).all(), (t, a)
            got = {}
            for s, r, d in zip(*o["edge_index"][:, o["edge_mask"] == 1],
                               o["edge_attr"][o["edge_mask"] == 1, 0], strict=True):
                got[(int(entity[s]), int(entity[r]))] = float(d)
            assert got.keys() == edges.keys(), (t, a)
            for key, d in edges.items():
                assert got[key] == pytest.approx(d, abs=1e-6)
            checked += len(nodes)
    return checked


def test_a_range_between_keeps_exactly_the_agents_within_it():
    sc = load_scenario("nav5", observation__communication={"range": 0.5})
    assert _check_against_reference(sc, delay=0, drop=0.0) > 0
    # The range really removed agents that the sensing radius alone would show.
    n = sc.n_agents
    plain = sum(_agent_nodes(r, n) for r in _run(load_scenario("nav5"))[1])
    assert sum(_agent_nodes(r, n) for r in _run(sc)[1]) < plain


# ------------------------------------------------------------------------------ drops
def test_drop_zero_equals_off():
    _same_runs(_run(load_scenario("nav5"))[1], _run(_comm("nav5", drop_probability=0.0))[1])


@pytest.mark.parametrize("scenario", ["nav5", "nav3-walls", "formation-circle"])
def test_drop_one_equals_no_agent_links(scenario):
    n = load_scenario(scenario).n_agents
    dropped = _run(_comm(scenario, drop_probability=1.0))[1]
    alone = _run(_comm(scenario, range=0.0))[1]
    assert len(dropped) == len(alone)
    for x, y in zip(dropped, alone, strict=True):
        assert _agent_nodes(x, n) == 0
        _same_obs(x["obs"], y["obs"])
        assert x["rew"] == y["rew"]


def test_dropped_links_are_the_documented_draws_per_receiver_and_sender():
    sc = load_scenario("nav5", observation__communication={"drop_probability": 0.4,
                                                           "range": 0.8})
    assert _check_against_reference(sc, delay=0, drop=0.4) > 0


def test_drop_rate_matches_the_probability():
    # Every agent is within both radii of every other: each link is up with probability 1 - p.
    p = 0.3
    sc = load_scenario("nav5", observation__sensing_radius=5.0,
                       observation__communication={"drop_probability": p})
    n = sc.n_agents
    env = FairNavEnv(sc)
    heard = links = 0
    for seed in range(40):
        env.reset(seed=seed)
        for _ in range(5):
            env.step({a: 0 for a in env.agents})
            heard += _agent_nodes({"entity": env.obs_batch.node_entity}, n)
            links += n * (n - 1)
    rate = heard / links
    sd = math.sqrt(p * (1 - p) / links)
    assert abs(rate - (1 - p)) < 4 * sd, rate


def test_same_seed_same_drops_and_another_seed_differs():
    sc = _comm("nav5", drop_probability=0.5)
    a, b = _run(sc)[1], _run(sc)[1]
    _same_runs(a, b)
    c = _run(sc, seed=4)[1]
    assert any(not np.array_equal(x["entity"], y["entity"]) for x, y in zip(a, c, strict=False))
    # The drops are fresh at every step: the graphs of one episode are not all alike.
    assert len({r["entity"].tobytes() for r in a}) > 1


# ------------------------------------------------------------------------------ delay
@pytest.mark.parametrize("delay", [1, 4])
def test_delayed_neighbour_is_its_state_k_steps_ago_relative_to_the_ego_now(delay):
    radius = 0.8
    sc = load_scenario("nav5", observation__sensing_radius=radius,
                       observation__communication={"delay_steps": delay})
    env, records = _run(sc, steps=30)
    n = sc.n_agents
    targets = env.targets
    checked = stale = 0
    for t, now in enumerate(records):
        then = records[max(t - delay, 0)]  # before step k: the episode's first state
        for i, a in enumerate(now["obs"]):
            nodes = now["obs"][a]["nodes"]
            entity = now["entity"][i]
            # Which agents: those whose delayed position is within the sensing radius.
            want = {j for j in range(n) if j != i
                    and np.hypot(*(then["pos"][j] - now["pos"][i])) < radius}
            assert {int(j) for j in entity[1:] if 0 <= j < n} == want, (t, a)
            for local in range(1, len(entity)):
                j = int(entity[local])
                if not 0 <= j < n:
                    continue
                row = nodes[local]
                rel = then["pos"][j] - now["pos"][i]
                np.testing.assert_array_equal(row[0:2], rel.astype(np.float32))
                np.testing.assert_array_equal(
                    row[2:4], (then["vel"][j] - now["vel"][i]).astype(np.float32))
                goal = targets[then["slots"][j, 0]]
                np.testing.assert_array_equal(
                    row[4:6], (goal - now["pos"][i]).astype(np.float32))
                assert row[6] == np.float32(then["eta"][then["slots"][j, 0]])
                assert row[7] == 1.0
                checked += 1
                stale |= not np.array_equal(
                    row[0:2], (now["pos"][j] - now["pos"][i]).astype(np.float32))
    assert checked > 20 and stale


def test_delay_with_range_and_drops_follows_the_reference():
    sc = load_scenario("nav5", observation__communication={
        "delay_steps": 3, "range": 0.7, "drop_probability": 0.25})
    assert _check_against_reference(sc, delay=3, drop=0.25) > 0


def test_delay_zero_equals_off_and_delay_starts_from_the_first_state():
    _same_runs(_run(load_scenario("nav5"))[1], _run(_comm("nav5", delay_steps=0))[1])
    # At reset every delay shows the first state: the first observation is today's.
    first = FairNavEnv(load_scenario("nav5")).reset(seed=3)[0]
    late = FairNavEnv(_comm("nav5", delay_steps=5)).reset(seed=3)[0]
    _same_obs(first, late)


# ------------------------------------------------------------------------------ vector env
@pytest.mark.parametrize("scenario, fields, num_envs", [
    ("nav3", {"range": 0.4}, 3),
    ("nav3", {"range": 0.0}, 1),
    ("nav3", {"drop_probability": 0.3}, 3),
    ("nav3", {"drop_probability": 1.0}, 1),
    ("nav3", {"delay_steps": 3}, 3),
    ("nav3-walls", {"range": 0.6, "drop_probability": 0.2, "delay_steps": 2}, 3),
    ("formation-circle", {"drop_probability": 0.2, "delay_steps": 4}, 2),
], ids=lambda v: v if isinstance(v, str) else str(v))
def test_vector_env_equals_the_single_envs(scenario, fields, num_envs):
    assert _assert_same_run(scenario, steps=60, num_envs=num_envs,
                            observation__communication=fields) > 0


def test_vector_env_drops_come_from_each_envs_generator():
    sc = _comm("nav5", drop_probability=0.5, delay_steps=2)
    obs = VectorEnv(sc, 2, seed=5).reset()
    single = FairNavEnv(sc)
    for k in range(2):
        o, _ = single.reset(seed=5 + 1000 * k)
        np.testing.assert_array_equal(obs["nodes"][k], np.stack([o[a]["nodes"] for a in o]))


# ------------------------------------------------------------------------------ copies, spaces
def test_a_copy_mid_episode_continues_with_the_same_links_and_history():
    env = FairNavEnv(_comm("nav5", drop_probability=0.4, delay_steps=3, range=0.9))
    env.reset(seed=2)
    for _ in range(4):
        env.step({a: 1 for a in env.agents})
    twin = copy.deepcopy(env)
    for _ in range(4):
        oa, ra, *_ = env.step({a: 3 for a in env.agents})
        ob, rb, *_ = twin.step({a: 3 for a in twin.agents})
        _same_obs(oa, ob)
        assert ra == rb
    _same_obs(env.reset()[0], twin.reset()[0])


@pytest.mark.parametrize("mode", ["dict", "flat"])
def test_limited_observations_stay_in_the_spaces(mode):
    sc = load_scenario("nav3-walls", observation__mode=mode, observation__communication={
        "range": 0.5, "drop_probability": 0.3, "delay_steps": 2})
    env = FairNavEnv(sc)
    plain = FairNavEnv("nav3-walls", observation__mode=mode)
    obs, _ = env.reset(seed=0)
    for _ in range(8):
        for a in obs:
            assert env.observation_space(a).contains(obs[a])
            assert env.observation_space(a) == plain.observation_space(a)
        obs, *_ = env.step({a: 1 for a in env.agents})

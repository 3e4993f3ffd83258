"""observation.max_nodes: graphs cut to the ego and its nearest others, with padded arrays
sized by the cap instead of by every entity; off (the default) and a cap that never binds give
today's observations, and the evaluator says how often the cap bound."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.evaluate import evaluate_policy
from agents.modeling import obs_to_torch, trim_padding
from agents.policy import load_policy
from pymunk_fair.env import FairNavEnv
from pymunk_fair.observation import GraphSizes
from pymunk_fair.scenario import ScenarioError, load_scenario
from pymunk_fair.vector import VectorEnv

MODEL = "models/nav3-fafr.pt"


def _scenario(cap, name: str = "nav10", **over):
    return load_scenario(name, observation__max_nodes=cap, **over)


def _episode(scenario, steps: int = 20, seed: int = 4):
    """Observations of a seeded 2-env vector run under fixed random actions."""
    envs = VectorEnv(scenario, 2, seed=seed)
    rng = np.random.default_rng(1)
    out = [envs.reset()]
    for _ in range(steps):
        out.append(envs.step(rng.integers(0, 5, (2, scenario.n_agents))).obs)
    return envs, out


@pytest.mark.parametrize("bad", [1, 0, -3, True, 2.5, "8"])
def test_a_bad_cap_is_refused_in_one_line_naming_the_field(bad):
    with pytest.raises(ScenarioError) as err:
        _scenario(bad)
    text = str(err.value)
    assert "observation.max_nodes" in text and "\n" not in text


def test_sizes_without_a_cap_are_every_entity_and_a_cap_bounds_nodes_and_edges():
    full = GraphSizes(10, 10, 3, 0)
    assert (full.max_nodes, full.max_edges) == (23, 10 * 22)
    exact = GraphSizes(10, 10, 3, 0, 23)  # a cap of exactly E
    assert (exact.max_nodes, exact.max_edges) == (full.max_nodes, full.max_edges)
    assert (GraphSizes(10, 10, 3, 0, 30).max_nodes, GraphSizes(10, 10, 3, 0, 30).max_edges) \
        == (23, 220)
    capped = GraphSizes(10, 10, 3, 0, 6)
    # At most 6 agent nodes (all 6 nodes) receive, each from the 5 other nodes.
    assert (capped.max_nodes, capped.max_edges) == (6, 6 * 5)
    # Fewer agents than nodes: only agents receive.
    assert GraphSizes(2, 20, 0, 0, 8).max_edges == 2 * 7


def test_a_cap_at_or_above_every_entity_changes_nothing():
    _, plain = _episode(_scenario(None))
    _, wide = _episode(_scenario(23))
    for a, b in zip(plain, wide, strict=True):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_a_cap_that_never_binds_gives_the_same_graphs_in_smaller_arrays():
    # 10 agents, 10 goals, 3 obstacles: 23 entities; in the 2 x 2 arena with radius 1 a graph
    # holds up to about 20 of them, so 21 is checked to bind never in this run.
    envs, capped = _episode(_scenario(21))
    _, plain = _episode(_scenario(None))
    assert envs.core.builder.graphs_cut == 0
    for a, b in zip(plain, capped, strict=True):
        assert b["nodes"].shape[2] == 21 and b["edge_mask"].shape[2] == 10 * 20
        m, emax = b["nodes"].shape[2], b["edge_mask"].shape[2]
        np.testing.assert_array_equal(a["nodes"][:, :, :m], b["nodes"])
        np.testing.assert_array_equal(a["node_mask"][:, :, :m], b["node_mask"])
        assert not a["node_mask"][:, :, m:].any() and not a["edge_mask"][..., emax:].any()
        np.testing.assert_array_equal(a["edge_index"][..., :emax], b["edge_index"])
        np.testing.assert_array_equal(a["edge_attr"][:, :, :emax], b["edge_attr"])
        np.testing.assert_array_equal(a["edge_mask"][..., :emax], b["edge_mask"])
        np.testing.assert_array_equal(a["ego"], b["ego"])


def test_a_binding_cap_keeps_the_nearest_entities_and_the_edges_among_them():
    cap = 5
    env = FairNavEnv(_scenario(cap))
    full = FairNavEnv(_scenario(None))
    env.reset(seed=2)
    full.reset(seed=2)
    rng = np.random.default_rng(0)
    cut_seen = False
    for _ in range(15):
        got, ref = env.obs_batch, full.obs_batch
        counts = ref.node_mask.sum(axis=1)
        kept = np.minimum(counts, cap)
        np.testing.assert_array_equal(got.node_mask.sum(axis=1), kept)
        cut_seen |= bool((counts > cap).any())
        for i in range(env.n_agents):
            k = kept[i]
            # The nearest entities, in the same order: the first k of the full graph.
            np.testing.assert_array_equal(got.node_entity[i, :k], ref.node_entity[i, :k])
            np.testing.assert_array_equal(got.nodes[i, :k], ref.nodes[i, :k])
            # The edges: exactly the full graph's edges between kept nodes, in its order.
            ei = ref.edge_index[i][:, ref.edge_mask[i].astype(bool)]
            inside = (ei < k).all(axis=0)
            sel = got.edge_mask[i].astype(bool)
            np.testing.assert_array_equal(got.edge_index[i][:, sel], ei[:, inside])
            np.testing.assert_array_equal(
                got.edge_attr[i][sel], ref.edge_attr[i][ref.edge_mask[i].astype(bool)][inside])
        np.testing.assert_array_equal(got.ego, ref.ego)
        actions = {a: int(rng.integers(0, 5)) for a in env.agents}
        env.step(actions)
        full.step(dict(actions))
    assert cut_seen and env._core.builder.graphs_cut > 0


def test_the_observation_space_follows_the_cap_and_holds_every_observation():
    env = FairNavEnv(_scenario(6))
    obs, _ = env.reset(seed=0)
    space = env.observation_space(env.agents[0])
    assert space["nodes"].shape == (6, 11) and space["edge_mask"].shape == (6 * 5,)
    for _ in range(5):
        for a, o in obs.items():
            assert space.contains(o), a
        obs, *_ = env.step({a: 1 for a in env.agents})


def test_the_evaluator_reports_the_cap_and_how_often_it_bound():
    policy, payload = load_policy(MODEL)
    sc = load_scenario("nav3")
    loose = evaluate_policy(policy, sc.override(**{"observation.max_nodes": 64}), episodes=4,
                            seed=100000, n_agents=20, world_size=3 * 2 ** 0.5, episode_length=20)
    plain = evaluate_policy(policy, sc, episodes=4, seed=100000, n_agents=20,
                            world_size=3 * 2 ** 0.5, episode_length=20)
    assert loose["protocol"]["max_nodes"] == 64 and loose["protocol"]["graphs_cut"] == 0
    assert "max_nodes" not in plain["protocol"]
    assert loose["episodes"] == plain["episodes"]
    tight = evaluate_policy(policy, sc.override(**{"observation.max_nodes": 3}), episodes=4,
                            seed=100000, n_agents=20, world_size=3 * 2 ** 0.5, episode_length=20)
    assert tight["protocol"]["graphs_cut"] > 0


def test_trimmed_padding_gives_the_same_logits():
    policy, _ = load_policy(MODEL)
    sc = load_scenario("nav3", agents__count=30, goals__count=30, world__size=5.0)
    envs = VectorEnv(sc, 2, seed=7)
    obs = envs.reset()
    for _ in range(10):
        flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in obs.items()}
        trimmed = trim_padding(flat)
        assert trimmed["nodes"].shape[1] < flat["nodes"].shape[1]
        assert trimmed["edge_mask"].shape[1] < flat["edge_mask"].shape[1]
        with torch.no_grad():
            a = policy.model.logits(obs_to_torch(flat))
            b = policy.model.logits(obs_to_torch(trimmed))
        assert torch.equal(a, b)
        obs = envs.step(a.argmax(-1).numpy().reshape(2, -1)).obs


def test_trim_padding_keeps_a_row_whose_mask_is_not_a_prefix():
    mask = np.zeros((2, 6), dtype=np.int8)
    mask[0, 0] = 1
    mask[1, [0, 4]] = 1  # a gap: the last marked column decides
    obs = {"nodes": np.zeros((2, 6, 11), np.float32), "node_mask": mask,
           "edge_index": np.zeros((2, 2, 9), np.int64), "edge_attr": np.zeros((2, 9, 1)),
           "edge_mask": np.zeros((2, 9), np.int8), "ego": np.zeros((2, 10), np.float32)}
    out = trim_padding(obs)
    assert out["nodes"].shape[1] == 5 and out["edge_mask"].shape[1] == 1
    assert out["ego"] is obs["ego"]


@pytest.mark.parametrize("name, agents, cap", [("nav3", 80, None), ("nav3", 80, 48),
                                               ("nav10-walls", 40, 12)])
def test_large_teams_partition_their_node_lists_to_the_same_observations(
        name, agents, cap, monkeypatch):
    # From observation._PARTITION_FROM entities (targets) on, the node lists come from a
    # partition of the distances and the goal slots from argmin passes: every array equals
    # that of one stable sort of all of them, with a cap that binds (12: the sort) or not,
    # walls, and agents finishing during the run (goals held).
    import pymunk_fair.observation as observation

    sc = load_scenario(name, **{"agents.count": agents, "goals.count": agents,
                                "world.size": 3.0 * (agents / 10) ** 0.5,
                                "observation.max_nodes": cap})
    assert sc.n_agents * 2 > observation._PARTITION_FROM
    policy, _ = load_policy(MODEL)

    def run() -> tuple[VectorEnv, list[dict[str, np.ndarray]]]:
        envs = VectorEnv(sc, 2, seed=4)
        obs = envs.reset()
        out = [obs]
        policy.begin_episodes(2, sc.n_agents)
        for _ in range(20):  # within the first episode (25 steps): no reset
            flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in obs.items()}
            obs = envs.step(policy.act(flat).reshape(2, sc.n_agents)).obs
            out.append(obs)
        return envs, out

    _, fast = run()
    monkeypatch.setattr(observation, "_PARTITION_FROM", 10**9)
    envs, full = run()
    assert envs.core.finished.any()  # agents finished on the way
    for step, (a, b) in enumerate(zip(fast, full, strict=True)):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{key} at step {step}")

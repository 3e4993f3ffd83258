"""The GNN policy: shapes, masks, any number of agents, node-order invariance."""

import numpy as np
import pytest
import torch

import pymunk_fair
from agents.config import TrainConfig
from agents.modeling import build_model, obs_to_torch
from agents.policy import TrainedPolicy


def _batch(name, seed=0, steps=5):
    env = pymunk_fair.parallel_env(name)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, *_ = env.step({a: int(rng.integers(5)) for a in env.agents})
    names = list(obs)
    return {k: np.stack([obs[a][k] for a in names]) for k in obs[names[0]]}, env


def test_one_model_runs_any_number_of_agents():
    torch.manual_seed(0)
    model = build_model(pymunk_fair.load_scenario("nav3"), TrainConfig())
    for name in ("nav3", "nav10", "nav5-walls"):
        batch, env = _batch(name)
        logits, value = model(obs_to_torch(batch))
        assert logits.shape == (env.n_agents, 5) and value.shape == (env.n_agents,)
        assert torch.isfinite(logits).all() and torch.isfinite(value).all()


def test_masked_actions_are_never_chosen():
    torch.manual_seed(0)
    model = build_model(pymunk_fair.load_scenario("nav3"), TrainConfig())
    batch, _ = _batch("nav3")
    batch["action_mask"][:] = 0
    batch["action_mask"][:, 0] = 1  # as for a finished agent
    policy = TrainedPolicy(model, deterministic=False, seed=1)
    for _ in range(20):
        assert (policy.act_arrays(batch) == 0).all()


def test_output_does_not_depend_on_node_order():
    torch.manual_seed(0)
    model = build_model(pymunk_fair.load_scenario("nav3"), TrainConfig(
        network={"attention_layers": 2, "share_encoder": False}))
    batch, _ = _batch("nav5-walls", steps=3)
    t = obs_to_torch(batch)
    logits, value = model(t)
    # Permute the non-ego nodes of every graph and relabel the edges accordingly.
    m = batch["nodes"].shape[1]
    perm = np.concatenate([[0], 1 + np.random.default_rng(0).permutation(m - 1)])
    inverse = np.argsort(perm)
    shuffled = dict(batch)
    shuffled["nodes"] = batch["nodes"][:, perm]
    shuffled["node_mask"] = batch["node_mask"][:, perm]
    shuffled["edge_index"] = inverse[batch["edge_index"]]
    logits2, value2 = model(obs_to_torch(shuffled))
    torch.testing.assert_close(logits, logits2, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(value, value2, atol=1e-5, rtol=1e-5)


def test_neighbours_change_the_output():
    torch.manual_seed(0)
    model = build_model(pymunk_fair.load_scenario("nav3"), TrainConfig())
    batch, _ = _batch("nav3")
    logits, _ = model(obs_to_torch(batch))
    cut = dict(batch)
    cut["edge_mask"] = np.zeros_like(batch["edge_mask"])
    logits2, _ = model(obs_to_torch(cut))
    assert not torch.allclose(logits, logits2)


def test_trained_policy_on_env_observations():
    torch.manual_seed(0)
    model = build_model(pymunk_fair.load_scenario("nav3"), TrainConfig())
    policy = TrainedPolicy(model)
    env = pymunk_fair.parallel_env("nav3")
    obs, _ = env.reset(seed=0)
    actions = policy(obs)
    assert set(actions) == set(env.agents) and all(0 <= a < 5 for a in actions.values())
    flat = pymunk_fair.parallel_env("nav3", **{"observation.mode": "flat"})
    fobs, _ = flat.reset(seed=0)
    with pytest.raises(ValueError, match="dict observations"):
        policy(fobs)


def test_team_critic_sees_its_envs_other_agents():
    """critic: team adds the mean pooled graph of the env's agents: an agent's value changes
    when another agent of its env changes, never when an agent of another env does, and the
    actor is the ego critic's."""
    torch.manual_seed(0)
    sc = pymunk_fair.load_scenario("nav3")
    model = build_model(sc, TrainConfig(network={"critic": "team"}))
    one, _ = _batch("nav3", seed=0)
    two, _ = _batch("nav3", seed=1)
    both = obs_to_torch({k: np.concatenate([one[k], two[k]]) for k in one})  # 2 envs x 3
    base = model.value(both, team=3)
    changed = {k: v.clone() for k, v in both.items()}
    changed["nodes"][5] += 0.5  # env 1, agent 2 sees something else
    moved = model.value(changed, team=3)
    assert torch.equal(moved[:3], base[:3])  # env 0 is untouched
    assert not torch.allclose(moved[3:5], base[3:5])  # env 1's other agents see the change
    with pytest.raises(ValueError, match="not whole envs of 4 agents"):
        model.value(both, team=4)
    logits, value = model(both, team=3)
    assert torch.equal(value, base) and logits.shape == (6, 5)

"""The recurrent (GRU) policy: state handling in the network, the rollout, BPTT minibatches,
evaluation, deployment, and a resumable training run."""

import numpy as np
import pytest
import torch

import pymunk_fair
from agents.config import TrainConfig, train_config
from agents.evaluate import evaluate_policy
from agents.modeling import build_model, flat_agents_to_torch
from agents.policy import TrainedPolicy, load_policy
from agents.rollout import collect_rollout
from agents.train import sequence_minibatches, train
from pymunk_fair.vector import make_vector_env

RECURRENT = TrainConfig(network={"recurrent": True, "share_encoder": False})


def _model(cfg: TrainConfig = RECURRENT, seed: int = 0):
    torch.manual_seed(seed)
    return build_model(pymunk_fair.load_scenario("nav3"), cfg).eval()


def _obs_batch(steps: int = 4, seed: int = 0):
    envs = make_vector_env(pymunk_fair.load_scenario("nav3"), 2, seed=seed)
    obs = envs.reset()
    seq = []
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        seq.append(obs)
        obs = envs.step(rng.integers(0, 5, size=(2, 3))).obs
    envs.close()
    return seq


def test_feed_forward_checkpoints_keep_their_keys_and_recurrent_adds_the_grus():
    ff = _model(TrainConfig()).state_dict()
    rec = _model().state_dict()
    assert not any("gru" in k for k in ff)
    extra = {k.split(".")[0] for k in rec} - {k.split(".")[0] for k in ff}
    assert extra >= {"actor_gru", "actor_gru_norm", "critic_gru", "critic_gru_norm"}


def test_the_state_changes_the_output_and_a_stateless_call_is_refused():
    model = _model()
    obs = flat_agents_to_torch(_obs_batch(1)[0])
    zero = model.initial_state(6)
    with torch.no_grad():
        logits0, value0, after = model.step(obs, zero)
        logits1, value1, _ = model.step(obs, after)
    assert after.shape == (6, 2, 64) and not torch.equal(after, zero)
    assert not torch.allclose(logits0, logits1) and not torch.allclose(value0, value1)
    with pytest.raises(ValueError, match="recurrent policy needs its state"):
        model.logits(obs)
    with pytest.raises(ValueError, match=r"state of shape \(5, 2, 64\), expected \(6, 2, 64\)"):
        model.step(obs, model.initial_state(5))


def test_a_sequence_equals_step_by_step_with_resets():
    model = _model()
    seq = [flat_agents_to_torch(o) for o in _obs_batch(5)]
    starts = torch.zeros(5, 6, dtype=torch.bool)
    starts[3, :3] = True  # env 0's agents begin a new episode at step 3
    h = torch.randn(6, 2, 64)
    with torch.no_grad():
        want_logits, want_values = [], []
        state = h
        for t, obs in enumerate(seq):
            state = state * (~starts[t]).float()[:, None, None]
            logits, value, state = model.step(obs, state)
            want_logits.append(logits)
            want_values.append(value)
        flat = {k: torch.cat([o[k] for o in seq]) for k in seq[0]}
        logits, values = model.sequence(flat, h, starts)
    torch.testing.assert_close(logits, torch.cat(want_logits), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(values, torch.cat(want_values), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("critic", ["ego", "team"])
def test_bptt_minibatches_recompute_the_rollout_exactly(critic):
    """Before any gradient step, the sequences rebuilt from the buffer (stored states, episode
    starts inside a sequence, padding past the rollout's end) give back the rollout's own
    log-probabilities and values."""
    cfg = TrainConfig(network={"recurrent": True, "critic": critic})
    model = _model(cfg)
    # 7-step episodes: several end inside every 10-step sequence and inside the rollout.
    sc = pymunk_fair.load_scenario("nav3", **{"episode.length": 7})
    envs = make_vector_env(sc, 4, seed=3)
    obs = envs.reset()
    torch.manual_seed(1)
    first, obs = collect_rollout(model, envs, obs, 12, lambda v: v)
    assert first.end.any() and first.final_state is not None
    buf, _ = collect_rollout(model, envs, obs, 12, lambda v: v, state=first.final_state)
    envs.close()
    assert np.abs(buf.state[0]).sum() > 0  # the second rollout continues the first one's state
    t_len, b, n = buf.shape
    flat_obs = {k: torch.from_numpy(v.reshape(t_len * b * n, *v.shape[3:]))
                for k, v in buf.obs.items()}
    act = torch.from_numpy(buf.act.reshape(-1))
    logp = torch.from_numpy(buf.logp.reshape(-1))
    val = torch.from_numpy(buf.val.reshape(-1))
    active = torch.from_numpy(buf.active.reshape(-1))
    seen = torch.zeros(t_len * b * n, dtype=torch.bool)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for rows, real, h0, starts in sequence_minibatches(buf, 5, 3, gen, "cpu"):
            sub = {k: v[rows] for k, v in flat_obs.items()}
            logits, values = model.sequence(sub, h0, starts, team=n)
            keep = real.bool() & active[rows]
            new_logp = torch.distributions.Categorical(logits=logits).log_prob(act[rows])
            torch.testing.assert_close(new_logp[keep], logp[rows][keep], atol=1e-4, rtol=1e-4)
            torch.testing.assert_close(values[real.bool()], val[rows][real.bool()],
                                       atol=1e-4, rtol=1e-4)
            seen[rows[real.bool()]] = True
    assert seen.all()  # every buffer row is in exactly the real part of some sequence


def test_evaluation_and_deployment_carry_the_state_per_agent():
    model = _model()
    sc = pymunk_fair.load_scenario("nav3")
    a = evaluate_policy(TrainedPolicy(model), sc, episodes=2, seed=5, episode_length=10)
    b = evaluate_policy(TrainedPolicy(model), sc, episodes=2, seed=5, episode_length=10)
    assert a["episodes"] == b["episodes"]
    # The PettingZoo policy gives the same actions as stepping the model by hand.
    policy = TrainedPolicy(model)
    env = pymunk_fair.parallel_env("nav3")
    obs, _ = env.reset(seed=2)
    policy.begin_episodes(1, env.n_agents)
    state = model.initial_state(env.n_agents)
    for _ in range(6):
        names = list(obs)
        batch = {k: np.stack([obs[x][k] for x in names]) for k in obs[names[0]]}
        with torch.no_grad():
            logits, _, state = model.step(flat_agents_to_torch(
                {k: v[None] for k, v in batch.items()}), state)
        actions = policy(obs)
        assert [actions[x] for x in names] == logits.argmax(-1).tolist()
        obs, *_ = env.step(actions)
    assert set(policy.states) == set(names)
    policy.begin_episodes(1, env.n_agents)
    assert policy.states == {}
    with pytest.raises(ValueError, match="names"):
        policy.act_arrays(batch)


def test_the_batch_policy_carries_each_rows_state_from_begin_episodes():
    """``TrainedPolicy.act`` (the Policy protocol evaluation drives): every row of every env
    keeps its own state, with the team of ``begin_episodes``, zero again after it."""
    model = _model()
    seq = _obs_batch(steps=4)
    policy = TrainedPolicy(model)
    assert policy.recurrent
    for _ in range(2):  # the second pass: begin_episodes forgot the first one's states
        policy.begin_episodes(2, 3)
        state = model.initial_state(6)
        for obs in seq:
            with torch.no_grad():
                logits, _, state = model.step(flat_agents_to_torch(obs), state, team=3)
            got = policy.act({k: v.reshape(6, *v.shape[2:]) for k, v in obs.items()})
            assert got.tolist() == logits.argmax(-1).tolist()


def test_a_recurrent_run_trains_resumes_and_loads(tmp_path):
    sc = pymunk_fair.load_scenario("nav3")
    over = {"network.recurrent": True, "num_envs": 4, "rollout_steps": 10, "eval_every": 0,
            "checkpoint_every": 1}
    cfg = train_config(sc, total_steps=120, keep_checkpoints=5, **over)
    first = train(sc, cfg, tmp_path)
    assert first.updates == 3 and first.checkpoint is not None
    # As if the run had stopped after update 2 (its final model is the average of its
    # second half's checkpoints).
    assert first.checkpoint.name == "average-0000003.pt"
    first.checkpoint.unlink()
    (tmp_path / "ckpt-0000003.pt").unlink()
    again = train(sc, cfg, tmp_path, resume=True)  # from a zero state on fresh episodes
    assert again.updates == 3 and again.checkpoint is not None
    policy, payload = load_policy(again.checkpoint)
    assert payload["network"]["recurrent"] is True and policy.model.recurrent
    res = evaluate_policy(policy, sc, episodes=2, seed=0, episode_length=10)
    assert len(res["episodes"]) == 2


def test_a_rollout_worker_carries_the_state_between_rollouts():
    """What Ray workers and overlapped collection run: the next rollout starts from the state
    the last one ended with."""
    from agents.ray_workers import RolloutWorker

    sc = pymunk_fair.load_scenario("nav3")
    cfg = TrainConfig(network={"recurrent": True}, num_envs=2, rollout_steps=5)
    worker = RolloutWorker(sc, cfg, 0, 2, 0, 7)
    weights = {k: v.detach().clone() for k, v in _model(cfg).state_dict().items()}
    first = worker.collect(weights, None, 5, 0)
    second = worker.collect(weights, None, 5, 1)
    worker.close()
    assert np.abs(first.final_state).sum() > 0
    np.testing.assert_array_equal(second.state[0], first.final_state)

"""FEN (agents/fen.py): the fair-efficient reward, the discriminator, the controller's period,
a tiny training run with checkpoints and resume, evaluation, and loading errors."""

import json
import math

import numpy as np
import pytest
import torch

import pymunk_fair
from agents.checkpoint import CheckpointError, save_checkpoint
from agents.evaluate import evaluate_policy
from agents.fen import (
    Discriminator,
    FenConfig,
    FenNetworks,
    FenPolicy,
    _Collector,
    _train_discriminator,
    controller_advantages,
    default_utility_offset,
    episode_utilities,
    fair_efficient_reward,
    load_fen_policy,
    train_fen,
)
from agents.modeling import flat_agents_to_torch
from agents.running_stats import RunningMeanStd
from agents.train import TrainingError
from pymunk_fair.vector import make_vector_env

torch.set_num_threads(1)


def tiny(total_steps=80, **budget):
    return FenConfig(budget={"total_steps": total_steps, "num_envs": 4, "rollout_steps": 10,
                             "checkpoint_every": 1, "eval_every": 2, "eval_episodes": 2,
                             **budget})


# ---------------------------------------------------------------------- fair-efficient reward
def test_fair_efficient_reward_known_numbers():
    # Equal utilities: no deviation, r_hat = u_bar / (c eps).
    assert fair_efficient_reward(np.array([2.0, 2.0, 2.0]), c=1.0, eps=0.1) == pytest.approx(
        [20.0, 20.0, 20.0])
    # u = (2, 1, 0): u_bar = 1, |u_i / u_bar - 1| = (1, 0, 1).
    r = fair_efficient_reward(np.array([2.0, 1.0, 0.0]), c=1.0, eps=0.1)
    assert r == pytest.approx([1 / 1.1, 10.0, 1 / 1.1])
    # c divides, eps caps the reward; several envs at once (agents on the last axis).
    r = fair_efficient_reward(np.array([[2.0, 1.0, 0.0], [0.0, 0.0, 3.0]]), c=2.0, eps=0.5)
    assert r[0] == pytest.approx([0.5 / 1.5, 0.5 / 0.5, 0.5 / 1.5])
    assert r[1] == pytest.approx([0.5 / 1.5, 0.5 / 1.5, 0.5 / 2.5])
    # Every utility 0: u_bar = 0, no ratio to take, reward 0 (not nan / inf).
    zero = fair_efficient_reward(np.zeros((2, 3)))
    assert np.all(zero == 0.0)
    # One agent alone is always "fair".
    assert fair_efficient_reward(np.array([[4.0]]), eps=0.1)[0, 0] == pytest.approx(40.0)


def test_utilities_are_shifted_mean_rewards_never_negative():
    u = episode_utilities(np.array([[-10.0, -2.0, 30.0]]), np.array([10]), offset=2.0)
    assert u[0] == pytest.approx([1.0, 1.8, 5.0])
    # A collision can push the mean below -offset: the utility stops at 0.
    assert episode_utilities(np.array([[-100.0]]), np.array([2]), offset=3.0)[0, 0] == 0.0
    # No step yet: the offset (never a division by zero).
    assert episode_utilities(np.array([[0.0]]), np.array([0]), offset=3.0)[0, 0] == 3.0
    nav3 = pymunk_fair.load_scenario("nav3")  # FA+FR: the distance term and lambda tanh(.)
    assert default_utility_offset(nav3) == pytest.approx(2.0 * math.sqrt(2.0) + 1.0)
    open2 = pymunk_fair.load_scenario("nav2-open")  # FA: the distance term only
    assert default_utility_offset(open2) == pytest.approx(2.0 * math.sqrt(2.0))


def test_controller_advantages_by_hand():
    # Agent A: decision 0, then decision 2 (its successor); agent B: decision 1, chain ended.
    reward = np.array([1.0, 2.0, 3.0])
    value = np.array([0.5, 0.5, 1.0])
    next_value = np.array([1.0, 0.0, 4.0])  # 0's next value is decision 2's value
    successor = np.array([2, -1, -1])
    g, lam = 0.9, 0.5
    adv = controller_advantages(reward, value, next_value, successor, g, lam)
    d2 = 3.0 + g * 4.0 - 1.0
    assert adv[2] == pytest.approx(d2)
    assert adv[1] == pytest.approx(2.0 - 0.5)
    assert adv[0] == pytest.approx(1.0 + g * 1.0 - 0.5 + g * lam * d2)


# ------------------------------------------------------------------------------ discriminator
def test_discriminator_tells_two_observation_sets_apart():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    n = 400
    ego = torch.cat([torch.randn(n, 10) * 0.3 + 1.0, torch.randn(n, 10) * 0.3 - 1.0])
    z = torch.cat([torch.zeros(n, dtype=torch.int64), torch.ones(n, dtype=torch.int64)])
    disc = Discriminator(10, k=2, hidden=32)
    opt = torch.optim.Adam(disc.parameters(), lr=1e-2)
    cfg = FenConfig().discriminator.model_copy(update={"epochs": 20})
    stats = _train_discriminator(disc, opt, ego, z, cfg, gen)
    test = torch.cat([torch.randn(100, 10) * 0.3 + 1.0, torch.randn(100, 10) * 0.3 - 1.0])
    test_z = torch.cat([torch.zeros(100, dtype=torch.int64), torch.ones(100, dtype=torch.int64)])
    with torch.no_grad():
        logq = disc(test)
    assert float((logq.argmax(-1) == test_z).float().mean()) > 0.97
    assert stats["loss"] < math.log(2)  # better than chance on average over training
    # log q(z | o) of the right sub-policy is close to 0 (the diversity reward's best value).
    assert float(logq.gather(1, test_z[:, None]).mean()) > -0.1


# ------------------------------------------------------------------- controller period
def _eval_obs(sc, num_envs, seed=0):
    envs = make_vector_env(sc, num_envs, seed=seed)
    return envs, envs.reset()


def test_controller_holds_its_choice_for_exactly_t_steps():
    torch.manual_seed(0)
    sc = pymunk_fair.load_scenario("nav3")
    cfg = FenConfig(k=4, period=3)
    nets = FenNetworks.for_scenario(sc, cfg)
    policy = FenPolicy(nets, cfg.period)
    real = nets.controller_forward
    calls = []

    def spy(obs):  # picks sub-policy (call number % k) for every agent
        logits, value = real(obs)
        calls.append(obs["ego"].shape[0])
        forced = torch.full_like(logits, -10.0)
        forced[:, (len(calls) - 1) % cfg.k] = 10.0
        return forced, value

    nets.controller_forward = spy
    envs, obs = _eval_obs(sc, 2)
    policy.begin_episodes(2, sc.n_agents)
    seen = []
    for _ in range(8):
        flat = flat_agents_to_torch(obs)
        logits = policy.logits(flat)
        assert logits.shape == (2 * sc.n_agents, 5)
        seen.append(policy.choices.tolist())
        # Every row's logits are its chosen sub-policy's own.
        want = nets.subpolicies[policy.choices[0].item()].logits(flat)
        assert torch.allclose(logits, want)
        obs = envs.step(logits.argmax(-1).view(2, sc.n_agents).numpy()).obs
    assert calls == [6, 6, 6]  # steps 0, 3 and 6, all 2 x 3 agents at once
    assert [row[0] for row in seen] == [0, 0, 0, 1, 1, 1, 2, 2]
    assert all(len(set(row)) == 1 for row in seen)
    # New episodes: the next step chooses again, and the count restarts.
    policy.begin_episodes(2, sc.n_agents)
    for _ in range(4):
        policy.logits(flat_agents_to_torch(obs))
    assert len(calls) == 5 and policy.choices[0].item() == 0  # calls 4 (step 0) and 5 (step 3)
    envs.close()


def test_evaluate_policy_chooses_every_t_steps():
    torch.manual_seed(1)
    sc = pymunk_fair.load_scenario("nav3")
    nets = FenNetworks.for_scenario(sc, FenConfig(period=10))
    policy = FenPolicy(nets, 10)
    counts = {"controller": 0, "steps": 0}
    real_forward, real_logits = nets.controller_forward, policy.logits

    def count_controller(obs):
        counts["controller"] += 1
        return real_forward(obs)

    def count_steps(obs):
        counts["steps"] += 1
        return real_logits(obs)

    nets.controller_forward = count_controller
    policy.logits = count_steps
    res = evaluate_policy(policy, sc, episodes=3, seed=0)
    assert counts["steps"] >= 1
    assert counts["controller"] == math.ceil(counts["steps"] / 10)
    assert res["summary"]["episodes"] == 3.0


# ------------------------------------------------------------------- rollout bookkeeping
def test_collector_periods_and_decision_chains():
    torch.manual_seed(0)
    sc = pymunk_fair.load_scenario("nav3")
    cfg = FenConfig(period=3, budget={"num_envs": 3})
    nets = FenNetworks.for_scenario(sc, cfg)
    envs = make_vector_env(sc, 3, seed=0)
    col = _Collector(nets, envs, cfg, default_utility_offset(sc), RunningMeanStd(),
                     [RunningMeanStd() for _ in range(cfg.k)])
    for _ in range(2):  # the second rollout continues the first one's periods
        buf, z, next_ego, dec = col.collect(10)
        # The sub-policy changes only right after a period end (or an episode end).
        for t in range(1, 10):
            changed = (z[t] != z[t - 1]).any(axis=1)
            assert not (changed & ~buf.end[t - 1]).any()
        assert buf.end.any() and next_ego.shape == (10, 3, sc.n_agents, 10)
        assert len(dec.z) > 0 and np.all(dec.reward >= 0) and np.all(np.isfinite(dec.value))
        for r, s in enumerate(dec.successor):
            if s >= 0:
                assert s > r and dec.env[s] == dec.env[r] and dec.agent[s] == dec.agent[r]
        assert set(np.unique(dec.z)) <= set(range(cfg.k))
    envs.close()


# --------------------------------------------------------------- training, checkpoints, resume
class _Stop(Exception):
    pass


def test_tiny_training_checkpoints_resume_and_evaluation(tmp_path):
    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = tiny(total_steps=120)  # 3 updates of 4 envs x 10 steps
    out = tmp_path / "run"
    seen = []

    def stop_after_two(info):
        seen.append(info)
        if info["updates"] == 2:
            raise _Stop

    with pytest.raises(_Stop):
        train_fen(sc, cfg, out, progress=stop_after_two)
    assert sorted(p.name for p in out.glob("ckpt-*.pt")) == ["ckpt-0000001.pt",
                                                             "ckpt-0000002.pt"]
    first = seen[0]
    for key in ("updates", "total_updates", "env_steps", "total_steps", "env_steps_per_s",
                "last_eval", "policy_loss", "controller/policy_loss", "discriminator/loss"):
        assert key in first
    assert first["total_updates"] == 3 and first["env_steps"] == 40
    assert seen[1]["last_eval"]["updates"] == 2  # eval_every 2

    # Plain tensors and containers only: loads with weights_only=True.
    ckpt = torch.load(out / "ckpt-0000002.pt", map_location="cpu", weights_only=True)
    assert ckpt["algorithm"] == "fen"
    assert ckpt["scenario"] == sc.model_dump(mode="json")
    assert ckpt["train"] == cfg.model_dump(mode="json")
    assert ckpt["counters"] == {"updates": 2, "env_steps": 80}
    entry = ckpt["history"][0]
    assert {"updates", "env_steps", "wall_time_s", "success_mean", "fairness_median"} <= set(entry)

    # The weights moved away from their initialisation (same seed, same construction).
    torch.manual_seed(cfg.budget.seed)
    init = FenNetworks.for_scenario(sc, cfg).state_dict()
    for prefix in ("controller.", "subpolicies.", "discriminator."):
        assert any(not torch.equal(init[k], v) for k, v in ckpt["model"].items()
                   if k.startswith(prefix)), prefix

    # Resume continues the counters to the end.
    res = train_fen(sc, cfg, out, resume=True)
    assert res.updates == 3 and res.env_steps == 120 and res.checkpoint.name == "ckpt-0000003.pt"
    result = json.loads((out / "result.json").read_text())
    assert result["resumed_from"] == {"updates": 2, "env_steps": 80}
    assert result["updates"] == 3 and result["env_steps"] == 120
    assert [h["updates"] for h in result["history"]] == [2, 3]
    assert set(result) >= {"wall_time_s", "env_steps_per_s", "last_eval", "checkpoint"}

    # Another config or scenario is refused in one line.
    with pytest.raises(TrainingError, match="different scenario or train config") as err:
        train_fen(sc, FenConfig(**{**cfg.model_dump(), "period": 5}), out, resume=True)
    assert "\n" not in str(err.value)

    # The checkpoint as a greedy policy, evaluated in full, with more agents than trained.
    policy, payload = load_fen_policy(out)
    assert payload["path"].endswith("ckpt-0000003.pt") and policy.period == cfg.period
    assert not policy.networks.training
    ev = evaluate_policy(policy, sc, episodes=3, seed=0, n_agents=3)
    assert ev["protocol"]["agents"] == 3 and len(ev["episodes"]) == 3
    assert all(math.isfinite(v) for v in ev["summary"].values())
    assert 0.0 <= ev["summary"]["success_mean"] <= 1.0

    # The CLI's eval and render take a FEN checkpoint like any other, labelled FEN.
    from typer.testing import CliRunner

    from agents.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["eval", str(out), "--agents", "3", "--episodes", "2",
                              "--json", str(tmp_path / "fen.json")])
    assert res.exit_code == 0, res.output
    (row,) = json.loads((tmp_path / "fen.json").read_text())
    assert row["model"] == "FEN" and len(row["episodes"]) == 2
    res = runner.invoke(app, ["render", "nav2-open", "--checkpoint", str(out), "--steps", "5",
                              "--trajectory", str(tmp_path / "fen.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "fen.png").stat().st_size > 0


def test_not_a_fen_checkpoint_is_one_line(tmp_path):
    sc = pymunk_fair.load_scenario("nav2-open")
    path = save_checkpoint(tmp_path / "ckpt-0000001.pt", {
        "model": {}, "network": {}, "scenario": sc.model_dump(mode="json"), "train": {},
        "counters": {"updates": 1, "env_steps": 1}})
    with pytest.raises(CheckpointError, match="not a FEN checkpoint") as err:
        load_fen_policy(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)
    with pytest.raises(CheckpointError, match="not a FEN checkpoint"):
        train_fen(sc, tiny(), tmp_path, resume=True)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_fen_policy(tmp_path / "missing.pt")


def test_config_rejects_unknown_fields():
    with pytest.raises(ValueError, match="extra"):
        FenConfig(periods=3)
    with pytest.raises(ValueError, match="extra"):
        FenConfig(budget={"steps": 3})
    assert FenConfig().budget.torch_threads == 1


def test_non_finite_loss_names_the_network_and_the_last_checkpoint(tmp_path, monkeypatch):
    import agents.ppo as ppo_mod

    real = ppo_mod.huber

    def poisoned(x, delta):  # NaN once the first update is checkpointed
        return real(x, delta) * (float("nan") if any(tmp_path.glob("ckpt-*.pt")) else 1.0)

    monkeypatch.setattr(ppo_mod, "huber", poisoned)
    with pytest.raises(TrainingError, match=r"non-finite (sub-policy \d|controller) loss at "
                       r"update \d+ \(policy .*, value nan\); last good checkpoint: ") as err:
        train_fen(pymunk_fair.load_scenario("nav2-open"), tiny(total_steps=400), tmp_path)
    assert "\n" not in str(err.value) and "ckpt-" in str(err.value)

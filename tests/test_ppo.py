"""The one PPO (agents/ppo.py): GAE, the loss, the epochs driver, and the configs' recorded
form; plus a tiny run of each trainer whose weights are held to those of the code before
both trainers shared this module."""

import hashlib
import json
import math

import numpy as np
import pytest
import torch

import pymunk_fair
from agents.checkpoint import load_checkpoint
from agents.config import TrainConfig, config_conflict, train_config
from agents.fen import FenConfig, train_fen
from agents.ppo import (
    LossInputs,
    NonFiniteLoss,
    Samples,
    compute_gae,
    explained_variance,
    loss_inputs,
    ppo_loss,
    run_epochs,
    shuffled_minibatches,
)
from agents.train import train

torch.set_num_threads(1)


def test_gae_by_hand():
    # One env, two agents, three steps. Agent 0 finishes at t=1; the env hits the time limit
    # at t=2 and agent 1 is bootstrapped with 5.
    r = np.array([[[1.0, 1.0]], [[2.0, 1.0]], [[0.0, 1.0]]])
    v = np.array([[[0.5, 0.5]], [[0.5, 0.5]], [[9.0, 0.5]]])
    active = np.array([[[1, 1]], [[1, 1]], [[0, 1]]], dtype=bool)
    fin = np.array([[[0, 0]], [[1, 0]], [[0, 0]]], dtype=bool)
    ended = np.array([[0], [0], [1]], dtype=bool)
    boot = np.zeros_like(r)
    boot[2, 0, 1] = 5.0
    g, lam = 0.9, 0.5
    adv = compute_gae(r, v, np.array([[7.0, 7.0]]), active, fin, ended, boot, g, lam)
    # agent 0: t=1 terminal: delta = 2 - 0.5; t=0: delta = 1 + 0.9*0.5 - 0.5
    d1 = 2.0 - 0.5
    d0 = 1.0 + g * 0.5 - 0.5
    assert adv[1, 0, 0] == pytest.approx(d1)
    assert adv[0, 0, 0] == pytest.approx(d0 + g * lam * d1)
    assert adv[2, 0, 0] == 0.0  # inactive
    # agent 1: t=2 truncated, bootstrap 5 (not last_value 7)
    e2 = 1.0 + g * 5.0 - 0.5
    e1 = 1.0 + g * 0.5 - 0.5
    e0 = 1.0 + g * 0.5 - 0.5
    assert adv[2, 0, 1] == pytest.approx(e2)
    assert adv[1, 0, 1] == pytest.approx(e1 + g * lam * e2)
    assert adv[0, 0, 1] == pytest.approx(e0 + g * lam * (e1 + g * lam * e2))


def _inputs(**change):
    base = dict(new_logp=torch.log(torch.tensor([0.5, 0.2])), old_logp=torch.log(torch.tensor([0.25, 0.2])),
                advantages=torch.tensor([1.0, -1.0]), values=torch.tensor([0.0, 30.0]),
                old_values=torch.tensor([0.0, 0.0]), returns=torch.tensor([1.0, 0.0]),
                entropy=torch.tensor([0.5, 1.5]), weight=None)
    return LossInputs(**{**base, **change})


def test_loss_by_hand():
    cfg = TrainConfig(clip=0.2, value_clip=None, huber_delta=10.0, value_coef=0.5,
                      entropy_coef=0.1)
    loss, stats = ppo_loss(_inputs(), cfg)
    # Row 0: ratio 2, positive advantage: clipped to 1.2. Row 1: ratio 1, advantage -1.
    policy = -(1.2 * 1.0 + 1.0 * -1.0) / 2
    # Row 0: error -1, quadratic: 0.5. Row 1: error 30 > delta, linear: 10 * (30 - 5).
    value = (0.5 + 10.0 * (30.0 - 5.0)) / 2
    assert stats["policy_loss"].item() == pytest.approx(policy)
    assert stats["value_loss"].item() == pytest.approx(value)
    assert stats["entropy"].item() == pytest.approx(1.0)
    assert stats["clip_fraction"].item() == pytest.approx(0.5)
    assert stats["approx_kl"].item() == pytest.approx(((2 - 1) - math.log(2)) / 2, rel=1e-6)
    assert loss.item() == pytest.approx(policy + 0.5 * value - 0.1 * 1.0)
    # The controller's own entropy bonus replaces the config's.
    loss_c, _ = ppo_loss(_inputs(), cfg, entropy_coef=0.0)
    assert loss_c.item() == pytest.approx(policy + 0.5 * value)


def test_value_clip_and_weights():
    cfg = TrainConfig(value_clip=0.2, value_coef=1.0, entropy_coef=0.0)
    # Row 1's value moved 30 from its old value: the clipped value (0.2) has a smaller error
    # to the return 0, so the unclipped (worse) loss is kept; row 0 weighs 0.
    _, stats = ppo_loss(_inputs(weight=torch.tensor([0.0, 1.0])), cfg)
    assert stats["value_loss"].item() == pytest.approx(10.0 * (30.0 - 5.0))
    _, stats = ppo_loss(_inputs(values=torch.tensor([0.0, -1.0]), weight=torch.tensor([0.0, 1.0])), cfg)
    # -1 is clipped to -0.2: max(huber(-1), huber(-0.2)) = 0.5.
    assert stats["value_loss"].item() == pytest.approx(0.5)
    assert stats["policy_loss"].item() == pytest.approx(1.0)  # row 1 only: -(1 * -1)


def _tiny_samples(n=12, seed=0):
    rng = np.random.default_rng(seed)
    obs = {"ego": rng.normal(size=(n, 4)).astype(np.float32)}
    return obs, rng.integers(0, 3, n), rng.normal(size=n).astype(np.float32), rng.normal(size=n)


class _Linear(torch.nn.Module):
    """A stand-in actor-critic on an ego vector: ``(logits (S, 3), value (S,))``."""

    def __init__(self):
        super().__init__()
        self.net = torch.nn.Linear(4, 4)

    def forward(self, obs, team=None):
        out = self.net(obs["ego"])
        return out[:, :3], out[:, 3]


def test_run_epochs_steps_and_averages():
    torch.manual_seed(0)
    model = _Linear()
    obs, act, logp, adv = _tiny_samples()
    samples = Samples.of(obs, act, logp, adv, adv + 1.0, np.ones(12), None)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    before = model.net.weight.detach().clone()
    seen = []

    def batches():
        for mb in shuffled_minibatches(12, 3, gen):
            seen.append(len(mb.rows))
            yield mb

    gen = torch.Generator().manual_seed(0)
    stats = run_epochs(model, opt, TrainConfig(), 2, batches,
                       lambda mb: loss_inputs(model, samples, mb))
    assert seen == [4, 4, 4] * 2  # two epochs of three minibatches
    assert set(stats) == {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"}
    assert not torch.equal(before, model.net.weight)


def test_run_epochs_refuses_a_non_finite_loss_before_stepping():
    model = _Linear()
    obs, act, logp, adv = _tiny_samples()
    samples = Samples.of(obs, act, logp, adv, np.full(12, np.nan), np.ones(12), None)
    before = model.net.weight.detach().clone()
    with pytest.raises(NonFiniteLoss, match="value nan"):
        run_epochs(model, torch.optim.SGD(model.parameters(), lr=0.1), TrainConfig(), 1,
                   lambda: shuffled_minibatches(12, 2, torch.Generator()),
                   lambda mb: loss_inputs(model, samples, mb))
    assert torch.equal(before, model.net.weight)


def test_explained_variance():
    r = np.array([1.0, 2.0, 3.0])
    assert explained_variance(r, r) == 1.0
    assert explained_variance(r, np.zeros(3)) == pytest.approx(1 - np.var(r) / np.var(r))
    assert explained_variance(np.ones(3), np.zeros(3)) == 0.0


# ------------------------------------------------------------------- the recorded configs
#: ``TrainConfig().model_dump(mode="json")`` and ``FenConfig()``'s as the code wrote them
#: before the PPO fields moved into shared blocks (FEN's: ``models/nav3-fen.pt``'s ``train``,
#: which predates ``network.recurrent``, plus that field). Checkpoints and run folders record
#: these; a change would make old runs refuse to resume and old models to compare.
RECORDED_TRAIN = json.loads(
    '{"seed": 0, "torch_threads": 1, "checkpoint_every": 25, "keep_checkpoints": 3, '
    '"eval_every": 25, "eval_episodes": 100, "target_success": null, "total_steps": 1200000, '
    '"num_envs": 128, "env_workers": 0, "workers": 0, "overlap": false, "ray_address": null, '
    '"rollout_steps": 25, "chunk_length": 10, "learning_rate": 0.002, "adam_eps": 1e-05, '
    '"epochs": 4, "minibatches": 4, "clip": 0.2, "value_clip": 0.2, "entropy_coef": 0.01, '
    '"value_coef": 1.0, "gamma": 0.99, "gae_lambda": 0.95, "huber_delta": 10.0, '
    '"max_grad_norm": 10.0, "value_norm": true, "device": "cpu", "network": {"embed_dim": 16, '
    '"heads": 3, "attention_layers": 1, "hidden": 64, "share_encoder": true, "critic": "ego", '
    '"recurrent": false}}')


#: Fields added to TrainConfig since RECORDED_TRAIN, each at its default, in the place the
#: dump puts them. A record without them resumes (``config_conflict`` ignores keys one side
#: lacks; ``average_last`` only picks the final model and may differ anyway).
ADDED_SINCE = {"chunk_length": {"init_from": None, "average_last": 3},
               "value_norm": {"learning_rate_final": None, "entropy_coef_final": None},
               "device": {"compile": False}}


def test_train_config_dump_is_the_recorded_one_in_order():
    want: dict = {}
    for key, value in RECORDED_TRAIN.items():
        want[key] = value
        want.update(ADDED_SINCE.get(key, {}))
    dump = TrainConfig().model_dump(mode="json")
    assert json.dumps(dump) == json.dumps(want)
    assert config_conflict(RECORDED_TRAIN, dump) is None


def test_fen_config_dump_is_the_shipped_models():
    recorded = load_checkpoint(pymunk_fair.__file__.rsplit("/", 2)[0] + "/models/nav3-fen.pt")
    want = json.loads(json.dumps(recorded["train"]))
    want["network"]["recurrent"] = False  # added since (default off)
    assert FenConfig().model_dump(mode="json") == want
    assert FenConfig.model_validate(recorded["train"]).model_dump(mode="json") == want


# ------------------------------------------------------- weights of the pre-refactor code
def _digest(state: dict) -> str:
    h = hashlib.sha256()
    for key in sorted(state):
        h.update(key.encode())
        h.update(state[key].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


#: Weight digests after 3 updates of each tiny run below, computed by the trainers as they were
#: before they shared agents/ppo.py (commit 57c05f4): the refactor changed no bit of training.
RECORDED_WEIGHTS = {"flat": "41de57033e75791b", "team": "0c016f22e86ce55c",
                    "recurrent": "9efabf319d4baae5", "fen": "d9d4cdba15f5cc40"}
TINY = {"total_steps": 60, "num_envs": 2, "rollout_steps": 10, "eval_every": 0,
        "checkpoint_every": 100, "seed": 3}


@pytest.mark.parametrize("mode", ["flat", "team", "recurrent"])
def test_mappo_weights_are_the_recorded_ones(tmp_path, mode):
    sc = pymunk_fair.load_scenario("nav3")
    net = {"team": {"network.critic": "team"}, "recurrent": {"network.recurrent": True}}
    train(sc, train_config(sc, **TINY, **net.get(mode, {})), tmp_path)
    assert _digest(load_checkpoint(tmp_path)["model"]) == RECORDED_WEIGHTS[mode]


def test_fen_weights_are_the_recorded_ones(tmp_path):
    train_fen(pymunk_fair.load_scenario("nav3"), FenConfig(period=3, budget=TINY), tmp_path)
    assert _digest(load_checkpoint(tmp_path)["model"]) == RECORDED_WEIGHTS["fen"]

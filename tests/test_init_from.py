"""train.init_from: a run that starts from another checkpoint's weights (fine-tuning)."""

from __future__ import annotations

import pytest
import torch

import pymunk_fair
from agents.checkpoint import CheckpointError, load_checkpoint
from agents.config import check_training_config, train_config
from agents.modeling import build_model
from agents.running_stats import RunningMeanStd
from agents.train import TrainingError, initial_weights, train


def _nav3(**overrides):
    sc = pymunk_fair.load_scenario("nav3")
    return sc, train_config(sc, **overrides)


def test_the_weights_and_value_normaliser_are_the_checkpoints() -> None:
    sc, cfg = _nav3()
    model, norm = build_model(sc, cfg), RunningMeanStd()
    ckpt = initial_weights("nav3-fafr", model, norm)
    assert ckpt["path"].endswith("nav3-fafr.pt")
    for name, tensor in model.state_dict().items():
        assert torch.equal(tensor, ckpt["model"][name]), name
    assert norm.state_dict() == ckpt["value_norm"]


def test_a_checkpoint_of_another_network_or_trainer_is_refused() -> None:
    sc, cfg = _nav3(**{"network.embed_dim": 8})
    with pytest.raises(TrainingError, match=r"nav3-fafr.pt: its network.embed_dim differs"):
        initial_weights("nav3-fafr", build_model(sc, cfg), RunningMeanStd())
    sc, cfg = _nav3()
    with pytest.raises(CheckpointError, match="needs a MAPPO checkpoint"):
        initial_weights("nav3-fen", build_model(sc, cfg), RunningMeanStd())


def test_a_missing_checkpoint_is_refused_before_anything_runs(tmp_path) -> None:
    _, cfg = _nav3(init_from=str(tmp_path / "nothing.pt"))
    with pytest.raises(TrainingError, match=r"^train.init_from: .*nothing.pt: no such"):
        check_training_config(cfg)


def test_a_run_starts_from_the_weights_and_resumes_from_its_own(tmp_path) -> None:
    # A learning rate of 1e-12 moves each weight by about 1e-12 per Adam step: after one
    # update the run's weights are still the shipped model's, to 1e-9.
    settings = dict(total_steps=100, num_envs=2, eval_every=0, checkpoint_every=1,
                    average_last=1, learning_rate=1e-12)
    sc, cfg = _nav3(**settings, init_from="nav3-oa")
    train(sc, cfg, tmp_path)
    shipped, first = load_checkpoint("nav3-oa"), load_checkpoint(tmp_path / "ckpt-0000001.pt")
    assert first["train"]["init_from"] == "nav3-oa"
    assert all(torch.allclose(first["model"][k], v, atol=1e-9)
               for k, v in shipped["model"].items())
    steps = first["optimizer"]["state"][0]["step"].item()  # Adam steps of one update
    assert steps < shipped["optimizer"]["state"][0]["step"].item()  # a fresh optimiser
    # Without init_from the same run starts from a random initialisation.
    sc, fresh_cfg = _nav3(**settings)
    train(sc, fresh_cfg, tmp_path / "fresh")
    fresh = load_checkpoint(tmp_path / "fresh" / "ckpt-0000001.pt")
    assert not torch.allclose(fresh["model"]["critic_head.6.weight"],
                              shipped["model"]["critic_head.6.weight"])
    # Interrupted after update 1 and resumed, the run continues from its own checkpoint
    # (counters and optimiser), not from init_from again.
    for later in [tmp_path / "ckpt-0000002.pt", *tmp_path.glob("average-*.pt"),
                  tmp_path / "result.json"]:
        later.unlink(missing_ok=True)
    result = train(sc, cfg, tmp_path, resume=True)
    assert result.updates == 2
    second = load_checkpoint(tmp_path / "ckpt-0000002.pt")
    assert second["counters"]["updates"] == 2
    assert second["optimizer"]["state"][0]["step"].item() == 2 * steps

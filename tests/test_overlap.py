"""Overlapped collection (``train.overlap``): the subprocess collects what a Ray worker would,
one update behind the learner, and an overlapped run trains, reproducibly."""

import numpy as np
import pytest
import torch

import pymunk_fair
from agents.config import train_config
from agents.modeling import build_model
from agents.overlap import OverlapCollector
from agents.ray_workers import RolloutWorker
from agents.train import TrainingError, train


def _same(a, b):
    for name in ("act", "logp", "val", "rew", "active", "end", "boot", "last_value"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for key in a.obs:
        np.testing.assert_array_equal(a.obs[key], b.obs[key], err_msg=key)


def test_the_subprocess_collects_one_update_behind():
    sc = pymunk_fair.load_scenario("nav3")
    cfg = train_config(sc, num_envs=3, rollout_steps=6)
    torch.manual_seed(0)
    first = build_model(sc, cfg)
    torch.manual_seed(1)
    second = build_model(sc, cfg)
    local = RolloutWorker(sc, cfg, 0, cfg.num_envs, 0, 11)
    collector = OverlapCollector(sc, cfg, 11)
    try:
        got0 = collector.collect(first, None, 6, 0)   # collected with `first`
        got1 = collector.collect(second, None, 6, 1)  # started at the first call: `first`
        got2 = collector.collect(second, None, 6, 2)  # started at the second call: `second`
    finally:
        collector.close()
    assert not collector.proc.is_alive()
    weights = {k: v.detach().clone() for k, v in first.state_dict().items()}
    _same(got0, local.collect(weights, None, 6, 0))
    _same(got1, local.collect(weights, None, 6, 1))
    later = {k: v.detach().clone() for k, v in second.state_dict().items()}
    _same(got2, local.collect(later, None, 6, 2))
    local.close()


def test_an_overlapped_run_trains_reproducibly(tmp_path):
    sc = pymunk_fair.load_scenario("nav3")
    cfg = train_config(sc, total_steps=96, num_envs=4, rollout_steps=8, overlap=True,
                       eval_every=0)
    runs = [train(sc, cfg, tmp_path / str(i)) for i in range(2)]
    assert [r.updates for r in runs] == [3, 3]
    a, b = (torch.load(r.checkpoint, weights_only=True)["model"] for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(TrainingError, match="overlap with train.workers 0 and train.env_workers 2"):
        train(sc, train_config(sc, overlap=True, env_workers=2), tmp_path / "bad")

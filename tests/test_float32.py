"""The trainer computes in float32 throughout: no torch operation of a training run (rollout
inference, the samples built from the buffer, the PPO forward and backward passes, the
optimiser step, evaluation) makes a float64 tensor. A float64 tensor would mean a silent
upcast, twice the memory traffic and slower kernels; the only float64 arithmetic is the tail
average of checkpoints (``train.average_last``), which sums in float64 on purpose and is
switched off here (its own test checks it casts back)."""

from __future__ import annotations

import collections

import pytest
import torch
from torch.overrides import TorchFunctionMode

import pymunk_fair
from agents.config import train_config
from agents.train import train


class Float64Ops(TorchFunctionMode):
    """Counts, by name, the torch functions and tensor methods whose output is float64."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: collections.Counter[str] = collections.Counter()

    def __torch_function__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for item in out if isinstance(out, (tuple, list)) else (out,):
            if isinstance(item, torch.Tensor) and item.dtype == torch.float64:
                self.seen[getattr(func, "__name__", repr(func))] += 1
        return out


@pytest.mark.parametrize("network", [{}, {"network.critic": "team"},
                                     {"network.recurrent": True,
                                      "network.share_encoder": False}],
                         ids=["default", "team-critic", "recurrent"])
def test_a_training_run_makes_no_float64_tensor(tmp_path, network):
    sc = pymunk_fair.load_scenario("nav3")
    cfg = train_config(sc, total_steps=400, num_envs=4, rollout_steps=50, eval_every=2,
                       eval_episodes=2, average_last=1, torch_threads=1, **network)
    record = Float64Ops()
    with record:
        result = train(sc, cfg, tmp_path)
    assert result.updates == 2
    assert not record.seen, f"float64 tensors made by {dict(record.seen)}"


def test_the_recorder_sees_a_float64_tensor():
    """The check above can fail: an upcast inside the mode is counted."""
    record = Float64Ops()
    with record:
        torch.ones(3).double().sum()
        torch.zeros(2, dtype=torch.float32) + 1
    assert record.seen == {"double": 1, "sum": 1}

"""``train.compile``: the network's training passes under torch.compile.

The default backend (inductor) generates and compiles C++ kernels, 14 to 61 s for the first
minibatch, so these tests swap in ``aot_eager``: the same capture of the network's forward
and backward graphs by torch.compile (every operation of the policy has to trace), run by
torch's own kernels. The inductor backend's speed and numbers are measured by
``benchmarks/learner_speed.py --variants eager,compile`` (docs/performance.md)."""

from __future__ import annotations

import pytest
import torch

import pymunk_fair
from agents import train as train_module
from agents.checkpoint import load_checkpoint
from agents.config import check_training_config, train_config
from agents.errors import TrainingError
from agents.train import train


def _tiny(**overrides):
    sc = pymunk_fair.load_scenario("nav3")
    return sc, train_config(sc, total_steps=400, num_envs=4, rollout_steps=50, eval_every=0,
                            eval_episodes=2, average_last=1, torch_threads=1, **overrides)


def _weights(result):
    return load_checkpoint(result.checkpoint)["model"]


def test_a_compiled_run_trains_the_weights_of_an_eager_run_within_float_error(
        tmp_path, monkeypatch):
    monkeypatch.setattr(train_module, "COMPILE_BACKEND", "aot_eager")
    monkeypatch.setenv("CXX", "c++")  # aot_eager compiles no C++: pass the compiler check
    compiled_calls = []
    real = train_module.compiled_network

    def spy(model):
        compiled_calls.append(model)
        return real(model)

    monkeypatch.setattr(train_module, "compiled_network", spy)
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    sc, eager_cfg = _tiny()
    eager_run = train(sc, eager_cfg, tmp_path / "eager")
    assert not compiled_calls
    _, cfg = _tiny(compile=True)
    result = train(sc, cfg, tmp_path / "compiled")
    assert result.updates == 2 and len(compiled_calls) == 1
    # The minibatch passes ran as captured graphs, not eagerly past the wrapper.
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] >= 1
    eager, compiled = _weights(eager_run), _weights(result)
    assert eager.keys() == compiled.keys()  # checkpoints hold the module's own names
    worst = max(float((eager[k] - compiled[k]).abs().max()) for k in eager)
    assert worst < 1e-4, worst
    # A checkpoint records the setting, so a resume has to keep it.
    assert load_checkpoint(result.checkpoint)["train"]["compile"] is True


def test_a_failing_compile_is_one_line_naming_the_field(tmp_path, monkeypatch):
    def broken_backend(graph, example_inputs):
        raise RuntimeError("no code generator here\nsecond line")

    monkeypatch.setattr(train_module, "COMPILE_BACKEND", broken_backend)
    monkeypatch.setenv("CXX", "c++")
    torch._dynamo.reset()
    sc, cfg = _tiny(compile=True)
    with pytest.raises(TrainingError) as err:
        train(sc, cfg, tmp_path / "run")
    msg = str(err.value)
    assert msg.startswith("train.compile: torch.compile failed (") and "\n" not in msg
    assert "no code generator here" in msg and "train.compile=false" in msg


def test_compile_is_refused_where_it_cannot_run(monkeypatch):
    _, cfg = _tiny(compile=True, **{"network.recurrent": True,
                                    "network.share_encoder": False})
    with pytest.raises(TrainingError, match=r"^train.compile with train.network.recurrent"):
        check_training_config(cfg)
    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setattr("shutil.which", lambda name: None)
    _, cfg = _tiny(compile=True)
    with pytest.raises(TrainingError, match=r"^train.compile: torch.compile needs a C\+\+ "):
        check_training_config(cfg)
    _, off = _tiny()
    check_training_config(off)  # without compile, no compiler is needed

"""Linear learning-rate and entropy schedules (``train.learning_rate_final``,
``train.entropy_coef_final``): their values per update, validation, that a schedule which never
moves trains bit for bit as none, that a moving one changes the run, and that a resumed run
continues the same schedule."""

from __future__ import annotations

import math

import pytest
import torch

import pymunk_fair
from agents.checkpoint import latest_checkpoint, load_checkpoint
from agents.config import train_config
from agents.train import scheduled, train
from pymunk_fair.scenario import ScenarioError

#: Four updates of 20 env steps each.
TINY = {"total_steps": 80, "num_envs": 2, "rollout_steps": 10, "eval_every": 0,
        "checkpoint_every": 1, "keep_checkpoints": 10, "seed": 5}


def _weights(folder) -> dict[str, torch.Tensor]:
    return load_checkpoint(folder)["model"]


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_values_run_linearly_from_start_to_final():
    sc = pymunk_fair.load_scenario("nav3")
    cfg = train_config(sc, learning_rate=2e-3, learning_rate_final=0.0, entropy_coef=0.01,
                       entropy_coef_final=0.002)
    assert scheduled(cfg, 0, 5) == (2e-3, 0.01)
    lr, ent = scheduled(cfg, 2, 5)
    assert math.isclose(lr, 1e-3) and math.isclose(ent, 0.006)
    lr, ent = scheduled(cfg, 4, 5)
    assert math.isclose(lr, 0.0, abs_tol=1e-15) and math.isclose(ent, 0.002)
    # Off: constant at every update.
    plain = train_config(sc)
    assert {scheduled(plain, u, 5) for u in range(5)} == {(plain.learning_rate,
                                                           plain.entropy_coef)}
    # A run of one update is at its start value.
    assert scheduled(cfg, 0, 1) == (2e-3, 0.01)


@pytest.mark.parametrize("field", ["learning_rate_final", "entropy_coef_final"])
@pytest.mark.parametrize("value", [-1e-3, float("nan"), "fast"])
def test_bad_values_are_one_line_naming_the_field(field, value):
    sc = pymunk_fair.load_scenario("nav3")
    with pytest.raises(ScenarioError) as err:
        train_config(sc, **{field: value})
    line = str(err.value)
    assert "\n" not in line and f"train.{field}" in line


def test_a_schedule_that_never_moves_trains_bit_for_bit_as_none(tmp_path):
    sc = pymunk_fair.load_scenario("nav3")
    train(sc, train_config(sc, **TINY), tmp_path / "plain")
    flat = train_config(sc, **TINY, learning_rate_final=2e-3, entropy_coef_final=0.01)
    train(sc, flat, tmp_path / "flat")
    assert _same(_weights(tmp_path / "plain"), _weights(tmp_path / "flat"))


def test_a_moving_schedule_changes_the_run_and_ends_at_its_final_rate(tmp_path):
    sc = pymunk_fair.load_scenario("nav3")
    train(sc, train_config(sc, **TINY), tmp_path / "plain")
    train(sc, train_config(sc, **TINY, learning_rate_final=0.0), tmp_path / "lr")
    train(sc, train_config(sc, **TINY, entropy_coef_final=1.0), tmp_path / "ent")
    plain = _weights(tmp_path / "plain")
    assert not _same(plain, _weights(tmp_path / "lr"))
    assert not _same(plain, _weights(tmp_path / "ent"))
    # The optimiser's recorded rate is the last update's: 0 at update 4 of 4.
    # (The newest training checkpoint: the run folder's final model is an average, which
    # holds no optimiser.)
    groups = load_checkpoint(latest_checkpoint(tmp_path / "lr"))["optimizer"]["param_groups"]
    assert {g["lr"] for g in groups} == {0.0}


def _rate(path) -> float:
    (rate,) = {g["lr"] for g in load_checkpoint(path)["optimizer"]["param_groups"]}
    return rate


def test_a_resumed_run_continues_the_schedule(tmp_path):
    sc = pymunk_fair.load_scenario("nav3")
    cfg = train_config(sc, **TINY, learning_rate_final=1e-4, entropy_coef_final=0.0)
    train(sc, cfg, tmp_path / "straight")
    # The same run stopped after update 2 (its checkpoints of updates 3 and 4 removed) and
    # resumed from there. (A resumed run's episodes restart, so its weights are not the
    # straight run's; its schedule is.)
    train(sc, cfg, tmp_path / "resumed")
    for tag in (3, 4):
        (tmp_path / "resumed" / f"ckpt-{tag:07d}.pt").unlink()
    (tmp_path / "resumed" / "result.json").unlink()
    train(sc, cfg, tmp_path / "resumed", resume=True)
    for tag in (1, 2, 3, 4):
        name = f"ckpt-{tag:07d}.pt"
        want = scheduled(cfg, tag - 1, 4)[0]
        assert _rate(tmp_path / "straight" / name) == want
        assert _rate(tmp_path / "resumed" / name) == want
    assert math.isclose(_rate(tmp_path / "resumed" / "ckpt-0000004.pt"), 1e-4)

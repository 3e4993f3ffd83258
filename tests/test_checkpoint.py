"""Checkpoints from strangers: every wrong field is one line naming it, on eval, render and
``train --resume``; a checkpoint that does not fit the scenario says what differs."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from conftest import save_payload
from typer.testing import CliRunner

from agents.checkpoint import CheckpointError, checkpoint_scenario, load_checkpoint
from agents.cli import app
from agents.config import train_config
from agents.modeling import build_model
from agents.policy import check_policy_fits, load_policy
from agents.running_stats import RunningMeanStd
from agents.train import restore_training_state, train
from pymunk_fair.scenario import load_scenario

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "nav3-fafr.pt"


def _write(tmp_path: Path, payload: dict, name: str = "ckpt-0000001.pt") -> Path:
    return save_payload(tmp_path, payload, name)


def _broken(good: dict, field: str, value) -> dict:
    payload = copy.deepcopy(good)
    parts = field.split(".")
    node = payload
    for part in parts[:-1]:
        node = node[part]
    if value is _DROP:
        node.pop(parts[-1])
    else:
        node[parts[-1]] = value
    return payload


_DROP = object()


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("counters", "x", "field 'counters' is a str; expected a mapping"),
        ("counters.updates", _DROP, "field 'counters.updates' is 'None'; expected a count >= 0"),
        ("counters.env_steps", -5, "field 'counters.env_steps' is '-5'"),
        ("counters.updates", 1.5, "field 'counters.updates'"),
        ("network", "abc", "field 'network' is a str"),
        ("scenario", "nav3", "field 'scenario' is a str"),
        ("train", [1, 2], "field 'train' is a list"),
        ("model", "x", "field 'model' is not a mapping of names to tensors"),
        ("history", 5, "field 'history' is not a list"),
        ("scenario.world", {"size": -1}, "recorded scenario: world.size: Input should be greater"),
        ("network.bogus", 1, "incompatible weights"),
        ("network.embed_dim", 7, "incompatible weights"),
    ],
)
def test_wrong_fields_are_one_line_on_eval(tmp_path, good, field, value, fragment):
    path = _write(tmp_path, _broken(good, field, value))
    res = CliRunner().invoke(app, ["eval", str(path), "--agents", "3", "--episodes", "1",
                                   "--quiet"])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0] and str(path) in lines[0]


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("optimizer", _DROP, "field 'optimizer' cannot be restored"),
        ("optimizer", {"state": 1}, "field 'optimizer' cannot be restored"),
        ("value_norm", "x", "field 'value_norm' cannot be restored"),
        ("value_norm", {"mean": float("nan"), "var": 1.0, "count": 1.0},
         "field 'value_norm' cannot be restored"),
        ("torch_rng", "x", "field 'torch_rng' cannot be restored"),
        ("model", {"actor.weight": torch.zeros(1)}, "field 'model' cannot be restored"),
    ],
)
def test_wrong_fields_are_one_line_on_resume(tmp_path, good, field, value, fragment):
    payload = load_checkpoint(_write(tmp_path, _broken(good, field, value)))
    sc = checkpoint_scenario(payload)
    cfg = train_config(sc)
    model = build_model(sc, cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    with pytest.raises(CheckpointError) as err:
        restore_training_state(payload, model, optimizer, RunningMeanStd())
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_resume_through_the_trainer_names_the_field(tmp_path, good):
    payload = _broken(good, "torch_rng", "x")
    _write(tmp_path, payload)
    sc = checkpoint_scenario(load_checkpoint(tmp_path))
    cfg = train_config(sc)
    with pytest.raises(CheckpointError, match="field 'torch_rng' cannot be restored"):
        train(sc, cfg, tmp_path, resume=True)


def test_a_checkpoint_that_does_not_fit_the_scenario_says_what_differs(good, tmp_path):
    gif = tmp_path / "out.gif"
    payload = {**good, "path": str(SHIPPED)}
    nav3 = load_scenario("nav3")
    check_policy_fits(payload, nav3)  # the scenario it was trained on fits
    check_policy_fits(payload, load_scenario("nav10-walls"))  # more agents, walls: fits
    with pytest.raises(CheckpointError, match=r"ego vector of 10 \(observation.ego_goals 2\); "
                                              r"scenario nav3 has observation.ego_goals 3"):
        check_policy_fits(payload, nav3.override(**{"observation.ego_goals": 3}))
    with pytest.raises(CheckpointError, match="agents.action continuous"):
        check_policy_fits(payload, nav3.override(**{"agents.action": "continuous"}))
    with pytest.raises(CheckpointError, match="observation.mode flat"):
        check_policy_fits(payload, nav3.override(**{"observation.mode": "flat"}))
    # Through the CLI, for eval and render: one line, exit 2.
    for args in (["eval", str(SHIPPED), "--agents", "3", "--episodes", "1", "--quiet"],
                 ["render", "nav3", "--checkpoint", str(SHIPPED), "--steps", "2",
                  "--out", str(gif)]):
        res = CliRunner().invoke(app, [*args, "--set", "observation.ego_goals=3"])
        assert res.exit_code == 2, res.output
        assert len(res.output.strip().splitlines()) == 1 and "ego vector of 10" in res.output
    assert not gif.exists()


def test_the_shipped_checkpoint_loads_as_a_policy(good):
    policy, payload = load_policy(SHIPPED)
    assert payload["counters"]["env_steps"] > 0 and policy.model is not None


def test_a_full_disk_keeps_the_checkpoints_written_before(tmp_path, monkeypatch):
    from agents.checkpoint import save_checkpoint

    save_checkpoint(tmp_path / "ckpt-0000001.pt", {"x": 1})

    def full(*args, **kwargs):  # what torch's zip writer raises when the disk is full
        raise RuntimeError("PytorchStreamWriter failed writing file data/0: file write failed")

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(CheckpointError, match="could not write the checkpoint .*are kept"):
        save_checkpoint(tmp_path / "ckpt-0000002.pt", {"x": 2}, keep=1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt-0000001.pt"]


def test_a_full_disk_keeps_the_old_json(tmp_path, monkeypatch):
    import errno
    import json
    import os

    from agents.files import write_json

    target = tmp_path / "result.json"
    write_json(target, {"old": True})

    def full(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device", str(dst))

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError):
        write_json(target, {"old": False})
    assert json.loads(target.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_the_cli_reports_a_full_disk_in_one_line(monkeypatch, capsys):
    import errno

    import agents.cli as cli

    def full():
        raise OSError(errno.ENOSPC, "No space left on device", "runs/x/result.json")

    monkeypatch.setattr(cli, "app", full)
    with pytest.raises(SystemExit) as stop:
        cli.main()
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pymunk-fair: cannot write runs/x/result.json: No space left on device; "
                   "files written before are kept"]


def test_train_resume_with_a_broken_field_is_one_line(tmp_path, good):
    _write(tmp_path, _broken(good, "optimizer", {"state": {}}))
    res = CliRunner().invoke(app, ["train", "nav3", "--resume", "--out", str(tmp_path),
                                   "--set", "reward.variant=FA+FR"])
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines() == [
        f"{tmp_path / 'ckpt-0000001.pt'}: field 'optimizer' cannot be restored ('param_groups')"]


def test_train_resume_reads_the_checkpoint_once(tmp_path, good, monkeypatch):
    # The CLI checks the checkpoint before printing anything and hands the checked payload to
    # the trainer, which must not read (and unpickle-check) the file a second time.
    import agents.train as train_mod

    payload = copy.deepcopy(good)
    total = payload["counters"]["env_steps"]
    payload["counters"] = {"updates": payload["counters"]["updates"] - 1,
                           "env_steps": total - 3200}  # one update (128 envs x 25) to go
    _write(tmp_path, payload)
    reads = []

    def counting(path, *args, **kwargs):
        reads.append(path)
        return load_checkpoint(path, *args, **kwargs)

    monkeypatch.setattr(train_mod, "load_checkpoint", counting)
    res = CliRunner().invoke(app, ["train", "nav3", "--resume", "--out", str(tmp_path),
                                   "--set", "reward.variant=FA+FR"])
    assert res.exit_code == 0, res.output
    assert len(reads) == 1
    final = load_checkpoint(tmp_path)  # the newest checkpoint: the one update trained
    assert final["counters"] == good["counters"]

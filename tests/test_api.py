"""The Python entry points of the commands (agents/api.py): each gives what its command prints,
and refuses bad input with one line naming it. Small runs only (one update, a few episodes)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agents.api import (
    InputError,
    evaluate_checkpoints,
    prepare_training,
    render_episode,
    row_labels,
    run_training,
    validate_scenario,
)
from agents.cli import app
from agents.report import eval_tables

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "nav3-fafr.pt"
#: One update of 4 envs x 10 steps, no evaluation during training.
ONE_UPDATE = {"train.num_envs": 4, "train.rollout_steps": 10, "train.eval_every": 0}


def test_validate_scenario_returns_the_loaded_scenario():
    sc = validate_scenario("nav3", {"agents.count": 4, "goals.count": 4}, seeds=1)
    assert sc.name == "nav3" and sc.agents.count == 4


def test_validate_scenario_names_the_file_and_field(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("agents: {cuont: 3}\n")
    with pytest.raises(InputError, match=rf"^{bad}: agents.cuont: unknown key"):
        validate_scenario(bad)


def test_run_training_writes_a_checkpoint_and_returns_what_train_prints(tmp_path):
    out = tmp_path / "run"
    result = run_training("nav2-open", out, steps=40, seed=0, sets=ONE_UPDATE,
                          tensorboard=False)
    assert result.updates == 1 and result.env_steps == 40
    assert result.checkpoint is not None and Path(result.checkpoint).is_file()
    assert Path(result.checkpoint).parent == out

    cli_out = tmp_path / "cli"
    sets = [arg for key, value in ONE_UPDATE.items() for arg in ("--set", f"{key}={value}")]
    res = CliRunner().invoke(app, ["train", "nav2-open", "--out", str(cli_out), "--steps", "40",
                                   "--seed", "0", *sets])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout[res.stdout.index("{"):])
    assert (summary["updates"], summary["env_steps"]) == (result.updates, result.env_steps)
    assert Path(summary["checkpoint"]).name == Path(result.checkpoint).name


def test_run_training_refuses_a_folder_with_checkpoints(tmp_path):
    out = tmp_path / "run"
    run_training("nav2-open", out, steps=40, sets=ONE_UPDATE, tensorboard=False)
    from agents.train import TrainingError

    with pytest.raises(TrainingError, match="holds checkpoints already; pass --resume"):
        run_training("nav2-open", out, steps=40, sets=ONE_UPDATE, tensorboard=False)


def test_prepare_training_checks_before_anything_is_written(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(InputError, match="overlap collects in one subprocess of its own"):
        prepare_training("nav3", out, sets={"train.env_workers": 2, "train.overlap": True})
    with pytest.raises(InputError, match="^--ray-address: needs --workers N"):
        prepare_training("nav3", out, ray_address="auto")
    with pytest.raises(InputError, match=r"^nav3: train\.num_envs"):
        prepare_training("nav3", out, sets={"train.num_envs": 0})
    assert not out.exists()


def test_prepare_training_assembles_the_config_from_the_arguments():
    run = prepare_training("nav3", steps=6_400, seed=7, device="cpu")
    assert (run.config.total_steps, run.config.seed, run.config.device) == (6_400, 7, "cpu")
    assert run.out == Path("runs") / "nav3"  # nothing written there by preparing


def test_evaluate_checkpoints_gives_the_cli_numbers(tmp_path):
    runs = evaluate_checkpoints([MODEL], agents=(3,), episodes=3, seed=100_000,
                                protocol="paper")
    assert [r["protocol"]["agents"] for r in runs] == [3]
    assert runs[0]["label"] == "nav3-fafr" and runs[0]["model"] == "FA+FR"
    res = CliRunner().invoke(app, ["eval", str(MODEL), "--agents", "3", "--episodes", "3",
                                   "--seed", "100000", "--protocol", "paper", "--quiet"])
    assert res.exit_code == 0, res.output
    assert res.stdout.strip() == eval_tables(runs)


def test_evaluate_checkpoints_refuses_a_bad_protocol_and_labels():
    with pytest.raises(InputError, match="^--protocol papers: expected scenario or paper$"):
        evaluate_checkpoints([MODEL], protocol="papers")
    with pytest.raises(InputError, match="2 labels for 1 checkpoint"):
        evaluate_checkpoints([MODEL], labels=["a", "b"])


def test_default_labels_are_unique(tmp_path):
    run = tmp_path / "runs" / "nav3-oa"
    run.mkdir(parents=True)
    a, b = tmp_path / "x" / "final.pt", tmp_path / "y" / "final.pt"
    assert row_labels([Path("models/nav3-fafr.pt"), run], None) == ["nav3-fafr", "nav3-oa"]
    assert row_labels([a, b], None) == ["x/final", "y/final"]
    assert row_labels([a, a], None) == ["x/final", "x/final #2"]


def test_render_episode_writes_the_trajectory(tmp_path):
    fig = tmp_path / "t.png"
    result = render_episode("nav3", trajectory=fig, policy="greedy", steps=5, seed=1)
    assert fig.is_file() and result.frames is None
    assert result.record.steps == 5


def test_render_episode_names_a_bad_agent_count():
    with pytest.raises(InputError, match="^--agents 0: "):
        render_episode("nav3", trajectory=Path("never.png"), agents=0)


def test_bad_input_is_refused_before_torch_is_imported(tmp_path):
    """A train block that cannot run and a missing checkpoint are refused in a fresh
    interpreter without importing torch (which takes about 2 s), and write nothing."""
    code = f"""
import sys
from agents.api import InputError, prepare_evaluation, prepare_training
for call in (lambda: prepare_training("nav2-open", {str(tmp_path / "r")!r},
                                      sets={{"train.overlap": True, "train.env_workers": 2}}),
             lambda: prepare_evaluation([{str(tmp_path / "missing.pt")!r}])):
    try:
        call()
    except InputError as exc:
        print(str(exc).splitlines()[0])
    else:
        raise SystemExit("not refused")
assert "torch" not in sys.modules, "torch was imported"
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    first, second = res.stdout.splitlines()
    assert "train.overlap with train.workers 0 and train.env_workers 2" in first
    assert "missing.pt: no such checkpoint file or run folder" in second
    assert not (tmp_path / "r").exists()

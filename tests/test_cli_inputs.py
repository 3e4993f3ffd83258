"""What a new user trips on at the command line: validate's trial count, render's help at 80
columns and its --agents, train --device cuda on a CPU machine, eval's row order and variants,
and the vector env's step() documented."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from agents.cli import app

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"


# ------------------------------------------------------------------------------- validate
@pytest.mark.parametrize("seeds", ["-1", "0", "1001"])
def test_validate_refuses_trial_counts_out_of_range(seeds):
    res = CliRunner().invoke(app, ["validate", "nav3", "--seeds", seeds])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [
        f"--seeds {seeds}: expected 1 to 1,000 trial episodes"]


def test_validate_refuses_a_huge_trial_count_at_once():
    seeds = str(10**30)  # would run for hours: refused before the first trial
    res = subprocess.run([sys.executable, "-m", "agents.cli", "validate", "nav3", "--seeds",
                          seeds], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"--seeds {seeds}: expected 1 to 1,000 trial episodes"]


def test_validate_runs_the_trials_asked_for():
    res = CliRunner().invoke(app, ["validate", "nav3", "--seeds", "1"])
    assert res.exit_code == 0 and res.output.strip() == "ok"


# ------------------------------------------------------------------------------- render
def _help(command: str) -> str:
    env = {k: v for k, v in os.environ.items()
           if k not in ("FORCE_COLOR", "PY_COLORS", "GITHUB_ACTIONS", "TERMINAL_WIDTH")}
    env.update(COLUMNS="80", _TYPER_FORCE_DISABLE_TERMINAL="1")
    exe = shutil.which("pymunk-fair")
    cmd = [exe] if exe else [sys.executable, "-m", "agents.cli"]
    out = subprocess.run([*cmd, command, "--help"], capture_output=True, text=True, env=env,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.mark.parametrize("command", ["render", "train", "eval", "reproduce", "validate",
                                     "bench"])
def test_help_cuts_nothing_at_80_columns(command):
    text = _help(command)
    assert "…" not in text, [ln for ln in text.splitlines() if "…" in ln]
    if command == "render":
        assert "--training-semantics" in text and "--agents" in text


def test_render_agents_sets_the_agent_and_goal_count(tmp_path):
    res = CliRunner().invoke(app, ["render", "nav5", "--agents", "7", "--steps", "2",
                                   "--trajectory", str(tmp_path / "t.png")])
    assert res.exit_code == 0, res.output
    assert re.search(r"\(2 steps; F [\d.]+, S [\d.]+ %, D [\d.]+\)", res.output)
    formation = CliRunner().invoke(app, [
        "render", "formation-line", "--checkpoint", str(MODELS / "formation-circle-fafr.pt"),
        "--agents", "5", "--steps", "2", "--trajectory", str(tmp_path / "f.png")])
    assert formation.exit_code == 0, formation.output
    for bad, message in (("0", "--agents 0: expected at least 1"),
                         ("500", "--agents 500: ")):
        res = CliRunner().invoke(app, ["render", "nav5", "--agents", bad, "--trajectory",
                                       str(tmp_path / "x.png")])
        assert res.exit_code == 2 and message in res.output
        assert len(res.output.strip().splitlines()) == 1


# ------------------------------------------------------------------------------- train
@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_train_device_cuda_without_cuda_writes_nothing(tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["train", "nav2-open", "--device", "cuda", "--steps", "100",
                                   "--out", str(out)])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [
        "--device cuda: CUDA is not available on this machine"]
    assert not out.exists()


# ------------------------------------------------------------------------------- eval
def test_eval_keeps_the_command_line_order_and_shows_each_variant(tmp_path):
    order = ["nav3-ra", "nav3-fafr", "nav3-oa", "nav3-fa"]  # not alphabetical
    res = CliRunner().invoke(app, ["eval", *(str(MODELS / f"{n}.pt") for n in order),
                                   "--agents", "3", "--episodes", "1", "--quiet"])
    assert res.exit_code == 0, res.output
    rows = [ln.split("|")[1:4] for ln in res.stdout.splitlines() if ln.startswith("| 3 |")]
    assert [[c.strip() for c in r] for r in rows] == [
        ["3", "nav3-ra", "RA"], ["3", "nav3-fafr", "FA+FR"], ["3", "nav3-oa", "OA"],
        ["3", "nav3-fa", "FA"]]
    assert "| m | model | variant | F (higher better) |" in res.stdout


# ------------------------------------------------------------------------------- docs
def test_the_vector_step_is_documented():
    from dataclasses import fields

    from pymunk_fair.vector import VectorStep

    text = (ROOT / "docs" / "integrations.md").read_text(encoding="utf-8")
    section = text.split("## Many envs at once: the vector env", 1)[1].split("\n## ", 1)[0]
    assert "VectorStep" in section and "make_vector_env" in section
    for f in fields(VectorStep):
        assert re.search(rf"^\| `{f.name}` \|", section, re.M), f.name
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "docs/integrations.md#many-envs-at-once-the-vector-env" in readme

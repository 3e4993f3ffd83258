"""A resumed training says so first: from which checkpoint, at which update and env step, and
how many updates are left."""

from __future__ import annotations

from typer.testing import CliRunner

from agents.cli import app

RUN = ["--steps", "300", "--set", "train.num_envs=4", "--set", "train.eval_every=0",
       "--set", "train.checkpoint_every=1", "--set", "train.keep_checkpoints=5"]


def test_train_resume_says_where_it_resumes(tmp_path):
    out = tmp_path / "run"
    first = CliRunner().invoke(app, ["train", "nav2-open", "--out", str(out), *RUN])
    assert first.exit_code == 0, first.output
    assert "resuming" not in first.output
    (out / "ckpt-0000003.pt").unlink()  # as if killed after the second update
    res = CliRunner().invoke(app, ["train", "nav2-open", "--out", str(out), "--resume", *RUN])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0] == (f"resuming from {out / 'ckpt-0000002.pt'}: update 2, 200 env steps; "
                        "1 of 3 updates to go")
    assert lines[1] == "300 steps will run (3 updates of 100)"
    assert (out / "ckpt-0000003.pt").is_file()

"""Averaging a run's last checkpoints (``train.average_last``, ``pymunk-fair average``): the
mean itself, the files it is refused for, which file a run folder means, the trainer's use of
it and the command line."""

import os
import shutil

import pytest
import torch
from cli_server import run_cli

import pymunk_fair
from agents.checkpoint import (
    CheckpointError,
    average_checkpoints,
    final_model,
    load_checkpoint,
    save_checkpoint,
    write_average,
)
from agents.config import train_config
from agents.errors import TrainingError
from agents.train import train

ENV = {**os.environ, "MALLOC_MMAP_THRESHOLD_": "1000000000", "MALLOC_TRIM_THRESHOLD_": "1000000000"}


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A short nav2-open run with a checkpoint after each of its 6 updates, all kept, ending
    with the mean of the last 3."""
    folder = tmp_path_factory.mktemp("run")
    result = train(pymunk_fair.load_scenario("nav2-open"), _run_config(3), folder)
    return folder, result


def _run_config(average_last: int):
    """The fixture run's config (6 updates of 200 steps, every checkpoint kept)."""
    sc = pymunk_fair.load_scenario("nav2-open")
    return train_config(sc, total_steps=1200, num_envs=8, eval_every=0, checkpoint_every=1,
                        keep_checkpoints=6, average_last=average_last)


def _copy(folder, tmp_path):
    """A copy of the fixture's run folder (tests that change it work on their own)."""
    copy = tmp_path / "run"
    shutil.copytree(folder, copy)
    return copy


def _weights(path):
    return torch.load(path, weights_only=True)["model"]


def test_the_trainer_ends_with_the_mean_of_the_last_checkpoints(run_folder):
    folder, result = run_folder
    assert result.checkpoint == folder / "average-0000006.pt"
    averaged = _weights(result.checkpoint)
    parts = [_weights(folder / f"ckpt-{n:07d}.pt") for n in (4, 5, 6)]
    for name, tensor in averaged.items():
        assert tensor.dtype == torch.float32
        expected = (sum(p[name].double() for p in parts) / 3).float()
        assert torch.equal(tensor, expected), name
    # The mean is not the last checkpoint: the weights moved between updates.
    assert any(not torch.equal(averaged[k], parts[-1][k]) for k in averaged)
    payload = load_checkpoint(result.checkpoint)
    assert [s["updates"] for s in payload["averaged_from"]] == [4, 5, 6]
    assert "optimizer" not in payload and "torch_rng" not in payload
    assert payload["counters"]["updates"] == 6
    # A run folder means its final model; resuming reads its newest training state.
    assert load_checkpoint(folder)["path"] == str(result.checkpoint)


def test_resume_reads_the_newest_checkpoint_not_the_average(run_folder, tmp_path):
    from agents.train import resume_checkpoint

    copy = _copy(run_folder[0], tmp_path)
    # The same run resumed with another average_last: allowed (learning is the same).
    sc = pymunk_fair.load_scenario("nav2-open")
    assert resume_checkpoint(copy, sc, _run_config(2))["path"].endswith("ckpt-0000006.pt")


def test_a_stale_average_is_not_the_final_model(tmp_path, run_folder):
    folder, _ = run_folder
    for name in ("ckpt-0000003.pt", "ckpt-0000004.pt"):
        shutil.copy(folder / name, tmp_path / name)
    assert final_model(tmp_path) == tmp_path / "ckpt-0000004.pt"
    save_checkpoint(tmp_path / "average-0000003.pt",
                    average_checkpoints([tmp_path / "ckpt-0000003.pt"]))
    # An average ending before the newest checkpoint (a resumed run still training).
    assert final_model(tmp_path) == tmp_path / "ckpt-0000004.pt"
    written = write_average(tmp_path, 2)
    assert written == tmp_path / "average-0000004.pt" and final_model(tmp_path) == written
    assert not (tmp_path / "average-0000003.pt").exists()  # the older average is gone
    assert final_model(tmp_path / "empty") is None


def test_checkpoints_of_the_first_half_of_the_run_are_left_out(run_folder, tmp_path):
    """A short run's last K reach into an early stage of learning: only checkpoints after
    half of the updates are averaged (update 2 of 4 is not), and the newest always."""
    from agents.checkpoint import averaged_checkpoints

    folder, _ = run_folder
    for n in (1, 2, 3, 4):
        shutil.copy(folder / f"ckpt-{n:07d}.pt", tmp_path / f"ckpt-{n:07d}.pt")
    names = [p.name for p in averaged_checkpoints(tmp_path, 3)]
    assert names == ["ckpt-0000003.pt", "ckpt-0000004.pt"]
    assert [p.name for p in averaged_checkpoints(tmp_path, 1)] == ["ckpt-0000004.pt"]
    (tmp_path / "ckpt-0000003.pt").unlink()
    assert [p.name for p in averaged_checkpoints(tmp_path, 3)] == ["ckpt-0000004.pt"]
    assert averaged_checkpoints(tmp_path / "none", 3) == []


def test_averaging_one_checkpoint_gives_its_weights(run_folder):
    folder, _ = run_folder
    one = average_checkpoints([folder / "ckpt-0000004.pt"])
    last = _weights(folder / "ckpt-0000004.pt")
    assert all(torch.equal(one["model"][k], last[k]) for k in last)


def test_checkpoints_of_other_networks_are_refused(run_folder):
    folder, _ = run_folder
    with pytest.raises(CheckpointError, match=r"nav3-walls-fa\.pt: its network differs"):
        average_checkpoints([folder / "ckpt-0000004.pt", "models/nav3-walls-fa.pt"])
    with pytest.raises(CheckpointError, match="no checkpoints given"):
        average_checkpoints([])


def test_average_last_above_the_kept_checkpoints_is_refused(tmp_path):
    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc, total_steps=400, num_envs=8, average_last=4)
    with pytest.raises(TrainingError, match=r"^train\.average_last 4 with train\."
                                            r"keep_checkpoints 3: .*keep_checkpoints=4"):
        train(sc, cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "ckpt-0000001.pt").exists()


def test_the_average_command(run_folder, tmp_path):
    copy = _copy(run_folder[0], tmp_path)
    for stale in copy.glob("average-*.pt"):
        stale.unlink()
    res = run_cli("average", str(copy), "--last", "2", env=ENV)
    assert res.returncode == 0, res.stderr
    assert "average-0000006.pt: the mean of the weights of ckpt-0000005.pt (update 5), " \
           "ckpt-0000006.pt (update 6)" in res.stdout
    assert final_model(copy) == copy / "average-0000006.pt"
    # A run folder with --out: the same checkpoints, written elsewhere; the folder's own
    # average stays.
    elsewhere = tmp_path / "elsewhere.pt"
    res = run_cli("average", str(copy), "--last", "2", "--out", str(elsewhere), env=ENV)
    assert res.returncode == 0, res.stderr
    assert [s["updates"] for s in load_checkpoint(elsewhere)["averaged_from"]] == [5, 6]
    assert final_model(copy) == copy / "average-0000006.pt"
    out = tmp_path / "two.pt"
    res = run_cli("average", str(copy / "ckpt-0000001.pt"), str(copy / "ckpt-0000002.pt"),
                  "--out", str(out), env=ENV)
    assert res.returncode == 0, res.stderr
    assert [s["updates"] for s in load_checkpoint(out)["averaged_from"]] == [1, 2]
    # Bad input: one line, exit 2.
    for args, message in [
        ((str(copy / "ckpt-0000001.pt"),), "--out: needed when averaging checkpoint files"),
        ((str(copy), "--last", "0"), "--last 0: expected 1 to 1,000 checkpoints"),
        ((str(copy), str(copy / "ckpt-0000001.pt"), "--out", str(out)),
         f"{copy}: is a folder; give one run folder alone"),
        ((str(tmp_path / "missing.pt"), "--out", str(out)), "missing.pt: no such checkpoint"),
    ]:
        res = run_cli("average", *args, env=ENV)
        assert res.returncode == 2 and message in res.stderr, (args, res.stderr)
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_the_measurement_script(run_folder, tmp_path):
    """benchmarks/weight_averaging.py on the tiny run: the last checkpoint and each average
    evaluated on the same episodes, cached, and tables whose differences are those scores'."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    folder, _ = run_folder
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "weight_averaging.py"
    out = tmp_path / "avg.json"
    args = [sys.executable, str(script), str(folder), "--last", "2,3", "--agents", "3",
            "--episodes", "4", "--seed", "7", "--json", str(out)]
    res = subprocess.run(args, capture_output=True, text=True, env=ENV, timeout=300)
    assert res.returncode == 0, res.stderr
    runs = json.loads(out.read_text())["runs"]
    entry = runs[str(folder)]
    assert entry["final"]["checkpoints"] == ["ckpt-0000006.pt"]
    assert entry["k3"]["checkpoints"] == ["ckpt-0000004.pt", "ckpt-0000005.pt",
                                          "ckpt-0000006.pt"]
    diff = entry["k3"]["scores"]["3"]["S"] - entry["final"]["scores"]["3"]["S"]
    assert f"| 3 | 1 | {diff:+.2f} ± nan" in res.stdout
    # Rerun: the scores come from the cache (a cached score edited here shows in the
    # table); another protocol is refused.
    data = json.loads(out.read_text())
    data["runs"][str(folder)]["final"]["scores"]["3"]["S"] = 12.5
    out.write_text(json.dumps(data))
    again = subprocess.run(args, capture_output=True, text=True, env=ENV, timeout=300)
    assert again.returncode == 0 and "| 12.5 / " in again.stdout
    other = subprocess.run(args[:-4] + ["--seed", "8", "--json", str(out)],
                           capture_output=True, text=True, env=ENV, timeout=300)
    assert other.returncode != 0 and "holds results of another protocol" in other.stderr


def test_the_results_page_says_which_runs_predate_the_average():
    """A run recorded before train.average_last existed ended with its last checkpoint: the
    page's settings line says so; a record with today's default says nothing of it."""
    import copy
    import json
    from pathlib import Path

    from agents.paper.experiments import EXPERIMENTS
    from agents.paper.results_page import _settings_line

    root = Path(__file__).resolve().parents[1]
    recorded = json.loads((root / "results/reproduce/nav/fafr-s0/run.json").read_text())
    assert "average_last" not in recorded["train"]

    def line(config):
        return _settings_line(EXPERIMENTS["nav"], {"FA+FR": [{"config": config}]})

    assert "`train.average_last` = 1 (the runs predate the field)" in line(recorded)
    today = copy.deepcopy(recorded)
    today["train"]["average_last"] = 3
    assert "average_last" not in line(today)
    explicit = copy.deepcopy(recorded)
    explicit["train"]["average_last"] = 1
    text = line(explicit)
    assert "`train.average_last` = 1" in text and "predate" not in text


def test_a_run_stopped_at_its_target_ends_with_the_checkpoint_that_reached_it(tmp_path):
    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc, total_steps=1200, num_envs=8, eval_every=2, eval_episodes=2,
                       checkpoint_every=1, target_success=0.0)
    result = train(sc, cfg, tmp_path)
    assert result.updates == 2 and result.checkpoint == tmp_path / "ckpt-0000002.pt"
    assert not list(tmp_path.glob("average-*.pt"))


def test_a_finished_run_resumed_returns_its_final_model(run_folder, tmp_path):
    folder, result = run_folder
    copy = _copy(folder, tmp_path)
    again = train(pymunk_fair.load_scenario("nav2-open"), _run_config(3), copy, resume=True)
    assert again.updates == 6 and again.checkpoint == copy / result.checkpoint.name

"""One training per folder: ``train --out``, the trainer itself and ``reproduce`` (its sweep
folder and each run folder) lock the folder they write; a second one gets one line and exit
code 2 (a sweep reports the run it could not start), and the lock of a process that died is
taken over."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from cli_server import run_cli
from typer.testing import CliRunner

from agents.cli import app
from agents.files import LOCK_NAME, FolderBusy, folder_lock

HOLD = """
import sys, time
from pathlib import Path
from agents.files import folder_lock
with folder_lock(Path(sys.argv[1]), sys.argv[2]):
    print("held", flush=True)
    time.sleep(120)
"""

TINY = ["--steps", "100", "--set", "train.num_envs=4", "--set", "train.eval_episodes=1",
        "--set", "train.eval_every=0"]


@pytest.fixture
def holder():
    """Start a process that holds a folder's lock; yields a function (folder, what) -> Popen."""
    procs = []

    def start(folder: Path, what: str = "pymunk-fair train") -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), what],
                                stdout=subprocess.PIPE, text=True)
        procs.append(proc)
        assert proc.stdout.readline().strip() == "held"
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def test_a_second_training_into_a_held_folder_is_one_line(tmp_path, holder):
    out = tmp_path / "run"
    proc = holder(out)
    res = CliRunner().invoke(app, ["train", "nav2-open", "--out", str(out), *TINY])
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines() == [
        f"--out {out}: in use by another process (pid {proc.pid}, pymunk-fair train); wait for "
        "it to end or use another folder"]
    assert not list(out.glob("ckpt-*.pt")) and not (out / "tb").exists()


def test_the_trainer_itself_refuses_a_held_folder(tmp_path, holder):
    from agents.config import train_config
    from agents.train import train
    from pymunk_fair.scenario import load_scenario

    out = tmp_path / "run"
    holder(out, "training")
    sc = load_scenario("nav2-open")
    with pytest.raises(FolderBusy, match=r"in use by another process \(pid \d+, training\)"):
        train(sc, train_config(sc, total_steps=100, num_envs=4, eval_every=0), out)
    assert not list(out.glob("ckpt-*.pt"))


def test_the_lock_of_a_dead_process_is_taken_over(tmp_path, holder):
    out = tmp_path / "run"
    proc = holder(out)
    os.kill(proc.pid, signal.SIGKILL)  # a kill -9: no clean-up, the lock file stays
    proc.wait()
    assert (out / LOCK_NAME).read_text().split()[0] == str(proc.pid)
    res = CliRunner().invoke(app, ["train", "nav2-open", "--out", str(out), *TINY])
    assert res.exit_code == 0, res.output
    assert list(out.glob("ckpt-*.pt")) and not (out / LOCK_NAME).exists()


def test_a_lock_nests_in_one_process_and_is_gone_afterwards(tmp_path):
    out = tmp_path / "new"
    with folder_lock(out, "outer"):
        with folder_lock(out, "inner"):  # the CLI, then the trainer it calls
            assert (out / LOCK_NAME).read_text().split()[0] == str(os.getpid())
        assert (out / LOCK_NAME).is_file()
    assert not out.exists()  # created for the lock and left empty: removed again


def test_reproduce_locks_its_sweep_and_its_run_folders(tmp_path, holder):
    out = tmp_path / "sweep"
    quick = ["--seeds", "1", "--variants", "OA", "--steps", "100", "--agents", "3",
             "--episodes", "1", "--set", "train.num_envs=4", "--set", "train.eval_every=0",
             "--out", str(out)]
    proc = holder(out, "pymunk-fair reproduce")
    res = run_cli("reproduce", "nav", *quick, timeout=300, cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"--out {out}: in use by another process (pid {proc.pid}, pymunk-fair reproduce); "
        "wait for it to end or use another folder"]
    proc.kill()
    proc.wait()
    # A run folder held by a training of its own: the sweep does not train into it.
    run = out / "nav" / "oa-s0"
    other = holder(run, "pymunk-fair train")
    res = run_cli("reproduce", "nav", *quick, timeout=300, cwd=tmp_path)
    assert res.returncode == 1
    assert f"nav/oa-s0: {run}: in use by another process (pid {other.pid}, pymunk-fair train)" \
        in res.stderr
    assert not list(run.glob("ckpt-*.pt"))

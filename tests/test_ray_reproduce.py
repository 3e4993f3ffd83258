"""`pymunk-fair reproduce --ray-address`: on a two-node Ray cluster started here, a tiny sweep
gives the weights of the same sweep with --jobs and survives a node lost mid-run; bad input
is one line."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

import torch  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from agents.cli import app  # noqa: E402
from agents.paper.reproduce import _train_and_evaluate, plan_runs  # noqa: E402

CLI = [sys.executable, "-c", "from agents.cli import main; main()"]
#: Two nav runs of 20 updates of 4 envs x 25 steps, a checkpoint after each update (all kept:
#: the test compares them), one episode per evaluation. 20 updates, so that on a fast machine
#: the run on the node that is killed is still training when the node dies.
STEPS = 2000
SETS = {"train.num_envs": 4, "train.eval_every": 0, "train.eval_episodes": 1,
        "train.checkpoint_every": 1, "train.keep_checkpoints": STEPS // 100}
TINY = ["nav", "--seeds", "1", "--variants", "OA,FA+FR", "--steps", str(STEPS), "--agents", "3",
        "--episodes", "1", *(a for key, value in SETS.items() for a in ("--set", f"{key}={value}"))]
RUNS = ("oa-s0", "fafr-s0")


def _popen(*args: str, cwd: Path | None = None) -> subprocess.Popen:
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    return subprocess.Popen([*CLI, "reproduce", *TINY, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=cwd)


def _tensors(value, path: str = "") -> dict[str, torch.Tensor]:
    """Every tensor of a checkpoint (weights, optimiser state, RNG state) by its place."""
    if isinstance(value, torch.Tensor):
        return {path: value}
    items = value.items() if isinstance(value, dict) else \
        enumerate(value) if isinstance(value, list | tuple) else ()
    return {k: t for key, v in items for k, t in _tensors(v, f"{path}/{key}").items()}


def _same_weights(a: Path, b: Path) -> bool:
    ta, tb = (_tensors(torch.load(p, map_location="cpu", weights_only=True)) for p in (a, b))
    return len(ta) > 10 and ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)


def _results(folder: Path) -> list:
    return json.loads((folder / "eval-paper.json").read_text())["results"]


def _on_node(raylet: int, sweep: Path) -> tuple[str, int] | None:
    """The run whose process is a child of the raylet ``raylet`` (a Ray worker of its node),
    and that process, by the pid in each run folder's lock file."""
    for run in RUNS:
        try:
            pid = int((sweep / run / ".lock").read_text().split()[0])
            ppid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == raylet:  # /proc/PID/stat: "pid (name) state ppid ..."
            return run, pid
    return None


def _gone(pid: int) -> bool:
    try:  # a dead process not yet reaped is a zombie
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True


def _wait(condition, what: str, *procs: subprocess.Popen) -> None:
    deadline = time.monotonic() + 240  # a bound for a busy machine, not a speed check
    while not condition():
        for proc in procs:
            assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads processes from /proc")
def test_a_sweep_on_a_two_node_cluster_matches_jobs_and_survives_a_lost_node(tmp_path,
                                                                            monkeypatch):
    from ray.cluster_utils import Cluster

    started = time.perf_counter()
    # Ray's files in a folder of this test's own: a cluster writes its address to
    # RAY_TMPDIR/ray/ray_current_cluster, where any ray.init() without an address on this
    # machine (another test's local Ray) would find it and join it. Short: Ray's sockets
    # live there.
    ray_tmp = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))
    monkeypatch.setenv("RAY_TMPDIR", str(ray_tmp))
    jobs_out, ray_out = tmp_path / "jobs", tmp_path / "ray"
    reference = _popen("--jobs", "2", "--out", str(jobs_out))  # meanwhile the cluster starts
    # The head has a CPU to spare: the lost run's retry starts there at once.
    cluster = Cluster(initialize_head=True,
                      head_node_args={"num_cpus": 2, "include_dashboard": False})
    try:
        worker = cluster.add_node(num_cpus=1)
        address = cluster.address
        # A relative --out: the tasks are given absolute folders.
        sweep = _popen("--ray-address", address, "--out", "ray", cwd=tmp_path)
        # One run per node (the tasks spread). Once the worker node's run has a checkpoint,
        # the node dies.
        raylet = worker.all_processes["raylet"][0].process.pid
        _wait(lambda: (found := _on_node(raylet, ray_out / "nav")) is not None and
              (ray_out / "nav" / found[0] / "ckpt-0000001.pt").is_file(),
              "no run trained on the worker node", sweep)
        lost_run, pid = _on_node(raylet, ray_out / "nav")
        cluster.remove_node(worker, allow_graceful=False)
        _wait(lambda: _gone(pid), "the lost run's process lives on")
        lost = ray_out / "nav" / lost_run
        assert not (lost / "final.pt").exists()  # it was mid-run
        k = len(list(lost.glob("ckpt-*.pt")))  # the checkpoints it left

        # Meanwhile: what resuming from its newest checkpoint gives without Ray, by the run
        # function itself (a resumed run plays fresh episodes: not the uninterrupted weights).
        (plan,) = [p for p in plan_runs(["nav"], tmp_path / "resumed", 1, SETS, STEPS, (3,),
                                               1)
                   if p.folder.name == lost_run]
        plan.folder.mkdir(parents=True)
        for u in range(1, k + 1):
            shutil.copy(lost / f"ckpt-{u:07d}.pt", plan.folder)
        threads = torch.get_num_threads()
        try:
            _train_and_evaluate(str(plan.folder), plan.config, [e.__dict__ for e in plan.evals])
        finally:
            torch.set_num_threads(threads)
        _, err = sweep.communicate(timeout=300)
    finally:
        cluster.shutdown()
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert sweep.returncode == 0, err
    assert err.splitlines()[0] == (f"2 runs, 0 done already, 2 to train (Ray tasks on the Ray "
                                   f"cluster at {address}, 1 CPU each)")
    _, ref_err = reference.communicate(timeout=300)
    assert reference.returncode == 0, ref_err

    # Ray ran the lost run's task again, on the head: it resumed from that checkpoint.
    (kept_run,) = set(RUNS) - {lost_run}
    kept = ray_out / "nav" / kept_run
    assert json.loads((kept / "result.json").read_text())["resumed_from"] is None
    result = json.loads((lost / "result.json").read_text())
    assert result["resumed_from"] == {"updates": k, "env_steps": 100 * k}
    assert result["env_steps"] == STEPS
    for folder in (kept, lost):
        names = {p.name for p in folder.glob("eval-*.json")}
        assert names == {"eval-paper.json", "eval-training.json", "eval-check.json"}
    # The run that kept its node is the --jobs run, bit for bit; the lost one up to that
    # checkpoint, and from there the resumed run without Ray.
    assert _same_weights(kept / "final.pt", jobs_out / "nav" / kept_run / "final.pt")
    assert _results(kept) == _results(jobs_out / "nav" / kept_run)
    for u in range(1, k + 1):
        name = f"ckpt-{u:07d}.pt"
        assert _same_weights(lost / name, jobs_out / "nav" / lost_run / name)
    assert _same_weights(lost / "final.pt", plan.folder / "final.pt")
    assert _results(lost) == _results(plan.folder)

    # The same command again: every run is done, so nothing runs (and Ray is not needed).
    again = CliRunner().invoke(app, ["reproduce", *TINY, "--ray-address", "127.0.0.1:1",
                                     "--out", str(ray_out)])
    assert again.exit_code == 0 and "2 runs, 2 done already, nothing to do" in again.stderr
    print(f"cluster sweep test: {time.perf_counter() - started:.1f}s")


@pytest.mark.parametrize("args, message", [
    (["--ray-address", "127.0.0.1:1"],
     "--ray-address 127.0.0.1:1: no Ray cluster answers there (Connection refused)"),
    (["--ray-address", ""], "--ray-address: expected HOST:PORT, auto or local"),
    (["--cpus-per-run", "2"], "--cpus-per-run 2: needs --ray-address (local runs are one "
                              "process each, --jobs of them at once)"),
    (["--ray-address", "127.0.0.1:1", "--cpus-per-run", "0"],
     "--cpus-per-run 0: expected at least 1"),
])
def test_bad_ray_options_are_one_line(tmp_path, args, message):
    out = tmp_path / "sweep"
    res = CliRunner().invoke(app, ["reproduce", *TINY, "--out", str(out), *args])
    assert res.exit_code == 2 and res.stderr.strip().splitlines() == [message]
    assert not out.exists()


def test_missing_ray_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    res = CliRunner().invoke(app, ["reproduce", *TINY, "--ray-address", "auto",
                                   "--out", str(tmp_path / "sweep")])
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [
        "--ray-address needs Ray, which is not installed: pip install 'pymunk-fair[ray]'"]

"""Rollouts on Ray actors: a real CLI run, buffers shaped like local collection, bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from cli_server import run_cli

pytest.importorskip("ray")

import pymunk_fair  # noqa: E402
from agents.config import train_config  # noqa: E402
from agents.modeling import build_model  # noqa: E402
from agents.ray_workers import RayCollector, RolloutWorker, sampling_seed  # noqa: E402
from agents.rollout import collect_rollout, concat_buffers  # noqa: E402
from pymunk_fair.vector import make_vector_env  # noqa: E402

ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
TINY = ["--set", "train.num_envs=4", "--set", "train.rollout_steps=10",
        "--set", "train.eval_every=0", "--set", "train.checkpoint_every=2"]


def cli(*args, timeout=480):  # a bound, not a speed check: Ray starts slowly on a busy machine
    return run_cli(*args, env=ENV, timeout=timeout)


def _fields(buf):
    arrays = {f"obs.{k}": v for k, v in buf.obs.items()}
    for name in ("act", "logp", "val", "rew", "active", "fin", "end", "boot", "last_value"):
        arrays[name] = getattr(buf, name)
    return arrays


def test_ray_collection_matches_local_collection_and_trains(tmp_path):
    """Two actors on one local Ray, started here so that both halves share it (a Ray start
    costs seconds; the CLI's own start and stop is run by docs/scaling.md's ``train --workers
    2`` snippet): the actors' buffers have the shapes and dtypes of local collection, from the
    same env seeds; a collector leaves running a Ray it did not start; and a real training
    run (3 updates of 4 envs x 10 steps over 2 actors) writes its counters and weights."""
    import ray

    from agents.api import prepare_training

    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc, num_envs=4, rollout_steps=6, seed=3)
    torch.manual_seed(0)
    model = build_model(sc, cfg).eval()
    envs = make_vector_env(sc, cfg.num_envs, seed=cfg.seed, workers=0)
    local, _ = collect_rollout(model, envs, envs.reset(), cfg.rollout_steps, lambda v: v)
    envs.close()
    ray.init(address="local", num_cpus=2, include_dashboard=False, configure_logging=False,
             log_to_driver=False)
    try:
        collector = RayCollector(sc, cfg, workers=2, base_seed=cfg.seed)
        try:
            remote = collector.collect(model, {"mean": 0.0, "var": 1.0, "count": 1.0},
                                       cfg.rollout_steps, update_index=0)
            again = collector.collect(model, None, cfg.rollout_steps, update_index=1)
        finally:
            collector.close()
        assert not collector.started_ray and ray.is_initialized()  # not ours to stop
        a, b = _fields(local), _fields(remote)
        assert a.keys() == b.keys()
        for key in a:
            assert a[key].shape == b[key].shape and a[key].dtype == b[key].dtype, key
        assert remote.shape == (6, 4, sc.n_agents) and again.shape == remote.shape
        for k in local.obs:  # same env seeds: the first observations are the local ones
            np.testing.assert_array_equal(remote.obs[k][0], local.obs[k][0])
        assert collector.broadcast_bytes > 0

        out = tmp_path / "run"
        sets = dict(item.split("=", 1) for item in TINY[1::2])
        prepare_training("nav2-open", out, workers=2, steps=120, sets=sets).run()
    finally:
        ray.shutdown()
    result = json.loads((out / "result.json").read_text())
    assert result["updates"] == 3 and result["env_steps"] == 3 * 4 * 10
    ckpt = torch.load(out / "ckpt-0000003.pt", weights_only=True)
    assert ckpt["train"]["workers"] == 2 and ckpt["counters"]["env_steps"] == 120
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values())


def test_worker_sampling_is_reproducible_and_env_slices_match():
    """RolloutWorker without Ray: worker w's envs continue the local env indices' streams."""
    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc, num_envs=4, rollout_steps=5, seed=1)
    torch.manual_seed(0)
    model = build_model(sc, cfg)
    state = model.state_dict()
    envs = make_vector_env(sc, 4, seed=cfg.seed)
    first = envs.reset()
    envs.close()

    def run(update):
        workers = [RolloutWorker(sc, cfg, w, 2, 2 * w, cfg.seed) for w in range(2)]
        start = {k: np.concatenate([w.first_obs()[k] for w in workers]) for k in first}
        bufs = [w.collect(state, None, cfg.rollout_steps, update) for w in workers]
        return start, concat_buffers(bufs)

    start, one = run(0)
    _, two = run(0)
    _, other = run(1)
    for k in first:
        np.testing.assert_array_equal(start[k], first[k])
    for key, value in _fields(one).items():
        np.testing.assert_array_equal(value, _fields(two)[key], err_msg=key)
    assert not np.array_equal(one.act, other.act)
    assert len({sampling_seed(0, w, u) for w in range(3) for u in range(3)}) == 9


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--workers", "3"], "train.num_envs 4 is not divisible by train.workers 3"),
        (["--workers", "-1"], "--workers -1: expected 0"),
        (["--ray-address", "auto"], "--ray-address: needs --workers"),
        (["--workers", "2", "--set", "train.env_workers=2"], "set train.env_workers=0"),
    ],
)
def test_bad_worker_counts_are_one_line_errors(tmp_path, args, fragment):
    res = cli("train", "nav2-open", "--steps", "40", "--out", str(tmp_path / "r"), *TINY, *args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], res.stderr
    assert not (tmp_path / "r").exists()


def test_unreachable_ray_address_fails_fast(tmp_path):
    # Ray alone would retry for minutes; nothing listens on port 1.
    res = cli("train", "nav2-open", "--steps", "40", "--out", str(tmp_path / "r"), *TINY,
              "--workers", "2", "--ray-address", "127.0.0.1:1", timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "--ray-address 127.0.0.1:1: no Ray cluster answers" in lines[0]


def test_missing_ray_names_the_extra(tmp_path):
    code = ("import sys; sys.modules['ray'] = None; from agents.cli import main; "
            f"sys.argv = ['pymunk-fair', 'train', 'nav2-open', '--workers', '2', '--out', "
            f"{str(tmp_path / 'r')!r}]; main()")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env=ENV)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'pymunk-fair[ray]'" in lines[0], res.stderr


def test_resume_ignores_where_rollouts_ran(tmp_path):
    """workers / ray_address say where rollouts run, not what is learned: a run resumes with
    other values, and from a checkpoint written before the fields existed."""
    from agents.checkpoint import load_checkpoint
    from agents.train import train

    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc, total_steps=80, num_envs=4, rollout_steps=10, eval_every=0,
                       checkpoint_every=1)
    train(sc, cfg, tmp_path)
    (tmp_path / "ckpt-0000002.pt").unlink()
    old = torch.load(tmp_path / "ckpt-0000001.pt", weights_only=False)
    for key in ("workers", "ray_address"):
        del old["train"][key]
    torch.save(old, tmp_path / "ckpt-0000001.pt")
    res = train(sc, cfg.model_copy(update={"ray_address": "elsewhere:6379"}), tmp_path,
                resume=True)
    assert res.updates == 2 and load_checkpoint(tmp_path)["counters"]["env_steps"] == 80

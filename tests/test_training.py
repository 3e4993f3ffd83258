"""Training: GAE, a real learning run through the CLI, kill -9 and resume, bad checkpoints."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from cli_server import run_cli

import pymunk_fair
from agents.checkpoint import FORMAT_VERSION, CheckpointError, load_checkpoint, save_checkpoint
from agents.config import train_config
from agents.train import TrainingError, train

CLI = shutil.which("pymunk-fair")
ENV = {**os.environ, "MALLOC_MMAP_THRESHOLD_": "1000000000", "MALLOC_TRIM_THRESHOLD_": "1000000000"}


def cli(*args, timeout=600):
    return run_cli(*args, env=ENV, timeout=timeout)


def test_learns_the_trivial_scenario(tmp_path):
    """Trains nav2-open with its own train block until its greedy evaluation during training
    reaches S 95 % (checked every 15 updates of 800 steps; on the 2-core CI machine it stops at
    update 105, 84k of the block's 200k steps, 32 s on one core), then checks S >= 90 % on 100
    evaluation episodes of their own."""
    out = tmp_path / "run"
    started = time.perf_counter()
    res = cli("train", "nav2-open", "--out", str(out), "--json", str(tmp_path / "train.json"),
              "--set", "train.target_success=0.95", "--set", "train.eval_every=15")
    assert res.returncode == 0, res.stderr[-2000:]
    took = time.perf_counter() - started
    ev = cli("eval", str(out), "--agents", "2", "--episodes", "100", "--json",
             str(tmp_path / "eval.json"))
    assert ev.returncode == 0, ev.stderr[-2000:]
    runs = json.loads((tmp_path / "eval.json").read_text())
    success = runs[0]["summary"]["success_mean"]
    print(f"nav2-open: trained in {took:.0f}s, eval S = {100 * success:.1f}%")
    assert runs[0]["protocol"]["episodes"] == 100
    assert success >= 0.90


def test_random_policy_does_not_pass_the_learning_bar():
    # The bar above is meaningful: an untrained policy is far below it.
    from agents.config import TrainConfig
    from agents.evaluate import evaluate_policy
    from agents.modeling import build_model
    from agents.policy import TrainedPolicy

    torch.manual_seed(0)
    sc = pymunk_fair.load_scenario("nav2-open")
    res = evaluate_policy(TrainedPolicy(build_model(sc, TrainConfig())), sc, episodes=50, seed=0)
    assert res["summary"]["success_mean"] < 0.5


def test_kill_and_resume(tmp_path):
    out = tmp_path / "run"
    # 30 updates of 8 envs x 25 steps: the kill lands between checkpoints 6 and 30.
    args = ["train", "nav2-open", "--steps", "6000", "--out", str(out),
            "--set", "train.num_envs=8", "--set", "train.checkpoint_every=3",
            "--set", "train.eval_every=0"]
    cmd = [CLI, *args] if CLI else [sys.executable, "-m", "agents.cli", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    deadline = time.time() + 240
    while time.time() < deadline and not (out / "ckpt-0000006.pt").exists():
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert (out / "ckpt-0000006.pt").exists()
    killed_at = load_checkpoint(out)  # the newest complete checkpoint, never a torn file
    assert killed_at["counters"]["updates"] < 30
    res = cli("train", *args[1:], "--resume")
    assert res.returncode == 0, res.stderr[-2000:]
    result = json.loads((out / "result.json").read_text())
    assert result["resumed_from"]["updates"] == killed_at["counters"]["updates"]
    assert result["resumed_from"]["env_steps"] == killed_at["counters"]["env_steps"]
    assert result["updates"] == 30 and result["env_steps"] == 6000
    final = load_checkpoint(out)
    assert final["train"] == killed_at["train"] and final["scenario"] == killed_at["scenario"]
    # Resuming with another config is refused in one line.
    bad = cli("train", *args[1:], "--resume", "--set", "train.learning_rate=0.1")
    assert bad.returncode == 2 and "different scenario or train config" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_bad_checkpoints(tmp_path):
    missing = cli("eval", str(tmp_path / "nope.pt"), "--agents", "2", "--episodes", "1")
    assert missing.returncode == 2 and "no such checkpoint" in missing.stderr
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(b"PK\x03\x04 not really")
    res = cli("eval", str(trunc), "--agents", "2", "--episodes", "1")
    assert res.returncode == 2 and "is truncated or not a checkpoint" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    old = tmp_path / "old.pt"
    torch.save({"format_version": FORMAT_VERSION + 1}, old)
    with pytest.raises(CheckpointError, match="format version"):
        load_checkpoint(old)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CheckpointError, match="no ckpt"):
        load_checkpoint(empty)
    res = cli("train", "nav2-open", "--out", str(empty), "--resume", "--steps", "800")
    assert res.returncode == 2 and "no ckpt" in res.stderr


class _CreatesFile:
    """Unpickling this runs code: it would create the file named in its argument."""

    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (Path.touch, (Path(self.target),))


def test_checkpoint_that_would_run_code_is_refused(tmp_path):
    target = tmp_path / "pwned"
    good = load_checkpoint(Path(__file__).resolve().parents[1] / "models" / "nav3-fafr.pt")
    evil = tmp_path / "evil.pt"
    torch.save({**{k: v for k, v in good.items() if k != "path"}, "extra": _CreatesFile(str(target))},
               evil)
    with pytest.raises(CheckpointError, match="refused"):
        load_checkpoint(evil)
    res = cli("eval", str(evil), "--agents", "3", "--episodes", "1")
    assert res.returncode == 2 and "refused" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not target.exists()


def test_atomic_save_keeps_newest(tmp_path):
    for k in range(5):
        save_checkpoint(tmp_path / f"ckpt-{k:07d}.pt", {"x": k}, keep=2)
    assert sorted(p.name for p in tmp_path.glob("*.pt")) == ["ckpt-0000003.pt", "ckpt-0000004.pt"]


def test_non_finite_loss_stops_and_keeps_last_checkpoint(tmp_path, monkeypatch):
    import agents.ppo as ppo_mod

    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc, total_steps=8000, checkpoint_every=1, eval_every=0, num_envs=8)
    calls = {"n": 0}
    real = ppo_mod.huber

    def poisoned(x, delta):
        calls["n"] += 1
        out = real(x, delta)
        return out * float("nan") if calls["n"] > 40 else out

    monkeypatch.setattr(ppo_mod, "huber", poisoned)
    with pytest.raises(TrainingError, match="non-finite loss at update") as err:
        train(sc, cfg, tmp_path)
    assert "last good checkpoint" in str(err.value)
    good = load_checkpoint(tmp_path)
    assert all(torch.isfinite(v).all() for v in good["model"].values())


def test_train_config_errors():
    sc = pymunk_fair.load_scenario("nav2-open")
    with pytest.raises(pymunk_fair.ScenarioError, match="train.epochz: unknown key"):
        train_config(sc, epochz=3)
    with pytest.raises(pymunk_fair.ScenarioError, match="train.learning_rate"):
        train_config(sc, learning_rate=-1)
    res = cli("train", "nav2-open", "--device", "tpu")
    assert res.returncode == 2 and "--device tpu" in res.stderr


def test_cuda_request_without_cuda_is_a_clear_error(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    res = cli("train", "nav2-open", "--device", "cuda", "--steps", "800", "--out", str(tmp_path / "r"))
    assert res.returncode == 2 and "CUDA is not available" in res.stderr


def test_render_with_checkpoint(tmp_path):
    sc = pymunk_fair.load_scenario("nav2-open")
    train(sc, train_config(sc, total_steps=800, eval_every=0, num_envs=8), tmp_path / "r")
    res = cli("render", "nav2-open", "--checkpoint", str(tmp_path / "r"), "--out",
              str(tmp_path / "v.gif"), "--set", "render.width=120", "--set", "render.height=120")
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / "v.gif").stat().st_size > 1000
    assert Path(tmp_path / "r" / "result.json").exists()


def test_same_seed_same_run(tmp_path):
    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc, total_steps=1600, eval_every=0, num_envs=8, torch_threads=1)
    train(sc, cfg, tmp_path / "a")
    train(sc, cfg, tmp_path / "b")
    wa, wb = load_checkpoint(tmp_path / "a")["model"], load_checkpoint(tmp_path / "b")["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    train(sc, train_config(sc, total_steps=1600, eval_every=0, num_envs=8, torch_threads=1,
                           seed=1), tmp_path / "c")
    wc = load_checkpoint(tmp_path / "c")["model"]
    assert not all(torch.equal(wa[k], wc[k]) for k in wa)


def test_cli_train_logs_and_side_by_side_eval(tmp_path):
    out = tmp_path / "oa"
    res = cli("train", "nav2-open", "--steps", "1600", "--out", str(out), "--set",
              "reward.variant=OA", "--set", "train.eval_every=1", "--set", "train.eval_episodes=4")
    assert res.returncode == 0, res.stderr[-2000:]
    events = list((out / "tb").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(out / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in ("train/policy_loss", "train/value_loss", "train/entropy", "train/approx_kl",
                "train/clip_fraction", "train/explained_variance", "train/env_steps_per_s",
                "eval/success_mean", "eval/fairness_median", "episode/success_rate",
                "episode/fairness", "episode/time_fraction", "episode/total_distance"):
        assert tag in tags, tag
    model = Path(__file__).resolve().parents[1] / "models" / "nav3-fafr.pt"
    ev = cli("eval", str(model), str(out), "--scenario", "nav3", "--agents", "3",
             "--episodes", "4", "--json", str(tmp_path / "e.json"))
    assert ev.returncode == 0, ev.stderr[-2000:]
    # Rows are labelled by checkpoint file / run folder; the JSON keeps the variant as model.
    assert "| 3 | nav3-fafr |" in ev.stdout and f"| 3 | {out.name} |" in ev.stdout
    assert "Protocol: scenario nav3, 2 x 2 arena, 25-step episodes" in ev.stdout
    runs = json.loads((tmp_path / "e.json").read_text())
    assert [r["model"] for r in runs] == ["FA+FR", "OA"]
    assert [r["label"] for r in runs] == ["nav3-fafr", out.name]


def test_team_critic_trains(tmp_path):
    """train.network.critic=team: minibatches of whole env steps, finished agents feed the
    others' values but not the losses; a short run updates every part of the model."""
    sc = pymunk_fair.load_scenario("nav3")
    cfg = train_config(sc, total_steps=600, num_envs=8, eval_every=0, checkpoint_every=1,
                       **{"network.critic": "team"})
    res = train(sc, cfg, tmp_path)
    assert res.updates == 3
    first = torch.load(tmp_path / "ckpt-0000001.pt", weights_only=True)["model"]
    last = torch.load(tmp_path / "ckpt-0000003.pt", weights_only=True)["model"]
    assert last["critic_norm.weight"].shape == (32,)  # own pooled graph + the env's mean
    for prefix in ("actor_head.", "critic_head.", "actor_encoder."):
        assert any(not torch.equal(first[k], v) for k, v in last.items() if k.startswith(prefix))
    assert all(torch.isfinite(v).all() for v in last.values())


def test_resume_across_a_schema_change_but_not_a_config_change(tmp_path):
    """A checkpoint written before a field existed resumes (the field is at its default); a
    value that differs is refused, naming it."""
    from agents.config import config_conflict

    assert config_conflict({"a": 1, "b": {"c": 2}}, {"a": 1, "b": {"c": 2, "d": 3}}) is None
    assert config_conflict({"a": 1, "b": {"c": 2}}, {"a": 1, "b": {"c": 5}}) == "b.c"
    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc, total_steps=400, num_envs=8, eval_every=0, checkpoint_every=1)
    train(sc, cfg, tmp_path)
    ckpt_path = tmp_path / "ckpt-0000002.pt"
    payload = torch.load(ckpt_path, weights_only=True)
    del payload["train"]["network"]["critic"]  # as written by a version without the field
    del payload["scenario"]["observation"]["first_goal"]
    payload.pop("format_version")
    save_checkpoint(ckpt_path, payload)
    more = train_config(sc, total_steps=600, num_envs=8, eval_every=0, checkpoint_every=1)
    with pytest.raises(TrainingError, match=r"train\.total_steps differs"):
        train(sc, more, tmp_path, resume=True)
    res = train(sc, cfg, tmp_path, resume=True)  # the same config: the check passes
    assert res.updates == 2 and res.env_steps == 400


def test_resume_refuses_another_trainers_checkpoint(tmp_path):
    from agents.train import resume_checkpoint

    sc = pymunk_fair.load_scenario("nav2-open")
    cfg = train_config(sc)
    save_checkpoint(tmp_path / "ckpt-0000001.pt", {
        "algorithm": "fen", "model": {}, "network": {}, "scenario": sc.model_dump(mode="json"),
        "train": cfg.model_dump(mode="json"), "counters": {"updates": 1, "env_steps": 1}})
    with pytest.raises(CheckpointError, match="not a MAPPO checkpoint") as err:
        resume_checkpoint(tmp_path, sc, cfg)
    assert "\n" not in str(err.value)
    assert resume_checkpoint(tmp_path, sc, cfg, algorithm="fen")["counters"]["updates"] == 1

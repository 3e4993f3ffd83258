"""Stable-Baselines3 PPO through SuperSuit (parameter sharing) on the flat-observation env."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
ss = pytest.importorskip("supersuit")

import torch  # noqa: E402

import pymunk_fair  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "nav2-open"


def _vec_env(n_copies: int, seed: int):
    env = pymunk_fair.parallel_env(SCENARIO, observation__mode="flat")
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, n_copies, num_cpus=0, base_class="stable_baselines3")
    venv.venv.reset(seed=seed)  # PPO(seed=...) would call ConcatVecEnv.seed, which is missing
    return venv


def test_supersuit_copies_are_independent():
    """Copies of one new env must not replay the same episodes (they are pickled clones)."""
    venv = _vec_env(2, seed=0)
    obs = venv.reset()  # unseeded: each copy draws from its own stream
    n = len(pymunk_fair.parallel_env(SCENARIO).possible_agents)
    assert obs.shape == (2 * n, venv.observation_space.shape[0])
    assert obs.dtype == np.float32
    assert not np.array_equal(obs[:n], obs[n:])
    fresh = _vec_env(2, seed=None)
    first = fresh.reset()
    assert not np.array_equal(first[:n], first[n:])
    venv.close()
    fresh.close()


def test_ppo_trains_saves_reloads_and_acts(tmp_path: Path):
    torch.set_num_threads(1)
    sb3.common.utils.set_random_seed(0)
    venv = _vec_env(2, seed=0)  # 2 copies x 2 agents = 4 SB3 envs
    model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, device="cpu")
    # SB3's default logger makes a folder under the system temp dir; keep it in tmp_path.
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(str(tmp_path / "sb3-log"), []))
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(total_timesteps=4096)
    assert model.num_timesteps >= 4096
    after = model.policy.state_dict()
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert any(k.startswith("action_net") for k in changed), changed
    assert any(k.startswith("value_net") for k in changed), changed

    path = tmp_path / "ppo.zip"
    model.save(path)
    venv.close()
    loaded = sb3.PPO.load(path, device="cpu")
    for k, v in loaded.policy.state_dict().items():
        assert torch.equal(v, after[k]), k

    env = pymunk_fair.parallel_env(SCENARIO, observation__mode="flat")
    obs, _ = env.reset(seed=123)
    length = env.scenario.episode.length
    steps = 0
    while env.agents:
        names = list(env.agents)
        batch = np.stack([obs[a] for a in names])
        assert batch.shape[1:] == loaded.observation_space.shape
        actions, _ = loaded.predict(batch, deterministic=True)
        for a, act in zip(names, actions.tolist(), strict=True):
            assert env.action_space(a).contains(act), (a, act)
        obs, _, terms, truncs, _ = env.step(dict(zip(names, actions.tolist(), strict=True)))
        steps += 1
        assert steps <= length, "episode did not end within episode.length"
    assert all(terms[a] or truncs[a] for a in env.possible_agents)
    assert env.episode_metrics()["episode_step"] == steps


def test_example_script_runs(tmp_path: Path):
    out = tmp_path / "model.zip"
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "sb3_ppo.py"), "--steps", "256", "--envs", "1",
         "--n-steps", "64", "--seed", "1", "--out", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert out.is_file() and out.stat().st_size > 0
    assert "success_rate" in proc.stdout and "fairness" in proc.stdout

"""Train Stable-Baselines3 PPO on a pymunk-fair scenario through SuperSuit (parameter sharing).

Every agent of every env copy is one SB3 "env": a single ``MlpPolicy`` acts for all of them.
Needs the ``sb3`` extra (``pip install -e '.[sb3]'``). Run from the repository root::

    SDL_VIDEODRIVER=dummy python examples/sb3_ppo.py --steps 4096
    python examples/sb3_ppo.py --scenario nav3 --steps 200000 --envs 8 --out runs/sb3_nav3.zip

After training it saves the model, reloads it and prints the metrics of one greedy episode.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import supersuit as ss
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

import pymunk_fair


def make_vec_env(scenario: str, n_copies: int, seed: int) -> VecEnv:
    """``n_copies`` envs x N agents as one SB3 VecEnv (flat observations: SB3 needs a Box)."""
    env = pymunk_fair.parallel_env(scenario, observation__mode="flat")
    venv = ss.pettingzoo_env_to_vec_env_v1(env)  # one sub-env per agent
    venv = ss.concat_vec_envs_v1(venv, n_copies, num_cpus=0, base_class="stable_baselines3")
    # SB3's own seeding (PPO(seed=...)) calls venv.seed(), which SuperSuit's ConcatVecEnv
    # lacks; seed the inner vector env directly instead (copy i gets seed + i).
    venv.venv.reset(seed=seed)
    with warnings.catch_warnings():  # SuperSuit's vector env has no get_attr("render_mode")
        warnings.filterwarnings("ignore", message="The `render_mode` attribute")
        return VecMonitor(venv)


def rollout(model: PPO, scenario: str, seed: int) -> dict[str, float]:
    """One greedy episode of ``model`` in a fresh env; returns the env's episode metrics."""
    env = pymunk_fair.parallel_env(scenario, observation__mode="flat")
    obs, _ = env.reset(seed=seed)
    returns = dict.fromkeys(env.agents, 0.0)
    while env.agents:
        names = list(env.agents)
        actions, _ = model.predict(np.stack([obs[a] for a in names]), deterministic=True)
        obs, rewards, _, _, _ = env.step(dict(zip(names, actions.tolist(), strict=True)))
        for a, r in rewards.items():
            returns[a] += r
    metrics = env.episode_metrics()
    metrics["mean_return"] = float(np.mean(list(returns.values())))
    env.close()
    return metrics


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="SB3 PPO on a pymunk-fair scenario via SuperSuit")
    p.add_argument("--scenario", default="nav2-open", help="bundled name or YAML path")
    p.add_argument("--steps", type=int, default=4096, help="total env steps (all agents)")
    p.add_argument("--envs", type=int, default=4, help="env copies (SB3 envs = copies x agents)")
    p.add_argument("--n-steps", type=int, default=128, help="PPO rollout length per SB3 env")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/sb3_ppo.zip"), help="model path")
    args = p.parse_args(argv)
    out: Path = args.out if args.out.suffix == ".zip" else args.out.with_name(args.out.name + ".zip")

    torch.set_num_threads(1)  # a small MLP: one thread is as fast and kinder to shared CPUs
    set_random_seed(args.seed)
    venv = make_vec_env(args.scenario, args.envs, args.seed)
    batch = args.n_steps * venv.num_envs // 4  # 4 minibatches per epoch
    model = PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=batch, verbose=1,
                device="cpu")
    model.learn(total_timesteps=args.steps)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)  # SB3 writes a zip; the name always ends in .zip here
    venv.close()
    print(f"saved {out}")

    metrics = rollout(PPO.load(out, device="cpu"), args.scenario, args.seed + 10_000)
    for key, value in metrics.items():
        print(f"{key:>18}: {value:.4g}")


if __name__ == "__main__":
    main()

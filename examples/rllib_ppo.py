"""Train PPO from RLlib on a pymunk-fair scenario, with one policy shared by every agent.

Run (CPU, a couple of minutes at most)::

    pip install -e '.[rllib]'
    python examples/rllib_ppo.py --scenario nav2-open --iterations 5 --out /tmp/rllib_ppo

The env is wrapped by RLlib's own ``ParallelPettingZooEnv``; the observation is the flat
``Box`` (``observation__mode="flat"``), which RLlib's default MLP takes as is. This uses
RLlib's new API stack (RLModule + Learner, the default in Ray 2.40+): every agent id maps to
the single module ``"shared"`` (parameter sharing). After training, the module is loaded back
from the checkpoint and drives one greedy episode in a fresh ``pymunk_fair.parallel_env``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_LEARNER_GROUP, COMPONENT_RL_MODULE
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module import RLModule
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

import pymunk_fair

ENV_NAME = "pymunk_fair_parallel"
MODULE_ID = "shared"  # the one RLModule all agents use
OVERRIDES: dict[str, Any] = {"observation__mode": "flat"}


def make_rllib_env(config: dict[str, Any]) -> ParallelPettingZooEnv:
    """Env creator for RLlib: ``config`` is RLlib's EnvContext (``env_config`` + worker info)."""
    factory = pymunk_fair.make_env_fn(config.get("scenario", "nav2-open"), **OVERRIDES)
    return ParallelPettingZooEnv(factory())


def build_config(scenario: str, seed: int, batch: int = 1000) -> PPOConfig:
    """A small CPU PPO config: no remote env runners, one local learner, one shared module."""
    register_env(ENV_NAME, make_rllib_env)
    return (
        PPOConfig()
        .framework("torch")
        .environment(ENV_NAME, env_config={"scenario": scenario})
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1)
        .learners(num_learners=0)
        .multi_agent(
            policies={MODULE_ID},
            policy_mapping_fn=lambda agent_id, episode, **kwargs: MODULE_ID,
        )
        .training(train_batch_size_per_learner=batch, minibatch_size=250, num_epochs=4, lr=3e-4)
        .debugging(seed=seed)
    )


def greedy_episode(module: RLModule, scenario: str, seed: int) -> dict[str, Any]:
    """One episode in a fresh env, each agent taking the module's most likely action."""
    env = pymunk_fair.parallel_env(scenario, **OVERRIDES)
    obs, _ = env.reset(seed=seed)
    total, steps = 0.0, 0
    infos: dict[str, Any] = {}
    while env.agents:
        names = list(obs)
        batch = torch.from_numpy(np.stack([obs[a] for a in names]))
        with torch.no_grad():
            logits = module.forward_inference({Columns.OBS: batch})[Columns.ACTION_DIST_INPUTS]
        actions = dict(zip(names, logits.argmax(dim=-1).tolist(), strict=True))
        obs, rewards, _, _, infos = env.step(actions)
        total += sum(rewards.values())
        steps += 1
    env.close()
    last = next(iter(infos.values()))
    return {"steps": steps, "return": total, "success_rate": last["success_rate"],
            "fairness": last["fairness"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="nav2-open")
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="checkpoint dir (default: tmp)")
    args = parser.parse_args()
    out = (args.out or Path(tempfile.mkdtemp(prefix="rllib_ppo_"))).resolve()

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        algo = build_config(args.scenario, args.seed).build_algo()
        for it in range(1, args.iterations + 1):
            runners = algo.train()["env_runners"]
            ret = runners.get("episode_return_mean", float("nan"))  # summed over agents
            print(f"iter {it}: episode_return_mean={ret:.3f} "
                  f"env_steps={runners['num_env_steps_sampled_lifetime']:.0f}")
        algo.save_to_path(str(out))
        logdir = Path(algo.logdir)  # Algorithm always makes an (unused) dir in ~/ray_results
        algo.stop()
        if logdir.is_dir() and not any(logdir.iterdir()):
            logdir.rmdir()
    finally:
        ray.shutdown()
    print(f"checkpoint: {out}")

    # Load only the trained module back (no Ray needed for inference).
    module = RLModule.from_checkpoint(
        out / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER / COMPONENT_RL_MODULE / MODULE_ID
    )
    print("greedy episode:", greedy_episode(module, args.scenario, args.seed + 1))


if __name__ == "__main__":
    main()

"""MAPPO on pymunk-fair through TorchRL's PettingZooWrapper (a small CPU demo).

Run (after ``pip install -e '.[torchrl]'``)::

    python examples/torchrl_mappo.py --scenario nav2-open --frames 20000 --out actor.pt

The agents share one group ("agent"), so one MLP serves every agent (parameter sharing).
The actor is decentralised and samples from a masked categorical over the 5 actions; the
critic is centralised (sees every agent's observation): MAPPO. The env runs with flat
observations, whose action mask TorchRL reads from the infos into ``("agent", "action_mask")``.

This shows the wiring, not a tuned trainer: on nav2-open, 60k frames (about 2.5 min on one
CPU thread) lift the mean episode reward from about -22 to -16; the scripted
``pymunk_fair.greedy_policy`` scores about +22. Use ``pymunk-fair train`` for real runs.
"""

from __future__ import annotations

import argparse

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase, PettingZooWrapper, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MaskedCategorical, MultiAgentMLP, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import pymunk_fair

try:  # TorchRL 0.15 renamed SyncDataCollector (single process, in-loop) to Collector
    from torchrl.collectors import Collector as SyncDataCollector

    # Our policy needs no env transforms; this only silences 0.15's InitTracker FutureWarning.
    _COLLECTOR_KW: dict[str, bool] = {"auto_register_policy_transforms": False}
except ImportError:  # TorchRL < 0.15
    from torchrl.collectors import SyncDataCollector

    _COLLECTOR_KW = {}

GROUP = "agent"  # PettingZooWrapper groups "agent_0", "agent_1", ... under "agent"


def make_env(scenario: str, seed: int, observation_mode: str = "flat") -> EnvBase:
    """The wrapped env with a per-episode reward sum at ``("agent", "episode_reward")``."""
    base = pymunk_fair.parallel_env(scenario, observation__mode=observation_mode)
    env = PettingZooWrapper(base, seed=seed)  # a ParallelEnv: detected, no flag needed
    return TransformedEnv(
        env, RewardSum(in_keys=[(GROUP, "reward")], out_keys=[(GROUP, "episode_reward")])
    )


def make_actor_critic(env: EnvBase, hidden: int = 64) -> tuple[ProbabilisticActor, TensorDictModule]:
    """Shared-parameter actor (local observations) and centralised critic (MAPPO)."""
    obs_dim = env.observation_spec[GROUP, "observation"].shape[-1]
    n_agents = env.action_spec[GROUP, "action"].shape[-1]
    n_actions = env.action_spec[GROUP, "action"].space.n
    logits = MultiAgentMLP(obs_dim, n_actions, n_agents, centralized=False, share_params=True,
                           depth=2, num_cells=hidden, activation_class=nn.Tanh)
    actor = ProbabilisticActor(
        TensorDictModule(logits, in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "logits")]),
        in_keys={"logits": (GROUP, "logits"), "mask": (GROUP, "action_mask")},
        out_keys=[(GROUP, "action")],
        distribution_class=MaskedCategorical,
        return_log_prob=True,
    )
    value = MultiAgentMLP(obs_dim, 1, n_agents, centralized=True, share_params=True,
                          depth=2, num_cells=hidden, activation_class=nn.Tanh)
    critic = TensorDictModule(value, in_keys=[(GROUP, "observation")],
                              out_keys=[(GROUP, "state_value")])
    return actor, critic


def train(env: EnvBase, actor: ProbabilisticActor, critic: TensorDictModule, frames: int,
          frames_per_batch: int, epochs: int = 4, minibatch: int = 250, lr: float = 1e-3,
          log: bool = True) -> list[dict[str, float]]:
    """PPO iterations; returns per batch the mean episode reward and the last losses."""
    keys = {"reward": (GROUP, "reward"), "done": (GROUP, "done"),
            "terminated": (GROUP, "terminated"), "value": (GROUP, "state_value"),
            "advantage": (GROUP, "advantage"), "value_target": (GROUP, "value_target")}
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
    gae.set_keys(**keys)
    # Advantages (frames, agents, 1) are normalised per agent: dim -2 is left out.
    loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.01,
                          normalize_advantage=True, normalize_advantage_exclude_dims=(-2,))
    loss_fn.set_keys(action=(GROUP, "action"), sample_log_prob=actor.log_prob_key, **keys)
    optim = torch.optim.Adam(loss_fn.parameters(), lr=lr)
    collector = SyncDataCollector(env, actor, frames_per_batch=frames_per_batch,
                                  total_frames=frames, device="cpu", **_COLLECTOR_KW)
    history: list[dict[str, float]] = []
    for i, batch in enumerate(collector):
        with torch.no_grad():
            gae(batch)  # writes advantage and value_target per agent
        flat = batch.reshape(-1)
        for _ in range(epochs):
            for idx in torch.randperm(flat.shape[0]).split(minibatch):
                parts = loss_fn(flat[idx])
                loss = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                optim.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(loss_fn.parameters(), 1.0)
                optim.step()
        collector.update_policy_weights_()
        stats = {"episode_reward": _mean_episode_reward(batch),
                 **{k: v.item() for k, v in parts.items() if k.startswith("loss_")}}
        history.append(stats)
        if log:
            print(f"batch {i}: mean episode reward {stats['episode_reward']:.3f}, "
                  f"objective {stats['loss_objective']:.4f}, critic {stats['loss_critic']:.4f}")
    collector.shutdown()
    return history


def _mean_episode_reward(batch: TensorDictBase) -> float:
    done = batch["next", GROUP, "done"]
    returns = batch["next", GROUP, "episode_reward"][done]
    return float(returns.mean()) if returns.numel() else float("nan")


def run_episode(env: EnvBase, actor: ProbabilisticActor) -> TensorDictBase:
    """One greedy episode (the mode of the masked categorical) until the env says done."""
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return env.rollout(max_steps=10_000, policy=actor, break_when_any_done=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="nav2-open")
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--frames-per-batch", type=int, default=1_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="torchrl_mappo_actor.pt")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    # Tiny tensors: extra intra-op threads only add sync cost (10-1000x slower on a busy box).
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    env = make_env(args.scenario, args.seed)
    actor, critic = make_actor_critic(env)
    train(env, actor, critic, args.frames, args.frames_per_batch)
    torch.save(actor.state_dict(), args.out)
    print(f"actor weights saved to {args.out}")
    episode = run_episode(make_env(args.scenario, args.seed + 1), actor)
    info = episode[-1]["next", GROUP, "info"]
    print(f"eval episode: {episode.shape[0]} steps, "
          f"return per agent {episode['next', GROUP, 'episode_reward'][-1].flatten().tolist()}, "
          f"success rate {float(info['success_rate'][0]):.2f}, "
          f"fairness {float(info['fairness'][0]):.3f}")


if __name__ == "__main__":
    main()

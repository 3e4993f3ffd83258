"""pymunk-fair: fair multi-agent navigation and formation on a pymunk rigid-body world.

Quick use::

    import gymnasium
    import pymunk_fair
    env = pymunk_fair.parallel_env("nav3")          # PettingZoo ParallelEnv
    obs, infos = env.reset(seed=0)
    envs = gymnasium.make_vec("pymunk_fair/nav3-v0", num_envs=8)   # Gymnasium vector env

Importing this package never imports torch, pygame or a display.
"""

from .assign import fair_assignment, optimal_assignment, random_assignment
from .env import FORMATION_INFO_KEYS, INFO_KEYS, FairNavEnv, env, parallel_env
from .fairness import fairness_index, fairness_reward, gini, jain_index
from .registry import env_id, make_env_fn, register_envs, register_gymnasium_envs
from .scenario import Scenario, ScenarioError, bundled_scenarios, load_scenario
from .trajectory import EpisodeRecord, plot_trajectory, record_episode
from .video import RecordEpisodes, greedy_policy, random_policy, record_video

__version__ = "0.1.0"

# pettingzoo.make("parallel", "pymunk_fair/nav3-v0") where PettingZoo has a registry.
register_envs()
# gymnasium.make_vec("pymunk_fair/nav3-v0", num_envs=8): pymunk_fair.gym_vector, imported then.
register_gymnasium_envs()

__all__ = [
    "EpisodeRecord",
    "FORMATION_INFO_KEYS",
    "INFO_KEYS",
    "FairNavEnv",
    "RecordEpisodes",
    "Scenario",
    "ScenarioError",
    "bundled_scenarios",
    "env",
    "env_id",
    "fair_assignment",
    "fairness_index",
    "fairness_reward",
    "gini",
    "greedy_policy",
    "jain_index",
    "load_scenario",
    "make_env_fn",
    "optimal_assignment",
    "parallel_env",
    "plot_trajectory",
    "random_assignment",
    "random_policy",
    "record_episode",
    "record_video",
    "register_envs",
    "register_gymnasium_envs",
]

"""A Gymnasium vector env over the package's vector env: ``gymnasium.make_vec``.

:class:`GymVectorEnv` is a :class:`gymnasium.vector.VectorEnv` in front of one
:class:`~pymunk_fair.vector.VectorEnv`; it adds no stepping of its own. Importing
``pymunk_fair`` registers every bundled scenario (:func:`pymunk_fair.register_gymnasium_envs`),
so::

    envs = gymnasium.make_vec("pymunk_fair/nav3-v0", num_envs=8,
                              vectorization_mode="vector_entry_point")

gives a :class:`GymVectorEnv` of 8 teams of nav3 (``scenario=`` a YAML path runs that
scenario instead; ``seed=``, ``reward=``, ``max_episode_steps=`` and scenario overrides such as
``episode__length=50`` are passed on). The choices this layer makes:

* **One sub-env is one team.** Sub-env k is env k of the package's vector env: all N agents of
  one episode. Its observation is the team's joint observation, the package's dict
  observation with a leading agent axis: ``single_observation_space`` is a
  :class:`gymnasium.spaces.Dict` of :class:`~gymnasium.spaces.Box` spaces of shape (N, ...),
  one agent's space (:func:`~pymunk_fair.env.dict_observation_space`, the PettingZoo env's)
  batched over the N agents; ``observation_space`` is that batched over the B sub-envs, the
  (B, N, ...) arrays the package's vector env returns, dtypes unchanged (float32 ``ego``,
  ``nodes``, ``edge_attr``; int64 ``edge_index``; int8 ``node_mask``, ``edge_mask``,
  ``action_mask``). The observation is always the dict one, whatever ``observation.mode``
  says, as in the package's vector env.
* **Actions.** ``single_action_space`` is ``MultiDiscrete([5] * N)`` (one discrete action per
  agent: 0 no-op, 1 +x, 2 -x, 3 +y, 4 -y), ``action_space`` the (B, N) batch of it. ``step``
  hands the actions to the package's vector env, which checks the whole array first
  (:func:`~pymunk_fair.vector.check_action_values`): a bad entry or shape raises its one-line
  ``ValueError`` and no env steps. A finished agent's action is ignored (its mask allows only
  no-op). Scenarios with continuous actions are refused with the package's one line.
* **Reward.** Gymnasium wants one reward per sub-env, shape (B,), float64. ``reward="sum"``
  (the default) gives the team's total of its agents' rewards for the step, ``"mean"`` that
  total over N (every agent counts, a finished one with its reward of 0). Sum is the default
  because the team is the sub-env: the return of a sub-env is then the team's return, the sum
  of its agents' returns, which a controller of the whole team maximises. For one scenario N
  is fixed and the two differ by the factor 1/N only; mean puts teams of different sizes on
  one scale. Either way ``infos["agent_rewards"]`` holds the package's per-agent rewards,
  (B, N) float32, unchanged; ``infos["agent_active"]`` (the agent had not finished before the
  step, so its action counted) and ``infos["agent_finished"]`` (it finished at this step)
  are the package's (B, N) bool flags. Each key comes with Gymnasium's mask ``"_" + key``,
  all true.
* **terminated / truncated** (B,) bool, from the package's per-env flags: ``terminated``: every
  agent of the team has finished (also when that happens at the time limit's step);
  ``truncated``: the time limit (``episode.length``) came with some agent unfinished. At most
  one of them is true.
* **Auto-reset: same step** (``metadata["autoreset_mode"]`` is
  :attr:`gymnasium.vector.AutoresetMode.SAME_STEP`, the package's own behaviour, unchanged).
  A sub-env whose episode ends at a step is reset inside that step: the step's reward and
  flags are those of the last step of the ended episode, while ``obs`` already holds the first
  observation of the next one. The last observation of the ended episode is in
  ``infos["final_obs"]`` (an object array of B entries: a team's observation dict, or None
  where no episode ended; mask ``infos["_final_obs"]``), and the package's episode metrics
  (``fairness``, ``success_rate``, ``time_fraction``, ... as
  :meth:`~pymunk_fair.env.FairNavEnv.episode_metrics`) are in ``infos["final_info"]``, a dict
  of (B,) float64 arrays with masks (``infos["_final_info"]``: which sub-envs ended). The next
  ``step`` acts in the new episode; there is no step that only resets.
* **Seeds** follow the package: sub-env k draws its episodes from
  ``numpy.random.default_rng(seed + 1000 k)`` (not Gymnasium's ``seed + k``), so sub-env k
  plays exactly what env k of ``make_vector_env(scenario, B, seed=seed)`` plays, and the
  same seed gives the same observations, rewards and flags bit for bit. ``reset(seed=s)``
  restarts every sub-env's stream from ``s + 1000 k``; the first ``reset()`` without a seed
  uses the seed given when the env was made (0 by default); a later ``reset()`` without a
  seed continues each sub-env's stream, as an automatic reset would, so it starts new
  episodes.
* **Not offered:** ``render()`` (render one team with ``pymunk_fair.parallel_env(scenario,
  render_mode="rgb_array")``), per-env seeds (``reset(seed=[...])``), reset options, and the
  subprocess vector env (:class:`~pymunk_fair.vector.SubprocVectorEnv`): ``workers`` is not
  an argument here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from .core import N_ACTIONS
from .env import dict_observation_space
from .scenario import Scenario
from .vector import VectorEnv, make_vector_env

__all__ = ["AGENT_INFO_KEYS", "REWARD_MODES", "GymVectorEnv", "make_gym_vector_env"]

#: How the team's per-agent rewards become the sub-env's one reward.
REWARD_MODES = ("sum", "mean")
#: The per-agent (B, N) arrays every step's infos carry (each with its mask ``"_" + key``).
AGENT_INFO_KEYS = ("agent_rewards", "agent_active", "agent_finished")


def _check_reward(reward: Any) -> str:
    if reward not in REWARD_MODES:
        raise ValueError(f"reward: expected one of {', '.join(map(repr, REWARD_MODES))}, "
                         f"got {reward!r}")
    return reward


class GymVectorEnv(gymnasium.vector.VectorEnv):
    """A :class:`gymnasium.vector.VectorEnv` whose sub-env k is team k of ``envs``, a
    :class:`~pymunk_fair.vector.VectorEnv` (the conventions are in the module docstring).

    Parameters
    ----------
    envs : the package's in-process vector env (``make_vector_env(scenario, B, seed)``);
        :func:`make_gym_vector_env` builds one from a scenario.
    reward : ``"sum"`` (default) or ``"mean"`` of the team's per-agent rewards.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, envs: VectorEnv, reward: str = "sum") -> None:
        if not isinstance(envs, VectorEnv):
            raise TypeError(
                f"GymVectorEnv: envs must be a pymunk_fair.vector.VectorEnv (in-process), got "
                f"{type(envs).__name__}; make_gym_vector_env(scenario, num_envs) builds one")
        self.reward_mode = _check_reward(reward)
        self.envs = envs
        self.num_envs = b = envs.num_envs
        self.n_agents = n = envs.n_agents
        self.scenario = envs.scenario
        self.single_observation_space = batch_space(
            dict_observation_space(envs.scenario, envs.sizes), n)
        self.observation_space = batch_space(self.single_observation_space, b)
        self.single_action_space = spaces.MultiDiscrete(np.full(n, N_ACTIONS, dtype=np.int64))
        self.action_space = batch_space(self.single_action_space, b)
        self._all = np.ones(b, dtype=bool)
        self._started = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Reset every sub-env: with ``seed``, sub-env k restarts from ``seed + 1000 k``;
        without, the first reset uses the env's seed and later ones continue each stream.
        Returns the (B, N, ...) observations and empty infos."""
        if seed is not None and (isinstance(seed, bool)
                                 or not isinstance(seed, (int, np.integer))):
            raise TypeError(f"seed: expected an int (sub-env k gets seed + 1000 k) or None, got "
                            f"{type(seed).__name__} {seed!r}")
        if options:
            raise ValueError(f"options: GymVectorEnv.reset takes no options, got {options!r}")
        super().reset(seed=seed)
        envs = self.envs
        if seed is not None or not self._started:
            if seed is not None:
                envs.seed = int(seed)
            obs = envs.reset()
        else:
            obs = envs.next_episodes()
        self._started = True
        return obs, {}

    def step(
        self, actions: Any
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with (B, N) int actions; ended sub-envs reset in this step.
        Returns obs, reward (B,) float64, terminated, truncated (B,) bool, infos."""
        if not self._started:
            raise gymnasium.error.ResetNeeded("GymVectorEnv.step: call reset() first")
        res = self.envs.step(actions)
        if self.reward_mode == "sum":
            reward = res.reward.sum(axis=1, dtype=np.float64)
        else:
            reward = res.reward.mean(axis=1, dtype=np.float64)
        truncated = res.truncated.copy()
        terminated = res.ended & ~truncated
        infos: dict[str, Any] = {}
        for key, value in zip(AGENT_INFO_KEYS, (res.reward, res.active, res.finished),
                              strict=True):
            infos[key], infos[f"_{key}"] = value, self._all.copy()
        if res.episode_metrics:
            ended = np.flatnonzero(res.ended)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for j, k in enumerate(ended.tolist()):
                final_obs[k] = {key: v[j] for key, v in res.final_obs.items()}
            final_info: dict[str, Any] = {}
            for key in res.episode_metrics[0]:
                values = np.zeros(self.num_envs, dtype=np.float64)
                values[ended] = [m[key] for m in res.episode_metrics]
                final_info[key], final_info[f"_{key}"] = values, res.ended.copy()
            infos["final_obs"], infos["_final_obs"] = final_obs, res.ended.copy()
            infos["final_info"], infos["_final_info"] = final_info, res.ended.copy()
        return res.obs, reward, terminated, truncated, infos

    def render(self) -> None:
        """Not offered; raises NotImplementedError naming what renders a team."""
        raise NotImplementedError(
            "GymVectorEnv does not render; render one team with "
            "pymunk_fair.parallel_env(scenario, render_mode='rgb_array')")

    def close_extras(self, **kwargs: Any) -> None:
        """Close the package's vector env (``close()`` calls this once; so does Gymnasium's
        ``__del__``, also for an env whose ``__init__`` refused its arguments)."""
        envs = getattr(self, "envs", None)
        if envs is not None:
            envs.close()


def make_gym_vector_env(
    scenario: str | Path | Scenario = "nav3",
    num_envs: int = 1,
    seed: int = 0,
    reward: str = "sum",
    max_episode_steps: int | None = None,
    **overrides: Any,
) -> GymVectorEnv:
    """A :class:`GymVectorEnv` of ``num_envs`` teams of ``scenario`` (bundled name, YAML path
    or :class:`~pymunk_fair.scenario.Scenario`, with ``overrides`` applied), team k seeded
    ``seed + 1000 k``; the vector entry point of the ``pymunk_fair/NAME-v0`` Gymnasium ids.
    ``max_episode_steps`` sets ``episode.length``."""
    _check_reward(reward)
    if max_episode_steps is not None:
        overrides["episode__length"] = max_episode_steps
    return GymVectorEnv(make_vector_env(scenario, num_envs, seed=seed, **overrides), reward=reward)

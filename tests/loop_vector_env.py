"""The test oracle of the vector env: B PettingZoo envs stepped one after another.

:class:`LoopVectorEnv` gives the vector env's contract (``pymunk_fair.vector``) by driving
``FairNavEnv`` objects through their public dict API only: episode ends from the
terminations and truncations, rewards of removed agents as 0, resets by hand. Each single env
is the step core with one world, so the equality tests (``tests/test_batched.py``) compare
the core at B envs, with its own auto-reset and episode bookkeeping, with B cores of one env
driven from outside. Production code never uses this loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pymunk_fair.env import FairNavEnv
from pymunk_fair.scenario import Scenario, load_scenario
from pymunk_fair.vector import OBS_KEYS, VectorStep, check_action_values


def env_observation(env: FairNavEnv) -> dict[str, np.ndarray]:
    """One env's current observations of all N agents, keyed by :data:`OBS_KEYS`."""
    b = env.obs_batch
    return {
        "ego": b.ego, "nodes": b.nodes, "node_mask": b.node_mask, "edge_index": b.edge_index,
        "edge_attr": b.edge_attr, "edge_mask": b.edge_mask, "action_mask": env.action_masks,
    }


def stack_observations(envs: list[FairNavEnv]) -> dict[str, np.ndarray]:
    """The envs' current observations stacked along a leading env axis, (B, N, ...) arrays."""
    parts = [env_observation(e) for e in envs]
    return {key: np.stack([p[key] for p in parts]) for key in OBS_KEYS}


class LoopVectorEnv:
    """``num_envs`` single envs of ``scenario`` behind the vector env's interface.

    Parameters
    ----------
    scenario : bundled name, YAML path or :class:`Scenario` (discrete actions).
    num_envs : number of envs B.
    seed : base seed; env k starts from ``seed + 1000 k``.
    **overrides : scenario overrides.
    """

    def __init__(
        self, scenario: str | Scenario, num_envs: int, seed: int = 0, **overrides: Any
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: expected at least 1, got {num_envs}")
        self.scenario = load_scenario(scenario, **overrides)
        if self.scenario.agents.action != "discrete":
            raise ValueError("LoopVectorEnv: agents.action must be discrete")
        self.envs = [FairNavEnv(self.scenario) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.n_agents = self.scenario.n_agents
        self.sizes = self.envs[0].sizes
        self.seed = seed
        self._names = self.envs[0].possible_agents
        # A formation's scripted leader (formation.landmark_motion kind leader): its action
        # never counts, as a finished agent's.
        self._scripted = np.zeros(self.n_agents, dtype=bool)
        if self.scenario.has_leader:
            self._scripted[self.scenario.formation.landmark_motion.agent] = True

    @property
    def placement_retries(self) -> int:
        return sum(e.world.placement_retries for e in self.envs)

    def reset(self) -> dict[str, np.ndarray]:
        """Reset every env (env k with seed ``seed + 1000 k``); stacked observations."""
        for k, e in enumerate(self.envs):
            e.reset(seed=self.seed + 1000 * k)
        return stack_observations(self.envs)

    def step(self, actions: Any) -> VectorStep:
        """Step every env with ``actions`` (B, N) ints in 0..4; ended envs are reset."""
        actions = check_action_values(actions, self.num_envs, self.n_agents)
        b, n = actions.shape
        reward = np.zeros((b, n), dtype=np.float32)
        active = np.zeros((b, n), dtype=bool)
        finished = np.zeros((b, n), dtype=bool)
        ended = np.zeros(b, dtype=bool)
        truncated = np.zeros(b, dtype=bool)
        ended_envs: list[FairNavEnv] = []
        metrics: list[dict[str, float]] = []
        series: list[np.ndarray] = []
        names = self._names
        for k, e in enumerate(self.envs):
            active[k] = ~e.finished & ~self._scripted
            act = actions[k]
            # Finished agents are sent no-op: their only legal action.
            _, rew, term, _, _ = e.step(
                {a: (int(act[i]) if active[k, i] else 0) for i, a in enumerate(names)}
            )
            for i, a in enumerate(names):
                # An agent removed earlier (episode.remove_finished) gets no reward entry: it
                # earns 0, as a finished agent does when it is kept.
                reward[k, i] = rew.get(a, 0.0)
            finished[k] = e.finished & active[k]
            if not e.agents:
                ended[k] = True
                truncated[k] = not all(term.values())
                ended_envs.append(e)
                metrics.append(e.episode_metrics())
                if self.scenario.targets_move:
                    series.append(e.tracking_series())
        final_obs = stack_observations(ended_envs) if ended_envs else {}
        for e in ended_envs:
            e.reset()
        return VectorStep(
            obs=stack_observations(self.envs),
            reward=reward,
            active=active,
            finished=finished,
            ended=ended,
            truncated=truncated,
            final_obs=final_obs,
            episode_metrics=metrics,
            tracking_series=series,
        )

    def close(self) -> None:
        for e in self.envs:
            e.close()

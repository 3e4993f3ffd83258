"""Many pymunk worlds stepped as one batch: the vector env over a :class:`~pymunk_fair.core.Core`.

:class:`BatchedVectorEnv` is the core with B envs plus the vector env interface (actions in
as a (B, N) integer array, stacked observations out, automatic resets). The step's maths is
the core's, the same code the PettingZoo env runs with B = 1, so results are bit for bit those
of :class:`~pymunk_fair.vector.VectorEnv` (a loop over single envs) with the same seed
(``tests/test_batched.py``). ``episode.remove_finished`` changes nothing here: a vector env
marks finished agents inactive (``VectorStep.active``) either way and they earn 0. Continuous
actions are refused (the vector envs take (B, N) integer actions).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .core import N_ACTIONS, Core, CoreField, VectorStep, check_actions
from .scenario import Scenario, load_scenario

__all__ = ["BatchedVectorEnv", "batch_supported", "check_action_values"]


def check_action_values(actions: Any, num_envs: int, n_agents: int) -> np.ndarray:
    """``actions`` as a (num_envs, n_agents) integer array with every entry in 0..4, or
    ValueError naming the first entry at fault. The whole array is checked before any env
    steps, so a bad action leaves every env as it was. Bools, floats and strings are refused,
    also inside a list (numpy would turn ``[0, True]`` into ints)."""
    if not isinstance(actions, np.ndarray):
        try:
            items = np.asarray(actions, dtype=object)
        except ValueError:  # ragged nesting
            items = None
        if items is not None and items.shape == (num_envs, n_agents):
            for idx, item in np.ndenumerate(items):
                if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, np.integer)):
                    raise ValueError(
                        f"actions[{idx[0]}, {idx[1]}]: {item!r} ({type(item).__name__}) is not "
                        f"an int in 0..{N_ACTIONS - 1} (env {idx[0]}, agent_{idx[1]})")
    actions = check_actions(actions, num_envs, n_agents)
    if actions.dtype.kind not in "iu":
        raise ValueError(f"actions: expected integers 0..{N_ACTIONS - 1}, got dtype {actions.dtype}")
    if actions.min() < 0 or actions.max() >= N_ACTIONS:
        bad = np.argwhere((actions < 0) | (actions >= N_ACTIONS))[0]
        raise ValueError(
            f"actions[{bad[0]}, {bad[1]}]: {actions[tuple(bad)]} is out of range "
            f"0..{N_ACTIONS - 1} (env {bad[0]}, agent_{bad[1]})"
        )
    return actions


def batch_supported(scenario: Scenario) -> str | None:
    """Why ``scenario`` cannot run in :class:`BatchedVectorEnv` (None when it can)."""
    if scenario.agents.action != "discrete":
        return "agents.action must be discrete"
    if scenario.n_goals < 1:
        return "the batched env needs at least one goal"
    return None


class BatchedVectorEnv:
    """``num_envs`` copies of a scenario in one :class:`~pymunk_fair.core.Core` (same
    interface and results as :class:`~pymunk_fair.vector.VectorEnv`).

    Parameters
    ----------
    scenario : bundled name, YAML path or :class:`Scenario` (discrete actions).
    num_envs : number of envs B.
    seed : base seed; env k starts from ``seed + 1000 k`` and continues its own stream.
    **overrides : scenario overrides.
    """

    def __init__(
        self, scenario: str | Scenario, num_envs: int, seed: int = 0, **overrides: Any
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: expected at least 1, got {num_envs}")
        self.scenario = sc = load_scenario(scenario, **overrides)
        reason = batch_supported(sc)
        if reason is not None:
            raise ValueError(f"BatchedVectorEnv: {reason}")
        self.core = Core(sc, num_envs)
        self.num_envs = num_envs
        self.n_agents = sc.n_agents
        self.seed = seed
        self.sizes = self.core.sizes
        self._rngs: list[np.random.Generator | None] = [None] * num_envs

    # The stacked episode state (rows are envs): the core's arrays.
    # Views of the core's (B, ...) state arrays.
    pos = CoreField(holder="core")
    finished = CoreField(holder="core")
    path_length = CoreField(holder="core")
    step_count = CoreField(holder="core")
    shape_ok = CoreField(holder="core")
    shape_since = CoreField(holder="core")

    def _reset_env(self, k: int) -> None:
        rng = self._rngs[k]
        if rng is None:
            rng = self._rngs[k] = np.random.default_rng(self.seed + 1000 * k)
        self.core.reset_env(k, rng)  # retries a placement that gives up (counted)

    @property
    def placement_retries(self) -> int:
        """Placements that gave up and were retried with the next draws, over every env and
        episode so far (each is also logged as a warning)."""
        return sum(w.placement_retries for w in self.core.worlds)

    def reset(self) -> dict[str, np.ndarray]:
        """Reset every env (env k with seed ``seed + 1000 k``); stacked observations."""
        for k in range(self.num_envs):
            self._rngs[k] = None
            self._reset_env(k)
        return self.core.obs_dict(self.core.observe())

    def step(self, actions: np.ndarray) -> VectorStep:
        """Step every env with ``actions`` (B, N) ints; ended envs are reset automatically."""
        actions = check_action_values(actions, self.num_envs, self.n_agents)
        core = self.core
        # Finished agents are sent no-op, their only legal action.
        forces = core.force_table[np.where(core.finished, 0, actions)]
        out = core.step(forces)
        ended = out.all_done | out.time_up
        truncated = ended & ~out.all_done
        obs = core.obs_dict(core.observe())
        final_obs: dict[str, np.ndarray] = {}
        metrics: list[dict[str, float]] = []
        ended_idx = np.flatnonzero(ended).tolist()
        if ended_idx:
            final_obs = {key: v[ended_idx] for key, v in obs.items()}
            fairness = core.fairness.tolist()
            for k in ended_idx:
                metrics.append(core.metrics(k, fairness[k]))
                self._reset_env(k)
                rows = slice(k, k + 1)
                for key, v in core.obs_dict(core.observe(rows), rows).items():
                    obs[key][k] = v[0]
        return VectorStep(
            obs=obs,
            reward=out.reward.astype(np.float32),
            active=out.active,
            finished=out.newly,
            ended=ended,
            truncated=truncated,
            final_obs=final_obs,
            episode_metrics=metrics,
        )

    def close(self) -> None:
        pass

"""Many envs of one scenario stepped together, with observations as stacked arrays.

:class:`VectorEnv` is what trainers use: actions come in as an ``(B, N)`` integer array and
observations go out as arrays with leading ``(B, N)`` dimensions, the same padded layout as the
PettingZoo env (``docs/observations.md``). Envs that end are reset automatically; the last
observation of an episode is kept in ``final_obs`` so a trainer can bootstrap the value of a
time-limit truncation. Env ``k`` is seeded ``seed + 1000 k`` on the first reset (the
reference's convention) and continues its own stream afterwards, so a vector run is
reproducible from one seed.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any

import numpy as np

from .batched import BatchedVectorEnv, batch_supported, check_action_values
from .core import OBS_KEYS, VectorStep
from .env import FairNavEnv
from .scenario import Scenario, load_scenario

__all__ = ["OBS_KEYS", "SubprocVectorEnv", "VectorEnv", "VectorStep", "make_vector_env"]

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


class VectorEnv:
    """``num_envs`` copies of a scenario stepped in one process.

    Parameters
    ----------
    scenario : bundled name, YAML path or :class:`Scenario` (``observation.mode`` must be dict
        and actions discrete).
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
            raise ValueError("VectorEnv: agents.action must be discrete")
        self.envs = [FairNavEnv(self.scenario) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.n_agents = self.scenario.n_agents
        self.seed = seed
        self._names = self.envs[0].possible_agents

    @property
    def sizes(self):
        return self.envs[0].sizes

    def reset(self) -> dict[str, np.ndarray]:
        """Reset every env (env k with seed ``seed + 1000 k``); stacked observations."""
        for k, e in enumerate(self.envs):
            e.reset(seed=self.seed + 1000 * k)
        return stack_observations(self.envs)

    def step(self, actions: np.ndarray) -> VectorStep:
        """Step every env with ``actions`` (B, N) ints in 0..4; ended envs are reset
        automatically. The whole array is checked first: a bad entry raises ValueError naming
        it and no env steps."""
        actions = check_action_values(actions, self.num_envs, self.n_agents)
        b, n = actions.shape
        reward = np.zeros((b, n), dtype=np.float32)
        active = np.zeros((b, n), dtype=bool)
        finished = np.zeros((b, n), dtype=bool)
        ended = np.zeros(b, dtype=bool)
        truncated = np.zeros(b, dtype=bool)
        ended_envs: list[FairNavEnv] = []
        metrics: list[dict[str, float]] = []
        names = self._names
        for k, e in enumerate(self.envs):
            active[k] = ~e.finished
            act = actions[k]
            # Finished agents are sent no-op: their only legal action.
            _, rew, term, trunc, _ = e.step(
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
        )

    def close(self) -> None:
        for e in self.envs:
            e.close()


def _worker(conn, scenario: Scenario, num_envs: int, seed: int) -> None:
    """Subprocess loop: owns an in-process vector env and answers reset / step / close."""
    envs = make_vector_env(scenario, num_envs, seed=seed)
    try:
        while True:
            cmd, payload = conn.recv()
            if cmd == "reset":
                conn.send(envs.reset())
            elif cmd == "step":
                conn.send(envs.step(payload))
            else:
                break
    except (EOFError, KeyboardInterrupt):  # the parent went away
        pass
    finally:
        envs.close()
        conn.close()


class SubprocVectorEnv:
    """:class:`VectorEnv` split over ``workers`` subprocesses (same results, same seeds).

    Env k is still seeded ``seed + 1000 k`` whatever the number of workers, so a run gives
    the same trajectories in-process and with subprocesses.
    """

    def __init__(
        self, scenario: str | Scenario, num_envs: int, seed: int = 0, workers: int = 2,
        **overrides: Any,
    ) -> None:
        if not 1 <= workers <= num_envs:
            raise ValueError(f"workers: expected 1..num_envs ({num_envs}), got {workers}")
        self.scenario = load_scenario(scenario, **overrides)
        self.num_envs = num_envs
        self.n_agents = self.scenario.n_agents
        bounds = np.linspace(0, num_envs, workers + 1).astype(int)
        ctx = mp.get_context("spawn")  # no fork after torch/OpenMP threads exist
        self._conns = []
        self._procs = []
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, self.scenario, int(hi - lo),
                                                     seed + 1000 * int(lo)), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        self._bounds = bounds
        self.sizes = FairNavEnv(self.scenario).sizes

    def reset(self) -> dict[str, np.ndarray]:
        for c in self._conns:
            c.send(("reset", None))
        parts = [c.recv() for c in self._conns]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def step(self, actions: np.ndarray) -> VectorStep:
        actions = check_action_values(actions, self.num_envs, self.n_agents)
        for c, lo, hi in zip(self._conns, self._bounds[:-1], self._bounds[1:], strict=True):
            c.send(("step", actions[lo:hi]))
        parts: list[VectorStep] = [c.recv() for c in self._conns]
        finals = [p.final_obs for p in parts if p.final_obs]
        return VectorStep(
            obs={k: np.concatenate([p.obs[k] for p in parts]) for k in parts[0].obs},
            reward=np.concatenate([p.reward for p in parts]),
            active=np.concatenate([p.active for p in parts]),
            finished=np.concatenate([p.finished for p in parts]),
            ended=np.concatenate([p.ended for p in parts]),
            truncated=np.concatenate([p.truncated for p in parts]),
            final_obs={k: np.concatenate([f[k] for f in finals]) for k in finals[0]}
            if finals else {},
            episode_metrics=[m for p in parts for m in p.episode_metrics],
        )

    def close(self) -> None:
        for c in self._conns:
            try:
                c.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self._procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()

    def __del__(self) -> None:
        if getattr(self, "_procs", None) and any(p.is_alive() for p in self._procs):
            self.close()


def make_vector_env(
    scenario: str | Scenario,
    num_envs: int,
    seed: int = 0,
    workers: int = 0,
    batched: bool | None = None,
    **overrides: Any,
) -> VectorEnv | BatchedVectorEnv | SubprocVectorEnv:
    """The fastest vector env for the job; every choice gives the same results, bit for bit.

    ``workers=0``: in-process, :class:`~pymunk_fair.batched.BatchedVectorEnv` (one batch of
    numpy work per step) when ``batched`` is True, or None (auto) with at least 2 envs and a
    scenario it supports; otherwise :class:`VectorEnv` (a loop over single envs).
    ``workers >= 1``: :class:`SubprocVectorEnv`, each subprocess choosing the same way.
    """
    if workers:
        return SubprocVectorEnv(scenario, num_envs, seed=seed, workers=workers, **overrides)
    resolved = load_scenario(scenario, **overrides)
    reason = batch_supported(resolved)
    if batched is None:
        batched = reason is None and num_envs >= 2
    elif batched and reason is not None:
        raise ValueError(f"batched vector env: {reason}")
    if batched:
        return BatchedVectorEnv(resolved, num_envs, seed=seed)
    return VectorEnv(resolved, num_envs, seed=seed)

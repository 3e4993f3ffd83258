"""The vector env: B envs of one scenario stepped together, observations as stacked arrays.

There is one vector env, :class:`VectorEnv`: the step core (:class:`~pymunk_fair.core.Core`)
holding B >= 1 worlds, plus automatic resets. The PettingZoo env is the same core with B = 1,
so env k of a vector env gives bit for bit what a ``FairNavEnv`` seeded alike gives.
:class:`SubprocVectorEnv` splits the B envs over worker processes, each running a
:class:`VectorEnv`, with the same results. Both satisfy :class:`VectorEnvironment`, the
interface trainers and the evaluator program against; :func:`make_vector_env` resolves the
scenario once and builds one of them.

The contract (:meth:`VectorEnvironment.step` returns a :class:`VectorStep`):

* ``reset()`` resets env k with ``numpy.random.default_rng(seed + 1000 k)``; every later
  episode of env k draws from the same generator, so a run is reproducible from one seed and
  does not depend on the number of workers.
* ``step(actions)`` takes a (B, N) integer array with entries in 0..4 (no-op, +x, -x, +y,
  -y). The whole array is checked before any env steps; a bad entry raises ``ValueError``
  naming it. A finished agent's action is ignored (it only no-ops).
* An env whose episode ends at a step (every agent finished, or the time limit) is reset
  inside that step: ``obs`` holds its next episode's first observations, ``final_obs`` the
  last observations of the ended episode and ``episode_metrics`` its metrics.
* Actions are discrete only: a scenario with ``agents.action: continuous`` is refused with
  one line (step continuous agents with :func:`pymunk_fair.parallel_env`).
"""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .core import N_ACTIONS, OBS_KEYS, Core, CoreField
from .observation import GraphSizes
from .scenario import Scenario, load_scenario

__all__ = [
    "OBS_KEYS",
    "SubprocVectorEnv",
    "VectorEnv",
    "VectorEnvironment",
    "VectorStep",
    "check_action_values",
    "make_vector_env",
]


@dataclass
class VectorStep:
    """What a vector env's ``step`` returns, for B envs of N agents (E = ``ended.sum()``).

    obs : dict keyed by :data:`OBS_KEYS` of (B, N, ...) arrays, the next observations (the
        PettingZoo env's dict observation stacked; dtypes as there: float32 ``ego``,
        ``nodes``, ``edge_attr``; int8 masks; int64 ``edge_index``). For an env that ended at
        this step: the first observations of its next episode.
    reward : (B, N) float32, each agent's reward for this step (0 for an agent that had
        finished before it).
    active : (B, N) bool, the agent had not finished before this step (its action counted).
    finished : (B, N) bool, the agent finished at this step.
    ended : (B,) bool, the env's episode ended at this step (all finished or time limit).
    truncated : (B,) bool, it ended by the time limit with some agent unfinished (bootstrap
        the value of its final observation).
    final_obs : dict keyed by :data:`OBS_KEYS` of (E, N, ...) arrays, the last observations
        of the ended episodes in env order; ``{}`` when no env ended.
    episode_metrics : E dicts, each ended episode's metrics in env order (the keys of
        :meth:`~pymunk_fair.env.FairNavEnv.episode_metrics`).
    tracking_series : with moving targets, E arrays: each ended episode's tracking error at
        every state, (steps + 1,) float64 (:meth:`~pymunk_fair.env.FairNavEnv.tracking_series`);
        otherwise ``[]``.
    """

    obs: dict[str, np.ndarray]
    reward: np.ndarray
    active: np.ndarray
    finished: np.ndarray
    ended: np.ndarray
    truncated: np.ndarray
    final_obs: dict[str, np.ndarray]
    episode_metrics: list[dict[str, float]] = field(default_factory=list)
    tracking_series: list[np.ndarray] = field(default_factory=list)


@runtime_checkable
class VectorEnvironment(Protocol):
    """The interface of a vector env (:class:`VectorEnv`, :class:`SubprocVectorEnv`).

    num_envs : B; n_agents : N; sizes : the padded graph sizes of the observations;
    scenario : the resolved scenario every env runs.
    """

    num_envs: int
    n_agents: int
    sizes: GraphSizes
    scenario: Scenario

    @property
    def placement_retries(self) -> int:
        """Placements that gave up and were retried, over every env and episode so far."""
        ...

    def reset(self) -> dict[str, np.ndarray]:
        """Reset every env (env k from seed ``seed + 1000 k``); (B, N, ...) observations."""
        ...

    def step(self, actions: Any) -> VectorStep:
        """Step every env with (B, N) int actions; ended envs are reset automatically."""
        ...

    def close(self) -> None:
        """Release the envs (worker processes, if any)."""
        ...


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
    actions = np.asarray(actions)
    if actions.shape != (num_envs, n_agents):
        raise ValueError(f"actions: shape {actions.shape}, expected ({num_envs}, {n_agents})")
    if actions.dtype.kind not in "iu":
        raise ValueError(f"actions: expected integers 0..{N_ACTIONS - 1}, got dtype {actions.dtype}")
    if actions.min() < 0 or actions.max() >= N_ACTIONS:
        bad = np.argwhere((actions < 0) | (actions >= N_ACTIONS))[0]
        raise ValueError(
            f"actions[{bad[0]}, {bad[1]}]: {actions[tuple(bad)]} is out of range "
            f"0..{N_ACTIONS - 1} (env {bad[0]}, agent_{bad[1]})"
        )
    return actions


def _check_scenario(scenario: Any, who: str) -> Scenario:
    """``scenario`` if it is a resolved :class:`Scenario` the vector env can run, else a
    one-line error naming what is wrong."""
    if not isinstance(scenario, Scenario):
        raise TypeError(
            f"{who}: scenario must be a resolved Scenario, got {type(scenario).__name__} "
            f"{scenario!r}; make_vector_env(name_or_path, num_envs) loads one")
    if scenario.agents.action != "discrete":
        raise ValueError(
            f"agents.action: the vector env takes discrete actions ((B, N) ints in "
            f"0..{N_ACTIONS - 1}), got {scenario.agents.action!r}; step continuous agents "
            f"with pymunk_fair.parallel_env")
    return scenario


class VectorEnv:
    """``num_envs`` envs of ``scenario`` in one :class:`~pymunk_fair.core.Core` (the contract
    is in the module docstring and :class:`VectorEnvironment`).

    Parameters
    ----------
    scenario : a resolved :class:`Scenario` (discrete actions); :func:`make_vector_env` takes
        a name or path.
    num_envs : number of envs B (at least 1).
    seed : base seed; env k starts from ``seed + 1000 k`` and continues its own stream.

    ``episode.remove_finished`` changes nothing here: a vector env marks finished agents
    inactive (``VectorStep.active``) either way and they earn 0.
    """

    def __init__(self, scenario: Scenario, num_envs: int, seed: int = 0) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs: expected at least 1, got {num_envs}")
        self.scenario = sc = _check_scenario(scenario, "VectorEnv")
        self.core = Core(sc, num_envs)
        self.num_envs = num_envs
        self.n_agents = sc.n_agents
        self.seed = seed
        self.sizes = self.core.sizes
        self._rngs: list[np.random.Generator | None] = [None] * num_envs

    # Views of the core's (B, ...) state arrays (rows are envs).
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
        self._rngs[:] = [None] * self.num_envs
        return self.next_episodes()

    def next_episodes(self) -> dict[str, np.ndarray]:
        """Start a new episode in every env, each continuing its own generator as its
        automatic reset does (an env not reset yet starts from ``seed + 1000 k``); stacked
        observations."""
        for k in range(self.num_envs):
            self._reset_env(k)
        return self.core.obs_dict(self.core.observe(rngs=self._rngs))

    def step(self, actions: Any) -> VectorStep:
        """Step every env with ``actions`` (B, N) ints; ended envs are reset automatically."""
        actions = check_action_values(actions, self.num_envs, self.n_agents)
        core = self.core
        # Finished agents are sent no-op, their only legal action.
        forces = core.action_forces(actions)
        out = core.step(forces)
        ended = out.all_done | out.time_up
        truncated = ended & ~out.all_done
        obs = core.obs_dict(core.observe(rngs=self._rngs))
        final_obs: dict[str, np.ndarray] = {}
        metrics: list[dict[str, float]] = []
        series: list[np.ndarray] = []
        ended_idx = np.flatnonzero(ended).tolist()
        if ended_idx:
            final_obs = {key: v[ended_idx] for key, v in obs.items()}
            fairness = core.fairness.tolist()
            for k in ended_idx:
                metrics.append(core.metrics(k, fairness[k]))
                if core.tracking:
                    series.append(np.array(core.tracking_series[k], dtype=np.float64))
                self._reset_env(k)
                rows = slice(k, k + 1)
                batch = core.observe(rows, self._rngs[k : k + 1])
                for key, v in core.obs_dict(batch, rows).items():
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
            tracking_series=series,
        )

    def close(self) -> None:
        """Nothing to release (the worlds are plain objects)."""


def _worker(conn, scenario: Scenario, num_envs: int, seed: int) -> None:
    """Subprocess loop: owns a :class:`VectorEnv` and answers reset / step / get / close."""
    envs = VectorEnv(scenario, num_envs, seed=seed)
    try:
        while True:
            cmd, payload = conn.recv()
            if cmd == "reset":
                conn.send(envs.reset())
            elif cmd == "step":
                conn.send(envs.step(payload))
            elif cmd == "get":
                conn.send(getattr(envs, payload))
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

    Parameters
    ----------
    scenario : a resolved :class:`Scenario` (discrete actions).
    num_envs : number of envs B.
    seed : base seed.
    workers : number of subprocesses, 1..num_envs; worker w holds a contiguous block of envs.
    """

    def __init__(self, scenario: Scenario, num_envs: int, seed: int = 0, workers: int = 2) -> None:
        if not 1 <= workers <= num_envs:
            raise ValueError(f"workers: expected 1..num_envs ({num_envs}), got {workers}")
        self.scenario = _check_scenario(scenario, "SubprocVectorEnv")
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
        self.sizes: GraphSizes = self._get(self._conns[0], "sizes")

    @staticmethod
    def _get(conn, name: str) -> Any:
        conn.send(("get", name))
        return conn.recv()

    @property
    def placement_retries(self) -> int:
        """Placements that gave up and were retried, summed over the workers' envs."""
        return sum(self._get(c, "placement_retries") for c in self._conns)

    def reset(self) -> dict[str, np.ndarray]:
        """Reset every env (env k with seed ``seed + 1000 k``); stacked observations."""
        for c in self._conns:
            c.send(("reset", None))
        parts = [c.recv() for c in self._conns]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def step(self, actions: Any) -> VectorStep:
        """Step every env with ``actions`` (B, N) ints; ended envs are reset automatically."""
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
            tracking_series=[a for p in parts for a in p.tracking_series],
        )

    def close(self) -> None:
        """Stop the worker processes."""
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
    **overrides: Any,
) -> VectorEnv | SubprocVectorEnv:
    """``num_envs`` envs of ``scenario`` (bundled name, YAML path or :class:`Scenario`, with
    ``overrides`` applied), env k seeded ``seed + 1000 k``.

    The scenario is resolved here, once, and the resolved :class:`Scenario` is handed down.
    ``workers=0``: in-process, a :class:`VectorEnv`; ``workers >= 1``: a
    :class:`SubprocVectorEnv` over that many processes. Both give the same results, bit for
    bit, and satisfy :class:`VectorEnvironment`.
    """
    resolved = load_scenario(scenario, **overrides)
    if workers:
        return SubprocVectorEnv(resolved, num_envs, seed=seed, workers=workers)
    return VectorEnv(resolved, num_envs, seed=seed)

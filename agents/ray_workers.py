"""Rollout collection on Ray actors (``pymunk-fair train --workers N [--ray-address ADDR]``).

Each :class:`RolloutWorker` actor owns ``num_envs / N`` envs and a CPU copy of the policy. Once
per update the driver's :class:`RayCollector` puts the weights in Ray's object store (one
``ray.put``), every actor loads them, collects ``rollout_steps`` steps with
:func:`agents.rollout.collect_rollout` and sends its buffer back; the driver joins the buffers
along the env axis, so the trainer sees exactly what in-process collection of ``num_envs``
envs gives it. Only the learner's update runs in the driver.

Seeds: worker ``w`` holds the global envs ``w*E .. w*E+E-1`` (``E`` envs per worker), and env
``k`` is seeded ``seed + 1000 k`` as in-process, so the env streams are the in-process ones.
Actions are sampled from a torch generator per (run seed, worker, update), so a run is
reproducible for a fixed worker count (but differs from in-process collection, which samples
from torch's global RNG).
"""

from __future__ import annotations

import pickle
from typing import Any

import numpy as np
import torch

from pymunk_fair.scenario import Scenario
from pymunk_fair.vector import make_vector_env

from .config import RAY_MISSING, TrainConfig, split_envs
from .modeling import build_model
from .ray_cluster import check_reachable as _check_reachable
from .rollout import RolloutBuffer, collect_rollout, concat_buffers
from .running_stats import RunningMeanStd

try:
    import ray
except ImportError:  # the [ray] extra is optional
    ray = None

__all__ = ["RayCollector", "RolloutWorker", "sampling_seed"]

def sampling_seed(seed: int, worker: int, update: int) -> int:
    """Seed of worker ``worker``'s action sampling at update ``update`` of a run seeded ``seed``."""
    words = np.random.SeedSequence([seed % 2**64, worker, update]).generate_state(2)
    return int(words[0]) << 32 | int(words[1])


def _denormaliser(value_norm: dict[str, float] | None):
    """The trainer's ``denormalise`` from a ``RunningMeanStd.state_dict()`` (None: identity)."""
    if value_norm is None:
        return lambda v: v
    norm = RunningMeanStd()
    norm.load_state_dict(value_norm)
    return lambda v: v * norm.std + norm.mean


class RolloutWorker:
    """A Ray actor's state: envs ``env_offset .. env_offset + num_envs - 1`` and a policy copy.

    Usable without Ray too (a plain object), which is how the tests compare it with local
    collection.
    """

    def __init__(
        self, scenario: Scenario, cfg: TrainConfig, worker_index: int, num_envs: int,
        env_offset: int, base_seed: int,
    ) -> None:
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        self.cfg = cfg
        self.worker_index = worker_index
        self.model = build_model(scenario, cfg).eval()
        # Env k of the whole run is seeded base_seed + 1000 k, as make_vector_env does locally.
        self.envs = make_vector_env(scenario, num_envs, seed=base_seed + 1000 * env_offset,
                                    workers=0)
        self.obs = self.envs.reset()
        self.state: np.ndarray | None = None  # a recurrent policy's state, rollout to rollout

    def first_obs(self) -> dict[str, np.ndarray]:
        """The observations the next rollout starts from."""
        return self.obs

    def collect(
        self, state_dict: dict[str, torch.Tensor], value_norm: dict[str, float] | None,
        t_len: int, update_index: int,
    ) -> RolloutBuffer:
        """Load the broadcast weights, collect ``t_len`` steps, return the buffer."""
        self.model.load_state_dict(state_dict)
        self.model.eval()
        gen = torch.Generator().manual_seed(
            sampling_seed(self.cfg.seed, self.worker_index, update_index))
        buffer, self.obs = collect_rollout(self.model, self.envs, self.obs, t_len,
                                           _denormaliser(value_norm), "cpu", generator=gen,
                                           state=self.state)
        self.state = buffer.final_state
        return buffer

    def close(self) -> None:
        self.envs.close()


class RayCollector:
    """The driver's side: ``workers`` RolloutWorker actors and one gather per update.

    Connects to ``address`` (``auto`` or ``HOST:PORT``) when given, else starts a local Ray
    with ``workers`` CPUs; an already initialised Ray is used as it is. ``close()`` kills the
    actors and shuts Ray down if this collector started it.
    """

    def __init__(
        self, scenario: Scenario, cfg: TrainConfig, workers: int, base_seed: int,
        address: str | None = None,
    ) -> None:
        if ray is None:
            raise RuntimeError(RAY_MISSING)
        per_worker = split_envs(cfg.num_envs, workers)
        self.workers = workers
        self.started_ray = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True,
                                      "configure_logging": False}
            if address:
                _check_reachable(address)
                ray.init(address=address, **kwargs)
            else:
                # "local": a Ray of our own even where a cluster started with `ray start` runs
                # on this machine (ray.init() would join it and refuse num_cpus).
                ray.init(address="local", num_cpus=workers, **kwargs)
            self.started_ray = True
        # One CPU each, spread over the cluster's nodes where there are several.
        actor_cls = ray.remote(num_cpus=1, scheduling_strategy="SPREAD")(RolloutWorker)
        try:
            self.actors = [
                actor_cls.remote(scenario, cfg, w, per_worker, w * per_worker, base_seed)
                for w in range(workers)
            ]
            # Fail here, with the actor's error, rather than at the first update.
            ray.get([a.first_obs.remote() for a in self.actors])
        except Exception:
            self.close()
            raise
        self.broadcast_bytes = 0

    def collect(
        self, model: torch.nn.Module, value_norm: dict[str, float] | None, t_len: int,
        update_index: int,
    ) -> RolloutBuffer:
        """Broadcast ``model``'s weights, collect on every actor, join the buffers."""
        state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
        if not self.broadcast_bytes:
            self.broadcast_bytes = len(pickle.dumps(state))
        ref = ray.put(state)
        parts = ray.get([a.collect.remote(ref, value_norm, t_len, update_index)
                         for a in self.actors])
        return concat_buffers(parts)

    def close(self) -> None:
        for a in getattr(self, "actors", []):
            try:
                ray.kill(a)
            except Exception:  # noqa: BLE001 - already gone
                pass
        self.actors = []
        if self.started_ray and ray.is_initialized():
            ray.shutdown()
        self.started_ray = False

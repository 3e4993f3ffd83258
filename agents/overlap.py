"""Rollouts collected in a subprocess while the update runs (``train.overlap: true``).

On two cores the trainer either collects or updates, so one core idles. Here a subprocess
owns the envs and a CPU copy of the policy (a :class:`agents.ray_workers.RolloutWorker`, the
same object the Ray actors run) and collects the next rollout while the training process
updates on the last one. The price is a policy one update old: the rollout used by update
``k + 1`` was collected with the weights after update ``k - 1`` (the first two with the initial
weights). PPO's importance ratio is taken against the policy that collected the rollout, so
the losses stay correct; only the data is one update staler.

Seeds are those of Ray collection with one worker: env ``k`` seeded ``seed + 1000 k`` as
in-process, actions sampled from a generator per (run seed, update), so an overlapped run is
reproducible, but it does not give the weights of a synchronous run.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any

import torch

from pymunk_fair.scenario import Scenario

from .config import TrainConfig
from .rollout import RolloutBuffer

__all__ = ["CollectorError", "OverlapCollector"]


class CollectorError(RuntimeError):
    """The collecting subprocess failed or died; one-line message."""


def _serve(conn: Any, scenario: Scenario, cfg: TrainConfig, base_seed: int) -> None:
    """The subprocess: build the worker, then collect one rollout per request until None."""
    try:
        from .ray_workers import RolloutWorker

        worker = RolloutWorker(scenario, cfg, 0, cfg.num_envs, 0, base_seed)
    except Exception as exc:  # noqa: BLE001 - reported to the trainer as one line
        conn.send(("error", f"{type(exc).__name__}: {exc}".splitlines()[0]))
        return
    conn.send(("ready", None))
    try:
        while (msg := conn.recv()) is not None:
            weights, value_norm, t_len, update_index = msg
            state = {k: torch.from_numpy(v) for k, v in weights.items()}
            conn.send(("buffer", worker.collect(state, value_norm, t_len, update_index)))
    except Exception as exc:  # noqa: BLE001
        conn.send(("error", f"{type(exc).__name__}: {exc}".splitlines()[0]))
    finally:
        worker.close()


class OverlapCollector:
    """The trainer's side: the collecting subprocess and the rollout in flight.

    Same interface as :class:`agents.ray_workers.RayCollector`: ``collect(model, value_norm,
    t_len, update_index)`` returns a rollout of all ``cfg.num_envs`` envs, and ``close()``.
    """

    def __init__(self, scenario: Scenario, cfg: TrainConfig, base_seed: int) -> None:
        ctx = mp.get_context("spawn")  # no fork after torch/OpenMP threads exist
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, scenario, cfg, base_seed),
                                daemon=True)
        self.proc.start()
        child.close()
        self.in_flight = False
        self._receive("ready")

    def _receive(self, kind: str) -> Any:
        try:
            got, payload = self.conn.recv()
            self.in_flight = False
        except EOFError:
            self.in_flight = False
            self.close()
            raise CollectorError("train.overlap: the collecting subprocess died") from None
        if got == "error":
            self.close()
            raise CollectorError(f"train.overlap: the collecting subprocess failed: {payload}")
        assert got == kind, (got, kind)
        return payload

    def _start(self, model: torch.nn.Module, value_norm: dict[str, float] | None,
               t_len: int, update_index: int) -> None:
        # Numpy arrays, pickled by value as send() returns (torch tensors would go through
        # torch's shared-memory reductions).
        weights = {k: v.detach().cpu().numpy() for k, v in model.state_dict().items()}
        self.conn.send((weights, value_norm, t_len, update_index))
        self.in_flight = True

    def collect(self, model: torch.nn.Module, value_norm: dict[str, float] | None,
                t_len: int, update_index: int) -> RolloutBuffer:
        """The rollout in flight (collected with the weights of the previous call; the first
        call collects one with ``model``'s weights first), after starting the next one with
        ``model``'s current weights."""
        if not self.in_flight:
            self._start(model, value_norm, t_len, update_index)
        buffer = self._receive("buffer")
        self._start(model, value_norm, t_len, update_index + 1)
        return buffer

    def close(self) -> None:
        """Stop the subprocess (a rollout still in flight is dropped)."""
        try:
            if self.in_flight and self.proc.is_alive():
                self.conn.recv()
            self.in_flight = False
            if self.proc.is_alive():
                self.conn.send(None)
        except (EOFError, OSError, BrokenPipeError):
            pass
        self.proc.join(timeout=10)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join()
        self.conn.close()


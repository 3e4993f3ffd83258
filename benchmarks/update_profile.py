"""Where a training update's time goes: the recipe (``pymunk-fair train SCENARIO``) run for a
few updates with a timer around each part of the update cycle.

The parts (wall seconds per update, and their share of the update cycle):

* ``env step``: :meth:`pymunk_fair.vector.VectorEnv.step` (physics, rewards, assignment,
  observations, automatic resets) during rollout collection;
* ``rollout inference``: the policy's forward pass per rollout step (``ActorCritic.step``) and
  the value of the last observation;
* ``rollout data``: observations turned into tensors for that pass (``flat_agents_to_torch``);
* ``rollout other``: the rest of :func:`agents.rollout.collect_rollout` (action sampling,
  buffer writes);
* ``GAE``: :func:`agents.ppo.compute_gae`;
* ``PPO forward``: the learner's network forward and loss per minibatch (the ``forward``
  callable and :func:`agents.ppo.ppo_loss`);
* ``PPO backward``: ``loss.backward()``;
* ``optimiser``: gradient clip and Adam step;
* ``minibatch data``: the rest of :func:`agents.ppo.run_epochs` (shuffling, building each
  minibatch's tensors and graph batch);
* ``evaluation``: the greedy evaluations during training (:func:`agents.evaluate.evaluate_policy`);
* ``checkpoint``: writing checkpoints;
* ``other``: everything else of the loop (value normalisation, statistics, logging).

Timers are ``time.perf_counter`` wrappers installed on these functions (no sampling profiler:
its overhead is larger on the Python-heavy env than on torch's C++ kernels, which would skew
the shares). The evaluation and checkpoint intervals are the recipe's, so their cost is
amortised as in a real run when ``--updates`` is a multiple of them.

Usage::

    python benchmarks/update_profile.py --scenario nav3 --updates 50 [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

import agents.evaluate
import agents.ppo
import agents.rollout
import agents.train
from agents.config import train_config
from agents.networks import ActorCritic
from pymunk_fair.scenario import load_scenario
from pymunk_fair.vector import VectorEnv

TOTALS: dict[str, float] = defaultdict(float)
#: Parts whose nested calls (the evaluation's env steps and forward passes) count as theirs.
WHOLE = ("evaluation", "checkpoint")
_ACTIVE: list[str] = []


def _timed(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` with its wall time added to ``TOTALS[name]``; time spent in nested timed calls
    is subtracted from the outer one, so that the parts add up to the whole."""

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if _ACTIVE and _ACTIVE[-1] in WHOLE:
            return fn(*args, **kwargs)  # inside an evaluation or a checkpoint: counted there
        _ACTIVE.append(name)
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            took = time.perf_counter() - start
            _ACTIVE.pop()
            TOTALS[name] += took
            if _ACTIVE:
                TOTALS[_ACTIVE[-1]] -= took

    return wrapper


def _install() -> None:
    VectorEnv.step = _timed("env step", VectorEnv.step)
    ActorCritic.step = _timed("rollout inference", ActorCritic.step)
    ActorCritic.value = _timed("rollout inference", ActorCritic.value)
    agents.rollout.flat_agents_to_torch = _timed("rollout data",
                                                 agents.rollout.flat_agents_to_torch)
    agents.train.collect_rollout = _timed("rollout other", agents.train.collect_rollout)
    agents.train.compute_gae = _timed("GAE", agents.train.compute_gae)
    agents.ppo.ppo_loss = _timed("PPO forward", agents.ppo.ppo_loss)
    torch.Tensor.backward = _timed("PPO backward", torch.Tensor.backward)
    torch.nn.utils.clip_grad_norm_ = _timed("optimiser", torch.nn.utils.clip_grad_norm_)
    torch.optim.Adam.step = _timed("optimiser", torch.optim.Adam.step)
    agents.train.run_epochs = _timed("minibatch data", agents.train.run_epochs)
    agents.train.evaluate_policy = _timed("evaluation", agents.train.evaluate_policy)
    agents.train.save_checkpoint = _timed("checkpoint", agents.train.save_checkpoint)


def _wrap_forward() -> None:
    """The learner's ``forward`` callable is made inside ``train``: time run_epochs' argument
    (its sixth, ``forward``)."""
    inner = agents.train.run_epochs

    def run_epochs(*args: Any, **kwargs: Any) -> Any:
        if "forward" in kwargs:
            kwargs["forward"] = _timed("PPO forward", kwargs["forward"])
        elif len(args) >= 6:
            args = (*args[:5], _timed("PPO forward", args[5]), *args[6:])
        return inner(*args, **kwargs)

    agents.train.run_epochs = run_epochs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="nav3")
    ap.add_argument("--updates", type=int, default=50)
    ap.add_argument("--threads", type=int, default=1, help="train.torch_threads")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="train.* override with a JSON value, e.g. --set train.num_envs=64")
    ap.add_argument("--json", type=Path, help="write the shares as JSON")
    args = ap.parse_args()

    sc = load_scenario(args.scenario)
    overrides: dict[str, Any] = {"torch_threads": args.threads}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key.removeprefix("train.")] = json.loads(value)
    per_update = train_config(sc, **overrides).steps_per_update
    cfg = train_config(sc, **overrides, total_steps=args.updates * per_update)
    _install()
    _wrap_forward()
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        agents.train.train(sc, cfg, Path(out))
        wall = time.perf_counter() - start
    parts = dict(TOTALS)
    parts["other"] = wall - sum(parts.values())
    steps = args.updates * cfg.steps_per_update
    print(f"{args.scenario}: {args.updates} updates of {cfg.steps_per_update} env steps "
          f"({cfg.num_envs} envs x {cfg.rollout_steps} steps; {cfg.epochs} epochs x "
          f"{cfg.minibatches} minibatches), torch threads {cfg.torch_threads}, "
          f"evaluation every {cfg.eval_every} updates ({cfg.eval_episodes} episodes), "
          f"checkpoint every {cfg.checkpoint_every}; pid {os.getpid()}")
    print(f"wall {wall:.1f} s, {steps / wall:,.0f} env-steps/s, "
          f"{wall / args.updates:.3f} s per update\n")
    print("| part | s per update | share |")
    print("|---|---|---|")
    for name, total in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"| {name} | {total / args.updates:.3f} | {100 * total / wall:.1f} % |")
    if args.json:
        args.json.write_text(json.dumps({
            "scenario": args.scenario, "updates": args.updates, "wall_s": wall,
            "env_steps_per_s": steps / wall, "config": cfg.model_dump(),
            "seconds_per_update": {k: v / args.updates for k, v in parts.items()}}, indent=2))


if __name__ == "__main__":
    main()

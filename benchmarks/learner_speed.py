"""The learner's minibatch step (torch-geometric ``TransformerConv`` network), timed in one
process for the trainer's network and the reference's deeper one.

The minibatch is real: ``--envs`` envs x 25 steps of nav3 / nav10 collected by
:func:`agents.rollout.collect_rollout` under the shipped ``models/nav3-fafr.pt`` policy, keeping
the active rows as the trainer does (32 envs x 25 steps = 800 env steps, the trainer's default
minibatch: 128 envs x 25 steps / 4 minibatches). One step is what ``agents/train.py`` does per
minibatch: forward, the PPO loss, backward, ``clip_grad_norm_`` and an Adam step. ``--threads``
sets torch's thread count (docs/performance.md, "The learner").

``--variants`` times other ways of running the same step on the same weights, interleaved
round by round with the trainer's (``eager``), so a slow moment of the machine falls on all:

* ``foreach``: gradient clipping and Adam over lists of tensors (``foreach=True``), a few
  large operations instead of a few per parameter;
* ``fused``: Adam's fused CPU kernel (``fused=True``), one operation for every parameter;
* ``compile``: the network under ``torch.compile(dynamic=True)`` (fused element-wise
  kernels; one compilation for every minibatch size), with the time of its first step.

Each variant's weights after the timed steps are compared with ``eager``'s (largest
absolute difference).

Usage::

    MALLOC_MMAP_THRESHOLD_=1000000000 MALLOC_TRIM_THRESHOLD_=1000000000 \\
        python benchmarks/learner_speed.py --scenarios nav3,nav10 --repeats 15
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from agents.networks import ActorCritic, NetworkConfig
from agents.policy import load_policy
from agents.rollout import collect_rollout
from agents.train import compiled_network
from pymunk_fair.vector import make_vector_env

CONFIGS = {
    "trainer": {"attention_layers": 1, "share_encoder": True},  # TrainConfig's defaults
    "reference": {"attention_layers": 3, "share_encoder": False},  # NetworkConfig's defaults
}


def collect_minibatch(name: str, envs: int, steps: int = 25, seed: int = 0) -> dict[str, Tensor]:
    """The active rows of ``envs`` x ``steps`` env steps under the shipped nav3 FA+FR policy."""
    torch.manual_seed(seed)
    policy, _ = load_policy("nav3-fafr")  # the shipped model, found from any folder
    venv = make_vector_env(name, envs, seed=seed)
    buf, _ = collect_rollout(policy.model, venv, venv.reset(), steps, lambda v: v)
    t, b, n = buf.shape
    valid = np.flatnonzero(buf.active.reshape(-1))
    return {k: torch.from_numpy(np.ascontiguousarray(v.reshape(t * b * n, *v.shape[3:])[valid]))
            for k, v in buf.obs.items()}


# ------------------------------------------------------------------------------ timing
def learner_step(model: ActorCritic | Callable[..., tuple[Tensor, Tensor]],
                 opt: torch.optim.Optimizer, mb: dict[str, Tensor],
                 clip_foreach: bool | None = None) -> Callable[[], None]:
    gen = torch.Generator().manual_seed(0)
    s = mb["ego"].shape[0]
    act = torch.randint(0, 5, (s,), generator=gen)
    old_logp = torch.full((s,), -np.log(5.0))
    adv, ret = torch.randn(s, generator=gen), torch.randn(s, generator=gen)
    params = [p for group in opt.param_groups for p in group["params"]]

    def step() -> None:  # agents/train.py's minibatch body, value clipping left out
        logits, value = model(mb)
        dist = torch.distributions.Categorical(logits=logits)
        ratio = (dist.log_prob(act) - old_logp).exp()
        pg = -torch.min(ratio * adv, ratio.clamp(0.8, 1.2) * adv).mean()
        loss = pg + F.huber_loss(value, ret, delta=10.0) - 0.01 * dist.entropy().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 10.0, foreach=clip_foreach)
        opt.step()

    return step


VARIANTS = ("eager", "foreach", "fused", "compile")


def make_step(variant: str, cfg_name: str, mb: dict[str, Tensor]
              ) -> tuple[ActorCritic, Callable[[], None]]:
    """The model (initial weights of torch seed 0) and its minibatch step under ``variant``."""
    torch.manual_seed(0)
    model = ActorCritic(NetworkConfig(**CONFIGS[cfg_name]))
    kind = {"foreach": {"foreach": True}, "fused": {"fused": True}}.get(variant, {})
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, eps=1e-5, **kind)
    net = compiled_network(model) if variant == "compile" else model  # train.compile's
    return model, learner_step(net, opt, mb, clip_foreach=True if variant == "foreach" else None)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="nav3,nav10")
    parser.add_argument("--configs", default="trainer,reference", help=f"of {list(CONFIGS)}")
    parser.add_argument("--variants", default="eager", help=f"of {list(VARIANTS)}, eager first")
    parser.add_argument("--envs", type=int, default=32, help="envs x 25 steps per minibatch")
    parser.add_argument("--repeats", type=int, default=15, help="timings; the median is shown")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants or variants[0] != "eager":
        parser.error(f"--variants {args.variants!r}: expected a list of {list(VARIANTS)} "
                     "starting with eager")
    torch.set_num_threads(args.threads)
    for name in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
        mb = collect_minibatch(name, args.envs)
        rows = mb["ego"].shape[0]
        real_e = float(mb["edge_mask"].float().sum(1).mean())
        print(f"{name}: minibatch {rows} rows ({args.envs} envs x 25 steps, active agents); "
              f"M={mb['nodes'].shape[1]} nodes, E={mb['edge_mask'].shape[1]} edge slots, "
              f"{real_e:.1f} real edges per row")
        for cfg_name in [c.strip() for c in args.configs.split(",") if c.strip()]:
            steps = {v: make_step(v, cfg_name, mb) for v in variants}
            first: dict[str, float] = {}
            times: dict[str, list[float]] = {v: [] for v in variants}
            for rep in range(args.repeats + 2):  # 2 warm-up rounds
                for v, (_, step) in steps.items():
                    t0 = time.perf_counter()
                    step()
                    dt = time.perf_counter() - t0
                    if rep == 0:
                        first[v] = dt
                    elif rep >= 2:
                        times[v].append(dt)
            base = statistics.median(times["eager"])
            ref = steps["eager"][0].state_dict()
            for v in variants:
                ms = statistics.median(times[v])
                line = (f"  {cfg_name:9s} ({CONFIGS[cfg_name]}) {v:7s}: {ms * 1e3:.1f} ms per "
                        f"minibatch step (median of {args.repeats}, {args.threads} thread"
                        f"{'s' if args.threads != 1 else ''})")
                if v != "eager":
                    sd = steps[v][0].state_dict()
                    diff = max(float((sd[k] - ref[k]).abs().max()) for k in ref)
                    line += (f", eager/{v} {base / ms:.2f}x, first step {first[v]:.1f} s, "
                             f"max weight diff to eager {diff:.1e}")
                print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())

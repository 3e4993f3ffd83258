"""The learner's minibatch step, today's network (torch-geometric ``TransformerConv``) against a
candidate re-implementation with the same parameters, timed interleaved in one process.

The minibatch is real: ``--envs`` envs x 25 steps of nav3 / nav10 collected by
:func:`agents.rollout.collect_rollout` under the shipped ``models/nav3-fafr.pt`` policy, keeping
the active rows as the trainer does (32 envs x 25 steps = 800 env steps, the trainer's default
minibatch: 128 envs x 25 steps / 4 minibatches). One step is what ``agents/train.py`` does per
minibatch: forward, the PPO loss, backward, ``clip_grad_norm_`` and an Adam step; each
implementation has its own model and optimiser, starting from the same weights.

The candidate (``candidate_encode``) is an experiment, not the default: on the 2-core machine
it measured about as fast as PyG (see docs/performance.md). It computes the
same function: messages over the real edges only, node projections over the real nodes only,
one fused q/k/v/skip matmul, the edge attribute folded out of the keys and values
(``q.(k + e w) = q.k + e (q.w)``), the first LayerNorm's affine folded into the next Linear,
and a segment softmax with a detached per-receiver max.

Usage::

    MALLOC_MMAP_THRESHOLD_=1000000000 MALLOC_TRIM_THRESHOLD_=1000000000 \\
        python benchmarks/learner_speed.py --scenarios nav3,nav10 --repeats 15
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from agents.networks import ActorCritic, GraphEncoder, NetworkConfig
from agents.policy import load_policy
from agents.rollout import collect_rollout
from pymunk_fair.vector import make_vector_env

CONFIGS = {
    "trainer": {"attention_layers": 1, "share_encoder": True},  # TrainConfig's defaults
    "reference": {"attention_layers": 3, "share_encoder": False},  # NetworkConfig's defaults
}


def collect_minibatch(name: str, envs: int, steps: int = 25, seed: int = 0) -> dict[str, Tensor]:
    """The active rows of ``envs`` x ``steps`` env steps under the shipped nav3 FA+FR policy."""
    torch.manual_seed(seed)
    policy, _ = load_policy("models/nav3-fafr.pt")
    venv = make_vector_env(name, envs, seed=seed)
    buf, _ = collect_rollout(policy.model, venv, venv.reset(), steps, lambda v: v)
    t, b, n = buf.shape
    valid = np.flatnonzero(buf.active.reshape(-1))
    return {k: torch.from_numpy(np.ascontiguousarray(v.reshape(t * b * n, *v.shape[3:])[valid]))
            for k, v in buf.obs.items()}


# ------------------------------------------------------------------------------ the candidate
def _graph(obs: dict[str, Tensor]) -> dict[str, Tensor]:
    nodes = obs["nodes"]
    s, m, f = nodes.shape
    ei, valid = obs["edge_index"].long(), obs["edge_mask"].bool()
    offset = torch.arange(s)[:, None] * m
    send_f, recv_f = (ei[:, 0] + offset)[valid], (ei[:, 1] + offset)[valid]
    active = obs["node_mask"].bool().clone()
    active[:, 0] = True
    flat = active.view(-1)
    flat[send_f] = True
    flat[recv_f] = True
    keep = flat.nonzero()[:, 0]
    renum = torch.full((s * m,), -1, dtype=torch.long)
    renum[keep] = torch.arange(keep.shape[0])
    return {"send": renum[send_f], "recv": renum[recv_f], "dist": obs["edge_attr"][..., 0][valid],
            "keep": keep, "x": nodes.reshape(s * m, f).index_select(0, keep)}


def _embed(enc: GraphEncoder, g: dict[str, Tensor]) -> Tensor:
    d, n = enc.embed_node.out_features, g["keep"].shape[0]
    sender = F.linear(g["x"], enc.embed_node.weight, enc.embed_node.bias)
    h = torch.addmm(sender.index_select(0, g["send"]), g["dist"][:, None], enc.embed_dist.weight.t())
    h = F.layer_norm(torch.relu(h), (d,), eps=enc.embed_norm1.eps)
    wh = enc.embed_hidden.weight * enc.embed_norm1.weight
    bh = torch.addmv(enc.embed_hidden.bias, enc.embed_hidden.weight, enc.embed_norm1.bias)
    h = F.layer_norm(torch.relu(F.linear(h, wh, bh)), (d,), eps=enc.embed_norm2.eps)
    x = torch.zeros(n, d, dtype=h.dtype).index_add_(0, g["recv"], h)
    deg = torch.zeros(n, dtype=h.dtype).index_add_(0, g["recv"], torch.ones_like(g["dist"]))
    return torch.addcmul(enc.embed_norm2.bias * deg[:, None], x, enc.embed_norm2.weight)


def _conv(c: torch.nn.Module, x: Tensor, g: dict[str, Tensor]) -> Tensor:
    n, heads, ch = x.shape[0], c.heads, c.out_channels
    hc, scale = heads * ch, ch ** -0.5
    w = torch.cat([c.lin_query.weight * scale, c.lin_key.weight, c.lin_value.weight,
                   c.lin_skip.weight])
    b = torch.cat([c.lin_query.bias * scale, c.lin_key.bias, c.lin_value.bias, c.lin_skip.bias])
    we = c.lin_edge.weight.view(heads, ch)
    q, k, v, skip = torch.addmm(b, x, w.t()).split([hc, hc, hc, ch], dim=1)
    q = q.reshape(n, heads, ch)
    recv, send, dist = g["recv"], g["send"], g["dist"]
    qe = (q * we).sum(-1)  # (n, H): q_i . w_e, the edge attribute's share of each score
    score = ((q.index_select(0, recv) * k.index_select(0, send).view(-1, heads, ch)).sum(-1)
             + qe.index_select(0, recv) * dist[:, None])  # (E, H)
    with torch.no_grad():  # any per-receiver shift gives the same softmax and gradient
        top = torch.full((n, heads), float("-inf")).index_reduce_(0, recv, score, "amax")
    ex = torch.exp(score - top.index_select(0, recv))
    den = torch.zeros(n, heads).index_add_(0, recv, ex)
    alpha = ex / (den.index_select(0, recv) + 1e-16)  # torch_geometric.utils.softmax's epsilon
    msg = (v.index_select(0, send).view(-1, heads, ch) * alpha[..., None]).view(-1, hc)
    agg = torch.zeros(n, hc).index_add_(0, recv, msg).view(n, heads, ch).sum(1)
    alpha_e = torch.zeros(n, heads).index_add_(0, recv, alpha * dist[:, None])
    return torch.relu(torch.addmm(agg, alpha_e, we) * (1.0 / heads) + skip)


def candidate_encode(enc: GraphEncoder, obs: dict[str, Tensor]) -> Tensor:
    """``enc(obs)``, the same function computed over the real nodes and edges only."""
    s, m, _ = obs["nodes"].shape
    g = _graph(obs)
    x = _embed(enc, g)
    d = x.shape[1]
    idle = torch.zeros(d)  # a node without edges: the skip connection of zeros, layer by layer
    for conv in enc.convs:
        x = _conv(conv, x, g)
        idle = torch.relu(F.linear(idle, conv.lin_skip.weight, conv.lin_skip.bias))
    return idle.expand(s * m, d).index_copy(0, g["keep"], x).view(s, m, d)


def candidate_model(model: ActorCritic) -> ActorCritic:
    """A copy of ``model`` whose encoders run :func:`candidate_encode`."""
    new = copy.deepcopy(model)
    for enc in {id(new.actor_encoder): new.actor_encoder,
                id(new.critic_encoder): new.critic_encoder}.values():
        enc.forward = (lambda e: lambda obs: candidate_encode(e, obs))(enc)
    return new


# ------------------------------------------------------------------------------ timing
def learner_step(model: ActorCritic, opt: torch.optim.Optimizer,
                 mb: dict[str, Tensor]) -> Callable[[], None]:
    gen = torch.Generator().manual_seed(0)
    s = mb["ego"].shape[0]
    act = torch.randint(0, 5, (s,), generator=gen)
    old_logp = torch.full((s,), -np.log(5.0))
    adv, ret = torch.randn(s, generator=gen), torch.randn(s, generator=gen)

    def step() -> None:  # agents/train.py's minibatch body, value clipping left out
        logits, value = model(mb)
        dist = torch.distributions.Categorical(logits=logits)
        ratio = (dist.log_prob(act) - old_logp).exp()
        pg = -torch.min(ratio * adv, ratio.clamp(0.8, 1.2) * adv).mean()
        loss = pg + F.huber_loss(value, ret, delta=10.0) - 0.01 * dist.entropy().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()

    return step


def check_equal(old: ActorCritic, new: ActorCritic, mb: dict[str, Tensor]) -> tuple[float, float]:
    """Largest output difference and largest gradient difference (relative to the largest
    gradient) of the two models on ``mb``."""
    outs, grads = [], []
    for model in (old, new):
        logits, value = model(mb)
        loss = logits.logsumexp(-1).mean() + value.pow(2).mean()
        grads.append(torch.autograd.grad(loss, list(model.parameters())))
        outs.append(torch.cat([logits.detach().ravel(), value.detach()]))
    out_diff = float((outs[0] - outs[1]).abs().max())
    scale = max(float(g.abs().max()) for g in grads[0])
    grad_diff = max(float((a - b).abs().max()) for a, b in zip(*grads, strict=True)) / scale
    return out_diff, grad_diff


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="nav3,nav10")
    parser.add_argument("--configs", default="trainer,reference", help=f"of {list(CONFIGS)}")
    parser.add_argument("--envs", type=int, default=32, help="envs x 25 steps per minibatch")
    parser.add_argument("--repeats", type=int, default=15, help="interleaved timings; median")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    for name in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
        mb = collect_minibatch(name, args.envs)
        rows = mb["ego"].shape[0]
        real_e = float(mb["edge_mask"].float().sum(1).mean())
        print(f"{name}: minibatch {rows} rows ({args.envs} envs x 25 steps, active agents); "
              f"M={mb['nodes'].shape[1]} nodes, E={mb['edge_mask'].shape[1]} edge slots, "
              f"{real_e:.1f} real edges per row")
        for cfg_name in [c.strip() for c in args.configs.split(",") if c.strip()]:
            torch.manual_seed(0)
            old = ActorCritic(NetworkConfig(**CONFIGS[cfg_name]))
            new = candidate_model(old)
            out_diff, grad_diff = check_equal(old, new, mb)
            steps = {}
            for label, model in (("old", old), ("new", new)):
                opt = torch.optim.Adam(model.parameters(), lr=1e-3, eps=1e-5)
                steps[label] = learner_step(model, opt, mb)
            times: dict[str, list[float]] = {"old": [], "new": []}
            for rep in range(args.repeats + 2):  # 2 warm-up rounds
                for label, step in steps.items():
                    t0 = time.perf_counter()
                    step()
                    if rep >= 2:
                        times[label].append(time.perf_counter() - t0)
            med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
            print(f"  {cfg_name:9s} ({CONFIGS[cfg_name]}): old {med['old']:.1f} ms, new "
                  f"{med['new']:.1f} ms, old/new {med['old'] / med['new']:.2f}x  "
                  f"[max |out diff| {out_diff:.1e}, max grad diff {grad_diff:.1e} of max grad]")
    return 0


if __name__ == "__main__":
    sys.exit(main())

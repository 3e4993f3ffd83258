"""GNN actor and critic on torch-geometric ``TransformerConv`` (InforMARL style).

Encoder: an embedding layer (a message MLP of [sender features, distance], summed at the
receiver) followed by ``torch_geometric.nn.TransformerConv`` layers with the distance as edge
attribute. The batch graph is built straight from the env's padded arrays (flat node indices of
the real edges), never from per-sample ``Data`` objects. (A dense ``nodes x nodes`` attention
with the same weights was measured 2x slower than PyG's message passing on 2 CPU cores, so it
was dropped.)

Actor: the ego node's embedding (node 0) concatenated with the ego vector, an MLP, and a
categorical over the env's 5 actions with illegal actions masked. Critic: the mean of the
embeddings of the ego graph's real nodes, an MLP, a value. Parameters are shared by all agents
and nothing depends on the number of agents, so one model runs with any number of agents.

Inputs are the env's padded Dict observation as tensors with a leading batch dimension ``S``:
``ego (S, D)``, ``nodes (S, M, F)``, ``node_mask (S, M)``, ``edge_index (S, 2, E)``,
``edge_attr (S, E, 1)``, ``edge_mask (S, E)``, ``action_mask (S, 5)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch_geometric.nn import TransformerConv

__all__ = ["ActorCritic", "GraphEncoder", "NetworkConfig"]


@dataclass
class NetworkConfig:
    """Sizes of the policy network (defaults: the reference's InforMARL settings)."""

    node_dim: int = 11
    """Node feature columns of the env's observation."""
    ego_dim: int = 10
    """Ego vector length of the env's observation."""
    n_actions: int = 5
    """Discrete actions."""
    embed_dim: int = 16
    """Width of the embedding layer and of every attention layer."""
    heads: int = 3
    """Attention heads per TransformerConv layer (averaged, concat=False)."""
    attention_layers: int = 3
    """Number of TransformerConv layers after the embedding layer."""
    hidden: int = 64
    """Width of the actor and critic MLPs."""
    share_encoder: bool = False
    """One encoder for actor and critic (cheaper) instead of two copies (reference)."""
    critic: str = "ego"
    """ego: the critic sees its agent's ego graph (pooled); team: also the mean of the pooled
    ego graphs of every agent in the same env (a centralised critic; training only)."""


class GraphEncoder(nn.Module):
    """Embedding layer + TransformerConv layers; returns node embeddings ``(S, M, embed_dim)``."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        d = cfg.embed_dim
        self.cfg = cfg
        # Message of sender a to receiver b: MLP([x_a, dist_ab]); the first Linear is split into
        # a sender part (applied once per node) and a distance part (per edge).
        self.embed_node = nn.Linear(cfg.node_dim, d)
        self.embed_dist = nn.Linear(1, d, bias=False)
        self.embed_norm1 = nn.LayerNorm(d)
        self.embed_hidden = nn.Linear(d, d)
        self.embed_norm2 = nn.LayerNorm(d)
        self.convs = nn.ModuleList(
            TransformerConv(d, d, heads=cfg.heads, concat=False, edge_dim=1, root_weight=True)
            for _ in range(cfg.attention_layers)
        )

    # -- embedding layer ----------------------------------------------------------------------
    def _message(self, sender: Tensor, dist: Tensor) -> Tensor:
        h = torch.relu(sender + self.embed_dist(dist))
        h = self.embed_norm1(h)
        return self.embed_norm2(torch.relu(self.embed_hidden(h)))

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        nodes = obs["nodes"]
        m = nodes.shape[1]
        s = nodes.shape[0]
        send, recv, ea = _flat_edges(obs["edge_index"], obs["edge_attr"], obs["edge_mask"], m)
        x = self._embed_sparse(nodes, send, recv, ea)
        ei = torch.stack([send, recv])
        for conv in self.convs:
            x = torch.relu(conv(x, ei, ea))
        return x.view(s, m, -1)

    def _embed_sparse(self, nodes: Tensor, send: Tensor, recv: Tensor, dist: Tensor) -> Tensor:
        """Embedding layer over the real edges only (flat node indices ``send``/``recv``)."""
        s, m, f = nodes.shape
        sender = self.embed_node(nodes.reshape(s * m, f))[send]
        msg = self._message(sender, dist)
        x = torch.zeros(s * m, msg.shape[-1], dtype=msg.dtype, device=msg.device)
        return x.index_add(0, recv, msg)


def _flat_edges(
    edge_index: Tensor, edge_attr: Tensor, edge_mask: Tensor, n_nodes: int
) -> tuple[Tensor, Tensor, Tensor]:
    """Real edges of a padded batch as flat node indices into ``S * M`` nodes, and attributes."""
    s = edge_index.shape[0]
    offset = torch.arange(s, device=edge_index.device)[:, None] * n_nodes
    valid = edge_mask.bool()
    send = (edge_index[:, 0].long() + offset)[valid]
    recv = (edge_index[:, 1].long() + offset)[valid]
    return send, recv, edge_attr[valid]


def _mlp(inp: int, hidden: int, out: int, out_gain: float) -> nn.Sequential:
    layers = [
        nn.Linear(inp, hidden), nn.Tanh(), nn.LayerNorm(hidden),
        nn.Linear(hidden, hidden), nn.Tanh(), nn.LayerNorm(hidden),
        nn.Linear(hidden, out),
    ]
    for layer in layers:
        if isinstance(layer, nn.Linear):
            nn.init.orthogonal_(layer.weight, gain=nn.init.calculate_gain("tanh"))
            nn.init.zeros_(layer.bias)
    nn.init.orthogonal_(layers[-1].weight, gain=out_gain)
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Shared-parameter actor and critic over the env's padded graph observation."""

    def __init__(self, cfg: NetworkConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.actor_encoder = GraphEncoder(cfg)
        self.critic_encoder = self.actor_encoder if cfg.share_encoder else GraphEncoder(cfg)
        d = cfg.embed_dim
        self.actor_norm = nn.LayerNorm(d + cfg.ego_dim)
        self.actor_head = _mlp(d + cfg.ego_dim, cfg.hidden, cfg.n_actions, out_gain=0.01)
        if cfg.critic not in ("ego", "team"):
            raise ValueError(f"critic {cfg.critic!r}: expected ego or team")
        critic_in = 2 * d if cfg.critic == "team" else d
        self.critic_norm = nn.LayerNorm(critic_in)
        self.critic_head = _mlp(critic_in, cfg.hidden, 1, out_gain=1.0)

    def logits(self, obs: dict[str, Tensor], embeddings: Tensor | None = None) -> Tensor:
        """Masked action logits ``(S, n_actions)``; illegal actions get the dtype's minimum."""
        emb = self.actor_encoder(obs) if embeddings is None else embeddings
        x = self.actor_norm(torch.cat([emb[:, 0], obs["ego"]], dim=-1))
        logits = self.actor_head(x)
        mask = obs.get("action_mask")
        if mask is not None:
            logits = logits.masked_fill(~mask.bool(), torch.finfo(logits.dtype).min)
        return logits

    def value(self, obs: dict[str, Tensor], embeddings: Tensor | None = None,
              team: int | None = None) -> Tensor:
        """Value ``(S,)`` from the mean embedding of the ego graph's real nodes.

        With ``critic: team``, ``team`` is the number of agents per env: the batch must hold
        whole envs, env-major (S = envs x team), and each value also sees the mean pooled
        embedding of its env's agents.
        """
        emb = self.critic_encoder(obs) if embeddings is None else embeddings
        mask = obs["node_mask"].to(emb.dtype)[..., None]
        pooled = (emb * mask).sum(1) / mask.sum(1).clamp(min=1.0)
        if self.cfg.critic == "team":
            if team is None or pooled.shape[0] % team:
                raise ValueError(f"critic team: a batch of {pooled.shape[0]} ego graphs is not "
                                 f"whole envs of {team} agents")
            d = pooled.shape[1]
            ctx = pooled.view(-1, team, d).mean(1, keepdim=True).expand(-1, team, d)
            pooled = torch.cat([pooled, ctx.reshape(-1, d)], dim=-1)
        return self.critic_head(self.critic_norm(pooled))[:, 0]

    def forward(self, obs: dict[str, Tensor], team: int | None = None) -> tuple[Tensor, Tensor]:
        """(logits, value); the encoder runs once when it is shared."""
        if self.cfg.share_encoder:
            emb = self.actor_encoder(obs)
            return self.logits(obs, emb), self.value(obs, emb, team)
        return self.logits(obs), self.value(obs, team=team)


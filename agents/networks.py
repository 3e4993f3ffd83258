"""GNN actor and critic on graph transformer layers (InforMARL style).

Encoder: an embedding layer (a message MLP of [sender features, distance], summed at the
receiver) followed by graph transformer layers (:class:`agents.graph_attention.
GraphTransformerLayer`: what torch-geometric's ``TransformerConv`` computes, same parameters,
same numbers) with the distance as edge attribute. The batch graph is built straight from the env's padded arrays (flat node indices of
the real edges), never from per-sample ``Data`` objects. (A dense ``nodes x nodes`` attention
with the same weights was measured 2x slower than PyG's message passing on 2 CPU cores, so it
was dropped.)

Actor: the ego node's embedding (node 0) concatenated with the ego vector, an MLP, and a
categorical over the env's 5 actions with illegal actions masked. Critic: the mean of the
embeddings of the ego graph's real nodes, an MLP, a value. Parameters are shared by all agents
and nothing depends on the number of agents, so one model runs with any number of agents.

With ``recurrent=True`` (the reference's rMAPPO) a GRU cell and a LayerNorm sit between each
MLP's hidden layers and its output layer; the actor and the critic each carry a hidden state of
``hidden`` floats per agent, given and returned as ``state (S, 2, hidden)`` (index 0: actor,
1: critic) by :meth:`ActorCritic.step` and :meth:`ActorCritic.sequence`. A state starts at zero
with each episode (:meth:`ActorCritic.initial_state`).

Inputs are the env's padded Dict observation as tensors with a leading batch dimension ``S``:
``ego (S, D)``, ``nodes (S, M, F)``, ``node_mask (S, M)``, ``edge_index (S, 2, E)``,
``edge_attr (S, E, 1)``, ``edge_mask (S, E)``, ``action_mask (S, 5)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .graph_attention import GraphTransformerLayer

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
    """Attention heads per graph transformer layer (averaged)."""
    attention_layers: int = 3
    """Number of graph transformer layers after the embedding layer."""
    hidden: int = 64
    """Width of the actor and critic MLPs."""
    share_encoder: bool = False
    """One encoder for actor and critic (cheaper) instead of two copies (reference)."""
    critic: str = "ego"
    """ego: the critic sees its agent's ego graph (pooled); team: also the mean of the pooled
    ego graphs of every agent in the same env (a centralised critic; training only)."""
    recurrent: bool = False
    """A GRU cell (hidden -> hidden) + LayerNorm before the actor's and the critic's output
    layer (the reference's rMAPPO); the policy then carries a state per agent."""


class GraphEncoder(nn.Module):
    """Embedding layer + graph transformer layers; returns node embeddings ``(S, M, embed_dim)``."""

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
            GraphTransformerLayer(d, cfg.heads) for _ in range(cfg.attention_layers)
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
        if cfg.recurrent:
            # Registered only when recurrent, so feed-forward checkpoints keep their keys.
            self.actor_gru = _gru(cfg.hidden)
            self.actor_gru_norm = nn.LayerNorm(cfg.hidden)
            self.critic_gru = _gru(cfg.hidden)
            self.critic_gru_norm = nn.LayerNorm(cfg.hidden)

    @property
    def recurrent(self) -> bool:
        """Whether the policy carries a state per agent (``cfg.recurrent``)."""
        return self.cfg.recurrent

    def initial_state(self, n: int, device: torch.device | str = "cpu") -> Tensor | None:
        """The state ``(n, 2, hidden)`` of ``n`` agents at an episode's start (zeros); None
        for a feed-forward policy."""
        if not self.cfg.recurrent:
            return None
        return torch.zeros(n, 2, self.cfg.hidden, device=device)

    # -- the parts before and after the recurrent core ------------------------------------------
    def _actor_features(self, obs: dict[str, Tensor], emb: Tensor) -> Tensor:
        return self.actor_norm(torch.cat([emb[:, 0], obs["ego"]], dim=-1))

    def _critic_features(self, obs: dict[str, Tensor], emb: Tensor, team: int | None) -> Tensor:
        mask = obs["node_mask"].to(emb.dtype)[..., None]
        pooled = (emb * mask).sum(1) / mask.sum(1).clamp(min=1.0)
        if self.cfg.critic == "team":
            if team is None or pooled.shape[0] % team:
                raise ValueError(f"critic team: a batch of {pooled.shape[0]} ego graphs is not "
                                 f"whole envs of {team} agents")
            d = pooled.shape[1]
            ctx = pooled.view(-1, team, d).mean(1, keepdim=True).expand(-1, team, d)
            pooled = torch.cat([pooled, ctx.reshape(-1, d)], dim=-1)
        return self.critic_norm(pooled)

    def _masked(self, logits: Tensor, obs: dict[str, Tensor]) -> Tensor:
        mask = obs.get("action_mask")
        if mask is not None:
            logits = logits.masked_fill(~mask.bool(), torch.finfo(logits.dtype).min)
        return logits

    def _bodies(self, obs: dict[str, Tensor], team: int | None) -> tuple[Tensor, Tensor]:
        """The actor's and the critic's last hidden layers ``(S, hidden)`` each."""
        emb = self.actor_encoder(obs)
        cemb = emb if self.cfg.share_encoder else self.critic_encoder(obs)
        return (self.actor_head[:-1](self._actor_features(obs, emb)),
                self.critic_head[:-1](self._critic_features(obs, cemb, team)))

    def _outputs(self, obs: dict[str, Tensor], a: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        return self._masked(self.actor_head[-1](a), obs), self.critic_head[-1](c)[:, 0]

    def _recur(self, a: Tensor, c: Tensor, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        ha = self.actor_gru(a, state[:, 0])
        hc = self.critic_gru(c, state[:, 1])
        return self.actor_gru_norm(ha), self.critic_gru_norm(hc), torch.stack([ha, hc], dim=1)

    # -- the feed-forward interface -----------------------------------------------------------
    def _feed_forward_only(self, what: str) -> None:
        if self.cfg.recurrent:
            raise ValueError(f"{what}: a recurrent policy needs its state; use "
                             "ActorCritic.step(obs, state)")

    def logits(self, obs: dict[str, Tensor], embeddings: Tensor | None = None) -> Tensor:
        """Masked action logits ``(S, n_actions)``; illegal actions get the dtype's minimum."""
        self._feed_forward_only("logits")
        emb = self.actor_encoder(obs) if embeddings is None else embeddings
        return self._masked(self.actor_head(self._actor_features(obs, emb)), obs)

    def value(self, obs: dict[str, Tensor], embeddings: Tensor | None = None,
              team: int | None = None) -> Tensor:
        """Value ``(S,)`` from the mean embedding of the ego graph's real nodes.

        With ``critic: team``, ``team`` is the number of agents per env: the batch must hold
        whole envs, env-major (S = envs x team), and each value also sees the mean pooled
        embedding of its env's agents.
        """
        self._feed_forward_only("value")
        emb = self.critic_encoder(obs) if embeddings is None else embeddings
        return self.critic_head(self._critic_features(obs, emb, team))[:, 0]

    def forward(self, obs: dict[str, Tensor], team: int | None = None) -> tuple[Tensor, Tensor]:
        """(logits, value) of a feed-forward policy; the encoder runs once when it is shared."""
        self._feed_forward_only("forward")
        if self.cfg.share_encoder:
            emb = self.actor_encoder(obs)
            return self.logits(obs, emb), self.value(obs, emb, team)
        return self.logits(obs), self.value(obs, team=team)

    # -- the interface of both kinds ----------------------------------------------------------
    def step(self, obs: dict[str, Tensor], state: Tensor | None,
             team: int | None = None) -> tuple[Tensor, Tensor, Tensor | None]:
        """One env step: (logits ``(S, n_actions)``, value ``(S,)``, the state after it).

        ``state`` is ``(S, 2, hidden)`` for a recurrent policy (:meth:`initial_state` at an
        episode's start) and None for a feed-forward one, whose returned state is None too.
        """
        if not self.cfg.recurrent:
            logits, value = self(obs, team=team)
            return logits, value, None
        if state is None or state.shape != (obs["ego"].shape[0], 2, self.cfg.hidden):
            got = None if state is None else tuple(state.shape)
            raise ValueError(f"recurrent policy: state of shape {got}, expected "
                             f"({obs['ego'].shape[0]}, 2, {self.cfg.hidden})")
        a, c = self._bodies(obs, team)
        a, c, new_state = self._recur(a, c, state)
        logits, value = self._outputs(obs, a, c)
        return logits, value, new_state

    def sequence(self, obs: dict[str, Tensor], state: Tensor, starts: Tensor,
                 team: int | None = None) -> tuple[Tensor, Tensor]:
        """A recurrent policy over ``L`` consecutive steps of ``S`` agents (training's BPTT).

        ``obs``: ``L * S`` rows, step-major (rows ``l*S .. l*S+S-1`` are step ``l``);
        ``state``: ``(S, 2, hidden)`` before step 0; ``starts``: ``(L, S)`` bool, True where a
        new episode begins at that step (the state is zeroed before it). Returns logits
        ``(L*S, n_actions)`` and values ``(L*S,)``.
        """
        s = state.shape[0]
        n_steps = obs["ego"].shape[0] // s
        a_all, c_all = self._bodies(obs, team)  # the encoder runs once over every step
        a_all, c_all = a_all.view(n_steps, s, -1), c_all.view(n_steps, s, -1)
        keep = (~starts).to(state.dtype)[..., None, None]
        outs_a, outs_c = [], []
        for t in range(n_steps):
            state = state * keep[t]
            a, c, state = self._recur(a_all[t], c_all[t], state)
            outs_a.append(a)
            outs_c.append(c)
        return self._outputs(obs, torch.cat(outs_a), torch.cat(outs_c))


def _gru(width: int) -> nn.GRUCell:
    """A GRU cell ``width -> width`` with orthogonal weights and zero biases (reference)."""
    cell = nn.GRUCell(width, width)
    for name, param in cell.named_parameters():
        if "weight" in name:
            nn.init.orthogonal_(param)
        else:
            nn.init.zeros_(param)
    return cell

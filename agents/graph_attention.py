"""The graph transformer layer of the policy (Shi et al. 2021, "masked label prediction"),
written on plain torch.

It computes what torch-geometric's ``TransformerConv(d, d, heads=H, concat=False,
edge_dim=1, root_weight=True)`` computes, with the same parameters under the same names
(``lin_key``, ``lin_query``, ``lin_value``, ``lin_edge``, ``lin_skip``), initialised in the
same order from the same random draws, and the same torch operations in the same order, so
checkpoints load into either and give the same numbers
(``tests/test_graph_attention.py`` holds it to PyG's layer, which stays the reference).
Importing torch-geometric costs about 3 s a process (it loads ``torch._dynamo`` and its
datasets); this layer needs none of it.

For receiver i and its senders j (edges ``edge_index[0] = j -> edge_index[1] = i``)::

    e_ij   = W_e a_ij                              (edge attribute, per head)
    alpha  = softmax_j( <W_q x_i, W_k x_j + e_ij> / sqrt(C) )
    out_i  = mean_heads( sum_j alpha_ij (W_v x_j + e_ij) ) + W_s x_i
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F

__all__ = ["GraphTransformerLayer"]


class _Linear(nn.Module):
    """``F.linear`` with the initialisation torch-geometric's ``Linear`` uses (a uniform
    bound written as sqrt(6 / ((1 + a^2) fan)), which rounds differently from
    ``nn.Linear``'s), drawn once at construction and once more by the layer's reset."""

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = math.sqrt(6 / ((1 + math.sqrt(5) ** 2) * self.in_channels))
        self.weight.data.uniform_(-bound, bound)
        if self.bias is not None:
            bound = 1.0 / math.sqrt(self.in_channels)
            self.bias.data.uniform_(-bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        return F.linear(x, self.weight, self.bias)


class GraphTransformerLayer(nn.Module):
    """Multi-head attention of each node over its in-edges, heads averaged, plus a skip.

    ``forward(x (N, d), edge_index (2, E) long, edge_attr (E, 1)) -> (N, d)``.
    """

    def __init__(self, channels: int, heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.heads = heads
        self.out_channels = channels
        self.dropout = dropout
        width = heads * channels
        self.lin_key = _Linear(channels, width)
        self.lin_query = _Linear(channels, width)
        self.lin_value = _Linear(channels, width)
        self.lin_edge = _Linear(1, width, bias=False)
        self.lin_skip = _Linear(channels, channels)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for lin in (self.lin_key, self.lin_query, self.lin_value, self.lin_edge, self.lin_skip):
            lin.reset_parameters()

    def forward(self, x: Tensor, edge_index: Tensor, edge_attr: Tensor) -> Tensor:
        h, c = self.heads, self.out_channels
        n = x.shape[0]
        query = self.lin_query(x).view(-1, h, c)
        key = self.lin_key(x).view(-1, h, c)
        value = self.lin_value(x).view(-1, h, c)
        send, recv = edge_index[0], edge_index[1]
        query_i = query.index_select(0, recv)
        key_j = key.index_select(0, send)
        value_j = value.index_select(0, send)

        edge = self.lin_edge(edge_attr).view(-1, h, c)
        key_j = key_j + edge
        alpha = (query_i * key_j).sum(dim=-1) / math.sqrt(c)
        alpha = _softmax_by_receiver(alpha, recv, n)
        alpha = F.dropout(alpha, p=self.dropout, training=self.training)
        message = (value_j + edge) * alpha.view(-1, h, 1)

        out = message.new_zeros((n, h, c)).scatter_add_(0, _broadcast(recv, message), message)
        return out.mean(dim=1) + self.lin_skip(x)


def _broadcast(index: Tensor, like: Tensor) -> Tensor:
    """``index`` (E,) expanded to ``like``'s shape (E, ...) for a scatter along dim 0."""
    return index.view(-1, *([1] * (like.dim() - 1))).expand_as(like)


def _softmax_by_receiver(score: Tensor, recv: Tensor, n_nodes: int) -> Tensor:
    """Softmax of ``score`` (E, H) over the edges into each receiver, shifted by each
    receiver's maximum, with 1e-16 added to the denominator (as torch-geometric does)."""
    size = (n_nodes, *score.shape[1:])
    index = _broadcast(recv, score)
    peak = score.new_zeros(size).scatter_reduce_(0, index, score.detach(), reduce="amax",
                                                 include_self=False)
    out = (score - peak.index_select(0, recv)).exp()
    total = out.new_zeros(size).scatter_add_(0, index, out) + 1e-16
    return out / total.index_select(0, recv)

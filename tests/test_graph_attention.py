"""The policy's graph transformer layer against torch-geometric's ``TransformerConv``, the
reference it replaces: the same parameter names, the same initial weights from the same seed,
and the same outputs and gradients, bit for bit on this machine (the test would accept 1e-5)."""

from __future__ import annotations

import pytest
import torch

from agents.graph_attention import GraphTransformerLayer

pyg_nn = pytest.importorskip("torch_geometric.nn")


def _pair(seed: int, channels: int, heads: int):
    torch.manual_seed(seed)
    reference = pyg_nn.TransformerConv(channels, channels, heads=heads, concat=False,
                                       edge_dim=1, root_weight=True)
    after_reference = torch.rand(4)
    torch.manual_seed(seed)
    ours = GraphTransformerLayer(channels, heads)
    after_ours = torch.rand(4)
    return reference, ours, after_reference, after_ours


@pytest.mark.parametrize("seed, channels, heads", [(0, 16, 3), (1, 16, 1), (2, 8, 4)])
def test_same_parameters_from_the_same_seed(seed, channels, heads):
    reference, ours, after_reference, after_ours = _pair(seed, channels, heads)
    ref_state, our_state = reference.state_dict(), ours.state_dict()
    assert list(our_state) == list(ref_state)
    for name, tensor in ref_state.items():
        assert torch.equal(our_state[name], tensor), name
    # The same number of random draws: training from a seed stays the same run.
    assert torch.equal(after_ours, after_reference)


@pytest.mark.parametrize("seed, nodes, edges", [(0, 40, 300), (1, 7, 12), (2, 30, 0), (3, 60, 60)])
def test_same_outputs_and_gradients(seed, nodes, edges):
    reference, ours, _, _ = _pair(seed, 16, 3)
    g = torch.Generator().manual_seed(1000 + seed)
    x = torch.randn(nodes, 16, generator=g, requires_grad=True)
    edge_index = torch.randint(0, nodes, (2, edges), generator=g)
    edge_attr = torch.rand(edges, 1, generator=g)
    ref_out = reference(x, edge_index, edge_attr)
    our_out = ours(x, edge_index, edge_attr)
    torch.testing.assert_close(our_out, ref_out, rtol=0, atol=1e-5)
    ref_grads = torch.autograd.grad(ref_out.square().sum(), [x, *reference.parameters()])
    our_grads = torch.autograd.grad(our_out.square().sum(), [x, *ours.parameters()])
    for ref_g, our_g in zip(ref_grads, our_grads, strict=True):
        torch.testing.assert_close(our_g, ref_g, rtol=0, atol=1e-5)


def test_a_reference_checkpoint_loads_and_agrees():
    """Weights trained in PyG's layer load into ours by name and give the same numbers."""
    reference, _, _, _ = _pair(5, 16, 3)
    with torch.no_grad():
        for p in reference.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    ours = GraphTransformerLayer(16, 3)
    ours.load_state_dict(reference.state_dict())
    x = torch.randn(25, 16)
    edge_index = torch.randint(0, 25, (2, 80))
    edge_attr = torch.rand(80, 1)
    torch.testing.assert_close(ours(x, edge_index, edge_attr),
                               reference(x, edge_index, edge_attr), rtol=0, atol=1e-5)


def test_the_policy_never_imports_torch_geometric():
    import subprocess
    import sys

    code = ("import sys; from agents.modeling import build_model; from agents.config import "
            "TrainConfig; from pymunk_fair import load_scenario; "
            "m = build_model(load_scenario('nav3'), TrainConfig()); "
            "print('torch_geometric' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"

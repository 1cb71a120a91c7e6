import math

import pytest
import torch

from causalvad.scis.idm import IDM


def _reference_mhca(idm: IDM, S, Z):
    """Multi-head cross-attention written out with the module's own projection weights."""
    mha = idm.cross_attention
    D, H = mha.embed_dim, mha.num_heads
    dh = D // H
    Wq, Wk, Wv = mha.in_proj_weight.split(D)
    bq, bk, bv = mha.in_proj_bias.split(D)
    q = S @ Wq.T + bq                      # (B,N,D)
    k = Z @ Wk.T + bk                      # (K,D)
    v = Z @ Wv.T + bv
    heads = []
    for h in range(H):
        sl = slice(h * dh, (h + 1) * dh)
        attn = torch.softmax(q[..., sl] @ k[:, sl].T / math.sqrt(dh), dim=-1)  # (B,N,K)
        heads.append(attn @ v[:, sl])
    return torch.cat(heads, -1) @ mha.out_proj.weight.T + mha.out_proj.bias


def _reference_gate(idm: IDM, S, C):
    lin1, lin2 = idm.gate_mlp[0], idm.gate_mlp[2]
    hidden = torch.relu(torch.cat([S, C], -1) @ lin1.weight.T + lin1.bias)
    return 1.0 / (1.0 + torch.exp(-(hidden @ lin2.weight.T + lin2.bias)))


def test_idm_matches_the_formula_on_random_tensors():
    torch.manual_seed(0)
    Z = torch.randn(5, 16, dtype=torch.float64)
    idm = IDM(Z, num_heads=4, hidden=12).double().eval()
    S = torch.randn(2, 7, 16, dtype=torch.float64)
    C = _reference_mhca(idm, S, Z)
    G = _reference_gate(idm, S, C)
    torch.testing.assert_close(idm.spurious(S), C, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(idm.gate(S, C), G, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(idm(S), S - G * C, rtol=1e-9, atol=1e-9)


def test_gate_lies_in_open_unit_interval():
    torch.manual_seed(2)
    idm = IDM(torch.randn(3, 32), num_heads=8)
    S = torch.randn(4, 20, 32)
    G = idm.gate(S, idm.spurious(S))
    assert G.shape == S.shape
    assert G.min() > 0 and G.max() < 1


def test_gate_bias_init_sets_the_starting_gate():
    idm = IDM(torch.randn(3, 8), num_heads=2, gate_bias_init=-2.0)
    assert torch.all(idm.gate_mlp[-1].bias == -2.0)


def test_with_the_gate_forced_to_zero_idm_is_the_identity(monkeypatch):
    torch.manual_seed(3)
    idm = IDM(torch.randn(4, 16), num_heads=4)
    S = torch.randn(2, 6, 16)
    monkeypatch.setattr(idm, "gate", lambda S_, C_: torch.zeros_like(S_))
    assert torch.equal(idm(S), S)
    monkeypatch.undo()
    assert not torch.allclose(idm(S), S)  # the real gate is open (about 0.5)
    with torch.no_grad():  # the same through the weights: sigmoid(-1e4) == 0 in float32
        idm.gate_mlp[-1].weight.zero_()
        idm.gate_mlp[-1].bias.fill_(-1e4)
    assert torch.equal(idm(S), S)


def test_idm_weights_get_gradients_and_the_dictionary_stays_frozen():
    torch.manual_seed(4)
    Z = torch.randn(6, 16)
    idm = IDM(Z, num_heads=4)
    S, target = torch.randn(3, 5, 16), torch.randn(3, 5, 16)
    ((idm(S) - target) ** 2).mean().backward()
    params = dict(idm.named_parameters())
    assert "dictionary" not in params and not idm.dictionary.requires_grad
    for name, p in params.items():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert "dictionary" in idm.state_dict()

    before = idm.dictionary.clone()
    weights_before = idm.gate_mlp[0].weight.detach().clone()
    opt = torch.optim.AdamW(idm.parameters(), lr=1e-2, weight_decay=0.01)
    for _ in range(5):
        opt.zero_grad()
        ((idm(S) - target) ** 2).mean().backward()
        opt.step()
    assert torch.equal(idm.dictionary, before)
    assert not torch.equal(idm.gate_mlp[0].weight.detach(), weights_before)


def test_idm_rejects_width_not_divisible_by_heads():
    with pytest.raises(ValueError, match="num_heads"):
        IDM(torch.randn(3, 10), num_heads=4)

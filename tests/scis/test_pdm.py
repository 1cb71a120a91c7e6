import math

import pytest
import torch

from causalvad.scis.pdm import PDM


def _reference(Q, L_obs, Z, B_proto, lam):
    """The paper's formulas, written out: A = softmax(Q Z^T / sqrt(D)), L_final = L_obs - lam * (A B_proto)."""
    B, N, D = Q.shape
    K = Z.shape[0]
    out = torch.empty_like(L_obs)
    for b in range(B):
        for n in range(N):
            scores = [float(Q[b, n] @ Z[k]) / math.sqrt(D) for k in range(K)]
            top = max(scores)
            weights = [math.exp(s - top) for s in scores]
            A = [w / sum(weights) for w in weights]
            bias = sum(A[k] * B_proto[k] for k in range(K))
            out[b, n] = L_obs[b, n] - lam * bias
    return out


def test_pdm_matches_the_formula_on_random_tensors():
    torch.manual_seed(0)
    Z = torch.randn(4, 8, dtype=torch.float64)
    pdm = PDM(Z, num_classes=3).double()
    with torch.no_grad():
        pdm.B_proto.normal_()
        pdm.lam.copy_(torch.tensor([0.5, -1.0, 2.0]))
    Q, L = torch.randn(2, 5, 8, dtype=torch.float64), torch.randn(2, 5, 3, dtype=torch.float64)
    expected = _reference(Q, L, Z, pdm.B_proto.detach(), pdm.lam.detach())
    torch.testing.assert_close(pdm(Q, L), expected, rtol=1e-10, atol=1e-10)


def test_pdm_hand_computed_case():
    # Q orthogonal to both prototypes: A = (1/2, 1/2), L_bias = mean of B_proto's rows = (2, -1).
    Z = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    pdm = PDM(Z, num_classes=2)
    with torch.no_grad():
        pdm.B_proto.copy_(torch.tensor([[4.0, 0.0], [0.0, -2.0]]))
        pdm.lam.copy_(torch.tensor([1.0, 3.0]))
    Q = torch.tensor([[[0.0, 0.0]]])
    L = torch.tensor([[[1.0, 1.0]]])
    torch.testing.assert_close(pdm(Q, L), torch.tensor([[[1.0 - 2.0, 1.0 + 3.0]]]))
    # Q = (2 sqrt 2, 0): scores (2, 0) -> A = (e^2, 1)/(e^2 + 1).
    Q = torch.tensor([[[2.0 * math.sqrt(2.0), 0.0]]])
    a0 = math.exp(2) / (math.exp(2) + 1)
    bias = torch.tensor([4.0 * a0, -2.0 * (1 - a0)])
    torch.testing.assert_close(pdm(Q, L), L - torch.tensor([1.0, 3.0]) * bias)


def test_pdm_initial_values_and_names():
    pdm = PDM(torch.randn(10, 16), num_classes=10, lam_init=0.7, b_proto_init_std=0.0)
    assert pdm.B_proto.shape == (10, 10) and pdm.lam.shape == (10,)
    assert torch.all(pdm.lam == 0.7) and torch.all(pdm.B_proto == 0)
    names = dict(pdm.named_parameters())
    assert set(names) == {"B_proto", "lam"}
    assert "dictionary" in pdm.state_dict() and not pdm.dictionary.requires_grad


def test_pdm_gradients_reach_lam_and_b_proto_but_not_the_dictionary():
    torch.manual_seed(1)
    Z = torch.randn(6, 16)
    pdm = PDM(Z, num_classes=10)
    Q, L = torch.randn(3, 7, 16), torch.randn(3, 7, 10)
    target = torch.randn(3, 7, 10)
    ((pdm(Q, L) - target) ** 2).mean().backward()
    assert pdm.lam.grad is not None and pdm.lam.grad.abs().sum() > 0
    assert pdm.B_proto.grad is not None and pdm.B_proto.grad.abs().sum() > 0
    assert pdm.dictionary.grad is None

    before = pdm.dictionary.clone()
    lam_before = pdm.lam.detach().clone()
    opt = torch.optim.AdamW(pdm.parameters(), lr=1e-2, weight_decay=0.01)
    for _ in range(5):
        opt.zero_grad()
        ((pdm(Q, L) - target) ** 2).mean().backward()
        opt.step()
    assert torch.equal(pdm.dictionary, before)
    assert not torch.equal(pdm.lam.detach(), lam_before)


def test_pdm_rejects_wrong_widths():
    pdm = PDM(torch.randn(3, 8), num_classes=3)
    with pytest.raises(ValueError, match="width 8"):
        pdm(torch.randn(1, 2, 4), torch.randn(1, 2, 3))

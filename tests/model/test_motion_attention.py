"""Motion's per-agent map attention equals nn.MultiheadAttention run per agent on copied keys."""

import torch

from causalvad.model.motion import per_agent_key_attention, point_mlp


def _per_agent_reference(attn, pos_mlp, query, keys, key_xy, ignore):
    """The plain form: keys copied for every agent, their position added, MHA per agent."""
    b, q, k, d = query.shape
    s = keys.shape[1]
    k_in = keys[:, None].expand(b, q, s, d).reshape(b * q, s, d)
    key_pos = pos_mlp(key_xy).reshape(b * q, s, d)
    query_pos = pos_mlp(query.new_zeros(1, 1, 2))
    out, _ = attn(query.reshape(b * q, k, d) + query_pos, k_in + key_pos, k_in, need_weights=False,
                  key_padding_mask=ignore.reshape(b * q, s))
    return out.view(b, q, k, d)


def test_per_agent_key_attention_matches_multihead_attention_and_its_gradients():
    torch.manual_seed(0)
    d, heads = 16, 4
    attn = torch.nn.MultiheadAttention(d, heads, batch_first=True).double()
    pos_mlp = point_mlp(2, d).double()
    query = torch.randn(2, 5, 3, d, dtype=torch.float64, requires_grad=True)
    keys = torch.randn(2, 7, d, dtype=torch.float64, requires_grad=True)
    key_xy = torch.rand(2, 5, 7, 2, dtype=torch.float64)
    ignore = torch.rand(2, 5, 7) < 0.5
    ignore[..., -1] = False  # the null key: every agent keeps one
    ignore[0, 0, :-1] = True  # an agent that sees only the null key
    got = per_agent_key_attention(attn, pos_mlp, query, keys, key_xy, ignore)
    want = _per_agent_reference(attn, pos_mlp, query, keys, key_xy, ignore)
    assert torch.allclose(got, want, atol=1e-12)
    params = [query, keys, *attn.parameters(), *pos_mlp.parameters()]
    weights = torch.randn_like(want)
    g_got = torch.autograd.grad((got * weights).sum(), params)
    g_want = torch.autograd.grad((want * weights).sum(), params)
    for a, b in zip(g_got, g_want):
        assert torch.allclose(a, b, atol=1e-10)


def test_a_masked_key_gets_no_weight():
    torch.manual_seed(2)
    d = 8
    attn = torch.nn.MultiheadAttention(d, 2, batch_first=True).double()
    pos_mlp = point_mlp(2, d).double()
    query = torch.randn(1, 1, 2, d, dtype=torch.float64)
    keys = torch.randn(1, 3, d, dtype=torch.float64)
    key_xy = torch.rand(1, 1, 3, 2, dtype=torch.float64)
    ignore = torch.tensor([[[True, False, False]]])
    base = per_agent_key_attention(attn, pos_mlp, query, keys, key_xy, ignore)
    moved = keys.clone()
    moved[0, 0] += 100.0  # the ignored key's content and position change nothing
    key_xy2 = key_xy.clone()
    key_xy2[0, 0, 0] = -5.0
    assert torch.allclose(per_agent_key_attention(attn, pos_mlp, query, moved, key_xy2, ignore), base, atol=1e-12)

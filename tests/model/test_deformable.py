"""Deformable attention's two evaluation orders agree, borders included, and against a hand case."""

import torch

from causalvad.model.deformable import DeformableAttention, in_map_mass, project_channels, project_then_sample, sample_then_project, sample_values


def _reference_projection(linear, feature_map):
    """The plain form: the linear map over (B,HW,C) cells, back to channels first (B,C_out,HW)."""
    return linear(feature_map.flatten(2).transpose(1, 2)).transpose(1, 2)


def test_project_channels_is_the_linear_map_per_cell_without_its_bias():
    torch.manual_seed(0)
    linear = torch.nn.Linear(8, 6).double()
    x = torch.randn(2, 8, 3, 5, dtype=torch.float64)
    assert torch.allclose(project_channels(linear, x), _reference_projection(linear, x) - linear.bias[:, None])


def test_sample_then_project_matches_project_then_sample_with_samples_off_the_map():
    torch.manual_seed(1)
    heads, dim = 4, 16
    linear = torch.nn.Linear(dim, dim).double()
    x = torch.randn(3, dim, 9, 11, dtype=torch.float64)
    loc = torch.rand(3, 7, heads, 5, 2, dtype=torch.float64) * 1.6 - 0.3  # about a third off the map
    wts = torch.rand(3, 7, heads, 5, dtype=torch.float64).softmax(-1)
    projected = _reference_projection(linear, x).reshape(3, heads, dim // heads, 9, 11)
    expected = sample_values(projected, loc, wts)
    assert torch.allclose(sample_then_project(linear, x, loc, wts), expected, atol=1e-12)


def test_a_sample_wholly_off_the_map_reads_zero_not_the_bias():
    linear = torch.nn.Linear(4, 4).double()
    torch.nn.init.constant_(linear.bias, 3.0)
    x = torch.ones(1, 4, 2, 2, dtype=torch.float64)
    loc = torch.tensor([[[[[5.0, 5.0]]]]], dtype=torch.float64).expand(1, 1, 2, 1, 2)  # 2 heads, 1 sample
    wts = torch.ones(1, 1, 2, 1, dtype=torch.float64)
    assert torch.equal(sample_then_project(linear, x, loc, wts), torch.zeros(1, 1, 4, dtype=torch.float64))
    # at a cell centre the sample reads W x + b exactly: W 1 + 3 per output channel
    centre = torch.tensor([0.25, 0.25], dtype=torch.float64).expand(1, 1, 2, 1, 2)
    assert torch.allclose(sample_then_project(linear, x, centre, wts), (linear.weight.sum(1) + 3.0).view(1, 1, 4))


def test_both_paths_of_the_module_give_the_same_output_and_gradients():
    torch.manual_seed(2)
    attn = DeformableAttention(16, heads=4, points=2).double()
    query = torch.randn(2, 3, 16, dtype=torch.float64)
    ref = torch.rand(2, 3, 1, 2, dtype=torch.float64)
    few_cells = torch.randn(2, 16, 2, 3, dtype=torch.float64, requires_grad=True)   # 4*3*2 samples > 6 cells
    many_cells = torch.randn(2, 16, 8, 8, dtype=torch.float64, requires_grad=True)  # 24 samples < 64 cells
    for value in (few_cells, many_cells):
        out = attn(query, ref, value)
        b, _, h, w = value.shape
        loc = attn.locations(query, ref, h, w)
        wts = attn.weights(query).view(b, 3, 4, -1).softmax(-1)
        plain = attn.output_proj(sample_values(_reference_projection(attn.value_proj, value).reshape(b, 4, 4, h, w), loc, wts))
        assert torch.allclose(out, plain, atol=1e-12)
        g1, = torch.autograd.grad(out.sum(), value)
        g2, = torch.autograd.grad(plain.sum(), value)
        assert torch.allclose(g1, g2, atol=1e-12)


def test_in_map_mass_by_hand():
    # 4 x 2 map; align_corners=False: normalised 0 is the map's outer edge, cell centres at (i + 0.5) / size
    inside = torch.tensor([0.125 + 0.25, 0.25])   # a cell centre
    corner = torch.tensor([0.0, 0.0])             # the map's corner: one of four neighbours inside
    edge = torch.tensor([0.5, 0.0])               # bottom edge, between two columns: two of four inside
    outside = torch.tensor([1.5, 0.5])
    loc = torch.stack([inside, corner, edge, outside]).view(1, 4, 1, 1, 2)
    wts = torch.ones(1, 4, 1, 1)
    mass = in_map_mass(loc, wts, h=2, w=4)
    assert torch.allclose(mass.view(4), torch.tensor([1.0, 0.25, 0.5, 0.0]))


def test_project_then_sample_matches_the_plain_form():
    torch.manual_seed(3)
    heads, dim = 2, 8
    linear = torch.nn.Linear(dim, dim).double()
    x = torch.randn(2, dim, 5, 4, dtype=torch.float64)
    loc = torch.rand(2, 6, heads, 3, 2, dtype=torch.float64) * 1.6 - 0.3
    wts = torch.rand(2, 6, heads, 3, dtype=torch.float64).softmax(-1)
    expected = sample_values(_reference_projection(linear, x).reshape(2, heads, dim // heads, 5, 4), loc, wts)
    assert torch.allclose(project_then_sample(linear, x, loc, wts), expected, atol=1e-12)

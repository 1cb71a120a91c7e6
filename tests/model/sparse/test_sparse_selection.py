"""Hierarchical planning selection (model/sparse/selection.py): the command picks its candidates,
then a candidate that runs into a confidently detected agent's predicted path loses."""

import math

import torch

from causalvad.model.sparse.selection import agent_half_extents, hierarchical_select


def car(x, y, yaw=math.pi / 2, w=1.9, l=4.5):
    return torch.tensor([x, y, math.log(w), math.log(l), 0.8, math.log(1.6), math.sin(yaw), math.cos(yaw), 0.0, 0.0])


def straight(speed, lateral=0.0):
    t = torch.arange(1, 7) * 0.5
    return torch.stack([lateral * t, speed * t], -1)  # (T,2)


def test_half_extents_of_a_turned_box():
    assert torch.allclose(agent_half_extents(car(0, 0, yaw=math.pi / 2)), torch.tensor([0.95, 2.25]), atol=1e-5)
    assert torch.allclose(agent_half_extents(car(0, 0, yaw=0.0)), torch.tensor([2.25, 0.95]), atol=1e-5)


def test_rescoring_drops_the_best_scored_candidate_that_collides():
    # command 0: candidate 0 (best score) drives into a parked car 10 m ahead; candidate 1 swerves 3 m/s to the left
    modes = torch.zeros(1, 3, 2, 6, 2)
    modes[0, :, 0] = straight(5.0)
    modes[0, :, 1] = straight(5.0, lateral=-3.0)
    scores = torch.tensor([[[2.0, 1.0], [2.0, 1.0], [2.0, 1.0]]])
    agents = torch.stack([car(0.0, 10.0)])[None]  # (1,Q=1,10)
    trajs = agents[..., None, :2].expand(1, 1, 6, 2)  # parked
    plan_all, idx = hierarchical_select(modes, scores, trajs, agents, torch.tensor([[0.9]]), threshold=0.5)
    assert idx.tolist() == [[1, 1, 1]]
    assert torch.equal(plan_all[0, 0], modes[0, 0, 1])
    # an agent below the score threshold does not count: the best score wins
    _, idx = hierarchical_select(modes, scores, trajs, agents, torch.tensor([[0.3]]), threshold=0.5)
    assert idx.tolist() == [[0, 0, 0]]
    # every candidate collides: the scores decide
    modes[0, :, 1] = straight(5.0)
    _, idx = hierarchical_select(modes, scores, trajs, agents, torch.tensor([[0.9]]), threshold=0.5)
    assert idx.tolist() == [[0, 0, 0]]


def test_gradient_reaches_the_chosen_candidate_only():
    modes = torch.zeros(1, 3, 2, 6, 2, requires_grad=True)
    scores = torch.tensor([[[0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]])
    agents = torch.stack([car(10.0, -20.0)])[None]
    plan_all, idx = hierarchical_select(modes, scores, agents[..., None, :2].expand(1, 1, 6, 2), agents, torch.tensor([[0.9]]), 0.5)
    plan_all.sum().backward()
    assert idx.tolist() == [[1, 0, 1]]
    assert modes.grad[0, 0, 1].abs().sum() > 0 and modes.grad[0, 0, 0].abs().sum() == 0

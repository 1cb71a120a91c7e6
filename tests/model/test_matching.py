"""Hungarian matching, focal cost and the map's order-invariant targets, against hand values."""

import itertools
import math

import numpy as np
import torch

from causalvad.model.matching import (
    focal_cost,
    hungarian,
    match_detection,
    match_map,
    order_indices,
    ordered_points_cost,
    padded_orders,
    polyline_orders,
)


def test_hungarian_matches_brute_force():
    rng = np.random.default_rng(0)
    for trial in range(5):
        cost = torch.tensor(rng.random((4, 4)))
        rows, cols = hungarian(cost)
        best = min(sum(cost[i, p[i]].item() for i in range(4)) for p in itertools.permutations(range(4)))
        assert math.isclose(cost[rows, cols].sum().item(), best, rel_tol=1e-9)


def test_hungarian_rectangular_assigns_every_gt_once():
    cost = torch.tensor([[5.0, 1.0], [0.5, 9.0], [3.0, 3.0]])
    rows, cols = hungarian(cost)
    assert sorted(cols.tolist()) == [0, 1]
    assert dict(zip(cols.tolist(), rows.tolist())) == {0: 1, 1: 0}


def test_focal_cost_hand_value():
    logits = torch.tensor([[0.0, 2.0]])
    labels = torch.tensor([1, 0])
    a, g = 0.25, 2.0
    def cost(p):
        pos = -math.log(p + 1e-12) * a * (1 - p) ** g
        neg = -math.log(1 - p + 1e-12) * (1 - a) * p ** g
        return pos - neg
    p1 = 1 / (1 + math.exp(-2.0))
    expected = torch.tensor([[cost(p1), cost(0.5)]])
    assert torch.allclose(focal_cost(logits, labels, a, g), expected.float(), atol=1e-6)


def test_detection_matching_uses_focal_and_l1_on_first_8_dims():
    # two predictions with identical boxes: the class decides; velocity (dims 8, 9) never counts
    gt_code = torch.zeros(1, 10)
    boxes = torch.zeros(2, 10)
    boxes[0, 8:] = 100.0  # huge velocity error on query 0: ignored by the cost
    logits = torch.full((2, 10), -5.0)
    logits[0, 3] = 5.0    # query 0 is confident in class 3
    rows, cols = match_detection(logits, boxes, torch.tensor([3]), gt_code)
    assert rows.tolist() == [0] and cols.tolist() == [0]
    # now the L1 decides: same class scores, query 1 is far in cx
    logits[1, 3] = 5.0
    boxes[0, 0] = 10.0
    rows, _ = match_detection(logits, boxes, torch.tensor([3]), gt_code)
    assert rows.tolist() == [1]


def make_ring(p=20):
    angles = torch.linspace(0, 2 * math.pi, p)
    ring = torch.stack([angles.cos(), angles.sin()], -1)
    ring[-1] = ring[0]
    return ring


def test_polyline_orders_open_and_closed():
    line = torch.stack([torch.linspace(0, 1, 20), torch.zeros(20)], -1)
    orders = polyline_orders(line)
    assert orders.shape == (2, 20, 2)  # an open polyline: its two directions
    assert torch.equal(orders[0], line) and torch.equal(orders[1], line.flip(0))
    ring = make_ring()
    orders = polyline_orders(ring)
    assert orders.shape == (19, 20, 2)  # VAD's v2: a polygon's 19 shifts, one direction (fixed_num - 1)
    assert torch.equal(orders[0], ring)
    assert torch.allclose(orders[1, 0], ring[18]) and torch.allclose(orders[1, 1], ring[0])  # roll right by 1
    assert all(torch.allclose(o[0], o[-1]) for o in orders)  # closed again
    starts = {tuple(o[0].tolist()) for o in orders}
    assert len(starts) == 19  # each distinct point starts one order
    # one direction: every order runs counter-clockwise like the ring (positive signed area)
    area = lambda o: 0.5 * (o[:-1, 0] * o[1:, 1] - o[1:, 0] * o[:-1, 1]).sum()
    assert all(area(o) > 0 for o in orders)
    both = polyline_orders(ring, both_directions=True)
    assert both.shape == (38, 20, 2) and sum(area(o) < 0 for o in both) == 19


def test_order_indices_counts():
    assert order_indices(20, closed=False).shape == (2, 20)
    assert order_indices(20, closed=True).shape == (19, 20)
    assert order_indices(20, closed=True, both_directions=True).shape == (38, 20)
    idx = order_indices(5, closed=True)
    assert idx.tolist() == [[0, 1, 2, 3, 0], [3, 0, 1, 2, 3], [2, 3, 0, 1, 2], [1, 2, 3, 0, 1]]


def test_map_matching_takes_the_best_order():
    gt = torch.stack([torch.linspace(0.2, 0.8, 20), torch.full((20,), 0.5)], -1)
    orders, valid = padded_orders(gt[None])
    pred = gt.flip(0)[None] + 0.01  # the reversed line, slightly off
    cost, best = ordered_points_cost(pred, orders, valid)
    assert best.item() == 1
    assert math.isclose(cost.item(), 40 * 0.01, rel_tol=1e-4)
    logits = torch.zeros(1, 3)
    rows, cols, order = match_map(logits, pred, torch.tensor([0]), orders, valid)
    assert rows.tolist() == [0] and cols.tolist() == [0] and order.tolist() == [1]


def test_padded_orders_mixes_open_and_closed():
    line = torch.stack([torch.linspace(0, 1, 20), torch.zeros(20)], -1)
    ring = make_ring()
    orders, valid = padded_orders(torch.stack([line, ring]))
    assert orders.shape == (2, 19, 20, 2)
    assert valid[0].tolist() == [True, True] + [False] * 17 and valid[1].all()
    assert torch.equal(orders[0, :2], polyline_orders(line))
    assert torch.equal(orders[1], polyline_orders(ring))
    assert torch.equal(orders[0, 5], line)  # padding repeats the first order
    both, both_valid = padded_orders(torch.stack([line, ring]), both_directions=True)
    assert both.shape == (2, 38, 20, 2) and both_valid.sum(1).tolist() == [2, 38]
    assert torch.equal(both[1], polyline_orders(ring, both_directions=True))
    only_open, open_valid = padded_orders(line[None])
    assert only_open.shape == (1, 2, 20, 2) and open_valid.all()

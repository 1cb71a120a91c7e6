"""SparseDrive's temporal instance bank (model/sparse/instance_bank.py): an instance carried to the
next frame lands where the ego motion says, checked against positions computed by hand."""

import math

import torch

from causalvad.engine.run_config import run_preset
from causalvad.engine.build import build_model
from causalvad.model.sparse.instance_bank import BankState, EgoMotion, StateLayout
from causalvad.model.toy_samples import toy_batch


def can_bus(delta_xy, yaw, dyaw_deg, b=1):
    """The fields the compensation reads: [0:2] translation (global, m), [16] yaw (rad), [17] yaw change (deg)."""
    cb = torch.zeros(b, 18)
    cb[:, 0:2] = torch.tensor(delta_xy)
    cb[:, 16], cb[:, 17] = yaw, dyaw_deg
    return cb


# The previous ego heads north (yaw pi/2), drives 5 m north and turns left by 90 degrees (yaw pi).
# A point 2 m right and 10 m ahead of the previous ego is 5 m beyond the new position along the old
# heading, now the ego's right, and 2 m to the old right, now behind: (5, -2).
TURN = can_bus([0.0, 5.0], math.pi, 90.0)


def test_a_point_lands_where_the_ego_motion_says():
    motion = EgoMotion.from_can_bus(TURN)
    got = motion.points(torch.tensor([[[2.0, 10.0], [0.0, 0.0]]]))
    # the previous ego position: 5 m back along the old heading, now to the left
    assert torch.allclose(got, torch.tensor([[[5.0, -2.0], [-5.0, 0.0]]]), atol=1e-5)
    # no motion: the identity
    still = EgoMotion.from_can_bus(can_bus([0.0, 0.0], 0.3, 0.0))
    xy = torch.tensor([[[1.5, -7.0]]])
    assert torch.allclose(still.points(xy), xy, atol=1e-6)
    # straight ahead 4 m: everything comes 4 m closer
    ahead = EgoMotion.from_can_bus(can_bus([4.0 * math.cos(0.3), 4.0 * math.sin(0.3)], 0.3, 0.0))
    assert torch.allclose(ahead.points(xy), torch.tensor([[[1.5, -11.0]]]), atol=1e-5)


def test_a_moving_box_moves_by_its_velocity_then_by_the_ego_motion():
    motion = EgoMotion.from_can_bus(TURN)
    # at (2, 10), heading +y (sin 1, cos 0), 2 m/s along +y: 0.5 s later at (2, 11) in the old frame
    code = torch.tensor([[[2.0, 10.0, 0.6, 1.5, 0.8, 0.4, 1.0, 0.0, 0.0, 2.0]]])
    got = motion.boxes(code)[0, 0]
    assert torch.allclose(got[0:2], torch.tensor([6.0, -2.0]), atol=1e-5)
    assert torch.allclose(got[2:6], code[0, 0, 2:6])  # sizes and height stay
    assert torch.allclose(got[6:8], torch.tensor([0.0, 1.0]), atol=1e-5)  # now heading +x: sin 0, cos 1
    assert torch.allclose(got[8:10], torch.tensor([2.0, 0.0]), atol=1e-5)


def test_the_packed_state_round_trips():
    g = torch.Generator().manual_seed(0)
    layout = StateLayout(dim=8, k_det=3, k_map=2, map_points=5, queue=2)
    s = BankState(
        det_feat=torch.randn(2, 3, 8, generator=g), det_anchor=torch.randn(2, 3, 10, generator=g), det_conf=torch.rand(2, 3, generator=g),
        map_feat=torch.randn(2, 2, 8, generator=g), map_points=torch.rand(2, 2, 5, 2, generator=g), map_conf=torch.rand(2, 2, generator=g),
        memory=torch.randn(2, 4, 2, 8, generator=g), memory_valid=torch.rand(2, 4, 2, generator=g) > 0.5,
        ego_status=torch.randn(2, 5, generator=g),
    )
    back = layout.unpack(layout.pack(s))
    for name in s.__dataclass_fields__:
        assert torch.equal(getattr(back, name), getattr(s, name)), name


def test_the_model_carries_its_top_instances_to_where_the_ego_motion_puts_them():
    torch.manual_seed(0)
    cfg = run_preset("sparse-smoke")  # 2 detection layers: the carried instances join at layer 1
    model = build_model(cfg).eval()
    kd = cfg.model.sparse.temporal_det
    # layer 1 refines nothing: its boxes are its anchors (position, sizes, velocity)
    for p in model.detection.reg_branches[1][-1].parameters():
        torch.nn.init.zeros_(p)
    inputs = toy_batch(1).inputs
    with torch.no_grad():
        first = model(inputs)
        carried = model.layout.unpack(first.bev)
        second = model(inputs.replace(can_bus=TURN, scene_start=torch.tensor([False])), prev_bev=first.bev)
    prev = carried.det_anchor[0]  # (Kd,10) in the previous ego frame
    for i in range(kd):
        x, y = (prev[i, 0] + 0.5 * prev[i, 8]).item(), (prev[i, 1] + 0.5 * prev[i, 9]).item()
        expected = torch.tensor([y - 5.0, -x])  # the hand-computed turn above, for a general point
        assert torch.allclose(second.det_boxes[1, 0, i, 0:2], expected, atol=1e-4), i
        assert torch.allclose(second.det_boxes[1, 0, i, 2:6], prev[i, 2:6], atol=1e-5)
    # the bank kept the most confident instances of the first frame, best first
    score = first.det_logits[-1, 0].sigmoid().max(-1)[0]
    assert torch.allclose(carried.det_conf[0], score.topk(kd).values)
    # the ego's memory queue now holds the first frame's ego feature
    assert bool(carried.memory_valid[0, kd, -1]) and not bool(carried.memory_valid[0, kd, 0])

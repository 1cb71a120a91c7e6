"""Keypoints and their projection for SparseDrive's deformable feature aggregation
(model/sparse/deformable_aggregation.py), against positions computed by hand."""

import math

import torch

from causalvad.model.sparse.deformable_aggregation import (
    DeformableFeatureAggregation,
    box_keypoints,
    ego_to_camera,
    project_to_cameras,
    project_to_raster,
)
from causalvad.model.toy_samples import camera_rig


def test_box_keypoints_sit_on_the_box_faces():
    # a 2 m wide, 4 m long, 1.6 m high box at (3, 10, 0.8) heading +y
    code = torch.tensor([[[3.0, 10.0, math.log(2.0), math.log(4.0), 0.8, math.log(1.6), 1.0, 0.0, 0.0, 0.0]]])
    kp = box_keypoints(code)[0, 0]
    expected = torch.tensor([[3, 10, 0.8], [3, 12, 0.8], [3, 8, 0.8], [2, 10, 0.8], [4, 10, 0.8], [3, 10, 1.6], [3, 10, 0.0]])
    assert torch.allclose(kp, expected, atol=1e-5)
    learned = torch.tensor([[[[1.0, 1.0, 0.0]]]])  # the front-left corner
    assert torch.allclose(box_keypoints(code, learned)[0, 0, 7], torch.tensor([2.0, 12.0, 0.8]), atol=1e-5)


def test_projection_into_the_cameras_and_onto_the_raster():
    k, c2e = (torch.as_tensor(a, dtype=torch.float32)[None] for a in camera_rig(90, 160))
    ahead, behind = [0.0, 10.0, 1.6], [0.0, -10.0, 1.6]  # level with the cameras (mounted at 1.6 m)
    uv, visible = project_to_cameras(torch.tensor([[[ahead, behind]]]), k, ego_to_camera(c2e), (90, 160))
    assert torch.allclose(uv[0, 0, 0, 0], torch.tensor([0.5, 0.5]), atol=1e-5)  # CAM_FRONT's centre
    assert visible[0, 0, 0].tolist() == [True, False]
    assert visible[0, 3, 0].tolist() == [False, True]  # CAM_BACK sees the point behind
    assert torch.allclose(uv[0, 3, 0, 1], torch.tensor([0.5, 0.5]), atol=1e-5)
    uv, visible = project_to_raster(torch.tensor([[[[0.0, 0.0, 0.0], [15.0, 30.0, 0.0], [20.0, 0.0, 0.0]]]]))
    assert torch.allclose(uv[0, 0, 0, :2], torch.tensor([[0.5, 0.5], [1.0, 1.0]]))
    assert visible[0, 0, 0].tolist() == [True, False, False]


def test_aggregation_reads_only_visible_keypoints():
    torch.manual_seed(0)
    dfa = DeformableFeatureAggregation(dim=8, groups=2, views=2, keypoints=3)
    feats = torch.randn(1, 2, 8, 4, 4)
    uv = torch.rand(1, 2, 5, 3, 2)
    none = torch.zeros(1, 2, 5, 3, dtype=torch.bool)
    out = dfa(torch.randn(1, 5, 8), uv, none, feats)
    assert torch.allclose(out, dfa.output_proj.bias.expand(1, 5, 8))  # nothing seen: nothing read
    only_first = none.clone()
    only_first[:, 0] = True
    query = torch.randn(1, 5, 8)
    a = dfa(query, uv, only_first, feats)
    b = dfa(query, uv, only_first, torch.cat([feats[:, :1], feats[:, 1:] + 5.0], 1))
    assert torch.allclose(a, b, atol=1e-5)  # the unseen view does not matter

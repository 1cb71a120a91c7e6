"""The camera BEV encoder's geometry: a pillar samples the cameras it projects into, and the
previous BEV is warped by the ego motion. Hand-built rig, no world needed."""

import math

import torch

from causalvad.geometry import CAMERAS
from causalvad.model.bev_camera import (
    SpatialCrossAttention,
    align_previous_bev,
    preprocess_images,
    project_pillars,
)
from causalvad.model.bev_embedding import bev_grid_xy

H, W = 32, 64


def rig():
    """Six pinhole cameras at 1.6 m, 70 degree horizontal FOV, yawed (left positive) as nuScenes:
    FRONT 0, FRONT_RIGHT -55, FRONT_LEFT 55, BACK 180, BACK_LEFT 110, BACK_RIGHT -110 degrees."""
    yaws = {"CAM_FRONT": 0, "CAM_FRONT_RIGHT": -55, "CAM_FRONT_LEFT": 55, "CAM_BACK": 180, "CAM_BACK_LEFT": 110, "CAM_BACK_RIGHT": -110}
    f = (W / 2) / math.tan(math.radians(35))
    k = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    cam2ego = torch.zeros(6, 4, 4)
    for i, name in enumerate(CAMERAS):
        a = math.radians(yaws[name])
        forward = torch.tensor([-math.sin(a), math.cos(a), 0.0])  # ego: x right, y forward
        right = torch.tensor([math.cos(a), math.sin(a), 0.0])
        down = torch.tensor([0.0, 0.0, -1.0])
        cam2ego[i, :3, 0], cam2ego[i, :3, 1], cam2ego[i, :3, 2] = right, down, forward
        cam2ego[i, :3, 3] = torch.tensor([0.0, 0.0, 1.6])
        cam2ego[i, 3, 3] = 1.0
    return k.expand(1, 6, 3, 3).clone(), cam2ego[None]


def pillars(xys):
    z = torch.tensor([-1.5, -0.5, 0.5, 1.5])
    return torch.stack([torch.cat([torch.tensor(xy).float().expand(4, 2), z[:, None]], -1) for xy in xys])


def test_pillar_in_front_hits_front_camera_only_and_behind_back_only():
    k, c2e = rig()
    ref, hit = project_pillars(pillars([(0.0, 20.0), (0.0, -20.0), (12.0, 5.0)]), k, c2e, (H, W))
    cams = hit.any(-1)[0]  # (6, 3)
    assert [CAMERAS[i] for i in torch.nonzero(cams[:, 0]).flatten()] == ["CAM_FRONT"]
    assert [CAMERAS[i] for i in torch.nonzero(cams[:, 1]).flatten()] == ["CAM_BACK"]
    assert "CAM_FRONT_RIGHT" in [CAMERAS[i] for i in torch.nonzero(cams[:, 2]).flatten()]
    # straight ahead lands on the image's centre column, higher points higher in the image
    u = ref[0, 0, 0, :, 0]
    v = ref[0, 0, 0, :, 1]
    assert torch.allclose(u, torch.full_like(u, 0.5), atol=1e-5)
    assert (v[1:] < v[:-1]).all()


def test_spatial_cross_attention_reads_only_the_hit_camera():
    torch.manual_seed(0)
    k, c2e = rig()
    ref, hit = project_pillars(pillars([(0.0, 20.0), (0.0, -20.0)]), k, c2e, (H, W))
    d = 16
    sca = SpatialCrossAttention(d, heads=4, points=8, anchors=4)
    feats = torch.randn(1, 6, d, 4, 8, requires_grad=True)
    query = torch.randn(1, 2, d)
    out = sca(query, torch.zeros(1, 2, d), feats, ref, hit)
    for q, cam in ((0, "CAM_FRONT"), (1, "CAM_BACK")):
        grad, = torch.autograd.grad(out[0, q].sum(), feats, retain_graph=True)
        per_cam = grad.abs().flatten(2).sum(-1)[0]
        assert per_cam[CAMERAS.index(cam)] > 0
        others = [i for i in range(6) if i != CAMERAS.index(cam)]
        assert torch.all(per_cam[others] == 0)


def _sca_every_camera(sca, query, query_pos, features, reference, hit):
    """The plain form: every query sampled on every camera, the cameras it misses zeroed."""
    from causalvad.model.deformable import sample_values

    b, n_cam, d, fh, fw = features.shape
    nq = query.shape[1]
    q = query + query_pos
    off = sca.offsets(q).view(b, 1, nq, sca.heads, sca.anchors, sca.points, 2) / q.new_tensor([fw, fh])
    wts = sca.weights(q).view(b, 1, nq, sca.heads, sca.anchors * sca.points).softmax(-1)
    loc = (reference[:, :, :, None, :, None, :] + off).reshape(b * n_cam, nq, sca.heads, -1, 2)
    wts = wts.expand(b, n_cam, -1, -1, -1).reshape(b * n_cam, nq, sca.heads, -1)
    v = sca.value_proj(features.flatten(3).transpose(2, 3)).transpose(2, 3).reshape(b * n_cam, sca.heads, d // sca.heads, fh, fw)
    per_cam = sample_values(v, loc, wts).view(b, n_cam, nq, d)
    cam_hit = hit.any(-1).to(per_cam.dtype)
    summed = (per_cam * cam_hit.unsqueeze(-1)).sum(1)
    return sca.output_proj(summed / cam_hit.sum(1).clamp(min=1.0).unsqueeze(-1))


def test_spatial_cross_attention_rebatched_equals_every_camera_for_every_query():
    torch.manual_seed(1)
    d = 16
    sca = SpatialCrossAttention(d, heads=4, points=8, anchors=4).double()
    for p in sca.parameters():
        torch.nn.init.normal_(p, std=0.2)  # offsets and weights start at zero: make them count
    query = torch.randn(2, 40, d, dtype=torch.float64, requires_grad=True)
    feats = torch.randn(2, 6, d, 4, 8, dtype=torch.float64, requires_grad=True)
    ref = torch.rand(2, 6, 40, 4, 2, dtype=torch.float64)
    hit = torch.rand(2, 6, 40, 4) < 0.15  # some queries hit no camera, some several
    hit[1, 2] = False  # a camera no query hits
    got = sca(query, torch.zeros_like(query), feats, ref, hit)
    want = _sca_every_camera(sca, query, torch.zeros_like(query), feats, ref, hit)
    assert torch.allclose(got, want, atol=1e-12)
    weights = torch.randn_like(got)
    for a, b in zip(torch.autograd.grad((got * weights).sum(), [query, feats]), torch.autograd.grad((want * weights).sum(), [query, feats])):
        assert torch.allclose(a, b, atol=1e-12)


def test_preprocess_scales_intrinsics_with_the_resize():
    k, _ = rig()
    images = torch.full((1, 6, 3, H, W), 128, dtype=torch.uint8)
    x, k2 = preprocess_images(images, k, (H // 2, W * 2), (128.0, 128.0, 128.0), (2.0, 2.0, 2.0))
    assert x.shape == (6, 3, H // 2, W * 2) and torch.allclose(x, torch.zeros_like(x))
    assert torch.allclose(k2[0, 0, 0], k[0, 0, 0] * torch.tensor([2.0, 2.0, 2.0]))
    assert torch.allclose(k2[0, 0, 1], k[0, 0, 1] * torch.tensor([0.5, 0.5, 0.5]))
    # VAD-tiny's caffe-style normalisation: RGB input reversed to BGR, mean subtracted, std 1
    rgb = torch.zeros(1, 1, 3, 2, 2, dtype=torch.uint8)
    rgb[0, 0, 0] = 200  # red
    x, _ = preprocess_images(rgb, k[:, :1], (2, 2), (103.53, 116.28, 123.675), (1.0, 1.0, 1.0), bgr=True)
    assert torch.allclose(x[0, :, 0, 0], torch.tensor([-103.53, -116.28, 200 - 123.675]))


def test_previous_bev_is_shifted_by_the_ego_motion():
    h, w = 20, 10  # 3 m cells along y and x
    xy = bev_grid_xy(h, w)
    prev = (xy[:, 1] * 10 + xy[:, 0]).view(1, h * w, 1)  # a feature that encodes its own position
    can_bus = torch.zeros(1, 18)
    can_bus[0, 16] = math.pi / 2           # heading north: ego forward = global +y
    can_bus[0, 1] = 3.0                    # moved 3 m forward since the previous key frame
    out = align_previous_bev(prev, can_bus, h, w).view(h, w)
    # the current cell at ego y was at y + 3 in the previous frame: one row further ahead
    assert torch.allclose(out[:-1], prev.view(h, w)[1:], atol=1e-4)
    assert torch.all(out[-1] == 0)  # the new front row was not seen before
    # turning by 180 degrees on the spot mirrors the grid
    can_bus = torch.zeros(1, 18)
    can_bus[0, 16] = math.pi / 2
    can_bus[0, 17] = 180.0
    out = align_previous_bev(prev, can_bus, h, w).view(h, w)
    assert torch.allclose(out, prev.view(h, w).flip(0).flip(1), atol=1e-4)

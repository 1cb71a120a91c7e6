"""The metrics and transforms on a real (smoke) VAD model's decoded outputs, end to end."""

import numpy as np
import pytest
import torch
from test_eval_helpers import eval_sample

from causalvad.data.batch import collate
from causalvad.eval.detection import detection_metrics_from_predictions
from causalvad.eval.map_ap import map_ap_from_predictions
from causalvad.eval.motion import motion_metrics_from_predictions
from causalvad.eval.planning import planning_metrics
from causalvad.eval.robustness import context_noise, perturb_ego_velocity


@pytest.mark.slow
def test_metrics_and_transforms_on_a_smoke_vad():
    from causalvad.model.config import model_preset
    from causalvad.model.predictions import decode
    from causalvad.model.vad import VAD

    torch.manual_seed(0)
    model = VAD(model_preset("smoke")).eval()
    samples = []
    for i in range(3):
        s = eval_sample(f"i{i}", boxes=[[2.0 * i, 10, 0, 2, 4.5, 1.6, 1.57]], labels=[0],
                        map_polylines=[np.stack([np.full(20, 1.75), np.linspace(-30, 30, 20)], 1)], map_labels=[0])
        samples.append(s.replace(raster=np.random.default_rng(i).random((3, 100, 100)).astype(np.float32)))
    inputs = collate(samples).inputs
    with torch.no_grad():
        clean = decode(model(inputs)).numpy()
        with context_noise(model, "agent", 0.9, seed=0):
            noisy = decode(model(inputs)).numpy()
        slowed = decode(model(perturb_ego_velocity(inputs, factor=0.0))).numpy()
    assert np.array_equal(noisy["det_boxes"], clean["det_boxes"])      # noise only downstream of the site
    assert not np.array_equal(noisy["plan"], clean["plan"])
    assert not np.array_equal(slowed["plan"], clean["plan"])            # the CAN bus reaches the planner
    p = planning_metrics(clean["plan"], samples)
    assert p["num_frames"] == 3 and np.isfinite(p["L2"]["avg"])
    d = detection_metrics_from_predictions(clean, samples)
    assert 0.0 <= d["mAP"] <= 1.0 and d["classes"] == ["car"]
    assert 0.0 <= map_ap_from_predictions(clean, samples)["mAP"] <= 1.0
    assert motion_metrics_from_predictions(clean, samples)["per_class"]["car"]["num_gt_full_future"] == 3

"""The real path's last step: samples converted through the devkit feed the `tiny` preset (camera encoder)."""

import pytest
import torch

# the devkit is an optional extra: without it these tests skip, visibly; our own modules import plainly
pytest.importorskip("nuscenes", reason="needs the nuscenes extra: pip install 'causalvad[nuscenes]'")

from causalvad.world import generate as world_generate  # noqa: E402

from causalvad.engine.run_config import run_preset  # noqa: E402
from causalvad.data.batch import collate  # noqa: E402
from causalvad.data.nuscenes_convert import convert_nuscenes  # noqa: E402
from causalvad.data.nuscenes_export import export_nuscenes  # noqa: E402
from causalvad.data.store import open_store  # noqa: E402
from causalvad.engine.build import build_model  # noqa: E402


@pytest.mark.slow
def test_tiny_preset_runs_on_converted_samples(tmp_path):
    from causalvad.world.config import world_preset

    world_generate.generate_world(tmp_path / "world", world_preset("smoke"), splits=["val"], progress=False, workers=1)
    export_nuscenes(tmp_path / "world", "val", tmp_path / "nusc", version="v1.0-mini", progress=False)
    convert_nuscenes(tmp_path / "nusc", "v1.0-mini", tmp_path / "store", split="export", progress=False, images="lazy")
    store = open_store(tmp_path / "store", "export")
    batch = collate([store[0]])
    assert batch.inputs.images.shape[:3] == (1, 6, 3)
    cfg = run_preset("tiny")
    assert cfg.model.bev_encoder == "camera" and cfg.model.backbone == "resnet50"
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    with torch.no_grad():
        outputs = model(batch.inputs)
    assert outputs.plan.shape == (1, 6, 2) and torch.isfinite(outputs.plan).all()
    assert outputs.det_logits.shape[-2:] == (300, 10)
    assert outputs.map_points.shape[-3:] == (100, 20, 2)

"""`causalvad profile --preset sparse-tiny`: SparseDrive's parameters by stage and the SCIS overhead,
side by side. The images are shrunk to keep it cheap: no parameter depends on the image size."""

import json

from causalvad.cli import main
from causalvad.engine.run_config import run_preset
from causalvad.engine.profile import format_profile, profile
from causalvad.model.sparse.model import STAGES

SMALL_IMAGES = ["model.image_h=64", "model.image_w=160"]


def test_profile_sparse_tiny_gives_parameters_by_stage_and_scis_overhead():
    result = profile(run_preset("sparse-tiny", SMALL_IMAGES), repeats=1, warmup=0)
    assert result["arch"] == "sparsedrive"
    base, scis = result["VAD"]["parameters"], result["CausalVAD"]["parameters"]
    assert list(base) == [*STAGES, "total"]
    assert base["raster_encoder"] == 0 and base["backbone"] > 20e6  # the camera preset's ResNet-50
    assert base["planning_stages"] == 0  # parallel SparseDrive
    assert base["sites"] == 0 and scis["sites"] > 0
    assert all(base[s] == scis[s] for s in STAGES if s != "sites")
    assert result["overhead"]["parameters"] == scis["total"] - base["total"] > 0
    text = format_profile(result)
    assert "SparseDrive" in text and "+SCIS" in text and "motion_planner" in text and "SCIS overhead" in text


def test_profile_cli_on_sparse_i(capsys):
    assert main(["profile", "--preset", "sparse-smoke", "--repeats", "1", "--json", "--threads", "1", "model.sparse.plan_stages=3"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["VAD"]["parameters"]["planning_stages"] > 0

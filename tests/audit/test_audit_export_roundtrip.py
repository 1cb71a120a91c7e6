"""One pair through the nuScenes export, an outside planner and the file contract: export-nuscenes
--pairs -> the devkit opens it -> a constant-velocity plan from the exported CAN bus, named by the
export's token map -> pairs/NAME.npz -> audit --predictions."""

import json
import warnings

import numpy as np
import pytest
from audit_pairs import braking, write_pair_store
from sample_factory import write_store

from causalvad.audit.run import load_audit
from causalvad.cli import main
from causalvad.data.store import open_store

pytest.importorskip("nuscenes")


def cv_plans_from_export(dataroot, version="v1.0-mini") -> dict:
    """What a nuScenes planner outside causalvad does: read the export with the devkit, plan
    (here: hold the CAN bus velocity for 3 s), and name each plan by the export's token map."""
    from nuscenes.can_bus.can_bus_api import NuScenesCanBus
    from nuscenes.nuscenes import NuScenes

    nusc = NuScenes(version=version, dataroot=str(dataroot), verbose=False)
    can = NuScenesCanBus(dataroot=str(dataroot))
    names = json.loads((dataroot / "causalvad_tokens.json").read_text())["samples"]
    plans = {}
    for sample in nusc.sample:
        scene = nusc.get("scene", sample["scene_token"])["name"]
        pose = [m for m in can.get_messages(scene, "pose") if m["utime"] <= sample["timestamp"]][-1]
        forward, left = pose["vel"][0], pose["vel"][1]  # nuScenes ego frame: x forward, y left
        t = 0.5 * np.arange(1, 7)[:, None]
        plans[names[sample["token"]]] = np.concatenate([-left * t, forward * t], axis=1)  # ours: x right, y forward
    return plans


def test_a_pair_round_trips_through_the_export_and_the_file_contract(tmp_path):
    world = write_store(tmp_path / "world", {"val": 4})
    val = list(open_store(world, "val"))
    write_pair_store(tmp_path / "pairs", {"lead_braking": ("causal", [(val[0], braking(val[0]))])})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the hand-made samples carry no camera images
        assert main(["export-nuscenes", "--pairs", str(tmp_path / "pairs"), "--out", str(tmp_path / "nusc"),
                     "--version", "v1.0-mini"]) == 0
    root = tmp_path / "nusc" / "lead_braking"
    plans = cv_plans_from_export(root)
    assert sorted(plans) == ["lead_braking-0-factual", "lead_braking-0-intervened"]  # each arm its own scene
    pred = tmp_path / "pred"
    (pred / "pairs").mkdir(parents=True)
    np.savez(pred / "pairs" / "lead_braking.npz", token=np.array(list(plans), dtype=np.str_), plan=np.stack(list(plans.values())))
    np.savez(pred / "val.npz", token=np.array([s.token for s in val]), plan=np.stack([s.ego_future for s in val]))
    out = tmp_path / "audit.json"
    assert main(["audit", "--predictions", str(pred), "--data", str(world), "--pairs", str(tmp_path / "pairs"),
                 "--out", str(out), "--bootstrap", "20", "--quiet"]) == 0
    arrays = load_audit(out).arrays
    pair = [s for s in open_store(tmp_path / "pairs", "lead_braking")]
    np.testing.assert_allclose(plans["lead_braking-0-factual"], pair[0].ego_future, atol=1e-6)  # this world drives at constant speed
    # the CAN bus is the arms' shared past: the plan does not move, so the error is the expert's whole response
    assert arrays["pairs/lead_braking/plan_response"] == pytest.approx([0.0], abs=1e-9)
    np.testing.assert_allclose(arrays["pairs/lead_braking/response_error"], arrays["pairs/lead_braking/expert_response"])
    assert arrays["pairs/lead_braking/expert_response"][0] > 1.0

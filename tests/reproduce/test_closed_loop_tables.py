"""The closed-loop and zero-shot tables of reproduce (``eval.closed_loop_tables``) on the smoke world."""

import dataclasses
import json

import pytest

from causalvad.reproduce import closed_loop_tables as clt
from causalvad.world.config import world_preset


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    from causalvad.world.generate import generate_world

    root = tmp_path_factory.mktemp("clt") / "world"
    generate_world(root, dataclasses.replace(world_preset("smoke"), sensors=("raster",), num_train=20), splits=["train"],
                   progress=False, workers=1)
    return root


@pytest.fixture(scope="module")
def tables(world_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("clt-out")
    planners = {"Constant velocity": [(0, "constant-velocity"), (1, "constant-velocity")], "Always brake": [(0, "always-brake")]}
    return out, planners, clt.closed_loop_tables(out, world_dir, planners, routes=2, seeds=2, progress=False, inertia_routes=2)


def test_cells_mean_and_std():
    assert clt._cell([1.0, 3.0]) == {"mean": 2.0, "std": pytest.approx(2 ** 0.5), "n": 2}
    assert clt._cell([0.5, None]) == {"mean": 0.5, "std": 0.0, "n": 1}
    assert clt._cell([None]) == {"mean": None, "std": None, "n": 0}
    assert clt._f({"mean": 0.5, "std": 0.1, "n": 2}, 1, 100.0) == "50.0 ± 10.0"
    assert clt._f({"mean": None, "std": None, "n": 0}, 2) == "–"


def test_slug_and_shift():
    from causalvad.filenames import seed_stem, slug

    assert slug("CausalVAD (oracle)") == "causalvad-oracle" and seed_stem("VAD", 2) == "vad-s2"
    assert clt.drive_path("OUT", "CausalVAD", 0).name == "causalvad-s0.json"
    with pytest.raises(ValueError, match="empty file name"):
        slug("()")
    w = clt.shifted_world(world_preset("smoke"))
    assert w.ego_inertia == 0.0 and w.raster_noise == 0.06 and w.num_train == world_preset("smoke").num_train
    with pytest.raises(ValueError, match="road_width"):
        clt.shifted_world(world_preset("smoke"), {"road_width": 4.0})


def test_tables_cached_per_planner_and_seed(tables, world_dir):
    out, _, t = tables
    files = sorted(p.name for p in (out / "drive").iterdir())
    assert files == ["always-brake-s0.json", "constant-velocity-s0.json"]  # a seedless spec is driven once
    cached = json.loads((out / "drive" / "constant-velocity-s0.json").read_text())
    assert cached["routes"] == 2 and set(cached["zero_shot"]) == set(clt.PERTURBATIONS)
    from causalvad.data.fingerprint import world_fingerprint  # the block is a DRIVE.json that drive-compare checks

    assert cached["closed_loop"]["world_fingerprint"] == world_fingerprint(world_dir)
    cv, brake = t["closed_loop"]["Constant velocity"], t["closed_loop"]["Always brake"]
    assert cv["driving_score"]["n"] == 1 and cv["driving_score"]["std"] == 0.0
    assert brake["route_completion"]["mean"] < 0.05 and brake["inertia_start_rate"]["mean"] == 0.0
    assert brake["inertia_false_start_rate"]["mean"] == 0.0
    assert set(t["zero_shot"]["Always brake"]) == {"none"}
    # x0: constant velocity reads speed 0 and stands still, so it makes less progress
    assert t["zero_shot"]["Constant velocity"]["×0"]["ep"]["mean"] < t["zero_shot"]["Constant velocity"]["none"]["ep"]["mean"]


def test_tables_resume_without_driving(tables, world_dir, monkeypatch):
    out, planners, t = tables

    def refuse(*a, **k):
        raise AssertionError("drove again although the cache holds the result")

    monkeypatch.setattr(clt, "drive_planner", refuse)
    again = clt.closed_loop_tables(out, world_dir, planners, routes=2, seeds=2, progress=False, inertia_routes=2)
    assert json.dumps(again, sort_keys=True) == json.dumps(t, sort_keys=True)


def test_lines(tables):
    lines = clt.closed_loop_lines(tables[2])
    text = "\n".join(lines)
    assert "| Constant velocity |" in text and "## Zero-shot" in text and "ego_inertia=0.0" in text
    brake_row = next(line for line in lines if line.startswith("| Always brake |") and "n/a" in line)
    assert brake_row.count("n/a") == len(clt.PERTURBATIONS) - 1


def test_bad_planners(world_dir, tmp_path):
    with pytest.raises(ValueError, match="no \\(seed, spec\\)"):
        clt.closed_loop_tables(tmp_path, world_dir, {"X": []}, routes=1, seeds=1, progress=False)
    with pytest.raises(ValueError, match="routes=0"):
        clt.closed_loop_tables(tmp_path, world_dir, {"X": [(0, "expert")]}, routes=0, seeds=1, progress=False)


def test_ego_mlp_cache_falls_back_to_the_output(world_dir, tmp_path, monkeypatch):
    """A read-only world store: the fit step writes the ego-mlp weights to cache_dir/baselines, and
    scoring then reads them from there."""
    import os
    from pathlib import Path

    from causalvad.eval.evaluate import ego_mlp_for, fit_ego_mlp

    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, *a, **k: False if Path(p).is_relative_to(world_dir) else real(p, mode, *a, **k))
    assert fit_ego_mlp(world_dir, seed=3, cache_dir=tmp_path) == tmp_path / "baselines" / "ego-mlp-seed3.pt"
    assert (tmp_path / "baselines" / "ego-mlp-seed3.pt").is_file()
    assert not (world_dir / "baselines" / "ego-mlp-seed3.pt").exists()
    assert ego_mlp_for(world_dir, seed=3, cache_dir=tmp_path) is not None
    with pytest.raises(OSError, match="read-only store"):
        fit_ego_mlp(world_dir, seed=4)


def test_scoring_the_ego_mlp_never_fits_it(world_dir):
    """Fitting is its own step: without a fit, scoring is an error naming the step, and writes nothing."""
    from causalvad.eval.evaluate import ego_mlp_for

    with pytest.raises(FileNotFoundError, match="causalvad fit-ego-mlp --data .* --seed 5"):
        ego_mlp_for(world_dir, seed=5)
    assert not (world_dir / "baselines" / "ego-mlp-seed5.pt").exists()


def test_paired_differences_and_claim_verdicts_from_the_cache(tables, world_dir, monkeypatch):
    """Against a reference among the planners: paired route intervals and the paper's closed-loop
    claims, from the cached files alone; one seed judges nothing."""
    out, planners, _ = tables
    monkeypatch.setattr(clt, "drive_planner", lambda *a, **k: pytest.fail("drove although the cache holds the result"))
    t = clt.closed_loop_tables(out, world_dir, planners, routes=2, seeds=2, progress=False, inertia_routes=2,
                               reference="Constant velocity", claims_of="Always brake")
    brake = t["paired"]["planners"]["Always brake"]["metrics"]
    cv_ds = t["closed_loop"]["Constant velocity"]["driving_score"]["mean"]
    assert brake["driving_score"]["difference"]["value"] == pytest.approx(
        t["closed_loop"]["Always brake"]["driving_score"]["mean"] - cv_ds, abs=1e-5)
    assert t["paired"]["routes"] == 2 and t["paired"]["planners"]["Constant velocity"]["seeds"] == 1
    assert [v["verdict"] for v in t["verdicts"]] == ["not judged (1 seed; 3 needed)"] * 3
    text = "\n".join(clt.closed_loop_lines(t))
    assert "Paired differences to Constant velocity over the same 2 routes" in text and "| Always brake | " in text
    assert "higher driving score (paper, Bench2Drive" in text
    assert "Constant velocity, Always brake: one seed, so their intervals hold the routes' noise only." in text
    assert t["paired"]["planners"]["Always brake"]["files"] == [str(clt.drive_path(out, "Always brake", 0))]
    plain = clt.closed_loop_tables(out, world_dir, planners, routes=2, seeds=2, progress=False, inertia_routes=2)
    assert "paired" not in plain and "verdicts" not in plain  # no VAD among these planners
    cache_only = clt.closed_loop_tables(out, world_dir, planners, routes=2, seeds=2, progress=False, inertia_routes=2,
                                        reference=None, claims_of="Always brake")
    assert "paired" not in cache_only and "verdicts" not in cache_only


def test_a_cached_drive_is_reused_only_under_the_same_driving_and_pdms_rules(tables, world_dir):
    from causalvad.sim.profile import driving_rules, pdms_rules, profile_record

    out, _, _ = tables
    cached = json.loads((out / "drive" / "constant-velocity-s0.json").read_text())
    args = ("constant-velocity", 2, 2, world_dir.resolve(), None)
    assert clt._matches(cached, *args)  # the tables' own file, under today's default rules
    legacy = json.loads(json.dumps(profile_record(driving_rules("legacy"), pdms_rules("navsim-v1"))))
    box = json.loads(json.dumps(profile_record(driving_rules(), pdms_rules("navsim-v1-box"))))
    assert not clt._matches(cached, *args, profile=legacy)  # other driving rules
    assert not clt._matches(cached, *args, profile=box)  # other PDMS rules
    before = {**cached, "closed_loop": {k: v for k, v in cached["closed_loop"].items() if k != "profile"}}
    assert not clt._matches(before, *args)  # a file from before profiles
    changed = json.loads(json.dumps(cached))
    changed["closed_loop"]["profile"]["driving"]["blocked_s"] += 1.0  # one rule's value moved
    assert not clt._matches(changed, *args)

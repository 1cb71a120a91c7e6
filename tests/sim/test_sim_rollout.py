"""An outside planner (examples/idm_planner.py) driven through gymnasium.make, its rollout file
scored by `causalvad score-rollout`: the same DRIVE.json as `causalvad drive` gives the same
planner, and `drive-compare` pairs it with another run."""

import importlib.util
import json
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from causalvad.cli import main
from causalvad.config import to_dict
from causalvad.sim.drive import run_drive
from causalvad.sim.env import DrivingEnv
from causalvad.sim.rollout import load_rollout, score_rollout

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
DURATION_S = 8.0  # short routes: a few env steps each
ROUTES = 2


def _example(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class AsPackagePlanner:
    """The outside planner behind the package's batched interface (what `causalvad drive` calls)."""

    def __init__(self, plan):
        self.plan = plan

    def plan_batch(self, queries, size=1):
        plans = [self.plan(DrivingEnv.observation_of(q.sample)).astype(np.float32).astype(np.float64) for q in queries]
        return np.stack(plans), [None] * len(queries)


def drive_outside(world, planner, path, routes=ROUTES):
    """The outsider's loop: gymnasium.make, reset per route, answer the PDMS frames, step to the end."""
    env = gymnasium.make("causalvad.sim.env:causalvad/DrivingWorld-v0", world=world, split="val", duration_s=DURATION_S)
    rec = {"plan": [], "plan_route": [], "pdms_plan": [], "pdms_route": [], "pdms_step": []}
    for position in range(routes):
        obs, _ = env.reset(options={"route": position})
        assert env.observation_space.contains(obs)
        for step, frame in env.unwrapped.pdms_observations(2.0):
            rec["pdms_plan"].append(planner(frame))
            rec["pdms_route"].append(position)
            rec["pdms_step"].append(step)
        while True:
            action = planner(obs).astype(np.float32)
            assert env.action_space.contains(action)
            rec["plan"].append(action)
            rec["plan_route"].append(position)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    np.savez(path, format="causalvad-rollout/1", split="val", route=np.arange(routes), duration_s=DURATION_S,
             **{k: np.array(v) for k, v in rec.items()})
    return path


@pytest.fixture(scope="module")
def outside(raster_world, tmp_path_factory):
    root = tmp_path_factory.mktemp("rollout")
    planner = _example("idm_planner").IDMPlanner()
    return planner, drive_outside(raster_world, planner, root / "ROLLOUT.npz")


def test_the_outside_rollout_scores_as_drive_scores_the_same_planner(raster_world, outside):
    planner, path = outside
    scored = score_rollout(raster_world, load_rollout(path), name="idm")
    inside = run_drive(raster_world, "val", AsPackagePlanner(planner), routes=ROUTES, duration_s=DURATION_S, pdms_every_s=2.0)
    for key in ("routes", "driving", "pdms", "profile", "split", "world_seed", "reactive", "replan_hz", "pdms_every_s"):
        assert scored[key] == inside[key], key
    assert scored["planner"] == "idm" and scored["planner_record"]["rollout"] == str(path)
    assert scored["pdms"]["num_frames"] > 0 and len(scored["routes"]) == ROUTES
    assert 0.0 <= scored["driving"]["driving_score"] <= 100.0


def test_score_rollout_writes_a_drive_json_that_drive_compare_pairs(raster_world, outside, tmp_path, capsys):
    _, path = outside
    # the command reads the world a store records in its manifest; a manifest holding the fixture's config is enough
    (tmp_path / "world" / "train").mkdir(parents=True)
    (tmp_path / "world" / "train" / "manifest.json").write_text(json.dumps(
        {"meta": {"generator": "causalvad.world/1", "config": to_dict(raster_world)}}))
    assert main(["score-rollout", "--data", str(tmp_path / "world"), "--rollout", str(path), "--name", "idm",
                 "--out", str(tmp_path / "idm.json")]) == 0
    assert "closed loop: idm on val" in capsys.readouterr().out
    expert = run_drive(raster_world, "val", "expert", routes=ROUTES, duration_s=DURATION_S, pdms_every_s=2.0)
    (tmp_path / "expert.json").write_text(json.dumps(expert))
    assert main(["drive-compare", "--reference", "expert", "--planner", f"expert={tmp_path / 'expert.json'}",
                 "--planner", f"idm={tmp_path / 'idm.json'}", "--bootstrap", "50", "--out", str(tmp_path / "cmp.json")]) == 0
    result = json.loads((tmp_path / "cmp.json").read_text())
    assert set(result["planners"]) == {"expert", "idm"}
    assert result["planners"]["idm"]["metrics"]["driving_score"]["difference"]["value"] <= 0.0  # the expert is the ceiling


def test_a_rollout_that_does_not_match_its_episodes_is_refused(raster_world, outside, tmp_path):
    _, path = outside
    data = dict(np.load(path))
    short = {**data, "plan": data["plan"][:-1], "plan_route": data["plan_route"][:-1]}
    np.savez(tmp_path / "short.npz", **short)
    with pytest.raises(ValueError, match="end before the episode does"):
        score_rollout(raster_world, load_rollout(tmp_path / "short.npz"))
    np.savez(tmp_path / "nopdms.npz", **{k: v for k, v in data.items() if not k.startswith("pdms_")})
    with pytest.raises(ValueError, match="PDMS key frames"):
        score_rollout(raster_world, load_rollout(tmp_path / "nopdms.npz"))
    np.savez(tmp_path / "bad.npz", **{**data, "format": "something-else"})
    with pytest.raises(ValueError, match="causalvad-rollout/1"):
        load_rollout(tmp_path / "bad.npz")

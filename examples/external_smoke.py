"""The outside planner (idm_planner.py) through both contracts, on a world store: the causal audit
from predictions files, and the closed loop in the registered gymnasium env.

    python examples/external_smoke.py --world WORLD [--pairs PAIRS] --out OUT [--routes 3]

writes OUT/predictions/ (SPLIT.npz, pairs/NAME.npz), OUT/AUDIT.json, OUT/ROLLOUT.npz and
OUT/DRIVE.json, by way of the documented command line (`causalvad audit --predictions`,
`causalvad score-rollout`). Of causalvad it uses only the documented contracts: the store reader
(``causalvad.data.store.open_store``: the stored frames, one ``DrivingSample`` each) and the env
id; the planner itself imports numpy alone.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from idm_planner import IDMPlanner  # beside this file, not a package

from causalvad.data.store import open_store  # the documented store reader

ENV_ID = "causalvad.sim.env:causalvad/DrivingWorld-v0"
PDMS_EVERY_S = 2.0


def splits_of(root: Path) -> list[str]:
    return sorted(p.parent.name for p in root.glob("*/manifest.json"))


def observation(sample) -> dict:
    """What the env hands a planner, from a stored frame (the same fields)."""
    obs = {"ego_status": sample.ego_status, "command": int(sample.command), "ego_history": sample.ego_history}
    if sample.raster is not None:
        obs["raster"] = sample.raster
    return obs


def write_predictions(path: Path, planner, root: Path, split: str) -> None:
    samples = list(open_store(root, split))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, token=np.array([s.token for s in samples], dtype=np.str_),
             plan=np.stack([planner(observation(s)) for s in samples]).astype(np.float64))


def audit(planner, world: Path, pairs: Path | None, out: Path) -> None:
    pred = out / "predictions"
    for split in [s for s in splits_of(world) if s == "val" or s.startswith("cf_")]:
        write_predictions(pred / f"{split}.npz", planner, world, split)
    for name in splits_of(pairs) if pairs else []:
        write_predictions(pred / "pairs" / f"{name}.npz", planner, pairs, name)
    cmd = [sys.executable, "-m", "causalvad", "audit", "--predictions", str(pred), "--data", str(world),
           "--out", str(out / "AUDIT.json"), "--quiet"] + (["--pairs", str(pairs)] if pairs else [])
    subprocess.run(cmd, check=True)


def drive(planner, world: Path, routes: int, out: Path, duration_s: float | None = None) -> Path:
    """Drive routes 0..routes-1 of val through gymnasium.make, record a rollout file, score it."""
    env = gymnasium.make(ENV_ID, data=str(world), split="val", duration_s=duration_s)
    plans, plan_route, pdms_plans, pdms_route, pdms_step = [], [], [], [], []
    for position in range(routes):
        obs, _ = env.reset(options={"route": position})
        for step, frame in env.unwrapped.pdms_observations(PDMS_EVERY_S):  # NAVSIM-style key frames, open loop
            pdms_plans.append(planner(frame))
            pdms_route.append(position)
            pdms_step.append(step)
        while True:
            action = planner(obs).astype(np.float32)  # the action space's dtype; the file keeps exactly what was sent
            plans.append(action)
            plan_route.append(position)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    rollout = out / "ROLLOUT.npz"
    np.savez(rollout, format="causalvad-rollout/1", split="val", route=np.arange(routes), plan=np.stack(plans),
             plan_route=np.array(plan_route), pdms_plan=np.stack(pdms_plans).reshape(-1, 6, 2),
             pdms_route=np.array(pdms_route, dtype=np.int64), pdms_step=np.array(pdms_step, dtype=np.int64),
             pdms_every_s=PDMS_EVERY_S, duration_s=np.nan if duration_s is None else duration_s)
    subprocess.run([sys.executable, "-m", "causalvad", "score-rollout", "--data", str(world), "--rollout", str(rollout),
                    "--name", "idm", "--out", str(out / "DRIVE.json")], check=True)
    return out / "DRIVE.json"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--world", required=True, type=Path, help="world store folder (causalvad generate)")
    p.add_argument("--pairs", default=None, type=Path, help="paired-intervention folder (causalvad interventions)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--routes", type=int, default=3, help="val routes to drive (route i is every planner's route i)")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    planner = IDMPlanner()
    audit(planner, args.world, args.pairs, args.out)
    drive(planner, args.world, args.routes, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

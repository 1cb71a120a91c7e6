"""Closed-loop planners: one interface, ``planner(sample: DrivingSample) -> plan (6,2)`` (ego frame
of the sample, m, at 0.5 ... 3.0 s), plus ``reset()`` at each route start.

  RUN or RUN/last.pt     a trained VAD / CausalVAD, its final checkpoint (``audit.planners``'
                         ``load_planner``, which refuses best.pt); a temporal model gets its
                         previous BEV within a route
  constant-velocity      ``eval.baselines.ConstantVelocity``
  ego-mlp                the ego-status MLP trained on the world's train split (cached beside it)
  expert                 the world's expert re-planning from the simulated ego: it drives
                         ``world.expert.simulate_expert`` for 3 s from the current state (through
                         its ``replay`` argument) among the agents' known tracks. Privileged: it
                         reads the env, not the sample.
  always-brake           the plan "stand still" (EP and RC must come out near 0)

``perturb`` ({'factor': x} or {'fixed_mps': v}, ``eval.evaluate.parse_perturb``) applies
``eval.robustness.perturb_ego_velocity`` to what a learned planner or a baseline reads.
"""

from __future__ import annotations

import numpy as np
import torch

from causalvad.data.batch import collate
from causalvad.geometry import FUTURE_STEPS
from causalvad.world.expert import EgoTrack, simulate_expert
from causalvad.world.frames import EgoFrame
from causalvad.world.simulate import _cones

PLANNER_NAMES = ("constant-velocity", "ego-mlp", "expert", "always-brake")


class InputsPlanner:
    """Any ``plan(inputs) -> (B,6,2)`` planner (the baselines) on one sample."""

    def __init__(self, planner, perturb: dict | None = None):
        self.planner, self.perturb = planner, perturb

    def reset(self):
        pass

    @torch.no_grad()
    def __call__(self, sample) -> np.ndarray:
        from causalvad.eval.robustness import perturb_ego_velocity

        inputs = collate([sample]).inputs
        if self.perturb:
            inputs = perturb_ego_velocity(inputs, **self.perturb)
        return self.planner.plan(inputs)[0].detach().cpu().numpy().astype(np.float64)


class ModelPlanner:
    """A trained model; a temporal one carries its previous BEV through a route."""

    def __init__(self, model, perturb: dict | None = None):
        self.model, self.perturb = model, perturb
        self.temporal = bool(getattr(model, "temporal", False))
        self.device = next(model.parameters()).device
        self.prev_bev = None

    def reset(self):
        self.prev_bev = None

    @torch.no_grad()
    def __call__(self, sample) -> np.ndarray:
        from causalvad.eval.robustness import perturb_ego_velocity

        inputs = collate([sample], scene_start=[self.prev_bev is None]).inputs.to(self.device)
        if self.perturb:
            inputs = perturb_ego_velocity(inputs, **self.perturb)
        out = self.model(inputs, prev_bev=self.prev_bev if self.temporal else None)
        self.prev_bev = out.bev if self.temporal else None
        return out.plan[0].detach().float().cpu().numpy().astype(np.float64)


class AlwaysBrake:
    def reset(self):
        pass

    def __call__(self, sample) -> np.ndarray:
        return np.zeros((FUTURE_STEPS, 2))


class ExpertPlanner:
    """The world's expert, re-planning from the env's simulated ego (privileged)."""

    def __init__(self, env):
        self.env = env

    def reset(self):
        pass

    def __call__(self, sample=None) -> np.ndarray:
        return expert_plan(self.env.route, self.env.ego, self.env.tracks, self.env.step_index)


def expert_plan(route, ego: EgoTrack, tracks, step: int) -> np.ndarray:
    """The expert's 3 s plan from the ego state at sim ``step`` (ego frame, (6,2) m)."""
    from causalvad.sim.observe import window

    scene = route.sim.scene
    per = int(round(0.5 / scene.dt))
    steps = FUTURE_STEPS * per + 2
    k0 = step - 1
    replay = EgoTrack(ego.xy[k0:step + 1].copy(), ego.yaw[k0:step + 1].copy(), ego.speed[k0:step + 1].copy(),
                      ego.accel[k0:step + 1].copy(), ego.yaw_rate[k0:step + 1].copy())
    drive = simulate_expert(scene.route, window(tracks, k0, k0 + steps), steps, scene.dt, scene.cruise, float(ego.speed[k0]),
                            0.0, _cones(scene.specs), replay=replay, replay_steps=1)
    frame = EgoFrame(ego.xy[step], ego.yaw[step])
    return frame.points(drive.xy[1 + per * np.arange(1, FUTURE_STEPS + 1)])


def make_planner(spec: str, data_dir, env, perturb: dict | None = None, device: str = "cpu", seed: int = 0):
    """(callable planner, record of what was loaded) for ``--checkpoint spec``."""
    from causalvad.eval.baselines import ConstantVelocity
    from causalvad.eval.evaluate import ego_mlp_for

    spec = str(spec)
    if spec == "expert":
        return ExpertPlanner(env), {"expert": "world.expert.simulate_expert, re-planned from the simulated ego"}
    if spec == "always-brake":
        return AlwaysBrake(), {"baseline": spec}
    if spec == "constant-velocity":
        return InputsPlanner(ConstantVelocity(), perturb), {"baseline": spec}
    if spec == "ego-mlp":
        if data_dir is None:
            raise ValueError("--checkpoint ego-mlp needs --data (it trains on the world's train split)")
        return InputsPlanner(ego_mlp_for(data_dir, seed=seed), perturb), {"baseline": spec, "seed": seed}
    from causalvad.audit.planners import load_planner

    loaded = load_planner(spec, data_dir, device=device, seed=seed)  # final checkpoint; refuses best.pt
    return ModelPlanner(loaded.model, perturb), loaded.record

"""Closed-loop planners: one interface, ``planner(sample: DrivingSample) -> plan (6,2)`` (ego frame
of the sample, m, at 0.5 ... 3.0 s), plus ``reset()`` at each route start.

  RUN or RUN/last.pt     a trained VAD / CausalVAD, its final checkpoint (``eval.planners``'
                         ``load_planner``, which refuses a checkpoint selected on val); a temporal model gets its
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

Batched interface (``sim.vector``): ``planner.plan_batch(queries, size) -> (plans (N,6,2), states)``
for ``Query`` objects from several routes and PDMS frames. A CPU or GPU forward is not bitwise
batch-invariant (BLAS picks other kernels for a few rows; vectorised loops finish the last
elements with scalar code), so a learned planner is evaluated on chunks of *fixed shape*:
``size`` live slots plus one trailing dummy slot (``size`` > 1). A slot's plan then depends only on
its own sample, never on its neighbours, its slot or how many routes are in flight, and DRIVE.json
is the same for every ``--batch``. ``size`` = 1 (the default, ``PLANNER_BATCH``) evaluates each
sample alone, exactly as ``__call__`` does: the serial path's bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from causalvad.data.batch import collate
from causalvad.data.sample import DrivingSample
from causalvad.eval.baselines import ConstantVelocity
from causalvad.eval.evaluate import ego_mlp_for
from causalvad.eval.planners import load_planner
from causalvad.eval.robustness import perturb_ego_velocity
from causalvad.geometry import FUTURE_STEPS
from causalvad.sim.observe import window
from causalvad.world.expert import EgoTrack, simulate_expert
from causalvad.world.frames import EgoFrame
from causalvad.world.simulate import cone_positions

PLANNER_NAMES = ("constant-velocity", "ego-mlp", "expert", "always-brake")
# Live slots per forward of a learned planner (plus one dummy slot when > 1). 1 by default: on a
# CPU core the nano model costs about the same per sample at any batch (benchmarks/README.md), so
# padding would only add work; raise it where a forward is cheap per sample (a GPU, many threads).
PLANNER_BATCH = 1


@dataclass
class Query:
    """One planning request. sample: the observation; state: the route's planner state (a
    temporal model's previous BEV (H*W,D); None at a route start and for a PDMS frame); expert:
    (route, ego EgoTrack, agent Tracks, sim step) for the privileged expert."""

    sample: DrivingSample
    state: object = None
    expert: tuple | None = None


def fixed_chunks(queries: list, size: int):
    """Yield (live queries, padded samples): ``size`` > 1 pads every chunk to ``size`` + 1 samples
    (the last slot always a dummy: vectorised kernels treat the last elements differently)."""
    if size < 1:
        raise ValueError(f"planner batch size {size}: expected >= 1")
    for start in range(0, len(queries), size):
        chunk = queries[start:start + size]
        samples = [q.sample for q in chunk]
        if size > 1:
            samples = samples + [samples[0]] * (size + 1 - len(samples))
        yield chunk, samples


class InputsPlanner:
    """Any ``plan(inputs) -> (B,6,2)`` planner (the baselines) on one sample."""

    def __init__(self, planner, perturb: dict | None = None):
        self.planner, self.perturb = planner, perturb

    def reset(self):
        pass

    @torch.no_grad()
    def __call__(self, sample) -> np.ndarray:
        inputs = collate([sample]).inputs
        if self.perturb:
            inputs = perturb_ego_velocity(inputs, **self.perturb)
        return self.planner.plan(inputs)[0].detach().cpu().numpy().astype(np.float64)

    @torch.no_grad()
    def plan_batch(self, queries: list, size: int = PLANNER_BATCH):
        """-> (plans (N,6,2) float64 ego frame m, [None] * N)."""
        out = []
        for chunk, samples in fixed_chunks(queries, size):
            inputs = collate(samples).inputs
            if self.perturb:
                inputs = perturb_ego_velocity(inputs, **self.perturb)
            out.append(self.planner.plan(inputs)[:len(chunk)].detach().cpu().numpy().astype(np.float64))
        return _stack(out), [None] * len(queries)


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
        inputs = collate([sample], scene_start=[self.prev_bev is None]).inputs.to(self.device)
        if self.perturb:
            inputs = perturb_ego_velocity(inputs, **self.perturb)
        out = self.model(inputs, prev_bev=self.prev_bev if self.temporal else None)
        self.prev_bev = out.bev if self.temporal else None
        return out.plan[0].detach().float().cpu().numpy().astype(np.float64)

    @torch.no_grad()
    def plan_batch(self, queries: list, size: int = PLANNER_BATCH):
        """-> (plans (N,6,2) float64 ego frame m, states: the BEV (H*W,D) per query for a
        temporal model, else None). A query whose state is None starts a scene (as ``reset``)."""
        out, states = [], []
        for chunk, samples in fixed_chunks(queries, size):
            starts = [q.state is None for q in chunk] + [True] * (len(samples) - len(chunk))
            inputs = collate(samples, scene_start=starts).inputs.to(self.device)
            if self.perturb:
                inputs = perturb_ego_velocity(inputs, **self.perturb)
            prev = None
            if self.temporal and not all(starts):
                known = next(q.state for q in chunk if q.state is not None)
                prev = torch.stack([known.new_zeros(known.shape) if st else q.state
                                    for q, st in zip(chunk + [chunk[0]] * (len(samples) - len(chunk)), starts)])
            res = self.model(inputs, prev_bev=prev)
            out.append(res.plan[:len(chunk)].detach().float().cpu().numpy().astype(np.float64))
            states += [res.bev[i] if self.temporal else None for i in range(len(chunk))]
        return _stack(out), states


class AlwaysBrake:
    def reset(self):
        pass

    def __call__(self, sample) -> np.ndarray:
        return np.zeros((FUTURE_STEPS, 2))

    def plan_batch(self, queries: list, size: int = PLANNER_BATCH):
        return np.zeros((len(queries), FUTURE_STEPS, 2)), [None] * len(queries)


class ExpertPlanner:
    """The world's expert, re-planning from the env's simulated ego (privileged)."""

    def __init__(self, env):
        self.env = env

    def reset(self):
        pass

    def __call__(self, sample=None) -> np.ndarray:
        return expert_plan(self.env.route, self.env.ego, self.env.tracks, self.env.step_index)

    def plan_batch(self, queries: list, size: int = PLANNER_BATCH):
        """Each query's ``expert`` (route, ego, tracks, step) -> its plan (one at a time)."""
        return _stack([expert_plan(*q.expert)[None] for q in queries]), [None] * len(queries)


def _stack(parts: list) -> np.ndarray:
    return np.concatenate(parts).astype(np.float64) if parts else np.zeros((0, FUTURE_STEPS, 2))


def expert_plan(route, ego: EgoTrack, tracks, step: int) -> np.ndarray:
    """The expert's 3 s plan from the ego state at sim ``step`` (ego frame, (6,2) m)."""
    scene = route.sim.scene
    per = int(round(0.5 / scene.dt))
    steps = FUTURE_STEPS * per + 2
    k0 = step - 1
    replay = EgoTrack(ego.xy[k0:step + 1].copy(), ego.yaw[k0:step + 1].copy(), ego.speed[k0:step + 1].copy(),
                      ego.accel[k0:step + 1].copy(), ego.yaw_rate[k0:step + 1].copy())
    # The expert plans among the agents it drove among when its log was made: ``world.simulate``
    # runs it before the followers, which then follow it. A follower replaying its log closes in
    # on an ego that runs behind that log, and the expert's look-ahead (an agent inside its
    # corridor within 2 s) would take it for an obstacle ahead: it brakes, the gap closes faster,
    # it stops and the replayed follower drives into it.
    seen = tracks.select(np.array([sp.role != "follower" for sp in tracks.specs], bool)) if len(tracks.labels) else tracks
    drive = simulate_expert(scene.route, window(seen, k0, k0 + steps), steps, scene.dt, scene.cruise, float(ego.speed[k0]),
                            0.0, cone_positions(scene.specs), replay=replay, replay_steps=1)
    frame = EgoFrame(ego.xy[step], ego.yaw[step])
    return frame.points(drive.xy[1 + per * np.arange(1, FUTURE_STEPS + 1)])


def make_planner(spec: str, data_dir, env=None, perturb: dict | None = None, device: str = "cpu", seed: int = 0,
                 cache_dir=None):
    """(callable planner, record of what was loaded) for ``--checkpoint spec``. ``env``: the env
    the expert's ``__call__`` reads (its ``plan_batch`` reads each query instead); ``cache_dir``:
    where ego-mlp caches its weights when ``data_dir`` is read-only."""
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
        return InputsPlanner(ego_mlp_for(data_dir, seed=seed, cache_dir=cache_dir), perturb), {"baseline": spec, "seed": seed}

    loaded = load_planner(spec, data_dir, device=device, seed=seed)  # final checkpoint; refuses one selected on val
    return ModelPlanner(loaded.model, perturb), loaded.record

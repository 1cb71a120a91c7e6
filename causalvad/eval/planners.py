"""The planners an audit scores: a trained run, the two baselines, and the expert.

  RUN (folder) or RUN/last.pt   a trained VAD / CausalVAD, its *final* checkpoint. RUN/selected.pt
                                (chosen on a train holdout, train.select_on=train_holdout) only
                                when named. Never a checkpoint selected on val (a legacy best.pt):
                                val is one of the splits the audit scores, so it would flatter the
                                planner (``engine.checkpoint.check_scorable``).
  constant-velocity, ego-mlp    ``eval.evaluate.baseline_predictions`` (the ego-MLP is trained on
                                the world's train split once and cached beside it).
  expert                        plan = the sample's own ``ego_future``: response error 0, ratio 1,
                                sensitivity 0, event score 1; the reference point of every table.

``Planner.predict(store)`` returns ``{'token': (N,) str, 'plan': (N, 6, 2) m}`` in store order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from causalvad.data.store import frame_count
from causalvad.engine.checkpoint import check_scorable, describe_checkpoint
from causalvad.engine.inference import load_trained
from causalvad.eval.evaluate import BASELINES, baseline_predictions, model_predictions
from causalvad.hashing import sha256_of_file

EXPERT = "expert"
PLANNER_NAMES = BASELINES + (EXPERT,)


@dataclass
class Planner:
    spec: str                     # what --checkpoint said
    kind: str                     # "model" | "baseline" | "expert"
    data_dir: Path                # the world (the ego-MLP trains on its train split)
    model: object = None          # the torch model of a run
    record: dict = field(default_factory=dict)  # what was scored: file, sha256, step (written to AUDIT.json)
    seed: int = 0                 # the ego-MLP's seed

    @property
    def has_sites(self) -> bool:
        return self.kind == "model"

    def predict(self, store, limit: int = 0, perturb: dict | None = None, progress: bool = False) -> dict:
        if self.kind == "model":
            return model_predictions(self.model, store, limit=limit, perturb=perturb, progress=progress)
        if self.kind == "baseline":
            return baseline_predictions(self.spec, self.data_dir, store, limit=limit, perturb=perturb, seed=self.seed)
        n = frame_count(store, limit)
        samples = [store[i] for i in range(n)]
        # the expert does not read its inputs: a perturbed input leaves its plan as it is
        return {"token": np.array([s.token for s in samples], dtype=np.str_),
                "plan": np.stack([s.ego_future for s in samples]).astype(np.float64) if n else np.zeros((0, 6, 2))}


def resolve_run_checkpoint(spec) -> Path:
    """A run folder -> its last.pt; a .pt file -> itself (refusing a legacy best.pt by name; a
    checkpoint whose record says it was selected on val is refused once loaded)."""
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"--checkpoint {spec}: no such run folder or file; expected a run folder (its last.pt is "
                                f"scored), a .pt file, or one of {', '.join(PLANNER_NAMES)}")
    if path.is_dir():
        path = path / "last.pt"
        if not path.exists():
            raise FileNotFoundError(f"--checkpoint {spec}: the run folder holds no last.pt (was it trained?); the audit "
                                    f"scores the final checkpoint by default")
    elif path.name == "best.pt":
        raise ValueError(f"--checkpoint {spec}: best.pt was selected on val, a split the audit scores; give the run "
                         f"folder or its last.pt (or a selected.pt chosen on a train holdout)")
    return path


def load_planner(spec: str, data_dir, device: str = "cpu", seed: int = 0) -> Planner:
    """The planner ``spec`` names (see the module doc)."""
    spec = str(spec)
    if spec in BASELINES:
        return Planner(spec, "baseline", Path(data_dir), record={"baseline": spec, "seed": seed}, seed=seed)
    if spec == EXPERT:
        return Planner(spec, "expert", Path(data_dir), record={"expert": "the samples' own ego_future"})
    path = resolve_run_checkpoint(spec)
    model, cfg, state = load_trained(path, device=device)
    check_scorable(state, "val", f"--checkpoint {spec}")  # every audit scores val (events, reliance)
    record = {"checkpoint_file": str(path), "sha256": sha256_of_file(path), "step": int(state["step"]),
              "epoch": int(state["epoch"]), "checkpoint_chosen": describe_checkpoint(state)["chosen"],
              "scis": cfg.scis.mode, "preset": cfg.preset}
    if state.get("pairs"):  # the interventional control: the pairs it trained on (engine/pair_mix.py)
        record["train_pairs"] = state["pairs"]
    return Planner(spec, "model", Path(data_dir), model=model, record=record)

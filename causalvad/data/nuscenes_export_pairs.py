"""A pairs folder (or any store whose frames stand alone) as nuScenes datasets, one per split.

``export_pairs_nuscenes(pairs_dir, out_root)`` writes ``out_root/NAME/`` for every split NAME of
``pairs_dir`` (one per intervention), each a nuScenes root as ``nuscenes_export.export_samples``
writes it, with its ``causalvad_tokens.json`` (nuScenes sample token -> the arm's store token,
``NAME-PAIRID-factual`` / ``-intervened``).

Why every arm is its own one-frame scene: both arms of a pair are the same key frame of two
worlds (factual and do(X = x)), stored side by side under one scene name. Exported as one scene
they would read as two frames 0.5 s apart, and agents would be linked across them. So each arm
becomes a scene of its own, named by its token. What a planner reads at that key frame is all
there (cameras, the CAN bus with the ego's velocity, acceleration and yaw rate, the annotations,
the vector map around it); the past and future frames are not, since a pair holds only the key
frame (the arms' shared past is in the store's ``ego_history``, not in the export).

Scene names come from the version's pool (``nuscenes_export``): v1.0-trainval (the default
here) has room for about 400 pairs per intervention, v1.0-mini for 5.
"""

from __future__ import annotations

from pathlib import Path

from causalvad.data.nuscenes_export import ExportConfig, export_samples
from causalvad.data.store import list_splits, open_store

PAIRS_VERSION = "v1.0-trainval"


def export_pairs_nuscenes(pairs_dir, out_root, version: str = PAIRS_VERSION, splits=None, progress: bool = True,
                          cfg: ExportConfig | None = None) -> dict:
    """Export every split of ``pairs_dir`` (or ``splits``) to ``out_root/SPLIT``; returns {split: counts}."""
    root = Path(pairs_dir)
    have = list_splits(root) if root.is_dir() else []
    if not have:
        raise FileNotFoundError(f"--pairs {root}: no store split there; expected the output of `causalvad interventions`")
    missing = [s for s in splits or () if s not in have]
    if missing:
        raise ValueError(f"--pairs {root} has no split {missing[0]!r} (splits there: {', '.join(have)})")
    out = {}
    for split in splits or have:
        arms = [s.replace(scene=s.token) for s in open_store(root, split)]
        counts = export_samples(arms, Path(out_root) / split, version=version, split=split, progress=progress, cfg=cfg)
        out[split] = {k: v for k, v in counts.items() if k != "scene_names"}
    return out

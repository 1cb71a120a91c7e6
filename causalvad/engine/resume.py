"""What `train` checks before it writes anything: the dictionary, and whether RUN is resumed.

Re-running the command that started an interrupted run resumes it; ``--resume`` with options
checks that they match the run's saved config; a finished run, or one with another config, is
refused with the keys that differ. On resume the confounder dictionary must be the very file
the run trained with (its SHA-256 is recorded in every checkpoint).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from causalvad.config import to_dict
from causalvad.engine.run_config import RunConfig, run_preset
from causalvad.hashing import sha256_of_file

# runtime knobs a resumed run may change: they do not alter what is computed
RESUME_MAY_CHANGE = ("train.threads", "train.device")


def _flat(data: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def config_differences(saved: RunConfig, now: RunConfig) -> list[str]:
    """``key: saved X, now Y`` for every config key that differs (runtime knobs aside)."""
    a, b = _flat(to_dict(saved)), _flat(to_dict(now))
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k) and k not in RESUME_MAY_CHANGE)
    return [f"{k}: saved {a.get(k)!r}, now {b.get(k)!r}" for k in keys]


def prepare_dictionary(cfg: RunConfig, dictionary_path):
    """(cfg, dictionary, record) for a SCIS run: the dictionary is loaded (content hash and
    values checked), its k and algorithm replace the preset's, and an explicit ``scis.k`` that
    differs from the dictionary's is an error instead of being replaced."""
    if cfg.scis.mode == "none":
        return cfg, None, None
    if dictionary_path is None:
        raise ValueError(f"scis.mode={cfg.scis.mode!r} needs --dictionary DICT (built by `causalvad build-dictionary`)")
    from causalvad.scis.dictionary import ConfounderDictionary  # heavy: torch

    dictionary = ConfounderDictionary.load(dictionary_path)
    preset_k = tuple(run_preset(cfg.preset).scis.k)
    explicit_k = tuple(cfg.scis.k) if tuple(cfg.scis.k) != preset_k else None
    dictionary.check_compatible(cfg.model.embed_dim, k=explicit_k)
    record = {"path": str(dictionary_path), "sha256": sha256_of_file(dictionary_path),
              "checkpoint_hash": dictionary.checkpoint_hash}
    # the run records the dictionary it trained with: its sizes and algorithm win over the preset's
    cfg = dataclasses.replace(cfg, scis=dataclasses.replace(cfg.scis, k=tuple(dictionary.k), algorithm=dictionary.algorithm))
    return cfg, dictionary, record


def decide_resume(cfg: RunConfig, out_dir, resume: bool):
    """(resume, checkpoint state or None). An interrupted run (last.pt, no summary.json) whose
    saved config equals ``cfg`` is resumed even without ``resume``; anything else that would
    mix two runs raises with what differs."""
    from causalvad.engine.checkpoint import CheckpointError, load_checkpoint  # heavy: torch
    from causalvad.engine.inference import config_from_checkpoint  # heavy: torch

    out_dir = Path(out_dir)
    last_path = out_dir / "last.pt"
    if not last_path.exists():
        if resume:
            raise CheckpointError(f"--resume: {last_path} does not exist; nothing to resume")
        return False, None
    finished = (out_dir / "summary.json").exists()
    if finished and not resume:
        raise FileExistsError(f"{out_dir} already holds a finished run (last.pt, summary.json); choose another --out")
    state = load_checkpoint(last_path)
    differences = config_differences(config_from_checkpoint(state), cfg)
    if differences:
        listed = "; ".join(differences[:6]) + (" ..." if len(differences) > 6 else "")
        if resume:
            raise ValueError(f"--resume: the options given do not match the run in {out_dir} ({listed}); "
                             "drop them to continue with its saved config.yaml, or choose another --out")
        raise FileExistsError(f"{out_dir} holds an interrupted run with another config ({listed}); re-run the "
                              "command that started it (or `--resume`) to continue it, or choose another --out")
    return True, state


def check_resumed_dictionary(state: dict, record: dict | None, dictionary) -> None:
    """The dictionary given on resume must be the file the run trained with."""
    from causalvad.scis.dictionary import DictionaryError  # heavy: torch

    saved = state.get("dictionary")
    if record is None or not saved:
        return
    if saved.get("sha256") != record["sha256"]:
        raise DictionaryError(
            f"confounder dictionary {record['path']}: its sha256 is {record['sha256'][:12]}... but the run "
            f"({state['path']}, field 'dictionary.sha256') trained with {saved.get('path')} hashing to "
            f"{str(saved.get('sha256'))[:12]}...; give --dictionary the original file, or start a new run with another --out"
        )
    if saved.get("checkpoint_hash"):
        dictionary.check_compatible(dictionary.embed_dim, checkpoint_hash=saved["checkpoint_hash"])

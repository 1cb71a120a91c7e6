"""The interventional control's data (train.pairs, train.pair_share; engine/pair_mix.py): the share
holds the frame budget and the schedule exactly, a resumed run with pairs is bit-identical, both
stores' hashes are recorded, and training pairs that share a seed or base scene with the audit's
are refused naming both folders."""

import json

import pytest
import torch
from audit_pairs import braking, write_pair_store
from sample_factory import make_sample, write_store

from causalvad.data.store import open_store
from causalvad.engine.pair_mix import (
    PairsOverlapError,
    check_pairs_apart,
    list_pairs,
    mix_pairs,
    pairs_sha256,
    store_sha256,
)
from causalvad.engine.run_config import run_preset
from causalvad.engine.train import train
from causalvad.errors import ConfigError


def _pairs(root, seed: int, speed0: float, per: int = 2, names=("jaywalker", "lead_braking", "crosswalk_paint")):
    """A pairs folder: ``per`` pairs per intervention, base scenes set by ``speed0``; pairs.json with ``seed``."""
    interventions = {}
    for k, name in enumerate(names):
        pairs = []
        for j in range(per):
            base = make_sample(j, speed=speed0 + k + 0.1 * j, scene=f"{name}-{j}")
            pairs.append((base, braking(base)))
        interventions[name] = ("spurious" if name == "crosswalk_paint" else "causal", pairs)
    write_pair_store(root, interventions)
    index = json.loads((root / "pairs.json").read_text())
    (root / "pairs.json").write_text(json.dumps({**index, "seed": seed}))
    return root


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return write_store(tmp_path_factory.mktemp("store"), {"train": 16, "val": 4}, num_shards=2, speed=lambda i: 3.0 + i % 3)


@pytest.fixture(scope="module")
def train_pairs(tmp_path_factory):
    return _pairs(tmp_path_factory.mktemp("pairs_train"), seed=1, speed0=10.0)


def _cfg(steps, pairs=None, share=0.25, preset="privileged-smoke"):
    overrides = [f"train.max_steps={steps}", "train.batch_size=2", "train.checkpoint_every_steps=2", "train.threads=1"]
    if pairs is not None:
        overrides += [f"train.pairs={pairs}", f"train.pair_share={share}"]
    return run_preset(preset, overrides)


def test_the_share_replaces_frames_by_both_arms_and_holds_the_budget(world, train_pairs):
    base = open_store(world, "train")
    indices = list(range(len(base)))
    cfg = _cfg(4, train_pairs).train
    store, mixed, record = mix_pairs(base, indices, cfg, world)
    assert len(mixed) == len(indices) == 16 and len(set(mixed)) == 16  # the frame budget, no frame twice
    arms = [store[i] for i in mixed if i >= len(base)]
    assert len(arms) == 4 and record["pairs_used"] == 2 and record["frames_replaced"] == 4  # round(0.25 * 16 / 2) pairs
    keys = sorted(a.token.rpartition("-")[0] for a in arms)
    assert keys[0::2] == keys[1::2]  # both arms of every pair chosen
    assert sorted(a.token.rpartition("-")[2] for a in arms) == ["factual"] * 2 + ["intervened"] * 2
    assert record["train_store_sha256"] == store_sha256(world) and record["pairs_sha256"] == pairs_sha256(train_pairs)
    assert record["pairs_seed"] == 1 and record["pairs_available"] == len(list_pairs(train_pairs)) == 6
    # the same seed draws the same mix; each arm is a scene of its own (no temporal history)
    assert mix_pairs(base, indices, cfg, world)[1] == mixed
    scenes, _ = store.frame_index()
    assert len(set(scenes[len(base):])) == 4 and not set(scenes[len(base):]) & set(scenes[:len(base)])


def test_too_few_pairs_is_an_error_naming_the_share(world, train_pairs):
    base = open_store(world, "train")
    with pytest.raises(ConfigError, match="train.pair_share=0.9 of 16 train frames needs 7 pairs"):
        mix_pairs(base, list(range(16)), _cfg(4, train_pairs, share=0.9).train, world)


@pytest.mark.parametrize("preset", ["privileged-smoke", "smoke"])  # any family: the privileged planner and VAD
def test_a_run_with_pairs_keeps_the_schedule_and_records_both_stores(world, train_pairs, tmp_path, preset):
    plain = train(_cfg(10, preset=preset), world, tmp_path / "plain", progress=False)
    mixed = train(_cfg(10, train_pairs, preset=preset), world, tmp_path / "mixed", progress=False)
    assert plain["pairs"] is None
    assert mixed["steps"] == plain["steps"] == 10 and mixed["steps_per_epoch"] == plain["steps_per_epoch"] == 8
    assert json.loads((tmp_path / "mixed" / "summary.json").read_text())["pairs"]["pairs_sha256"] == pairs_sha256(train_pairs)
    state = torch.load(tmp_path / "mixed" / "last.pt", weights_only=True)
    assert state["pairs"]["train_store_sha256"] == store_sha256(world)
    lr_plain = [json.loads(x).get("lr") for x in (tmp_path / "plain" / "log.jsonl").read_text().splitlines()]
    lr_mixed = [json.loads(x).get("lr") for x in (tmp_path / "mixed" / "log.jsonl").read_text().splitlines()]
    assert lr_plain == lr_mixed  # the same warm-up and cosine, step for step


def test_a_resumed_run_with_pairs_is_bit_identical(world, train_pairs, tmp_path):
    import causalvad.engine.train as engine_train

    full = tmp_path / "full"
    train(_cfg(6, train_pairs), world, full, progress=False)
    real_save = engine_train.save_checkpoint

    def save_then_die(path, state):
        real_save(path, state)
        if state["step"] == 4:
            raise KeyboardInterrupt

    part = tmp_path / "part"
    engine_train.save_checkpoint = save_then_die
    try:
        with pytest.raises(KeyboardInterrupt):
            train(_cfg(6, train_pairs), world, part, progress=False)
    finally:
        engine_train.save_checkpoint = real_save
    train(_cfg(6, train_pairs), world, part, resume=True, progress=False)
    a = torch.load(full / "last.pt", weights_only=True)
    b = torch.load(part / "last.pt", weights_only=True)
    assert a["model"].keys() == b["model"].keys() and all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert a["pairs"] == b["pairs"]


def test_a_resume_whose_pairs_changed_is_refused(world, tmp_path):
    pairs = _pairs(tmp_path / "pairs", seed=1, speed0=10.0)
    run = tmp_path / "run"
    import causalvad.engine.train as engine_train

    real_save = engine_train.save_checkpoint

    def save_then_die(path, state):
        real_save(path, state)
        raise KeyboardInterrupt

    engine_train.save_checkpoint = save_then_die
    try:
        with pytest.raises(KeyboardInterrupt):
            train(_cfg(6, pairs), world, run, progress=False)
    finally:
        engine_train.save_checkpoint = real_save
    _pairs(pairs, seed=1, speed0=11.0)  # rewritten in place: other samples, another hash
    with pytest.raises(ConfigError, match="the train store or train.pairs changed"):
        train(_cfg(6, pairs), world, run, resume=True, progress=False)


def test_training_and_audit_pairs_must_not_share_a_seed_or_a_base_scene(tmp_path, train_pairs):
    audit = _pairs(tmp_path / "audit", seed=0, speed0=20.0)
    check_pairs_apart(train_pairs, audit)  # another seed, other base scenes: accepted
    same_seed = _pairs(tmp_path / "same_seed", seed=1, speed0=30.0)
    with pytest.raises(PairsOverlapError, match=f"training pairs {train_pairs} and audit pairs {same_seed} share seed 1"):
        check_pairs_apart(train_pairs, same_seed)
    same_scene = _pairs(tmp_path / "same_scene", seed=5, speed0=10.0, names=("cut_in",))  # the train folder's first base scenes
    with pytest.raises(PairsOverlapError, match=f"training pairs {train_pairs} and audit pairs {same_scene} share 2 base scene"):
        check_pairs_apart(train_pairs, same_scene)
    with pytest.raises(PairsOverlapError, match="are the same folder"):
        check_pairs_apart(train_pairs, train_pairs)


def test_pairs_from_another_world_than_the_train_world_are_refused(tmp_path):
    import dataclasses

    from causalvad.config import to_dict
    from causalvad.data.store import StoreWriter
    from causalvad.world.config import world_preset

    world_cfg = world_preset("smoke")
    writer = StoreWriter(tmp_path / "world", "train", {"generator": "causalvad.world/1", "config": to_dict(world_cfg)}, num_shards=1)
    writer.write_shard(0, [make_sample(i, scene=f"s-{i // 4}") for i in range(16)])
    writer.finish()
    pairs = _pairs(tmp_path / "pairs", seed=1, speed0=10.0)
    index = json.loads((pairs / "pairs.json").read_text())
    base = open_store(tmp_path / "world", "train")
    for cfg, ok in ((world_cfg, True), (dataclasses.replace(world_cfg, seed=world_cfg.seed + 1), False)):
        (pairs / "pairs.json").write_text(json.dumps({**index, "world_config": to_dict(cfg)}))
        if ok:
            assert mix_pairs(base, list(range(16)), _cfg(4, pairs).train, tmp_path / "world")[2]["same_scm_checked"]
        else:
            with pytest.raises(ConfigError, match="was drawn from another world than"):
                mix_pairs(base, list(range(16)), _cfg(4, pairs).train, tmp_path / "world")


def test_the_audit_refuses_an_interventional_control_on_its_own_training_pairs(world, train_pairs, tmp_path):
    """A run trained with train.pairs records them in its checkpoint; auditing it on pairs that share
    their seed or scenes (here: the same folder) is refused before anything is scored."""
    from causalvad.audit.run import run_audit

    train(_cfg(2, train_pairs), world, tmp_path / "mixed", progress=False)
    with pytest.raises(PairsOverlapError, match="are the same folder"):
        run_audit(str(tmp_path / "mixed"), world, pairs_dir=train_pairs, splits=["val"], progress=False)
    assert not (tmp_path / "audit.json").exists()

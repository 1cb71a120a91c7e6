"""Exposure and onset counts of ``world-stats`` (causalvad.world.exposure) on a hand-built store.

Ten frames whose context and ego status are set by hand; every expected count below is worked
out from the table in ``FRAMES`` (expert brakes: speed - min_future_speed > 1 m/s; ego already
braking: ego-status longitudinal acceleration <= -0.5 m/s^2).
"""

from __future__ import annotations

import numpy as np
import pytest

from causalvad.config import ConfigError
from causalvad.data.store import StoreWriter
from causalvad.world.exposure import ExposureConfig, exposure_stats
from causalvad.world.stats import compare_world_stats, format_world_stats, format_world_stats_compare, world_stats
from sample_factory import make_sample

# (speed m/s, min future speed m/s, ego longitudinal acceleration m/s^2, context flags); "alone":
# no other cause in the frame (frame 3's lead and crossing traffic brake together, so neither is).
FRAMES = [
    (10.0, 8.5, 0.0, {"jaywalk", "crossing_pedestrian"}),  # 0 brakes, onset
    (10.0, 9.5, 0.0, {"jaywalk", "crossing_pedestrian"}),  # 1 drop 0.5: no braking
    (8.0, 5.0, -2.0, {"lead_braking"}),  # 2 brakes, ego braking already
    (8.0, 6.9, -0.5, {"lead_braking", "crossing_traffic"}),  # 3 brakes; -0.5 counts as braking (inclusive)
    (6.0, 4.0, -0.4, {"cut_in", "intersection"}),  # 4 brakes, onset; a junction with no braking event
    (6.0, 5.0, 0.0, {"crossing_traffic", "intersection"}),  # 5 drop exactly 1.0: not braking (strict)
    (9.0, 9.0, 0.0, {"crosswalk"}),  # 6 paint, nobody on it
    (9.0, 7.0, 0.3, {"crosswalk", "barriers"}),  # 7 brakes, onset, no agent cause
    (9.0, 7.0, -1.0, {"barriers", "cones"}),  # 8 brakes, ego braking already, no agent cause
    (5.0, 5.0, -1.0, {"crosswalk", "crossing_pedestrian"}),  # 9 ego braking, expert not
]

EXPECTED = {
    "expert_brakes": 6, "ego_braking": 4, "onsets": 3, "onsets_with_agent_cause": 2,
    "p_ego_braking_given_expert_brakes": 0.5, "p_expert_brakes_given_ego_braking": 0.75,
    "p_expert_brakes_given_ego_not_braking": 0.5,
    # name: (frames, brakes, onsets)
    **{f"{name}_{what}": n for name, counts in {
        "jaywalk": (2, 1, 1, 1), "lead_braking": (2, 2, 0, 1), "cut_in": (1, 1, 1, 1), "crossing_traffic": (2, 1, 0, 0),
        "crossing_pedestrian": (3, 1, 1, 1), "crosswalk_no_ped": (2, 1, 1), "junction_no_event": (1, 1, 1),
        "barriers_no_cones": (1, 1, 1), "no_agent_cause": (3, 2, 1)}.items()
       for what, n in zip(("frames", "brakes", "onsets", "brakes_alone"), counts)},
}
FLAGS = ("jaywalk", "crossing_pedestrian", "lead_braking", "cut_in", "crossing_traffic", "intersection", "crosswalk",
         "barriers", "cones")


def _samples(frames):
    out = []
    for i, (speed, v_min, accel, flags) in enumerate(frames):
        sample = make_sample(index=i, scene=f"scene-{i // 5}")
        sample.ego_status = np.array([0.0, speed, 0.0, accel, 0.0])
        sample.context = {"speed": speed, "min_future_speed": v_min, **{f: f in flags for f in FLAGS}}
        out.append(sample)
    return out


def _store(root, frames, split="train"):
    writer = StoreWriter(root, split, {"generator": "hand-built test store"}, num_shards=2)
    samples = _samples(frames)
    writer.write_shard(0, samples[:5])
    writer.write_shard(1, samples[5:])
    writer.finish()
    return root


def test_exposure_counts_on_a_hand_built_store(tmp_path):
    stats = world_stats(_store(tmp_path / "a", FRAMES))["train"]
    assert stats["samples"] == 10
    for key, value in EXPECTED.items():
        assert stats[key] == pytest.approx(value), key
    table = format_world_stats({"train": stats})
    assert "jaywalk_onsets" in table and "junction_no_event_brakes" in table


def test_thresholds_are_config_values(tmp_path):
    data = {"context": [s.context for s in _samples(FRAMES)], "ego_status": np.stack([s.ego_status for s in _samples(FRAMES)])}
    looser = exposure_stats(data, ExposureConfig(expert_brake_mps=0.4, ego_brake_mps2=-1.5))
    # Drops > 0.4 m/s: frames 0, 1, 2, 3, 4, 5, 7, 8; accelerations <= -1.5: frame 2 only.
    assert looser["expert_brakes"] == 8 and looser["ego_braking"] == 1 and looser["onsets"] == 7
    assert (looser["jaywalk_brakes"], looser["jaywalk_onsets"]) == (2, 2)
    assert (looser["crossing_traffic_brakes"], looser["lead_braking_onsets"]) == (2, 1)
    with pytest.raises(ConfigError, match="expert_brake_mps"):
        ExposureConfig(expert_brake_mps=0.0).validate()
    with pytest.raises(ConfigError, match="ego_brake_mps2"):
        ExposureConfig(ego_brake_mps2=0.5).validate()
    with pytest.raises(ValueError, match="ego_status"):
        exposure_stats({"context": data["context"], "ego_status": data["ego_status"][:3]})


def test_compare_prints_both_worlds_exposure(tmp_path):
    # World B: frame 0's jaywalker removed, frame 4's ego already braking.
    frames_b = list(FRAMES)
    frames_b[0] = (10.0, 8.5, 0.0, set())
    frames_b[4] = (6.0, 4.0, -3.0, {"cut_in", "intersection"})
    compared = compare_world_stats(_store(tmp_path / "a", FRAMES), _store(tmp_path / "b", frames_b))
    a, b = compared["a"]["stats"]["train"], compared["b"]["stats"]["train"]
    assert (a["jaywalk_frames"], b["jaywalk_frames"]) == (2, 1)
    assert (a["cut_in_onsets"], b["cut_in_onsets"]) == (1, 0)
    assert (a["onsets"], b["onsets"]) == (3, 2) and b["no_agent_cause_onsets"] == 2
    lines = format_world_stats_compare(compared).splitlines()
    row = next(line for line in lines if line.startswith("cut_in_onsets"))
    assert row.split()[1:] == ["1", "0"]  # columns "A train", "B train"

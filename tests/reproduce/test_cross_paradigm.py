"""The cross-paradigm table of `reproduce --full`: the pure table builder against hand-computed
mean ± std, and the stage on the smoke world with the smoke presets (the whole `--full` run is
checked once, in test_reproduce.py)."""

import json
import math

import pytest

from causalvad.reproduce.cross_paradigm import (
    EVENT_METRICS,
    ROWS,
    cross_paradigm_lines,
    cross_paradigm_stage,
    cross_paradigm_table,
    sparse_methods,
    sparse_preset,
)
from causalvad.reproduce.seed_stats import split_std

HORIZONS = ("1s", "2s", "3s", "avg")


def _seed_metrics(l2: list[float], collision: list[float]) -> dict:
    """One seed's METRICS dict as the evaluator writes it (only the block the table reads)."""
    return {"planning": {"L2": dict(zip(HORIZONS, l2)), "collision": dict(zip(HORIZONS, collision))}}


def test_table_is_mean_and_sample_std_over_two_seeds():
    planning = {
        "VAD": [_seed_metrics([1.0, 2.0, 3.0, 2.0], [0.0, 0.5, 1.0, 0.5]),
                _seed_metrics([3.0, 4.0, 5.0, 4.0], [1.0, 1.5, 2.0, 1.5])],
        "SparseDrive": [_seed_metrics([0.5, 1.0, 1.5, 1.0], [0.2, 0.2, 0.2, 0.2]),
                        _seed_metrics([0.5, 2.0, 2.5, 1.6], [0.4, 0.2, 0.0, 0.2])],
    }
    events = {
        "VAD": [{"balanced_event_score": 0.6, "brake_recall": 0.5, "false_brake_rate": 0.3, "keyframe_l2": 1.2},
                {"balanced_event_score": 0.8, "brake_recall": 0.9, "false_brake_rate": None, "keyframe_l2": 1.6}],
        "SparseDrive": [{"balanced_event_score": 0.5, "brake_recall": 0.0, "false_brake_rate": 0.0, "keyframe_l2": 2.0},
                        {"balanced_event_score": 0.5, "brake_recall": 0.0, "false_brake_rate": 0.0, "keyframe_l2": 1.0}],
    }
    table = cross_paradigm_table(planning, events)
    assert list(table) == ["VAD", "SparseDrive"]  # the rows keep the caller's order
    r2 = math.sqrt(2.0)  # sample std (ddof 1) of two values a, b is |a - b| / sqrt(2)
    vad = table["VAD"]
    for h, mean in zip(HORIZONS, (2.0, 3.0, 4.0, 3.0)):
        assert vad["L2"][h] == pytest.approx((mean, 2.0 / r2))
    for h, mean in zip(HORIZONS, (0.5, 1.0, 1.5, 1.0)):
        assert vad["collision"][h] == pytest.approx((mean, 1.0 / r2))
    assert vad["events"]["balanced_event_score"] == pytest.approx((0.7, 0.2 / r2))
    assert vad["events"]["brake_recall"] == pytest.approx((0.7, 0.4 / r2))
    assert vad["events"]["false_brake_rate"] == pytest.approx((0.3, 0.0))  # a seed without the metric is left out
    assert vad["events"]["keyframe_l2"] == pytest.approx((1.4, 0.4 / r2))
    sparse = table["SparseDrive"]
    assert sparse["L2"]["1s"] == pytest.approx((0.5, 0.0))
    assert sparse["L2"]["2s"] == pytest.approx((1.5, 1.0 / r2))
    assert sparse["L2"]["avg"] == pytest.approx((1.3, 0.6 / r2))
    assert sparse["collision"]["1s"] == pytest.approx((0.3, 0.2 / r2))
    assert sparse["events"]["keyframe_l2"] == pytest.approx((1.5, 1.0 / r2))

    means, stds = split_std(table)
    meta = {"seeds": 2, "preset": "smoke", "sparse_preset": "sparse-smoke", "plan_stages": 3, "protocol": "stp3", "collision": "grid"}
    lines = cross_paradigm_lines(means, stds, meta)
    text = "\n".join(lines)
    assert "mean ± std over 2 seeds" in text and "planner (2 seeds)" in text
    vad_line = next(line for line in lines if line.startswith("| VAD |"))
    cells = [c.strip() for c in vad_line.strip("|").split("|")][1:]
    assert cells[:4] == ["2.000 ± 1.414", "3.000 ± 1.414", "4.000 ± 1.414", "3.000 ± 1.414"]
    assert cells[4:8] == ["0.50 ± 0.71", "1.00 ± 0.71", "1.50 ± 0.71", "1.00 ± 0.71"]
    assert cells[8:] == ["0.700 ± 0.141", "0.700 ± 0.283", "0.300 ± 0.000", "1.400 ± 0.283"]
    assert len(cells) == 8 + len(EVENT_METRICS)


def test_one_seed_shows_no_std_and_no_events_without_an_audit():
    table = cross_paradigm_table({"VAD": [_seed_metrics([1.0, 2.0, 3.0, 2.0], [0.0, 0.0, 1.0, 0.25])]})
    assert table["VAD"]["L2"]["avg"] == (2.0, 0.0) and "events" not in table["VAD"]
    means, stds = split_std(table)
    lines = cross_paradigm_lines(means, stds, {"seeds": 1, "preset": "nano", "sparse_preset": "sparse-nano",
                                               "plan_stages": 3, "protocol": "stp3", "collision": "grid"})
    row = next(line for line in lines if line.startswith("| VAD |"))
    assert "±" not in row and row.count("|") == 10  # 8 planning columns, no event columns


def test_presets_and_run_names():
    assert sparse_preset("smoke") == "sparse-smoke" and sparse_preset("nano") == "sparse-nano"
    with pytest.raises(Exception, match="no SparseDrive preset"):
        sparse_preset("full")
    assert sparse_methods(3) == {"SparseDrive": "sparsedrive", "SparseDrive + SCIS": "sparsedrive-scis",
                                 "SparseDrive-I": "sparsedrive-i3", "SparseDrive-I + SCIS": "sparsedrive-i3-scis"}
    with pytest.raises(ValueError, match="at least 2"):
        sparse_methods(1)


# ---- end to end on the smoke world ----------------------------------------------------------

OVERRIDES = ["train.threads=1"]


@pytest.fixture(scope="module")
def stage_run(tmp_path_factory):
    from causalvad.engine.run_config import run_preset
    from causalvad.reproduce import pipeline as reproduce
    from causalvad.reproduce.ablations import dictionary_stage
    from causalvad.reproduce.parallel_training import train_side_by_side
    from causalvad.world.config import world_preset
    from causalvad.world.generate import generate_world

    out = tmp_path_factory.mktemp("cross")
    world = out / "world"
    generate_world(world, world_preset("smoke"), progress=False)
    base_cfg = run_preset("smoke", OVERRIDES)
    vads = reproduce._vad_jobs(base_cfg, world, out, 1)
    train_side_by_side(vads, 1, 1, progress=False)
    causal_jobs = reproduce._causal_jobs(base_cfg, world, out, vads, progress=False)
    train_side_by_side(causal_jobs, 1, 1, progress=False)
    vad_runs = {"VAD": reproduce._seed_runs(vads), "CausalVAD": reproduce._seed_runs(causal_jobs)}

    def run():
        evaluator = reproduce._Evaluator(out, world, progress=False)
        # two trainings at a time, as reproduce --jobs 2 does: the baselines, then the SCIS models
        train_jobs = lambda jobs: train_side_by_side(jobs, 2, 2, progress=False)  # noqa: E731
        return cross_paradigm_stage("smoke", OVERRIDES, world, out, evaluator, vad_runs, 1, train_jobs,
                                    dictionary_stage, plan_stages=2, progress=False)

    cells, runs = run()
    return out, cells, runs, run


def test_stage_trains_the_sparse_family_and_writes_the_table(stage_run):
    from causalvad.engine.run_config import load_run_config
    from causalvad.hashing import sha256_of_file
    from causalvad.scis.dictionary import ConfounderDictionary

    out, cells, runs, _ = stage_run
    assert list(cells) == list(ROWS)
    expected = {"sparsedrive-s0": (1, "none"), "sparsedrive-scis-s0": (1, "both"),
                "sparsedrive-i2-s0": (2, "none"), "sparsedrive-i2-scis-s0": (2, "both")}
    for folder, (stages, mode) in expected.items():
        cfg = load_run_config(out / "runs" / folder / "config.yaml")
        assert (cfg.preset, cfg.model.arch, cfg.model.sparse.plan_stages, cfg.scis.mode) == ("sparse-smoke", "sparsedrive", stages, mode)
    assert runs["VAD"][0][1] == out / "runs" / "vad-s0" and runs["VAD + SCIS"][0][1] == out / "runs" / "causalvad-s0"
    # each family's SCIS model uses a dictionary built from its own baseline
    for prefix in ("sparsedrive", "sparsedrive-i2"):
        dictionary = ConfounderDictionary.load(out / "dictionaries" / f"{prefix}-k10-3-6-kmeans++-s0.safetensors")
        assert dictionary.checkpoint_hash == sha256_of_file(out / "runs" / f"{prefix}-s0" / "last.pt")

    saved = json.loads((out / "cross_paradigm.json").read_text())
    assert list(saved["rows"]) == list(ROWS) and saved["meta"]["plan_stages"] == 2 and saved["meta"]["seeds"] == 1
    # every row is the evaluation reproduce gives its runs, and the audit's event metrics on val
    for row, method in {"VAD": "VAD", "VAD + SCIS": "CausalVAD", "SparseDrive": "sparsedrive",
                        "SparseDrive-I + SCIS": "sparsedrive-i2-scis"}.items():
        metrics = json.loads((out / "metrics" / f"{method.lower()}-s0" / "val.json").read_text())
        assert saved["rows"][row]["L2"] == metrics["planning"]["L2"], row
        assert saved["rows"][row]["collision"] == metrics["planning"]["collision"], row
        assert all(math.isfinite(v) for v in metrics["planning"]["L2"].values())
        audit = json.loads((out / "audit" / "events" / f"{method.lower()}-s0.json").read_text())
        assert list(audit["events"]) == ["val"] and "skipped" in audit["reliance"]
        for metric in EVENT_METRICS:
            value = audit["events"]["val"][metric]["value"]
            got = saved["rows"][row]["events"][metric]
            assert got == value or (value is None and got != got), (row, metric)
    score = saved["rows"]["SparseDrive-I"]["events"]["balanced_event_score"]
    assert 0.0 <= score <= 1.0
    text = (out / "cross_paradigm.md").read_text()
    assert "1 seed" in text and "plan_stages=2" in text
    assert [line.split("|")[1].strip() for line in text.splitlines() if line.startswith("| ") and "---" not in line][1:] == list(ROWS)


def test_a_second_stage_run_redoes_nothing(stage_run):
    out, cells, _, run = stage_run
    files = [out / "runs" / "sparsedrive-i2-scis-s0" / "last.pt", out / "metrics" / "sparsedrive-i2-scis-s0" / "val.json",
             out / "audit" / "events" / "sparsedrive-s0.json", out / "dictionaries" / "sparsedrive-i2-k10-3-6-kmeans++-s0.safetensors"]
    before = [f.stat().st_mtime_ns for f in files]
    again, _ = run()
    assert [f.stat().st_mtime_ns for f in files] == before
    assert json.dumps(again) == json.dumps(cells)  # NaN-safe comparison

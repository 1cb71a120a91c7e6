"""`causalvad reproduce --preset smoke` end to end: every stage, every table key, and resume."""

import json
import math

import pytest

from causalvad.reproduce import family
from causalvad.reproduce.controls import ORACLE, REFERENCE_PLANNERS
from causalvad.reproduce.pipeline import (
    BASELINES,
    CONTEXT_NOISE,
    COUNTERFACTUAL_SPLITS,
    EGO_VELOCITY,
    reproduce,
)
from causalvad.eval.verdicts import CLAIMS


def test_every_table_key_is_produced(smoke_run):
    out, report = smoke_run
    tables = json.loads((out / "tables.json").read_text())
    methods = ["VAD", "CausalVAD", ORACLE, family.INTERVENTIONAL, *BASELINES]
    for table in ("main", "counterfactual", "ego_status", "scene_generalization"):
        assert set(tables[table]) == set(methods), table
    for method in methods:
        assert set(tables["main"][method]["L2"]) == {"1s", "2s", "3s", "avg"}
        assert all(math.isfinite(v) for v in tables["main"][method]["L2"].values()), method
        assert math.isfinite(tables["main"][method]["collision"]["avg"]), method
        assert set(tables["counterfactual"][method]) == {"val", *COUNTERFACTUAL_SPLITS}
        assert set(tables["ego_status"][method]) == {"clean", *EGO_VELOCITY}
        assert set(tables["scene_generalization"][method]) == {"ST", "LR"}
    for method in ("VAD", "CausalVAD", ORACLE):
        assert set(tables["context_noise"][method]) == {"clean", *CONTEXT_NOISE}
        assert {"NDS", "mAP", "map_mAP", "minADE", "minFDE", "MR"} <= set(tables["upstream"][method])
        assert {"parameters_M", "latency_ms", "FPS"} <= set(tables["cost"][method])
        assert tables["main"][method]["FPS"] == tables["cost"][method]["FPS"]
    assert tables["meta"]["protocol"] == "stp3" and tables["meta"]["seeds"] == 1
    # every trained run is scored by its final checkpoint, and each metrics file names it
    scored = tables["meta"]["checkpoints"]
    privileged = {family.PRIVILEGED, family.PRIVILEGED_ORACLE, family.PRIVILEGED_INTERVENTIONAL, family.PRIVILEGED_SCIS}
    assert set(scored) == {"VAD", "CausalVAD", ORACLE, family.INTERVENTIONAL, *privileged}
    assert all(r["name"] == "last.pt" and r["chosen"] == "final" for records in scored.values() for r in records)
    assert json.loads((out / "metrics" / "vad-s0" / "val.json").read_text())["checkpoint"]["file"].endswith("vad-s0/last.pt")
    assert not list((out / "runs").glob("*/best.pt")) and not list((out / "runs").glob("*/selected.pt"))
    # the perturbations really reach the planners: constant velocity at x0 stands still
    cv = tables["ego_status"]["ConstantVelocity"]
    assert cv["x0.0"]["L2"]["avg"] > cv["clean"]["L2"]["avg"]
    text = report.read_text()
    for title in ("Table 1", "Table 3", "Table 4", "Table 5", "Table 6", "Table 7", "stp3", "Checkpoint scored: **last.pt (final)**"):
        assert title in text
    for figure in ("plans_counterfactual.png", "tsne_ego_queries.png", "training_curves.png", "ego_velocity.png"):
        assert (out / "figures" / figure).stat().st_size > 0


def _refuse(constant):
    raise ValueError(f"bare {constant} in a JSON file")


def test_every_json_file_of_the_run_is_strict_and_knows_its_world(smoke_run):
    """tables.json, every METRICS.json, AUDIT.json, pairs.json, manifests, summaries: no bare
    NaN / Infinity (a browser or jq reads them), and the metrics name the world they scored."""
    out, _ = smoke_run
    files = sorted(out.rglob("*.json"))
    assert out / "tables.json" in files
    for path in files:
        json.loads(path.read_text(), parse_constant=_refuse)
    metrics = json.loads((out / "metrics" / "vad-s0" / "val.json").read_text())
    assert len(metrics["world_fingerprint"]) == 64 and "val" in metrics["world_splits"]
    assert all(len(json.loads(p.read_text())["world_fingerprint"]) == 64 for p in (out / "runs").glob("*/summary.json"))


def test_a_second_run_redoes_no_finished_stage(smoke_run_copy):
    out, _ = smoke_run_copy
    checkpoint = out / "runs" / "vad-s0" / "last.pt"
    metrics = out / "metrics" / "vad-s0" / "val.json"
    before = checkpoint.stat().st_mtime_ns, metrics.stat().st_mtime_ns
    reproduce("smoke", out, progress=False)
    assert (checkpoint.stat().st_mtime_ns, metrics.stat().st_mtime_ns) == before


@pytest.mark.slow
def test_seeds_report_mean_and_std(smoke_run_copy):
    out, report = smoke_run_copy
    reproduce("smoke", out, seeds=2, progress=False, jobs=2)  # seed 1's VAD and oracle train side by side
    for run in ("vad-s1", "oracle-s1", "causalvad-s1"):
        assert (out / "runs" / run / "summary.json").exists()
    tables = json.loads((out / "tables.json").read_text())
    assert tables["meta"]["seeds"] == 2
    runs = [json.loads((out / "metrics" / f"vad-s{s}" / "val.json").read_text())["planning"]["L2"]["avg"] for s in (0, 1)]
    assert tables["main"]["VAD"]["L2"]["avg"] == pytest.approx(sum(runs) / 2)
    assert tables["std"]["main"]["VAD"]["L2"]["avg"] == pytest.approx(abs(runs[0] - runs[1]) / 2 ** 0.5)
    assert "±" in report.read_text() and "over 2 seeds" in report.read_text()


def test_the_oracle_is_trained_on_the_decorrelated_world_and_scored_on_the_default_one(smoke_run):
    out, _ = smoke_run
    tables = json.loads((out / "tables.json").read_text())
    oracle_manifest = json.loads((out / "oracle_world" / "train" / "manifest.json").read_text())
    assert oracle_manifest["meta"]["config"]["decorrelated"] is True
    default_manifest = json.loads((out / "world" / "train" / "manifest.json").read_text())
    # the same world but for the decorrelation: same size, knobs and seed
    for key in ("num_train", "seed", "ego_inertia", "co_occurrence", "intersection_decel"):
        assert oracle_manifest["meta"]["config"][key] == default_manifest["meta"]["config"][key]
    run_config = (out / "runs" / "oracle-s0" / "config.yaml").read_text()
    assert run_config == (out / "runs" / "vad-s0" / "config.yaml").read_text()  # trained exactly like VAD
    assert ORACLE in tables["main"] and ORACLE in tables["counterfactual"]


def test_both_families_are_judged_against_both_controls(smoke_run):
    """VAD's interventional control and the privileged family (plain, + SCIS, both controls) are
    trained, audited and judged item by item; the controls' pairs are kept apart from the audit's."""
    out, report = smoke_run
    tables = json.loads((out / "tables.json").read_text())
    train_pairs = json.loads((out / "pairs_train" / "pairs.json").read_text())
    audit_pairs = json.loads((out / "pairs" / "pairs.json").read_text())
    assert train_pairs["seed"] == family.TRAINING_PAIRS_SEED != audit_pairs["seed"]
    assert set(train_pairs["interventions"]) == set(family.TRAINING_INTERVENTIONS)
    for run in ("interventional-s0", "privileged-interventional-s0"):  # the pairs replaced a share of the train frames
        record = json.loads((out / "runs" / run / "summary.json").read_text())["pairs"]
        assert record["pairs_seed"] == family.TRAINING_PAIRS_SEED and record["pairs_used"] > 0, run
    vad_config = (out / "runs" / "vad-s0" / "config.yaml").read_text()
    iv_config = (out / "runs" / "interventional-s0" / "config.yaml").read_text()
    assert iv_config.replace(f"pairs: {out / 'pairs_train'}", "pairs: ''") == vad_config  # VAD but for the pairs
    assert "arch: privileged" in (out / "runs" / "privileged-oracle-s0" / "config.yaml").read_text()
    scis = (out / "runs" / "privileged-scis-s0" / "config.yaml").read_text()
    assert "mode: idm" in scis and "collect: confident" in scis
    assert (out / "dictionaries" / "privileged-s0.safetensors").exists()
    assert family.INTERVENTIONAL in tables["audit"]["planners"]
    assert set(tables["family"]) == {"VAD", family.PRIVILEGED}
    for name, block in tables["family"].items():
        bite = block["bite"]
        assert bite["reference"] == block["planners"]["plain"] and not bite["judged"] and bite["seeds"] == 1
        assert bite["groups"]["causes"]["control"] == block["planners"]["interventional"]
        assert bite["groups"]["spurious"]["control"] == block["planners"]["oracle"]
        assert set(block["gap_shares"]["causes"]) == {block["planners"]["scis"]}
    assert "### Privileged: plain Privileged" in report.read_text() and "The share of each gap closed by CausalVAD" in report.read_text()


def test_audit_table_testbed_and_verdicts(smoke_run):
    out, report = smoke_run
    tables, report = json.loads((out / "tables.json").read_text()), report.read_text()
    comparison = tables["audit"]
    assert comparison["reference"] == "VAD"
    assert {"VAD", "CausalVAD", ORACLE, *REFERENCE_PLANNERS} <= set(comparison["planners"])
    assert "events/val/balanced_event_score" in comparison["metrics"]
    assert any(mid.startswith("pairs/") for mid in comparison["metrics"])
    expert = comparison["metrics"]["pairs/crosswalk_paint/spurious_sensitivity"]["Expert"]
    assert expert["mean"] == pytest.approx(0.0, abs=1e-9)  # the expert never responds to paint
    testbed = tables["testbed"]
    assert testbed["control"] == ORACLE and isinstance(testbed["bites"], bool)
    assert [v["claim"] for v in tables["verdicts"]] == [c[0] for c in CLAIMS]
    # one seed decides nothing: its interval holds the frames' noise only
    assert all(v["verdict"] in ("not judged (1 seed; 3 needed)", "not measured") for v in tables["verdicts"])
    assert not tables["testbed"]["judged"]
    assert set(tables["world_compare"]["splits"]) >= {"train", "val"}
    for title in ("Table 8", "Does the testbed bite?", "The paper's claims", "--compare"):
        assert title in report
    assert (out / "figures" / "audit.png").stat().st_size > 0
    assert (out / "audit" / "oracle-s0.json").exists() and (out / "audit" / "expert-s0.json").exists()


@pytest.mark.slow
def test_closed_loop_adds_its_tables(smoke_run_copy):
    out, _ = smoke_run_copy
    report = reproduce("smoke", out, closed_loop=True, progress=False)
    tables = json.loads((out / "tables.json").read_text())
    assert tables["meta"]["closed_loop"] is True and "closed_loop" in tables
    assert (out / "drive").is_dir() and any((out / "drive").glob("*.json"))
    text = report.read_text()
    assert "## Closed loop" in text and "## Zero-shot" in text


def test_dictionary_files_are_named_for_the_sizes_they_were_built_with(tmp_path):
    """A `scis.k` override must not land in a file named for the default sizes."""
    from causalvad.config import apply_overrides
    from causalvad.engine.run_config import run_preset
    from causalvad.reproduce.ablations import dictionary_path

    default = run_preset("smoke", ["scis.seed=2"])
    assert dictionary_path(tmp_path, default) == tmp_path / "dictionaries" / "k10-3-6-kmeans++-s2.safetensors"
    other = apply_overrides(default, ["scis.k=[5,3,6]", "scis.algorithm=kmedoids"])
    assert dictionary_path(tmp_path, other).name == "k5-3-6-kmedoids-s2.safetensors"
    confident = apply_overrides(default, ["scis.collect=confident"])  # never the cached file of another rule
    assert dictionary_path(tmp_path, confident).name == "k10-3-6-kmeans++-confident-s2.safetensors"


def test_the_ablation_row_that_reuses_causalvad_follows_the_base_config():
    from causalvad.config import apply_overrides
    from causalvad.engine.run_config import run_preset
    from causalvad.reproduce.ablations import is_causalvad_variant

    default = run_preset("smoke", [])
    assert is_causalvad_variant(default, "both", (10, 3, 6), "kmeans++")
    assert not is_causalvad_variant(default, "pdm", (10, 3, 6), "kmeans++")
    small = apply_overrides(default, ["scis.k=[5,3,6]"])
    assert not is_causalvad_variant(small, "both", (10, 3, 6), "kmeans++")  # trained as an ablation of its own
    assert is_causalvad_variant(small, "both", [5, 3, 6], "kmeans++")
    assert not is_causalvad_variant(default, "both", (10, 3, 6), "kmeans++", "confident")
    assert is_causalvad_variant(apply_overrides(default, ["scis.collect=matched"]), "both", (10, 3, 6), "kmeans++", "matched")

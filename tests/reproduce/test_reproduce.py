"""`causalvad reproduce --preset smoke` end to end: every stage, every table key, and resume."""

import json
import math
import shutil

import pytest

from causalvad.reproduce import controls, family
from causalvad.reproduce.controls import ORACLE, REFERENCE_PLANNERS
from causalvad.reproduce.cross_paradigm import EVENT_METRICS, ROWS
from causalvad.reproduce.pipeline import (
    BASELINES,
    CONTEXT_NOISE,
    COUNTERFACTUAL_SPLITS,
    EGO_VELOCITY,
    reproduce,
)
from causalvad.eval.verdicts import CLAIMS
from causalvad.scis.dictionary import ConfounderDictionary


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    report = reproduce("smoke", out, progress=False)
    return out, report


def _own_copy(smoke_run, tmp_path):
    """A test that reruns `reproduce` works on its own copy (mtimes kept), so tests pass in any order."""
    out, report = smoke_run
    mine = shutil.copytree(out, tmp_path / "reproduce", symlinks=True)
    return mine, mine / report.relative_to(out)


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


def test_a_second_run_redoes_no_finished_stage(smoke_run, tmp_path):
    out, _ = _own_copy(smoke_run, tmp_path)
    checkpoint = out / "runs" / "vad-s0" / "last.pt"
    metrics = out / "metrics" / "vad-s0" / "val.json"
    before = checkpoint.stat().st_mtime_ns, metrics.stat().st_mtime_ns
    reproduce("smoke", out, progress=False)
    assert (checkpoint.stat().st_mtime_ns, metrics.stat().st_mtime_ns) == before


@pytest.mark.slow
def test_full_adds_the_ablations_controls_and_cross_paradigm_table(smoke_run, tmp_path):
    """One smoke `--full` run (about 8 minutes on 2 cores) checks everything `--full` adds."""
    out, _ = _own_copy(smoke_run, tmp_path)
    report = reproduce("smoke", out, full=True, sparse_i_stages=2, progress=False)
    tables = json.loads((out / "tables.json").read_text())
    assert set(tables["ablation_modules"]) == {"PDM only", "IDM only", "PDM + IDM"}
    assert set(tables["ablation_dictionary_size"]) == {"(5,2,3)", "(10,3,6)", "(20,5,10)"}
    assert set(tables["ablation_clustering"]) == {"kmeans", "kmedoids", "kmeans++"}
    not_built = tables.get("ablation_not_built", {}).get("ablation_collect", {})
    assert set(tables["ablation_collect"]) | set(not_built) == {"all", "confident", "matched"}
    # the default variant is the main CausalVAD run, not a second training of it
    main = tables["main"]["CausalVAD"]
    assert tables["ablation_modules"]["PDM + IDM"] == {"L2": main["L2"], "collision": main["collision"]}
    assert (out / "runs" / "ablation-pdm-k10-3-6-kmeans++-s0" / "summary.json").exists()
    assert tables["ablation_collect"]["all"] == tables["ablation_modules"]["PDM + IDM"]
    for rule in ("confident", "matched"):  # each trained on a dictionary built by its own rule, or said why not
        if rule in not_built:  # a 4-step smoke VAD is confident about no query
            assert "rows collected" in not_built[rule] and f"Not trained: **{rule}**" in report.read_text()
            assert not (out / "runs" / f"ablation-both-k10-3-6-kmeans++-{rule}-s0").exists()
            continue
        run = out / "runs" / f"ablation-both-k10-3-6-kmeans++-{rule}-s0"
        assert f"collect: {rule}" in (run / "config.yaml").read_text()
        built = ConfounderDictionary.load(out / "dictionaries" / f"k10-3-6-kmeans++-{rule}-s0.safetensors")
        assert built.collection["collect"] == rule
    assert "matched" in tables["ablation_collect"]  # matched needs no confidence: smoke builds it
    assert "which queries the dictionary clusters" in report.read_text()
    # --full: the heuristic de-confounders are trained, audited and compared; the closed loop and highway-env run
    heuristics = {"VAD, no ego status", "VAD, ego dropout 0.5", "VAD, key-frame weighting 2"}
    assert heuristics <= set(tables["audit"]["planners"])
    assert "ego_status: none" in (out / "runs" / "ego-none-s0" / "config.yaml").read_text()
    assert "ego_dropout: 0.5" in (out / "runs" / "ego-dropout-s0" / "config.yaml").read_text()
    assert "keyframe_weight: 2" in (out / "runs" / "keyframe-s0" / "config.yaml").read_text()
    # each heuristic gets SCIS's columns: its share of every gap of VAD's family
    vad_family = tables["family"]["VAD"]
    assert vad_family["candidates"] == ["CausalVAD", *sorted(heuristics, key=list(controls.HEURISTICS).index)]
    assert set(vad_family["gap_shares"]["causes"]) == {"CausalVAD", *heuristics}
    assert "closed_loop" in tables and tables["meta"]["closed_loop"] is True
    assert "markdown" in tables["highway"] and "intersection-v1" in tables["highway"]["markdown"]
    # the cross-paradigm table: its VAD rows are reproduce's own runs, its event columns Table 8b's numbers
    assert list(tables["cross_paradigm"]) == list(ROWS)
    assert set(tables["std"]["cross_paradigm"]) == set(ROWS)
    assert tables["cross_paradigm"]["VAD"]["L2"] == tables["main"]["VAD"]["L2"]
    assert {"SparseDrive", "SparseDrive + SCIS", "SparseDrive-I", "SparseDrive-I + SCIS"} <= set(tables["meta"]["checkpoints"])
    for row, method in (("VAD", "VAD"), ("VAD + SCIS", "CausalVAD")):
        for metric in EVENT_METRICS:
            table8 = tables["audit"]["metrics"][f"events/val/{metric}"][method]["mean"]
            mine = tables["cross_paradigm"][row]["events"][metric]
            assert (table8 is None and mine != mine) or mine == pytest.approx(table8), (row, metric)
    assert (out / "cross_paradigm.md").exists() and (out / "runs" / "sparsedrive-i2-scis-s0" / "summary.json").exists()


@pytest.mark.slow
def test_seeds_report_mean_and_std(smoke_run, tmp_path):
    out, report = _own_copy(smoke_run, tmp_path)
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
def test_closed_loop_adds_its_tables(smoke_run, tmp_path):
    out, _ = _own_copy(smoke_run, tmp_path)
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

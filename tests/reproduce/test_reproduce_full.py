"""`causalvad reproduce --preset smoke --full` on top of the plain smoke run: the ablations, the
heuristic controls, the cross-paradigm table, the closed loop and highway-env. A file of its own,
so that the test runner's workers take it beside the rest of the slow tests."""

import json

import pytest

from causalvad.reproduce import controls
from causalvad.reproduce.cross_paradigm import EVENT_METRICS, ROWS
from causalvad.reproduce.pipeline import reproduce
from causalvad.scis.dictionary import ConfounderDictionary


@pytest.mark.slow
@pytest.mark.first  # the longest test: a worker starts with it
def test_full_adds_the_ablations_controls_and_cross_paradigm_table(smoke_run_copy):
    """One smoke `--full` run (11 to 14 minutes on one core) checks everything `--full` adds."""
    out, _ = smoke_run_copy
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

"""The reproduce report: tables.json -> report.md, and the figures beside it.

report.md opens with its summary (``report_summary``: a smoke run's warning, the verdicts, the
headline numbers), then the run's settings, then every table that backs them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from causalvad.atomic import atomic_write_text
from causalvad.data.store import open_store
from causalvad.filenames import seed_stem
from causalvad.reproduce.audit_report import audit_lines
from causalvad.reproduce.closed_loop_tables import closed_loop_lines
from causalvad.reproduce.report_summary import summary_lines

HORIZONS = ("1s", "2s", "3s", "avg")


def _fmt(mean, std, digits: int) -> str:
    if mean is None or (isinstance(mean, float) and np.isnan(mean)):
        return "–"
    text = f"{mean:.{digits}f}"
    if std:
        text += f" ± {std:.{digits}f}"
    return text


def _planning_rows(cells: dict, stds: dict, seeds: int) -> list[str]:
    fps = any("FPS" in cell for cell in cells.values())
    head = "| | " + " | ".join(f"L2 {h} (m)" for h in HORIZONS) + " | " + " | ".join(f"Col. {h} (%)" for h in HORIZONS) + " |"
    lines = [head + (" FPS (batch 1, this machine) |" if fps else ""), "|" + "---|" * (1 + 2 * len(HORIZONS) + fps)]
    for name, cell in cells.items():
        std = stds.get(name) or {}
        l2 = [_fmt(cell["L2"][h], (std.get("L2") or {}).get(h) if seeds > 1 else None, 3) for h in HORIZONS]
        col = [_fmt(cell["collision"][h], (std.get("collision") or {}).get(h) if seeds > 1 else None, 2) for h in HORIZONS]
        extra = [_fmt(cell.get("FPS"), None, 1)] if fps else []
        lines.append(f"| {name} | " + " | ".join(l2 + col + extra) + " |")
    return lines


def _nested_planning(table: dict, stds: dict, seeds: int, inner_label: str) -> list[str]:
    """Rows 'method / condition' for tables keyed method -> condition -> cell."""
    flat, flat_std = {}, {}
    for method, conditions in table.items():
        for condition, cell in conditions.items():
            flat[f"{method} / {inner_label}{condition}"] = cell
            flat_std[f"{method} / {inner_label}{condition}"] = (stds.get(method) or {}).get(condition)
    return _planning_rows(flat, flat_std, seeds)


def write_report(out: Path, tables: dict, stds: dict, meta: dict, figures: dict) -> Path:
    seeds = meta["seeds"]
    std_note = f"mean ± std over {seeds} seeds" if seeds > 1 else "1 seed"
    lines = [
        "# CausalVAD on the Causal Driving World",
        "",
        *summary_lines(tables, meta),
        "## Settings",
        "",
        f"Preset `{meta['preset']}`; {std_note}; planning protocol **{meta['protocol']}** (VAD's: mean over the steps "
        f"up to each horizon), collision **{meta['collision']}** (VAD's axis-aligned ego box on a 0.5 m grid); "
        f"machine: {meta['machine']}, torch {meta['torch']}; wall time {meta['wall_seconds'] / 60:.1f} min.",
        "Every number below was computed by `causalvad reproduce` in this run; `tables.json` holds the same numbers.",
        f"Checkpoint scored: **{meta.get('checkpoint', 'last.pt (final)')}** of every trained run (no model selection; "
        "`tables.json` `meta.checkpoints` names each file).",
        "",
        "## Table 1: Open-loop planning (split: val)",
        "",
        *_planning_rows(tables["main"], stds["main"], seeds),
        "",
        "## Table 2: Scene generalization, straight (ST) vs left/right (LR) commands (split: val)",
        "",
        *_nested_planning(tables["scene_generalization"], stds["scene_generalization"], seeds, ""),
        "",
        "## Table 3: Reliance on ego status: ego velocity perturbed at test time (split: val)",
        "",
        "Every ego-status input the model reads is scaled (x0.0, x0.5, x1.5) or set to 100 m/s.",
        "",
        *_nested_planning(tables["ego_status"], stds["ego_status"], seeds, ""),
        "",
        "## Table 4: Context-noise counterfactual test (split: val)",
        "",
        "Uniform noise of the given magnitude (relative to each query tensor's per-sample standard deviation) "
        "added to the agent queries (ego-agent) or map queries (ego-map) as they enter planning.",
        "",
        *_nested_planning(tables["context_noise"], stds["context_noise"], seeds, ""),
        "",
        "## Table 5: Counterfactual suites (each breaks one training correlation; val for reference)",
        "",
        *_nested_planning(tables["counterfactual"], stds["counterfactual"], seeds, ""),
        "",
        "## Table 6: Upstream tasks (split: val)",
        "",
        "| | NDS | mAP | map mAP | minADE (m) | minFDE (m) | MR |",
        "|---|---|---|---|---|---|---|",
    ]
    for method, cell in tables["upstream"].items():
        std = stds["upstream"].get(method) or {}
        lines.append(f"| {method} | " + " | ".join(_fmt(cell[k], std.get(k) if seeds > 1 else None, 3)
                                                 for k in ("NDS", "mAP", "map_mAP", "minADE", "minFDE", "MR")) + " |")
    lines += ["", "## Table 7: Cost (batch 1, this machine)", "", "| | parameters (M) | latency (ms) | FPS |", "|---|---|---|---|"]
    for method, cell in tables["cost"].items():
        lines.append(f"| {method} | {cell['parameters_M']:.3f} | {cell['latency_ms']:.1f} | {cell['FPS']:.1f} |")
    for key, title in (("ablation_modules", "Ablation: intervention modules"),
                       ("ablation_dictionary_size", "Ablation: dictionary sizes (k_o, k_m, k_a)"),
                       ("ablation_clustering", "Ablation: clustering algorithm"),
                       ("ablation_collect", "Ablation: which queries the dictionary clusters (scis.collect)")):
        if key in tables:
            lines += ["", f"## {title} (split: val)", "", *_planning_rows(tables[key], stds[key], seeds)]
            for row, reason in (tables.get("ablation_not_built") or {}).get(key, {}).items():
                lines += ["", f"Not trained: **{row}**, its dictionary could not be built ({reason})."]
    if "closed_loop" in tables:
        lines += ["", *closed_loop_lines(tables["closed_loop"])]
    highway = tables.get("highway") or {}
    if "markdown" in highway:
        lines += ["", f"## Zero-shot in highway-env ({highway['episodes']} episode(s) per environment; ego velocity perturbed)", "",
                  highway["markdown"]]
    elif "skipped" in highway:
        lines += ["", f"## Zero-shot in highway-env: not run ({highway['skipped']})"]

    lines += ["", *audit_lines(tables)]
    if figures:
        lines += ["", "## Figures", ""]
        for title, path in figures.items():
            lines += [f"### {title}", "", f"![{title}]({Path(path).relative_to(out)})", ""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def write_figures(out: Path, world: Path, runs: dict, progress: bool = True) -> dict:
    """Plans on counterfactual scenes, ego-query attention, t-SNE of ego queries, training curves."""
    from causalvad.eval.evaluate import align  # heavy: torch
    from causalvad.viz.curves import plot_robustness, plot_training_curves  # heavy: Pillow, matplotlib
    from causalvad.viz.figures import plot_attention, plot_plans  # heavy: Pillow, matplotlib
    from causalvad.viz.tsne import plot_tsne  # heavy: Pillow, matplotlib

    figdir = out / "figures"
    made = {}
    seed = runs["VAD"][0][0]

    def preds(method: str, split: str) -> dict | None:
        path = out / "predictions" / seed_stem(method, seed) / f"{split}.npz"
        if not path.exists():
            return None
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}

    scenes, plans = [], {"VAD": [], "CausalVAD": []}
    titles = []
    for split in ("cf_midblock_brake", "cf_cut_in", "cf_jaywalk", "cf_empty_intersection"):
        vad, causal = preds("VAD", split), preds("CausalVAD", split)
        if vad is None or causal is None:
            continue
        store = open_store(world, split, verify=False)
        samples, _, _ = align(vad, store)
        # the frame where the two planners disagree most shows what the intervention changed
        gap = np.linalg.norm(vad["plan"] - causal["plan"], axis=-1).mean(axis=-1)
        i = int(np.argmax(gap))
        scenes.append(samples[i])
        plans["VAD"].append(vad["plan"][i])
        plans["CausalVAD"].append(causal["plan"][i])
        titles.append(f"{split} {samples[i].token}")
    if scenes:
        made["Plans on counterfactual scenes (expert, VAD, CausalVAD)"] = plot_plans(
            scenes, {k: np.stack(v) for k, v in plans.items()}, figdir / "plans_counterfactual.png", titles=titles)
        causal = preds("CausalVAD", "cf_midblock_brake") or preds("CausalVAD", "val")
        if causal is not None:
            sample = scenes[0]
            j = int(np.flatnonzero(causal["token"] == sample.token)[0]) if sample.token in set(causal["token"].tolist()) else 0
            made["CausalVAD ego-query attention"] = plot_attention(
                sample, causal["ego_agent_attention"][j], causal["det_boxes"][j], causal["det_scores"][j],
                causal["ego_map_attention"][j], causal["map_polylines"][j], figdir / "attention.png", title=sample.token)
    vad_val, causal_val = preds("VAD", "val"), preds("CausalVAD", "val")
    if vad_val is not None and causal_val is not None:
        made["t-SNE of final ego queries by command"] = plot_tsne(
            {"VAD": vad_val["ego_query"], "CausalVAD": causal_val["ego_query"]}, vad_val["command"], figdir / "tsne_ego_queries.png")
    logs = {f"{m} s{s}": run / "log.jsonl" for m, rs in runs.items() for s, run in rs if (run / "log.jsonl").exists()}
    if logs:
        made["Training curves"] = plot_training_curves(logs, figdir / "training_curves.png")
    tables = json.loads((out / "tables.json").read_text())
    velocity = {m: {c: v["L2"]["avg"] for c, v in conds.items()} for m, conds in tables["ego_status"].items()}
    made["L2 avg under ego-velocity perturbation"] = plot_robustness(
        velocity, figdir / "ego_velocity.png", xlabel="ego velocity at test time", ylabel="L2 avg (m)")
    return made

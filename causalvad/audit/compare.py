"""``compare_audits``: several planners, several seeds each, one table of audit metrics.

For every metric (``estimands.metric_ids``) and every planner that has it:
  mean, std      over the planner's seeds (each seed's value on the shared frames; std ddof 1)
  ci             95 % hierarchical bootstrap interval of the planner's value (frames and seeds)
  diff           (planner − reference): value and the 95 % hierarchical bootstrap interval of the
                 paired difference: each replicate draws the frames once for both planners (they
                 were scored on the same frames or pairs, matched by token / pair_id) and each
                 planner's seeds independently (``estimate.difference_interval``).
Frames are the ones every compared audit scored (with the same ``--limit`` that is all of them);
``frames`` says how many entered. A planner lacking a metric (the expert has no reliance) is left
out of that metric, and a reference lacking it leaves ``diff`` None. Every audit must come from one
world and one pairs set (their recorded fingerprints), so a token or pair_id names one frame or pair.
"""

from __future__ import annotations

from pathlib import Path

from causalvad.audit.estimands import align_keys, metric_data, metric_ids, stack_seeds
from causalvad.audit.run import Audit, load_audit
from causalvad.data.fingerprint import PAIRS_FIELD, check_same_records, record_of
from causalvad.eval.bootstrap import DEFAULT_CONFIDENCE, DEFAULT_REPLICATES, difference_interval, interval


def _as_audit(item):
    return item if isinstance(item, Audit) else load_audit(Path(item))


def check_audits_comparable(summaries: dict, allow_mismatch: bool = False) -> dict:
    """Every audit (``{file or label: AUDIT.json summary}``) was scored on one world, and every
    audit with pairs on one pairs set: a frame token or pair_id means the same frame or pair in
    all of them. Returns {"world": check, "pairs": check} (``data/fingerprint.check_same_records``)."""
    records = {label: record_of(s) for label, s in summaries.items()}
    pair_records = {label: s if s.get(PAIRS_FIELD) else None for label, s in summaries.items() if s.get("pairs_dir") is not None}
    return {"world": check_same_records(records, "world", allow_mismatch=allow_mismatch),
            "pairs": check_same_records(pair_records, "pairs set", field=PAIRS_FIELD, allow_mismatch=allow_mismatch)}


def compare_audits(audits_by_planner: dict, reference: str, metrics: list[str] | None = None,
                   n_boot: int = DEFAULT_REPLICATES, seed: int = 0, confidence: float = DEFAULT_CONFIDENCE,
                   allow_mismatch: bool = False) -> dict:
    """``audits_by_planner``: {planner name: [Audit or AUDIT.json path, one per seed]}.

    Returns {'reference', 'planners': [names], 'seeds': {name: S}, 'confidence', 'replicates',
    'metrics': {metric_id: {planner: {'mean', 'std', 'seeds', 'ci': [lo, hi], 'frames',
    'diff': {'value', 'ci', 'replicates'} | None}}}, 'checks': {'world', 'pairs'}}. Audits of
    different worlds or pairs sets are an error (``check_audits_comparable``) unless ``allow_mismatch``."""
    if reference not in audits_by_planner:
        raise KeyError(f"compare_audits: reference {reference!r} is not among the planners {sorted(audits_by_planner)}")
    audits = {name: [_as_audit(a) for a in items] for name, items in audits_by_planner.items()}
    labels = {(str(item) if not isinstance(item, Audit) else f"the audit of {name} seed {i}"): audit.summary
              for name, items in audits_by_planner.items() for i, (item, audit) in enumerate(zip(items, audits[name]))}
    checks = check_audits_comparable(labels, allow_mismatch=allow_mismatch)
    for name, items in audits.items():
        if not items:
            raise ValueError(f"compare_audits: planner {name!r} has no audits")
    has = {n: [set(metric_ids(a.arrays)) for a in items] for n, items in audits.items()}
    ids = metrics or list(dict.fromkeys(m for items in audits.values() for a in items for m in metric_ids(a.arrays)))
    table = {}
    for mid in ids:
        having = [n for n, sets in has.items() if all(mid in ids_of_seed for ids_of_seed in sets)]
        if not having:
            continue
        flat = [(n, metric_data(a.arrays, mid)) for n in having for a in audits[n]]
        aligned = align_keys([d for _, d in flat])
        by_planner = {n: [d for (m, _), d in zip(flat, aligned) if m == n] for n in having}
        estimands = {n: stack_seeds(ds) for n, ds in by_planner.items()}
        row = {}
        for n, est in estimands.items():
            own = interval(est, n_boot=n_boot, seed=seed, confidence=confidence)
            diff = None
            if reference in estimands:
                diff = difference_interval(est, estimands[reference], n_boot=n_boot, seed=seed, confidence=confidence)
            row[n] = {"mean": own["value"], "std": own["std"], "seeds": own["seeds"], "ci": own["ci"],
                      "frames": by_planner[n][0].frames(), "diff": diff}
        table[mid] = row
    return {"reference": reference, "planners": list(audits), "seeds": {n: len(v) for n, v in audits.items()},
            "confidence": confidence, "replicates": n_boot, "metrics": table, "checks": checks}


def fmt_number(x, digits: int = 3) -> str:
    """A table cell: the value to ``digits`` places, n/a for None or NaN."""
    return "n/a" if x is None or x != x else f"{x:.{digits}f}"


def format_comparison(result: dict) -> str:
    """One line per metric and planner: mean +- std [ci] and the difference to the reference."""
    ref = result["reference"]
    lines = [f"{'metric':<46} {'planner':<20} {'mean':>8} {'± std':>7}  {'interval':<17}  {'− ' + ref:<26} frames"]
    for mid, row in result["metrics"].items():
        for name, cell in row.items():
            ci = f"[{fmt_number(cell['ci'][0])}, {fmt_number(cell['ci'][1])}]"
            d = cell["diff"]
            diff = "" if d is None or name == ref else f"{fmt_number(d['value'])} [{fmt_number(d['ci'][0])}, {fmt_number(d['ci'][1])}]"
            lines.append(f"{mid:<46} {name:<20} {fmt_number(cell['mean']):>8} {fmt_number(cell['std']):>7}  {ci:<17}  {diff:<26} {cell['frames']}")
    return "\n".join(lines)

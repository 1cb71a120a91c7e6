"""Which per-frame arrays of an audit make which metric.

An audit's arrays are one flat dict (saved as AUDIT.npz), keys with slashes:

  events/SPLIT/token            (F,) str   the frame's token: aligns planners and seeds
  events/SPLIT/plan_brakes      (F,) bool  ``events.event_arrays``
  events/SPLIT/expert_brakes    (F,) bool
  events/SPLIT/key              (F,) bool
  events/SPLIT/valid            (F,) bool  complete expert future
  events/SPLIT/l2               (F,) m
  events/SPLIT/by/KEY           (F,) str   group label of the frame (``--by KEY``)
  pairs/NAME/kind               ()   str   "causal" | "spurious"
  pairs/NAME/pair_id            (P,) int   aligns planners and seeds
  pairs/NAME/plan_response, expert_response, response_error   (P,) m  ``responses.pair_arrays``
  pairs/NAME/response_ratio     (P,)       NaN where the expert barely responds
  reliance/token                (F,) str
  reliance/KIND                 (F,) m     plan displacement (``reliance.RELIANCE_KINDS``)

A metric id names the block and the metric: ``events/val/balanced_event_score``,
``pairs/jaywalker/response_error``, ``reliance/agents_swap``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from causalvad.eval.bootstrap import Estimand

EVENT_METRICS = ("brake_recall", "false_brake_rate", "balanced_event_score", "keyframe_l2", "l2")
CAUSAL_METRICS = ("response_error", "response_ratio")
SPURIOUS_METRICS = ("spurious_sensitivity",)


@dataclass(frozen=True)
class MetricData:
    """One planner's metric on one set of frames: ``keys`` (F,), ``parts`` ((x, w), ...) each (F,)."""

    keys: np.ndarray
    parts: tuple
    coefs: tuple
    offset: float = 0.0

    def select(self, mask: np.ndarray) -> "MetricData":
        return MetricData(self.keys[mask], tuple((x[mask], w[mask]) for x, w in self.parts), self.coefs, self.offset)

    def frames(self) -> int:
        """Frames (pairs) that enter the metric: any part's weight is positive."""
        return int(np.any([w > 0 for _, w in self.parts], axis=0).sum()) if len(self.keys) else 0

    def estimand(self) -> Estimand:
        return stack_seeds([self])


def stack_seeds(seeds: list[MetricData]) -> Estimand:
    """The (S, F) estimand of seeds scored on the same frames in the same order."""
    for s in seeds[1:]:
        if not np.array_equal(s.keys, seeds[0].keys):
            raise ValueError("estimands: seeds were scored on different frames; align them first (align_keys)")
    def stacked(k: int, j: int) -> np.ndarray:  # part k's x (j=0) or w (j=1) of every seed: (S, F)
        return np.stack([s.parts[k][j] for s in seeds]).astype(np.float64)

    parts = tuple((stacked(k, 0), stacked(k, 1)) for k in range(len(seeds[0].parts)))
    return Estimand(parts, seeds[0].coefs, seeds[0].offset)


def metric_ids(arrays: dict) -> list[str]:
    """Every metric id an audit's arrays support, in a stable order (events, pairs, reliance)."""
    ids = []
    for split in _blocks(arrays, "events", "token"):
        ids += [f"events/{split}/{m}" for m in EVENT_METRICS]
    for name in _blocks(arrays, "pairs", "pair_id"):
        kind = str(arrays[f"pairs/{name}/kind"])
        ids += [f"pairs/{name}/{m}" for m in (CAUSAL_METRICS if kind == "causal" else SPURIOUS_METRICS)]
    ids += [k for k in arrays if k.startswith("reliance/") and k != "reliance/token"]
    return ids


def _blocks(arrays: dict, head: str, leaf: str) -> list[str]:
    return [k.split("/")[1] for k in arrays if k.startswith(head + "/") and k.endswith("/" + leaf) and k.count("/") == 2]


def metric_data(arrays: dict, metric_id: str) -> MetricData:
    """The parts of ``metric_id`` from one audit's arrays (see the module doc)."""
    head, _, rest = metric_id.partition("/")
    if head == "events":
        split, _, name = rest.rpartition("/")
        a = {k: arrays[f"events/{split}/{k}"] for k in ("token", "plan_brakes", "expert_brakes", "key", "valid", "l2")}
        valid, pb = a["valid"].astype(bool), a["plan_brakes"].astype(np.float64)
        brake, calm = a["expert_brakes"].astype(bool) & valid, ~a["expert_brakes"].astype(bool) & valid
        parts = {
            "brake_recall": (((pb, brake),), (1.0,), 0.0),
            "false_brake_rate": (((pb, calm),), (1.0,), 0.0),
            "balanced_event_score": (((pb, brake), (pb, calm)), (0.5, -0.5), 0.5),
            "keyframe_l2": (((a["l2"], a["key"].astype(bool) & valid),), (1.0,), 0.0),
            "l2": (((a["l2"], valid),), (1.0,), 0.0),
        }
        if name not in parts:
            raise KeyError(f"audit metric {metric_id!r}: unknown event metric {name!r}; expected one of {EVENT_METRICS}")
        p, coefs, offset = parts[name]
        return MetricData(a["token"], tuple((np.asarray(x, np.float64), np.asarray(w, np.float64)) for x, w in p), coefs, offset)
    if head == "pairs":
        name, _, metric = rest.rpartition("/")
        source = {"response_error": "response_error", "response_ratio": "response_ratio",
                  "spurious_sensitivity": "plan_response"}.get(metric)
        if source is None:
            raise KeyError(f"audit metric {metric_id!r}: unknown pair metric {metric!r}")
        x = np.asarray(arrays[f"pairs/{name}/{source}"], np.float64)
        return MetricData(arrays[f"pairs/{name}/pair_id"], ((x, np.isfinite(x).astype(np.float64)),), (1.0,))
    if head == "reliance":
        x = np.asarray(arrays[metric_id], np.float64)
        return MetricData(arrays["reliance/token"], ((x, np.ones_like(x)),), (1.0,))
    raise KeyError(f"audit metric {metric_id!r}: expected events/..., pairs/... or reliance/...")


def align_keys(datas: list[MetricData]) -> list[MetricData]:
    """Every MetricData restricted to the keys all of them share, in the first one's order."""
    common = set(datas[0].keys.tolist())
    for d in datas[1:]:
        common &= set(d.keys.tolist())
    order = [k for k in datas[0].keys.tolist() if k in common]
    out = []
    for d in datas:
        where = {k: i for i, k in enumerate(d.keys.tolist())}
        idx = np.array([where[k] for k in order], dtype=np.int64)
        out.append(MetricData(d.keys[idx], tuple((x[idx], w[idx]) for x, w in d.parts), d.coefs, d.offset))
    return out

"""causalvad.eval: metrics and planner tools, under the audit, the closed loop and the pipeline.

  planning.py, detection.py, detection_accumulate.py, map_ap.py, motion.py   the metrics (pure)
  grouping.py     metrics split by command or a context key
  evaluate.py     a planner on a split -> METRICS.json; the predictions' alignment and scoring
  baselines.py    constant velocity and the ego-status MLP
  robustness.py   ego-velocity perturbation and context noise through the model's sites
  planners.py     a planner spec (run, baseline, expert) -> a Planner
  bootstrap.py    ratio-of-sums estimands and their (hierarchical) bootstrap intervals
  verdicts.py     which paper claim a comparison faces, and its verdict

Imports: engine/, data/ and the base floor.
"""

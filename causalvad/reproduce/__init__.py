"""causalvad.reproduce: the paper's pipeline on the embedded world (`causalvad reproduce`).

  pipeline.py            reproduce(): world -> VAD -> dictionary -> CausalVAD -> every table, report.md
  controls.py            the audit's stages: the oracle world and runs, the pairs, the audits
  family.py              the interventional controls, the privileged planner family, each family's bite
  ablations.py           --full's ablations and the confounder dictionaries
  cross_paradigm.py      SparseDrive with and without SCIS on the same world
  parallel_training.py   trainings side by side, each a `causalvad train` process
  closed_loop_tables.py  the closed-loop and zero-shot tables
  report.py, audit_report.py   report.md; report_summary.py  its head (smoke warning, verdicts)
  seed_stats.py          mean +- std over seeds

Imports: audit/, sim/, eval/, engine/, scis/, world/, viz/, data/ and the base floor.
"""

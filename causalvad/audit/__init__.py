"""causalvad.audit: the causal audit. Does a planner respond to causes and ignore correlates?

Read in this order:
  events.py      brake / key-frame metrics of plans against the expert (pure, per frame)
  pair_store.py  reading a folder of paired interventions into factual / intervened arrays
  responses.py   response error / ratio (causes) and spurious sensitivity (correlates), per pair
  estimate.py    every audit number as a ratio of frame sums; bootstrap and hierarchical intervals
  estimands.py   which per-frame arrays make which metric (shared by one audit and the comparison)
  reliance.py    plan displacement when a planning site's queries are swapped or zeroed, or the
                 ego velocity is zeroed; the model is reached only through ``model.sites``
  agent_use.py   does the planner attend to (and use) the true agents? attention share, removal
  mediation.py   which planning site (agents / map) carries the plan's response to an intervention
  planners.py    a trained run (its last.pt), constant-velocity, ego-mlp or the expert
  run.py         ``run_audit``: everything above on one world and one planner; AUDIT.json + .npz
  compare.py     ``compare_audits``: planners x seeds, mean +- std and paired-difference intervals
  figure.py      the audit figure (causal response error, spurious sensitivity, event score)
  commands.py    ``causalvad audit``; agent_use_command.py ``causalvad agent-use``

Imports point down: this package reads eval/, engine/, data/, model/ and world/; the CLI, the
reproduce stages of eval/ and the closed loop (sim/: its planners, `drive-compare`'s bootstrap) import it.
"""

"""causalvad.audit: the causal audit. Does a planner respond to causes and ignore correlates?

Read in this order:
  events.py      brake / key-frame metrics of plans against the expert (pure, per frame)
  responses.py   response error / ratio (causes) and spurious sensitivity (correlates), per pair
  estimands.py   which per-frame arrays make which metric (shared by one audit and the comparison)
  reliance.py    plan displacement when a planning site's queries are swapped or zeroed, or the
                 ego velocity is zeroed; the model is reached only through ``model.sites``
  agent_use.py   does the planner attend to (and use) the true agents? attention share, removal
  mediation.py   which planning site (agents / map) carries the plan's response to an intervention
  files.py       the file-only path: a planner known by its predictions files (``audit --predictions``)
  run.py         ``run_audit``: everything above on one world and one planner; AUDIT.json + .npz
  compare.py     ``compare_audits``: planners x seeds, mean +- std and paired-difference intervals
  figure.py      the audit figure (causal response error, spurious sensitivity, event score)
  agent_probe.py what the agent queries entering planning hold (ridge probes)
  format.py      the audit's results as text tables

The pairs folder is read with ``world.pairs_store``; every interval is ``eval.bootstrap``'s; the
planner comes from ``eval.planners``.

Imports: eval/, engine/, world/, viz/, data/ and the base floor.
"""

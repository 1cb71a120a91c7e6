"""causalvad.world: the Causal Driving World, a generator of driving scenes with a known causal graph.

Read top to bottom: ``config`` (knobs, presets) -> ``roads`` and ``paths`` (layouts, lanes, map
elements) -> ``latents`` (the structural causal model's draws per split, where the knobs act) ->
``scenario`` (road, route and agents placed from the latents) ->
``agents`` (IDM simulation) -> ``expert`` (the ego: kinematic bicycle, causal speed policy) ->
``collision`` / ``simulate`` (collision-free guarantee) -> ``frames`` (DrivingSamples and their
context keys) with ``raster`` and ``cameras`` (sensors) -> ``generate`` (sharded, resumable
store) and ``stats`` (the confounder statistics); ``interventions`` and ``pairs`` (paired do()
scenes for the causal audit), with ``pairs_store`` writing and reading their folder.

Imports: data/ and the base floor.
"""

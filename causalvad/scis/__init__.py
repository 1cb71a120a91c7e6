"""causalvad.scis: the sparse causal intervention scheme (confounder dictionary, PDM, IDM).

Stage 1: ``build_dictionary(model, batches, cfg, work_dir, checkpoint_hash).save(path)``
(``engine.dictionary_pipeline`` runs it from a checkpoint and a store).
Stage 2: ``attach_scis(model, ConfounderDictionary.load(path), cfg)`` then train from scratch.

Imports: model/ and the base floor. ``scis.config`` loads no torch; the names below load
the modules that define them on first use, so reading a config stays light.
"""

from causalvad.lazy import lazy_exports

_EXPORTS = {
    "attach_scis": "causalvad.scis.attach", "build_dictionary": "causalvad.scis.build",
    "ClusteringError": "causalvad.scis.cluster", "cluster": "causalvad.scis.cluster",
    "CollectionError": "causalvad.scis.collect", "collect_queries": "causalvad.scis.collect",
    "SCISConfig": "causalvad.scis.config", "ConfounderDictionary": "causalvad.scis.dictionary",
    "DictionaryError": "causalvad.scis.dictionary", "IDM": "causalvad.scis.idm", "PDM": "causalvad.scis.pdm",
}

__all__ = list(_EXPORTS)

__getattr__ = lazy_exports(__name__, _EXPORTS)

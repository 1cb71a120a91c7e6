"""causalvad.viz: BEV sample plots, report figures, training curves, embeddings (t-SNE).

Imports: data/ and the base floor.
"""

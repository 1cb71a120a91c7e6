"""causalvad: CausalVAD (de-confounding end-to-end driving by causal intervention) in plain PyTorch.

The house, floors top down; a room imports only rooms below it (tests/test_house.py checks it,
counting imports inside functions):

  cli/ > reproduce/ > audit/ > sim/ > eval/ > engine/ > world/ > scis/ > model/sparse/ > model/
  > viz/ > data/ > the base floor (config, errors, filenames, geometry, atomic, hashing, jsonfile, lazy,
  threads)

Each room's ``__init__`` says which rooms it imports.
"""

__version__ = "0.1.0"

"""The sample contract, batches, the on-disk store and the torch Dataset.

Imports: the base floor only.
"""

from causalvad.data.sample import DrivingSample
from causalvad.data.store import open_store as _open

__all__ = ["DrivingSample", "open_store"]


def open_store(path, split):
    """Open split ``split`` of the store at ``path`` as a sequence of DrivingSample."""
    return _open(path, split)

"""The SparseDrive family on VAD's sample contract, losses' building blocks, sites and engine.

  deformable_aggregation.py  keypoints of box / polyline anchors and their aggregation over the
                             raster feature map or the multi-view image features
  instance_bank.py           ego-motion compensation, top-k carry-over, the packed temporal state
  perception.py              detection and map instances refined layer by layer (no dense BEV)
  motion_planner.py          the parallel motion planner (agents + ego), its heads, the ego status
  iterative.py               SparseDrive-I's planning stages
  selection.py               hierarchical planning selection (command, then collision-aware rescoring)
  model.py                   ``SparseDrive``: the assembly, ``SparseOutputs``, ``count_parameters``
  losses.py                  ``sparse_loss`` = ``vad_loss`` + planning modes + ego status

Imports: model/ (its backbones, BEV encoders, decoders, losses, matching), data/ and the base floor.
"""

from causalvad.model.sparse.losses import sparse_loss
from causalvad.model.sparse.model import STAGES, SparseDrive, SparseOutputs, count_parameters

__all__ = ["SparseDrive", "SparseOutputs", "sparse_loss", "count_parameters", "STAGES"]

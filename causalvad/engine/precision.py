"""Mixed precision: ``amp`` is ``none`` (fp32) or ``bf16`` (``torch.autocast`` to bfloat16).

bf16 keeps fp32's exponent range, so it needs no loss scaling; autocast runs matmuls and
convolutions in bf16 and keeps reductions, norms and losses in fp32. It works on CPU (where a
bf16-capable CPU gains up to ~2x on the matmuls) and on CUDA. Used by `causalvad train`
(``train.amp``) and `causalvad profile --amp`.
"""

from __future__ import annotations

import contextlib

import torch

AMP_MODES = ("none", "bf16")


def check_amp(amp: str, name: str = "amp") -> str:
    if amp not in AMP_MODES:
        raise ValueError(f"{name} is {amp!r}; expected one of {', '.join(AMP_MODES)} (none = fp32, bf16 = bfloat16 autocast)")
    return amp


def autocast(device, amp: str):
    """The autocast context of ``amp`` on ``device`` (a nullcontext for ``none``)."""
    check_amp(amp)
    if amp == "none":
        return contextlib.nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)

"""Mixed precision: ``amp`` is ``none`` (fp32) or ``bf16`` (``torch.autocast`` to bfloat16).

bf16 keeps fp32's exponent range, so it needs no loss scaling; autocast runs matmuls and
convolutions in bf16 and keeps reductions, norms and losses in fp32. It works on CUDA and on a
CPU with native bf16 (AVX512-BF16 or AMX: up to ~2x on the matmuls); on a CPU without it the bf16
kernels fall back to slow code (an AVX2 machine: matmul 0.3 GFLOP/s against 85 in fp32, the nano
training step 6x slower), so ``autocast`` logs a warning there. Used by `causalvad train`
(``train.amp``) and `causalvad profile --amp`.
"""

from __future__ import annotations

import contextlib
import logging

import torch

log = logging.getLogger(__name__)
_warned: list[bool] = []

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
    kind = torch.device(device).type
    if kind == "cpu" and not _warned and not cpu_has_native_bf16():
        _warned.append(True)  # once per process: train enters autocast every step
        log.warning("amp=bf16 on a CPU without native bfloat16 (no AVX512-BF16 / AMX): its bf16 kernels are many times "
                    "slower than fp32 here; use amp=none on this machine")
    return torch.autocast(device_type=kind, dtype=torch.bfloat16)


def cpu_has_native_bf16() -> bool:
    """Whether oneDNN runs bfloat16 natively on this CPU (False where the check itself is missing)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False

"""Where bfloat16 autocast pays: the CPU's native bf16 support, and a ``bf16`` setting resolved against it.

On a CPU with AMX tiles or AVX512-BF16, the encoder's training step runs faster under bf16
autocast than in float32.  On one without them (AVX2 only, e.g. AMD EPYC Zen 3), the bf16
matrix products are emulated and the same step was 8.8x *slower* than float32 (7.6 vs 67.2
samples/s, ``benchmarks/encoder_throughput.py``; BUILD-NOTES "Speed: training").  So the
committed training configs say ``bf16: auto``.
"""

from __future__ import annotations

import warnings

import torch

from fliptosee.config import check_bf16


def native_bf16() -> bool:
    """Whether this CPU multiplies bf16 matrices natively (AMX tiles or AVX512-BF16)."""
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def resolve_bf16(setting: bool | str) -> bool:
    """The autocast switch a ``bf16`` setting means on this CPU.

    Args:
        setting: ``"auto"`` (bf16 exactly where :func:`native_bf16`), or True / False as given;
            True on a CPU without native bf16 warns that it is slower than float32 there.

    Raises:
        ValueError: any other value.
    """
    check_bf16(setting)
    if setting == "auto":
        return native_bf16()
    if setting and not native_bf16():
        warnings.warn(f"bf16 autocast on a CPU without native bf16 (capability "
                      f"{torch.backends.cpu.get_cpu_capability()}) is many times slower than float32 (8.8x in "
                      f"training on an AVX2 CPU, BUILD-NOTES); "
                      f"use bf16=false or bf16=auto", RuntimeWarning, stacklevel=2)
    return setting

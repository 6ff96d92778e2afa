"""The machine a network runs on: the CPU's kind, the torch device, and a ``bf16`` setting resolved against both.

On a CPU with AMX tiles or AVX512-BF16, the encoder's training step runs faster under bf16
autocast than in float32.  On one without them (AVX2 only, e.g. AMD EPYC Zen 3), the bf16
matrix products are emulated and the same step was 8.8x *slower* than float32 (7.6 vs 67.2
samples/s, ``benchmarks/encoder_throughput.py``; BUILD-NOTES "Speed: training").  So the
committed training configs say ``bf16: auto``.

A ``device`` setting (``auto``, ``cpu`` or ``cuda``; :func:`resolve_device`) says where the
encoder runs.  On CUDA, ``bf16: auto`` asks the GPU (``torch.cuda.is_bf16_supported``: native
from Ampere on) instead of the CPU's flags.
"""

from __future__ import annotations

import warnings
from typing import Any

import torch

from fliptosee.config import check_bf16, check_device


def native_bf16() -> bool:
    """Whether this CPU multiplies bf16 matrices natively (AMX tiles or AVX512-BF16)."""
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def cpu_kind() -> str:
    """This CPU's kind as ``benchmarks/README.md`` names the boxes: ``AMX``, ``AVX512-BF16`` or ``AVX2``.

    A CPU with none of these gives torch's capability name (``AVX512`` without bf16, ``DEFAULT``).
    """
    if torch.cpu._is_amx_tile_supported():
        return "AMX"
    if torch.cpu._is_avx512_bf16_supported():
        return "AVX512-BF16"
    return torch.backends.cpu.get_cpu_capability()


def device_kind(device: torch.device) -> str:
    """What ran: :func:`cpu_kind` on the CPU, ``CUDA <GPU name>`` on a GPU (the learning curves' legend)."""
    if device.type == "cuda":
        return f"CUDA {torch.cuda.get_device_name(device)}"
    return cpu_kind()


def resolve_device(setting: str, key: str = "device") -> torch.device:
    """The torch device a ``device`` setting means on this machine.

    Args:
        setting: ``"auto"`` (CUDA where ``torch.cuda.is_available()``, else the CPU), ``"cpu"``
            or ``"cuda"``.  key: the setting's name in messages (``TrainConfig.device``, ``--device``).

    Raises:
        ValueError: naming ``key``: another value, or ``cuda`` where torch sees no CUDA device.
    """
    check_device(setting, key)
    if setting == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if setting == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"{key} is cuda, but torch {torch.__version__} sees no CUDA device on this machine; "
                         f"set {key} to cpu or auto")
    return torch.device(setting)


def to_device(value: Any, device: torch.device | str) -> Any:
    """``value`` with every tensor in it moved to ``device``; dicts, lists, tuples and NamedTuples
    (:class:`~fliptosee.models.pointnet2.SAIndices`) keep their type.  A tensor already there is
    returned as it is (no copy)."""
    if isinstance(value, torch.Tensor):
        return value.to(device)
    if isinstance(value, dict):
        return {k: to_device(v, device) for k, v in value.items()}
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*(to_device(v, device) for v in value))
    if isinstance(value, (list, tuple)):
        return type(value)(to_device(v, device) for v in value)
    return value


def resolve_bf16(setting: bool | str, device: torch.device | str = "cpu") -> bool:
    """The autocast switch a ``bf16`` setting means on ``device`` of this machine.

    Args:
        setting: ``"auto"`` (bf16 exactly where native: :func:`native_bf16` on the CPU,
            ``torch.cuda.is_bf16_supported()`` on CUDA), or True / False as given; True on a
            CPU without native bf16 warns that it is slower than float32 there.

    Raises:
        ValueError: any other value.
    """
    check_bf16(setting)
    if torch.device(device).type == "cuda":
        return bool(torch.cuda.is_bf16_supported()) if setting == "auto" else setting
    if setting == "auto":
        return native_bf16()
    if setting and not native_bf16():
        warnings.warn(f"bf16 autocast on a CPU without native bf16 (capability "
                      f"{torch.backends.cpu.get_cpu_capability()}) is many times slower than float32 (8.8x in "
                      f"training on an AVX2 CPU, BUILD-NOTES); "
                      f"use bf16=false or bf16=auto", RuntimeWarning, stacklevel=2)
    return setting

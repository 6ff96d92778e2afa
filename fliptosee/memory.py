"""Keep freed memory in the process: glibc's malloc thresholds for fast CPU inference.

A batch-1 prediction allocates a few MB of short-lived activations per layer.  By
default glibc serves each block above its mmap threshold with a fresh mapping, and it
gives the top of the heap back to the kernel above its trim threshold.  Both start at
128 KiB and adapt only partly, so every call faults its activations back in: about a
thousand minor page faults per ``propose``, a third to a half of the encoder's time on
the AVX512-BF16 box here.  :func:`retain_freed_memory` raises both thresholds so that
freed blocks are reused.  ``benchmarks/predict_latency.py --glibc-defaults`` measures
the difference; BUILD-NOTES ("Speed: prediction") has the figures.

The setting is process-wide.  The heap top is given back only when more than
``trim_threshold`` of it is free, and blocks above ``mmap_threshold`` are still mapped
and unmapped as before.
"""

from __future__ import annotations

import ctypes
import platform

M_TRIM_THRESHOLD = -1   # <malloc.h>
M_MMAP_THRESHOLD = -3
INT_MAX = 2**31 - 1     # mallopt takes a C int


def retain_freed_memory(mmap_threshold: int = 32 << 20, trim_threshold: int = 64 << 20) -> bool:
    """Serve blocks below ``mmap_threshold`` bytes from the heap, and trim the top of the heap
    only when more than ``trim_threshold`` bytes of it are free.

    Returns:
        True where the C library is glibc and took both settings.  Elsewhere (macOS, musl)
        it changes nothing and returns False.
    """
    if not 0 < mmap_threshold <= trim_threshold <= INT_MAX:
        raise ValueError(f"need 0 < mmap_threshold <= trim_threshold <= {INT_MAX}, "
                         f"got {mmap_threshold}, {trim_threshold}")
    try:
        glibc = platform.libc_ver()[0] == "glibc"
    except (OSError, ValueError):   # off glibc it reads sys.executable, which may be unreadable
        glibc = False
    if not glibc:
        return False
    mallopt = ctypes.CDLL("libc.so.6").mallopt
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, mmap_threshold)) and bool(mallopt(M_TRIM_THRESHOLD, trim_threshold))

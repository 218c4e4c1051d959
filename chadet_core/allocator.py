"""Process-wide C allocator settings for CPU tensor work.

glibc hands out every block above its mmap threshold (128 kB at start, raised only as such
blocks are freed) as fresh pages from the kernel, and gives the top of its heap back whenever
more than 128 kB there is free. A forward pass at 1216x352 allocates and frees tens of
multi-megabyte activations, so without these settings every pass faults its memory in again and
the kernel zeroes each page first: on the 2-core VM that was a third of the forward's time
(`python benchmarks/allocator_speed.py`). With them, freed blocks stay in the process and are
reused; resident memory stays at the peak of the largest pass instead of falling back between
passes.
"""
from __future__ import annotations

import ctypes
import os
import platform

#: Set to `default` to leave the C allocator's settings alone.
ALLOCATOR_ENV = "CHADET_MALLOC"
#: glibc's largest allowed mmap threshold on 64-bit (`DEFAULT_MMAP_THRESHOLD_MAX`): blocks up to
#: this size come from the reusable heap; larger ones (rare here) are still mapped and unmapped.
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
#: Free memory at the top of the heap kept for reuse before any is given back to the kernel.
TRIM_THRESHOLD_BYTES = 1024 * 1024 * 1024
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3     # mallopt parameters, <malloc.h>


def keep_freed_memory() -> bool:
    """Make glibc keep freed memory for reuse (see the module docstring); call once, early.

    Returns whether the settings were applied: False off Linux/glibc (other C libraries have
    other allocators and settings) or when `CHADET_MALLOC=default`.
    """
    if os.environ.get(ALLOCATOR_ENV, "").lower() == "default":
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    # Both or neither: a fixed trim threshold alone also freezes the mmap threshold at 128 kB,
    # so every large block would be mapped afresh (the forward got 2x slower that way).
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD,
                                                                                  TRIM_THRESHOLD_BYTES))

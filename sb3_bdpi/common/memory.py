"""Keep freed memory in the process instead of returning it to the OS (glibc only).

Every BDPI training step allocates and frees a few dozen megabytes of activations (16 critics
x 256 samples x 100 hidden units is 1.6 MB per layer, and the actor sees 4,096 states). glibc
hands blocks this large back to the OS when they are freed, so the next step page-faults them
in again: on the 2-core VM of docs/benchmarks.md, 27-440 page faults per env step and ~10% of
the training time. Raising malloc's mmap and trim thresholds (``mallopt(3)``; the same thing
``MALLOC_MMAP_THRESHOLD_`` and ``MALLOC_TRIM_THRESHOLD_`` do when set before start) keeps them
for reuse. The process then holds on to its peak memory until it exits.

Set the environment variable ``SB3_BDPI_KEEP_FREED_MEMORY=0`` to leave malloc as it is.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import platform

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # from glibc's malloc.h
MMAP_THRESHOLD = 256 * 2**20  # blocks up to this size come from the heap, reusable
TRIM_THRESHOLD = 2**31 - 1  # free memory kept at the top of the heap (int: mallopt's type)

_applied: bool | None = None  # the outcome, once tried
mmap_threshold: int | None = None  # the mmap threshold set, once applied


def keep_freed_memory() -> bool:
    """Raise glibc malloc's thresholds once per process; True if they are raised.

    Does nothing (and returns False) on other C libraries, or when
    ``SB3_BDPI_KEEP_FREED_MEMORY=0``.
    """
    global _applied
    if _applied is None:
        _applied = _raise_thresholds()
    return _applied


def _raise_thresholds() -> bool:
    if os.environ.get("SB3_BDPI_KEEP_FREED_MEMORY", "1") == "0" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"))
    except OSError:
        return False
    global mmap_threshold
    # Older glibc caps the mmap threshold at 32 MiB: then take the cap
    for threshold in (MMAP_THRESHOLD, 32 * 2**20):
        if libc.mallopt(_M_MMAP_THRESHOLD, threshold) == 1:
            mmap_threshold = threshold
            return libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    return False

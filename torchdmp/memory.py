"""Keeping freed CPU memory for reuse (large batched roll-outs on the CPU).

A roll-out returns new (*batch, T, n_dims) tensors. On Linux, glibc's ``malloc`` serves
allocations above its mmap threshold (adjusted dynamically, at most 32 MiB) with fresh pages
from the kernel and gives them back on ``free``; every call then pays a page fault per 4 KiB
of output. For K = 1000 roll-outs of 300 steps in 7 dimensions (four 8.4 MB outputs) that is
about 8 000 page faults, several times longer than computing the roll-out (measured by
``scripts/bench_rollouts.py``, which reports both settings). PyTorch does not cache CPU
memory itself; its performance guide suggests an allocator that does (jemalloc, tcmalloc via
``LD_PRELOAD``). :func:`retain_freed_memory` gets the same effect from glibc in-process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

# mallopt parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3

#: allocations up to this size come from the heap, and are reused after ``free``
MMAP_THRESHOLD = 1 << 30
#: free memory at the top of the heap is given back to the OS only above this size
TRIM_THRESHOLD = (1 << 31) - 1


def retain_freed_memory() -> bool:
    """Let glibc's ``malloc`` keep freed memory for reuse instead of returning it to the OS.

    Sets ``M_MMAP_THRESHOLD`` to 1 GiB and ``M_TRIM_THRESHOLD`` to 2 GiB with ``mallopt``:
    allocations up to 1 GiB come from the heap, and up to 2 GiB of freed memory stays
    mapped, so that the next roll-out of the same size touches no new page. This is a
    process-wide setting of the C library (it affects every allocation of the process, not
    only torchdmp's) and cannot be undone; the price is that the process keeps its peak
    memory. Call it at the start of a program that rolls out large batches on the CPU.

    Returns:
        True if glibc accepted both settings, False where they do not apply (another C
        library, macOS, Windows); nothing is changed then.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    )

"""The C allocator's settings for torch on a CPU: freed buffers stay in the process for reuse.

glibc's ``malloc`` serves a large request (above ``M_MMAP_THRESHOLD``, 128 KiB at start) with
a fresh ``mmap`` and returns it to the OS when it is freed, and it gives back the free memory
at the top of its heap beyond ``M_TRIM_THRESHOLD``. Both thresholds adapt to the buffers a
program frees, so where they end up depends on what the process did before. A network
forward pass allocates and frees buffers of hundreds of KiB to a few MiB on every
operation: where the thresholds are low, each of them is mapped again and every page of it
faults in zeroed. For the shipped ELiOT weights on one thread, in ``eliot_kiss``'s worker
process, that made a pair take 36-49 ms instead of 25 (6-12 thousand page faults and 10-19 ms
of kernel time a pair, against 40 and 0.3 ms with the settings below;
``benchmarks/bench_allocator.py``), while the CLI's process, whose thresholds reading the
scans had already raised, ran the same network at 25 ms.

:func:`keep_freed_memory` fixes both thresholds at the values glibc's own adaptation may
reach (:data:`MMAP_THRESHOLD`, :data:`TRIM_THRESHOLD`), once per process: a freed buffer
of up to 32 MiB stays in the heap for the next request, and the process keeps at most
64 MiB of free heap. The settings of a user's environment stand (``MALLOC_MMAP_THRESHOLD_``,
``MALLOC_TRIM_THRESHOLD_``, ``GLIBC_TUNABLES``: then nothing is changed), and where the C
library is not glibc (macOS, Windows, musl) it does nothing. No numpy, no torch.
"""

from __future__ import annotations

import functools
import os
import platform

__all__ = ["MMAP_THRESHOLD", "TRIM_THRESHOLD", "keep_freed_memory"]

#: bytes; requests above it get their own mapping (glibc's largest adaptive value on 64-bit)
MMAP_THRESHOLD = 32 * 1024 * 1024
#: bytes; free memory at the top of the heap beyond it goes back to the OS (2x, as glibc adapts it)
TRIM_THRESHOLD = 2 * MMAP_THRESHOLD

_M_TRIM_THRESHOLD = -1  # mallopt's parameter numbers (malloc.h)
_M_MMAP_THRESHOLD = -3
_ENVIRONMENT = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")

@functools.cache
def keep_freed_memory() -> bool:
    """Set glibc's ``M_MMAP_THRESHOLD`` / ``M_TRIM_THRESHOLD`` (see the module docstring)
    once per process -> whether this process runs with them (False where the C library is
    not glibc, where the environment sets the allocator, or where ``mallopt`` refused)."""
    return _set()


def _set() -> bool:
    if any(os.environ.get(name) for name in _ENVIRONMENT):
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))

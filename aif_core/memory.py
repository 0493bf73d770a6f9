"""Freed CPU memory kept in the process for the next operator (glibc's malloc thresholds).

A plan at the thesis' sizes allocates and frees outputs of megabytes at every operator (eager) or row block
(compiled). glibc serves requests above its mmap threshold with fresh pages and returns free memory at the
top of the heap to the system once more than its trim threshold lies there; both adapt to the sizes seen,
but not enough for this pattern, so the next output is page-faulted in again, 4 KiB at a time: a
Half-Cheetah-sized eager plan faulted about a million times, and ran a third slower for it. torch's CPU
allocator is glibc's malloc; it keeps no cache of its own.

:func:`score_sequences` raises the thresholds once per process at its first CPU call
(:func:`keep_freed_memory`); ``AIF_KEEP_FREED_MEMORY=0`` in the environment turns that off. The process then
keeps up to :data:`KEEP_BYTES` of freed memory for reuse instead of returning it (its resident size stays
at its peak below that), and tensors above it are still mapped and returned as before.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os

#: Both thresholds (bytes): requests up to it come from the heap, and up to it of free heap is kept. Far
#: above a plan's largest tensors at the thesis' sizes (about 28 MB: 5 members x 3500 rows x 400 floats).
KEEP_BYTES = 256 * 2**20

# mallopt's parameter numbers, from glibc's malloc.h.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


@functools.cache
def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds to :data:`KEEP_BYTES` (once; later calls return the first
    answer). True where that was done; False where ``AIF_KEEP_FREED_MEMORY=0`` is set or the C library is
    not glibc (macOS, Windows, musl), where nothing is changed."""
    if os.environ.get("AIF_KEEP_FREED_MEMORY", "1") == "0":
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    libc = ctypes.CDLL(name)
    # gnu_get_libc_version exists in glibc alone: other C libraries' mallopt takes other parameters.
    if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return False
    return all(libc.mallopt(parameter, KEEP_BYTES) for parameter in (_M_MMAP_THRESHOLD, _M_TRIM_THRESHOLD))

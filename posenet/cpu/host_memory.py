"""Host memory: let glibc's malloc keep freed memory for reuse (for XLA:CPU training steps).

XLA:CPU allocates an executable's buffers from the C heap on every call and frees them afterwards. With
glibc's defaults, blocks above the mmap threshold (at most 32 MB) are fresh ``mmap`` mappings, and
memory freed at the top of a thread's arena is handed back to the kernel, so each call touches its
buffers' pages anew and the kernel faults and zeroes them: for a 224x224 Inception v3 step that is a
sizeable share of the step (docs/2026-12-cpu-performance.md).

:func:`keep_freed_memory` sets three ``mallopt`` options for the whole process: no mmap-backed blocks
(``M_MMAP_MAX = 0``), one arena shared by all threads (``M_ARENA_MAX = 1``; memory freed in other
arenas is handed back to the kernel whatever the trim threshold says) and a trim threshold of 2 GiB
(``M_TRIM_THRESHOLD``), so freed memory stays in the process for the next step. The cost: the process
keeps its peak heap until it exits, and all threads allocate from one arena, which can slow a process
whose input pipeline threads allocate too. It is a process-level setting, applied only when an entry
point asks for it (``config.keep_freed_host_memory``, off by default; the benchmark's
``--keep-freed-memory``, on by default); it changes no result. Outside glibc (macOS, musl) it does
nothing and says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

# mallopt parameter numbers from glibc's <malloc.h>.
M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
M_ARENA_MAX = -8
TRIM_THRESHOLD_BYTES = 2**31 - 1  # the largest value mallopt's int argument takes (2 GiB)

_SETTINGS = ((M_MMAP_MAX, 0), (M_ARENA_MAX, 1), (M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


def _glibc():
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name)
        libc.gnu_get_libc_version  # only glibc has it (and mallopt with these options)
    except (OSError, AttributeError):
        return None
    return libc


def keep_freed_memory() -> bool:
    """Apply the ``mallopt`` settings above to this process. Returns True if glibc accepted all three,
    False (with a warning) where the C library is not glibc or refused one. Idempotent."""
    libc = _glibc()
    if libc is None:
        logging.warning("keep_freed_memory: the C library is not glibc; malloc settings left unchanged")
        return False
    refused = [param for param, value in _SETTINGS if libc.mallopt(param, value) != 1]
    if refused:
        logging.warning("keep_freed_memory: glibc refused mallopt parameter(s) %s", refused)
        return False
    return True

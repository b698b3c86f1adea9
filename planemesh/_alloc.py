"""Keep large numpy temporaries on the heap while a big job runs (glibc only).

glibc serves allocations above its mmap threshold (at most 32 MB) with fresh ``mmap`` pages and
gives them back on ``free``.  On a million-vertex mesh most per-face and per-edge temporaries are
larger than that, so every one of them is page-faulted in (and zeroed by the kernel) again: on
the 1.8M-vertex scaling scene that was about 15% of refine's time, and it is what made the cost
per vertex rise with the mesh size.  Inside :func:`heap_allocation` large blocks come from the
heap instead and are reused; on leaving, the settings glibc's own adaptive rule reaches once a
large block has been freed are set (mmap threshold 32 MB, trim threshold twice that) and the
freed heap is handed back to the system with ``malloc_trim``.

Elsewhere (another libc, macOS, Windows) this does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import threading

__all__ = ["heap_allocation"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # DEFAULT_MMAP_THRESHOLD_MAX on 64-bit glibc
_MMAP_MAX_DEFAULT = 65536

_lock = threading.Lock()
_depth = 0
_libc = None


def _glibc():
    global _libc
    if _libc is None:
        _libc = False
        try:
            name = ctypes.util.find_library("c")
            lib = ctypes.CDLL(name) if name else None
            if lib is not None and hasattr(lib, "mallopt") and hasattr(lib, "malloc_trim"):
                lib.gnu_get_libc_version  # noqa: B018  (glibc only: raises AttributeError elsewhere)
                _libc = lib
        except (OSError, AttributeError):
            _libc = False
    return _libc or None


@contextlib.contextmanager
def heap_allocation():
    """Context in which large allocations are served from the (reused) heap; nests."""
    global _depth
    lib = _glibc()
    if lib is None:
        yield
        return
    with _lock:
        if _depth == 0:
            lib.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
            lib.mallopt(_M_MMAP_MAX, 0)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                lib.mallopt(_M_MMAP_MAX, _MMAP_MAX_DEFAULT)
                lib.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX)
                lib.mallopt(_M_TRIM_THRESHOLD, 2 * _MMAP_THRESHOLD_MAX)
                lib.malloc_trim(0)

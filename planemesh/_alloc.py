"""Process settings while a big numpy job runs: large temporaries on the heap (glibc only), one BLAS thread.

glibc serves allocations above its mmap threshold (at most 32 MB) with fresh ``mmap`` pages and
gives them back on ``free``.  On a million-vertex mesh most per-face and per-edge temporaries are
larger than that, so every one of them is page-faulted in (and zeroed by the kernel) again, which makes the
cost per vertex rise with the mesh size.  Inside :func:`big_job` large blocks come from the
heap instead and are reused; on leaving, the settings glibc's own adaptive rule reaches once a
large block has been freed are set (mmap threshold 32 MB, trim threshold twice that) and the
freed heap is handed back to the system with ``malloc_trim``.

numpy also asks the kernel for transparent huge pages on its large arrays (``madvise``).  Where the
kernel's THP defrag setting is ``madvise`` (a common default), each such first touch may stall on
direct memory compaction.  Since the heap is reused, huge pages save little here, so numpy's hint is
switched off inside the context and put back after (BENCHMARKS.md, *Scaling*).

Elsewhere (another libc, macOS, Windows) the allocator part does nothing.

BLAS runs on one thread inside the context (threadpoolctl, where it is installed).  The jobs' matrix
products are (N, 3) by (3,) or (3, 3): too small for threads to pay, but OpenBLAS's idle threads spin
after each call, on the cores the forked workers need.  Forked workers inherit the setting.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading

__all__ = ["big_job"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # DEFAULT_MMAP_THRESHOLD_MAX on 64-bit glibc
_MMAP_MAX_DEFAULT = 65536

_lock = threading.Lock()
_depth = 0
_libc = None
_hugepage_before = None
_blas_limit = None


def _set_numpy_hugepage(enabled: bool):
    """numpy's huge-page hint (private API, hence guarded); returns the previous state or None."""
    try:
        from numpy._core import multiarray
    except ImportError:  # numpy < 2
        from numpy.core import multiarray
    setter = getattr(multiarray, "_set_madvise_hugepage", None)
    return None if setter is None else bool(setter(enabled))


def _glibc():
    global _libc
    if _libc is None:
        _libc = False
        try:
            # the symbols already loaded into this process (libc among them), not
            # ctypes.util.find_library, which forks ldconfig: from a process holding a big mesh
            # that costs time, and the child's resident size is counted as this process's
            lib = ctypes.CDLL(None)
            if hasattr(lib, "mallopt") and hasattr(lib, "malloc_trim"):
                lib.gnu_get_libc_version  # noqa: B018  (glibc only: raises AttributeError elsewhere)
                _libc = lib
        except (OSError, AttributeError, TypeError):
            _libc = False
    return _libc or None


def _one_blas_thread():
    """threadpoolctl's limit of the loaded BLAS libraries to one thread (to be restored), or None."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return None
    return threadpool_limits(limits=1, user_api="blas")


@contextlib.contextmanager
def big_job():
    """Context in which large allocations are served from the (reused) heap and BLAS runs on one
    thread; nests."""
    global _depth, _hugepage_before, _blas_limit
    lib = _glibc()
    with _lock:
        if _depth == 0:
            _hugepage_before = _set_numpy_hugepage(False)
            _blas_limit = _one_blas_thread()
            if lib is not None:
                lib.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
                lib.mallopt(_M_MMAP_MAX, 0)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                if _blas_limit is not None:
                    _blas_limit.restore_original_limits()
                    _blas_limit = None
                if _hugepage_before is not None:
                    _set_numpy_hugepage(_hugepage_before)
                if lib is not None:
                    lib.mallopt(_M_MMAP_MAX, _MMAP_MAX_DEFAULT)
                    lib.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX)
                    lib.mallopt(_M_TRIM_THRESHOLD, 2 * _MMAP_THRESHOLD_MAX)
                    lib.malloc_trim(0)

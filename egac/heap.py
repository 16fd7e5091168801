"""The ``retain_heap`` setting: glibc's malloc told to keep freed memory for reuse.

Each compiled update allocates its intermediate tensors afresh (torch's CPU allocator is
``malloc``), and a population's are large: at K = 16 the bf16 Eg-ac update's buffers are a
few MiB each (a stacked 512 × 256 weight cast to bf16 is 4 MiB). glibc serves blocks that
large with ``mmap`` or gives the top of its heap back to the kernel when they are freed
(its thresholds adapt, but only up to a point), so the next update touches fresh pages: a
page fault and a zeroed 4 KiB page each. Measured on the Zen 4 (benchmarks/RESULTS.md,
"Page faults"): ~4 700 faults per bf16 Eg-ac update at K = 16, ~8 300 in fp32, ~23 000
at K = 64, where a solo update takes none. The kernels that first wrote those buffers ran
up to five times slower than the same kernels on warm pages.

With it, ``mallopt`` keeps every block below 32 MiB (glibc's largest ``mmap`` threshold)
on the heap and trims the heap's top only past 2 GiB free (in effect never while a run
trains), so an update's buffers reuse the pages the last one freed: no faults once the
heap has grown to an update's working size (the first few updates). Only where memory
comes from changes, never a value: runs are the same bit for bit (RESULTS.md). At the end
of each run :func:`release` hands the free memory back to the kernel (``malloc_trim``), so a
notebook does not keep a population's peak.

The setting is the process's and stays for its life: glibc's thresholds stop adapting once
they are set, and there is no call to make them adapt again (a notebook that trains, then
does other work, keeps freed blocks for reuse instead of returning each to the kernel). It
is a no-op for CUDA memory, which torch's caching allocator already keeps.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from egac.checks import ConfigError

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameters (malloc.h)."""
MMAP_THRESHOLD = 32 << 20
"""Blocks up to this size come from the heap: glibc's largest ``mmap`` threshold
(``DEFAULT_MMAP_THRESHOLD_MAX`` on 64-bit; ``mallopt`` refuses more)."""
TRIM_THRESHOLD = 2**31 - 1
"""The heap's top is trimmed only past 2 GiB free (INT_MAX: ``mallopt`` takes an int), so
in effect never while a run trains; :func:`release` trims at the end."""

NOT_GLIBC = ("retain_heap=true: this process's C library is not glibc (no mallopt); "
             "set retain_heap=null or false")
_lock = threading.Lock()
_retained = False


def _glibc() -> ctypes.CDLL | None:
    """This process's C library where it is glibc (it has ``mallopt`` and
    ``malloc_trim``), else None (macOS, Windows, musl)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    if not all(hasattr(libc, f) for f in ("gnu_get_libc_version", "mallopt", "malloc_trim")):
        return None
    return libc


def retained() -> bool:
    """Whether :func:`retain` has been applied in this process."""
    return _retained


def retain() -> None:
    """Keep freed blocks below :data:`MMAP_THRESHOLD` on the heap and stop trimming it,
    for the rest of the process (module doc). Raises :class:`ConfigError` naming
    ``retain_heap`` where the C library is not glibc or refuses."""
    global _retained
    with _lock:
        if _retained:
            return
        libc = _glibc()
        if libc is None:
            raise ConfigError(NOT_GLIBC)
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.mallopt.restype = ctypes.c_int
        if not (libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)
                and libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)):
            raise ConfigError("retain_heap=true: glibc's mallopt refused the thresholds; "
                              "set retain_heap=false")
        _retained = True
    log.debug("retain_heap: blocks below %d MiB stay on the heap", MMAP_THRESHOLD >> 20)


def release() -> None:
    """Hand the heap's free memory back to the kernel (``malloc_trim(0)``), where
    :func:`retain` is on; the end of a run calls it."""
    if not _retained:
        return
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
        libc.malloc_trim(0)


def check_retain_heap(setting: bool | None) -> None:
    """Refuse ``retain_heap=true`` where it cannot be set (not glibc), before a run does
    any work."""
    if setting and _glibc() is None:
        raise ConfigError(NOT_GLIBC)


def apply_retain_heap(setting: bool | None) -> bool:
    """The config's ``retain_heap``: ``True`` as :func:`retain` sets it (errors
    included); ``None`` (the default): on where the C library is glibc, else left off
    (a debug message; nothing is slower than it was); ``False``: not applied (a process
    where an earlier run applied it keeps it, module doc). Returns whether it is on."""
    if setting is False:
        if _retained:
            log.warning("retain_heap=false: an earlier run in this process already set it; "
                        "it stays for the process's life (egac/heap.py)")
        return _retained
    try:
        retain()
    except ConfigError as e:
        if setting:
            raise
        log.debug("retain_heap=null: left off (%s)", e)
    return _retained


@contextmanager
def retain_heap_scope(setting: bool | None) -> Iterator[bool]:
    """Within: ``retain_heap`` as :func:`apply_retain_heap` sets it (yields whether it is
    on). After: the heap's free memory handed back to the kernel (:func:`release`)."""
    try:
        yield apply_retain_heap(setting)
    finally:
        release()

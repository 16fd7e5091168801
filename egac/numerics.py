"""Flush-to-zero: the ``flush_denormal`` setting, on every thread torch computes in.

x86 float units take a slow path (tens to hundreds of cycles) for each subnormal operand
(|x| < 1.2e-38 in fp32). Values that small build up while a run trains: where a weight's
gradients are (nearly) zero, Adam's moments of them decay through the subnormal range. A
real 8-member population update slowed from 8.1 to 11.8 ms per member over its first
2 600 steps, and held at 6.7-8.3 ms with flush-to-zero; a 16-run Eg-ac sweep through
joblib ran 1.5x faster with it (benchmarks/RESULTS.md, "subnormal floats").

The CPU's FTZ and DAZ modes make subnormal results and operands 0. That changes numbers
only where a subnormal appears: in those 16 runs (N = 20 000) only optimiser moments below
1.2e-37 changed, never a weight, and every episode return was the same bit for bit, as
were the recorded reference runs (tests/test_reference.py, tests/test_guided.py). So it
is on by default where the CPU and process allow (``flush_denormal=null``,
:func:`apply_flush_denormal`); ``true`` insists, ``false`` turns it off. The mode is the
process's, so a run sets it only while it trains (:func:`flush_denormal_scope`) and
leaves it as it found it: subnormals are then back for whatever the process computes
next (a notebook's numpy, a test's hypothesis, which refuses to run without them).

The mode is a per-thread CPU register. :func:`torch.set_flush_denormal` sets it on the
calling thread only, and threads copy it from the thread that starts them. torch's
intra-op threads (OpenMP: the ATen ops', MKL's and the compiled kernels' own) may have
started already, in a notebook or a reused joblib worker, so :func:`set_flush_denormal`
also sets it inside one OpenMP parallel region, on each of them, and then checks it on all
of them with a subnormal probe. On CUDA it changes only host-side arithmetic.
"""

from __future__ import annotations

import ctypes
import logging
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

from egac.checks import ConfigError

log = logging.getLogger(__name__)

_GRAIN = 1 << 16
"""Elements per thread in the probe: above ATen's parallel grain (32 768), so every
intra-op thread gets a share of it."""
_OPENMP_NAMES = ("libgomp", "libiomp5", "libomp")
_lock = threading.Lock()


def flushing(threads: int | None = None) -> list[bool]:
    """Whether each of torch's ``threads`` intra-op threads (default: all of them now)
    flushes subnormal operands to zero: ``x * 1`` of the smallest subnormal, split across
    them by ATen's ``parallel_for`` (row i on thread i). The probe is built and read as
    integer bits: a float conversion or comparison on a flushing thread would see 0."""
    n = threads or torch.get_num_threads()
    probe = torch.ones((n, _GRAIN), dtype=torch.int32).view(torch.float32).mul_(1.0)
    return (probe.view(torch.int32) == 0).all(dim=1).tolist()


def _openmp_runtimes() -> list[ctypes.CDLL]:
    """The OpenMP runtimes this process has loaded (torch's, and any other library's, such
    as numpy's MKL), each once."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:  # not Linux
        return []
    paths = dict.fromkeys(line.split()[-1] for line in maps.splitlines() if "/" in line)
    libs = []
    for path in paths:
        if any(Path(path).name.startswith(n) for n in _OPENMP_NAMES):
            lib = ctypes.CDLL(path)  # the loaded one: dlopen returns its handle
            if hasattr(lib, "GOMP_parallel"):  # libiomp5 and libomp have it too
                libs.append(lib)
    return libs


def _set_on_pools(enabled: bool, threads: int) -> None:
    """Set the mode on each thread of the calling thread's OpenMP team of ``threads``, in
    every OpenMP runtime loaded: the team that ATen's, MKL's and compiled kernels' parallel
    regions run on is one of them."""
    for lib in _openmp_runtimes():
        body = ctypes.CFUNCTYPE(None, ctypes.c_void_p)(
            lambda _: torch.set_flush_denormal(enabled))  # each thread takes the GIL in turn
        lib.GOMP_parallel.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint,
                                      ctypes.c_uint]
        lib.GOMP_parallel.restype = None
        lib.GOMP_parallel(ctypes.cast(body, ctypes.c_void_p), None, threads, 0)


def set_flush_denormal(enabled: bool) -> None:
    """Turn flush-to-zero (FTZ + DAZ) on or off for this thread and all of torch's intra-op
    threads, and check that every one of them took it.

    Raises :class:`ConfigError` naming ``flush_denormal`` where this CPU has no such mode
    (``torch.set_flush_denormal`` refuses) or where some intra-op thread could not be
    reached (no OpenMP runtime found): ``threads=1`` computes on the calling thread only.
    """
    with _lock:
        if not torch.set_flush_denormal(enabled) and enabled:
            raise ConfigError("flush_denormal: this CPU has no flush-to-zero mode "
                              "(torch.set_flush_denormal refused); set flush_denormal=false")
        threads = torch.get_num_threads()
        if threads > 1:
            _set_on_pools(enabled, threads)
        state = flushing(threads)
        if any(s != enabled for s in state):
            missed = [i for i, s in enumerate(state) if s != enabled]
            raise ConfigError(
                f"flush_denormal={str(enabled).lower()}: intra-op threads {missed} of "
                f"{threads} did not take it (no OpenMP runtime to set it through was found);"
                " set threads=1, or flush_denormal to what this process started with")
    log.debug("flush_denormal=%s on %d thread(s)", enabled, threads)


def apply_flush_denormal(setting: bool | None) -> bool:
    """The config's ``flush_denormal``: ``True`` / ``False`` as :func:`set_flush_denormal`
    sets them (errors included); ``None`` (the default): on where this CPU has the mode and
    every intra-op thread can be reached, else off, with a warning saying why. Returns
    whether it is on."""
    if setting is not None:
        set_flush_denormal(setting)
        return setting
    try:
        set_flush_denormal(True)
        return True
    except ConfigError as e:
        set_flush_denormal(False)
        log.warning("flush_denormal=null: left off (%s)", str(e).split(": ", 1)[1])
        return False


def check_flush_denormal(setting: bool | None) -> None:
    """Refuse ``flush_denormal=true`` where it cannot be set (:func:`set_flush_denormal`'s
    errors), before a run does any work; leaves the mode as it was."""
    if setting:
        with flush_denormal_scope(True):
            pass


@contextmanager
def flush_denormal_scope(setting: bool | None) -> Iterator[bool]:
    """Within: the mode ``setting`` asks for (:func:`apply_flush_denormal`; yields whether
    it is on). After: the mode this thread had before, on it and torch's intra-op threads,
    so code after a run (a notebook's numpy, a test's hypothesis) computes as it would
    have."""
    before = flushing()[0]
    try:
        yield apply_flush_denormal(setting)
    finally:  # also where setting it failed half-way (the calling thread set, a pool not)
        if any(s != before for s in flushing()):
            set_flush_denormal(before)

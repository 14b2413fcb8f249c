"""Parallel regions only where they pay: numba kernels with a serial twin for small inputs.

Each parallel region starts the OpenMP threads and ends at a barrier where they wait for each other.
On a quiet machine that costs tens of microseconds; on a busy one (camera drivers, a viewer, the
middleware's threads beside the node) a thread preempted by another process holds up the barrier
for a scheduler time slice, milliseconds. The photo methods carve in rounds, most of which test or
re-cast a few dozen voxels: those run on the calling thread (still without the GIL).
"""
from __future__ import annotations

import contextlib
import types

import numba as nb

SMALL = 64  # items (voxels) below which a kernel with a serial twin runs on the calling thread
# Bytes below which a scan (a pass over a flag or occupancy array doing little a byte) runs serial:
# with the threads waiting passively (package __init__), each parallel region pays the wake-up of
# the sleeping thread, about 75 us here, while one thread reads 2 MB in about 200 us and two threads
# share the memory bus; measured on 128^3 (2 MB) frame sets, the serial twins of the scans were
# 1.4-2.2x faster (README, speed). Beyond it the parallel kernel runs.
SCAN_SMALL = 1 << 23


def serial_twin(kernel):
    """`kernel` (a parallel numba dispatcher) compiled again without `parallel` (prange runs as range):
    the same code, so the same results, and cached apart from it (its own qualified name)."""
    f = kernel.py_func
    g = types.FunctionType(f.__code__, f.__globals__, f.__name__ + "_serial", f.__defaults__, f.__closure__)
    g.__qualname__, g.__module__, g.__doc__ = f.__qualname__ + "_serial", f.__module__, f.__doc__
    options = {k: v for k, v in kernel.targetoptions.items() if k not in ("parallel", "nopython")}
    return nb.njit(cache=True, **options)(g)


def pick(kernel, twin, n: int):
    """The kernel to run on `n` items: its serial twin below SMALL."""
    return twin if n < _small else kernel


def pick_scan(kernel, twin, nbytes: int):
    """The scan kernel to run over `nbytes` bytes: its serial twin below SCAN_SMALL."""
    return twin if nbytes < _scan_small else kernel


_small = SMALL
_scan_small = SCAN_SMALL


@contextlib.contextmanager
def parallel_always():
    """Within it every kernel runs parallel, whatever its input: for warm-ups on tiny inputs, which
    must compile (or load) the parallel kernels as well as their twins."""
    global _small, _scan_small
    (_small, _scan_small), before = (0, 0), (_small, _scan_small)
    try:
        yield
    finally:
        _small, _scan_small = before

"""Images as the kernels take them.

Images from messages are read-only (zero-copy views of the received bytes) and images from files are
writable; numba compiles a kernel once per kind of argument, so every image is handed over as a
read-only view: one signature, the one the warm-up compiles (a cold cache would otherwise compile a
second one in the middle of the first live frame set).
"""
from __future__ import annotations

import numpy as np


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only view of `a` (no copy)."""
    v = a.view()
    v.flags.writeable = False
    return v


TUPLE_STEP = 8  # camera tuples are padded to a multiple of this many entries
PAD_RGB = readonly(np.zeros((1, 1, 3), np.uint8))


def camera_tuple(arrays: list, pad: np.ndarray = PAD_RGB) -> tuple:
    """The arrays as they are, as a tuple the kernels index by camera (no stack copied per set). A
    tuple's type includes its length, and numba compiles a kernel per type: padded with `pad` to a
    multiple of TUPLE_STEP (entries past the cameras are never read), a camera dropping out of an
    8-camera rig does not compile a new kernel in the middle of a live stream."""
    return tuple(list(arrays) + [pad] * (-len(arrays) % TUPLE_STEP))

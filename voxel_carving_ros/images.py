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

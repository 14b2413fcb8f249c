"""A one-line progress bar on stderr (drawn only on a terminal, so logs stay clean), and a notice for
a wait that turns out long (numba compiling the kernels on a first run).

Hand-written rather than a dependency: it is a dozen lines and our install list stays the agreed one.
"""
from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

COMPILE_NOTICE_S = 3.0  # a warm-up longer than this is numba compiling: say so while it runs
COMPILE_NOTICE = ("compiling the numba kernels (the first run after an install or an upgrade; about 30 s for the "
                  "visual hull, a few minutes with the photo methods; cached for the runs after)")


@contextmanager
def notice_if_slow(after_s: float, say) -> Iterator[None]:
    """Call say() once, from a timer thread, if the block is still running after `after_s` seconds."""
    timer = threading.Timer(after_s, say)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


class Progress:
    def __init__(self, total: int, label: str, stream=None):
        self.total, self.label, self.stream = total, label, stream or sys.stderr
        self.enabled = total > 1 and getattr(self.stream, "isatty", lambda: False)()
        self.t0 = time.perf_counter()

    def update(self, done: int, note: str = "") -> None:
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / max(self.total, 1))
        rate = done / max(time.perf_counter() - self.t0, 1e-9)
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} "
                          f"{rate:.1f}/s {note}\033[K")
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()

"""A one-line progress bar on stderr (drawn only on a terminal, so logs stay clean).

Hand-written rather than a dependency: it is a dozen lines and our install list stays the agreed one.
"""
from __future__ import annotations

import sys
import time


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

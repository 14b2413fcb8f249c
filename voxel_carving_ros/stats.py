"""Running statistics for diagnostics: rates over a time window, medians and tails of durations."""
from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np


class RateMeter:
    """Events per second over the last `window` seconds."""

    def __init__(self, window: float = 2.0, clock=time.monotonic):
        self.window, self.clock = window, clock
        self._t = deque()
        self.count = 0
        self._lock = threading.Lock()  # ticked by the worker, read by the diagnostics timer

    def tick(self) -> None:
        with self._lock:
            now = self.clock()
            self._t.append(now)
            self._last = now
            self.count += 1
            self._trim(now)

    def rate(self) -> float:
        """Ticks per second: the intervals in the window over the time from its first tick to now (not to
        the last tick), so that a source that stopped falls towards 0 instead of holding its rate until
        its ticks leave the window; a steady one reads at most one interval in (ticks - 1) low."""
        with self._lock:
            now = self.clock()
            self._trim(now)
            if len(self._t) < 2:
                return 0.0
            return (len(self._t) - 1) / max(now - self._t[0], 1e-9)

    def since_last(self) -> float:
        """Seconds since the last event (inf: none yet)."""
        with self._lock:
            return self.clock() - self._last if self.count else float("inf")

    def recent(self) -> int:
        """Events in the last `window` seconds."""
        with self._lock:
            self._trim(self.clock())
            return len(self._t)

    def _trim(self, now: float) -> None:
        while self._t and now - self._t[0] > self.window:
            self._t.popleft()


class Samples:
    """The last `n` values of a quantity: median, max, percentiles. Thread-safe appends."""

    def __init__(self, n: int = 300):
        self._v = deque(maxlen=n)
        self._lock = threading.Lock()

    def add(self, value: float) -> None:
        with self._lock:
            self._v.append(float(value))

    def clear(self) -> None:
        with self._lock:
            self._v.clear()

    def summary(self) -> dict:
        with self._lock:
            v = np.array(self._v)
        if not len(v):
            return {"n": 0, "median": float("nan"), "p99": float("nan"), "max": float("nan")}
        return {"n": len(v), "median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
                "max": float(v.max())}

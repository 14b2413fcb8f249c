"""Approximate-time synchroniser: one message per channel, stamps within `slop`, in time order.

Written for this package (message_filters is not on pip, and its Python ApproximateTimeSynchronizer
emits sets out of order, keeps stale messages and drops silently). The rules:
- each channel has a queue sorted by stamp, bounded by `queue_size`; overflow drops the oldest;
- when every live channel has a message, the heads (oldest of each) form a set if their stamps lie
  within `slop`; otherwise the oldest head can never be matched (the latest head's channel has
  nothing earlier) and is dropped;
- every message is used at most once, and sets come out with strictly increasing stamps: a message
  no later than its channel's last one, or no later than the last set, is stale and dropped;
- unless it is more than `jump_back` seconds older than the last set: then time went back (a bag
  looped, a replay restarted, a simulation reset), the queues are cleared and matching starts over
  from it (counted in `jumps`; the node logs it);
- a channel silent for `timeout` seconds while others publish is dead (all silent = paused): with degraded 'continue' sets are formed from the
  other channels (the set lists what is missing), with 'wait' nothing is emitted until it returns.
Every drop is counted per channel and cause. Pure Python, no ROS: the node and the tests feed it.
Choose slop below half the frame period so that a camera's consecutive frames never compete.
"""
from __future__ import annotations

import bisect
import time
from collections import Counter
from dataclasses import dataclass, field

DROP_CAUSES = ("overflow", "unmatched", "stale", "missing")


@dataclass
class FrameSet:
    stamp_ns: int                     # the earliest stamp in the set
    items: dict                       # channel -> payload
    stamps: dict                      # channel -> stamp_ns
    missing: tuple = ()               # channels that were dead when the set was formed

    @property
    def span_ns(self) -> int:
        return max(self.stamps.values()) - min(self.stamps.values())


@dataclass
class ChannelStats:
    received: int = 0
    used: int = 0
    drops: Counter = field(default_factory=Counter)  # cause -> count


class ApproxTimeSync:
    def __init__(self, channels, slop: float, queue_size: int = 10, timeout: float = 1.0,
                 degraded: str = "continue", clock=time.monotonic, jump_back: float = 1.0):
        if not channels:
            raise ValueError("sync: needs at least one channel")
        if len(set(channels)) != len(channels):
            raise ValueError(f"sync: duplicate channels in {list(channels)}")
        if slop < 0:
            raise ValueError(f"sync_slop: must be >= 0 seconds, got {slop}")
        if queue_size < 1:
            raise ValueError(f"queue_size: must be >= 1, got {queue_size}")
        if degraded not in ("continue", "wait"):
            raise ValueError(f"degraded_mode: expected continue or wait, got {degraded!r}")
        self.channels = list(channels)
        self.slop_ns = int(round(slop * 1e9))
        self.queue_size = int(queue_size)
        self.timeout = float(timeout)
        self.degraded = degraded
        self.clock = clock
        self.jump_back_ns = int(round(jump_back * 1e9))
        self.jumps = 0
        self.reset()

    def reset(self) -> None:
        """Forget queued messages and timing state (statistics are kept)."""
        now = self.clock()
        self._stamps = {c: [] for c in self.channels}    # sorted stamps per channel
        self._payloads = {c: [] for c in self.channels}  # parallel to _stamps
        self._last_arrival = {c: now for c in self.channels}
        self._stream_start = now
        self._last_popped = {c: -1 for c in self.channels}
        self._last_set = -1
        if not hasattr(self, "stats"):
            self.stats = {c: ChannelStats() for c in self.channels}
            self.sets_emitted = 0

    # --- input -----------------------------------------------------------------------------
    def add(self, channel, stamp_ns: int, payload) -> list[FrameSet]:
        """Queue one message; return the sets it completes (oldest first)."""
        if channel not in self._stamps:
            raise KeyError(f"sync: unknown channel {channel!r}")
        st = self.stats[channel]
        st.received += 1
        now = self.clock()
        if now - max(self._last_arrival.values()) > self.timeout:
            # the whole stream was silent (paused, replay restarted): give every camera a fresh
            # timeout, so the first camera back does not form sets alone
            self._stream_start = now
        self._last_arrival[channel] = now
        if self._last_set >= 0 and stamp_ns < self._last_set - self.jump_back_ns:
            self.reset()  # time went back: start over from this message (statistics kept)
            self._last_arrival[channel] = now
            self.jumps += 1
        stamps = self._stamps[channel]
        if stamp_ns <= self._last_popped[channel] or stamp_ns <= self._last_set or stamp_ns in stamps:
            st.drops["stale"] += 1
            return self._match()
        i = bisect.bisect_right(stamps, stamp_ns)
        stamps.insert(i, stamp_ns)
        self._payloads[channel].insert(i, payload)
        if len(stamps) > self.queue_size:
            self._pop(channel)
            st.drops["overflow"] += 1
        return self._match()

    def poll(self) -> list[FrameSet]:
        """Call periodically: applies camera timeouts, returns sets that became possible."""
        return self._match()

    # --- state -----------------------------------------------------------------------------
    def dead(self) -> list:
        """Channels silent for longer than the timeout while another channel is not. When every
        channel is silent the stream is paused, not dead: nothing is flushed or formed."""
        now = self.clock()
        if all(now - t > self.timeout for t in self._last_arrival.values()):
            return []
        return [c for c in self.channels if now - max(self._last_arrival[c], self._stream_start) > self.timeout]

    def queued(self, channel) -> int:
        return len(self._stamps[channel])

    def _pop(self, channel):
        stamp = self._stamps[channel].pop(0)
        payload = self._payloads[channel].pop(0)
        self._last_popped[channel] = max(self._last_popped[channel], stamp)
        return stamp, payload

    def _match(self) -> list[FrameSet]:
        out = []
        dead = set(self.dead())
        if dead and self.degraded == "wait":
            return out
        live = [c for c in self.channels if c not in dead]
        for c in dead:  # what a dead channel still holds can only be older than what comes next
            while self._stamps[c]:
                self._pop(c)
                self.stats[c].drops["unmatched"] += 1
        if not live:
            return out
        while all(self._stamps[c] for c in live):
            heads = {c: self._stamps[c][0] for c in live}
            oldest = min(heads, key=heads.get)
            if max(heads.values()) - heads[oldest] > self.slop_ns:
                self._pop(oldest)
                self.stats[oldest].drops["unmatched"] += 1
                continue
            items, stamps = {}, {}
            for c in live:
                stamps[c], items[c] = self._pop(c)
                self.stats[c].used += 1
            for c in dead:
                self.stats[c].drops["missing"] += 1
            fs = FrameSet(min(stamps.values()), items, stamps, tuple(c for c in self.channels if c in dead))
            self._last_set = fs.stamp_ns
            self.sets_emitted += 1
            out.append(fs)
        return out

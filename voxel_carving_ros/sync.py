"""Approximate-time synchroniser: one message per channel, stamps within `slop`, in time order.

Written for this package (message_filters is not on pip, and its Python ApproximateTimeSynchronizer
emits sets out of order, keeps stale messages and drops silently). The rules:
- each channel has a queue sorted by stamp, bounded by `queue_size`; overflow drops the oldest;
- matching (the pivot rule of message_filters' C++ ApproximateTime policy): the pivot is the latest
  of the live channels' oldest messages. Any set holds a message of the pivot's channel, none of which
  is earlier than the pivot, so another channel's message more than `slop` before the pivot can never
  be matched and is dropped. The set formed is the one of minimum spread (latest - earliest stamp)
  among those holding the pivot: given its earliest stamp m, taking from every channel its first
  message at or after m gives the smallest latest stamp, so trying every queued stamp in
  [pivot - slop, pivot] as m finds the minimum (ties: the earliest m);
- it is emitted once later messages cannot make it smaller: each other channel has a message at or
  after the pivot (a later one could only replace it by a later stamp), or the next message it can
  send, at least half a frame period after its newest (tolerates stamp jitter up to a quarter
  period), would already spread the set wider. This assumes each camera's messages arrive in stamp
  order; until a channel's period is known that means waiting for its next message. A pending set is
  also emitted when a channel goes dead, the stream pauses (poll) or on flush() (end of a bag);
- every message is used at most once, and sets come out with strictly increasing stamps: a message
  no later than its channel's last one, or no later than the last set, is stale and dropped; the
  messages of a channel older than the one it gives a set can no longer be used and are dropped;
- unless it is more than `jump_back` seconds older than the last set, or every live channel (two or
  more) went back, each with a message below its own last stamp and no later than the last set, and
  the next one no later than the last set either (a bag shorter than `jump_back` looped; the first
  two messages of each but the last are lost; one late message from each camera in a burst is no
  restart): then time
  went back (a bag looped, a replay restarted, a simulation reset), the queues are cleared and
  matching starts over from it (counted in `jumps`; the node logs it);
- a channel silent for `timeout` seconds while others publish is dead (all silent = paused): with
  degraded 'continue' sets are formed from the other channels (the set lists what is missing), with
  'wait' nothing is emitted until it returns.
Every drop is counted per channel and cause. Pure Python, no ROS: the node and the tests feed it.
slop 0 = auto: a quarter of the smallest frame period (each channel's median stamp difference over
its last RATE_WINDOW messages), FALLBACK_SLOP_S until a period is known. A quarter, not just under a
half: two frames of one camera (at least period - 2 x jitter apart) are then never both within slop
of another camera's frame while jitter stays under a quarter period, and no set spans more than a
quarter of a frame's motion.
"""
from __future__ import annotations

import bisect
import math
import time
from collections import Counter, deque
from dataclasses import dataclass, field

from .errors import InputError

DROP_CAUSES = ("overflow", "unmatched", "stale", "missing")
AUTO_FRACTION = 0.25     # auto slop = this x the smallest frame period (why: module docstring)
FALLBACK_SLOP_S = 0.010  # auto slop until a period is known (the old default: fine below 50 Hz)
RATE_WINDOW = 16         # stamp differences per channel for its period (median: robust to a lost frame)
RATE_MIN = 3             # differences needed before a channel's period counts as known
OFF_CLOCK_WINDOW = 32    # latest too-old drops off_clock() reads
OFF_CLOCK_SHARE = 0.8    # of which one camera must be in this share (as the pivot or the one dropped)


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
            raise InputError("sync: needs at least one channel")
        if len(set(channels)) != len(channels):
            raise InputError(f"sync: duplicate channels in {list(channels)}")
        if not (math.isfinite(slop) and slop >= 0):  # nan passes `slop < 0`, and int(nan) is a traceback
            raise InputError(f"sync_slop: must be a finite number >= 0 seconds (0 = auto), got {slop}")
        if queue_size < 1:
            raise InputError(f"queue_size: must be >= 1, got {queue_size}")
        if degraded not in ("continue", "wait"):
            raise InputError(f"degraded_mode: expected continue or wait, got {degraded!r}")
        self.channels = list(channels)
        self.slop_ns = int(round(slop * 1e9))  # 0: auto, see slop_in_use_s
        self.queue_size = int(queue_size)
        self.timeout = float(timeout)
        self.degraded = degraded
        self.clock = clock
        self.jump_back_ns = int(round(jump_back * 1e9))
        self.jumps = 0
        self.jump_reason = ""  # why the synchroniser last restarted (time went back)
        self.reset()

    def _discard(self, cause: str) -> None:
        """Drop every queued message, counted as `cause`."""
        for c, stamps in self._stamps.items():
            if stamps:
                self.stats[c].drops[cause] += len(stamps)
                stamps.clear()
                self._payloads[c].clear()

    def reset(self, cause: str = "reset") -> None:
        """Forget queued messages and timing state, frame periods included (statistics are kept): the
        queued messages count as drops of `cause`, so that received = used + drops + queued holds."""
        if hasattr(self, "stats"):
            self._discard(cause)
        now = self.clock()
        self._stamps = {c: [] for c in self.channels}    # sorted stamps per channel
        self._payloads = {c: [] for c in self.channels}  # parallel to _stamps
        self._last_arrival = {c: now for c in self.channels}
        self._stream_start = now
        self._last_popped = {c: -1 for c in self.channels}
        self._last_set = -1
        self._prev = {c: -1 for c in self.channels}  # each channel's last stamp received, used or not
        # since the last set, the latest drops of messages too old for the pivot (pivot's channel, dropped
        # channel, gap ns) and of overflowing queues (channel): off_clock's evidence
        self._too_old: deque = deque(maxlen=OFF_CLOCK_WINDOW)
        self._overflowed: deque = deque(maxlen=OFF_CLOCK_WINDOW)
        # per channel, its messages in a row behind the last set since one went behind its own last stamp
        self._back = {c: 0 for c in self.channels}
        # recent stamps per channel, for its frame period; cleared too: a looped bag repeats stamps
        self._recent = {c: [] for c in self.channels}
        self._period_ns = {c: None for c in self.channels}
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
            # timeout, so the first camera back does not form sets alone; and what is still queued came
            # before the pause, every set it could complete formed then: kept, a stamp ahead of the new
            # stream's stays the pivot and drops every newer message as too old until the stream passes it
            # (a replay of a bag's last frames, then of the whole bag: 1 set of 12)
            self._stream_start = now
            self._discard("paused")
        self._last_arrival[channel] = now
        if self._went_back(channel, stamp_ns):
            self.reset("restart")  # time went back: start over from this message (statistics kept)
            self._last_arrival[channel] = now
            self._prev[channel] = stamp_ns
            self.jumps += 1
        stamps = self._stamps[channel]
        if stamp_ns <= self._last_popped[channel] or stamp_ns <= self._last_set or stamp_ns in stamps:
            st.drops["stale"] += 1
            return self._match()
        i = bisect.bisect_right(stamps, stamp_ns)
        stamps.insert(i, stamp_ns)
        self._payloads[channel].insert(i, payload)
        self._note_rate(channel, stamp_ns)
        out = self._match()  # first: this message may complete a pending set that holds the oldest
        if len(stamps) > self.queue_size:
            self._pop(channel)
            st.drops["overflow"] += 1
            self._overflowed.append(channel)
            out += self._match()
        return out

    def _went_back(self, channel, stamp_ns: int) -> bool:
        """Time went back: this stamp is more than jump_back older than the last set, or every live
        channel has gone back: a message behind its own last stamp and no later than the last set, and
        the next one no later than the last set either (a bag shorter than jump_back looped, however
        short), or, also before any set formed, a stamp more than jump_back older than its own camera's
        previous one (after a restart or reset no set may have formed yet, and every message older than
        what was queued would be stale until the stream caught up). A lagging camera goes forward, so it
        never counts; a late message is followed by one ahead of the last set again."""
        prev, self._prev[channel] = self._prev[channel], stamp_ns
        if self._last_set >= 0 and stamp_ns < self._last_set - self.jump_back_ns:
            self.jump_reason = (f"stamp {stamp_ns / 1e9:.3f} s is more than {self.jump_back_ns / 1e9:g} s before "
                                f"the last frame set's ({self._last_set / 1e9:.3f} s)")
            return True
        if prev >= 0 and stamp_ns < prev - self.jump_back_ns:
            self.jump_reason = (f"stamp {stamp_ns / 1e9:.3f} s is more than {self.jump_back_ns / 1e9:g} s before "
                                f"the camera's previous one ({prev / 1e9:.3f} s)")
            return True
        if self._last_set < 0:
            return False
        if stamp_ns <= self._last_set and (stamp_ns < prev or self._back[channel]):
            self._back[channel] += 1
        else:
            self._back[channel] = 0
        # two live channels at least: one alone going back is as likely a late message as a restart
        live = set(self.channels) - set(self.dead())
        if len(live) >= 2 and all(self._back[c] >= 2 for c in live):
            self.jump_reason = (f"every camera went back to stamps no later than the last frame set's "
                                f"({self._last_set / 1e9:.3f} s; now {stamp_ns / 1e9:.3f} s), two messages each: the "
                                f"sets of those first messages are lost")
            return True
        return False

    def _note_rate(self, channel, stamp_ns: int) -> None:
        recent = self._recent[channel]
        bisect.insort(recent, stamp_ns)  # sorted, so transport reordering does not matter
        del recent[:-(RATE_WINDOW + 1)]
        if len(recent) > RATE_MIN:
            diffs = sorted(b - a for a, b in zip(recent, recent[1:]))
            self._period_ns[channel] = diffs[len(diffs) // 2]

    def poll(self) -> list[FrameSet]:
        """Call periodically: applies camera timeouts, returns sets that became possible (a pending
        set is emitted once the whole stream has paused: nothing is coming to improve it)."""
        return self._match()

    def flush(self) -> list[FrameSet]:
        """End of input (a bag's last message): emit what is pending as if nothing more will come."""
        return self._match(final=True)

    # --- state -----------------------------------------------------------------------------
    def dead(self) -> list:
        """Channels silent for longer than the timeout while another channel is not. When every
        channel is silent the stream is paused, not dead: nothing is flushed or formed."""
        now = self.clock()
        if all(now - t > self.timeout for t in self._last_arrival.values()):
            return []
        return [c for c in self.channels if now - max(self._last_arrival[c], self._stream_start) > self.timeout]

    def off_clock(self, camera_of=None) -> str:
        """Why messages that arrive form no set, where the latest drops of messages too old to match say
        ('' where they do not): a camera whose stamps sit outside the slop of the others' (in nearly every
        such drop, as the pivot: its stamp ahead, or as the one dropped: behind), or one whose messages
        arrive too late for the others' queues (dropped behind while theirs overflow). camera_of: channel
        -> camera (a camera's image and mask channels are one camera; default: the channel)."""
        camera_of = camera_of or (lambda c: c)
        recent = [(camera_of(p), camera_of(d), g) for p, d, g in self._too_old if camera_of(p) != camera_of(d)]
        if len(recent) < 4:
            return ""
        cameras = list(dict.fromkeys(camera_of(c) for c in self.channels))
        behind_count = Counter(d for _, d, _ in recent)
        late, n = behind_count.most_common(1)[0]
        overflowed = sum(1 for c in self._overflowed if camera_of(c) != late)
        # (the others' overflowing queues also drop among themselves: a majority, not nearly all)
        if n >= len(recent) // 2 and overflowed >= len(recent) // 2:
            period = min((p for p in self._period_ns.values() if p), default=0) / 1e6
            held = f": {self.queue_size * period:.0f} ms at this rate" if period else ""
            return (f"{late}'s messages arrive later than the others' by more than their queues hold "
                    f"(queue_size {self.queue_size}{held}), which drop the frames its messages would match: raise "
                    f"queue_size, or find the delay (network, driver)")
        slop = self._slop_in_use_ns() / 1e6
        if len(cameras) == 2:  # one against the other: which one is off cannot be told
            name, first = cameras[1], cameras[0]
        else:
            name, n = Counter(c for p, d, _ in recent for c in (p, d)).most_common(1)[0]
            if n < OFF_CLOCK_SHARE * len(recent):
                return ""
        # its gaps as the pivot (its stamp ahead) and as the one dropped (behind): at a camera's offset o
        # from the others' frames, both o and period - o turn up (which one, the stamps cannot tell)
        ahead = sorted(g for p, d, g in recent if p == name)
        behind = sorted(g for p, d, g in recent if d == name)
        typical = sorted((xs[len(xs) // 2] / 1e6, side) for xs, side in ((ahead, "ahead of"), (behind, "behind")) if xs)
        (gap, side), rest = typical[0], typical[1:]
        beyond = f"beyond the {slop:.0f} ms sync_slop: raise sync_slop, or fix"
        fix = "(its clock, or stamping on arrival)"
        if len(cameras) == 2:
            other = f" ({rest[0][0]:.0f} ms the other way, a frame away)" if rest else ""
            return (f"{first}'s and {name}'s stamps are about {gap:.0f} ms apart{other}, {beyond} the stamps of the "
                    f"camera that is off {fix}")
        other = f" (or {rest[0][0]:.0f} ms {rest[0][1].split()[0]}, a frame away)" if rest else ""
        return (f"{name}'s stamps run about {gap:.0f} ms {side} the other cameras'{other}, {beyond} that camera's "
                f"stamps {fix}")

    def queued(self, channel) -> int:
        return len(self._stamps[channel])

    @property
    def auto_slop(self) -> bool:
        return self.slop_ns == 0

    @property
    def slop_in_use_s(self) -> float:
        return self._slop_in_use_ns() / 1e9

    @property
    def slop_source(self) -> str:
        """'set' (explicit sync_slop), 'auto' (from the frame period) or 'fallback' (auto, no period yet)."""
        if not self.auto_slop:
            return "set"
        return "auto" if any(self._period_ns.values()) else "fallback"

    def period_s(self, channel) -> float | None:
        """The channel's frame period (median of recent stamp differences), None until known."""
        p = self._period_ns[channel]
        return None if p is None else p / 1e9

    def _slop_in_use_ns(self) -> int:
        if not self.auto_slop:
            return self.slop_ns
        known = [p for p in self._period_ns.values() if p]
        # the fastest camera bounds it: its consecutive frames are the closest that could compete
        return int(AUTO_FRACTION * min(known)) if known else int(round(FALLBACK_SLOP_S * 1e9))

    def _pop(self, channel):
        stamp = self._stamps[channel].pop(0)
        payload = self._payloads[channel].pop(0)
        self._last_popped[channel] = max(self._last_popped[channel], stamp)
        return stamp, payload

    def _match(self, final: bool = False) -> list[FrameSet]:
        out = []
        dead = set(self.dead())
        if dead and self.degraded == "wait":
            return out
        live = [c for c in self.channels if c not in dead]
        for c in dead:  # what a dead channel still holds can only be older than what comes next
            while self._stamps[c]:
                self._drop(c, "unmatched")
        if not live:
            return out
        now = self.clock()
        final = final or now - max(self._last_arrival.values()) > self.timeout  # paused: nothing coming
        slop = self._slop_in_use_ns()
        while all(self._stamps[c] for c in live):
            heads = {c: self._stamps[c][0] for c in live}
            pivot = max(live, key=heads.get)
            tp = heads[pivot]
            too_old = [c for c in live if heads[c] < tp - slop]
            if too_old:
                for c in too_old:
                    self._too_old.append((pivot, c, tp - heads[c]))
                    self._drop(c, "unmatched")
                continue
            start, chosen = self._best_set(live, tp, slop)
            spread = max(self._stamps[c][i] for c, i in chosen.items()) - start
            if not final and not all(self._settled(c, tp, spread) for c in live if c != pivot):
                break  # a message still to come could give a smaller spread
            items, stamps = {}, {}
            for c, i in chosen.items():
                for _ in range(i):  # older than the set's start: stale from now on
                    self._drop(c, "unmatched")
                stamps[c], items[c] = self._pop(c)
                self.stats[c].used += 1
            for c in dead:
                self.stats[c].drops["missing"] += 1
            fs = FrameSet(start, items, stamps, tuple(c for c in self.channels if c in dead))
            self._too_old.clear()  # sets form: what was dropped before says nothing of now
            self._overflowed.clear()
            self._last_set = fs.stamp_ns
            self.sets_emitted += 1
            out.append(fs)
        return out

    def _best_set(self, live, tp: int, slop: int) -> tuple[int, dict]:
        """The minimum-spread set holding the pivot (stamp tp): (its earliest stamp, channel -> index)."""
        starts = sorted({t for c in live for t in self._stamps[c] if tp - slop <= t <= tp})
        best = None
        for m in starts:
            idx = {c: bisect.bisect_left(self._stamps[c], m) for c in live}
            if any(i == len(self._stamps[c]) for c, i in idx.items()):
                break  # a channel has nothing at or after m: neither has it for any later m
            spread = max(self._stamps[c][i] for c, i in idx.items()) - m
            if best is None or spread < best[0]:
                best = (spread, m, idx)
        # m = the earliest head is always feasible (every channel's first message), so best is set
        return best[1], best[2]

    def _settled(self, channel, tp: int, spread: int) -> bool:
        """Whether no message still to come on `channel` can give a set holding the pivot (tp) a
        spread below `spread`: it has one at or after tp, or its next, at least half a period after
        its newest, would already be `spread` or more after the pivot."""
        newest = self._stamps[channel][-1]
        gap = (self._period_ns[channel] or 0) // 2
        return newest >= tp or newest + gap >= tp + spread

    def _drop(self, channel, cause: str) -> None:
        self._pop(channel)
        self.stats[channel].drops[cause] += 1

"""Approximate-time synchroniser: the known faults of message_filters' Python class, each tested."""
import numpy as np
import pytest

from voxel_carving_ros.sync import ApproxTimeSync

MS = 1_000_000  # ns


class Clock:
    """Fake monotonic clock; starts when the test's stream starts (stamps from 1 s)."""

    def __init__(self, t=1.0):
        self.t = t

    def __call__(self):
        return self.t


def feed(sync, events, clock=None):
    """events: (arrival_s, channel, stamp_ns); returns all sets emitted, in order."""
    out = []
    for arrival, ch, stamp in sorted(events, key=lambda e: e[0]):
        if clock is not None:
            clock.t = arrival
        out += sync.add(ch, stamp, (ch, stamp))
    return out


def frames(channels, n, period_ms=33, jitter_ms=0.0, lag=None, seed=0, skip=()):
    rng = np.random.default_rng(seed)
    ev = []
    for f in range(n):
        for c in channels:
            if (c, f) in skip:
                continue
            stamp = int((f * period_ms + rng.uniform(-jitter_ms, jitter_ms)) * MS) + 10**9
            arrival = stamp / 1e9 + (lag or {}).get(c, 0.0) + rng.uniform(0, 0.002)
            ev.append((arrival, c, stamp))
    return ev


def test_complete_sets_in_order_with_jitter():
    chans = [f"cam{i}" for i in range(4)]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0.010, queue_size=5, timeout=1.0, clock=clock)
    sets = feed(sync, frames(chans, 50, jitter_ms=4.0), clock)
    assert len(sets) == 50
    stamps = [s.stamp_ns for s in sets]
    assert stamps == sorted(stamps) and len(set(stamps)) == 50
    assert all(s.span_ns <= 10 * MS and not s.missing for s in sets)
    # every message used exactly once, and each set holds one frame index from every camera
    for f, s in enumerate(sets):
        assert {round((st - 10**9) / MS / 33) for st in s.stamps.values()} == {f}
    assert all(sync.stats[c].used == 50 and not sync.stats[c].drops for c in chans)


def test_out_of_order_arrival_across_and_within_cameras():
    chans = ["a", "b", "c"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0.005, queue_size=8, clock=clock)
    ev = frames(chans, 20)
    # reverse arrival of pairs of frames within camera b (transport reordering), and deliver
    # camera c's frames in bursts (late by up to 3 frames)
    ev = [(t + (0.034 if ch == "b" and (s // MS) % 2 == 0 else 0.0), ch, s) for t, ch, s in ev]
    ev = [(t + (0.1 if ch == "c" else 0.0), ch, s) for t, ch, s in ev]
    sets = feed(sync, ev, clock)
    stamps = [s.stamp_ns for s in sets]
    assert stamps == sorted(stamps)
    total = sum(sync.stats[c].used for c in chans) + sum(sum(sync.stats[c].drops.values()) for c in chans)
    assert total == sum(sync.stats[c].received for c in chans)  # every message accounted for
    assert len(sets) >= 17


def test_stale_message_is_dropped_and_counted():
    sync = ApproxTimeSync(["a", "b"], slop=0.005, clock=Clock())
    assert len(sync.add("a", 100 * MS, 1)) == 0
    assert len(sync.add("b", 101 * MS, 2)) == 1
    assert sync.add("a", 50 * MS, 3) == []   # older than the set already emitted
    assert sync.add("b", 101 * MS, 4) == []  # duplicate
    assert sync.stats["a"].drops["stale"] == 1 and sync.stats["b"].drops["stale"] == 1
    assert sync.queued("a") == 0 and sync.queued("b") == 0  # nothing stale stays queued


def test_lagging_camera_within_queue_loses_nothing():
    chans = ["a", "b", "c"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0.010, queue_size=10, timeout=1.0, clock=clock)
    sets = feed(sync, frames(chans, 60, lag={"c": 0.2}), clock)  # 200 ms late = 6 frames at 30 Hz
    assert len(sets) == 60 and all(not s.missing for s in sets)
    assert all(not sync.stats[c].drops for c in chans)


def test_lagging_camera_beyond_queue_counts_overflow_but_still_matches():
    """message_filters' Python class drops nearly everything here; we keep matching the newest."""
    chans = ["a", "b"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0.010, queue_size=3, timeout=5.0, clock=clock)
    sets = feed(sync, frames(chans, 60, lag={"b": 0.5}), clock)  # 15 frames late, queue of 3
    assert sync.stats["a"].drops["overflow"] > 30
    assert len(sets) >= 1
    assert all(s.span_ns <= 10 * MS for s in sets)
    st = sync.stats
    assert st["a"].received == st["a"].used + sum(st["a"].drops.values()) + sync.queued("a")


def test_dead_camera_degraded_continue():
    chans = ["a", "b", "c"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0.010, queue_size=5, timeout=0.3, degraded="continue", clock=clock)
    ev = frames(chans, 30, skip={("c", f) for f in range(10, 30)})  # c dies after frame 9
    sets = feed(sync, ev, clock)
    sets += sync.poll()
    assert sync.dead() == ["c"]
    full = [s for s in sets if not s.missing]
    degraded = [s for s in sets if s.missing]
    assert len(full) == 10
    assert degraded and all(s.missing == ("c",) and set(s.items) == {"a", "b"} for s in degraded)
    assert sync.stats["c"].drops["missing"] == len(degraded)
    assert len(sets) + sum(sync.stats["a"].drops.values()) == 30  # every message of a accounted for
    assert [s.stamp_ns for s in sets] == sorted(s.stamp_ns for s in sets)
    # the whole rig pauses, then all come back: complete sets again, none formed by the first back
    clock.t += 5.0
    t0 = clock.t
    back = []
    for f in range(40, 43):
        for ch in chans:
            clock.t = t0 + (f - 40) * 0.033
            back += sync.add(ch, 10**9 + f * 33 * MS, None)
    assert [s.missing for s in back] == [(), (), ()]


def test_dead_camera_wait_mode_emits_nothing_and_stays_bounded():
    chans = ["a", "b"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0.010, queue_size=4, timeout=0.3, degraded="wait", clock=clock)
    ev = frames(chans, 40, skip={("b", f) for f in range(5, 40)})
    sets = feed(sync, ev, clock)
    clock.t += 2
    sets += sync.poll()
    assert len(sets) == 5
    assert sync.queued("a") == 4 and sync.stats["a"].drops["overflow"] == 31


def test_never_started_camera_times_out():
    clock = Clock()
    sync = ApproxTimeSync(["a", "b"], slop=0.01, timeout=0.5, clock=clock)
    clock.t += 0.3
    assert sync.add("a", 10**9, 1) == []
    clock.t += 0.3
    (s,) = sync.poll()
    assert s.missing == ("b",) and s.items == {"a": 1}


@pytest.mark.parametrize("kw, fragment", [
    ({"channels": []}, "at least one"), ({"slop": -1}, "sync_slop"), ({"queue_size": 0}, "queue_size"),
    ({"degraded": "maybe"}, "degraded_mode"), ({"channels": ["a", "a"]}, "duplicate"),
])
def test_bad_configuration(kw, fragment):
    args = {"channels": ["a"], "slop": 0.01, **kw}
    with pytest.raises(ValueError, match=fragment):
        ApproxTimeSync(args.pop("channels"), **args)


def test_time_going_back_restarts_matching():
    """A bag replayed with --loop starts again from its first stamps: after a jump back of more than
    jump_back the synchroniser starts over (counted), instead of dropping every later loop as stale;
    a message a little late is still stale."""
    sync = ApproxTimeSync(["a", "b"], slop=0.005, queue_size=5, jump_back=1.0)
    stamps = []
    for loop in range(3):
        for f in range(20):
            for ch in ("a", "b"):
                stamps += [s.stamp_ns for s in sync.add(ch, 10**9 + f * 100 * MS, f)]
    assert stamps == [10**9 + f * 100 * MS for f in range(20)] * 3
    assert sync.jumps == 2
    assert sum(st.drops["stale"] for st in sync.stats.values()) == 0
    assert sync.add("a", 10**9 + 19 * 100 * MS - 500 * MS, 0) == []  # 0.5 s back: late, not a restart
    assert sync.stats["a"].drops["stale"] == 1 and sync.jumps == 2

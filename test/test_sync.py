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
    # the cameras share stamps; b's late even frame arrives ~1 ms after its odd successor and c's
    # frame ~100 ms late (a queues 4 of 8), so frame f's set forms when c's frame f comes: all 20
    assert [s.stamp_ns for s in sets] == [10**9 + f * 33 * MS for f in range(20)]
    assert all(not sync.stats[c].drops for c in chans)


def test_stale_message_is_dropped_and_counted():
    sync = ApproxTimeSync(["a", "b"], slop=0.005, clock=Clock())
    assert len(sync.add("a", 100 * MS, 1)) == 0
    assert len(sync.add("b", 100 * MS, 2)) == 1  # same stamp: nothing to come can do better
    assert sync.add("a", 50 * MS, 3) == []   # older than the set already emitted
    assert sync.add("b", 100 * MS, 4) == []  # duplicate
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
    # b's frame f arrives after a's frame f + 15 (0.495 s + < 2 ms vs 0.5 s), when a holds frames
    # min(f + 15, 59) - 2 .. min(f + 15, 59): b's frames 0..56 find nothing within slop, 57..59 match
    assert [s.stamp_ns for s in sets] == [10**9 + f * 33 * MS for f in (57, 58, 59)]
    assert all(s.span_ns == 0 for s in sets)
    st = sync.stats
    assert st["a"].drops == {"overflow": 57} and st["a"].used == 3 and sync.queued("a") == 0
    assert st["b"].drops == {"unmatched": 57} and st["b"].used == 3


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
    assert sync.jump_reason == "stamp 1.000 s is more than 1 s before the last frame set's (2.900 s)"
    assert sum(st.drops["stale"] for st in sync.stats.values()) == 0
    assert sync.add("a", 10**9 + 19 * 100 * MS - 500 * MS, 0) == []  # 0.5 s back: late, not a restart
    assert sync.stats["a"].drops["stale"] == 1 and sync.jumps == 2


def test_a_loop_shorter_than_jump_back_restarts_when_every_camera_went_back():
    """A 0.5 s bag looped (shorter than jump_back): every camera's stamps go back below its own last
    one, and matching starts over once all have stayed back for two messages; each later loop loses
    only its first two frame sets (the first cameras' messages came before the last one showed the
    restart). A camera that lags behind the others, its stamps still going forward, never counts as
    time going back, nor do one late message from each camera in the same burst."""
    sync = ApproxTimeSync(["a", "b", "c"], slop=0.005, queue_size=5, jump_back=1.0)
    period = 33 * MS
    stamps = []
    for loop in range(3):
        for f in range(15):
            for ch in ("a", "b", "c"):
                stamps += [s.stamp_ns for s in sync.add(ch, 10**9 + f * period, f)]
    stamps += [s.stamp_ns for s in sync.flush()]
    one = [10**9 + f * period for f in range(15)]
    assert stamps == one + one[2:] + one[2:] and sync.jumps == 2
    assert sync.jump_reason.startswith("every camera went back to stamps no later than the last frame set's "
                                       "(1.462 s; now 1.033 s), two messages each"), sync.jump_reason

    # a loop shorter than two frame periods plus the slop (7 frames at 30 Hz, slop 0.1 s) stalled for good
    # when a camera had to go back by that much: each loop now loses its first two sets, no more
    tiny = ApproxTimeSync(["a", "b"], slop=0.1, queue_size=5, jump_back=1.0)
    per_loop = []
    for loop in range(4):
        got = 0
        for f in range(7):
            for ch in ("a", "b"):
                got += len(tiny.add(ch, 10**9 + f * period, f))
        per_loop.append(got + len(tiny.flush()))
    assert per_loop == [7, 5, 5, 5] and tiny.jumps == 3

    burst = ApproxTimeSync(["a", "b"], slop=0.005, queue_size=5, jump_back=1.0)
    got = []
    for f in list(range(10)) + [11, 12, 13]:  # frame 10 of both comes late, after frame 13
        for ch in ("a", "b"):
            got += [s.stamp_ns for s in burst.add(ch, 10**9 + f * period, f)]
    for ch in ("a", "b"):
        got += [s.stamp_ns for s in burst.add(ch, 10**9 + 10 * period, 10)]
    for f in range(14, 20):
        for ch in ("a", "b"):
            got += [s.stamp_ns for s in burst.add(ch, 10**9 + f * period, f)]
    got += [s.stamp_ns for s in burst.flush()]
    assert burst.jumps == 0 and burst.stats["a"].drops["stale"] == burst.stats["b"].drops["stale"] == 1
    assert got == [10**9 + f * period for f in range(20) if f != 10]

    lag = ApproxTimeSync(["a", "b", "c"], slop=0.005, queue_size=5, jump_back=1.0)
    for f in range(40):  # c is 10 frames (330 ms) behind a and b, always going forward
        for ch, g in (("a", f), ("b", f), ("c", f - 10)):
            lag.add(ch, 10**9 + g * period, g)
    assert lag.jumps == 0

    one = ApproxTimeSync(["a"], slop=0.005, queue_size=5, jump_back=1.0)  # one camera: a late message
    for f in list(range(10)) + [6]:                                       # is stale, not a restart
        one.add("a", 10**9 + f * period, f)
    assert one.jumps == 0 and one.stats["a"].drops["stale"] == 1


@pytest.mark.parametrize("seed", range(40))
def test_every_message_is_accounted_for_through_jumps_and_resets(seed):
    """received = used + drops + queued for every camera, whatever happens: random jitter, lost and
    late messages, time going back (a loop restarts matching: what was queued then counts as
    `restart` drops), a reset (`reset`)."""
    rng = np.random.default_rng(seed)
    chans = ["a", "b", "c"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0.005, queue_size=4, timeout=0.5, jump_back=1.0, clock=clock)
    used = 0
    t, base = 1.0, 100 * 10**9  # stamps stay positive through every jump back
    for f in range(300):
        if f in (100, 200) or rng.random() < 0.02:  # a loop: back to earlier stamps
            base -= int(rng.uniform(0.2, 3.0) * 1e9) if f not in (100, 200) else 3 * 10**9
        if rng.random() < 0.01:
            sync.reset()
        t += 0.033 + (1.0 if rng.random() < 0.02 else 0.0)  # now and then the stream pauses
        for c in chans:
            if rng.random() < 0.1:
                continue  # lost
            clock.t = t + rng.uniform(0, 0.05)
            stamp = base + f * 33 * MS + int(rng.uniform(-2, 2) * MS) - (int(0.2e9) if rng.random() < 0.03 else 0)
            used += sum(len(s.stamps) for s in sync.add(c, stamp, f))
    assert sync.jumps >= 2  # the two forced loops at least
    for c in chans:
        st = sync.stats[c]
        assert st.received == st.used + sum(st.drops.values()) + sync.queued(c), (c, st)
    assert used == sum(sync.stats[c].used for c in chans)


def test_time_going_back_before_any_set_formed_restarts_too():
    """After a reset (or at the start) no set has formed, so there is no last set to go back from: a
    camera's stamp more than jump_back before its own previous one restarts matching; the messages
    were stale until the stream caught up with what was queued (2.5 s of sets lost)."""
    sync = ApproxTimeSync(["a", "b"], slop=0.005, queue_size=5, jump_back=1.0)
    sync.add("a", 10 * 10**9, 0)  # queued, never matched: b lost its message
    got = []
    for f in range(10):  # the source went back 2.5 s
        for ch in ("a", "b"):
            got += [s.stamp_ns for s in sync.add(ch, int(7.5e9) + f * 33 * MS, f)]
    assert got == [int(7.5e9) + f * 33 * MS for f in range(10)] and sync.jumps == 1
    assert sync.jump_reason == "stamp 7.500 s is more than 1 s before the camera's previous one (10.000 s)"
    assert sync.stats["a"].drops == {"restart": 1} and not sync.stats["b"].drops


def test_a_message_queued_before_a_pause_does_not_hold_up_the_next_stream():
    """Replaying a bag's last two frames (they come back in time: a restart, the last camera's second
    message left queued alone), then the whole bag: the queued message, ahead of the new stream's
    stamps, stayed the pivot and dropped every newer message as too old: 1 set of 12. What is queued
    when the whole stream has been silent for longer than the timeout is dropped, counted as paused."""
    clock = Clock(0.0)
    cams = [f"cam{i}" for i in range(8)]
    sync = ApproxTimeSync(cams, slop=0.0, queue_size=10, timeout=1.0, clock=clock)
    period = 33_333_333

    def replay(frames):
        sets = []
        for f in frames:
            for c in cams:
                clock.t += 0.001
                sets += sync.add(c, 10**9 + f * period, f)
            clock.t += 0.030
            sets += sync.poll()
        clock.t += 3.0  # the pause between replays
        return sets + sync.poll()

    assert len(replay(range(12))) == 12
    assert len(replay(range(10, 12))) == 0 and sync.queued("cam7") == 1  # went back: restarted on its last
    assert [s.stamp_ns for s in replay(range(12))] == [10**9 + f * period for f in range(12)]
    assert sync.stats["cam7"].drops["paused"] == 1 and all(sync.queued(c) == 0 for c in cams)


def pairs(sets):
    """Each set as its payloads (channel, stamp in ms, rounded), in channel order."""
    return [tuple((c, round(s.stamps[c] / MS, 2)) for c in sorted(s.stamps)) for s in sets]


def test_minimum_spread_not_greedy_issue_example():
    """Issue 10: with a0, a8 and b9 (ms) greedy matching paired the heads a0 and b9 (within slop) and
    left a8, 1 ms from b9; the minimum-spread set holding the pivot b9 is (a8, b9)."""
    sync = ApproxTimeSync(["a", "b"], slop=0.010, clock=Clock())
    assert sync.add("a", 0, None) == [] and sync.add("a", 8 * MS, None) == []
    assert sync.add("b", 9 * MS, None) == []  # a's next frame could be nearer 9 ms still
    sets = sync.add("a", 41 * MS, None)       # now it cannot: (a8, b9) is final
    assert pairs(sets) == [(("a", 8), ("b", 9))]
    assert sync.stats["a"].drops == {"unmatched": 1} and sync.queued("a") == 1


def test_minimum_spread_is_not_nearest_to_pivot():
    """Three channels: b's 95 and 104 are 5 and 4 ms from the pivot p100, but with c94 the set with b95
    spans 6 ms and the one with b104 spans 10: the spread decides, not the distance to the pivot."""
    sync = ApproxTimeSync(["p", "b", "c"], slop=0.010, clock=Clock())
    for ch, ms in (("c", 94), ("b", 95), ("b", 104), ("p", 100)):
        assert sync.add(ch, ms * MS, None) == []  # c's next could still be nearer 100
    sets = sync.add("c", 127 * MS, None)
    assert pairs(sets) == [(("b", 95), ("c", 94), ("p", 100))] and sets[0].span_ns == 6 * MS
    assert sync.queued("b") == 1 and not any(st.drops for st in sync.stats.values())


def test_minimum_spread_60hz_pair_nine_ms_apart():
    """60 Hz, b stamped 9 ms after a, explicit 10 ms slop: each b frame is within slop of two a frames.
    Greedy took (a_k, b_k), 9 ms; the minimum spread is (a_k+1, b_k), 7.67 ms. a0 has no partner and
    b9 waits for a10."""
    period = 16_666_667
    sync = ApproxTimeSync(["a", "b"], slop=0.010, clock=Clock())
    ev = [(k * period, "a", k * period) for k in range(10)] + [(k * period + 9 * MS, "b", k * period + 9 * MS)
                                                               for k in range(10)]
    sets = feed(sync, ev)
    assert [(s.stamps["a"] // period, (s.stamps["b"] - 9 * MS) // period) for s in sets] == \
           [(k + 1, k) for k in range(9)]
    assert all(s.span_ns == period - 9 * MS for s in sets)
    assert sync.stats["a"].drops == {"unmatched": 1} and sync.queued("b") == 1


@pytest.mark.parametrize("hz, jitter_ms", [(30, 3.0), (60, 1.0)])
def test_auto_slop_follows_the_frame_rate(hz, jitter_ms):
    chans = ["a", "b", "c"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0, queue_size=5, clock=clock)
    assert sync.slop_source == "fallback" and sync.slop_in_use_s == 0.010
    period_ms = 1000 / hz
    sets = feed(sync, frames(chans, 40, period_ms=period_ms, jitter_ms=jitter_ms, seed=hz), clock)
    assert sync.slop_source == "auto"
    assert abs(sync.slop_in_use_s - period_ms / 4e3) < 0.25e-3  # a quarter of the period, within 0.25 ms
    assert len(sets) == 40  # all of them, the last at once: its spread is under a quarter period
    for f, s in enumerate(sets):
        assert {round((st - 10**9) / MS / period_ms) for st in s.stamps.values()} == {f}
    assert all(sync.stats[c].used == 40 and not sync.stats[c].drops for c in chans)


def test_auto_slop_at_60hz_refuses_what_10ms_mispairs():
    """Two 60 Hz cameras 7 ms apart (free running, nearly half a period): with a 10 ms slop they are
    paired, and when a's frame 5 and b's frame 6 are lost, b's frame 5 goes with a's frame 6 (9.67 ms,
    different instants). Auto slop: 4.17 ms once a's rate is known (at a3), nothing more is paired."""
    period = 16_666_667
    ev = [(k * period, "a", k * period) for k in range(10) if k != 5]
    ev += [(k * period + 7 * MS, "b", k * period + 7 * MS) for k in range(10) if k != 6]

    def frame_pairs(sets):
        return [(s.stamps["a"] // period, (s.stamps["b"] - 7 * MS) // period) for s in sets]

    fixed = ApproxTimeSync(["a", "b"], slop=0.010, clock=Clock())
    sets = feed(fixed, ev) + fixed.flush()
    assert frame_pairs(sets) == [(0, 0), (1, 1), (2, 2), (3, 3), (4, 4), (6, 5), (7, 7), (8, 8), (9, 9)]

    auto = ApproxTimeSync(["a", "b"], slop=0, clock=Clock())
    sets = feed(auto, ev) + auto.flush()
    assert frame_pairs(sets) == [(0, 0), (1, 1)]  # formed under the 10 ms fallback, before a3
    assert abs(auto.slop_in_use_s - period / 4e9) < 1e-9 and auto.slop_source == "auto"
    assert auto.stats["a"].drops == {"unmatched": 7} and auto.stats["b"].drops == {"unmatched": 6}
    assert auto.queued("b") == 1  # b9: a has nothing left


def test_fallback_slop_until_the_rate_is_known():
    """30 Hz, b 9.5 ms after a: the 10 ms fallback pairs them until a has 4 stamps (3 differences);
    then the slop is 33 / 4 = 8.25 ms and the pending pair (a2, b2) is dropped."""
    sync = ApproxTimeSync(["a", "b"], slop=0, clock=Clock())
    out = []
    for f in range(3):
        out += sync.add("a", f * 33 * MS, None) + sync.add("b", f * 33 * MS + 9_500_000, None)
    assert pairs(out) == [(("a", 0), ("b", 9.5)), (("a", 33), ("b", 42.5))]
    assert sync.slop_source == "fallback" and sync.slop_in_use_s == 0.010
    assert sync.add("a", 99 * MS, None) == []
    assert sync.slop_source == "auto" and sync.slop_in_use_s == 0.00825
    assert sync.stats["a"].drops == {"unmatched": 1} and sync.stats["b"].drops == {"unmatched": 1}


def test_explicit_slop_is_used_as_given():
    """2 ms at 30 Hz: b is 1.5 ms after a on even frames (paired), 3 ms after on odd ones (refused)."""
    sync = ApproxTimeSync(["a", "b"], slop=0.002, clock=Clock())
    out = []
    for f in range(8):
        lag = 1_500_000 if f % 2 == 0 else 3 * MS
        out += sync.add("a", f * 33 * MS, None) + sync.add("b", f * 33 * MS + lag, None)
    assert [round(s.stamps["a"] / MS / 33) for s in out] == [0, 2, 4, 6]
    assert sync.slop_source == "set" and sync.slop_in_use_s == 0.002 and sync.period_s("a") == 0.033
    assert sync.stats["a"].drops == {"unmatched": 4} and sync.stats["b"].drops == {"unmatched": 3}
    assert sync.queued("b") == 1


def test_pending_set_survives_a_queue_of_one_and_a_pause():
    """A set waiting for a better partner is completed by the next message before the queue bound
    applies (queue of 1: no overflow), and emitted by poll once the whole stream has paused."""
    clock = Clock()
    sync = ApproxTimeSync(["a", "b"], slop=0.010, queue_size=1, timeout=0.5, clock=clock)
    assert sync.add("a", 0, None) == [] and sync.add("b", 2 * MS, None) == []
    assert pairs(sync.add("a", 33 * MS, None)) == [(("a", 0), ("b", 2))]
    assert sync.add("b", 35 * MS, None) == [] and sync.poll() == []
    clock.t += 0.6  # both silent: paused, nothing is coming that could do better
    assert pairs(sync.poll()) == [(("a", 33), ("b", 35))]
    assert not any(st.drops for st in sync.stats.values())


def test_rate_meter_reads_the_rate_and_falls_when_the_source_stops():
    """RateMeter (the per-camera and output rate_hz of /diagnostics): a steady 10 Hz source reads 10 Hz
    to one interval in the window; once it stops, the rate falls and reaches 0, never holding the old
    rate; a burst after a stall reads no more than its ticks over the time since they began."""
    from voxel_carving_ros.stats import RateMeter

    now = [0.0]
    meter = RateMeter(window=2.0, clock=lambda: now[0])
    for n in range(50):  # 5 s at 10 Hz
        now[0] = n * 0.1
        meter.tick()
    assert 9.5 <= meter.rate() <= 10.0 + 1e-9
    rates = []
    for dt in (0.5, 1.0, 1.5, 1.95, 2.5):  # stopped at t = 4.9
        now[0] = 4.9 + dt
        rates.append(meter.rate())
    assert all(a > b for a, b in zip(rates, rates[1:-1])) and rates[0] < 9.0, rates
    assert rates[-1] == 0.0
    now[0] = 20.0
    for _ in range(20):  # 20 messages at once after the stall, then 0.5 s of nothing
        meter.tick()
    now[0] = 20.5
    assert meter.rate() <= 19 / 0.5 + 1e-9


@pytest.mark.parametrize("offset_ms, side, other", [(40, "ahead of", "behind"), (-40, "behind", "ahead")])
def test_a_camera_whose_stamps_are_off_is_named(offset_ms, side, other):
    """One camera of four stamped 40 ms off the others at 10 Hz (auto slop 25 ms): no set can form, and
    off_clock names that camera, the side, the offset and the slop (the node logs it; /diagnostics said
    only that messages form no frame set). In step, or before any drop, it names none."""
    chans = ["cam0", "cam1", "cam2", "cam3"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0, queue_size=5, clock=clock)
    assert sync.off_clock() == ""
    ev = [(a + (offset_ms / 1e3 if c == "cam2" else 0.0), c, st + (offset_ms * MS if c == "cam2" else 0))
          for a, c, st in frames(chans, 40, period_ms=100)]
    assert feed(sync, ev, clock) == []
    # (40 ms ahead is also 60 ms behind the next frame: both are said, the nearer first)
    assert sync.off_clock() == (f"cam2's stamps run about 40 ms {side} the other cameras' (or 60 ms {other}, a frame "
                                f"away), beyond the 25 ms sync_slop: raise sync_slop, or fix that camera's stamps (its "
                                f"clock, or stamping on arrival)")
    pair = ApproxTimeSync(["cam0", "cam2"], slop=0, queue_size=5, clock=clock)
    assert feed(pair, [e for e in ev if e[1] in ("cam0", "cam2")], clock) == []
    # two cameras: which one is off cannot be told, and neither is blamed
    assert pair.off_clock() == ("cam0's and cam2's stamps are about 40 ms apart (60 ms the other way, a frame away), "
                                "beyond the 25 ms sync_slop: raise sync_slop, or fix the stamps of the camera that is "
                                "off (its clock, or stamping on arrival)")
    # a camera's image and mask channels are one camera (mask_topic mode: two cameras, four channels)
    masks = ApproxTimeSync(["cam0", "cam0/mask", "cam2", "cam2/mask"], slop=0, queue_size=5, clock=clock)
    both = [(a, c + m, st) for a, c, st in ev if c in ("cam0", "cam2") for m in ("", "/mask")]
    assert feed(masks, both, clock) == []
    assert masks.off_clock(camera_of=lambda ch: ch.split("/")[0]).startswith(
        "cam0's and cam2's stamps are about 40 ms apart")
    good = ApproxTimeSync(chans, slop=0, queue_size=5, clock=clock)
    assert len(feed(good, frames(chans, 40, period_ms=100, jitter_ms=3), clock)) == 40
    assert good.off_clock() == ""


def test_a_camera_that_arrives_too_late_for_the_queues_is_named_as_late_not_off_clock():
    """cam2 stamps right but its messages arrive 300 ms after the others' (30 Hz, queue_size 5: 167 ms): the
    others' queues overflow, dropping the frames cam2's would match. That is said as lateness, with
    queue_size to raise (raising sync_slop, as for a camera whose stamps are off, would pair frames five
    periods apart); and once sets form again, what was dropped before is forgotten."""
    chans = ["cam0", "cam1", "cam2", "cam3"]
    clock = Clock()
    sync = ApproxTimeSync(chans, slop=0, queue_size=5, clock=clock)
    ev = [(a + (0.3 if c == "cam2" else 0.0), c, st) for a, c, st in frames(chans, 60, period_ms=1000 / 30)]
    feed(sync, [e for e in ev if e[0] < 2.5], clock)  # while the cameras stream (at the end the last sets form)
    assert sync.off_clock() == ("cam2's messages arrive later than the others' by more than their queues hold "
                                "(queue_size 5: 167 ms at this rate), which drop the frames its messages would match: "
                                "raise queue_size, or find the delay (network, driver)")
    late = ApproxTimeSync(chans, slop=0, queue_size=20, clock=clock)  # the queues hold 667 ms: every set forms
    assert len(feed(late, ev, clock)) >= 55 and late.off_clock() == ""
    # sets forming again clear the evidence: a camera that lost frames early says nothing later
    once = ApproxTimeSync(chans, slop=0, queue_size=5, clock=clock)
    early = [(a + (0.3 if c == "cam2" and a < 1.2 else 0.0), c, st)
             for a, c, st in frames(chans, 60, period_ms=1000 / 30)]
    feed(once, early, clock)
    assert once.sets_emitted > 20 and once.off_clock() == ""

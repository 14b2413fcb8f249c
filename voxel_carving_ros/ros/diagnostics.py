"""The carver's /diagnostics: synchronisation per camera, and reconstruction health and timing."""
from __future__ import annotations

import time
from collections import Counter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
STALE_HINT = ("stamps no later than the last set's; if the source restarted by less than the "
              "synchroniser's 1 s jump (a short bag replayed again), call ~/reset")
CLOCK = time.monotonic  # of the windows below (a test moves it on)
STAMP_LAG_S = 60.0  # stamps further than this from the node's clock are not live ones
OVERLOAD_SHARE = 0.1  # frame sets dropped as busy, of those formed in the window, that make the node WARN


def _recent(node, key, total: int, window: float) -> bool:
    """Whether a running total (rejected or lost messages) grew within the last `window` seconds: a
    camera that sent one bad message is a warning for that long, not for the node's life."""
    now = CLOCK()
    last, when = node.diag_totals.get(key, (0, -float("inf")))
    if total > last:
        when = now
    node.diag_totals[key] = (total, when)
    return now - when <= window


def _kv(key, value) -> KeyValue:
    if isinstance(value, float):
        value = f"{value:.4g}"
    return KeyValue(key=str(key), value=str(value))


def carver_diagnostics(node) -> DiagnosticArray:
    name = node.get_name()
    arr = DiagnosticArray()
    arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(int(node.now_ns()), 1_000_000_000)

    sync = node.sync
    dead = sync.dead()
    s = DiagnosticStatus(name=f"{name}: synchronisation", hardware_id=node.rig.source)
    s.level, s.message = OK, f"{sync.sets_emitted} frame sets"
    for cam in node.rig.names:
        s.values.append(_kv(f"{cam}.rate_hz", node.rates[cam].rate()))
    for ch, st in sync.stats.items():
        s.values.append(_kv(f"{ch}.received", st.received))
        for cause, n in sorted(st.drops.items()):
            s.values.append(_kv(f"{ch}.dropped.{cause}", n))
    for cam, n in sorted(node.bad.items()):
        s.values.append(_kv(f"{cam}.rejected_messages", n))
    window = node.error_rate.window  # rejections and losses warn while recent, as failed sets do
    bad = [cam for cam, n in sorted(node.bad.items()) if _recent(node, ("bad", cam), n, window)]
    lost = []
    for link in getattr(node, "links", {}).values():  # QoS and transport losses per camera topic
        s.values.append(_kv(f"{link.channel}.qos", f"{link.reliability} ({link.why})"))
        if link.lost:
            s.values.append(_kv(f"{link.channel}.lost_in_transport", link.lost))
            if _recent(node, ("lost", link.topic), link.lost, window):
                lost.append(link.topic)
    s.values.append(_kv("set_rate_hz", node.set_rate.rate()))
    s.values.append(_kv("time_went_back", sync.jumps))  # restarts of the synchroniser (a bag looped)
    s.values.append(_kv("sync_slop_s", sync.slop_in_use_s))
    s.values.append(_kv("sync_slop_source", sync.slop_source))  # set, auto (from the rate) or fallback
    topics = {link.channel: link.topic for link in getattr(node, "links", {}).values()}
    never = [topics.get(ch, ch) for ch, st in sync.stats.items() if st.received == 0]
    arriving = any(m.recent() for m in node.rates.values())
    silent = sync.sets_emitted and not arriving
    # messages that arrive and form no set: what the synchroniser dropped them for since the last report
    drops = Counter()
    for ch, st in sync.stats.items():
        drops.update(st.drops)
    fresh = drops - node.sync_drops_reported
    node.sync_drops_reported = drops
    # no set for longer than the windows, and than three frame periods of the slowest camera (slow rigs)
    periods = [p for p in (sync.period_s(c) for c in sync.channels) if p]
    quiet = max(node.set_rate.window, 3 * max(periods, default=0.0))
    unformed = arriving and not never and fresh and node.set_rate.since_last() > quiet
    if never:  # what is awaited, by topic: a camera that never published is not "ok"
        s.level = WARN
        s.message = f"waiting for the first message on {', '.join(never[:4])}" + (
            f" and {len(never) - 4} more" if len(never) > 4 else "")
        qos = [f"{link.topic}: {link.qos_problem}" for link in getattr(node, "links", {}).values()
               if link.qos_problem and link.topic in never]
        if qos:  # why they never will
            s.message += f" ({qos[0]}" + (f"; and {len(qos) - 1} more such topic(s))" if len(qos) > 1 else ")")
        gone = [ch for ch, st in sync.stats.items() if st.received == 0 and ch in dead]
        if gone and len(gone) == len(never):  # timed out, while the others' sets are carved
            s.message += f": {node.without_a_camera(gone)}"
    elif dead:
        s.level = WARN
        s.message = (f"no messages from {', '.join(dead)} for over {node.params.camera_timeout} s: "
                     f"{node.without_a_camera(dead)}")
    elif bad:
        s.level, s.message = WARN, f"rejected messages from {', '.join(bad)} in the last {window:g} s"
    elif lost:
        s.level, s.message = WARN, f"messages lost in transport on {', '.join(sorted(lost))} in the last {window:g} s"
    elif silent:
        s.level = WARN
        s.message = f"no camera message for over {node.rates[node.rig.names[0]].window:g} s (stream paused?)"
    elif unformed:
        s.level = WARN
        why = ", ".join(f"{n} {cause}" for cause, n in fresh.most_common())
        off = sync.off_clock(node.camera_of)
        s.message = (f"camera messages arrive but form no frame set ({why} since the last report)"
                     + (f": {STALE_HINT}" if fresh.most_common(1)[0][0] == "stale" else f": {off}" if off else ""))
    arr.status.append(s)

    r = DiagnosticStatus(name=f"{name}: reconstruction", hardware_id=node.rig.source)
    r.level = OK if node.state == "ok" else WARN
    r.message = node.state
    # nothing published for longer than the window and than three sets' carving (a slow method is busy)
    carving = node.timing["total"].summary()
    quiet = max(node.out_rate.window, 3 * (carving["median"] if carving["n"] else 0.0))
    since = node.out_rate.since_last()
    if r.level == OK and node.set_rate.recent() and since > quiet:
        r.level = WARN
        r.message = (f"frame sets are formed but none was published in the last "
                     f"{since if since < float('inf') else quiet:.3g} s"
                     + (f" (dropped: {', '.join(f'{c} {n}' for c, n in sorted(node.drops.items()))})"
                        if node.drops else " (still carving the first: numba compiling? see the log)"))
    r.values.append(_kv("processed", node.processed))
    r.values.append(_kv("output_rate_hz", node.out_rate.rate()))
    r.values.append(_kv("occupied_voxels", node.occupied))
    r.values.append(_kv("method", node.params.method))
    for key, value in node.photo_last.items():  # what the photo method did in the last frame set
        r.values.append(_kv(f"photo.{key}", value))
    r.values.append(_kv("dynamic", node.params.dynamic))
    for key, value in node.seeding.items():  # moving scenes: seeding from the previous frame set
        r.values.append(_kv(f"seed.{key}", value))
    for cause, n in sorted(node.drops.items()):
        r.values.append(_kv(f"dropped.{cause}", n))
    for key, samples in node.timing.items():
        sm = samples.summary()
        if sm["n"]:
            r.values.append(_kv(f"{key}_ms.median", 1e3 * sm["median"]))
            r.values.append(_kv(f"{key}_ms.max", 1e3 * sm["max"]))
            if key == "latency":
                r.values.append(_kv("latency_ms.p99", 1e3 * sm["p99"]))
    lag = node.timing["latency"].summary()
    if r.level == OK and lag["n"] and abs(lag["median"]) > STAMP_LAG_S:
        # a recording replayed with its own stamps (replay, `ros2 bag play` without --clock), or a camera
        # clock that is off: the latency then measures that, not the node
        r.message += (f" (frame set stamps are {lag['median']:.3g} s {'behind' if lag['median'] > 0 else 'ahead of'} "
                      f"the node's clock: latency_ms measures that)")
    # sets come faster than they carve (while they come: a stream that stopped is not overloaded)
    busy, formed, rate = node.busy_rate.recent(), node.formed_rate.recent(), node.set_rate.rate()
    if r.level == OK and busy and rate > 0 and busy > OVERLOAD_SHARE * formed:
        carving = node.timing["total"].summary()
        workers = max(len(getattr(node, "_workers", ())), 1)
        each = f" on each of {workers} workers" if workers > 1 else ""
        r.level = WARN
        r.message = (f"overloaded: {busy} of {formed} frame sets formed in the last {node.busy_rate.window:g} s "
                     f"dropped, every worker busy; a set takes "
                     f"{1e3 * carving['median'] if carving['n'] else float('nan'):.1f} ms to carve{each}, against "
                     f"{1e3 / rate:.1f} ms between sets: lower the rate, resolution or cameras, or a cheaper method")
    if r.level == OK and node.carved_without:  # a camera silent, or every message of it rejected
        r.level = WARN
        r.message = (f"carving with {len(node.rig.names) - len(node.carved_without)} of {len(node.rig.names)} "
                     f"cameras: without {', '.join(node.carved_without)} (silent, or its messages rejected: see "
                     f"the synchronisation status and the log)")
    r.values.append(_kv("carved_without", ", ".join(node.carved_without)))
    for f in node.findings:  # degenerate inputs or result of the last frame set, each naming its camera
        r.values.append(_kv(f"warning.{f.cause}" + (f".{f.camera}" if f.camera else ""), f.text))
    if node.findings and r.level == OK:
        r.level, r.message = WARN, "; ".join(f.text for f in node.findings[:2])
    errors = node.error_rate.recent()
    r.values.append(_kv(f"errors_last_{node.error_rate.window:g}s", errors))
    if errors:  # a rate, not the total: a node that recovered is OK again
        r.level = ERROR
        r.message = f"{errors} frame set(s) failed in the last {node.error_rate.window:g} s (see the log)"
    arr.status.append(r)
    return arr

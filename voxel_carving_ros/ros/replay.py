"""Replay a bag: publish its messages with their original timing (or as fast as consumers take them).

Messages go out as the CDR bytes stored in the bag (Publisher.publish takes serialised messages),
each checked once by deserialising it, so a damaged message is reported and skipped, not sent.
"""
from __future__ import annotations

import math
import time

import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from ..bag import BagContents, read_bag
from ..errors import InputError
from ..progress import Progress
from .msgtypes import message_class, qos_from_metadata


def topic_problem(name: str) -> str | None:
    """Why `name` is not a valid ROS topic name (rclpy's own check, in one line), None when it is."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_topic_name import validate_topic_name

    try:
        validate_topic_name(name)
    except InvalidTopicNameException as e:
        return str(e).splitlines()[0].removeprefix("Invalid topic name: ").rstrip(":")
    return None


def parse_remaps(items) -> dict:
    out = {}
    for item in items or []:
        if ":=" not in item:
            raise InputError(f"--remap: expected FROM:=TO, got {item!r}")
        a, b = (part.strip() for part in item.split(":=", 1))
        for name in (a, b):
            why = topic_problem(name)
            if why:
                raise InputError(f"--remap {item!r}: {name!r} is not a valid topic name ({why})")
        out[a] = b
    return out


def wait_for_subscribers(publishers, timeout: float, settle: float = 0.5) -> int:
    """Spin until some publisher has a subscriber and no subscriber was added for `settle` seconds, or
    `timeout` passed: discovery goes on while the count grows (a recorder that subscribes every topic
    at once matches before a node does), and a topic nobody subscribes to (CameraInfo for a rig with
    intrinsics) must not hold the replay up. Returns how many topics have subscribers: messages sent
    before discovery matched them would be lost."""
    end = time.monotonic() + timeout
    total, since = -1, time.monotonic()
    while time.monotonic() < end:
        counts = [p.get_subscription_count() for p in publishers]
        if sum(counts) != total:
            total, since = sum(counts), time.monotonic()
        elif total > 0 and time.monotonic() - since >= settle:
            return sum(c > 0 for c in counts)
        time.sleep(0.05)  # the graph is updated by the middleware's threads: nothing to spin
    return sum(p.get_subscription_count() > 0 for p in publishers)


def replay(path, rate: float = 1.0, fast: bool = False, loop: bool = False, topics=None, remap=None,
           delay: float = 5.0, report=print, context=None, stop=lambda: False) -> dict:
    """Publish the bag; returns per-topic counts, and `interrupted`: Ctrl-C ended it (the counts are what
    was published until then). `stop()` ends a loop too. `delay`: at most this many seconds waiting for
    subscribers before the first message (wait_for_subscribers)."""
    if not fast and not (math.isfinite(rate) and rate > 0):
        raise InputError(f"--rate: must be a finite number > 0, got {rate}")
    if not (math.isfinite(delay) and delay >= 0):
        raise InputError(f"--delay: must be a finite number >= 0 seconds, got {delay}")
    remap = remap or {}
    own = context is None
    ctx = context or Context()
    if own:
        rclpy.init(context=ctx, args=[])  # the command's own options are not ROS arguments (--remap's a:=b)
    node = Node("voxel_carving_replay", context=ctx)
    pubs, skipped, sent, bad = {}, {}, {}, {}
    interrupted = False
    try:
        contents = BagContents()
        total = 0
        # first pass: channels and counts (cheap: no decompression of messages we skip? all are read)
        for bm in read_bag(path, topics=topics, contents=contents):
            total += 1
        for line in contents.problems:
            report(line)
        in_bag = sorted({ch.topic for ch in contents.channels.values()})
        for option, asked in (("--topics", topics or []), ("--remap", remap)):
            missing = [t for t in asked if t not in in_bag]
            if missing:  # a typo would replay nothing (or not rename) and say nothing
                raise InputError(f"{option}: {', '.join(missing)} not in {path} (its topics: "
                                 f"{', '.join(in_bag) or 'none'})")
        for ch in contents.channels.values():
            if topics is not None and ch.topic not in topics:
                continue
            schema = contents.schemas.get(ch.schema_id)
            tname = schema.name if schema else ""
            cls = message_class(tname) if ch.message_encoding == "cdr" else None
            if cls is None:
                skipped[ch.topic] = f"type {tname or '?'} ({ch.message_encoding}) not available here"
                report(f"{ch.topic}: {skipped[ch.topic]}; not replayed")
                continue
            pubs[ch.topic] = (node.create_publisher(cls, remap.get(ch.topic, ch.topic),
                                                    qos_from_metadata(ch.metadata.get("offered_qos_profiles"))), cls)
        if not wait_for_subscribers([p for p, _ in pubs.values()], delay) and pubs:
            report(f"no subscriber on any of the {len(pubs)} topics after {delay:g} s; replaying anyway")
        bar = Progress(total, "replay")
        try:
            _publish(path, topics, pubs, rate, fast, loop, stop, report, bar, sent, bad)
        except KeyboardInterrupt as e:  # the user's way to end a replay: what was published is the result
            if type(e) is not KeyboardInterrupt:  # SIGTERM (the CLI's Terminated): a supervisor's stop, no success
                raise
            interrupted = True
    finally:
        node.destroy_node()
        if own:
            rclpy.shutdown(context=ctx)
    return {"sent": sent, "skipped": skipped, "bad": bad, "interrupted": interrupted}


def _publish(path, topics, pubs, rate, fast, loop, stop, report, bar, sent, bad) -> None:
    """replay's passes over the bag: each message in its timing (or as fast as acknowledged), counted
    in `sent`; those that do not deserialize counted in `bad` and skipped."""
    while True:
        t_wall0, t_bag0, n = time.monotonic(), None, 0
        before = sum(sent.values())
        for bm in read_bag(path, topics=topics):
            if stop():
                return
            n += 1
            entry = pubs.get(bm.topic)
            if entry is None:
                continue
            pub, cls = entry
            try:
                deserialize_message(bm.data, cls)
            except Exception as e:  # noqa: BLE001
                bad[bm.topic] = bad.get(bm.topic, 0) + 1
                if bad[bm.topic] == 1:
                    report(f"{bm.topic}: message at {bm.log_time} ns does not deserialize ({e}); skipped")
                continue
            if not fast:
                t_bag0 = bm.log_time if t_bag0 is None else t_bag0
                due = t_wall0 + (bm.log_time - t_bag0) / 1e9 / rate
                # in slices: a Ctrl-C or SIGTERM that the middleware's thread took (not the main thread) only
                # raises here between them; one long sleep held the signal off until the next message
                while (wait := due - time.monotonic()) > 0:
                    time.sleep(min(wait, 0.1))
            pub.publish(bm.data)
            if fast:
                # as fast as the consumers take them: a reliable topic waits for its
                # subscribers' acknowledgement (best-effort ones return at once)
                pub.wait_for_all_acked(Duration(seconds=5))
            sent[bm.topic] = sent.get(bm.topic, 0) + 1
            bar.update(n)
        if not loop:
            break
        if sum(sent.values()) == before:  # a pass that published nothing would be repeated at full speed, forever
            report(f"{path}: --loop: a pass over the bag published nothing (every message skipped); stopped")
            break

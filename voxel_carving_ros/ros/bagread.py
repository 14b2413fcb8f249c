"""Decoded messages from a bag: CDR through the installed message classes, else the bag's own schema.

`iter_decoded` wraps bag.read_bag (which deals with damaged files) and turns each message into a
ROS message: with the installed Python class (rclpy.serialization) when there is one and its type
hash agrees with the channel's, else with mcap_ros2's decoder built from the embedded `ros2msg`
schema (a dynamic object with the same fields). Whatever cannot be decoded is skipped and
reported, one line per topic and reason, with a count; so are the container's own problems.
"""
from __future__ import annotations

from rclpy.serialization import deserialize_message

from ..bag import BagContents, BagMessage, _why, read_bag, type_hash
from .msgtypes import message_class


class _Decoders:
    """One decoder per channel: (function, None) or (None, why it cannot be decoded)."""

    def __init__(self):
        self._by_channel: dict = {}
        self._factory = None

    def get(self, bm: BagMessage):
        key = bm.channel.id
        if key not in self._by_channel:
            self._by_channel[key] = self._make(bm)
        return self._by_channel[key]

    def _embedded(self, bm: BagMessage):
        if self._factory is None:
            from mcap_ros2.decoder import DecoderFactory

            self._factory = DecoderFactory()
        try:
            fn = self._factory.decoder_for("cdr", bm.schema)
        except Exception as e:  # noqa: BLE001 (a schema text that does not parse)
            return None, f"its embedded schema {bm.schema.name!r} does not parse ({_why(e)})"
        return (fn, None) if fn else (None, "its embedded schema cannot be used")

    def _make(self, bm: BagMessage):
        enc = bm.channel.message_encoding
        if enc != "cdr":
            return None, f"message encoding {enc!r} is not CDR"
        cls = message_class(bm.type_name) if bm.type_name else None
        has_schema = bm.schema is not None and bm.schema.encoding == "ros2msg" and bm.schema.data
        if cls is not None:
            theirs = bm.channel.metadata.get("topic_type_hash", "")
            ours = type_hash(bm.type_name) if theirs else ""
            if not (theirs and ours and theirs != ours and has_schema):
                return (lambda data: deserialize_message(data, cls)), None
            # recorded with another definition of the type: the bag's own schema describes the bytes
        if has_schema:
            return self._embedded(bm)
        what = bm.type_name or "(no type name)"
        senc = bm.schema.encoding if bm.schema is not None else "none"
        return None, f"type {what} is not installed and the bag has no ros2msg schema for it (schema encoding {senc!r})"


def iter_decoded(path, topics=None, report=print, contents: BagContents | None = None):
    """Yield (BagMessage, ros_message) for every message of `path` that decodes.

    `report(line)` gets each problem once, in one line: the reader's (damaged chunks, a cut-off
    end, ...) as they are found, and at the end one line per topic and reason for the messages that
    could not be decoded (with how many, and the first one's log time and error). All lines also
    end up in `contents.problems`.
    """
    contents = contents if contents is not None else BagContents()
    decoders = _Decoders()
    failed: dict = {}  # (topic, reason) -> [count, first log time, first error, type name]
    shown = 0

    def flush():
        nonlocal shown
        while shown < len(contents.problems):
            report(contents.problems[shown])
            shown += 1

    try:
        for bm in read_bag(path, topics=topics, contents=contents):
            if shown < len(contents.problems):
                flush()
            fn, reason = decoders.get(bm)
            err = None
            if fn is not None:
                try:
                    msg = fn(bm.data)
                except Exception as e:  # noqa: BLE001 (bytes that are not this type's CDR)
                    reason, err = "does not deserialize", _why(e)
            if reason is not None:
                entry = failed.setdefault((bm.topic, reason), [0, bm.log_time, err, bm.type_name])
                entry[0] += 1
                continue
            yield bm, msg
    finally:
        for (topic, reason), (n, t, err, tname) in failed.items():
            what = f"{n} message{'s' if n != 1 else ''}"
            if reason == "does not deserialize":
                verb = "does" if n == 1 else "do"
                line = (f"{path}: topic {topic}: {what} {verb} not deserialize as {tname or '?'} "
                        f"(first at log time {t} ns: {err}); skipped")
            else:
                line = f"{path}: topic {topic}: {reason}; its {what} are not decoded"
            contents.problems.append(line)
        flush()

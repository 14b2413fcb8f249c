"""QoS of camera topics: the profile, and subscriptions that follow their publishers' reliability.

A reliable subscriber never matches a best-effort publisher, and a best-effort subscriber takes a
reliable publisher's messages without its retransmissions. With image_reliability `auto` each
camera topic is subscribed as its publishers offer (as `ros2 bag record` picks QoS), and remade when
that changes; carver_node and silhouette_node share this.
"""
from __future__ import annotations

from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidHandle
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..params import CarverParams

NO_PUBLISHER = "auto: no publisher yet"
PUBLISHER_GONE = "auto: no publisher now"  # after one was seen (a replay that ended): the reliability is kept


def camera_qos(p: CarverParams, reliability: str | None = None, publisher: bool = False) -> QoSProfile:
    """Camera-topic QoS: keep_last image_qos_depth, `reliability` (default: the parameter's). `auto`
    subscribes best effort (it matches every publisher) and publishes reliable (every subscriber
    matches it); CameraLink resolves auto per topic from its publishers."""
    rel = reliability or p.image_reliability
    if rel == "auto":
        rel = "reliable" if publisher else "best_effort"
    policy = ReliabilityPolicy.RELIABLE if rel == "reliable" else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=p.image_qos_depth, reliability=policy)


class CameraLink:
    """One camera topic's subscription and the reliability it was made with, and the messages the
    transport reported lost on it (set by the node's message_lost callback)."""

    def __init__(self, channel: str, topic: str, cls, callback, raw: bool = False, taker=None):
        self.channel, self.topic, self.cls, self.callback, self.raw = channel, topic, cls, callback, raw
        self.taker = taker  # a taker.Taker that serves the subscription (None: the executor)
        self.event_callbacks = None
        self.sub = None
        self.reliability, self.why = "", ""
        self.lost = 0
        self.qos_problem = ""  # why its publishers can never reach it ('' when none)
        self.seen = False  # a publisher was seen on the topic

    def wanted(self, node, setting: str) -> tuple[str, str]:
        """The reliability to subscribe with, and why."""
        if setting != "auto":
            return setting, "image_reliability"
        pubs = node.get_publishers_info_by_topic(self.topic)
        if not pubs:
            if self.seen:
                return self.reliability, f"{PUBLISHER_GONE}, {self.reliability} kept"
            return self.reliability or "best_effort", NO_PUBLISHER
        self.seen = True
        n = sum(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        if n == len(pubs):
            return "reliable", f"auto: {n} reliable publisher{'s' * (n > 1)}"
        return "best_effort", f"auto: {len(pubs) - n} best-effort publisher{'s' * (len(pubs) - n > 1)}"

    def follow(self, node, p: CarverParams) -> None:
        """(Re)make the subscription when the reliability it should have changed (logged)."""
        rel, self.why = self.wanted(node, p.image_reliability)
        if rel == self.reliability:
            return
        if self.sub is not None:
            if self.taker is not None:
                self.taker.remove(self.sub)
            node.destroy_subscription(self.sub)
        self.reliability = rel
        self.sub = node.create_subscription(self.cls, self.topic, self.callback, camera_qos(p, rel), raw=self.raw,
                                            event_callbacks=self.event_callbacks,
                                            callback_group=None if self.taker is None else self.taker.group)
        if self.taker is not None:
            self.taker.add(self.sub)
        node.get_logger().info(f"{self.topic}: subscribed {rel} ({self.why})")

    def incompatible(self, node) -> int:
        """Publishers this (reliable) subscription can never match: best-effort ones."""
        if self.reliability != "reliable":
            return 0
        return sum(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                   for p in node.get_publishers_info_by_topic(self.topic))

    def other_transport(self, node) -> tuple[str, str] | None:
        """(topic, transport) of this topic's other transport (`/cam0/image_raw/compressed` for
        `/cam0/image_raw`, or the reverse) where it has publishers and this topic none: a silent
        subscription's likely cause (image_transport or mask_transport set to the other one); None
        otherwise (a driver publishing both, image_transport's way, that has sent nothing yet)."""
        raw = self.topic[:-len("/compressed")] if self.topic.endswith("/compressed") else None
        other = raw if raw is not None else self.topic + "/compressed"
        try:
            published = node.count_publishers(other) > 0 and node.count_publishers(self.topic) == 0
        except (InvalidHandle, RCLError):  # a graph query while the node shuts down: no hint
            return None
        return (other, "raw" if raw is not None else "compressed") if published else None

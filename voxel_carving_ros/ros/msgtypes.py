"""Message classes by name, type names of classes, and QoS to and from rosbag2's metadata.

(rosidl_runtime_py is not on pip; this is the small piece of it we need.)
"""
from __future__ import annotations

import importlib

import yaml
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag import qos_yaml


def message_class(type_name: str):
    """`sensor_msgs/msg/Image` -> the Python class, or None when that package is not installed."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        return None
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError):
        return None


def type_name(msg_or_class) -> str:
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def qos_metadata(qos: QoSProfile) -> str:
    """offered_qos_profiles YAML for a profile."""
    rel = "best_effort" if qos.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
    dur = "transient_local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile"
    hist = "keep_all" if qos.history == HistoryPolicy.KEEP_ALL else "keep_last"
    return qos_yaml(rel, dur, qos.depth, hist)


def qos_from_metadata(text: str | None, default_depth: int = 10) -> QoSProfile:
    """The first offered profile of a channel (Jazzy string enums or older integer enums)."""
    qos = QoSProfile(depth=default_depth)
    try:
        profiles = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        profiles = None
    if not profiles or not isinstance(profiles, list) or not isinstance(profiles[0], dict):
        return qos
    p = profiles[0]
    rel, dur = str(p.get("reliability", "reliable")).lower(), str(p.get("durability", "volatile")).lower()
    qos.reliability = ReliabilityPolicy.BEST_EFFORT if rel in ("best_effort", "2") else ReliabilityPolicy.RELIABLE
    qos.durability = DurabilityPolicy.TRANSIENT_LOCAL if dur in ("transient_local", "1") else DurabilityPolicy.VOLATILE
    depth = p.get("depth")
    if isinstance(depth, int) and depth > 0:
        qos.depth = depth
    return qos

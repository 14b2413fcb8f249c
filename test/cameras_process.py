#!/usr/bin/env python3
"""A camera rig in a process of its own: publishes a capture's frames (rgb8 Image, and mono8 masks with
--masks) on every camera at --rate Hz for --seconds, stamped now, and listens to the carver's clouds
and /diagnostics. Prints one JSON line at the end: sets published, clouds received with their
stamp-to-arrival latency (this process's clock, which stamped them), and the node's last diagnostics.

Used by bench_node.py --cross-process (the node is `python -m voxel_carving_ros.ros.carver_node` in a
third process); run it by hand against a node of your own the same way.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.ros.convert import mono_to_image_msg, rgb_to_image_msg  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("capture")
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--masks", action="store_true")
    ap.add_argument("--reliability", choices=("reliable", "best_effort"), default="reliable")
    ap.add_argument("--depth", type=int, default=5)
    ap.add_argument("--ready-timeout", type=float, default=300.0)
    ap.add_argument("--qos-nodes", type=int, default=1,
                    help="wait until this many nodes report the QoS of their camera subscriptions as settled")
    args = ap.parse_args()
    cap = Capture(args.capture)
    rclpy.init()
    node = Node("cameras")
    rel = ReliabilityPolicy.RELIABLE if args.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=args.depth, reliability=rel)
    names = cap.rig.names
    image_pubs = [node.create_publisher(Image, f"/{c}/image_raw", qos) for c in names]
    mask_pubs = [node.create_publisher(Image, f"/{c}/mask", qos) for c in names] if args.masks else []
    frames = [([rgb_to_image_msg(cap.image(c, f)) for c in names],
               [mono_to_image_msg(cap.mask(c, f)) for c in names] if args.masks else []) for f in cap.frames]
    arrivals, diagnostics = [], []

    def on_cloud(msg):
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        arrivals.append((stamp, node.get_clock().now().nanoseconds))

    node.create_subscription(PointCloud2, "/voxel_carver/occupancy", on_cloud,
                             QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    latest: dict = {}  # status name -> {key: value}, the newest of each node

    def on_diagnostics(msg):
        diagnostics.append(msg)
        for st in msg.status:
            latest[st.name] = {kv.key: kv.value for kv in st.values}

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 50)

    def spin_until(cond, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not cond():
            rclpy.spin_once(node, timeout_sec=0.05)
        return cond()

    def settled():
        # the node's subscriptions match ours and have taken their QoS from us (image_reliability auto
        # remakes a subscription once it sees the publisher; what is sent before that may be lost)
        if not all(p.get_subscription_count() > 0 for p in image_pubs + mask_pubs):
            return False
        qos = {name: [v for k, v in values.items() if k.endswith(".qos")] for name, values in latest.items()}
        qos = {name: q for name, q in qos.items() if q}
        return len(qos) >= args.qos_nodes and not any("no publisher yet" in v for q in qos.values() for v in q)

    since = [None]

    def settled_for_a_second():
        # a remade subscription is a new reader that discovery has yet to match: hold the state 1 s
        if not settled():
            since[0] = None
            return False
        since[0] = since[0] or time.monotonic()
        return time.monotonic() - since[0] >= 1.0

    ready = spin_until(settled_for_a_second, args.ready_timeout)
    if not ready:
        print(json.dumps({"error": "the carver did not come up (no matched subscriptions or diagnostics)"}))
        return 1
    print("ready", flush=True)  # the orchestrator samples the node's CPU from here on
    stamps = []
    period = 1.0 / args.rate
    t0 = time.monotonic()
    n = 0
    while n < int(args.seconds * args.rate):
        due = t0 + n * period
        while time.monotonic() < due:
            rclpy.spin_once(node, timeout_sec=max(0.0, min(due - time.monotonic(), 0.005)))
        images, masks = frames[n % len(frames)]
        stamp = node.get_clock().now()
        for pubs, msgs in ((image_pubs, images), (mask_pubs, masks)):
            for pub, msg in zip(pubs, msgs):
                msg.header.stamp = stamp.to_msg()
                pub.publish(msg)
        stamps.append(stamp.nanoseconds)
        n += 1
    sent = set(stamps)
    # drain: what is still in flight arrives within a few frame periods
    spin_until(lambda: len({s for s, _ in arrivals} & sent) >= len(sent), 3.0)
    n_diag = len(diagnostics)  # then the diagnostics that follow the last cloud (about 1 Hz)
    spin_until(lambda: len(diagnostics) > n_diag, 3.0)
    print("done", flush=True)
    t_first = stamps[0] if stamps else 0
    by_minute: dict = {}
    for s, a in arrivals:
        if s in sent:
            by_minute.setdefault(int((s - t_first) // 60_000_000_000), []).append((a - s) / 1e6)
    latency = sorted((a - s) / 1e6 for s, a in arrivals if s in sent)
    got = {s for s, _ in arrivals}
    missing_s = [round((s - t_first) / 1e9, 2) for s in stamps if s not in got]  # when the lost sets were sent
    diag = latest
    minutes = [{"minute": m, "clouds": len(v), "median_ms": sorted(v)[len(v) // 2], "max_ms": max(v)}
               for m, v in sorted(by_minute.items())]
    print(json.dumps({"published": len(stamps), "clouds": len(latency), "latency_ms": latency, "minutes": minutes,
                      "missing_s": missing_s, "wall": time.monotonic() - t0, "diagnostics": diag}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Launch-free ROS test helpers: private contexts, a capture publisher, spinning until a condition."""
from __future__ import annotations

import os
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")  # also set by conftest.py; here for scripts

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.ros.convert import camera_info_msg, mono_to_image_msg, rgb_to_image_msg  # noqa: E402


class RosEnv:
    """A private context with an executor; nodes added here talk only to each other."""

    def __init__(self):
        self.context = Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, cond, timeout: float = 10.0, step: float = 0.01) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=step)
        return cond()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self):
        for n in self.nodes:
            self.executor.remove_node(n)
            n.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)


def header(stamp_ns: int, frame_id: str = "camera") -> Header:
    h = Header(frame_id=frame_id)
    h.stamp.sec, h.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return h


class CapturePublisher:
    """Publishes a capture's frames (Image + CameraInfo per camera) with chosen stamps."""

    def __init__(self, node, capture: Capture, qos=qos_profile_sensor_data, with_info: bool = True):
        self.node, self.cap = node, capture
        self.image_pubs = {c.name: node.create_publisher(Image, c.image_topic or f"/{c.name}/image_raw", qos)
                           for c in capture.rig.cameras}
        self.info_pubs = {c.name: node.create_publisher(CameraInfo, c.camera_info_topic or f"/{c.name}/camera_info",
                                                        qos) for c in capture.rig.cameras} if with_info else {}
        self.cache = {}
        self.qos, self.mask_pubs = qos, {}

    def image(self, cam: str, frame: str) -> np.ndarray:
        key = (cam, frame)
        if key not in self.cache:
            self.cache[key] = self.cap.image(cam, frame)
        return self.cache[key]

    def publish(self, frame: str, stamp_ns: int, cameras=None, encoding="rgb8", jitter=None, masks=False,
                images=None):
        """masks: also each camera's mask (mono8) on its mask_topic (default /<camera>/mask); images: the
        cameras whose image goes out (default: every one published)."""
        for c in self.cap.rig.cameras:
            if cameras is not None and c.name not in cameras:
                continue
            s = stamp_ns + (jitter or {}).get(c.name, 0)
            h = header(s, c.name)
            if c.name in self.info_pubs:
                self.info_pubs[c.name].publish(camera_info_msg(c, h))
            if images is None or c.name in images:
                self.image_pubs[c.name].publish(rgb_to_image_msg(self.image(c.name, frame), h, encoding))
            if masks:
                if c.name not in self.mask_pubs:
                    self.mask_pubs[c.name] = self.node.create_publisher(Image, c.mask_topic or f"/{c.name}/mask",
                                                                        self.qos)
                self.mask_pubs[c.name].publish(mono_to_image_msg(self.cap.mask(c.name, frame), h))


def pose_only_rig(cap_dir, tmp_path):
    """The capture's rig without intrinsics: they are to come from CameraInfo."""
    import yaml

    rig = yaml.safe_load((cap_dir / "rig.yaml").read_text())
    for c in rig["cameras"]:
        for k in ("K", "D", "width", "height"):
            c.pop(k, None)
    rig_file = tmp_path / "pose_only.yaml"
    rig_file.write_text(yaml.safe_dump(rig))
    return rig_file


def shell_of(occ: np.ndarray) -> np.ndarray:
    """The occupied voxels with an empty 6-neighbour (the grid's outside empty): plain numpy, for tests
    that check surface colours without the kernels' own surface rule."""
    pad = np.pad(occ.astype(bool), 1)
    inner = (pad[:-2, 1:-1, 1:-1] & pad[2:, 1:-1, 1:-1] & pad[1:-1, :-2, 1:-1] & pad[1:-1, 2:, 1:-1]
             & pad[1:-1, 1:-1, :-2] & pad[1:-1, 1:-1, 2:])
    return occ.astype(bool) & ~inner

"""The live carver node end to end, in-process: capture frames in, occupancy out, against truth."""
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ros_util import CapturePublisher, RosEnv, header  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.metrics import compare, resample  # noqa: E402
from voxel_carving_ros.ros.carver_node import CarverNode  # noqa: E402
from voxel_carving_ros.ros.convert import read_pointcloud2  # noqa: E402


@pytest.fixture
def env():
    e = RosEnv()
    yield e
    e.close()


def make_node(env, cap_dir, threaded=True, **params):
    overrides = [Parameter("rig_file", value=str(cap_dir / "rig.yaml")),
                 Parameter("silhouettes", value=params.pop("silhouettes", "background")),
                 Parameter("background_dir", value=str(cap_dir / "background"))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return env.add(CarverNode(context=env.context, parameter_overrides=overrides, threaded=threaded))


def occupancy_from_cloud(msg, grid):
    xyz, _ = read_pointcloud2(msg)
    ijk, inside = grid.index_of(xyz)
    occ = np.zeros(grid.shape, np.uint8)
    occ[tuple(ijk[inside].T)] = 1
    return occ


def test_end_to_end_against_truth(env, synth_capture):
    cap_dir = synth_capture("moving", n_cameras=5, frames=3)
    cap = Capture(cap_dir)
    node = make_node(env, cap_dir, output_voxels="all", resolution=64)
    tester = env.add(Node("tester", context=env.context))
    got = []
    tester.create_subscription(PointCloud2, "/voxel_carver/occupancy", got.append, 10)
    pub = CapturePublisher(tester, cap)
    env.spin_for(0.2)  # discovery
    for i, frame in enumerate(cap.frames):
        pub.publish(frame, 10**9 + i * 33_000_000)
        assert env.spin_until(lambda: len(got) > i, timeout=10), f"no cloud for frame {frame}"
    for i, frame in enumerate(cap.frames):
        msg = got[i]
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == 10**9 + i * 33_000_000
        assert msg.header.frame_id == "world"
        truth, tgrid, extra = cap.truth(frame)
        grid = node._reconstructor(tuple(cap.rig.names)).grid
        m = compare(occupancy_from_cloud(msg, grid), resample(extra["visual_hull"], tgrid, grid))
        assert m["iou"] > 0.95, (frame, m)

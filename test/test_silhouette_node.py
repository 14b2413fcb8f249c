"""Scale-out pair in one process: silhouette_node per camera -> masks -> carver with mask_topic."""
import numpy as np
import pytest

pytest.importorskip("rclpy")

import yaml  # noqa: E402
from ros_util import CapturePublisher  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Image, PointCloud2  # noqa: E402

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.metrics import compare, resample  # noqa: E402
from voxel_carving_ros.ros.carver_node import CarverNode  # noqa: E402
from voxel_carving_ros.ros.silhouette_node import SilhouetteNode  # noqa: E402
from test_carver_node import occupancy_from_cloud  # noqa: E402


@pytest.mark.parametrize("transport", ["raw", "compressed"])
def test_silhouette_nodes_feed_mask_topic_carver(env, synth_capture, tmp_path, transport):
    cap_dir = synth_capture("moving", n_cameras=4, frames=2)
    cap = Capture(cap_dir)
    # the carver reads masks from each silhouette node, and quarter-size colour from its ~/colour
    rig = yaml.safe_load((cap_dir / "rig.yaml").read_text())
    for c in rig["cameras"]:
        c["mask_topic"] = f"/{c['name']}/mask"
        c["image_topic"] = f"/sil_{c['name']}/colour"
    carver_rig = tmp_path / "carver_rig.yaml"
    carver_rig.write_text(yaml.safe_dump(rig))
    for c in cap.rig.names:
        env.add(SilhouetteNode(f"sil_{c}", context=env.context, parameter_overrides=[
            Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter("camera", value=c),
            Parameter("background_dir", value=str(cap_dir / "background")), Parameter("colour_scale", value=0.5)]))
    carver = env.add(CarverNode(context=env.context, threaded=False, parameter_overrides=[
        Parameter("rig_file", value=str(carver_rig)), Parameter("silhouettes", value="mask_topic"),
        Parameter("resolution", value=64), Parameter("output_voxels", value="all"),
        Parameter("mask_transport", value=transport), Parameter("image_transport", value=transport)]))
    tester = env.add(Node("tester", context=env.context))
    clouds, masks = [], []
    tester.create_subscription(PointCloud2, "/voxel_carver/occupancy", clouds.append, 10)
    tester.create_subscription(Image, "/cam0/mask", masks.append, qos_profile_sensor_data)  # best effort
    pub = CapturePublisher(tester, cap)
    env.spin_for(0.2)
    for i, frame in enumerate(cap.frames):
        pub.publish(frame, 10**9 + i * 33_000_000)
        assert env.spin_until(lambda: len(clouds) > i, timeout=10)
    m0 = masks[0]
    assert m0.encoding == "mono8" and (m0.width, m0.height) == (160, 120)
    assert set(np.frombuffer(bytes(m0.data), np.uint8)) <= {0, 255}
    grid = carver._reconstructor(tuple(cap.rig.names)).grid
    for i, frame in enumerate(cap.frames):
        truth = cap.truth(frame)
        m = compare(occupancy_from_cloud(clouds[i], grid), resample(truth[2]["visual_hull"], truth[1], grid))
        assert m["iou"] > (0.93 if transport == "raw" else 0.9), (frame, m)  # JPEG colour: same masks
    # colours came through the half-size colour images: the red ball is red
    from voxel_carving_ros.ros.convert import read_pointcloud2

    xyz, rgb = read_pointcloud2(clouds[0])
    assert rgb is not None and rgb.astype(int).sum() > 0


def test_silhouette_node_says_what_it_awaits(env, synth_capture):
    """No camera publishing: /diagnostics WARN naming the topic, not OK; then OK once images flow."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    cap_dir = synth_capture("moving", n_cameras=4, frames=2)
    cap = Capture(cap_dir)
    env.add(SilhouetteNode("sil_cam0", context=env.context, parameter_overrides=[
        Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter("camera", value="cam0"),
        Parameter("background_dir", value=str(cap_dir / "background")), Parameter("diagnostics_period", value=0.1)]))
    tester = env.add(Node("tester", context=env.context))
    diags, masks = [], []
    tester.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    tester.create_subscription(Image, "/cam0/mask", masks.append, qos_profile_sensor_data)
    assert env.spin_until(lambda: diags, timeout=5)
    s = diags[-1].status[0]
    assert s.level == DiagnosticStatus.WARN and s.message == "waiting for the first image on /cam0/image_raw"
    pub = CapturePublisher(tester, cap)
    env.spin_for(0.2)
    pub.publish(cap.frames[0], 10**9, cameras=["cam0"])
    assert env.spin_until(lambda: masks, timeout=5)
    diags.clear()
    assert env.spin_until(lambda: diags, timeout=5)
    s = diags[-1].status[0]
    assert s.level == DiagnosticStatus.OK and s.message == "ok"


def test_silhouette_node_says_when_its_background_does_not_fit(env, synth_capture, tmp_path):
    """A background of another size gives no masks: /diagnostics WARNs why, not 'ok'."""
    import cv2
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    cap_dir = synth_capture("moving", n_cameras=4, frames=2)
    cap = Capture(cap_dir)
    bg = tmp_path / "bg"
    bg.mkdir()
    cv2.imwrite(str(bg / "cam0.png"), np.zeros((60, 80, 3), np.uint8))  # half the camera's 160x120
    env.add(SilhouetteNode("sil_cam0", context=env.context, parameter_overrides=[
        Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter("camera", value="cam0"),
        Parameter("background_dir", value=str(bg)), Parameter("diagnostics_period", value=0.1)]))
    tester = env.add(Node("tester", context=env.context))
    diags = []
    tester.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    pub = CapturePublisher(tester, cap)
    assert env.spin_until(lambda: pub.image_pubs["cam0"].get_subscription_count(), timeout=5)
    pub.publish(cap.frames[0], 10**9, cameras=["cam0"])
    assert env.spin_until(lambda: diags and "no masks published" in diags[-1].status[0].message, timeout=5)
    s = diags[-1].status[0]
    assert s.level == DiagnosticStatus.WARN and s.message.startswith("the background is 80x60 but /cam0/image_raw")


def test_silhouette_node_takes_images_on_its_thread_and_learns_a_background(env, synth_capture, monkeypatch):
    """Images are taken, and masks made, on the node's own thread (vc_silhouette), not the executor's;
    ~/capture_background (served by the executor meanwhile) learns the empty scene from the next
    images, after which the masks match the capture's true silhouettes."""
    import threading

    from std_srvs.srv import Trigger

    from voxel_carving_ros import silhouette
    from voxel_carving_ros.ros.convert import rgb_to_image_msg
    from ros_util import header

    threads = set()
    subtract = silhouette.from_background

    def spy(*a, **kw):
        threads.add(threading.current_thread().name)
        return subtract(*a, **kw)

    monkeypatch.setattr(silhouette, "from_background", spy)
    cap_dir = synth_capture("moving", n_cameras=4, frames=2)
    cap = Capture(cap_dir)
    node = env.add(SilhouetteNode("sil_cam0", context=env.context, parameter_overrides=[
        Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter("camera", value="cam0"),
        Parameter("background_frames", value=3)]))
    threads.clear()  # the kernel's warm-up while the node was built
    tester = env.add(Node("tester", context=env.context))
    masks = []
    tester.create_subscription(Image, "/cam0/mask", masks.append, qos_profile_sensor_data)
    pub = tester.create_publisher(Image, "/cam0/image_raw", qos_profile_sensor_data)
    assert env.spin_until(lambda: pub.get_subscription_count(), timeout=5)
    cli = tester.create_client(Trigger, "/sil_cam0/capture_background")
    assert cli.wait_for_service(timeout_sec=5)
    fut = cli.call_async(Trigger.Request())
    assert env.spin_until(fut.done, timeout=5) and fut.result().success
    empty = cap.background("cam0")
    n = 0
    while node.background is None and n < 100:  # best effort: published again until 3 have arrived
        n += 1
        pub.publish(rgb_to_image_msg(empty, header(10**9 + n * 33_000_000)))
        env.spin_until(lambda: node.background is not None, timeout=0.05)
    assert node.background is not None, "no background learned"
    np.testing.assert_allclose(node.background.astype(int), empty.astype(int), atol=1)
    frame = cap.frames[1]

    def of_frame():  # the mask stamped as the frame (empty-scene images still queued give others)
        return [m for m in masks if m.header.stamp.sec == 2]

    for _ in range(50):
        pub.publish(rgb_to_image_msg(cap.image("cam0", frame), header(2 * 10**9)))
        if env.spin_until(of_frame, timeout=0.1):
            break
    got = of_frame()[0]
    m = np.frombuffer(bytes(got.data), np.uint8).reshape(got.height, got.width) > 0
    truth = cap.mask("cam0", frame) > 0
    assert (m & truth).sum() / (m | truth).sum() > 0.9
    assert threads == {"vc_silhouette"}
    node.destroy_node()
    assert not node._taker._thread.is_alive()


def test_each_camera_s_node_gets_a_name_of_its_own():
    """Two silhouette nodes started as the README says (-p camera:=...) were both /silhouette: their
    parameter services, ~/ topics and diagnostics collided. The default name is now silhouette_<camera>;
    without the camera on the command line (a params file) it stays silhouette, and __node:= names it
    either way (rcl applies the remap over it)."""
    from voxel_carving_ros.ros.silhouette_node import node_name_for

    assert node_name_for(["--ros-args", "-p", "rig_file:=r.yaml", "-p", "camera:=cam3"]) == "silhouette_cam3"
    assert node_name_for(["--ros-args", "--param", "camera:=left_1"]) == "silhouette_left_1"
    assert node_name_for(["--ros-args", "--params-file", "p.yaml"]) == "silhouette"
    assert node_name_for(["-p", "camera:=cam3"]) == "silhouette"  # not ROS arguments
    assert node_name_for(["--ros-args", "-p", "camera:=cam-3"]) == "silhouette_cam_3"  # a node name's characters

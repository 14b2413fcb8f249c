"""Bags: capture <-> bag round trips, deterministic processing against truth, replay, the demo."""
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ros_util import RosEnv  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image, PointCloud2  # noqa: E402

from voxel_carving_ros.bag import BagContents, read_bag  # noqa: E402
from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.cli import main  # noqa: E402
from voxel_carving_ros.metrics import compare, resample  # noqa: E402
from voxel_carving_ros.params import CarverParams  # noqa: E402
from voxel_carving_ros.pipeline import grid_for  # noqa: E402
from voxel_carving_ros.ros.bagtools import bag_to_capture, capture_to_bag, process_bag  # noqa: E402
from voxel_carving_ros.ros.convert import read_pointcloud2  # noqa: E402


def hull_iou(cloud, grid, cap, frame) -> float:
    """IoU of a published cloud (all occupied voxels) with the capture's brute-force hull."""
    _, t_grid, extra = cap.truth(frame)
    return compare(grid.occupancy_of(read_pointcloud2(cloud)[0]), resample(extra["visual_hull"], t_grid, grid))["iou"]


@pytest.fixture(scope="module")
def cap_dir(tmp_path_factory):
    from voxel_carving_ros.synth import synthesize

    return synthesize("moving", tmp_path_factory.mktemp("bagcap") / "cap", n_cameras=4, frames=4, size=(160, 120),
                      resolution=64)


@pytest.mark.parametrize("compressed", [None, "png"])
def test_capture_bag_capture_round_trip(cap_dir, tmp_path, compressed):
    bag = tmp_path / "c.mcap"
    r = capture_to_bag(cap_dir, bag, rate=15.0, compressed=compressed, masks=True)
    assert r == {"frames": 4, "messages": 4 * 4 * 3}
    contents = BagContents()
    msgs = list(read_bag(bag, contents=contents))
    assert contents.complete and not contents.problems and "rig.yaml" in contents.attachments
    img_topic = "/cam0/image_raw" + ("/compressed" if compressed else "")
    stamps = [m.log_time for m in msgs if m.topic == img_topic]
    assert np.allclose(np.diff(stamps), 1e9 / 15.0, atol=1)
    info = deserialize_message(next(m.data for m in msgs if m.topic == "/cam0/camera_info"), CameraInfo)
    cap = Capture(cap_dir)
    np.testing.assert_allclose(np.array(info.k).reshape(3, 3), cap.rig.camera("cam0").K)
    out = tmp_path / "back"
    assert bag_to_capture(bag, out)["frames"] == 4
    back = Capture(out)
    assert back.frames == cap.frames  # names kept through the frames attachment
    for cam in cap.rig.names:
        np.testing.assert_array_equal(back.image(cam, "000002"), cap.image(cam, "000002"))  # lossless
        np.testing.assert_array_equal(back.mask(cam, "000002"), cap.mask(cam, "000002"))
        np.testing.assert_array_equal(back.background(cam), cap.background(cam))
    np.testing.assert_allclose(back.rig.camera("cam3").P, cap.rig.camera("cam3").P)
    assert (out / "truth" / "000003.npz").is_file()


def test_process_is_deterministic_and_matches_truth(cap_dir, tmp_path):
    bag = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, bag, compressed="png")
    p = CarverParams(resolution=64, output_voxels="all")
    outs = []
    for k in range(2):
        out = tmp_path / f"out{k}.mcap"
        st = process_bag(bag, out, p, report=lambda line: None)
        assert st["clouds"] == 4 and st["sets"] == 4 and not st.get("drops")
        outs.append([m for m in read_bag(out, topics=["/voxel_carver/occupancy"])])
    a, b = outs
    # same bag in, same bag out (compared decoded: rclpy leaves CDR padding bytes uninitialised)
    for ma, mb in zip(a, b):
        ca, cb = deserialize_message(ma.data, PointCloud2), deserialize_message(mb.data, PointCloud2)
        assert ma.log_time == mb.log_time and ca.header == cb.header and bytes(ca.data) == bytes(cb.data)
    assert len(a) == len(b)
    cap = Capture(cap_dir)
    grid = grid_for(cap.rig, p)
    for m, frame in zip(a, cap.frames):
        cloud = deserialize_message(m.data, PointCloud2)
        stamp = cloud.header.stamp.sec * 10**9 + cloud.header.stamp.nanosec
        assert m.log_time == stamp  # outputs carry the input stamps
        assert hull_iou(cloud, grid, cap, frame) > 0.95
    topics = {m.topic for m in read_bag(tmp_path / "out0.mcap")}
    assert {"/voxel_carver/occupancy", "/voxel_carver/markers", "/diagnostics"} <= topics


def test_process_reports_bad_messages_and_carries_on(cap_dir, tmp_path):
    from voxel_carving_ros.bag import BagWriter

    src = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, src)
    bad = tmp_path / "bad.mcap"
    contents = BagContents()
    with BagWriter(bad) as w:
        for m in read_bag(src, contents=contents):
            data = m.data
            if m.topic == "/cam1/image_raw" and m.log_time == min(x.log_time for x in read_bag(src, topics=[m.topic])):
                data = data[:100]  # a message that does not deserialize
            w.write(m.topic, m.type_name, data, m.log_time)
        for name, blob in contents.attachments.items():
            w.attach(name, blob)
    lines = []
    st = process_bag(bad, tmp_path / "out.mcap", CarverParams(resolution=48), report=lines.append)
    assert any("/cam1/image_raw" in line and "does not deserialize" in line for line in lines)
    assert st["clouds"] == 3  # the other three frame sets are carved


def test_replay_publishes_with_timing(cap_dir, tmp_path):
    bag = tmp_path / "r.mcap"
    capture_to_bag(cap_dir, bag, rate=20.0)
    from voxel_carving_ros.ros.replay import replay

    env = RosEnv()
    try:
        got = []
        sub = env.add(Node("sub", context=env.context))
        from rclpy.qos import qos_profile_sensor_data

        sub.create_subscription(Image, "/renamed", lambda m: got.append(time.monotonic()), qos_profile_sensor_data)
        done = {}

        def run():
            done["r"] = replay(bag, rate=1.0, topics=["/cam0/image_raw"], remap={"/cam0/image_raw": "/renamed"},
                               context=env.context, report=lambda line: None)

        th = threading.Thread(target=run)
        th.start()
        env.spin_until(lambda: not th.is_alive() and len(got) >= 4, timeout=10)
        th.join()
        assert done["r"]["sent"] == {"/cam0/image_raw": 4}
        assert len(got) == 4
        gaps = np.diff(got)
        # 20 Hz in the bag: 50 ms apart (sleeps never end early; a loaded machine may add delay)
        assert np.all(gaps > 0.035) and 0.04 < np.median(gaps) < 0.15
    finally:
        env.close()


def test_cli_bag_commands(cap_dir, tmp_path, capsys):
    bag = tmp_path / "x.mcap"
    assert main(["capture-to-bag", str(cap_dir), "-o", str(bag), "--compressed"]) == 0
    assert "rig attached" in capsys.readouterr().out
    assert main(["process", str(bag), "-o", str(tmp_path / "y.mcap"), "--set", "resolution=32"]) == 0
    assert "4 occupancy clouds from 4 frame sets" in capsys.readouterr().out
    assert main(["process", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "z.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.mcap" in err[0]


def test_demo_on_bundled_bag(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # writes demo_out.mcap and demo_out/ here
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "12 occupancy clouds from 12 frame sets" in out
    mean = float([line for line in out.splitlines() if line.strip().startswith("mean")][0].split()[-1])
    assert mean > 0.95  # the sample bag's ground truth, through JPEG images and background subtraction
    assert (tmp_path / "demo_out.mcap").is_file() and len(list((tmp_path / "demo_out").glob("*.png"))) == 3


def test_process_a_rosbag2_directory_written_by_another_implementation(cap_dir, tmp_path):
    """A rosbag2 bag (directory + metadata.yaml + .mcap) written by the independent `rosbags` writer,
    with no rig attachment, as `ros2 bag record -s mcap` leaves it: processed with --rig."""
    pytest.importorskip("rosbags")
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from voxel_carving_ros.ros.convert import camera_info_msg, rgb_to_image_msg
    from ros_util import header

    cap = Capture(cap_dir)
    store = get_typestore(Stores.ROS2_JAZZY)
    bag_dir = tmp_path / "recorded"
    with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for c in cap.rig.names:
            conns[c] = (w.add_connection(f"/{c}/image_raw", "sensor_msgs/msg/Image", typestore=store),
                        w.add_connection(f"/{c}/camera_info", "sensor_msgs/msg/CameraInfo", typestore=store))
        for i, frame in enumerate(cap.frames):
            t = 5 * 10**9 + i * 50_000_000
            for cam in cap.rig.cameras:
                img_c, info_c = conns[cam.name]
                h = header(t + 1_000_000 * int(cam.name[-1]), cam.name)  # stamps a few ms apart
                w.write(info_c, t, serialize_message(camera_info_msg(cam, h)))
                w.write(img_c, t, serialize_message(rgb_to_image_msg(cap.image(cam.name, frame), h, "bgr8")))
    p = CarverParams(resolution=64, output_voxels="all", silhouettes="background",
                     background_dir=str(cap_dir / "background"))
    st = process_bag(bag_dir, tmp_path / "out.mcap", p, rig_file=cap_dir / "rig.yaml", report=lambda line: None)
    assert st["clouds"] == 4
    grid = grid_for(cap.rig, p)
    clouds = [deserialize_message(m.data, PointCloud2) for m in read_bag(tmp_path / "out.mcap",
                                                                         topics=["/voxel_carver/occupancy"])]
    for cloud, frame in zip(clouds, cap.frames):
        assert hull_iou(cloud, grid, cap, frame) > 0.95


def test_process_with_a_photo_method_gives_what_the_core_gives(cap_dir, tmp_path):
    """process --set method=gvc: every frame set's cloud equals the core's gvc result on the capture
    (the bag carries the images lossless and the rig, so the two must agree voxel for voxel)."""
    from voxel_carving_ros.pipeline import Reconstructor
    from voxel_carving_ros.ros.bagtools import bag_attachments

    bag = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, bag, compressed="png", masks=True)
    p = CarverParams(resolution=40, output_voxels="all", method="gvc", silhouettes="mask_topic")
    st = process_bag(bag, tmp_path / "out.mcap", p, report=lambda line: None)
    assert st["clouds"] == 4 and not st.get("drops")
    cap = Capture(cap_dir)
    rec = Reconstructor(bag_attachments(bag).rig, p.replace(silhouettes="masks"))  # the rig as the bag has it
    clouds = [deserialize_message(m.data, PointCloud2) for m in read_bag(tmp_path / "out.mcap",
                                                                         topics=["/voxel_carver/occupancy"])]
    for cloud, frame in zip(clouds, cap.frames):
        r = rec.reconstruct({c: cap.image(c, frame) for c in cap.rig.names},
                            {c: cap.mask(c, frame) for c in cap.rig.names})
        assert r.photo.carved > 0
        assert np.array_equal(rec.grid.occupancy_of(read_pointcloud2(cloud)[0]), r.occupancy), frame


def test_commands_never_write_over_inputs_or_existing_outputs(cap_dir, tmp_path, capsys, monkeypatch):
    """process / capture-to-bag / bag-to-capture refuse their own input and an existing output (unless
    --overwrite), and a run that fails leaves the old output as it was and no partial file."""
    bag = tmp_path / "x.mcap"
    assert main(["capture-to-bag", str(cap_dir), "-o", str(bag)]) == 0
    original = bag.read_bytes()
    capsys.readouterr()

    def refused(argv, what):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and what in err[0], err

    refused(["process", str(bag), "-o", str(bag)], "is the input")
    refused(["capture-to-bag", str(cap_dir), "-o", str(bag)], "exists (choose another name or give --overwrite)")
    refused(["bag-to-capture", str(bag), str(cap_dir)], "exists")
    refused(["bag-to-capture", str(bag), str(tmp_path)], "is the input")  # the folder holds the bag
    assert bag.read_bytes() == original and (cap_dir / "rig.yaml").is_file()

    out = tmp_path / "y.mcap"
    out.write_bytes(b"keep me")
    refused(["process", str(bag), "-o", str(out)], "exists")
    from voxel_carving_ros.ros import bagtools

    def broken(path, tmp, *a, **kw):  # fails half-way through writing
        Path(tmp).write_bytes(b"partial")
        raise OSError(f"{path}: disk full")

    monkeypatch.setattr(bagtools, "process_bag", broken)
    refused(["process", str(bag), "-o", str(out), "--overwrite"], "disk full")
    assert out.read_bytes() == b"keep me" and not [p for p in tmp_path.iterdir() if ".partial" in p.name]
    monkeypatch.undo()
    assert main(["process", str(bag), "-o", str(out), "--overwrite", "--set", "resolution=24"]) == 0
    assert out.read_bytes()[:8] != b"keep me" and out.stat().st_size > 1000
    capture = tmp_path / "back"
    assert main(["bag-to-capture", str(bag), str(capture)]) == 0
    assert (capture / "rig.yaml").is_file()
    assert main(["bag-to-capture", str(bag), str(capture), "--overwrite"]) == 0


def test_process_that_carves_nothing_fails_with_a_reason(cap_dir, tmp_path, capsys):
    """A bag whose frame sets all fail (here: silhouettes from masks that the bag does not carry) makes
    `process` exit 2 with one line saying why, writing no output."""
    bag = tmp_path / "x.mcap"
    assert main(["capture-to-bag", str(cap_dir), "-o", str(bag)]) == 0
    capsys.readouterr()
    out = tmp_path / "y.mcap"
    assert main(["process", str(bag), "-o", str(out), "--set", "silhouettes=mask_topic", "--set", "resolution=24"]) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("warning:")]
    assert len(err) == 1 and "no frame set carved" in err[0] and "not written" in err[0], err
    assert "nan" not in err[0] and "{" not in err[0]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if ".partial" in p.name]

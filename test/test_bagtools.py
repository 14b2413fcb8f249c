"""Bags: capture <-> bag round trips, deterministic processing against truth, replay, the demo."""
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from ros_util import RosEnv, pose_only_rig, shell_of  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image, PointCloud2  # noqa: E402

from voxel_carving_ros.bag import BagContents, BagError, read_bag  # noqa: E402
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
    assert r == {"frames": 4, "messages": 4 * 4 * 3, "gaps": [], "gap_seconds": [], "same_number": [], "masks": 16,
                 "mask_slots": 16}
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
    # the rig bit for bit, through the bag's attachment and back (a rig re-orthonormalised at each read moved
    # in its last bits, and the photo methods' verdicts near the threshold with it)
    from voxel_carving_ros.ros.bagtools import bag_attachments

    for rig in (bag_attachments(bag).rig, back.rig):
        for a, b in zip(rig.cameras, cap.rig.cameras):
            assert np.array_equal(a.P, b.P) and np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t), a.name
    assert (out / "truth" / "000003.npz").is_file()


def test_capture_to_bag_masks_of_a_capture_without_them(cap_dir, tmp_path, capsys):
    """--masks on a capture without masks/ is refused, naming the folder (it wrote the bag without mask
    topics and said nothing); masks missing for some frames are counted in a note."""
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(cap_dir, bare, ignore=shutil.ignore_patterns("masks"))
    assert main(["capture-to-bag", str(bare), "-o", str(tmp_path / "b.mcap"), "--masks"]) == 2
    err = capsys.readouterr().err
    assert f"--masks: {bare} has no masks (masks/<camera>/<frame>.png): no mask topic to write" in err, err
    assert not (tmp_path / "b.mcap").exists()
    some = tmp_path / "some"
    shutil.copytree(cap_dir, some)
    for p in (some / "masks" / "cam1").iterdir():
        p.unlink()
    assert main(["capture-to-bag", str(some), "-o", str(tmp_path / "s.mcap"), "--masks"]) == 0
    out, err = capsys.readouterr()
    assert ", 12 masks, " in out and f"note: --masks: 4 of 16 camera frames have no mask in {some}/masks" in err, \
        (out, err)


def test_bag_to_capture_refuses_a_rig_of_other_image_sizes(cap_dir, tmp_path):
    """bag-to-capture --rig with a rig whose camera images are of another size than the bag's: refused,
    naming the topic, the camera and both sizes (it wrote a capture every command then refused); of the
    same aspect (a silhouette node's quarter-size colour), the images are scaled to the rig's, as the
    node scales them, and the capture reads back."""
    import yaml

    bag = tmp_path / "c.mcap"
    capture_to_bag(cap_dir, bag)
    rig = yaml.safe_load((cap_dir / "rig.yaml").read_text())
    other = tmp_path / "other.yaml"
    rig["cameras"][1]["width"] = 200  # 200x120: another aspect
    other.write_text(yaml.safe_dump(rig))
    with pytest.raises(BagError, match=r"/cam1/image_raw: image is 160x120, camera 'cam1' of .*other.yaml is 200x120: "
                                       r"that rig is not this bag's \(--rig\)"):
        bag_to_capture(bag, tmp_path / "out", rig_file=other)
    assert not (tmp_path / "out").exists()
    rig = yaml.safe_load((cap_dir / "rig.yaml").read_text())
    for cam in rig["cameras"]:  # twice the size: K scaled, the same aspect
        cam["width"], cam["height"] = 320, 240
        cam["K"] = (np.array(cam["K"], float).reshape(3, 3) * [[2], [2], [1]]).ravel().tolist()
    double = tmp_path / "double.yaml"
    double.write_text(yaml.safe_dump(rig))
    bag_to_capture(bag, tmp_path / "big", rig_file=double)
    back = Capture(tmp_path / "big")
    assert back.image("cam0", back.frames[0]).shape == (240, 320, 3)


def test_a_rig_file_other_than_the_bags_own_is_said(cap_dir, tmp_path):
    """process and bag-to-capture with --rig of other poses than the rig the bag carries: said up front,
    naming the camera and how far it moved (a rig of another scene gave clouds of a tenth of the points
    and said nothing); the bag's own rig file again: nothing said."""
    import yaml

    bag = tmp_path / "c.mcap"
    capture_to_bag(cap_dir, bag)
    rig = yaml.safe_load((cap_dir / "rig.yaml").read_text())
    cam = rig["cameras"][2]
    R, t = np.array(cam["R"], float).reshape(3, 3), np.array(cam["t"], float)
    cam["t"] = (t - R @ np.array([0.25, 0.0, 0.0])).tolist()  # its centre 0.25 along world x
    moved = tmp_path / "moved.yaml"
    moved.write_text(yaml.safe_dump(rig))
    lines = []
    process_bag(bag, tmp_path / "o.mcap", CarverParams(resolution=16), rig_file=moved, report=lines.append)
    said = [ln for ln in lines if "is not the rig the bag carries" in ln]
    assert said == [f"{bag}: {moved} is not the rig the bag carries: camera 'cam2' moved 0.25: "
                    f"carving with {moved}"], lines
    lines = []
    bag_to_capture(bag, tmp_path / "cap", rig_file=cap_dir / "rig.yaml", report=lines.append)
    assert not any("is not the rig" in ln for ln in lines), lines


def test_capture_to_bag_keeps_a_gap_in_the_frame_numbers_as_a_gap_in_time(cap_dir, tmp_path, capsys):
    """Frames 000000, 000001, 000003 (000002 missing): stamped by number, 0.1 s apart at 10 Hz and 0.2 s
    across the gap, and said once; process then applies seed_max_gap to the gap as to a live stream's (here
    0.15 s: it restarts there). Names that are not numbers are stamped by order."""
    import shutil

    gapped = tmp_path / "gapped"
    shutil.copytree(cap_dir, gapped)
    for f in list(gapped.rglob("000002*")):
        f.unlink()
    bag = tmp_path / "g.mcap"
    assert main(["capture-to-bag", str(gapped), "-o", str(bag), "--rate", "10"]) == 0
    err = capsys.readouterr().err
    assert ("note: frame names skip numbers (000001 -> 000003): stamped by number (10 a second), so the stamps "
            "keep the gaps (process and the node restart a stream where one is longer than seed_max_gap); 1 of them, "
            "up to 0.2 s, are within seed_max_gap's 0.5 s: process seeds across those where reconstruct on the "
            "capture restarts (--set seed_max_gap=0.15 restarts at every skip)") in err, err
    stamps = [m.log_time for m in read_bag(bag, topics=["/cam0/image_raw"])]
    assert np.allclose(np.diff(stamps) / 1e9, [0.1, 0.2]), stamps
    p = CarverParams(resolution=32, method="gvc", silhouettes="background", seed_max_gap=0.15)
    st = process_bag(bag, tmp_path / "out.mcap", p, report=lambda line: None)
    assert st["clouds"] == 3 and st["seeding"]["resets"] == 1 and st["seeding"]["seeded_frames"] == 1, st["seeding"]
    stills = tmp_path / "stills"
    shutil.copytree(gapped, stills)
    for f in sorted(stills.rglob("0000*.png")):
        f.rename(f.with_name({"000000": "front", "000001": "side", "000003": "top"}[f.stem] + f.suffix))
    r = capture_to_bag(stills, tmp_path / "s.mcap", rate=10.0)
    assert r["gaps"] == [] and np.allclose(np.diff([m.log_time for m in read_bag(
        tmp_path / "s.mcap", topics=["/cam0/image_raw"])]) / 1e9, [0.1, 0.1])


def test_frame_names_of_one_number_are_stamped_by_order_and_said(cap_dir, tmp_path, capsys):
    """Frames 1, 01, 3, 4 (1 and 01 one number): by number two frame sets would share a stamp, so all are
    stamped by order, 1 / rate apart, and the note names the pair; no gap is claimed."""
    import shutil

    names = {"000000": "1", "000001": "01", "000002": "3", "000003": "4"}
    cap = tmp_path / "twice"
    shutil.copytree(cap_dir, cap)
    for f in sorted(cap.rglob("0000*.png")) + sorted(cap.rglob("0000*.npz")):
        f.rename(f.with_name(names[f.stem] + f.suffix))
    bag = tmp_path / "t.mcap"
    assert main(["capture-to-bag", str(cap), "-o", str(bag), "--rate", "10"]) == 0
    err = capsys.readouterr().err
    assert ("note: frame names give one number twice (01 = 1): every frame stamped by order, 1 / 10 s apart "
            "(gaps in the numbers are not kept)") in err, err
    assert "skip numbers" not in err, err
    stamps = [m.log_time for m in read_bag(bag, topics=["/cam0/image_raw"])]
    assert np.allclose(np.diff(stamps) / 1e9, [0.1, 0.1, 0.1]), stamps


def test_unpadded_frame_numbers_keep_their_order(cap_dir, tmp_path):
    """Frames named 8, 9, 10, 11 (unpadded): the capture lists them in their numbers' order, not as text (10,
    11, 8, 9: a sequence out of order, which reconstruct restarted at 8 and capture-to-bag stamped by that
    order); the bag stamps them by number, 1 / rate apart, with no gap to note."""
    import shutil

    names = {"000000": "8", "000001": "9", "000002": "10", "000003": "11"}
    cap = tmp_path / "unpadded"
    shutil.copytree(cap_dir, cap)
    for f in sorted(cap.rglob("0000*.png")) + sorted(cap.rglob("0000*.npz")):
        f.rename(f.with_name(names[f.stem] + f.suffix))
    assert Capture(cap).frames == ["8", "9", "10", "11"]
    r = capture_to_bag(cap, tmp_path / "u.mcap", rate=10.0)
    assert r["gaps"] == []
    stamps = [m.log_time for m in read_bag(tmp_path / "u.mcap", topics=["/cam0/image_raw"])]
    assert np.allclose(np.diff(stamps) / 1e9, [0.1, 0.1, 0.1])
    from voxel_carving_ros.cli import stream_restarts

    assert stream_restarts(Capture(cap).frames) == {}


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
    # diagnostics in bag time: stamped when written, the latency the recording's (its stamps are the
    # messages' log times here: 0), not the wall clock's distance to the bag's stamps
    from diagnostic_msgs.msg import DiagnosticArray

    first, last = min(m.log_time for m in a), max(m.log_time for m in a)
    for m in read_bag(tmp_path / "out0.mcap", topics=["/diagnostics"]):
        d = deserialize_message(m.data, DiagnosticArray)
        assert d.header.stamp.sec * 10**9 + d.header.stamp.nanosec == m.log_time
        assert first - 10**9 <= m.log_time <= last + 10**9
    values = {kv.key: kv.value for st in d.status for kv in st.values}
    assert 0.0 <= float(values["latency_ms.median"]) < 1.0 and float(values["latency_ms.max"]) < 1.0


def rewrite_bag(src, dst, data_of):
    """A copy of bag `src` at `dst`, attachments included, each message's data as `data_of(message)`
    gives it (None: left out)."""
    from voxel_carving_ros.bag import BagWriter

    contents = BagContents()
    with BagWriter(dst) as w:
        for m in read_bag(src, contents=contents):
            data = data_of(m)
            if data is not None:
                w.write(m.topic, m.type_name, data, m.log_time)
        for name, blob in contents.attachments.items():
            w.attach(name, blob)
    return dst


def test_process_reports_bad_messages_and_carries_on(cap_dir, tmp_path):
    src = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, src)
    first = min(x.log_time for x in read_bag(src, topics=["/cam1/image_raw"]))
    bad = rewrite_bag(src, tmp_path / "bad.mcap", lambda m: m.data[:100] if m.topic == "/cam1/image_raw"
                      and m.log_time == first else m.data)  # a message that does not deserialize
    lines = []
    st = process_bag(bad, tmp_path / "out.mcap", CarverParams(resolution=48), report=lines.append)
    assert any("/cam1/image_raw" in line and "does not deserialize" in line for line in lines)
    assert st["clouds"] == 3  # the other three frame sets are carved


@pytest.mark.parametrize("sec, nsec, why", [
    (-5, 0, "header.stamp -5.000 s is negative"),
    (0, 0, "header.stamp is 0: the driver does not stamp its images, or a simulation")])
def test_process_drops_a_message_stamped_before_1970_or_unstamped_and_carries_on(cap_dir, tmp_path, capfd, sec,
                                                                                 nsec, why):
    """A stamp before 1970, or none (0: the driver never filled it in; one such camera stopped every frame
    set of a live rig, named nowhere), is dropped and named; the other frame sets are carved."""
    import struct

    src = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, src)
    first = min(x.log_time for x in read_bag(src, topics=["/cam1/image_raw"]))
    # header.stamp is sec (int32) and nanosec (uint32) after the 4-byte CDR encapsulation header
    neg = rewrite_bag(src, tmp_path / "neg.mcap", lambda m: m.data[:4] + struct.pack("<iI", sec, nsec) + m.data[12:]
                      if m.topic == "/cam1/image_raw" and m.log_time == first else m.data)
    st = process_bag(neg, tmp_path / "out.mcap", CarverParams(resolution=48), report=print)
    assert st["clouds"] == 3 and st["bad_messages"] == {"cam1": 1}  # the other three frame sets are carved
    err = capfd.readouterr().err
    assert f"/cam1/image_raw: {why}" in err, err


@pytest.mark.parametrize("transport", ["raw", "compressed"])
def test_process_reads_one_transport_of_masks_recorded_both_ways(cap_dir, tmp_path, transport):
    """A recording of silhouette nodes holds each mask raw and PNG-compressed: process reads the one
    mask_transport names, once (each mask was fed twice and the second copy counted stale: 'messages
    dropped by the synchroniser' for every mask), and says which; the clouds are those of the raw bag."""
    import cv2
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CompressedImage

    from voxel_carving_ros.bag import BagWriter

    src = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, src, masks=True)
    both = tmp_path / "both.mcap"
    contents = BagContents()
    with BagWriter(both) as w:
        for m in read_bag(src, contents=contents):
            w.write(m.topic, m.type_name, m.data, m.log_time)
            if m.topic.endswith("/mask"):
                raw = deserialize_message(m.data, Image)
                png = cv2.imencode(".png", np.frombuffer(bytes(raw.data), np.uint8).reshape(raw.height, raw.width))[1]
                msg = CompressedImage(header=raw.header, format="mono8; png compressed", data=png.tobytes())
                w.write(m.topic + "/compressed", "sensor_msgs/msg/CompressedImage", serialize_message(msg), m.log_time)
        for name, blob in contents.attachments.items():
            w.attach(name, blob)
    p = CarverParams(resolution=32, silhouettes="mask_topic", mask_transport=transport)
    said = []
    ref = process_bag(src, tmp_path / "ref.mcap", p.replace(mask_transport="raw"), report=print)
    st = process_bag(both, tmp_path / "out.mcap", p, report=print, info=said.append)
    assert not any("mask" in c for c in st["sync_drops"]), st["sync_drops"]
    assert st["clouds"] == ref["clouds"] == 4
    want = "/cam0/mask/compressed" if transport == "compressed" else "/cam0/mask"
    assert f"/cam0/mask is recorded raw and compressed: reading {want} (mask_transport: {transport})" in said, said
    outs = (tmp_path / "ref.mcap", tmp_path / "out.mcap")
    clouds = [[read_pointcloud2(deserialize_message(m.data, PointCloud2)) for m in
               read_bag(b, topics=["/voxel_carver/occupancy"])] for b in outs]
    for (xyz, rgb), (xyz2, rgb2) in zip(*clouds):  # PNG is lossless: the same points and colours
        assert np.array_equal(xyz, xyz2) and np.array_equal(rgb, rgb2)


@pytest.mark.parametrize("keep", [0.0, 0.3])
def test_process_on_a_damaged_bag_says_so_first(cap_dir, tmp_path, keep):
    """An empty file, or one cut inside its first chunk, loses its rig and topics with the damage: the
    error leads with the damage (as `info` reports it), not with the attachment or topics it lost."""
    bag = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, bag)
    data = bag.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(keep * len(data))])
    for rig in (None, cap_dir / "rig.yaml"):
        with pytest.raises(BagError) as e:
            process_bag(cut, tmp_path / "out.mcap", CarverParams(resolution=32), rig_file=rig, report=lambda line: None)
        why = str(e.value)
        assert why.startswith(f"{cut}: ") and ("the file ends inside" in why or "only 0 bytes" in why), why
        assert why.count(str(cut)) == 1, why  # named once (an empty file was named twice over)


def test_process_carves_from_the_masks_of_cameras_whose_images_it_lacks(cap_dir, tmp_path):
    """Masks for cam0-cam2, an image topic for cam2 alone, nothing of cam3: every frame set is carved, from
    the three cameras' masks, and coloured from cam2's images (cam1's and cam2's are not waited for: the
    synchroniser once held every set for them, and the clouds went uncoloured). Checked voxel by voxel
    against a plain projection of each centre into the three masks, and each coloured point against its
    pixel in cam2; without cam2's images too, nothing is coloured, and it says so."""
    from voxel_carving_ros.capture import Capture
    from voxel_carving_ros.pipeline import grid_for

    src = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, src, masks=True)
    keep = ("/cam2/", "/cam0/mask", "/cam1/mask", "/cam0/camera_info", "/cam1/camera_info")
    cut = rewrite_bag(src, tmp_path / "cut.mcap", lambda m: m.data if m.topic.startswith(keep) else None)
    lines = []
    p = CarverParams(resolution=32, silhouettes="mask_topic", output_voxels="all")
    st = process_bag(cut, tmp_path / "out.mcap", p, report=lines.append)
    assert f"{cut}: camera 'cam1' has no image topic (/cam1/image_raw or /cam1/image_raw/compressed): carved from " \
           f"its masks, coloured from the other cameras" in lines, lines
    assert st["clouds"] == 4 and not st["sync_drops"] and not st["left_incomplete"], st
    cap = Capture(cap_dir)
    out = read_bag(tmp_path / "out.mcap", topics=["/voxel_carver/occupancy"])
    clouds = [deserialize_message(m.data, PointCloud2) for m in out]
    grid = grid_for(cap.rig, p)
    centres = grid.all_centres()
    for frame, cloud in zip(cap.frames, clouds):
        inside = np.ones(len(centres), bool)
        for name in ("cam0", "cam1", "cam2"):
            col, row, ok = cap.rig.camera(name).pixel_of(centres)
            inside &= ok & (cap.mask(name, frame)[np.where(ok, row, 0), np.where(ok, col, 0)] > 0)
        xyz, rgb = read_pointcloud2(cloud)
        got = grid.occupancy_of(xyz).astype(bool)
        assert inside.any() and np.array_equal(got, inside.reshape(grid.shape)), (frame, got.sum(), inside.sum())
        # coloured, from cam2's image: each surface voxel (a 6-neighbour empty; the interior takes its
        # neighbours' colours) has the colour of its centre's pixel there
        shell = shell_of(got)
        ijk = np.floor((xyz - np.asarray(grid.origin)) / grid.voxel_size).astype(int)
        on = shell[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
        col, row, ok = cap.rig.camera("cam2").pixel_of(xyz[on].astype(np.float64))
        seen = cap.image("cam2", frame)[row[ok], col[ok]].astype(int)
        assert on.sum() > 50 and ok.all(), (frame, on.sum(), ok.mean())
        assert np.median(np.abs(rgb[on].astype(int) - seen).max(axis=1)) <= 10, frame
    masks_only = rewrite_bag(src, tmp_path / "masks_only.mcap",
                             lambda m: m.data if m.topic.startswith(keep[1:]) or "/cam2/mask" in m.topic
                             or "/cam2/camera_info" in m.topic else None)
    lines = []
    st = process_bag(masks_only, tmp_path / "out2.mcap", p, report=lines.append)
    assert f"{masks_only}: camera 'cam2' has no image topic (/cam2/image_raw or /cam2/image_raw/compressed): the " \
           f"clouds are not coloured" in lines, lines
    assert st["clouds"] == 4
    cloud = deserialize_message(next(iter(read_bag(tmp_path / "out2.mcap", topics=["/voxel_carver/occupancy"]))).data,
                                PointCloud2)
    rgb = read_pointcloud2(cloud)[1]
    assert rgb is None or len(np.unique(rgb, axis=0)) == 1  # one flat colour


def test_process_names_a_camera_whose_topic_the_bag_lacks(cap_dir, tmp_path):
    """A bag without one rig camera's image topic: said up front, naming the camera and the topics
    looked for, and the frame sets are carved with the other cameras."""
    src = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, src)
    cut = rewrite_bag(src, tmp_path / "no_cam2.mcap",
                      lambda m: None if m.topic.startswith("/cam2/image_raw") else m.data)
    lines = []
    st = process_bag(cut, tmp_path / "out.mcap", CarverParams(resolution=32), report=lines.append)
    assert f"{cut}: camera 'cam2' has no image topic (/cam2/image_raw or /cam2/image_raw/compressed): " \
           f"carving with the other 3 cameras" in lines
    assert not any("cam0" in line or "cam1" in line for line in lines)
    assert st["clouds"] == 4
    with pytest.raises(BagError, match=r"no frame set can be carved \(degraded_mode: wait\): camera 'cam2' has no "
                                       r"image topic"):
        process_bag(cut, tmp_path / "out2.mcap", CarverParams(resolution=32, degraded_mode="wait"))
    # nothing of cam2 at all, its background neither: background subtraction for the others still carves,
    # and a camera that has images but no background is still refused, named
    from voxel_carving_ros.bag import BagWriter

    for drop, clouds in (("cam2", 4), ("cam1", None)):
        bare = tmp_path / f"bare_{drop}.mcap"
        contents = BagContents()
        with BagWriter(bare) as w:
            for m in read_bag(cut, contents=contents):
                w.write(m.topic, m.type_name, m.data, m.log_time)
            for name, blob in contents.attachments.items():
                if name != f"background/{drop}.png":
                    w.attach(name, blob)
        params = CarverParams(resolution=32, silhouettes="background")
        if clouds is None:
            with pytest.raises(BagError, match=r"no background attachment for cam1; set background_dir"):
                process_bag(bare, tmp_path / "out4.mcap", params, report=lambda line: None)
        else:
            assert process_bag(bare, tmp_path / "out3.mcap", params, report=lambda line: None)["clouds"] == clouds
    # no camera's image topic at all (CameraInfo only): refused in one line before anything is decided for
    # the user (it said "silhouettes from background subtraction ..." first, then failed)
    infos = rewrite_bag(src, tmp_path / "infos.mcap", lambda m: m.data if m.topic.endswith("camera_info") else None)
    said = []
    with pytest.raises(BagError, match=r"no image or mask topics for the rig's cameras \(/cam0/image_raw or "
                                       r"/cam0/image_raw/compressed, /cam0/mask, \.\.\.\): nothing to carve"):
        process_bag(infos, tmp_path / "out5.mcap", CarverParams(resolution=32), report=said.append, info=said.append)
    assert said == []


def test_replay_loop_stops_when_a_pass_publishes_nothing(cap_dir, tmp_path):
    """--loop over a bag whose messages all fail to deserialize would re-read it at full speed forever:
    it stops after the first such pass, and says why."""
    from voxel_carving_ros.ros.replay import replay

    src = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, src)
    broken = rewrite_bag(src, tmp_path / "broken.mcap", lambda m: m.data[:10] if m.topic == "/cam0/image_raw" else None)
    lines, done = [], {}
    env = RosEnv()
    try:
        t = threading.Thread(target=lambda: done.update(r=replay(broken, loop=True, delay=0.0, context=env.context,
                                                                 report=lines.append)))
        t.start()
        t.join(timeout=20)
        assert not t.is_alive(), "replay --loop kept going over a bag it can publish nothing of"
    finally:
        env.close()
    assert done["r"]["sent"] == {} and done["r"]["bad"] == {"/cam0/image_raw": len(Capture(cap_dir).frames)}
    assert lines[-1] == f"{broken}: --loop: a pass over the bag published nothing (every message skipped); stopped"


def test_replay_waits_while_subscribers_keep_coming():
    """A recorder that subscribes every topic at once matched before the node did, and the replay started
    then (every topic had a subscriber): the node got the bag's last messages only. The replay waits
    until no subscriber was added for `settle`; a topic nobody subscribes to does not hold it up."""
    from types import SimpleNamespace

    from voxel_carving_ros.ros.replay import wait_for_subscribers

    t0 = time.monotonic()

    def pub(*steps):  # (seconds after t0, subscribers from then on)
        return SimpleNamespace(get_subscription_count=lambda: max(n for t, n in steps if time.monotonic() - t0 >= t))

    recorder_then_node = [pub((0, 1), (0.15, 2)), pub((0, 1), (0.3, 2))]  # the node's, each within settle
    assert wait_for_subscribers(recorder_then_node, timeout=5, settle=0.2) == 2
    assert 0.5 <= time.monotonic() - t0 < 3.0  # not at once: 0.2 s after the node's last match
    t0 = time.monotonic()
    assert wait_for_subscribers([pub((0, 1)), pub((0, 0))], timeout=5, settle=0.2) == 1  # CameraInfo nobody reads
    assert time.monotonic() - t0 < 3.0
    t0 = time.monotonic()
    assert wait_for_subscribers([pub((0, 0))], timeout=0.3, settle=0.2) == 0 and time.monotonic() - t0 >= 0.3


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


def test_demo_compares_seeding_with_scratch_only_when_it_seeds(tmp_path, capsys, monkeypatch):
    """demo with a photo method processes the bag a second time from scratch and compares the two; with
    dynamic off nothing is seeded: one pass, and a line saying so (it compared scratch with scratch)."""
    from voxel_carving_ros import temporal
    from voxel_carving_ros.ros import bagtools

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(temporal, "COST_MARGIN", float("inf"))  # seed even where it costs more than scratch
    passes = []

    def counted(bag, out, params, **kw):
        passes.append(params.dynamic)
        return process_bag(bag, out, params, **kw)

    monkeypatch.setattr(bagtools, "process_bag", counted)
    args = ["demo", "--set", "method=gvc", "--set", "resolution=24"]
    assert main(args) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("dynamic")]
    assert passes == [True, False] and len(lines) == 1 and "IoU between the two on every frame set" in lines[0]
    assert int(lines[0].split()[1]) >= 9, lines  # seeded frame sets of the 12
    passes.clear()
    assert main(args + ["--set", "dynamic=false"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("dynamic")]
    assert passes == [False] and lines == [
        "dynamic off: every frame set carved from scratch, so no comparison with seeding (without dynamic=false, a "
        "photo method seeds each from the previous one and demo compares the two)"]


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

    bag = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, bag, compressed="png", masks=True)
    p = CarverParams(resolution=40, output_voxels="all", method="gvc", silhouettes="mask_topic")
    st = process_bag(bag, tmp_path / "out.mcap", p, report=lambda line: None)
    assert st["clouds"] == 4 and not st.get("drops")
    cap = Capture(cap_dir)
    rec = Reconstructor(cap.rig, p.replace(silhouettes="masks"))  # the capture's own rig: the bag's is the same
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
    """A bag whose frame sets cannot be carved (here: silhouettes from masks that the bag does not carry)
    makes `process` exit 2 with one line saying why, naming the topics missing, writing no output."""
    bag = tmp_path / "x.mcap"
    assert main(["capture-to-bag", str(cap_dir), "-o", str(bag)]) == 0
    capsys.readouterr()
    out = tmp_path / "y.mcap"
    assert main(["process", str(bag), "-o", str(out), "--set", "silhouettes=mask_topic", "--set", "resolution=24"]) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("warning:")]
    assert len(err) == 1 and f"{bag}: no frame set can be carved: camera 'cam0' has no mask topic (/cam0/mask or " \
        "/cam0/mask/compressed); camera 'cam1'" in err[0] and err[0].endswith(" and 1 more"), err
    assert "nan" not in err[0] and "{" not in err[0]
    assert not out.exists() and not [p for p in tmp_path.iterdir() if ".partial" in p.name]


def test_process_refuses_a_background_of_another_size_in_one_line(cap_dir, tmp_path, capsys):
    """--set background_dir with one image of another size than its camera's: exit 2 with one line
    naming the file and both sizes, before any frame set (not an error per frame set), no output."""
    import shutil

    import cv2

    bag = tmp_path / "x.mcap"
    assert main(["capture-to-bag", str(cap_dir), "-o", str(bag)]) == 0
    bg = tmp_path / "bg"
    shutil.copytree(cap_dir / "background", bg)
    cv2.imwrite(str(bg / "cam1.png"), np.zeros((80, 100, 3), np.uint8))
    capsys.readouterr()
    out = tmp_path / "y.mcap"
    line = _refused(capsys, ["process", bag, "-o", out, "--set", f"background_dir={bg}", "--set",
                             "silhouettes=background", "--set", "resolution=24"], "cam1.png", "image is 100x80")
    assert "expects" in line and not out.exists()


def _refused(capsys, argv, *fragments):
    """Exit 2 with one line naming what is wrong (lines before it: replay's transport note)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    err = capsys.readouterr().err.strip().splitlines()
    err = [line for line in err if not line.startswith(("transport:", "warning:"))]
    assert code == 2 and len(err) == 1 and ": error: " in err[0] and "Traceback" not in err[0], err
    for f in fragments:
        assert f in err[0], (f, err)
    return err[0]


def _files(folder: Path) -> dict:
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_outputs_never_go_into_an_input_folder(cap_dir, tmp_path, capsys, monkeypatch):
    """An output inside an input folder is refused, --overwrite or not: the capture's rig.yaml, the .mcap
    of a rosbag2 folder, or a new file in a rosbag2 folder of an input .mcap (the folder would then hold
    two bags); '.', a file for a folder output or a folder for a file output: one line, nothing left."""
    import shutil

    cap = tmp_path / "cap"
    shutil.copytree(cap_dir, cap)
    before = _files(cap)
    _refused(capsys, ["capture-to-bag", cap, "-o", cap / "rig.yaml", "--overwrite"], "inside the input folder")
    _refused(capsys, ["capture-to-bag", cap, "-o", cap / "new.mcap"], "inside the input folder")
    assert _files(cap) == before
    bag_dir = tmp_path / "recorded"
    bag_dir.mkdir()
    capture_to_bag(cap, bag_dir / "rec_0.mcap")
    (bag_dir / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    bag_files = _files(bag_dir)
    _refused(capsys, ["process", bag_dir, "-o", bag_dir / "rec_0.mcap", "--overwrite"], "inside the input folder")
    _refused(capsys, ["process", bag_dir / "rec_0.mcap", "-o", bag_dir / "out.mcap"], "rosbag2 folder")
    _refused(capsys, ["bag-to-capture", bag_dir, bag_dir / "cap", "--overwrite"], "inside the input folder")
    assert _files(bag_dir) == bag_files
    bag = bag_dir / "rec_0.mcap"
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    _refused(capsys, ["process", bag, "-o", ".", "--overwrite"], ".: is a folder, the output a file")
    _refused(capsys, ["capture-to-bag", cap, "-o", ".", "--overwrite"], ".: is a folder, the output a file")
    _refused(capsys, ["bag-to-capture", bag, ".", "--overwrite"], "working directory")
    (work / "file").write_text("keep me")
    _refused(capsys, ["bag-to-capture", bag, "file", "--overwrite"], "file: is a file, the output a folder")
    assert (work / "file").read_text() == "keep me" and sorted(p.name for p in work.iterdir()) == ["file"]


def test_bag_to_capture_with_a_pose_only_rig_takes_the_intrinsics_from_camera_info(cap_dir, tmp_path):
    """The rig file gives the poses only (the node and process take the rest from CameraInfo): the capture
    written has the intrinsics the bag's CameraInfo carried, so `reconstruct` reads it; without CameraInfo
    for a camera, no capture but one line naming it."""
    from voxel_carving_ros.rig import Rig

    poses = pose_only_rig(cap_dir, tmp_path)
    bag = tmp_path / "x.mcap"
    capture_to_bag(cap_dir, bag)
    st = bag_to_capture(bag, tmp_path / "back", rig_file=poses, report=print)
    assert st["frames"] == len(Capture(cap_dir).frames)
    want, got = Rig.load(cap_dir / "rig.yaml"), Rig.load(tmp_path / "back" / "rig.yaml")
    for a, b in zip(want.cameras, got.cameras):
        assert (a.width, a.height) == (b.width, b.height) and np.allclose(a.K, b.K) and np.allclose(a.P, b.P)
    assert main(["reconstruct", str(tmp_path / "back"), "--out", str(tmp_path / "r"), "--resolution", "32",
                 "--silhouettes", "background"]) == 0

    no_info = rewrite_bag(bag, tmp_path / "no_info.mcap", lambda m: None if m.topic == "/cam1/camera_info" else m.data)
    with pytest.raises(BagError, match=r"no intrinsics for camera\(s\) cam1: .* /cam1/camera_info"):
        bag_to_capture(no_info, tmp_path / "none", rig_file=poses, report=print)
    assert not (tmp_path / "none" / "rig.yaml").exists()


def test_bag_to_capture_replaces_only_its_own_files(cap_dir, tmp_path, capsys):
    bag = tmp_path / "x.mcap"
    capture_to_bag(cap_dir, bag)
    out = tmp_path / "back"
    assert main(["bag-to-capture", str(bag), str(out)]) == 0
    (out / "notes.txt").write_text("mine")
    (out / "images" / "cam0" / "000000.png.orig").write_bytes(b"mine too")
    before = _files(out)
    _refused(capsys, ["bag-to-capture", bag, out, "--overwrite"], "not written by this command", "notes.txt and 1 more")
    assert _files(out) == before
    (out / "notes.txt").unlink()
    (out / "images" / "cam0" / "000000.png.orig").unlink()
    assert main(["bag-to-capture", str(bag), str(out), "--overwrite"]) == 0
    assert Capture(out).frames == Capture(cap_dir).frames


def test_demo_refuses_its_input_and_foreign_files_but_reruns(tmp_path, capsys, monkeypatch):
    """demo --bag X.mcap --out X would write over its input; a rerun replaces demo's own outputs; an
    OUT.mcap that demo did not write needs --overwrite; other files in OUT/ are never replaced."""
    import shutil

    from voxel_carving_ros.cli import find_sample_bag

    sample = find_sample_bag().resolve()
    monkeypatch.chdir(tmp_path)
    shutil.copy(sample, tmp_path / "X.mcap")
    original = (tmp_path / "X.mcap").read_bytes()
    _refused(capsys, ["demo", "--bag", "X.mcap", "--out", "X"], "X.mcap: is the input")
    _refused(capsys, ["demo", "--bag", "X.mcap", "--out", "X", "--overwrite"], "X.mcap: is the input")
    assert (tmp_path / "X.mcap").read_bytes() == original and not (tmp_path / "X").exists()
    args = ["demo", "--bag", "X.mcap", "--out", "d", "--set", "resolution=24"]
    for _ in range(2):  # a rerun replaces demo's own outputs
        assert main(args) == 0
        assert "12 occupancy clouds" in capsys.readouterr().out
    assert len(list((tmp_path / "d").glob("frame_*.png"))) == 3
    (tmp_path / "mine.mcap").write_bytes(original)
    _refused(capsys, ["demo", "--bag", "X.mcap", "--out", "mine"], "mine.mcap: exists", "--overwrite")
    assert (tmp_path / "mine.mcap").read_bytes() == original
    assert main(["demo", "--bag", "X.mcap", "--out", "mine", "--overwrite", "--set", "resolution=24"]) == 0
    assert (tmp_path / "mine.mcap").read_bytes() != original
    (tmp_path / "d" / "notes.txt").write_text("mine")
    _refused(capsys, args + ["--overwrite"], "notes.txt", "not written by this command")
    assert (tmp_path / "d" / "notes.txt").read_text() == "mine"
    # a render-named file in OUT/ without a demo's OUT.mcap beside it is the user's: refused, kept
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "frame_000000.png").write_bytes(b"mine")
    _refused(capsys, ["demo", "--bag", "X.mcap", "--out", "r", "--set", "resolution=24"], "r: exists", "--overwrite")
    assert (tmp_path / "r" / "frame_000000.png").read_bytes() == b"mine" and not (tmp_path / "r.mcap").exists()
    # --out OUT.mcap names OUT.mcap and OUT/, not OUT.mcap.mcap
    assert main(["demo", "--bag", "X.mcap", "--out", "e.mcap", "--set", "resolution=24"]) == 0
    assert "renders: e/frame_" in capsys.readouterr().out.replace(str(tmp_path) + "/", "")
    assert (tmp_path / "e.mcap").is_file() and (tmp_path / "e").is_dir() and not (tmp_path / "e.mcap.mcap").exists()


def test_demo_renders_from_raw_images_too(cap_dir, tmp_path, capsys, monkeypatch):
    """A bag of raw Image topics (capture-to-bag's default, what `record` takes from raw cameras): the
    renders take the first camera's raw images as they take compressed ones."""
    monkeypatch.chdir(tmp_path)
    capture_to_bag(cap_dir, tmp_path / "raw.mcap", rate=15.0, masks=False)
    assert main(["demo", "--bag", "raw.mcap", "--out", "d", "--set", "resolution=24"]) == 0
    out = capsys.readouterr().out
    assert "4 occupancy clouds" in out and "renders: d/frame_" in out, out
    assert len(list((tmp_path / "d").glob("frame_*.png"))) == 3


def test_an_interrupted_demo_leaves_all_of_its_outputs_or_none(tmp_path, capsys, monkeypatch):
    """SIGTERM or Ctrl-C while demo renders (OUT.mcap carved, so far renamed into place first): exit 143
    or 130 with one line, and neither OUT.mcap nor OUT/ nor a temporary beside them is left; over an
    earlier run's outputs, those stay as they were. The input bag is never touched."""
    import os
    import shutil
    import signal

    from voxel_carving_ros import cli

    monkeypatch.chdir(tmp_path)
    shutil.copy(cli.find_sample_bag().resolve(), tmp_path / "X.mcap")
    original = (tmp_path / "X.mcap").read_bytes()
    real, calls = cli.write_rgb, []

    def interrupted_at_the_second_render(signum):
        def write(path, image):
            calls.append(path)
            real(path, image)
            if len(calls) == 2:
                os.kill(os.getpid(), signum)
        return write

    def demo(resolution):
        return main(["demo", "--bag", "X.mcap", "--out", "d", "--set", f"resolution={resolution}"])

    monkeypatch.setattr(cli, "write_rgb", interrupted_at_the_second_render(signal.SIGTERM))
    assert demo(1) == 128 + signal.SIGTERM
    assert len(calls) == 2  # the signal came while rendering
    assert capsys.readouterr().err.strip().splitlines()[-1] == "voxel-carving demo: terminated"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X.mcap"]
    monkeypatch.setattr(cli, "write_rgb", real)
    assert demo(2) == 0
    capsys.readouterr()
    before = _files(tmp_path)
    assert len([p for p in before if p.parent.name == "d"]) == 3 and tmp_path / "d.mcap" in before
    calls.clear()
    monkeypatch.setattr(cli, "write_rgb", interrupted_at_the_second_render(signal.SIGINT))
    assert demo(1) == 130 and len(calls) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == "voxel-carving demo: interrupted"
    assert _files(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["X.mcap", "d", "d.mcap"]
    assert (tmp_path / "X.mcap").read_bytes() == original


def test_sigterm_during_demo_leaves_nothing_behind(tmp_path, terminate_while_writing):
    """`kill` (SIGTERM) while demo carves: exit 143 with one line, and neither OUT.mcap nor OUT/ nor a
    temporary beside them is left (as reconstruct)."""
    import shutil
    import signal

    from voxel_carving_ros.cli import find_sample_bag

    shutil.copy(find_sample_bag().resolve(), tmp_path / "X.mcap")
    rc, err = terminate_while_writing(["demo", "--bag", "X.mcap", "--out", "d", "--set", "resolution=1"],
                                      ".d.mcap.partial-*", tmp_path)
    assert rc == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1] == "voxel-carving demo: terminated" and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X.mcap"]


def test_bag_to_capture_reports_what_the_synchroniser_dropped(cap_dir, tmp_path, capsys):
    """Frames that share a stamp form one set, the others are stale: said by camera and cause, not
    '1 frame sets (0 messages skipped)'."""
    from rclpy.serialization import serialize_message

    from voxel_carving_ros.bag import BagWriter

    src = tmp_path / "in.mcap"
    capture_to_bag(cap_dir, src)
    same = tmp_path / "same.mcap"
    contents = BagContents()
    with BagWriter(same) as w:
        for m in read_bag(src, contents=contents):
            cls = Image if m.type_name == "sensor_msgs/msg/Image" else CameraInfo
            msg = deserialize_message(m.data, cls)
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1_767_225_600, 0  # every frame the same stamp
            w.write(m.topic, m.type_name, serialize_message(msg), m.log_time)
        for name, blob in contents.attachments.items():
            w.attach(name, blob)
    assert main(["bag-to-capture", str(same), str(tmp_path / "back")]) == 0
    out = capsys.readouterr().out
    assert "1 frame sets" in out
    assert "messages dropped by the synchroniser: cam0 stale 3, cam1 stale 3, cam2 stale 3, cam3 stale 3" in out, out
    r = bag_to_capture(same, tmp_path / "again", report=lambda line: None)
    assert r["sync_drops"] == {c: {"stale": 3} for c in ("cam0", "cam1", "cam2", "cam3")}


@pytest.mark.parametrize("argv, fragments", [
    (["capture-to-bag", "{cap}", "-o", "{tmp}/o.mcap", "--rate", "inf"], ["--rate", "from 0.001 to 1,000,000 Hz"]),
    (["capture-to-bag", "{cap}", "-o", "{tmp}/o.mcap", "--rate", "nan"], ["--rate"]),
    (["capture-to-bag", "{cap}", "-o", "{tmp}/o.mcap", "--rate", "1e-12"], ["--rate"]),
    (["capture-to-bag", "{cap}", "-o", "{tmp}/o.mcap", "--rate", "2e6"], ["--rate"]),
    (["bag-to-capture", "{tmp}/x.mcap", "{tmp}/o", "--slop", "nan"], ["--slop", "finite"]),
    (["bag-to-capture", "{tmp}/x.mcap", "{tmp}/o", "--slop", "-1"], ["--slop"]),
    (["replay", "{tmp}/x.mcap", "--rate", "nan"], ["--rate"]),
    (["replay", "{tmp}/x.mcap", "--delay", "-1"], ["--delay"]),
    (["replay", "{tmp}/x.mcap", "--remap", "/cam0/image_raw:=bad topic"],
     ["--remap", "/cam0/image_raw:=bad topic", "'bad topic' is not a valid topic name", "alphanumerics"]),
    (["replay", "{tmp}/x.mcap", "--topics", "/nosuch", "/cam0/image_raw", "--delay", "0"],
     ["--topics: /nosuch not in", "its topics: /cam0/camera_info, /cam0/image_raw"]),
    (["replay", "{tmp}/x.mcap", "--remap", "/nosuch:=/other", "--delay", "0"], ["--remap: /nosuch not in"]),
])
def test_bag_command_values_are_checked(cap_dir, tmp_path, capsys, monkeypatch, argv, fragments):
    from voxel_carving_ros.ros.transport import PROFILE

    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(PROFILE))  # replay's note, without changing os.environ
    capture_to_bag(cap_dir, tmp_path / "x.mcap")
    before = sorted(p.name for p in tmp_path.iterdir())
    _refused(capsys, [a.replace("{cap}", str(cap_dir)).replace("{tmp}", str(tmp_path)) for a in argv], *fragments)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_bag_to_capture_slop_is_auto_by_default():
    from voxel_carving_ros.cli import build_parser

    args = build_parser().parse_args(["bag-to-capture", "x.mcap", "out"])
    assert args.slop == 0.0
    from voxel_carving_ros.errors import InputError
    from voxel_carving_ros.sync import ApproxTimeSync

    with pytest.raises(InputError, match="sync_slop: must be a finite number"):
        ApproxTimeSync(["a"], float("nan"))


def test_replay_remap_is_ours_not_rcl(tmp_path, capfd, monkeypatch):
    """`replay --remap a:=b` publishes a on b, and the summary says so; the command line is not handed
    to rcl as ROS arguments (it warned that 'a:=b' is deprecated remap syntax, and applied it again)."""
    from voxel_carving_ros.cli import find_sample_bag

    topic = "/cam0/image_raw/compressed"
    argv = ["replay", str(find_sample_bag()), "--fast", "--delay", "0", "--topics", topic,
            "--remap", f"{topic}:=/elsewhere"]
    monkeypatch.setattr("sys.argv", ["voxel-carving", *argv])
    assert main(argv) == 0
    out, err = capfd.readouterr()
    assert f"  {topic} as /elsewhere: 12" in out, out
    assert "deprecated" not in err and "remap rule" not in err, err

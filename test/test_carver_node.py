"""The live carver node end to end, in-process: capture frames in, occupancy out, against truth."""
import numpy as np
import pytest

pytest.importorskip("rclpy")

from ros_util import CapturePublisher, RosEnv, header, pose_only_rig, shell_of  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.metrics import compare, resample  # noqa: E402
from voxel_carving_ros.ros.carver_node import CarverNode  # noqa: E402
from voxel_carving_ros.ros.convert import read_pointcloud2  # noqa: E402


def make_node(env, cap_dir, threaded=True, **params):
    overrides = [Parameter("rig_file", value=str(cap_dir / "rig.yaml")),
                 Parameter("silhouettes", value=params.pop("silhouettes", "background")),
                 Parameter("background_dir", value=str(cap_dir / "background"))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return env.add(CarverNode(context=env.context, parameter_overrides=overrides, threaded=threaded))


def occupancy_from_cloud(msg, grid):
    return grid.occupancy_of(read_pointcloud2(msg)[0])


def test_end_to_end_against_truth(env, synth_capture):
    cap_dir = synth_capture("moving", n_cameras=5, frames=3)
    cap = Capture(cap_dir)
    node = make_node(env, cap_dir, output_voxels="all", resolution=64)
    tester = env.add(Node("tester", context=env.context))
    got = []
    tester.create_subscription(PointCloud2, "/voxel_carver/occupancy", got.append, 10)
    pub = CapturePublisher(tester, cap)
    assert env.spin_until(lambda: all(p.get_subscription_count() for p in pub.image_pubs.values())
                          and node.pub_cloud.get_subscription_count(), timeout=5)  # discovery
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


def test_live_node_takes_camera_messages_on_its_own_thread(env, synth_capture):
    """Live (threaded), the camera subscriptions and their QoS event handlers are served by the node's
    taker thread, never by the executor; a subscription remade for a publisher's reliability is served
    again; destroying the node stops the thread."""
    import threading

    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from voxel_carving_ros.ros.convert import rgb_to_image_msg

    cap_dir = synth_capture("moving", n_cameras=3, frames=2)
    cap = Capture(cap_dir)
    node = make_node(env, cap_dir, resolution=24)
    taker, links = node._taker, list(node.links.values())
    assert links and all(link.sub.callback_group is taker.group for link in links)
    assert all(not taker.group.can_execute(link.sub) for link in links)
    handlers = [h for link in links for h in link.sub.event_handlers]
    assert handlers and all(h.callback_group is taker.group for h in handlers)
    threads = set()
    cb = links[0].callback  # what the remade subscription will call: the threads it is called on noted
    links[0].callback = lambda msg: (threads.add(threading.current_thread().name), cb(msg))
    tester = env.add(Node("tester", context=env.context))
    got = []
    tester.create_subscription(PointCloud2, "/voxel_carver/occupancy", got.append, 10)
    qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)  # auto remakes the subscriptions reliable
    pubs = {c: tester.create_publisher(Image, f"/{c}/image_raw", qos) for c in cap.rig.names}
    assert env.spin_until(lambda: all(link.reliability == "reliable" for link in links)
                          and all(p.get_subscription_count() for p in pubs.values()), timeout=10)
    assert all(link.sub.callback_group is taker.group for link in links)
    # the remade readers match a moment after they exist: a frame set is published again, under a new
    # stamp, until its cloud comes (deadline 10 s)
    n, sets = 0, [[rgb_to_image_msg(cap.image(c, f)) for c in pubs] for f in cap.frames]
    for i in range(len(sets)):
        for _ in range(50):
            n += 1
            for pub, msg in zip(pubs.values(), sets[i]):
                msg.header = header(10**9 + n * 33_000_000)
                pub.publish(msg)
            if env.spin_until(lambda: len(got) > i, timeout=0.2):
                break
        assert len(got) > i, f"no cloud for frame set {i}"
    assert node.sync.stats[cap.rig.names[1]].received >= len(cap.frames)
    assert threads == {"vc_taker"}
    node.destroy_node()
    assert not taker._thread.is_alive()


def test_live_node_serves_qos_events_on_the_taker(env, synth_capture):
    """A reliable camera subscription's QoS events reach their callbacks on the taker thread: a
    best-effort publisher (which can never match it) raises the incompatible-QoS event there."""
    import threading

    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    cap_dir = synth_capture("moving", n_cameras=3, frames=2)
    node = make_node(env, cap_dir, resolution=24, image_reliability="reliable")
    link = next(iter(node.links.values()))
    seen = []
    link.event_callbacks.incompatible_qos = lambda info: seen.append(threading.current_thread().name)
    link.reliability = ""  # remade with the callback above
    link.follow(node, node.params)
    tester = env.add(Node("tester", context=env.context))
    tester.create_publisher(Image, link.topic, QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert env.spin_until(lambda: seen, timeout=10), "no incompatible-QoS event"
    assert set(seen) == {"vc_taker"}


def test_a_publisher_that_can_never_match_is_said_in_diagnostics(env, synth_capture):
    """A reliable camera subscription whose publisher is best effort never gets a message: the
    synchronisation status, waiting for that topic, says why (only the log did)."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    cap_dir = synth_capture("moving", n_cameras=3, frames=2)
    node = make_node(env, cap_dir, resolution=24, image_reliability="reliable")
    link = next(iter(node.links.values()))
    tester = env.add(Node("tester", context=env.context))
    tester.create_publisher(Image, link.topic, QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))

    def said():
        node._check_links()
        sync = next(s for s in carver_diagnostics(node).status if s.name.endswith("synchronisation"))
        return f"({link.topic}: 1 best-effort publisher(s) never reach this reliable subscription " \
               f"(image_reliability: reliable); use auto or best_effort)" in sync.message and sync.message
    assert env.spin_until(said, timeout=10), next(
        s for s in carver_diagnostics(node).status if s.name.endswith("synchronisation")).message
    assert said().startswith("waiting for the first message on ")


# --- deterministic (threaded=False) node tests: every set is processed inside the callback -----------
class Harness:
    """A carver node plus a tester node publishing a capture and collecting the outputs."""

    def __init__(self, env, cap_dir, rig_file=None, **params):
        self.env, self.cap = env, Capture(cap_dir)
        overrides = {"rig_file": str(rig_file or cap_dir / "rig.yaml"), "silhouettes": "background",
                     "background_dir": str(cap_dir / "background"), "resolution": 64, "output_voxels": "all",
                     "camera_timeout": 5.0}
        overrides.update(params)
        self.node = env.add(CarverNode(context=env.context, threaded=params.pop("threaded", False),
                                       parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()
                                                            if k != "threaded"]))
        self.tester = env.add(Node("tester", context=env.context))
        self.clouds = []
        self.tester.create_subscription(PointCloud2, "/voxel_carver/occupancy", self.clouds.append, 50)
        self.pub = CapturePublisher(self.tester, self.cap)
        self.wait_matched()

    def wait_matched(self, timeout=5.0):
        """Discovery done: every camera publisher reaches the node, and the node's cloud the tester."""
        pubs = list(self.pub.image_pubs.values()) + list(self.pub.info_pubs.values())
        assert self.env.spin_until(lambda: all(p.get_subscription_count() for p in pubs
                                               if p.topic_name in self.node_topics())
                                   and self.node.pub_cloud.get_subscription_count(), timeout)

    def node_topics(self):
        return {t for t, _ in self.node.get_subscriber_names_and_types_by_node(self.node.get_name(), "/")} | \
            {link.topic for link in self.node.links.values()}

    def frame(self, i, **kw):
        self.pub.publish(self.cap.frames[i % len(self.cap.frames)], 10**9 + i * 33_000_000, **kw)

    def wait(self, n, timeout=5.0):
        return self.env.spin_until(lambda: len(self.clouds) >= n, timeout)

    def occupancy(self, k=-1):
        grid = self.node._reconstructor(tuple(self.cap.rig.names)).grid
        return occupancy_from_cloud(self.clouds[k], grid)


@pytest.fixture
def small_capture(synth_capture):
    return synth_capture("moving", n_cameras=4, frames=2)


@pytest.mark.parametrize("encoding", ["bgr8", "rgba8", "bgra8"])
def test_colour_encodings_give_same_occupancy(env, small_capture, encoding):
    h = Harness(env, small_capture)
    h.frame(0)
    assert h.wait(1)
    h.frame(1, encoding=encoding)
    assert h.wait(2)
    h.frame(2)  # frame index 2 = frame 0 again, rgb8
    assert h.wait(3)
    ref = h.occupancy(0)
    assert ref.sum() > 100
    np.testing.assert_array_equal(h.occupancy(2), ref)
    c_ref, c_enc = read_pointcloud2(h.clouds[0])[1], read_pointcloud2(h.clouds[2])[1]
    np.testing.assert_array_equal(c_ref, c_enc)
    assert h.occupancy(1).sum() > 100 and not np.array_equal(h.occupancy(1), ref)  # frame 1 differs (moving)


def test_mono8_with_learned_background(env, small_capture):
    """mono8 cameras: ~/capture_background learns the empty scene from the live (grey) stream."""
    from std_srvs.srv import Trigger

    from voxel_carving_ros.ros.convert import rgb_to_image_msg

    h = Harness(env, small_capture, background_dir="", background_frames=3, bg_threshold=12.0)
    assert h.node.state.startswith("no background")
    cli = h.tester.create_client(Trigger, "/voxel_carver/capture_background")
    assert cli.wait_for_service(timeout_sec=5)
    fut = cli.call_async(Trigger.Request())
    env.spin_until(fut.done)
    assert fut.result().success and "3 frame sets" in fut.result().message
    bgs = {c: h.cap.background(c) for c in h.cap.rig.names}
    for i in range(3):  # the empty scene
        for c in h.cap.rig.cameras:
            h.pub.image_pubs[c.name].publish(rgb_to_image_msg(bgs[c.name], header(10**9 + i * 33_000_000), "mono8"))
        assert env.spin_until(lambda: h.node.sync.sets_emitted == i + 1, timeout=5)
    assert env.spin_until(lambda: len(h.node.backgrounds) == 4)
    # nothing published while there was no background; the set that completed it is empty space
    assert len(h.clouds) <= 1 and all(c.width == 0 for c in h.clouds)
    h.frame(3, encoding="mono8")
    assert env.spin_until(lambda: any(c.width > 0 for c in h.clouds), timeout=5)
    truth = h.cap.truth(h.cap.frames[1])
    grid = h.node._reconstructor(tuple(h.cap.rig.names)).grid
    k = max(i for i, c in enumerate(h.clouds) if c.width > 0)
    m = compare(h.occupancy(k), resample(truth[2]["visual_hull"], truth[1], grid))
    # grey loses the colour contrast between the red ball and the brown floor: IoU 0.90 measured
    # against 0.98 for colour; what matters here is that learned backgrounds work at all
    assert m["iou"] > 0.85 and m["precision"] > 0.95, m


def test_step_padding_and_compressed(env, small_capture):
    from sensor_msgs.msg import CompressedImage, Image

    from voxel_carving_ros.ros.convert import rgb_to_compressed_msg

    h = Harness(env, small_capture)
    h.frame(0)
    assert h.wait(1)
    # the same frame with 7 bytes of garbage padding per row
    for c in h.cap.rig.cameras:
        rgb = h.pub.image(c.name, h.cap.frames[0])
        H, W, _ = rgb.shape
        padded = np.full((H, W * 3 + 7), 0xAB, np.uint8)
        padded[:, : W * 3] = rgb.reshape(H, -1)
        msg = Image(header=header(2 * 10**9, c.name), height=H, width=W, encoding="rgb8", step=W * 3 + 7,
                    data=padded.tobytes())
        h.pub.image_pubs[c.name].publish(msg)
    assert h.wait(2)
    np.testing.assert_array_equal(h.occupancy(1), h.occupancy(0))

    env2 = RosEnv()
    try:
        h2 = Harness(env2, small_capture, image_transport="compressed")
        pubs = {c.name: h2.tester.create_publisher(CompressedImage, f"/{c.name}/image_raw/compressed",
                                                   h2.pub.image_pubs[c.name].qos_profile)
                for c in h2.cap.rig.cameras}
        assert env2.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()), timeout=5)
        for c in h2.cap.rig.cameras:
            pubs[c.name].publish(rgb_to_compressed_msg(h2.pub.image(c.name, h2.cap.frames[0]),
                                                       header(10**9, c.name), fmt="png"))
        assert h2.wait(1)
        np.testing.assert_array_equal(h2.occupancy(0), h.occupancy(0))  # png is lossless
    finally:
        env2.close()


def test_camera_info_only_intrinsics(env, small_capture, tmp_path):
    h = Harness(env, small_capture, rig_file=pose_only_rig(small_capture, tmp_path))
    assert h.node.state.startswith("waiting for camera_info of cam0")
    # a CameraInfo that disagrees with the image size is reported, not trusted
    from voxel_carving_ros.ros.convert import camera_info_msg, rgb_to_image_msg

    cam0 = h.cap.rig.camera("cam0")
    for c in h.cap.rig.cameras:
        info = camera_info_msg(c, header(10**9, c.name))
        if c.name == "cam0":
            info.width, info.height = 320, 240
        h.pub.info_pubs[c.name].publish(info)
    assert env.spin_until(lambda: len(h.node._info_pending) == 4, timeout=5)  # every CameraInfo is in
    for c in h.cap.rig.cameras:
        h.pub.image_pubs[c.name].publish(rgb_to_image_msg(h.pub.image(c.name, h.cap.frames[0]), header(10**9, c.name)))
    # the set forms and is refused (cam0 has no trusted intrinsics): wait for that, not for a time
    assert env.spin_until(lambda: h.node.drops["not_ready"] == 1, timeout=5), dict(h.node.drops)
    assert h.node.processed == 0 and h.clouds == []
    assert "cam0" in h.node.state and not h.node.rig.camera("cam0").has_intrinsics
    assert h.node.rig.camera("cam1").has_intrinsics
    h.frame(1)  # proper CameraInfo for all
    assert h.wait(1)
    np.testing.assert_allclose(h.node.rig.camera("cam0").K, cam0.K)
    assert h.occupancy().sum() > 100
    # a re-calibration on camera_info (fx, fy 2 % longer, a fisheye lens model) is applied and rebuilds
    import copy

    recal = copy.deepcopy(h.cap.rig.camera("cam2"))
    recal.K = recal.K @ np.diag([1.02, 1.02, 1.0])
    recal.D, recal.distortion_model = np.array([0.01, 0.0, 0.0, 0.0]), "equidistant"
    h.pub.info_pubs["cam2"].publish(camera_info_msg(recal, header(10**9 + 66_000_000, "cam2")))
    for c in h.cap.rig.cameras:
        h.pub.image_pubs[c.name].publish(rgb_to_image_msg(h.pub.image(c.name, h.cap.frames[0]),
                                                          header(10**9 + 66_000_000, c.name)))
    assert h.wait(2)
    cam2 = h.node.rig.camera("cam2")
    np.testing.assert_allclose(cam2.K, recal.K)
    assert cam2.distortion_model == "equidistant"
    # (visual_hull seeds nothing, so no reset is counted: the rebuilt reconstructor carries the new K)
    assert h.node.seeding["last_reset"] == "" and h.node._reset_reason == "intrinsics of camera 'cam2' changed"
    assert h.node._reconstructor(tuple(h.cap.rig.names)).rig.camera("cam2").K[0, 0] == recal.K[0, 0]


def test_jittered_out_of_order_lagging(env, small_capture):
    h = Harness(env, small_capture, sync_slop=0.008)
    rng = np.random.default_rng(3)
    names = h.cap.rig.names
    jitter_prev = {}
    for i in range(6):
        jitter = {c: int(rng.integers(-3_000_000, 3_000_000)) for c in names}
        order = list(rng.permutation(names[1:]))
        h.frame(i, cameras=order[:2], jitter=jitter)  # two cameras now, in shuffled order
        env.spin_for(0.02)
        h.frame(i, cameras=order[2:], jitter=jitter)
        if i > 0:  # cam0 lags one frame behind everyone
            h.frame(i - 1, cameras=[names[0]], jitter=jitter_prev)
        jitter_prev = jitter
        env.spin_for(0.05)
    h.frame(5, cameras=[names[0]], jitter=jitter_prev)
    assert h.wait(6)
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in h.clouds]
    assert stamps == sorted(stamps) and len(stamps) == 6
    for i, s in enumerate(stamps):
        assert abs(s - (10**9 + i * 33_000_000)) <= 3_000_000
    st = h.node.sync.stats
    assert all(sum(st[c].drops.values()) == 0 for c in names)


class _Log:
    """A stand-in for a node's logger that keeps what it is told, by level."""

    def __init__(self):
        self.lines = []

    def __getattr__(self, level):
        return lambda msg, *a, **k: self.lines.append((level, msg))


def test_a_camera_that_sends_only_masks_carves_and_the_others_colour(env, small_capture):
    """silhouettes mask_topic with colour: cam0 sends its masks and no images, and cam1's images come at
    the wrong size (rejected). Once cam0's image topic times out, every frame set is carved from all four
    cameras' masks (checked voxel by voxel against a plain projection of each centre into them) and
    coloured from cam2 and cam3 (each coloured point has the colour of its projection in one of them);
    the log and /diagnostics say that only the colour goes without cam0, and its rate counts its masks."""
    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, small_capture, silhouettes="mask_topic", colour=True, camera_timeout=0.3, resolution=32)
    log = _Log()
    h.node.get_logger = lambda: log
    names = h.cap.rig.names
    small = {"cam1": np.zeros((40, 50, 3), np.uint8)}  # not the camera's 160x120 (nor its aspect)
    real_image = h.pub.image
    h.pub.image = lambda cam, frame: small.get(cam, real_image(cam, frame))
    said = []
    for i in range(30):
        h.pub.publish(h.cap.frames[i % 2], 10**9 + i * 33_000_000, masks=True, images=names[1:])
        env.spin_for(0.03)
        if h.node.sync.dead():
            said.append(carver_diagnostics(h.node).status[0].message)
    assert h.wait(3)
    went = [m for lv, m in log.lines if lv == "warning" and "no message for over" in m]
    assert went == ["/cam0/image_raw: no message for over 0.3 s while the other cameras publish: colouring without "
                    "it (its masks still carve)"], log.lines
    assert said and all("cam0" in m and "colouring without it" in m for m in said), said
    assert any("/cam1/image_raw: image is 50x40" in m for _, m in log.lines), log.lines
    assert h.node.rates["cam0"].rate() > 10  # its masks, at about 30 Hz
    grid = h.node._reconstructor(tuple(names)).grid
    centres = grid.all_centres()
    last = h.clouds[-1]
    i = round((last.header.stamp.sec * 10**9 + last.header.stamp.nanosec - 10**9) / 33_000_000)
    frame = h.cap.frames[i % 2]  # the last cloud's frame set
    inside = np.ones(len(centres), bool)
    for name in names:
        col, row, ok = h.cap.rig.camera(name).pixel_of(centres)
        inside &= ok & (h.cap.mask(name, frame)[np.where(ok, row, 0), np.where(ok, col, 0)] > 0)
    xyz, rgb = read_pointcloud2(last)
    got = grid.occupancy_of(xyz).astype(bool)
    assert inside.any() and np.array_equal(got, inside.reshape(grid.shape)), (got.sum(), inside.sum())
    # each surface voxel (a 6-neighbour empty; the interior takes its neighbours' colours) has the colour
    # of its centre's pixel in cam2 or cam3, whichever is nearer to it
    shell = shell_of(got)
    ijk = np.floor((xyz - np.asarray(grid.origin)) / grid.voxel_size).astype(int)
    on = shell[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    near = np.full(int(on.sum()), np.inf)
    for name in ("cam2", "cam3"):
        col, row, ok = h.cap.rig.camera(name).pixel_of(xyz[on].astype(np.float64))
        diff = np.abs(h.cap.image(name, frame)[np.where(ok, row, 0), np.where(ok, col, 0)].astype(int)
                      - rgb[on].astype(int)).max(axis=1)
        near = np.minimum(near, np.where(ok, diff, np.inf))
    assert on.sum() > 50 and np.median(near) <= 12, (on.sum(), np.median(near))


def test_a_camera_without_images_refuses_what_needs_them(env, small_capture):
    """A node told a camera sends no images (imageless, as process is for a bag without its image topic)
    subscribes none of its images, refuses a method that needs every camera's images, naming it, and a
    name that is not the rig's; the dead-channel words name who only loses colour and who is not carved."""
    from rclpy.parameter import Parameter as P

    h = Harness(env, small_capture, silhouettes="mask_topic", colour=True)
    names = h.cap.rig.names
    node = CarverNode(context=env.context, threaded=False, imageless={"cam2"}, parameter_overrides=[
        P("rig_file", value=str(small_capture / "rig.yaml")), P("silhouettes", value="mask_topic"),
        P("colour", value=True), P("resolution", value=16)])
    env.add(node)
    assert "/cam2/image_raw" not in {link.topic for link in node.links.values()}
    assert "cam2" not in node.sync.channels and "cam2/mask" in node.sync.channels
    res = node.set_parameters([P("method", value="gvc")])[0]
    assert not res.successful and res.reason == "method gvc needs every camera's images, and cam2 sends none (only " \
        "masks)", res.reason
    with pytest.raises(ValueError, match="imageless: cam9 not among the rig's cameras"):
        CarverNode(context=env.context, threaded=False, imageless={"cam9"}, parameter_overrides=[
            P("rig_file", value=str(small_capture / "rig.yaml")), P("silhouettes", value="mask_topic")])
    words = h.node.without_a_camera
    assert words(["cam2"]) == "colouring without it (its masks still carve)"
    assert words(["cam1", "cam2"]) == "colouring without cam1, cam2 (their masks still carve)"
    assert names and words(["cam3/mask"]) == "carving without it"


def test_dead_camera_continue_and_wait(env, small_capture):
    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, small_capture, camera_timeout=0.3)
    log = _Log()
    h.node.get_logger = lambda: log
    h.frame(0)
    assert h.wait(1)
    alive = h.cap.rig.names[:3]
    dead_seen, while_dead = set(), []
    for i in range(1, 25):  # cam3 dies; the others go on at ~30 Hz
        h.frame(i, cameras=alive)
        env.spin_for(0.03)
        dead = h.node.sync.dead()
        dead_seen.update(dead)
        if dead:  # what /diagnostics says while it is dead (read now: the stream pauses after the loop)
            while_dead.append(carver_diagnostics(h.node).status[0])
    assert h.wait(10)
    assert dead_seen == {"cam3"}
    full, degraded = h.occupancy(0), h.occupancy(-1)
    assert degraded.sum() >= full.sum()  # fewer views can only carve less
    st = h.node.sync.stats
    # every degraded set is carved and published (the last clouds may still be in flight)
    assert env.spin_until(lambda: st["cam3"].drops["missing"] == len(h.clouds) - 1, timeout=3)
    assert while_dead and all(s.level == b"\x01" and "cam3" in s.message and "carving without it" in s.message
                              for s in while_dead)
    # and the log says so once, naming the topic (then once more when it comes back)
    went = [m for lv, m in log.lines if lv == "warning" and "no message for over" in m]
    assert went == ["/cam3/image_raw: no message for over 0.3 s while the other cameras publish: carving without it"]
    # every camera silent: the stream pauses (no camera is dead then), and cam3, which sent nothing, is not
    # "back" (it was said of cameras that never published)
    assert env.spin_until(lambda: not h.node.sync.dead(), timeout=3)
    h.node._poll()
    assert not any("messages again" in m for _, m in log.lines), log.lines
    h.frame(25)
    assert env.spin_until(lambda: any(m == "/cam3/image_raw: messages again" for _, m in log.lines), timeout=3)

    env2 = RosEnv()
    try:
        w = Harness(env2, small_capture, camera_timeout=0.3, degraded_mode="wait")
        w.frame(0)
        assert w.wait(1)
        for i in range(1, 25):  # paced so that cam3 times out meanwhile (slower only makes it deader)
            w.frame(i, cameras=alive)
            env2.spin_for(0.03)
        assert env2.spin_until(lambda: w.node.sync.stats["cam0"].received == 25, timeout=5)
        assert len(w.clouds) == 1 and w.node.processed == 1
        assert w.node.sync.queued("cam0") == w.node.params.queue_size
        assert w.node.sync.stats["cam0"].drops["overflow"] == 24 - w.node.params.queue_size
    finally:
        env2.close()


def test_malformed_image_rejected_node_keeps_running(env, small_capture, monkeypatch):
    from sensor_msgs.msg import Image

    h = Harness(env, small_capture)
    for c in h.cap.rig.cameras:
        if c.name == "cam1":
            bad = Image(header=header(10**9, c.name), height=c.height, width=c.width, encoding="rgb8",
                        step=c.width * 3, data=bytes(100))
            h.pub.image_pubs[c.name].publish(bad)
        else:
            h.pub.image_pubs[c.name].publish(
                __import__("voxel_carving_ros.ros.convert", fromlist=["x"]).rgb_to_image_msg(
                    h.pub.image(c.name, h.cap.frames[0]), header(10**9, c.name)))
    assert env.spin_until(lambda: h.node.bad["cam1"] == 1, timeout=5)
    assert h.node.processed == 1  # the set is carved from the other three (degraded_mode: continue)
    h.frame(1)
    assert h.wait(1)  # the next good frame set is carved
    assert h.occupancy().sum() > 100
    from voxel_carving_ros.ros import diagnostics

    sync = diagnostics.carver_diagnostics(h.node).status[0]
    assert sync.level == diagnostics.WARN and sync.message.startswith("rejected messages from cam1 in the last")
    assert {kv.key: kv.value for kv in sync.values}["cam1.rejected_messages"] == "1"
    # a window later, with good frame sets since: the camera is fine again, and the total is kept
    start = diagnostics.CLOCK()
    monkeypatch.setattr(diagnostics, "CLOCK", lambda: start + h.node.error_rate.window + 1)
    sync = diagnostics.carver_diagnostics(h.node).status[0]
    assert sync.level == diagnostics.OK and "rejected" not in sync.message, sync.message
    assert {kv.key: kv.value for kv in sync.values}["cam1.rejected_messages"] == "1"


def test_the_nodes_own_silhouettes_value_is_no_change(env, small_capture):
    """silhouettes: masks runs as mask_topic; setting masks again (ros2 param load of the file it started
    with) changes nothing and does not make a request with other, live values fail."""
    node = env.add(CarverNode(context=env.context, parameter_overrides=[
        Parameter("rig_file", value=str(small_capture / "rig.yaml")), Parameter("silhouettes", value="masks")]))
    assert node.get_parameter("silhouettes").value == "masks" and node.params.silhouettes == "mask_topic"
    r = node.set_parameters_atomically([Parameter("silhouettes", value="masks"),
                                        Parameter("mask_threshold", value=100)])
    assert r.successful, r.reason
    assert node.params.mask_threshold == 100 and node.params.silhouettes == "mask_topic"
    r = node.set_parameters([Parameter("silhouettes", value="background")])[0]
    assert not r.successful and "restart" in r.reason


def test_cameras_that_come_and_go_keep_two_reconstructors_a_worker(env, small_capture):
    """One reconstructor per subset of live cameras ever seen would hold up to 2^N grids: the whole rig's
    and the latest subset's are kept."""
    import itertools

    node = env.add(CarverNode(context=env.context, parameter_overrides=[
        Parameter("rig_file", value=str(small_capture / "rig.yaml")), Parameter("resolution", value=24)]))
    names = tuple(node.rig.names)
    whole = node._reconstructor(names)
    subsets = [c for n in (2, 3) for c in itertools.combinations(names, n)]
    assert len(subsets) == 10
    for sub in subsets:
        rec = node._reconstructor(sub)
        assert rec.rig.names == list(sub) and node._reconstructor(sub) is rec  # reused while it is the latest
        assert set(node._reconstructors) == {(0, names), (0, sub)}
    assert node._reconstructor(names) is whole


def test_integers_given_for_float_parameters_are_stored_as_doubles(env, small_capture):
    """`-p photo_threshold:=12` (YAML reads an integer): the node runs with 12.0 and `ros2 param get`
    (any reader of the parameter) sees a double, as the field's type is, at start-up and when set."""
    node = make_node(env, small_capture, photo_threshold=12, volume_min=[-1, -1, 0], resolution=24)
    assert node.params.photo_threshold == 12.0 and isinstance(node.params.photo_threshold, float)
    p = node.get_parameter("photo_threshold")
    assert p.type_ == Parameter.Type.DOUBLE and p.value == 12.0
    v = node.get_parameter("volume_min")
    assert v.type_ == Parameter.Type.DOUBLE_ARRAY and list(v.value) == [-1.0, -1.0, 0.0]
    assert node.get_parameter("resolution").type_ == Parameter.Type.INTEGER  # an int field stays int
    r = node.set_parameters([Parameter("photo_threshold", value=20)])[0]
    assert r.successful, r.reason
    assert node.get_parameter("photo_threshold").type_ == Parameter.Type.DOUBLE and node.params.photo_threshold == 20.0


def test_parameters_live_rebuild_and_rejection(env, small_capture):
    h = Harness(env, small_capture)
    node = h.node
    r = node.set_parameters([Parameter("voxel_size", value=-1.0)])[0]
    assert not r.successful and "voxel_size" in r.reason
    r = node.set_parameters([Parameter("silhouettes", value="depth")])[0]
    assert not r.successful and r.reason.startswith("silhouettes")
    r = node.set_parameters([Parameter("rig_file", value="/elsewhere.yaml")])[0]
    assert not r.successful and "rig_file" in r.reason and "restart" in r.reason
    r = node.set_parameters([Parameter("bg_threshold", value=45)])[0]  # an int for a float is fine
    assert r.successful and node.params.bg_threshold == 45.0
    assert node.get_parameter("bg_threshold").type_ == Parameter.Type.DOUBLE  # and stored as the double it means
    h.frame(0)
    assert h.wait(1)
    n_before = len(read_pointcloud2(h.clouds[-1])[0])
    r = node.set_parameters([Parameter("resolution", value=24)])[0]
    assert r.successful
    h.frame(1)
    assert h.wait(2)
    xyz = read_pointcloud2(h.clouds[-1])[0]
    assert 0 < len(xyz) < n_before / 4  # 24 instead of 64 voxels an edge: far fewer voxels
    assert node._reconstructor(tuple(h.cap.rig.names)).grid.shape[0] == 24
    # the volume one corner at a time (as `ros2 param set` does): the other corner stays the rig's
    lo, hi = (np.asarray(v, float) for v in h.cap.rig.volume)
    r = node.set_parameters([Parameter("volume_min", value=list(lo + 0.25 * (hi - lo)))])[0]
    assert r.successful, r.reason
    grid = node._reconstructor(tuple(h.cap.rig.names)).grid
    assert np.allclose(grid.min, lo + 0.25 * (hi - lo)) and np.all(grid.max <= hi + 1e-9)
    r = node.set_parameters([Parameter("volume_max", value=list(lo + 0.1 * (hi - lo)))])[0]  # below volume_min
    assert not r.successful and "volume" in r.reason and "below" in r.reason, r.reason
    r = node.set_parameters([Parameter("volume_max", value=list(hi))])[0]
    assert r.successful, r.reason
    # a parameter the node never declared, as `ros2 param set` sends it: refused naming it and the closest
    from rcl_interfaces.srv import SetParameters

    cli = h.tester.create_client(SetParameters, "/voxel_carver/set_parameters")
    assert cli.wait_for_service(timeout_sec=5)
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter("resolutoin", value=24).to_parameter_msg()]))
    assert env.spin_until(fut.done, timeout=5)
    reason = fut.result().results[0].reason
    assert not fut.result().results[0].successful and "resolutoin (did you mean resolution?)" in reason, reason


def test_reset_service_clears_queues(env, small_capture):
    from std_srvs.srv import Trigger

    h = Harness(env, small_capture)
    h.frame(0, cameras=h.cap.rig.names[:2])
    assert env.spin_until(lambda: h.node.sync.queued("cam0") == 1 and h.node.sync.queued("cam1") == 1, timeout=5)
    cli = h.tester.create_client(Trigger, "/voxel_carver/reset")
    assert cli.wait_for_service(timeout_sec=5)
    fut = cli.call_async(Trigger.Request())
    env.spin_until(fut.done)
    assert fut.result().success
    assert h.node.sync.queued("cam0") == 0


def test_markers_silhouettes_and_diagnostics(env, small_capture):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image
    from visualization_msgs.msg import Marker, MarkerArray

    h = Harness(env, small_capture, publish_silhouettes=True, output_voxels="surface", diagnostics_period=0.2)
    markers, sils, diags = [], [], []
    h.tester.create_subscription(MarkerArray, "/voxel_carver/markers", markers.append, 10)
    h.tester.create_subscription(Image, "/voxel_carver/silhouette/cam2", sils.append, 10)
    h.tester.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    assert env.spin_until(lambda: h.node.pub_markers.get_subscription_count()
                          and h.node.pub_diag.get_subscription_count(), timeout=5)  # discovery
    h.frame(0)
    assert h.wait(1) and env.spin_until(lambda: markers and sils and diags, timeout=5)
    xyz, rgb = read_pointcloud2(h.clouds[0])
    cubes, box = markers[0].markers
    assert cubes.type == Marker.CUBE_LIST and box.type == Marker.LINE_LIST and len(box.points) == 24
    assert cubes.header.frame_id == "world" and cubes.header.stamp == h.clouds[0].header.stamp
    pts = np.array([(p.x, p.y, p.z) for p in cubes.points])
    np.testing.assert_allclose(pts, xyz, atol=1e-6)
    cols = np.array([(c.r, c.g, c.b) for c in cubes.colors])
    np.testing.assert_allclose(cols * 255, rgb, atol=0.5)
    grid = h.node._reconstructor(tuple(h.cap.rig.names)).grid
    assert cubes.scale.x == pytest.approx(grid.voxel_size)
    mask = np.frombuffer(bytes(sils[0].data), np.uint8).reshape(120, 160)
    truth_mask = h.cap.mask("cam2", h.cap.frames[0]) > 127
    inter = ((mask > 0) & truth_mask).sum()
    assert inter / ((mask > 0) | truth_mask).sum() > 0.9

    def processed(d):
        return any(kv.key == "processed" and kv.value == "1" for s in d.status for kv in s.values)

    assert env.spin_until(lambda: any(processed(d) for d in diags), timeout=3)
    status = {s.name: s for s in [d for d in diags if processed(d)][-1].status}
    rec = status["voxel_carver: reconstruction"]
    values = {kv.key: kv.value for kv in rec.values}
    # (the harness stamps its frames 1 s after 1970: the note on their age follows)
    assert rec.level == b"\x00" and rec.message.startswith("ok (frame set stamps are"), rec.message
    assert int(values["processed"]) == 1 and int(values["occupied_voxels"]) > 0
    assert "carve_ms.median" in values and "latency_ms.p99" in values
    sync = {kv.key: kv.value for kv in status["voxel_carver: synchronisation"].values}
    assert sync["cam0.received"] == "1"


def test_truncated_serialized_image_rejected_node_keeps_running(env, small_capture):
    """Camera subscriptions are raw: bytes that are not a whole Image (a publisher sending serialized
    data of its own) are rejected with the topic named, and the node carves the next good set."""
    from rclpy.serialization import serialize_message

    from voxel_carving_ros.ros.convert import rgb_to_image_msg

    h = Harness(env, small_capture)
    for c in h.cap.rig.cameras:
        buf = serialize_message(rgb_to_image_msg(h.pub.image(c.name, h.cap.frames[0]), header(10**9, c.name)))
        h.pub.image_pubs[c.name].publish(buf[:64] if c.name == "cam2" else buf)  # cam2: cut off in its data
    assert env.spin_until(lambda: h.node.bad["cam2"] == 1, 5.0)
    h.frame(1)
    assert h.wait(1)
    assert h.occupancy().sum() > 100


def test_run_node_config_error_is_one_line_but_a_bug_keeps_its_traceback(capsys, monkeypatch):
    """run_node (the executables' main): a configuration error while building the node is one line and
    exit 2; an exception out of spinning is a bug, raised with its traceback, not called config."""
    from rclpy.node import Node

    from voxel_carving_ros.rig import RigError
    from voxel_carving_ros.ros import spin
    from voxel_carving_ros.ros.spin import run_node

    monkeypatch.setattr(spin, "use_large_image_profile", lambda: "transport: as the test process has it")

    def bad_config():
        raise RigError("rig.yaml: camera 'cam9': K is not 3x3")

    assert run_node(bad_config, "carver_node", args=[]) == 2
    assert capsys.readouterr().err.strip() == "carver_node: error: rig.yaml: camera 'cam9': K is not 3x3"

    def buggy():
        node = Node("buggy")

        def tick():
            raise ValueError("a bug in a callback")
        node.create_timer(0.01, tick)
        return node

    with pytest.raises(ValueError, match="a bug in a callback"):
        run_node(buggy, "carver_node", args=[])


def _status(diags, name):
    for d in reversed(diags):
        for s in d.status:
            if s.name == f"voxel_carver: {name}":
                return s, {kv.key: kv.value for kv in s.values}
    return None, {}


def test_diagnostics_say_what_is_awaited_and_name_a_degenerate_camera(env, small_capture):
    """No camera publishing: WARN naming the topics awaited (not OK). A camera whose image equals its
    background (empty silhouette): the reconstruction WARNs naming it."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    h = Harness(env, small_capture, diagnostics_period=0.1)
    diags = []
    h.tester.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    assert env.spin_until(lambda: _status(diags, "synchronisation")[0] is not None, timeout=5)
    sync, _ = _status(diags, "synchronisation")
    assert sync.level == DiagnosticStatus.WARN
    assert sync.message.startswith("waiting for the first message on /cam0/image_raw")
    h.frame(0)
    assert h.wait(1)
    diags.clear()
    assert env.spin_until(lambda: _status(diags, "reconstruction")[1].get("processed") == "1", timeout=5)
    rec, values = _status(diags, "reconstruction")
    assert rec.level == DiagnosticStatus.OK and not any(k.startswith("warning.") for k in values)
    h.pub.cache[("cam1", h.cap.frames[1])] = h.node.backgrounds["cam1"]  # cam1 sees an empty scene
    h.frame(1)
    assert h.wait(2)
    diags.clear()
    assert env.spin_until(lambda: _status(diags, "reconstruction")[1].get("processed") == "2", timeout=5)
    rec, values = _status(diags, "reconstruction")
    assert rec.level == DiagnosticStatus.WARN and "camera 'cam1': empty silhouette" in rec.message
    assert "warning.empty_silhouette.cam1" in values and "warning.nothing_occupied" in values


def test_diagnostics_say_when_stamps_are_far_from_the_nodes_clock(env, small_capture):
    """A recording replayed with its own stamps: the latency measures their age, and the status says
    so; stamps from the node's clock (live cameras) get no such note."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, small_capture)
    h.frame(0)  # stamped 1 s after 1970
    assert h.wait(1)
    status = carver_diagnostics(h.node).status[1]
    assert status.level == DiagnosticStatus.OK and "s behind the node's clock: latency_ms measures that" in \
        status.message, status.message
    h2 = Harness(env, small_capture)
    h2.node.now_ns = lambda: 10**9 + 40_000_000  # a live clock: 40 ms after the frame set's stamp
    h2.frame(0)
    assert h2.wait(1)
    status = carver_diagnostics(h2.node).status[1]
    assert status.level == DiagnosticStatus.OK and status.message == "ok", status.message


def test_errors_make_diagnostics_error_only_while_they_happen(env, small_capture, monkeypatch):
    from diagnostic_msgs.msg import DiagnosticStatus
    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, small_capture)
    now = [1000.0]
    h.node.error_rate.clock = lambda: now[0]
    rec = h.node._reconstructor(tuple(h.cap.rig.names))
    real = rec.reconstruct
    monkeypatch.setattr(rec, "reconstruct", lambda *a, **k: 1 / 0)  # a bug in one frame set
    h.frame(0)
    assert env.spin_until(lambda: h.node.drops["error"] == 1, timeout=5)
    status = carver_diagnostics(h.node).status[1]
    assert status.level == DiagnosticStatus.ERROR and status.message.startswith("1 frame set(s) failed")
    monkeypatch.setattr(rec, "reconstruct", real)
    h.frame(1)
    assert h.wait(1)
    now[0] += 11.0  # the failure is older than the window
    status = carver_diagnostics(h.node).status[1]
    assert status.level == DiagnosticStatus.OK
    assert {kv.key: kv.value for kv in status.values}["dropped.error"] == "1"  # the total is still reported


def test_a_background_of_another_size_is_refused_when_the_node_is_built(env, synth_capture, tmp_path):
    """background_dir with one image of another size than its camera's: the node refuses to start, in
    one error naming the file and the sizes (not a failure on every frame set)."""
    import shutil

    import cv2

    from voxel_carving_ros.errors import InputError

    cap_dir = synth_capture("moving", n_cameras=3, frames=2)
    bg = tmp_path / "background"
    shutil.copytree(cap_dir / "background", bg)
    cv2.imwrite(str(bg / "cam2.png"), np.zeros((80, 100, 3), np.uint8))
    with pytest.raises(InputError, match=r"background_dir: .*cam2\.png: image is 100x80, camera 'cam2' "
                                         r"expects 160x120"):
        CarverNode(context=env.context, parameter_overrides=[
            Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter("silhouettes", value="background"),
            Parameter("background_dir", value=str(bg))])


def test_a_background_dir_that_does_not_exist_is_named_as_such(env, synth_capture, tmp_path):
    """A background_dir that is missing (a typo) or a file: said so, not `has no cam0.png`."""
    from voxel_carving_ros.errors import InputError

    cap_dir = synth_capture("moving", n_cameras=3, frames=2)
    (tmp_path / "afile").write_text("")
    for folder, what in ((tmp_path / "nowhere", "does not exist"), (tmp_path / "afile", "is a file")):
        with pytest.raises(InputError, match=rf"background_dir: {folder} {what} \(expected a folder of "
                                             rf"<camera>\.png images: cam0\.png"):
            CarverNode(context=env.context, parameter_overrides=[
                Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter("silhouettes", value="background"),
                Parameter("background_dir", value=str(folder))])


def test_a_background_dir_the_silhouette_source_does_not_use_is_said(env, synth_capture, capfd):
    """background_dir with silhouettes from mask topics (the node's default): the backgrounds would be
    ignored without a word; the node says so when it starts."""
    cap_dir = synth_capture("moving", n_cameras=3, frames=2)
    make_node(env, cap_dir, silhouettes="mask_topic")
    err = capfd.readouterr().err
    assert "background_dir is set but silhouettes is mask_topic: the backgrounds are not used" in err


def test_a_background_the_silhouettes_do_not_use_does_not_stop_the_node(env, synth_capture, tmp_path, capfd):
    """A wrong-size background under silhouettes from mask topics (a bag's stale attachment): the node
    is built (the size is checked only where the backgrounds are used) and says they are unused."""
    import shutil

    import cv2

    cap_dir = synth_capture("moving", n_cameras=3, frames=2)
    bg = tmp_path / "background"
    shutil.copytree(cap_dir / "background", bg)
    cv2.imwrite(str(bg / "cam2.png"), np.zeros((80, 100, 3), np.uint8))
    node = env.add(CarverNode(context=env.context, parameter_overrides=[
        Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter("silhouettes", value="mask_topic"),
        Parameter("background_dir", value=str(bg))]))
    assert node.params.silhouettes == "mask_topic"
    assert "the backgrounds are not used" in capfd.readouterr().err


def test_the_worker_survives_failing_frame_sets_after_warnings(env, small_capture, monkeypatch, capfd):
    """The live (threaded) node: a warning, then frame sets that fail on bad input and on a bug, each
    logged (the input's in one line, the bug with its traceback), and the worker thread carries on and
    carves the next frame set. (rclpy refuses a second severity from one logging call site: a shared
    warn/error line once raised there and killed the worker.) What the node logs is read where it
    hands it to rclpy's logger (its own call sites, unchanged): now and then one line of a worker
    thread's never reached the captured stderr (1 run in about 30, the first error line), though the
    logger was called with it."""
    from voxel_carving_ros.errors import InputError

    h = Harness(env, small_capture, threaded=True)
    h.node._warn_once("before", "a warning first")
    logged, real_warn = [], h.node._warn_once

    def warn_once(key, text, error=False, period=5.0):
        before = h.node._warned.get(key)
        real_warn(key, text, error, period)  # (raises if rclpy refuses the call)
        if h.node._warned.get(key) != before:  # logged, not held back by the rate limit
            logged.append((text, error))

    monkeypatch.setattr(h.node, "_warn_once", warn_once)
    rec = h.node._reconstructor(tuple(h.cap.rig.names))
    real = rec.reconstruct
    failures = iter([InputError("background of camera 'cam2': image is 100x80, camera 'cam2' expects 160x120"),
                     ZeroDivisionError("a bug")])

    def failing(*a, **k):
        raise next(failures)

    monkeypatch.setattr(rec, "reconstruct", failing)
    h.frame(0)
    assert env.spin_until(lambda: h.node.drops["error"] == 1 and len(logged) == 1, timeout=10)
    h.frame(1)  # within the rate limit's 5 s, but another failure: logged too
    assert env.spin_until(lambda: h.node.drops["error"] == 2 and len(logged) == 2, timeout=10)
    monkeypatch.setattr(rec, "reconstruct", real)
    h.frame(2)
    assert h.wait(1), "the worker stopped after the failures"
    assert all(t.is_alive() for t in h.node._workers)
    (bad, bad_error), (bug, bug_error) = logged
    assert bad_error and bug_error
    assert "failed: background of camera 'cam2'" in bad and "expects 160x120" in bad and "\n" not in bad
    assert "a bug" in bug and "Traceback" in bug and "ZeroDivisionError" in bug
    err = capfd.readouterr().err
    assert "failed:" in err and "a warning first" in err  # (and they reach the console)


def test_reset_while_background_is_learned_is_not_overwritten(env, small_capture):
    """~/reset arriving while the worker is inside the learner: the learner it replaced must not
    install its backgrounds afterwards."""
    h = Harness(env, small_capture)
    node = h.node
    before = {k: v.copy() for k, v in node.backgrounds.items()}

    class Racing:
        progress = (0, 1)

        def add(self, images):
            node._srv_reset(None, type("R", (), {})())  # the service runs meanwhile
            return True

        def result(self):
            return {n: np.zeros_like(b) for n, b in before.items()}

    node.learner = Racing()
    h.frame(0)
    assert h.wait(1)
    assert node.learner is None
    for n, b in before.items():
        np.testing.assert_array_equal(node.backgrounds[n], b)


def test_carve_votes_live_and_refused_beyond_the_cameras(env, small_capture):
    h = Harness(env, small_capture)
    r = h.node.set_parameters([Parameter("carve_votes", value=5)])[0]
    assert not r.successful and "carve_votes: 5 is more than the 4 cameras" in r.reason
    r = h.node.set_parameters([Parameter("carve_votes", value=2)])[0]
    assert r.successful
    h.frame(0)
    assert h.wait(1)
    assert h.node._reconstructor(tuple(h.cap.rig.names)).params.carve_votes == 2


def test_unknown_parameter_in_a_params_file_is_refused(tmp_path, capsys, monkeypatch, small_capture):
    """rclpy ignores overrides of undeclared parameters: `resolutoin: 64` in a params file must stop
    the node with one line naming the key and the closest parameter, not run at resolution 128."""
    from voxel_carving_ros.ros import spin
    from voxel_carving_ros.ros.carver_node import main

    monkeypatch.setattr(spin, "use_large_image_profile", lambda: "transport: as the test process has it")
    params = tmp_path / "p.yaml"
    params.write_text(f"voxel_carver:\n  ros__parameters:\n    rig_file: {small_capture / 'rig.yaml'}\n"
                      f"    resolutoin: 64\n")
    assert main(["--ros-args", "--params-file", str(params)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["carver_node: error: voxel_carver: unknown parameter(s) resolutoin (did you mean resolution?)"]


def test_colour_off_then_sync_change_keeps_channels_and_subscriptions_consistent(env, small_capture):
    """The issue's sequence: mask_topic, colour:=false, then sync_slop:=0.02 rebuilt the synchroniser
    without the image channels while the image subscriptions still fed it (KeyError out of spin)."""
    h = Harness(env, small_capture, silhouettes="mask_topic")
    assert h.node.set_parameters([Parameter("colour", value=False)])[0].successful
    assert h.node.set_parameters([Parameter("sync_slop", value=0.02)])[0].successful
    assert set(h.node.sync.channels) == {link.channel for link in h.node.links.values()}
    for i in range(2):
        h.frame(i, masks=True)
        assert h.wait(i + 1)
    assert h.node.drops["error"] == 0 and h.node.sync.slop_in_use_s == 0.02
    assert h.node.processed == 2


def test_runtime_resolution_beyond_memory_is_refused_not_failed_per_set(env, small_capture, monkeypatch):
    """A resolution whose grid cannot be carved is refused when set (the reason names it), and the node
    keeps carving at the old one, instead of accepting it and failing every frame set."""
    import voxel_carving_ros.grid as grid_module

    h = Harness(env, small_capture)
    r = h.node.set_parameters([Parameter("resolution", value=2048)])[0]
    assert not r.successful and r.reason.startswith("resolution: 2048 gives") and "at most 2,147,483,647" in r.reason
    monkeypatch.setattr(grid_module, "available_memory", lambda: 2**20)  # 1 MiB free
    r = h.node.set_parameters([Parameter("resolution", value=96)])[0]
    assert not r.successful and "memory available" in r.reason
    monkeypatch.undo()
    h.frame(0)
    assert h.wait(1) and h.node.params.resolution == 64 and h.node.drops["error"] == 0


def test_params_file_errors_are_one_line_before_rcl(tmp_path, capsys, monkeypatch):
    from voxel_carving_ros.ros import spin
    from voxel_carving_ros.ros.carver_node import main

    monkeypatch.setattr(spin, "use_large_image_profile", lambda: "transport: as the test process has it")
    cases = {"missing.yaml": (None, "No such file or directory"), "bad.yaml": ("[1, 2", "not valid YAML at line 1"),
             "list.yaml": ("- 1\n", "expected node sections"), "binary.yaml": (b"\xff\xfe\x00\x81", "not a text file"),
             "empty.yaml": ("# voxel_carver:\n", "expected node sections `<node>: {ros__parameters: ...}`, got an "
                                                 "empty file")}
    for name, (content, expected) in cases.items():
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        elif content is not None:
            path.write_text(content)
        assert main(["--ros-args", "--params-file", str(path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"carver_node: error: --params-file {path}: ") and expected in err[0]


def test_runtime_resolution_refused_without_intrinsics_too(env, small_capture, tmp_path):
    """A CameraInfo-only rig (no intrinsics yet) still has a volume: an impossible grid is refused when
    set, not accepted and failed on every frame set."""
    h = Harness(env, small_capture, rig_file=pose_only_rig(small_capture, tmp_path))
    r = h.node.set_parameters([Parameter("resolution", value=2048)])[0]
    assert not r.successful and r.reason.startswith("resolution: 2048 gives")


def test_carve_votes_refused_beyond_the_cameras_without_intrinsics(env, small_capture, tmp_path):
    h = Harness(env, small_capture, rig_file=pose_only_rig(small_capture, tmp_path))
    r = h.node.set_parameters([Parameter("carve_votes", value=7)])[0]
    assert not r.successful and r.reason == "carve_votes: 7 is more than the 4 cameras of the rig"


def test_mask_only_node_rates_come_from_the_masks(env, small_capture):
    """With mask_topic, colour off and the visual hull, the node takes no images: its cameras' rates
    (and the 'stream paused' check) follow the masks."""
    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, small_capture, silhouettes="mask_topic", colour=False)
    assert not h.node._image_subscriptions
    for i in range(3):
        h.pub.publish(h.cap.frames[i % 2], 10**9 + i * 33_000_000, masks=True)
        assert h.wait(i + 1)
    assert all(h.node.rates[c].count == 3 for c in h.cap.rig.names)
    s = carver_diagnostics(h.node).status[0]
    assert "paused" not in s.message


@pytest.mark.parametrize("name, value, words", [
    ("resolution", 0, "resolution: 0 is outside [1, 2048]"),
    ("method", "nope", "method: expected one of visual_hull, voxel_coloring, space_carving, gvc, got 'nope'"),
    ("resolution", "many", "resolution: expected an integer, got 'many'"),
])
def test_start_up_values_are_refused_in_the_clis_words(env, synth_capture, name, value, words):
    """A start-up value out of range or of the wrong type (`-p resolution:=0`): the error the CLI gives
    for it, naming the parameter, not rclpy's descriptor wording."""
    from voxel_carving_ros.params import ParamError

    cap_dir = synth_capture("moving", n_cameras=3, frames=2)
    with pytest.raises(ParamError) as e:
        CarverNode(context=env.context, parameter_overrides=[
            Parameter("rig_file", value=str(cap_dir / "rig.yaml")), Parameter(name, value=value)])
    assert str(e.value) == words


def test_two_workers_carve_side_by_side_and_publish_in_stamp_order(env, small_capture, monkeypatch):
    """workers: 2 carves frame sets on two threads. The first set is made to carve slowest, so the second
    is done first; the clouds still come out in stamp order, every set is published once, and a frame
    carved by either worker gives the same voxels (each worker owns its buffers)."""
    import threading
    import time

    from voxel_carving_ros.pipeline import Reconstructor

    real, threads = Reconstructor.reconstruct, []

    def slow_first(self, images, masks=None, stamp=None):
        threads.append(threading.current_thread().name)
        if len(threads) == 1:
            time.sleep(0.5)  # simulated slow carving of the first set (not a wait in the test)
        return real(self, images, masks, stamp)

    monkeypatch.setattr(Reconstructor, "reconstruct", slow_first)
    h = Harness(env, small_capture, threaded=True, workers=2, worker_queue=20, queue_size=20)
    n = 8
    for i in range(n):  # each set taken by a worker before the next is sent (no camera queue overflows)
        h.frame(i)
        assert env.spin_until(lambda: h.node._tickets > i, timeout=10), f"frame set {i} not taken"
    assert h.wait(n, timeout=20), f"{len(h.clouds)} of {n} clouds"
    # every set taken has had its turn to publish: none published twice, none left behind
    assert env.spin_until(lambda: h.node._turn["publish"] == h.node._tickets == n, timeout=5)
    assert len(h.clouds) == n
    stamps = [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in h.clouds]
    assert stamps == [10**9 + i * 33_000_000 for i in range(n)]
    assert set(threads) == {"voxel_carver_worker0", "voxel_carver_worker1"}
    occ = [h.occupancy(k) for k in range(n)]
    for k in range(2, n):  # the capture's two frames alternate
        assert occ[k].sum() > 0 and np.array_equal(occ[k], occ[k % 2])
    assert not np.array_equal(occ[0], occ[1])
    assert h.node.processed == n and not h.node.drops


def _patch_reconstruct(monkeypatch, before):
    """Reconstructor.reconstruct runs before(k) first, k the call's number (1, 2, ...: counted under a
    lock, the workers call it from two threads), then the real one."""
    import threading

    from voxel_carving_ros.pipeline import Reconstructor

    real, calls, lock = Reconstructor.reconstruct, [], threading.Lock()

    def patched(self, images, masks=None, stamp=None):
        with lock:
            calls.append(stamp)
            k = len(calls)
        before(k)
        return real(self, images, masks, stamp)

    monkeypatch.setattr(Reconstructor, "reconstruct", patched)


def _two_workers_fed(env, small_capture, n):
    """A two-worker node given frame sets 0..n-1, each taken before the next is sent."""
    h = Harness(env, small_capture, threaded=True, workers=2, worker_queue=20, queue_size=20)
    for i in range(n):
        h.frame(i)
        assert env.spin_until(lambda: h.node._tickets > i, timeout=10), f"frame set {i} not taken"
    return h


def test_stopping_does_not_wait_for_a_worker_that_carves_for_long(env, small_capture, monkeypatch):
    """A worker still in its frame set (a method changed at runtime compiles its kernels there, for up to a
    minute) does not hold up destroy_node beyond WORKER_JOIN_S: Ctrl-C took 5 s and more (a reviewer)."""
    import threading
    import time

    from voxel_carving_ros.ros import carver_node

    release = threading.Event()
    _patch_reconstruct(monkeypatch, lambda k: release.wait(30))
    h = Harness(env, small_capture, threaded=True)
    h.frame(0)
    assert env.spin_until(lambda: h.node._carving, timeout=10), "the worker never started carving"
    env.executor.remove_node(h.node)
    env.nodes.remove(h.node)
    errors = []
    h.node._warn_once = lambda key, text, error=False, **kw: errors.append(text) if error else None
    t0 = time.monotonic()
    h.node.destroy_node()
    took = time.monotonic() - t0
    assert took < carver_node.WORKER_JOIN_S + 0.5, took
    worker = h.node._workers[0]
    release.set()  # the abandoned worker finishes its set: it publishes nothing and logs no error
    worker.join(timeout=10)
    assert not worker.is_alive() and not errors and h.node.processed == 0, errors


def test_two_workers_survive_a_failing_set_and_keep_the_order(env, small_capture, monkeypatch):
    """With workers: 2, a set whose carving raises is counted and logged, and the sets after it are not
    held up waiting for its turn."""
    def fail_second(k):
        if k == 2:
            raise ZeroDivisionError("a bug in one frame set")

    _patch_reconstruct(monkeypatch, fail_second)
    h = _two_workers_fed(env, small_capture, 5)
    assert h.wait(4, timeout=20), f"{len(h.clouds)} of 4 clouds"
    assert env.spin_until(lambda: h.node.drops["error"] == 1, timeout=5)
    stamps = [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in h.clouds]
    assert stamps == sorted(stamps) and len(stamps) == 4
    assert all(t.is_alive() for t in h.node._workers)


def test_diagnostics_warn_when_camera_messages_form_no_frame_set(env, small_capture):
    """Messages that keep arriving but form no set (here the same stamps again: stale) make the
    synchronisation WARN with the cause counted since the last report and a hint, instead of OK."""
    import time

    from diagnostic_msgs.msg import DiagnosticStatus

    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, small_capture)
    h.frame(0)
    assert h.wait(1)

    def stale():
        return sum(st.drops["stale"] for st in h.node.sync.stats.values())

    deadline = time.monotonic() + 15  # the set rate's window (2 s) has to pass without a set
    while True:
        n = stale()
        h.frame(0)
        assert env.spin_until(lambda: stale() > n, timeout=5)
        sync = next(s for s in carver_diagnostics(h.node).status if s.name.endswith("synchronisation"))
        if sync.level == DiagnosticStatus.WARN:
            break
        assert sync.level == DiagnosticStatus.OK and time.monotonic() < deadline, sync.message
    assert sync.message.startswith("camera messages arrive but form no frame set (")
    assert "stale since the last report" in sync.message and "~/reset" in sync.message
    assert len(h.clouds) == 1


def test_a_camera_whose_stamps_are_off_is_named_in_the_log_and_diagnostics(env, small_capture):
    """One camera stamped 20 ms after the others, sync_slop 10 ms: no frame set forms, and the node says
    whose stamps are off, by how much and what to do, in /diagnostics and in its log (it said only that
    messages form no frame set, naming no camera, and logged nothing)."""
    import time

    from diagnostic_msgs.msg import DiagnosticStatus

    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, small_capture, sync_slop=0.01)
    logged = []
    real = h.node._warn_once
    h.node._warn_once = lambda key, text, *a, **kw: (logged.append(text), real(key, text, *a, **kw))
    off = h.cap.rig.names[1]
    # (20 ms ahead at 30 Hz is 13 ms behind the next frame: the nearer is said first)
    want = (f"{off}'s stamps run about 13 ms behind the other cameras' (or 20 ms ahead, a frame away), beyond the "
            f"10 ms sync_slop: raise sync_slop, or fix that camera's stamps")
    deadline = time.monotonic() + 20  # the set rate's window (2 s) has to pass without a set
    i = 0
    while True:
        h.frame(i, jitter={off: 20_000_000})
        i += 1
        env.spin_until(lambda: False, timeout=0.1)
        h.node._poll()
        sync = next(s for s in carver_diagnostics(h.node).status if s.name.endswith("synchronisation"))
        if sync.level == DiagnosticStatus.WARN and any(want in t for t in logged):
            break
        assert time.monotonic() < deadline, (sync.message, logged)
    assert sync.message.startswith("camera messages arrive but form no frame set (") and want in sync.message
    assert not h.clouds


def test_a_camera_whose_every_message_is_rejected_is_named_in_the_reconstruction_status(env, small_capture):
    """One camera of four sends only images of an encoding the node refuses: the others are carved (degraded
    continue), and the reconstruction status says so, naming the camera, as for a silent one (it stayed
    'ok' while every cloud lacked that camera); with all four sending, it is OK again."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import Image

    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, small_capture)
    names = h.cap.rig.names
    bad = names[3]
    c = h.cap.rig.camera(bad)
    for i in range(2):
        h.pub.publish(h.cap.frames[i], 10**9 + i * 33_000_000, cameras=names[:3])
        msg = Image(header=header(10**9 + i * 33_000_000, bad), height=c.height, width=c.width, encoding="yuv422",
                    step=2 * c.width, data=bytes(2 * c.width * c.height))
        h.pub.image_pubs[bad].publish(msg)
        assert h.wait(i + 1, timeout=10), f"{len(h.clouds)} clouds"
    rec = next(s for s in carver_diagnostics(h.node).status if s.name.endswith("reconstruction"))
    assert rec.level == DiagnosticStatus.WARN and rec.message.startswith(
        f"carving with 3 of 4 cameras: without {bad} (silent, or its messages rejected"), rec.message
    h.frame(2)
    assert h.wait(3, timeout=10)
    rec = next(s for s in carver_diagnostics(h.node).status if s.name.endswith("reconstruction"))
    assert rec.level == DiagnosticStatus.OK, rec.message


def test_overload_turns_the_reconstruction_status_to_warn(env, small_capture, monkeypatch):
    """Frame sets dropped because every worker was carving (more than a tenth of those formed in the last
    10 s) turn the reconstruction status to WARN with the carving time against the time between sets
    (at 80 Hz a reviewer saw 28 % dropped and an OK status). Driven for real: the worker held on its first
    set, ten sets come, the queue holds one. Once the stream stops it is not overloaded."""
    import threading

    from diagnostic_msgs.msg import DiagnosticStatus

    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    release = threading.Event()
    _patch_reconstruct(monkeypatch, lambda k: release.wait(30) if k == 1 else None)
    h = Harness(env, small_capture, threaded=True, worker_queue=1)

    def status():
        return next(s for s in carver_diagnostics(h.node).status if s.name.endswith("reconstruction"))

    for i in range(10):
        h.frame(i)
        assert env.spin_until(lambda: h.node.sync.sets_emitted >= i, timeout=5)
    assert env.spin_until(lambda: h.node.drops["busy"] >= 7, timeout=10), dict(h.node.drops)
    h.node.out_rate.since_last = lambda: 0.0  # (not "none published": the worker is held, not the stream)
    r = status()
    busy, formed = h.node.drops["busy"], h.node.sync.sets_emitted
    assert r.level == DiagnosticStatus.WARN and r.message.startswith(
        f"overloaded: {busy} of {formed} frame sets formed in the last 10 s dropped, every worker busy; a set "
        f"takes ") and "ms between sets: lower the rate, resolution or cameras, or a cheaper method" in r.message, \
        r.message
    release.set()
    assert h.wait(2, timeout=10)
    h.node.set_rate.rate = lambda: 0.0  # the stream stopped (its rate falls to 0 within 2 s)
    assert not status().message.startswith("overloaded"), status().message


def test_two_workers_a_set_dropped_early_does_not_let_later_ones_overtake(env, small_capture, monkeypatch):
    """The first set carves slowly; the second is dropped (invalid) while it does. The third must still
    be published after the first, not as soon as the second gave up its turn."""
    import time

    from voxel_carving_ros.pipeline import FrameSetError

    def slow_then_invalid(k):
        if k == 1:
            time.sleep(0.5)  # simulated slow carving of the first set
        if k == 2:
            raise FrameSetError("camera 'cam1': a frame set that does not fit")

    _patch_reconstruct(monkeypatch, slow_then_invalid)
    h = _two_workers_fed(env, small_capture, 4)
    assert h.wait(3, timeout=20), f"{len(h.clouds)} of 3 clouds"
    stamps = [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in h.clouds]
    assert stamps == [10**9 + i * 33_000_000 for i in (0, 2, 3)] and h.node.drops["invalid"] == 1


def test_workers_need_a_thread_safe_numba_layer(env, small_capture, monkeypatch):
    """numba's workqueue layer aborts the process when two threads run parallel kernels: more than one
    worker is refused there, in one line naming the parameter."""
    from voxel_carving_ros.params import ParamError
    from voxel_carving_ros.ros import carver_node

    monkeypatch.setattr(carver_node, "numba_threading_layer", lambda: "workqueue")
    with pytest.raises(ParamError, match=r"workers: 2 needs numba's omp or tbb threading layer .* has workqueue"):
        make_node(env, small_capture, workers=2)
    make_node(env, small_capture, workers=1)  # one worker runs on any layer


def test_a_link_says_when_its_publisher_left():
    """auto reliability: no publisher yet, then the publishers' reliability, and once they are gone (a
    replay that ended) 'no publisher now' with the reliability kept, not 'no publisher yet' beside the
    messages the camera received."""
    from types import SimpleNamespace

    from rclpy.qos import ReliabilityPolicy

    from voxel_carving_ros.ros.qos import NO_PUBLISHER, CameraLink

    pubs = []
    node = SimpleNamespace(get_publishers_info_by_topic=lambda topic: list(pubs))
    link = CameraLink("cam0", "/cam0/image_raw", PointCloud2, lambda m: None)  # (the class is not used here)
    assert link.wanted(node, "auto") == ("best_effort", NO_PUBLISHER)
    pubs.append(SimpleNamespace(qos_profile=SimpleNamespace(reliability=ReliabilityPolicy.RELIABLE)))
    assert link.wanted(node, "auto") == ("reliable", "auto: 1 reliable publisher")
    link.reliability = "reliable"  # what follow() subscribed with
    pubs.clear()
    assert link.wanted(node, "auto") == ("reliable", "auto: no publisher now, reliable kept")


def test_a_full_worker_queue_drops_the_oldest_sets_and_says_why(env, small_capture, monkeypatch):
    """The worker queue is bounded (worker_queue): when it is full the oldest set goes. While the worker
    carves, that is `busy`; when sets come at once while it is free (held for a camera that never
    publishes, released when it is declared dead), `burst`: not the node being slow."""
    import threading

    gate = threading.Event()
    _patch_reconstruct(monkeypatch, lambda k: k == 1 and gate.wait(20))  # the first carve waits for the test
    h = Harness(env, small_capture, threaded=True, worker_queue=2)
    submitted = lambda: h.node.set_rate.count  # noqa: E731 (sets the synchroniser formed)
    h.frame(0)
    assert env.spin_until(lambda: h.node._carving == 1, timeout=10)
    for i in range(1, 7):
        h.frame(i)
        assert env.spin_until(lambda: submitted() >= i, timeout=10), f"frame set {i} not formed"
    # frame set 6 may wait for a better match: 1..5 came while the worker carved 0; the queue keeps 2
    assert h.node.drops["busy"] == submitted() - 1 - 2 >= 3 and not h.node.drops["burst"], dict(h.node.drops)
    gate.set()
    assert h.wait(3, timeout=20)
    # a camera that never publishes: the sets held for it come at once when it is declared dead
    h2 = Harness(env, small_capture, threaded=True, worker_queue=2, camera_timeout=0.3)
    live = h2.cap.rig.names[:3]
    for i in range(6):
        h2.pub.publish(h2.cap.frames[i % 2], 10**9 + i * 33_000_000, cameras=live)
    assert h2.wait(2, timeout=10), f"{len(h2.clouds)} clouds"
    assert env.spin_until(lambda: sum(h2.node.drops.values()) >= 3, timeout=5), dict(h2.node.drops)
    assert h2.node.drops["burst"] >= 3 and not h2.node.drops["busy"], dict(h2.node.drops)


def test_a_camera_published_on_the_other_transport_is_named_with_the_parameter(env, small_capture, monkeypatch):
    """The node reads /camN/image_raw/compressed (image_transport: compressed) while the cameras publish raw
    Images on /camN/image_raw: its log names the topic that is published and the parameter to set (it only
    asked whether each driver publishes)."""
    h = Harness(env, small_capture, image_transport="compressed")
    said = []
    monkeypatch.setattr(h.node, "_warn_once", lambda key, text, **kw: said.append((key, text)))
    assert env.spin_until(lambda: h.node.count_publishers("/cam0/image_raw") > 0, timeout=5)
    h.node._say_what_is_awaited()
    key, text = said[-1]
    assert key == "awaited" and text == ("no message yet on " + ", ".join(
        f"/{n}/image_raw/compressed" for n in h.cap.rig.names) + ": /cam0/image_raw is published: image_transport: "
        "raw?"), text
    # a driver that publishes both (image_transport's way) and has sent nothing yet: no transport advice
    from sensor_msgs.msg import CompressedImage

    both = [h.tester.create_publisher(CompressedImage, f"/{n}/image_raw/compressed", 1) for n in h.cap.rig.names]
    assert env.spin_until(lambda: h.node.count_publishers("/cam0/image_raw/compressed") > 0, timeout=5)
    h.node._say_what_is_awaited()
    assert said[-1][1].endswith("is each camera driver publishing there? (ros2 topic info <topic>; the rig file "
                                "sets the topics)"), said[-1]
    assert both


def test_images_without_their_masks_are_named_in_the_log_with_the_likely_cause(env, small_capture, monkeypatch):
    """The node's default silhouettes (masks) read mask topics: started without a params file and fed a
    recording with images only, it carved nothing and its log had said only, before the stream began,
    that no topic had a message yet. Once the images arrive it names the mask topics still silent and
    the likely cause."""
    h = Harness(env, small_capture, silhouettes="masks", background_dir="")
    said = []
    monkeypatch.setattr(h.node, "_warn_once", lambda key, text, **kw: said.append((key, text)))
    h.node._say_what_is_awaited()
    assert said[-1][0] == "awaited" and "no message yet on /cam0/image_raw" in said[-1][1]
    h.frame(0)  # images only
    images = list(h.cap.rig.names)
    assert env.spin_until(lambda: all(h.node.sync.stats[n].received for n in images), timeout=5)
    h.node._say_what_is_awaited()
    key, text = said[-1]
    masks = ", ".join(f"/{n}/mask" for n in images)
    assert key == "awaited_some" and text.startswith(f"messages arrive on 4 of 8 camera topics, none yet on {masks}")
    assert "silhouettes: mask_topic carves from masks published there" in text and h.clouds == []

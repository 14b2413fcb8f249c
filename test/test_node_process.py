"""carver_node as users run it: its own process, fed by a camera publisher in another process.

Both processes discover each other on localhost only, in a domain of their own. The node carves with
a photo method; every frame set sent must come back as a cloud equal to what the core library gives
for the same images.
"""
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from voxel_carving_ros.capture import Capture  # noqa: E402
from voxel_carving_ros.params import CarverParams  # noqa: E402
from voxel_carving_ros.pipeline import Reconstructor  # noqa: E402

TEST_DIR = Path(__file__).resolve().parent

PUBLISHER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2
    sys.path.insert(0, sys.argv[3])
    from ros_util import CapturePublisher
    from voxel_carving_ros.capture import Capture
    from voxel_carving_ros.ros.convert import read_pointcloud2

    cap, out = Capture(sys.argv[1]), sys.argv[2]
    ctx = Context(); rclpy.init(context=ctx)
    node = Node("cameras", context=ctx)
    ex = SingleThreadedExecutor(context=ctx); ex.add_node(node)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    clouds, diagnostics = [], []
    node.create_subscription(PointCloud2, "/voxel_carver/occupancy", clouds.append, qos)
    node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    pub = CapturePublisher(node, cap, qos=qos)

    def spin_until(cond, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not cond():
            ex.spin_once(timeout_sec=0.05)
        return cond()

    # ready: subscriptions matched and the node spinning (its diagnostics timer runs after the numba
    # warm-up, which compiles for a minute on a cold cache)
    matched = lambda: all(p.get_subscription_count() > 0 for p in pub.image_pubs.values()) and \\
        node.count_publishers("/voxel_carver/occupancy") > 0 and len(diagnostics) > 0
    result = {"matched": spin_until(matched, 240.0), "clouds": []}
    for i, frame in enumerate(cap.frames):
        pub.publish(frame, 10**9 + i * 100_000_000)
        if not spin_until(lambda: len(clouds) > i, 120.0):
            break
        xyz = read_pointcloud2(clouds[i])[0]
        stamp = clouds[i].header.stamp.sec * 10**9 + clouds[i].header.stamp.nanosec
        result["clouds"].append({"frame": frame, "stamp": stamp, "xyz": xyz.tolist()})
    open(out, "w").write(json.dumps(result))
""")


def test_node_in_its_own_process_carves_every_set(synth_capture, tmp_path):
    cap_dir = synth_capture("moving", n_cameras=4, frames=2)
    settings = {"rig_file": str(cap_dir / "rig.yaml"), "silhouettes": "background",
                "background_dir": str(cap_dir / "background"), "resolution": 32, "method": "gvc",
                "output_voxels": "all", "camera_timeout": 30.0}
    params_file = tmp_path / "carver.yaml"
    params_file.write_text(json.dumps({"voxel_carver": {"ros__parameters": settings}}))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(40 + os.getpid() % 50))
    node = subprocess.Popen([sys.executable, "-m", "voxel_carving_ros.ros.carver_node", "--ros-args",
                             "--params-file", str(params_file)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    out = tmp_path / "clouds.json"
    try:
        cameras = subprocess.run([sys.executable, "-c", PUBLISHER, str(cap_dir), str(out), str(TEST_DIR)], env=env,
                                 capture_output=True, text=True, timeout=600)
    finally:
        node.terminate()
        log = node.communicate(timeout=30)[0]
    assert cameras.returncode == 0, cameras.stderr + log
    result = json.loads(out.read_text())
    assert result["matched"], log
    cap = Capture(cap_dir)
    assert [c["frame"] for c in result["clouds"]] == cap.frames, log  # every set came back
    rec = Reconstructor(cap.rig, CarverParams(**{k: v for k, v in settings.items() if k != "rig_file"}),
                        backgrounds={c: cap.background(c) for c in cap.rig.names})
    for i, cloud in enumerate(result["clouds"]):
        assert cloud["stamp"] == 10**9 + i * 100_000_000
        frame = cloud["frame"]
        expect = rec.reconstruct({c: cap.image(c, frame) for c in cap.rig.names}).occupancy
        got = rec.grid.occupancy_of(np.asarray(cloud["xyz"], np.float32))
        assert expect.sum() > 0 and np.array_equal(got, expect), frame


def _node_env(offset: int) -> dict:
    """Localhost discovery in a domain of this test's own (parallel runs on one machine stay apart)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(140 + (os.getpid() + offset) % 90))
    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "FASTDDS_BUILTIN_TRANSPORTS"):
        env.pop(var, None)
    return env


def _start_node(settings: dict, tmp_path, env) -> subprocess.Popen:
    params_file = tmp_path / "carver.yaml"
    params_file.write_text(json.dumps({"voxel_carver": {"ros__parameters": settings}}))
    return subprocess.Popen([sys.executable, "-m", "voxel_carving_ros.ros.carver_node", "--ros-args", "--params-file",
                             str(params_file)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(node: subprocess.Popen) -> str:
    node.terminate()
    try:
        return node.communicate(timeout=30)[0]
    except subprocess.TimeoutExpired:
        node.kill()
        return node.communicate()[0] + "\n(killed: no exit within 30 s of SIGTERM)"


@pytest.mark.parametrize("reliability", ["reliable", "best_effort"])
def test_streamed_sets_all_come_out(synth_capture, tmp_path, reliability):
    """Cameras streaming at 10 Hz from another process, not waiting for the node, as the README says to
    run them (the large-image Fast DDS profile): every set comes out, with the QoS auto picks from the
    publishers. (With stock Fast DDS the images travel as UDP fragments and even reliable publishers
    lose some at times: benchmarks/bench_node.py --cross-process measures it, a test cannot pin it.)"""
    from voxel_carving_ros.ros.transport import PROFILE

    cap_dir = synth_capture("moving", n_cameras=4, frames=4, size=(320, 240))
    env = _node_env(1 if reliability == "reliable" else 2)
    node = _start_node({"rig_file": str(cap_dir / "rig.yaml"), "silhouettes": "mask_topic", "resolution": 32,
                        "camera_timeout": 5.0}, tmp_path, env)
    cam_env = dict(env, FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE))
    try:
        cameras = subprocess.run([sys.executable, str(TEST_DIR / "cameras_process.py"), str(cap_dir), "--rate", "10",
                                  "--seconds", "3", "--masks", "--reliability", reliability], env=cam_env,
                                 capture_output=True, text=True, timeout=400)
    finally:
        log = _stop(node)
    assert cameras.returncode == 0, cameras.stdout + cameras.stderr + log
    r = json.loads([ln for ln in cameras.stdout.splitlines() if ln.startswith("{")][-1])
    assert r["published"] == 30
    diag = {k: v for st in r["diagnostics"].values() for k, v in st.items()}
    assert r["clouds"] == r["published"], (r["clouds"], {k: v for k, v in diag.items() if "drop" in k or "lost" in k},
                                           log)  # every set out, none dropped
    assert {k: v for k, v in diag.items() if k.startswith("dropped.")} == {}, diag
    assert not [k for k in diag if ".dropped." in k or k.endswith(".lost_in_transport")], diag
    want = f"{reliability} (auto: 1 {reliability.replace('_', '-')} publisher)"
    assert {v for k, v in diag.items() if k.endswith(".qos")} == {want}, diag
    assert "transport: Fast DDS profile" in log and f"/cam0/mask: subscribed {reliability}" in log, log
    assert np.median(r["latency_ms"]) < 500.0, r["latency_ms"]  # not a queue building up
    assert "Traceback" not in log and "Exception in thread" not in log, log  # SIGTERM ends every thread quietly


def test_replay_feeds_the_node_every_set(tmp_path):
    """`voxel-carving replay` of the bundled bag, carver_node and a cloud listener, each in a process of
    its own: every frame set of the bag comes out as a cloud, stamped as the bag's images."""
    from voxel_carving_ros.bag import read_bag
    from voxel_carving_ros.ros.bagtools import bag_to_capture

    bag = TEST_DIR.parent / "bags" / "sample.mcap"
    cap = tmp_path / "cap"
    bag_to_capture(bag, cap)  # the rig and the empty-scene images attached to the bag
    want = sorted({m.log_time for m in read_bag(bag) if m.topic == "/cam0/image_raw/compressed"})
    env = _node_env(3)
    node = _start_node({"rig_file": str(cap / "rig.yaml"), "silhouettes": "background", "resolution": 32,
                        "background_dir": str(cap / "background"), "image_transport": "compressed",
                        "camera_timeout": 5.0}, tmp_path, env)
    listener = subprocess.Popen([sys.executable, str(TEST_DIR / "cloud_listener.py"), "--count", str(len(want)),
                                 "--seconds", "60"], env=env, stdout=subprocess.PIPE, text=True)
    try:
        log = []
        for line in node.stdout:  # the node is up (kernels loaded) once it says what it carves
            log.append(line)
            if "carving 6 cameras" in line:
                break
        assert listener.stdout.readline().strip() == "ready"
        replay = subprocess.run([sys.executable, "-m", "voxel_carving_ros.cli", "replay", str(bag)], env=env,
                                capture_output=True, text=True, timeout=120)
        out = listener.communicate(timeout=120)[0]
    finally:
        listener.kill()
        log = "".join(log) + _stop(node)
    assert replay.returncode == 0, replay.stderr
    assert "transport: Fast DDS profile" in replay.stderr
    stamps = json.loads(out.strip().splitlines()[-1])["stamps"]
    assert len(want) == 12 and stamps == want, (stamps, want, log)


def test_scale_out_silhouette_nodes_in_their_own_processes(synth_capture, tmp_path):
    """The scale-out layout as deployed: the cameras, one silhouette_node per camera and the carver
    (mask topics only) in processes of their own; every set streamed at 10 Hz comes out."""
    cap_dir = synth_capture("moving", n_cameras=3, frames=4, size=(320, 240))
    env = _node_env(4)
    sils = []
    for cam in ("cam0", "cam1", "cam2"):
        f = tmp_path / f"sil_{cam}.yaml"
        f.write_text(json.dumps({f"sil_{cam}": {"ros__parameters": {
            "rig_file": str(cap_dir / "rig.yaml"), "camera": cam, "background_dir": str(cap_dir / "background")}}}))
        sils.append(subprocess.Popen([sys.executable, "-m", "voxel_carving_ros.ros.silhouette_node", "--ros-args",
                                      "-r", f"__node:=sil_{cam}", "--params-file", str(f)], env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    node = _start_node({"rig_file": str(cap_dir / "rig.yaml"), "silhouettes": "mask_topic", "colour": False,
                        "resolution": 32, "camera_timeout": 5.0}, tmp_path, env)
    try:
        cameras = subprocess.run([sys.executable, str(TEST_DIR / "cameras_process.py"), str(cap_dir), "--rate", "10",
                                  "--seconds", "3", "--qos-nodes", "4"], env=env, capture_output=True, text=True,
                                 timeout=400)
    finally:
        log = _stop(node)
        sil_logs = [_stop(s) for s in sils]
    assert cameras.returncode == 0, cameras.stdout + cameras.stderr + log + "".join(sil_logs)
    r = json.loads([ln for ln in cameras.stdout.splitlines() if ln.startswith("{")][-1])
    drops = {f"{name}: {k}": v for name, st in r["diagnostics"].items() for k, v in st.items()
             if ("drop" in k or "lost" in k or k in ("processed", "received")) and v != "0" and "voxel_carver" in name}
    assert r["published"] == 30 and r["clouds"] == 30, (r["clouds"], drops, sorted(r["latency_ms"])[-3:],
                                                        log[-3000:])


def test_sigterm_stops_replay_as_a_failure_and_leaves_rclpys_handler_to_embedders(tmp_path):
    """`kill` on a looping `replay`: exit 143 with 'terminated' (a supervisor stopping it is not a
    success; Ctrl-C still ends it quietly). A program that runs rclpy and calls the CLI's main() keeps
    rclpy's own SIGTERM handler (installed in C, invisible to signal.getsignal): SIGTERM then shuts
    its context down instead of killing it."""
    import signal

    bag = TEST_DIR.parent / "bags" / "sample.mcap"
    replay = subprocess.Popen([sys.executable, "-m", "voxel_carving_ros.cli", "replay", str(bag), "--loop",
                               "--delay", "0"], env=_node_env(7), stderr=subprocess.PIPE, text=True)
    try:
        first = replay.stderr.readline()  # the transport line: it is running (readline blocks until then)
        assert first.startswith("transport:"), first
        replay.send_signal(signal.SIGTERM)
        err = replay.communicate(timeout=60)[1]
    finally:
        replay.kill()
    assert replay.returncode == 128 + signal.SIGTERM, err
    assert err.strip().splitlines()[-1] == "voxel-carving replay: terminated" and "Traceback" not in err
    embedder = textwrap.dedent("""
        import os, signal, time
        import rclpy
        rclpy.init()
        from voxel_carving_ros.cli import main
        main(["params"])
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 10
        while rclpy.ok() and time.monotonic() < deadline:
            time.sleep(0.01)
        print("alive", rclpy.ok())
    """)
    r = subprocess.run([sys.executable, "-c", embedder], env=_node_env(8), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "alive False", (r.returncode, r.stderr[-2000:])


def test_replay_ended_by_ctrl_c(tmp_path, monkeypatch):
    """Ctrl-C is how a replay ends: after it published, `replay` exits 0 and says how many messages; cut
    short before the first one (still waiting for a subscriber), 130, as any command cut short. SIGTERM
    after it published is a supervisor's stop: 143."""
    import signal

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CompressedImage

    bag = TEST_DIR.parent / "bags" / "sample.mcap"
    topic = "/cam0/image_raw/compressed"
    env = _node_env(5)
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(k, env[k])
    ctx = Context()
    rclpy.init(context=ctx)  # the environment is read here
    executor = SingleThreadedExecutor(context=ctx)
    node = rclpy.create_node("replay_listener", context=ctx)
    executor.add_node(node)
    got = []
    node.create_subscription(CompressedImage, topic, got.append, qos_profile_sensor_data)

    def spin_until(cond, seconds):
        end = time.monotonic() + seconds
        while not cond() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        return cond()

    def replay(*args):
        # SIGINT as a terminal's Ctrl-C delivers it: a shell without job control (CI scripts, `cmd &`) starts
        # its background jobs with SIGINT ignored, and the children inherit that
        return subprocess.Popen([sys.executable, "-m", "voxel_carving_ros.cli", "replay", str(bag), "--topics", topic,
                                 *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    try:
        slow = replay("--rate", "0.02", "--delay", "10")  # a message, then 55 s to the next
        assert spin_until(lambda: got, 60), "no message from replay"
        slow.send_signal(signal.SIGINT)
        _, err = slow.communicate(timeout=30)
        assert slow.returncode == 0 and "replay: stopped after 1 messages" in err, (slow.returncode, err)
        got.clear()  # SIGTERM after it published: a supervisor's stop is still no success (143), not Ctrl-C's 0
        term = replay("--rate", "0.02", "--delay", "10")
        assert spin_until(lambda: got, 60), "no message from replay"
        term.send_signal(signal.SIGTERM)
        _, err = term.communicate(timeout=30)
        assert term.returncode == 128 + signal.SIGTERM, (term.returncode, err)
        assert err.strip().splitlines()[-1] == "voxel-carving replay: terminated", err
        executor.remove_node(node)
        node.destroy_node()  # nobody subscribes now: the next replay waits for a subscriber (60 s)
        node = rclpy.create_node("replay_watcher", context=ctx)
        executor.add_node(node)
        waiting = replay("--delay", "60")
        assert spin_until(lambda: "voxel_carving_replay" in node.get_node_names(), 60), "replay never came up"
        waiting.send_signal(signal.SIGINT)
        _, err = waiting.communicate(timeout=30)
        assert waiting.returncode == 130 and "replay: stopped after 0 messages" in err, (waiting.returncode, err)
    finally:
        for p in ("slow", "term", "waiting"):
            proc = locals().get(p)
            if proc is not None and proc.poll() is None:
                proc.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_during_the_first_compile_stops_the_node_at_once(synth_capture, tmp_path, sig):
    """A first run compiles the kernels in the node's constructor (minutes with the photo methods):
    Ctrl-C or SIGTERM then stopped it only when the compile was done, and it went on to start. Now it
    exits within seconds, rc 0, without a traceback, during the compile (its notice logged; an empty
    numba cache: a compile of minutes if the signal is not heeded)."""
    when = "compiling the numba kernels"
    import signal

    cap = synth_capture("moving", n_cameras=3, frames=2)
    env = dict(_node_env(7 + (sig == "SIGTERM")), NUMBA_CACHE_DIR=str(tmp_path / "empty_numba_cache"))
    node = _start_node({"rig_file": str(cap / "rig.yaml"), "method": "gvc", "resolution": 24}, tmp_path, env)
    lines = []
    deadline = time.monotonic() + 120
    for line in node.stdout:
        lines.append(line)
        if when in line or time.monotonic() > deadline:
            break
    assert any(when in ln for ln in lines), "".join(lines)
    t = time.monotonic()
    node.send_signal(getattr(signal, sig))
    try:
        out = node.communicate(timeout=20)[0]
    except subprocess.TimeoutExpired:
        node.kill()
        pytest.fail(f"carver_node still compiling 20 s after {sig}")
    out = "".join(lines) + out
    assert node.returncode == 0 and time.monotonic() - t < 20, out
    assert "Traceback" not in out and "numba kernels ready" not in out and "carving 3 cameras" not in out, out

"""`voxel-carving record`: in-process recording read back by two readers, crash safety, error paths."""
from __future__ import annotations

import argparse
import io
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

import yaml  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from ros_util import RosEnv  # noqa: E402
from voxel_carving_ros.bag import BagContents, read_bag  # noqa: E402
from voxel_carving_ros.ros.recorder import Recorder, add_parser, print_summary, run_record  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
IMG, INFO, LATCHED = "/cam0/image_raw", "/cam0/camera_info", "/rig/description"


def _image(i: int) -> Image:
    data = bytes(random.Random(i).getrandbits(8) for _ in range(32 * 24 * 3))
    msg = Image(height=24, width=32, encoding="rgb8", step=32 * 3, data=data)
    msg.header.frame_id = f"frame{i}"
    msg.header.stamp.sec = 1000 + i
    return msg


def _read(path):
    contents = BagContents()
    return list(read_bag(path, contents=contents)), contents


# --- 1. in process -------------------------------------------------------------------------------------
def test_records_in_process_and_both_readers_agree(tmp_path):
    env = RosEnv()
    try:
        pub_node = env.add(rclpy.create_node("camera", context=env.context))
        img_pub = pub_node.create_publisher(Image, IMG, qos_profile_sensor_data)
        info_pub = pub_node.create_publisher(CameraInfo, INFO, 10)
        latched = pub_node.create_publisher(String, LATCHED, QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        latched.publish(String(data="rig: 8 cameras"))  # before the recorder exists

        out = tmp_path / "rec.mcap"
        rec = env.add(Recorder(out, [IMG, INFO, LATCHED], context=env.context))
        assert env.spin_until(lambda: len(rec.subscribed) == 3 and img_pub.get_subscription_count() > 0
                              and rec.received[LATCHED] == 1, timeout=5)
        sent = {}
        for i in range(20):
            msg = _image(i)
            sent[msg.header.frame_id] = bytes(msg.data)
            img_pub.publish(msg)
            info_pub.publish(CameraInfo(width=32, height=24, header=msg.header))
            env.spin_for(0.01)
        assert env.spin_until(lambda: rec.received[IMG] >= 18 and rec.received[INFO] == 20, timeout=3)
        env.spin_until(lambda: rec.received[IMG] == 20, timeout=0.5)  # best effort: one may be lost
        summary = rec.stop()
    finally:
        env.close()

    assert summary["drops"] == 0 and summary["error"] is None
    assert summary["topics"][LATCHED]["messages"] == 1
    assert 18 <= summary["topics"][IMG]["messages"] <= 20  # best effort: allow a loss, never extras
    assert summary["topics"][INFO]["messages"] == 20
    assert summary["file_bytes"] == out.stat().st_size

    # our reader: container, channels, QoS metadata, content
    msgs, contents = _read(out)
    assert contents.complete and not contents.problems
    assert contents.statistics is not None and contents.statistics.message_count == len(msgs) == summary["messages"]
    assert {s.encoding for s in contents.schemas.values()} == {"ros2msg"}
    assert {s.name for s in contents.schemas.values()} == {"sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo",
                                                           "std_msgs/msg/String"}
    qos = {c.topic: yaml.safe_load(c.metadata["offered_qos_profiles"])[0] for c in contents.channels.values()}
    assert qos[IMG]["reliability"] == "best_effort" and qos[IMG]["durability"] == "volatile"
    assert qos[INFO]["reliability"] == "reliable"
    assert qos[LATCHED]["durability"] == "transient_local"
    assert all(c.message_encoding == "cdr" and c.metadata["topic_type_hash"].startswith("RIHS01_")
               for c in contents.channels.values())
    from mcap.reader import make_reader
    with open(out, "rb") as f:
        assert make_reader(f).get_header().profile == "ros2"

    got = {}
    for m in msgs:
        assert 0 < m.publish_time <= m.log_time < m.publish_time + 10**9  # sent, then received
        if m.topic == IMG:
            img = deserialize_message(m.data, Image)
            got[img.header.frame_id] = bytes(img.data)
        elif m.topic == LATCHED:
            assert deserialize_message(m.data, String).data == "rig: 8 cameras"
    assert got and all(sent[k] == v for k, v in got.items())

    # the independent reader (rosbags) on the bare .mcap
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    theirs, counts = {}, {}
    with AnyReader([out], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            IMG: "sensor_msgs/msg/Image", INFO: "sensor_msgs/msg/CameraInfo", LATCHED: "std_msgs/msg/String"}
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == IMG:
                theirs[msg.header.frame_id] = msg.data.tobytes()
                assert (msg.height, msg.width, msg.encoding) == (24, 32, "rgb8")
            elif conn.topic == INFO:
                assert (msg.width, msg.height) == (32, 24)
    assert theirs == got
    assert counts == {t: r["messages"] for t, r in summary["topics"].items()}


def test_log_time_is_the_arrival_not_the_callback(tmp_path):
    """Messages that wait in the reader's queue while the executor is busy keep the time they arrived
    (log_time) and were sent (publish_time), as rosbag2 records them, not the time their callback ran."""
    env = RosEnv()
    try:
        node = env.add(rclpy.create_node("talker", context=env.context))
        pub = node.create_publisher(String, "/t", 50)
        rec = env.add(Recorder(tmp_path / "t.mcap", ["/t"], context=env.context))
        assert env.spin_until(lambda: "/t" in rec.subscribed and pub.get_subscription_count() > 0, timeout=5)
        sent = []
        for i in range(10):
            sent.append(time.time_ns())
            pub.publish(String(data=str(i)))
        time.sleep(0.4)  # the scenario, not a wait: the executor is busy elsewhere while they arrive
        spun = time.time_ns()
        assert env.spin_until(lambda: rec.received["/t"] == 10, timeout=5)
        summary = rec.stop()
    finally:
        env.close()
    assert summary["topics"]["/t"]["messages"] == 10
    msgs, _ = _read(tmp_path / "t.mcap")
    for m, t in zip(msgs, sent):
        assert t <= m.publish_time <= m.log_time < spun - 2 * 10**8, (t, m.publish_time, m.log_time, spun)


def test_all_topics_follows_discovery_and_skips_ros_internals(tmp_path):
    env = RosEnv()
    try:
        node = env.add(rclpy.create_node("talker", context=env.context))
        first = node.create_publisher(String, "/first", 10)
        rec = env.add(Recorder(tmp_path / "all.mcap", all_topics=True, context=env.context))
        assert env.spin_until(lambda: "/first" in rec.subscribed, timeout=3)
        late = node.create_publisher(String, "/late", 10)  # appears after the recorder started
        assert env.spin_until(lambda: "/late" in rec.subscribed and late.get_subscription_count() > 0, timeout=3)
        first.publish(String(data="a"))
        late.publish(String(data="b"))
        assert env.spin_until(lambda: rec.received["/first"] and rec.received["/late"], timeout=3)
        summary = rec.stop()
    finally:
        env.close()
    assert set(summary["topics"]) == {"/first", "/late"}  # not /rosout, not /parameter_events
    assert summary["topics"]["/late"]["messages"] == 1


@pytest.mark.parametrize("first, late, why", [
    (QoSProfile(depth=5, durability=DurabilityPolicy.TRANSIENT_LOCAL), QoSProfile(depth=5),
     "a volatile publisher appeared after the topic was subscribed transient_local"),
    (QoSProfile(depth=5), qos_profile_sensor_data,
     "a best_effort publisher appeared after the topic was subscribed reliable")])
def test_a_late_publisher_that_can_never_match_is_reported_not_lost_silently(tmp_path, first, late, why):
    lines = []
    env = RosEnv()
    try:
        node = env.add(rclpy.create_node("talker", context=env.context))
        a = node.create_publisher(String, "/t", first)
        rec = env.add(Recorder(tmp_path / "t.mcap", ["/t"], report=lines.append, context=env.context))
        assert env.spin_until(lambda: "/t" in rec.subscribed and a.get_subscription_count() > 0, timeout=5)
        b = node.create_publisher(String, "/t", late)
        assert env.spin_until(lambda: lines, timeout=5)
        a.publish(String(data="a"))
        b.publish(String(data="b"))
        assert env.spin_until(lambda: rec.received["/t"] >= 1, timeout=5)
        env.spin_for(0.3)  # b's message, were it (wrongly) matched, would be in by now
        summary = rec.stop()
    finally:
        env.close()
    assert lines == [f"/t: {why}; its messages are not recorded (restart the recording to include it)"]
    assert summary["unmatched"] == {"/t": lines[0][len("/t: "):]} and summary["topics"]["/t"]["messages"] == 1
    text = io.StringIO()
    print_summary(summary, out=text)
    assert lines[0] in text.getvalue()


@pytest.mark.parametrize("bound", [1, "overhead"])
def test_full_queue_drops_are_counted(tmp_path, bound):
    """A queue bound too small for a message drops it, counted; its bound counts each message's
    overhead too (a 130-byte message does not fit in its overhead + 100 bytes)."""
    from voxel_carving_ros.ros.recorder import QUEUED_OVERHEAD

    env = RosEnv()
    try:
        node = env.add(rclpy.create_node("talker", context=env.context))
        pub = node.create_publisher(String, "/big", 50)
        limit = 1 if bound == 1 else QUEUED_OVERHEAD + 100
        rec = env.add(Recorder(tmp_path / "q.mcap", ["/big"], max_queue_bytes=limit, context=env.context))
        assert env.spin_until(lambda: pub.get_subscription_count() > 0, timeout=3)
        for _ in range(5):
            pub.publish(String(data="x" * 100))
        assert env.spin_until(lambda: rec.received["/big"] == 5, timeout=3)
        summary = rec.stop()
    finally:
        env.close()
    assert summary["drops"] == 5 and summary["topics"]["/big"]["drops"] == 5 and summary["messages"] == 0


def test_topic_without_message_class_is_reported_and_skipped(tmp_path, monkeypatch):
    import voxel_carving_ros.ros.recorder as recorder

    monkeypatch.setattr(recorder, "message_class", lambda t: None if t == "std_msgs/msg/String" else Image)
    lines = []
    env = RosEnv()
    try:
        node = env.add(rclpy.create_node("talker", context=env.context))
        node.create_publisher(String, "/exotic", 10)
        rec = env.add(Recorder(tmp_path / "s.mcap", ["/exotic"], report=lines.append, context=env.context))
        env.spin_for(0.7)  # a discovery round after the first: reported once only
        summary = rec.stop()
    finally:
        env.close()
    assert lines == ["/exotic: not recorded: type std_msgs/msg/String is not installed (its Python package is missing)"]
    assert summary["topics"] == {} and "/exotic" in summary["skipped"]


# --- 2. killed and terminated recorder processes ------------------------------------------------------------
@pytest.fixture(scope="module")
def killed_and_terminated(tmp_path_factory):
    """Two recorder processes on one topic fed from this process: A is SIGKILLed while messages flow,
    B gets SIGTERM after the publisher stopped. Discovery must cross processes here: localhost only,
    on a random domain; the children use UDP only (no shared-memory segments left behind by SIGKILL)."""
    tmp = tmp_path_factory.mktemp("record")
    domain = str(random.randint(150, 230))
    ros_env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": domain}
    child_env = dict(os.environ, **ros_env, FASTDDS_BUILTIN_TRANSPORTS="UDPv4", PYTHONUNBUFFERED="1")
    child_env["PYTHONPATH"] = os.pathsep.join([str(REPO), child_env.get("PYTHONPATH", "")])
    # B's folder is made by record, through a '..' (resolved as written: 'gone' is never made)
    paths = {"A": tmp / "A.mcap", "B": tmp / "gone" / ".." / "new" / "folder" / "B.mcap"}
    b_file = tmp / "new" / "folder" / "B.mcap"  # where B's bag lands
    logs = {k: open(tmp / f"{k}.log", "w+") for k in "AB"}
    procs = {k: subprocess.Popen([sys.executable, "-m", "voxel_carving_ros.ros.recorder", "-o", str(paths[k]),
                                  "--topics", "/counter"], env=child_env, cwd=REPO, stdout=logs[k],
                                 stderr=subprocess.STDOUT) for k in "AB"}
    with pytest.MonkeyPatch.context() as mp:
        for k, v in ros_env.items():
            mp.setenv(k, v)
        ctx = Context()
        rclpy.init(context=ctx)  # the environment is read here
    node = rclpy.create_node("counter", context=ctx)
    try:
        pub = node.create_publisher(String, "/counter", 200)
        end = time.monotonic() + 20
        while pub.get_subscription_count() < 2 and time.monotonic() < end:
            assert all(p.poll() is None for p in procs.values()), "a recorder exited early"
            time.sleep(0.05)
        assert pub.get_subscription_count() == 2, "the recorder processes were not discovered"
        sent, t0, i, t_kill = [], time.monotonic(), 0, None
        while time.monotonic() - t0 < 3.5:
            now = time.monotonic()
            if t_kill is None and now - t0 >= 3.0:
                procs["A"].send_signal(signal.SIGKILL)
                t_kill = now
            pub.publish(String(data=str(i)))
            sent.append((i, now))
            i += 1
            time.sleep(0.01)
        # B has received everything once its file holds every message sent (it finishes a chunk at
        # least every second); only then is a message missing from B's bag one that SIGTERM lost
        want, got, end = {i for i, _ in sent}, set(), time.monotonic() + 15
        while not want <= got and procs["B"].poll() is None and time.monotonic() < end:
            time.sleep(0.05)
            got = set(_indices(b_file)[0]) if b_file.exists() else set()
        assert want <= got, (f"B recorded {len(want & got)} of the {len(want)} messages sent within 15 s "
                             f"(exit code {procs['B'].poll()}); missing {sorted(want - got)[:10]}")
        procs["B"].send_signal(signal.SIGTERM)
        rc = {k: p.wait(timeout=15) for k, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    out = {}
    for k, f in logs.items():
        f.seek(0)
        out[k] = f.read()
        f.close()
    assert not (tmp / "gone").exists()
    paths["B"] = b_file
    return {"paths": paths, "rc": rc, "log": out, "sent": sent, "t_kill": t_kill}


def _indices(path):
    msgs, contents = _read(path)
    return [int(deserialize_message(m.data, String).data) for m in msgs], contents


def test_sigkill_keeps_the_flushed_chunks(killed_and_terminated):
    r = killed_and_terminated
    assert r["rc"]["A"] == -signal.SIGKILL
    got, contents = _indices(r["paths"]["A"])  # must not raise
    assert not contents.complete
    assert any("no footer" in p or "ends inside a record" in p for p in contents.problems), contents.problems
    must = {i for i, t in r["sent"] if t <= r["t_kill"] - 1.5}
    assert len(must) > 50
    assert must <= set(got), f"missing {sorted(must - set(got))[:10]}... of {len(must)}; log:\n{r['log']['A']}"
    assert len(got) == len(set(got)) and set(got) <= {i for i, _ in r["sent"]}


def test_sigterm_finishes_the_file(killed_and_terminated):
    r = killed_and_terminated
    assert r["rc"]["B"] == 0, r["log"]["B"]
    got, contents = _indices(r["paths"]["B"])
    assert contents.complete and not contents.problems
    assert got == [i for i, _ in r["sent"]]  # every message, once, in order
    assert contents.statistics.message_count == len(got)
    assert "stopped by SIGTERM" in r["log"]["B"] and f"{len(got)} messages" in r["log"]["B"]


# --- 3. command line ---------------------------------------------------------------------------------------
def _cli(argv):
    ap = argparse.ArgumentParser(prog="voxel-carving")
    add_parser(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(["record", *argv])
    assert args.func is run_record
    return args.func(args)


@pytest.mark.parametrize("argv, words", [
    (["-o", "{tmp}/x.mcap"], "no topics"),
    (["-o", "{tmp}/x.mcap", "--topics", "/a", "--compression", "bogus"], "--compression"),
    (["-o", "{tmp}/exists.mcap/dir/x.mcap", "--all"], "exists.mcap is a file, not a folder"),
    (["-o", "{tmp}/exists.mcap", "--all"], "exists"),
    (["-o", "{tmp}", "--all"], "is a directory"),
    (["-o", "{tmp}/x.mcap", "--all", "--chunk-size", "0"], "--chunk-size"),
    (["-o", "{tmp}/x.mcap", "--topics", "/ok", "bad topic!"], "not a valid topic name"),
])
def test_errors_are_one_line_and_exit_2(tmp_path, capsys, argv, words):
    (tmp_path / "exists.mcap").write_bytes(b"keep me")
    assert _cli([a.format(tmp=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("voxel-carving record: error: ") and words in err[0], err
    assert (tmp_path / "exists.mcap").read_bytes() == b"keep me"
    assert not (tmp_path / "x.mcap").exists()


def test_duration_stops_and_a_recording_of_nothing_is_no_file_and_exit_2(tmp_path, capsys):
    """Nothing recorded (a topic nobody publishes): said, no empty bag left behind, exit 2; and with
    --overwrite the old bag is kept, not replaced by an empty one."""
    out = tmp_path / "d.mcap"
    before = signal.getsignal(signal.SIGTERM)
    assert _cli(["-o", str(out), "--topics", "/nobody", "--duration", "0.5", "--compression", "zstd"]) == 2
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored
    text = capsys.readouterr().out
    assert "no messages were recorded" in text and "stopped by --duration" in text
    assert "/nobody: not recorded: no publisher appeared" in text and "nothing written" in text
    assert not out.exists()
    out.write_bytes(b"an old recording")
    assert _cli(["-o", str(out), "--topics", "/nobody", "--duration", "0.3", "--overwrite"]) == 2
    assert f"nothing written; {out} is left as it was" in capsys.readouterr().out
    assert out.read_bytes() == b"an old recording" and list(tmp_path.iterdir()) == [out]
    # a missing folder is made for the recording, and taken away again when nothing was recorded, or
    # when the recorder refuses its topics (after the folder was made)
    (tmp_path / "kept").mkdir()
    deep = tmp_path / "kept" / "a" / "b" / "d.mcap"
    assert _cli(["-o", str(deep), "--topics", "/nobody", "--duration", "0.3"]) == 2
    assert list((tmp_path / "kept").iterdir()) == []
    assert _cli(["-o", str(deep), "--topics", "/ok", "bad topic!"]) == 2
    assert "not a valid topic name" in capsys.readouterr().err
    assert list((tmp_path / "kept").iterdir()) == []
    # 'new/../kept' is the folder kept, which exists: nothing of it is taken away, and nothing is left
    (tmp_path / "kept" / "empty").mkdir()
    dotted = tmp_path / "new" / ".." / "kept" / "empty" / "d.mcap"
    assert _cli(["-o", str(dotted), "--topics", "/nobody", "--duration", "0.3"]) == 2
    assert (tmp_path / "kept" / "empty").is_dir() and not (tmp_path / "new").exists()


def test_settle_replaces_an_old_bag_only_with_a_recording_that_holds_messages(tmp_path):
    """--overwrite records beside the old file and moves over it at the end: with messages it replaces
    it; after a writer failure both stay (the new one under its partial name)."""
    from voxel_carving_ros.ros.recorder import settle

    out, part = tmp_path / "r.mcap", tmp_path / "r.partial-7.mcap"
    out.write_bytes(b"old")
    part.write_bytes(b"new")
    summary = {"error": None, "messages": 3, "path": str(part)}
    assert settle(part, out, summary) == (0, "") and out.read_bytes() == b"new" and not part.exists()
    assert summary["path"] == str(out)
    part.write_bytes(b"newer, cut short")
    code, note = settle(part, out, {"error": "OSError: disk full", "messages": 2, "path": str(part)})
    assert code == 1 and str(part) in note and out.read_bytes() == b"new" and part.exists()

"""Reading damaged bags: truncated at any byte, corrupted chunks, no summary, unknown encodings,
messages that do not deserialise; `voxel-carving info`; and files we write read by `rosbags`."""
from __future__ import annotations

import argparse
import json
import os
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String

from voxel_carving_ros.bag import RIG_ATTACHMENT, BagContents, BagError, BagWriter, read_bag, schema_text
from voxel_carving_ros.baginfo import add_parser, bag_info

TOPICS = [("/cam0/image_raw", "sensor_msgs/msg/Image"), ("/cam0/camera_info", "sensor_msgs/msg/CameraInfo"),
          ("/note", "std_msgs/msg/String")]
RIG = b"cameras:\n  cam0: {}\n"


def _image(i: int) -> Image:
    img = Image(height=4, width=6, encoding="rgb8", step=18, data=bytes((i * 7 + k) % 256 for k in range(72)))
    img.header.frame_id = "cam0"
    img.header.stamp.sec, img.header.stamp.nanosec = 1, i * 100_000_000
    return img


def _write_bag(path, compression="zstd", n=8, chunk_size=1500):
    """Three topics, n messages each, at 10 Hz; several chunks; the rig attachment. -> [(topic, cdr)]"""
    sent = []
    with BagWriter(path, compression=compression, chunk_size=chunk_size) as w:
        w.attach(RIG_ATTACHMENT, RIG)
        w.attach("notes.txt", b"hello", media_type="text/plain")
        for i in range(n):
            t = 1_000_000_000 + i * 100_000_000
            for (topic, typ), msg in zip(TOPICS, (_image(i), CameraInfo(width=6, height=4), String(data=f"n{i}"))):
                data = serialize_message(msg)
                w.write(topic, typ, data, t)
                sent.append((topic, data))
    return sent


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """compression -> (path, [(topic, cdr)] in file order)"""
    d = tmp_path_factory.mktemp("bags")
    return {c: (d / f"rig_{c}.mcap", _write_bag(d / f"rig_{c}.mcap", c)) for c in ("zstd", "lz4", "none")}


def _read(path, **kw):
    c = BagContents()
    return list(read_bag(path, contents=c, **kw)), c


def _records(data: bytes):
    """(offset, opcode, length) of the top-level records of an intact file."""
    pos, out = 8, []
    while pos < len(data) - 8:
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((pos, op, length))
        pos += 9 + length
    return out


def _chunk_indexes(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes


# --- intact files ---------------------------------------------------------------------------------
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_intact_bag_reads_whole(bags, compression):
    path, sent = bags[compression]
    msgs, c = _read(path)
    assert [(m.topic, m.data) for m in msgs] == sent
    assert c.complete and c.problems == [] and c.summary and c.data_end
    assert [m.type_name for m in msgs[:3]] == [t for _, t in TOPICS]
    assert c.attachments[RIG_ATTACHMENT] == RIG and c.attachments["notes.txt"] == b"hello"
    assert [a[0] for a in c.attachment_info] == [RIG_ATTACHMENT, "notes.txt"]
    assert c.header.profile == "ros2"
    assert c.chunk_count >= 4 and c.compression == {compression: c.chunk_count}
    assert c.statistics.message_count == len(sent)
    # the writer (mcap's defaults) writes chunk CRCs: that is what catches damage in uncompressed chunks
    cis = _chunk_indexes(path)
    assert len(cis) == c.chunk_count
    with open(path, "rb") as f:
        from mcap.records import Chunk
        from mcap.stream_reader import StreamReader

        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(ch.uncompressed_crc != 0 for ch in chunks)
    # topic filter
    only, _ = _read(path, topics=["/note"])
    assert [(m.topic, m.data) for m in only] == [s for s in sent if s[0] == "/note"]


# --- truncation -------------------------------------------------------------------------------------
def _check_cut(path, data, cut, full, chunk_spans):
    path.write_bytes(data[:cut])
    msgs, c = _read(path)  # must not raise
    got = [(m.topic, m.data) for m in msgs]
    assert got == full[:len(got)], cut
    assert not c.complete and c.problems, cut
    assert all(str(path) in line for line in c.problems), cut
    for start, end, n_before, n in chunk_spans:  # a chunk that is all there is read whole, else not at all
        if cut >= end:
            assert len(got) >= n_before + n, (cut, start)
        elif cut > start:
            assert len(got) <= n_before, (cut, start)
    return c


def _spans(path, full_msgs):
    """(chunk start, chunk end, messages before it, its messages) from mcap's own chunk index."""
    spans, before = [], 0
    for ci in sorted(_chunk_indexes(path), key=lambda ci: ci.chunk_start_offset):
        n = sum(1 for m in full_msgs if m.offset == ci.chunk_start_offset)
        spans.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, before, n))
        before += n
    assert before == len(full_msgs)
    return spans


def test_truncated_at_every_byte_of_a_small_bag(tmp_path):
    src = tmp_path / "small.mcap"
    with BagWriter(src, compression="zstd", chunk_size=64) as w:
        w.attach(RIG_ATTACHMENT, RIG)
        for i in range(4):
            w.write("/note", "std_msgs/msg/String", serialize_message(String(data=f"m{i}")), 10 + i)
    data = src.read_bytes()
    full_msgs, _ = _read(src)
    full = [(m.topic, m.data) for m in full_msgs]
    spans = _spans(src, full_msgs)
    assert len(spans) >= 3
    cut_path = tmp_path / "cut.mcap"
    for cut in range(len(data)):
        _check_cut(cut_path, data, cut, full, spans)


def test_truncated_anywhere(bags, tmp_path):
    """Every 3rd byte of the data section, every 11th of the summary, all bytes around every record
    boundary (the small bag above is cut at every byte)."""
    path, sent = bags["zstd"]
    data = path.read_bytes()
    full_msgs, _ = _read(path)
    full = [(m.topic, m.data) for m in full_msgs]
    spans = _spans(path, full_msgs)
    recs = _records(data)
    data_end = next(off for off, op, _ in recs if op == 0x0F)
    cuts = set(range(0, data_end, 3)) | set(range(data_end, len(data), 11))
    for off, _, length in recs:
        cuts |= {c for c in range(off - 3, off + 12) if 0 <= c < len(data)}
    cuts |= set(range(len(data) - 40, len(data)))
    seen = {}
    cut_path = tmp_path / "cut.mcap"
    for cut in sorted(cuts):
        c = _check_cut(cut_path, data, cut, full, spans)
        seen.setdefault(c.problems[-1].split(": ", 2)[2].split(" (")[0][:40], cut)
    # a cut after the data section loses no message, and says so
    c = _check_cut(cut_path, data, data_end + 9 + 4, full, spans)
    assert len(list(read_bag(cut_path))) == len(sent)
    assert "every message was read" in c.problems[-1]
    assert len(seen) >= 5  # several different kinds of cut were met


def test_cut_inside_the_magic_and_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"\x89MC")
    msgs, c = _read(p)
    assert msgs == [] and "MCAP magic" in c.problems[0]
    p.write_bytes(b"")
    assert _read(p)[0] == []
    p.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 100)
    with pytest.raises(BagError, match="not an MCAP file"):
        list(read_bag(p))
    with pytest.raises(BagError, match="cannot open"):
        list(read_bag(tmp_path / "missing.mcap"))
    with pytest.raises(BagError, match="not an MCAP file"):  # a rosbag2 folder resolves to its one .mcap
        list(read_bag(tmp_path))
    (tmp_path / "y.mcap").write_bytes(b"")
    with pytest.raises(BagError, match="split bag"):
        list(read_bag(tmp_path))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BagError, match="no .mcap"):
        list(read_bag(empty))


# --- corrupted chunks -------------------------------------------------------------------------------
def _corrupt_chunk(data: bytes, ci) -> bytes:
    d = bytearray(data)
    mid = ci.chunk_start_offset + ci.chunk_length - max(1, ci.compressed_size // 2)
    for j in range(4):
        d[mid + j] ^= 0x5A
    return bytes(d)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("which", [0, 2])
def test_corrupted_chunk_is_skipped_alone(bags, tmp_path, compression, which):
    path, sent = bags[compression]
    full_msgs, _ = _read(path)
    ci = sorted(_chunk_indexes(path), key=lambda ci: ci.chunk_start_offset)[which]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_corrupt_chunk(path.read_bytes(), ci))
    msgs, c = _read(bad)
    lost = [m for m in full_msgs if m.offset == ci.chunk_start_offset]
    assert lost
    assert [(m.topic, m.data) for m in msgs] == [(m.topic, m.data) for m in full_msgs
                                                 if m.offset != ci.chunk_start_offset]
    assert not c.complete and len(c.problems) == 1
    line = c.problems[0]
    assert str(bad) in line and f"at byte {ci.chunk_start_offset}:" in line and "\n" not in line
    assert f"{len(lost)} message" in line  # counted from the message indexes after the chunk
    assert c.attachments[RIG_ATTACHMENT] == RIG


def _write_plain(path, with_summary: bool, compression=CompressionType.ZSTD, chunk_size=1500):
    """The same three topics with mcap's Writer, summary on or off. -> [(topic, cdr)]"""
    kw = {} if with_summary else dict(use_statistics=False, use_summary_offsets=False, repeat_channels=False,
                                      repeat_schemas=False, index_types=IndexType.NONE)
    sent = []
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=compression, **kw)
        w.start(profile="ros2", library="test")
        ids = {}
        w.add_attachment(0, 0, RIG_ATTACHMENT, "application/yaml", RIG)
        for i in range(8):
            for (topic, typ), msg in zip(TOPICS, (_image(i), CameraInfo(), String(data=f"n{i}"))):
                if topic not in ids:  # registered on first use, as BagWriter does: inside the chunk
                    sid = w.register_schema(typ, "ros2msg", schema_text(typ).encode())
                    ids[topic] = w.register_channel(topic, "cdr", sid)
                data = serialize_message(msg)
                w.add_message(ids[topic], 10**9 + i * 10**8, data, 10**9 + i * 10**8)
                sent.append((topic, data))
        w.finish()
    return sent


def test_file_without_summary_reads_fully(tmp_path):
    p = tmp_path / "nosummary.mcap"
    sent = _write_plain(p, with_summary=False)
    with open(p, "rb") as f:
        assert make_reader(f).get_summary() is None
    msgs, c = _read(p)
    assert [(m.topic, m.data) for m in msgs] == sent
    assert c.complete and c.problems == [] and not c.summary and c.statistics is None
    assert c.attachments[RIG_ATTACHMENT] == RIG
    info = bag_info(p)
    assert info["complete"] and info["messages"] == len(sent) and info["expected_messages"] is None


def test_cut_exactly_at_data_end(bags, tmp_path):
    path, sent = bags["lz4"]
    data = path.read_bytes()
    end = next(off + 9 + length for off, op, length in _records(data) if op == 0x0F)
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:end])
    msgs, c = _read(p)
    assert [(m.topic, m.data) for m in msgs] == sent
    assert c.data_end and not c.complete and len(c.problems) == 1 and "every message was read" in c.problems[0]


def test_damaged_first_chunk_without_summary_reports_orphans(tmp_path):
    """Without a summary, channels defined in the damaged chunk are gone: their later messages are
    counted in one line; other channels' messages all come through."""
    p = tmp_path / "nosummary.mcap"
    _write_plain(p, with_summary=False)
    data = p.read_bytes()
    chunks = [(off, length) for off, op, length in _records(data) if op == 0x06]
    off, length = chunks[0]
    full, _ = _read(p)
    bad = tmp_path / "bad.mcap"
    d = bytearray(data)
    d[off + 9 + length - 10] ^= 0xFF
    bad.write_bytes(bytes(d))
    msgs, c = _read(bad)
    first_chunk = {}
    for m in full:
        first_chunk.setdefault(m.channel.id, m.offset)
    orphan = {cid for cid, o in first_chunk.items() if o == off}  # defined in the damaged chunk
    expect = [(m.topic, m.data) for m in full if m.channel.id not in orphan and m.offset != off]
    assert [(m.topic, m.data) for m in msgs] == expect
    assert any(f"at byte {off}:" in line and "damaged" in line for line in c.problems)
    orphan_lines = [line for line in c.problems if "no readable Channel record" in line]
    assert len(orphan_lines) == len(orphan) >= 1


@pytest.mark.parametrize("summary", [True, False])
def test_damaged_record_length_resumes_at_next_chunk(tmp_path, summary):
    p = tmp_path / "bag.mcap"
    _write_plain(p, with_summary=summary)
    data = p.read_bytes()
    chunks = [off for off, op, _ in _records(data) if op == 0x06]
    full, _ = _read(p)
    victim = chunks[1]
    d = bytearray(data)
    d[victim + 1:victim + 9] = struct.pack("<Q", 1 << 40)  # length: a terabyte
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(d))
    msgs, c = _read(bad)
    first_chunk = {}
    for m in full:
        first_chunk.setdefault(m.channel.id, m.offset)
    # without a summary, a channel first defined in the skipped chunk is lost with it (and reported)
    orphan = set() if summary else {cid for cid, o in first_chunk.items() if o == victim}
    assert [(m.topic, m.data) for m in msgs] == [(m.topic, m.data) for m in full
                                                 if m.offset != victim and m.channel.id not in orphan]
    assert any(f"at byte {victim}:" in line and f"next chunk at byte {chunks[2]}" in line for line in c.problems)
    assert len([line for line in c.problems if "no readable Channel record" in line]) == len(orphan)


def test_corrupted_attachment_and_trailing_bytes(bags, tmp_path):
    path, sent = bags["zstd"]
    data = bytearray(path.read_bytes())
    att = next(off for off, op, _ in _records(bytes(data)) if op == 0x09)
    i = bytes(data).index(RIG, att)
    data[i] ^= 0x01
    p = tmp_path / "bad.mcap"
    p.write_bytes(bytes(data) + b"junk")
    msgs, c = _read(p)
    assert len(msgs) == len(sent) and RIG_ATTACHMENT not in c.attachments and "notes.txt" in c.attachments
    assert any(f"at byte {att}:" in line and RIG_ATTACHMENT in line for line in c.problems)


def test_corrupted_summary_is_not_used(bags, tmp_path):
    path, sent = bags["none"]
    data = bytearray(path.read_bytes())
    recs = _records(bytes(data))
    data_end = next(off for off, op, _ in recs if op == 0x0F)
    schema_in_summary = next(off for off, op, _ in recs if op == 0x03 and off > data_end)
    data[schema_in_summary + 30] ^= 0x20
    p = tmp_path / "bad.mcap"
    p.write_bytes(bytes(data))
    msgs, c = _read(p)
    assert [(m.topic, m.data) for m in msgs] == sent and not c.summary
    assert len(c.problems) == 1 and "summary section fails its CRC check" in c.problems[0]


# --- decoding (rclpy classes, embedded schemas, unknown encodings, bad CDR) ------------------------
THING = "string name\nint32 value\n"


def _thing_cdr(name: str, value: int) -> bytes:
    raw = name.encode() + b"\0"
    body = struct.pack("<I", len(raw)) + raw
    body += b"\0" * (-len(body) % 4) + struct.pack("<i", value)
    return b"\x00\x01\x00\x00" + body


def _write_mixed(path):
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=800)
        w.start(profile="ros2", library="test")
        s_str = w.register_schema("std_msgs/msg/String", "ros2msg", schema_text("std_msgs/msg/String").encode())
        s_thing = w.register_schema("my_pkg/msg/Thing", "ros2msg", THING.encode())
        s_proto = w.register_schema("foo.Bar", "protobuf", b"\x0a\x03foo")
        c_str = w.register_channel("/chatter", "cdr", s_str)
        c_thing = w.register_channel("/thing", "cdr", s_thing)
        c_json = w.register_channel("/json", "json", 0)
        c_proto = w.register_channel("/proto", "protobuf", s_proto)
        c_cdrproto = w.register_channel("/cdr_unknown", "cdr", s_proto)
        for i in range(5):
            t = 10**9 + i
            data = serialize_message(String(data=f"s{i}")) if i != 2 else b"garbage!garbage!"
            w.add_message(c_str, t, data, t)
            w.add_message(c_thing, t, _thing_cdr(f"t{i}", i * 10), t)
            w.add_message(c_json, t, json.dumps({"i": i}).encode(), t)
            w.add_message(c_proto, t, b"\x08\x01", t)
            w.add_message(c_cdrproto, t, b"\x00\x01\x00\x00", t)
        w.finish()


def test_iter_decoded_reports_per_topic(tmp_path):
    from voxel_carving_ros.ros.bagread import iter_decoded

    p = tmp_path / "mixed.mcap"
    _write_mixed(p)
    raw, c = _read(p)  # the container is fine: every message comes out as bytes
    assert len(raw) == 25 and c.complete and c.problems == []
    lines = []
    contents = BagContents()
    out = list(iter_decoded(p, report=lines.append, contents=contents))
    strings = [m.data for bm, m in out if bm.topic == "/chatter"]
    assert strings == ["s0", "s1", "s3", "s4"]
    assert all(isinstance(m, String) for bm, m in out if bm.topic == "/chatter")
    things = [(m.name, m.value) for bm, m in out if bm.topic == "/thing"]  # from the embedded schema
    assert things == [(f"t{i}", i * 10) for i in range(5)]
    assert {bm.topic for bm, _ in out} == {"/chatter", "/thing"}
    assert len(lines) == 4 and lines == contents.problems
    by_topic = {t: [line for line in lines if f"topic {t}:" in line]
                for t in ("/chatter", "/json", "/proto", "/cdr_unknown")}
    assert all(len(v) == 1 for v in by_topic.values()), lines
    assert "1 message does not deserialize as std_msgs/msg/String" in by_topic["/chatter"][0]
    assert f"log time {10**9 + 2} ns" in by_topic["/chatter"][0]
    assert "'json' is not CDR" in by_topic["/json"][0] and "5 messages" in by_topic["/json"][0]
    assert "'protobuf'" in by_topic["/cdr_unknown"][0]
    assert all(str(p) in line and "\n" not in line for line in lines)
    # only some topics; stopping early still reports what was seen so far, and does not raise
    lines.clear()
    gen = iter_decoded(p, topics=["/chatter"], report=lines.append)
    assert next(gen)[1].data == "s0"
    gen.close()
    assert lines == []


def test_iter_decoded_prefers_the_bag_schema_when_the_type_hash_differs(tmp_path):
    """Recorded with another definition of an installed type: decode with the bag's own schema."""
    from voxel_carving_ros.ros.bagread import iter_decoded

    p = tmp_path / "old.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data\nint32 extra\n")
        cid = w.register_channel("/old", "cdr", sid, metadata={"topic_type_hash": "RIHS01_" + "0" * 64})
        w.add_message(cid, 1, _thing_cdr("hi", 7), 1)
        w.finish()
    (bm, m), = list(iter_decoded(p, report=pytest.fail))
    assert not isinstance(m, String) and (m.data, m.extra) == ("hi", 7)


def test_iter_decoded_passes_container_problems(bags, tmp_path):
    from voxel_carving_ros.ros.bagread import iter_decoded

    path, sent = bags["zstd"]
    data = path.read_bytes()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:len(data) // 3])
    lines = []
    out = list(iter_decoded(p, report=lines.append))
    assert out and len(lines) == 1 and str(p) in lines[0]
    assert isinstance(out[0][1], Image) and out[0][1].data.tobytes() == _image(0).data.tobytes()


# --- the independent rosbags reader ----------------------------------------------------------------
def test_rosbags_reads_every_type_we_write(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import CompressedImage

    from voxel_carving_ros.ros.convert import camera_info_msg, cube_list, marker_array_cdr, pointcloud2_msg

    class Cam:  # what camera_info_msg reads
        name, width, height = "cam0", 6, 4
        K = np.array([[5.0, 0, 3], [0, 5.0, 2], [0, 0, 1]])
        D = np.array([0.1, -0.01, 0.0, 0.0, 0.0])

    info = camera_info_msg(Cam())
    xyz = np.array([[0, 0, 0], [1, 2, 3]], np.float32)
    cloud = pointcloud2_msg(xyz, np.array([[255, 0, 0], [0, 128, 255]], np.uint8))
    markers = marker_array_cdr([cube_list("world", (1, 2), "voxels", 0, xyz, np.array([[255, 0, 0], [0, 255, 0]]),
                                          0.1)])
    diag = DiagnosticArray(status=[DiagnosticStatus(level=b"\x01", name="carver: sync", hardware_id="rig",
                                                    message="lagging", values=[KeyValue(key="k", value="v")])])
    comp = CompressedImage(format="png", data=b"\x89PNG....")
    items = [("/cam0/image_raw", "sensor_msgs/msg/Image", serialize_message(_image(3))),
             ("/cam0/image_raw/compressed", "sensor_msgs/msg/CompressedImage", serialize_message(comp)),
             ("/cam0/camera_info", "sensor_msgs/msg/CameraInfo", serialize_message(info)),
             ("/voxels", "sensor_msgs/msg/PointCloud2", serialize_message(cloud)),
             ("/markers", "visualization_msgs/msg/MarkerArray", markers),
             ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", serialize_message(diag)),
             ("/note", "std_msgs/msg/String", serialize_message(String(data="hello")))]
    p = tmp_path / "all.mcap"
    with BagWriter(p, compression="zstd") as w:
        for i, (topic, typ, data) in enumerate(items):
            w.write(topic, typ, data, 10**9 + i)
    got = {}
    with AnyReader([p]) as reader:  # checks our schemas against the RIHS01 type hashes, too
        assert {c.topic: c.msgtype for c in reader.connections} == {t: ty for t, ty, _ in items}
        for conn, _t, raw in reader.messages():
            got[conn.topic] = reader.deserialize(raw, conn.msgtype)
    assert bytes(got["/cam0/image_raw"].data) == _image(3).data.tobytes()
    assert got["/cam0/image_raw"].encoding == "rgb8" and got["/cam0/image_raw"].header.frame_id == "cam0"
    assert got["/cam0/image_raw/compressed"].format == "png"
    assert (got["/cam0/camera_info"].width, got["/cam0/camera_info"].height) == (info.width, info.height)
    assert np.allclose(got["/cam0/camera_info"].k, np.asarray(info.k))
    pc = got["/voxels"]
    assert pc.width == 2 and [f.name for f in pc.fields][:3] == ["x", "y", "z"]
    assert np.allclose(np.frombuffer(bytes(pc.data), np.float32).reshape(2, -1)[:, :3], xyz)
    ma = got["/markers"]
    assert len(ma.markers) == 1 and ma.markers[0].ns == "voxels" and len(ma.markers[0].points) == 2
    assert ma.markers[0].header.frame_id == "world" and ma.markers[0].header.stamp.sec == 1
    assert got["/diagnostics"].status[0].name == "carver: sync" and got["/diagnostics"].status[0].level == 1
    assert got["/note"].data == "hello"
    # and the embedded-schema decoder of mcap-ros2-support agrees
    from mcap_ros2.decoder import DecoderFactory

    with open(p, "rb") as f:
        decoded = {ch.topic: m for _, ch, _, m in make_reader(f, decoder_factories=[DecoderFactory()])
                   .iter_decoded_messages()}
    assert decoded["/markers"].markers[0].ns == "voxels" and decoded["/note"].data == "hello"


# --- voxel-carving info ------------------------------------------------------------------------------
def _info(argv, capsys):
    ap = argparse.ArgumentParser(prog="voxel-carving")
    add_parser(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(["info", *map(str, argv)])
    rc = args.func(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_info_dict(bags):
    path, sent = bags["zstd"]
    info = bag_info(path)
    assert info["complete"] and info["problems"] == [] and info["readable"]
    assert info["messages"] == info["expected_messages"] == len(sent)
    assert [t["topic"] for t in info["topics"]] == sorted(t for t, _ in TOPICS)
    for t in info["topics"]:
        assert t["count"] == t["expected"] == 8 and t["rate_hz"] == pytest.approx(10.0)
        assert t["first_ns"] == 10**9 and t["last_ns"] == 10**9 + 7 * 10**8
        assert t["type"] == dict(TOPICS)[t["topic"]] and t["qos"] == "reliable/volatile"
    assert info["duration_s"] == pytest.approx(0.7) and info["rig"]
    assert [a["name"] for a in info["attachments"]] == [RIG_ATTACHMENT, "notes.txt"]
    assert info["compression"] == {"zstd": info["chunks"]} and info["chunks"] >= 4
    assert info["profile"] == "ros2" and info["summary"]


def test_info_prints_table(bags, capsys):
    path, _ = bags["lz4"]
    rc, out, err = _info([path], capsys)
    assert rc == 0 and err == ""
    assert "complete" in out and "rig:         yes" in out and "notes.txt" in out
    for topic, typ in TOPICS:
        line = next(li for li in out.splitlines() if li.startswith(topic + " "))
        assert typ in line and " 8 " in line and "10.00" in line
    assert "problems:" not in out
    rc, out, _ = _info([path, "--json"], capsys)
    assert rc == 0 and json.loads(out)["messages"] == 24


def test_info_truncated_file(bags, tmp_path, capsys):
    path, _ = bags["zstd"]
    data = path.read_bytes()
    spans = sorted(_chunk_indexes(path), key=lambda ci: ci.chunk_start_offset)
    cut = spans[2].chunk_start_offset + spans[2].chunk_length // 2  # inside the third chunk
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:cut])
    rc, out, err = _info([p], capsys)
    assert rc == 0 and err == ""
    assert "/cam0/image_raw" in out and "/cam0/camera_info" in out
    problems = out.split("problems:\n", 1)[1].splitlines()
    assert len(problems) == 1 and str(p) in problems[0] and f"at byte {spans[2].chunk_start_offset}" in problems[0]
    assert "rig:         yes" in out


def test_info_not_mcap(tmp_path, capsys):
    p = tmp_path / "notes.txt"
    p.write_text("just text\n")
    rc, out, err = _info([p], capsys)
    assert rc == 2 and out == "" and len(err.splitlines()) == 1
    assert err.startswith("voxel-carving info: error: ") and "not an MCAP file" in err
    rc, out, err = _info([tmp_path / "missing.mcap"], capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and "cannot open" in err
    p.write_bytes(b"\x89MCAP0\r\n\x01\x05")  # magic, then nothing usable
    rc, out, err = _info([p], capsys)
    assert rc == 2 and len(err.splitlines()) == 1


def test_info_on_a_recorder_that_was_killed(tmp_path, capsys):
    """A bag whose writer never closed it: flushed chunks are there, no footer."""
    p = tmp_path / "killed.mcap"
    w = BagWriter(p, compression="zstd", chunk_size=1 << 20)
    for i in range(5):
        w.write("/note", "std_msgs/msg/String", serialize_message(String(data=str(i))), 10**9 + i * 10**8)
        w.flush()
    w._file.close()  # the process died here: no finish()
    rc, out, _ = _info([p], capsys)
    assert rc == 0 and "/note" in out and "no footer" in out
    info = bag_info(p)
    assert info["messages"] == 5 and info["topics"][0]["rate_hz"] == pytest.approx(10.0)
    assert os.path.getsize(p) == info["size"]


def test_replay_carries_on_past_unknown_types_and_bad_messages(tmp_path):
    """A vendor type, foreign encodings and a garbage message: reported one line each, rest sent."""
    import threading

    from rclpy.node import Node
    from ros_util import RosEnv

    from voxel_carving_ros.ros.replay import replay

    p = tmp_path / "mixed.mcap"
    _write_mixed(p)
    env = RosEnv()
    try:
        got = []
        sub = env.add(Node("sub", context=env.context))
        sub.create_subscription(String, "/chatter", got.append, 10)
        lines, out = [], {}
        th = threading.Thread(target=lambda: out.update(replay(p, fast=True, context=env.context,
                                                               report=lines.append)))
        th.start()
        env.spin_until(lambda: not th.is_alive() and len(got) >= 4, timeout=10)
        th.join()
        assert [m.data for m in got] == ["s0", "s1", "s3", "s4"]  # the garbage one was not sent
        assert out["sent"] == {"/chatter": 4} and out["bad"] == {"/chatter": 1}
        assert set(out["skipped"]) == {"/thing", "/json", "/proto", "/cdr_unknown"}
        assert sum("/chatter" in line and "does not deserialize" in line for line in lines) == 1
        assert all(any(t in line for line in lines) for t in ("/thing", "/json", "/proto"))
    finally:
        env.close()

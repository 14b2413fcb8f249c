"""MCAP bags in the rosbag2 layout (profile `ros2`, `ros2msg` schemas, `cdr` messages).

Container level only: schemas from the installed .msg files, channel metadata (QoS, type hash),
writing with chunking/compression/statistics, and reading that survives damaged files. Messages
go in and out as CDR bytes; rclpy.serialization (in the ROS layer) turns them into messages. So
files we write play with `ros2 bag play -s mcap FILE` and open in Foxglove, and files
`ros2 bag record -s mcap` wrote read back here.
"""
from __future__ import annotations

import io
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

PROFILE = "ros2"
RIG_ATTACHMENT = "rig.yaml"
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
_INF = {"sec": 9223372036, "nsec": 854775807}


class BagError(ValueError):
    """A bag that cannot be read at all, or an impossible request."""


# --- schemas --------------------------------------------------------------------------------------
def share_dirs() -> list[Path]:
    """Where interface packages live: the ament prefixes, then this Python's prefix (pip installs)."""
    import os

    dirs = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return dirs + [Path(sys.prefix) / "share"]


def _msg_file(pkg: str, name: str, ext: str = ".msg") -> Path:
    for d in share_dirs():
        f = d / pkg / "msg" / f"{name}{ext}"
        if f.is_file():
            return f
    raise BagError(f"message type {pkg}/msg/{name}: no {name}{ext} under {', '.join(map(str, share_dirs()))}")


def _split(type_name: str) -> tuple[str, str]:
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f"message type {type_name!r}: expected package/msg/Type")


def _dependencies(text: str, pkg: str) -> list[str]:
    deps = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        base = re.sub(r"<=\d+$", "", re.sub(r"\[[^\]]*\]$", "", line.split()[0]))  # drop [N], [<=N], <=N
        if base in _PRIMITIVES:  # constants (`uint8 RGB8=1`) are always primitive too
            continue
        deps.append(base if "/" in base else f"{pkg}/{base}")
    return deps


def schema_text(type_name: str) -> str:
    """rosbag2's `ros2msg` text: the type's .msg, then each dependency once (depth-first, sorted),
    each after a line of 80 '=' and `MSG: pkg/Type`."""
    pkg, name = _split(type_name)
    root = _msg_file(pkg, name).read_text()
    out, seen = [root], set()

    def visit(text, package):
        for dep in sorted(set(_dependencies(text, package))):
            if dep in seen:
                continue
            seen.add(dep)
            dpkg, dname = _split(dep)
            dtext = _msg_file(dpkg, dname).read_text()
            out.append("\n" + "=" * 80 + f"\nMSG: {dpkg}/{dname}\n" + dtext)
            visit(dtext, dpkg)

    visit(root, pkg)
    return "".join(out)


def type_hash(type_name: str) -> str:
    """The RIHS01 type description hash shipped beside the .msg (empty when not found)."""
    pkg, name = _split(type_name)
    try:
        data = json.loads(_msg_file(pkg, name, ".json").read_text())
    except (BagError, ValueError):
        return ""
    for h in data.get("type_hashes", []):
        if h.get("type_name") == f"{pkg}/msg/{name}":
            return h.get("hash_string", "")
    return ""


def qos_yaml(reliability: str = "reliable", durability: str = "volatile", depth: int = 10,
             history: str = "keep_last") -> str:
    """offered_qos_profiles metadata as rosbag2 (Jazzy) writes it: a YAML list of one profile."""
    return yaml.safe_dump([{
        "history": history, "depth": int(depth), "reliability": reliability, "durability": durability,
        "deadline": dict(_INF), "lifespan": dict(_INF), "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INF), "avoid_ros_namespace_conventions": False,
    }], sort_keys=False)


# --- writing --------------------------------------------------------------------------------------
COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


class BagWriter:
    """Writes CDR messages into a rosbag2-compatible MCAP file (statistics, indexes, summary)."""

    def __init__(self, path, compression: str = "zstd", chunk_size: int = 4 * 1024 * 1024):
        if compression not in COMPRESSION:
            raise BagError(f"--compression: expected none, lz4 or zstd, got {compression!r}")
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=int(chunk_size), compression=COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library="voxel_carving_ros")
        self._schemas: dict = {}
        self._channels: dict = {}
        self._seq: dict = {}
        self.count = 0
        self.closed = False

    def channel(self, topic: str, type_name: str, qos: str | None = None) -> int:
        """Channel id for a topic (registered on first use, with its schema)."""
        key = (topic, type_name)
        if key not in self._channels:
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding="ros2msg", data=schema_text(type_name).encode())
            meta = {"offered_qos_profiles": qos if qos is not None else qos_yaml()}
            h = type_hash(type_name)
            if h:
                meta["topic_type_hash"] = h
            self._channels[key] = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name], metadata=meta)
        return self._channels[key]

    def write(self, topic: str, type_name: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              qos: str | None = None) -> None:
        cid = self.channel(topic, type_name, qos)
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        self._writer.add_message(channel_id=cid, log_time=int(log_time_ns), data=data,
                                 publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                                 sequence=seq)
        self.count += 1

    def attach(self, name: str, data: bytes, time_ns: int = 0, media_type: str = "application/yaml") -> None:
        self._writer.add_attachment(create_time=int(time_ns), log_time=int(time_ns), name=name,
                                    media_type=media_type, data=data)

    def flush(self) -> None:
        """Close the current chunk and push it to disk: what is flushed survives a crash."""
        self._writer.flush()
        self._file.flush()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.finish()
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --- reading --------------------------------------------------------------------------------------
@dataclass
class BagMessage:
    topic: str
    type_name: str
    data: bytes
    log_time: int
    publish_time: int
    channel: Channel = field(repr=False)
    schema: Schema | None = field(repr=False)


@dataclass
class BagContents:
    """What a linear scan found: channels, schemas, attachments, and the problems it skipped."""

    channels: dict = field(default_factory=dict)    # id -> Channel
    schemas: dict = field(default_factory=dict)     # id -> Schema
    attachments: dict = field(default_factory=dict)  # name -> bytes
    statistics: Statistics | None = None
    complete: bool = False                          # the footer was reached
    problems: list = field(default_factory=list)    # one line each


class _Tell(io.RawIOBase):
    """File wrapper that knows its offset, so a problem can be reported where it is."""

    def __init__(self, f):
        self.f, self.pos = f, 0

    def readable(self):
        return True

    def readinto(self, b):
        n = self.f.readinto(b)
        self.pos += n or 0
        return n


def read_bag(path, topics=None, contents: BagContents | None = None):
    """Yield every readable message of `path` in file order; `contents` collects what was skipped.

    A linear scan (no summary needed): a truncated file yields everything before the cut, a chunk
    that fails to decompress or its CRC is skipped whole and reported with its offset, and a message
    on a channel that was never defined is reported by channel id.
    """
    path = Path(path)
    contents = contents if contents is not None else BagContents()
    try:
        f = open(path, "rb")
    except OSError as e:
        raise BagError(f"{path}: cannot open ({e.strerror})") from None
    wanted = None if topics is None else set(topics)
    with f:
        raw = _Tell(f)
        reader = StreamReader(io.BufferedReader(raw, 1 << 16), emit_chunks=True, validate_crcs=False)
        records = reader.records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except (McapError, EOFError, ValueError, OSError, Exception) as e:  # noqa: B014 (any damage)
                what = "the file ends inside a record" if _eof(e) else f"unreadable record ({type(e).__name__}: {e})"
                contents.problems.append(f"{path}: near byte {raw.pos}: {what}; stopped reading there")
                break
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as e:  # noqa: BLE001 (corrupt compression or CRC)
                    contents.problems.append(f"{path}: chunk before byte {raw.pos} "
                                             f"({rec.message_start_time}..{rec.message_end_time} ns) is damaged "
                                             f"({type(e).__name__}); its messages are skipped")
                    continue
                for r in inner:
                    yield from _handle(r, contents, wanted, path)
            else:
                yield from _handle(rec, contents, wanted, path)
            if isinstance(rec, Footer):
                contents.complete = True
                break
    if not contents.complete and not any("stopped reading" in p for p in contents.problems):
        contents.problems.append(f"{path}: no footer: the file was not closed (recorder killed?); read up to the end")


def _eof(e: Exception) -> bool:
    return isinstance(e, EOFError) or "EndOfFile" in type(e).__name__ or "end of" in str(e).lower()


def _handle(rec, contents: BagContents, wanted, path):
    if isinstance(rec, Schema):
        contents.schemas[rec.id] = rec
    elif isinstance(rec, Channel):
        contents.channels[rec.id] = rec
    elif isinstance(rec, Attachment):
        contents.attachments[rec.name] = rec.data
    elif isinstance(rec, Statistics):
        contents.statistics = rec
    elif isinstance(rec, Message):
        ch = contents.channels.get(rec.channel_id)
        if ch is None:
            key = f"unknown channel {rec.channel_id}"
            if key not in contents.problems:
                contents.problems.append(f"{path}: message on {key} (no Channel record before it); skipped")
            return
        if wanted is not None and ch.topic not in wanted:
            return
        schema = contents.schemas.get(ch.schema_id)
        yield BagMessage(ch.topic, schema.name if schema else "", rec.data, rec.log_time, rec.publish_time, ch, schema)
    elif isinstance(rec, (DataEnd, Metadata)):
        pass


def rig_from_bag(path) -> str | None:
    """The rig YAML attachment's text, if the bag has one."""
    contents = BagContents()
    for _ in read_bag(path, topics=[], contents=contents):
        pass
    data = contents.attachments.get(RIG_ATTACHMENT)
    return data.decode() if data is not None else None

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
import mmap
import os
import re
import struct
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
                          MessageIndex, Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.writer import CompressionType, Writer

from .errors import InputError

MIN_RATE_HZ, MAX_RATE_HZ = 1e-3, 1e6  # capture-to-bag stamps: a frame every 1000 s .. every microsecond
PROFILE = "ros2"
RIG_ATTACHMENT = "rig.yaml"
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
_INF = {"sec": 9223372036, "nsec": 854775807}


class BagError(InputError):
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
MAGIC = b"\x89MCAP0\r\n"
_OPNAMES = {int(op): op.name.title().replace("_", "") for op in Opcode}
_RECORD_LIMIT = 4 << 30  # a record claiming more than this is damage, not data (mcap's own default)


@dataclass
class BagMessage:
    topic: str
    type_name: str
    data: bytes
    log_time: int
    publish_time: int
    channel: Channel = field(repr=False)
    schema: Schema | None = field(repr=False)
    offset: int = -1  # byte offset of the record that holds it: its Chunk, or the Message itself
    sequence: int = 0


@dataclass
class BagContents:
    """What a linear scan found: channels, schemas, attachments, and the problems it skipped."""

    channels: dict = field(default_factory=dict)    # id -> Channel
    schemas: dict = field(default_factory=dict)     # id -> Schema
    attachments: dict = field(default_factory=dict)  # name -> bytes
    statistics: Statistics | None = None
    complete: bool = False                          # footer and closing magic reached, nothing skipped on the way
    problems: list = field(default_factory=list)    # one line each, naming the file and a byte offset or topic
    header: Header | None = None                    # profile and library of the writer
    size: int = 0                                   # file size in bytes
    metadata: dict = field(default_factory=dict)    # Metadata records: name -> {key: value}
    attachment_info: list = field(default_factory=list)  # (name, media_type, size, byte offset) in file order
    chunk_count: int = 0                            # Chunk records seen (damaged ones included)
    compression: dict = field(default_factory=dict)  # "zstd"/"lz4"/"none" -> chunks
    message_counts: dict = field(default_factory=dict)  # channel id -> messages read (any topic filter aside)
    summary: bool = False                           # a summary section was found and used
    data_end: bool = False                          # the DataEnd record was reached: every message was seen


class _Short(McapError):
    """A record body that ends before its fields do."""


class _Strict(ReadDataStream):
    """mcap's ReadDataStream returns short reads silently; a record that ends early is damage here."""

    def read(self, length: int) -> bytes:
        data = super().read(length) if length else b""
        if len(data) != length:
            raise _Short(f"record ends {length - len(data)} bytes early")
        return data


_CLASSES = {Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
            Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex, Opcode.CHUNK_INDEX: ChunkIndex,
            Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.STATISTICS: Statistics,
            Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex, Opcode.SUMMARY_OFFSET: SummaryOffset,
            Opcode.DATA_END: DataEnd}
_SKIP = (Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET)
_SKIP_INDEX = _SKIP + (Opcode.MESSAGE_INDEX,)  # message indexes matter only after a damaged chunk
_MESSAGE = struct.Struct("<HIQQ")


def _record(opcode: int, buf, start: int = 0, end: int | None = None, skip=()):
    """Parse the record body buf[start:end] (mcap's record classes over a strict stream; messages by
    hand, they are most of a file); None for opcodes in `skip` and unknown ones."""
    end = len(buf) if end is None else end
    if opcode == Opcode.MESSAGE:
        if end - start < 22:
            raise _Short(f"a message record needs 22 bytes, it has {end - start}")
        cid, seq, log_time, pub_time = _MESSAGE.unpack_from(buf, start)
        return Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=pub_time,
                       data=bytes(buf[start + 22:end]))
    cls = _CLASSES.get(opcode)
    if cls is None or opcode in skip:
        return None
    return cls.read(_Strict(io.BytesIO(buf[start:end])))


def _decompress(chunk: Chunk, zstd_cache: dict) -> bytes:
    if chunk.compression == "":
        return chunk.data
    if chunk.compression == "zstd":
        if chunk.uncompressed_size > _RECORD_LIMIT:
            raise McapError(f"claims {chunk.uncompressed_size} bytes uncompressed")
        if "d" not in zstd_cache:
            import zstandard

            zstd_cache["d"] = zstandard.ZstdDecompressor()
        return zstd_cache["d"].decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    raise UnsupportedCompressionError(chunk.compression)


def _a(name: str) -> str:
    return f"{'an' if name[:1] in 'AEIOU' else 'a'} {name}"


def _why(e: Exception) -> str:
    text = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return f"{type(e).__name__}: {text[:120]}" if text else type(e).__name__


def resolve_bag(path) -> Path:
    """A .mcap file, or a rosbag2 directory (metadata.yaml beside one .mcap) as `ros2 bag record` leaves it."""
    path = Path(path)
    if path.is_dir():
        inside = sorted(path.glob("*.mcap"))
        if len(inside) == 1:
            return inside[0]
        if not inside:
            raise BagError(f"{path}: is a directory with no .mcap file in it")
        raise BagError(f"{path}: holds {len(inside)} .mcap files (a split bag): give them one at a time "
                       f"({', '.join(p.name for p in inside)})")
    return path


def read_bag(path, topics=None, contents: BagContents | None = None):
    """Yield every readable message of `path` in file order; `contents` collects what was skipped.

    A linear scan of the records, framed by their own lengths, that never raises for damage: a
    truncated file yields every message before the cut; a chunk that fails to decompress, its size
    or its CRC is skipped whole (reported with its byte offset and, from the message indexes after
    it, how many messages of which topics were lost); a record whose length is damaged is skipped
    to the next chunk (found by the summary's chunk index, else by searching); messages on a
    channel that no record defines are counted and reported. Channels and schemas come from the
    summary too, when the file has an intact one, so a damaged first chunk does not orphan the
    channels it defined. Each problem is one line in `contents.problems`.

    Raises BagError only when the file cannot be opened or is not an MCAP file at all.
    """
    path = resolve_bag(path)
    contents = contents if contents is not None else BagContents()
    try:
        f = open(path, "rb")
    except OSError as e:
        raise BagError(f"{path}: cannot open ({e.strerror})") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        contents.size = size
        head = f.read(len(MAGIC))
        if head != MAGIC[:len(head)]:
            raise BagError(f"{path}: not an MCAP file (it starts with {head[:8]!r}, not the MCAP magic)")
        if len(head) < len(MAGIC):
            contents.problems.append(f"{path}: only {size} bytes: the file ends inside the MCAP magic; "
                                     "no records to read")
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            yield from _Scan(path, mm, size, contents, None if topics is None else set(topics)).run()


class _Scan:
    def __init__(self, path, mm, size, contents: BagContents, wanted):
        self.path, self.mm, self.size, self.c, self.wanted = path, mm, size, contents, wanted
        self.chunk_offsets: list = []   # from the summary's chunk index, for resynchronising
        self.unknown: dict = {}         # channel id -> messages with no Channel record
        self.no_schema: set = set()     # channel ids reported for a missing schema
        self.lost = None                # [problem index, line, {channel id: n}] of the last damaged chunk
        self.unknown_ops: dict = {}
        self.damaged = False
        self.zstd: dict = {}

    def problem(self, offset, text):
        self.c.problems.append(f"{self.path}: at byte {offset}: {text}" if offset is not None
                               else f"{self.path}: {text}")

    # the summary section, located from the footer: channels, schemas and chunk offsets
    def read_summary(self):
        mm, size = self.mm, self.size
        fpos = size - len(MAGIC) - 29  # the footer is 1 + 8 + 20 bytes
        if fpos < len(MAGIC) or mm[size - len(MAGIC):] != MAGIC:
            return
        op, length = struct.unpack_from("<BQ", mm, fpos)
        if op != Opcode.FOOTER or length != 20:
            return
        start, _offsets, crc = struct.unpack_from("<QQI", mm, fpos + 9)
        if start == 0:
            return
        if not len(MAGIC) <= start <= fpos:
            self.problem(fpos, f"the footer points at a summary at byte {start}, outside the file; not used")
            return
        if crc and zlib.crc32(mm[start:fpos + 25]) != crc:
            self.problem(start, "the summary section fails its CRC check; not used (reading without it)")
            return
        pos, found = start, {}
        try:
            while pos < fpos:
                op, length = struct.unpack_from("<BQ", mm, pos)
                if pos + 9 + length > fpos:
                    raise _Short("a summary record runs past the footer")
                found.setdefault(op, []).append(_record(op, mm, pos + 9, pos + 9 + length))
                pos += 9 + length
        except Exception as e:  # noqa: BLE001 (any damage: keep what the data section says)
            self.problem(pos, f"the summary section is malformed ({_why(e)}); not used")
            return
        self.c.summary = True
        for s in found.get(Opcode.SCHEMA, []):
            self.c.schemas[s.id] = s
        for ch in found.get(Opcode.CHANNEL, []):
            self.c.channels[ch.id] = ch
        for st in found.get(Opcode.STATISTICS, []):
            self.c.statistics = st
        self.chunk_offsets = sorted(ci.chunk_start_offset for ci in found.get(Opcode.CHUNK_INDEX, []))

    def resync(self, after: int):
        """Offset of the next chunk after a damaged record: from the chunk index, else the first place
        that parses as a Chunk header whose two length fields agree (None when there is none)."""
        if self.chunk_offsets:
            nxt = [o for o in self.chunk_offsets if o > after]
            return nxt[0] if nxt else None
        mm, size, pos = self.mm, self.size, after
        while True:
            pos = mm.find(b"\x06", pos + 1)
            if pos < 0 or pos + 9 + 40 > size:
                return None
            length = struct.unpack_from("<Q", mm, pos + 1)[0]
            if pos + 9 + length > size or length < 40:
                continue
            clen = struct.unpack_from("<I", mm, pos + 9 + 28)[0]
            if clen > 8 or pos + 9 + 32 + clen + 8 > size:
                continue
            comp = bytes(mm[pos + 41:pos + 41 + clen])
            dlen = struct.unpack_from("<Q", mm, pos + 41 + clen)[0]
            if comp in (b"", b"zstd", b"lz4") and 32 + clen + 8 + dlen == length:
                return pos

    def run(self):
        c, mm, size = self.c, self.mm, self.size
        self.read_summary()
        pos = len(MAGIC)
        while True:
            if pos >= size:
                self.end_without_footer(pos)
                break
            if size - pos < 9:
                self.cut(pos, f"inside a record header ({size - pos} of 9 bytes)")
                break
            op, length = struct.unpack_from("<BQ", mm, pos)
            end = pos + 9 + length
            if op == 0 or length > _RECORD_LIMIT or end > size:
                nxt = self.resync(pos)
                what = _OPNAMES.get(op, f"opcode 0x{op:02x}")
                if nxt is None:
                    if op in _OPNAMES and length <= _RECORD_LIMIT:
                        self.cut(pos, f"inside {_a(what)} record ({size - pos - 9} of {length} bytes there)")
                    else:
                        self.problem(pos, f"damaged record header ({what}, length {length}); "
                                          "nothing readable after it")
                    self.damaged = True
                    break
                self.problem(pos, f"damaged record header ({what}, length {length}); skipped {nxt - pos} "
                                  f"bytes to the next chunk at byte {nxt}")
                self.damaged = True
                pos = nxt
                continue
            if op != Opcode.MESSAGE_INDEX:
                self.close_lost()
            try:
                rec = _record(op, mm, pos + 9, end, _SKIP_INDEX if self.lost is None else _SKIP)
            except Exception as e:  # noqa: BLE001 (a malformed record: its length still frames the next)
                self.problem(pos, f"malformed {_OPNAMES.get(op, hex(op))} record ({_why(e)}); skipped")
                self.damaged = True
                pos = end
                continue
            if rec is None and op not in _OPNAMES:
                self.unknown_ops[op] = self.unknown_ops.get(op, 0) + 1
            elif isinstance(rec, Footer):
                self.footer(pos, end)
                break
            elif isinstance(rec, Chunk):
                yield from self.chunk(pos, rec)
            elif isinstance(rec, Attachment):
                self.attachment(pos, rec, mm[pos + 9:end])
            else:
                yield from self.handle(rec, pos)
            pos = end
        self.close_lost()
        for cid, n in sorted(self.unknown.items()):
            self.problem(None, f"{n} message(s) on channel id {cid}, which no readable Channel record defines "
                               "(it was in a damaged part?); skipped")
        for op, n in sorted(self.unknown_ops.items()):
            if op < 0x80:  # 0x80.. are private records, skipping them is normal
                self.problem(None, f"{n} record(s) with unknown opcode 0x{op:02x}; skipped")
        if self.damaged or c.problems:
            c.complete = False

    def cut(self, pos, where):
        if self.c.data_end:
            self.problem(pos, f"the file ends {where}, in the summary section: every message was read, "
                              "only the index is missing")
        else:
            self.problem(pos, f"the file ends {where}; stopped there" + self.lost_hint())

    def end_without_footer(self, pos):
        if self.c.data_end:
            self.problem(pos, "the file ends after the data section without its summary and footer: every "
                              "message was read, only the index is missing")
        else:
            self.problem(pos, "no footer: the file was not closed (recorder killed?); read up to the end"
                         + self.lost_hint())

    def lost_hint(self):
        st = self.c.statistics
        if st is None or self.c.data_end:
            return ""
        read = sum(self.c.message_counts.values())
        return f" ({read} of the {st.message_count} messages the summary lists were read)" if st.message_count else ""

    def footer(self, pos, end):
        tail = self.mm[end:end + len(MAGIC)]
        if tail != MAGIC:
            self.problem(end, f"the file ends inside the closing magic ({len(tail)} of 8 bytes); "
                              "every record was read")
            return
        self.c.complete = not self.damaged
        if self.size > end + len(MAGIC):
            self.problem(end + len(MAGIC), f"{self.size - end - len(MAGIC)} bytes after the closing magic; ignored")

    def chunk(self, pos, rec: Chunk):
        c = self.c
        c.chunk_count += 1
        comp = rec.compression or "none"
        c.compression[comp] = c.compression.get(comp, 0) + 1
        where = f"chunk ({comp}, log time {rec.message_start_time}..{rec.message_end_time} ns)"
        try:
            data = _decompress(rec, self.zstd)
            if len(data) != rec.uncompressed_size:
                raise McapError(f"{len(data)} bytes uncompressed, its header says {rec.uncompressed_size}")
            if rec.uncompressed_crc and zlib.crc32(data) != rec.uncompressed_crc:
                raise McapError("fails its CRC check")
        except UnsupportedCompressionError:
            self.chunk_lost(pos, f"{where} uses compression {rec.compression!r}, which is not supported here; "
                                 "its messages are skipped")
            return
        except Exception as e:  # noqa: BLE001 (corrupt compressed data)
            reason = str(e) if isinstance(e, McapError) else f"cannot be decompressed: {_why(e)}"
            self.chunk_lost(pos, f"{where} is damaged ({reason}); its messages are skipped")
            return
        inner, n = 0, len(data)
        while inner < n:
            try:
                if n - inner < 9:
                    raise _Short(f"{n - inner} stray bytes at its end")
                op, length = struct.unpack_from("<BQ", data, inner)
                if inner + 9 + length > n:
                    raise _Short(f"a record at offset {inner} runs past its end")
                r = _record(op, data, inner + 9, inner + 9 + length)
            except Exception as e:  # noqa: BLE001 (only possible without a CRC)
                self.problem(pos, f"{where}: malformed content ({_why(e)}); the rest of the chunk is skipped")
                self.damaged = True
                return
            if isinstance(r, (Schema, Channel, Message)):
                yield from self.handle(r, pos)
            inner += 9 + length

    def chunk_lost(self, pos, line):
        self.damaged = True
        self.problem(pos, line)
        self.lost = [len(self.c.problems) - 1, self.c.problems[-1], {}]

    def close_lost(self):
        """Complete the damaged chunk's line with the message counts its message indexes list."""
        if self.lost is None:
            return
        idx, line, counts = self.lost
        self.lost = None
        if counts:
            names = []
            for cid, k in sorted(counts.items()):
                ch = self.c.channels.get(cid)
                names.append(f"{ch.topic if ch else f'channel {cid}'}: {k}")
            total = sum(counts.values())
            self.c.problems[idx] = f"{line} ({total} message{'s' if total != 1 else ''}: {', '.join(names)})"

    def handle(self, rec, pos):
        c = self.c
        if isinstance(rec, Message):
            c.message_counts[rec.channel_id] = c.message_counts.get(rec.channel_id, 0) + 1
            ch = c.channels.get(rec.channel_id)
            if ch is None:
                self.unknown[rec.channel_id] = self.unknown.get(rec.channel_id, 0) + 1
                return
            if self.wanted is not None and ch.topic not in self.wanted:
                return
            schema = c.schemas.get(ch.schema_id) if ch.schema_id else None
            if ch.schema_id and schema is None and ch.id not in self.no_schema:
                self.no_schema.add(ch.id)
                self.problem(pos, f"topic {ch.topic}: its schema (id {ch.schema_id}) is in no readable record; "
                                  "its messages have no type name")
            yield BagMessage(ch.topic, schema.name if schema else "", rec.data, rec.log_time, rec.publish_time,
                             ch, schema, pos, rec.sequence)
        elif isinstance(rec, Schema):
            if rec.id:
                c.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            c.channels[rec.id] = rec
        elif isinstance(rec, Header):
            c.header = rec
        elif isinstance(rec, Metadata):
            c.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Statistics):
            c.statistics = rec
        elif isinstance(rec, MessageIndex):
            if self.lost is not None:
                counts = self.lost[2]
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + len(rec.records)
        elif isinstance(rec, DataEnd):
            c.data_end = True

    def attachment(self, pos, rec: Attachment, body: bytes):
        stored = struct.unpack_from("<I", body, len(body) - 4)[0]
        if stored and zlib.crc32(body[:-4]) != stored:
            self.problem(pos, f"attachment {rec.name!r} fails its CRC check; skipped")
            self.damaged = True
            return
        self.c.attachments[rec.name] = rec.data
        self.c.attachment_info.append((rec.name, rec.media_type, len(rec.data), pos))


def rig_from_bag(path) -> str | None:
    """The rig YAML attachment's text, if the bag has one."""
    contents = BagContents()
    for _ in read_bag(path, topics=[], contents=contents):
        pass
    data = contents.attachments.get(RIG_ATTACHMENT)
    return data.decode() if data is not None else None

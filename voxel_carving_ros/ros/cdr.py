"""Zero-copy reads of serialized (CDR) images: what the camera callbacks take instead of messages.

A subscription with raw=True hands its callback the serialized bytes, so the executor thread does no
deserialisation at all: the callback reads the stamp (8 bytes) and queues the buffer. The worker
parses the rest here, and the pixel data stays a view into the buffer (sensor_msgs/Image of 640x480
rgb8 is 921,600 bytes; rclpy's deserialisation copies it into a Python object, under the GIL).

Layout (OMG CDR, XCDR1 as rmw_fastrtps writes it): a 4-byte encapsulation header (byte 1: 1 = little
endian, 0 = big), then the fields in order, each primitive aligned to its size counted from the end
of that header; a string is a uint32 length (with its NUL) and the bytes; a uint8[] a uint32 count
and the bytes.
"""
from __future__ import annotations

import struct

from .convert import ConversionError

_LE, _BE = struct.Struct("<I"), struct.Struct(">I")


class _Reader:
    def __init__(self, buf, what: str):
        self.buf, self.what = memoryview(buf), what
        if len(self.buf) < 4 or self.buf[0] != 0 or self.buf[1] not in (0, 1):
            raise ConversionError(f"{what}: not a CDR message (encapsulation header "
                                  f"{bytes(self.buf[:4]).hex() or 'missing'}, expected 0001 or 0000)")
        self.u32 = _LE if self.buf[1] == 1 else _BE
        self.pos = 4

    def _need(self, n: int) -> None:
        if self.pos + n > len(self.buf):
            raise ConversionError(f"{self.what}: message truncated at byte {self.pos} of {len(self.buf)} "
                                  f"(needs {n} more)")

    def uint32(self) -> int:
        self.pos += -(self.pos - 4) % 4
        self._need(4)
        v = self.u32.unpack_from(self.buf, self.pos)[0]
        self.pos += 4
        return v

    def uint8(self) -> int:
        self._need(1)
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def string(self) -> str:
        n = self.uint32()
        self._need(n)
        s = bytes(self.buf[self.pos:self.pos + max(n - 1, 0)]).decode("utf-8", "replace")
        self.pos += n
        return s

    def octets(self) -> memoryview:
        n = self.uint32()
        self._need(n)
        v = self.buf[self.pos:self.pos + n]
        self.pos += n
        return v


def stamp_ns(buf) -> int:
    """header.stamp of a serialized message that starts with a std_msgs/Header, in nanoseconds."""
    if len(buf) < 12:
        return -1
    fmt = "<iI" if buf[1] == 1 else ">iI"
    sec, nsec = struct.unpack_from(fmt, buf, 4)
    return sec * 1_000_000_000 + nsec


class RawImage:
    """sensor_msgs/Image fields of a serialized message; `data` is a view into the buffer."""

    __slots__ = ("stamp_ns", "frame_id", "height", "width", "encoding", "is_bigendian", "step", "data")

    def __init__(self, buf, what: str):
        r = _Reader(buf, what)
        sec, nsec = r.uint32(), r.uint32()
        self.stamp_ns = struct.unpack("i", struct.pack("I", sec))[0] * 1_000_000_000 + nsec
        self.frame_id = r.string()
        self.height, self.width = r.uint32(), r.uint32()
        self.encoding = r.string()
        self.is_bigendian = r.uint8()
        self.step = r.uint32()
        self.data = r.octets()


class RawCompressedImage:
    """sensor_msgs/CompressedImage fields of a serialized message; `data` is a view into the buffer."""

    __slots__ = ("stamp_ns", "frame_id", "format", "data")

    def __init__(self, buf, what: str):
        r = _Reader(buf, what)
        sec, nsec = r.uint32(), r.uint32()
        self.stamp_ns = struct.unpack("i", struct.pack("I", sec))[0] * 1_000_000_000 + nsec
        self.frame_id = r.string()
        self.format = r.string()
        self.data = r.octets()

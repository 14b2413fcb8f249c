"""Conversions between ROS 2 messages and the numpy arrays of the core library.

cv_bridge and sensor_msgs_py are not on pip, so this module holds the small pieces we need, with
their conventions: images (sensor_msgs/Image, CompressedImage), CameraInfo, PointCloud2, and
visualization_msgs/MarkerArray written straight to CDR bytes (rclpy's ``Publisher.publish`` accepts
bytes). Core images are RGB uint8 (H, W, 3); masks are mono uint8 (H, W).

Speed rules (see shared notes): read message buffers with ``np.frombuffer`` (zero-copy), and assign
``msg.data`` from ``bytes`` only: assigning a numpy array is about 1000x slower.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import cv2
import numpy as np
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import Header

from ..calibration import CalibrationError, Intrinsics, camera_info_intrinsics as intrinsics_from_camera_info
from ..errors import InputError


class ConversionError(InputError):
    """A message that cannot be converted; the text starts with the topic or camera name."""


# --- sensor_msgs/Image ------------------------------------------------------------------------

# encoding -> (channels, bytes per channel)
_ENCODINGS = {
    "rgb8": (3, 1), "bgr8": (3, 1), "rgba8": (4, 1), "bgra8": (4, 1),
    "mono8": (1, 1), "8UC1": (1, 1), "8UC3": (3, 1), "mono16": (1, 2),
    "bayer_rggb8": (1, 1), "bayer_bggr8": (1, 1), "bayer_gbrg8": (1, 1), "bayer_grbg8": (1, 1),
}
# ROS bayer_<pattern>8 names the top-left 2x2 cell; OpenCV's new-style names agree
# (COLOR_BayerRGGB2RGB == COLOR_BayerBG2RGB), verified against a synthetic mosaic in the tests.
_BAYER_TO_RGB = {
    "bayer_rggb8": cv2.COLOR_BayerRGGB2RGB, "bayer_bggr8": cv2.COLOR_BayerBGGR2RGB,
    "bayer_gbrg8": cv2.COLOR_BayerGBRG2RGB, "bayer_grbg8": cv2.COLOR_BayerGRBG2RGB,
}
SUPPORTED_ENCODINGS = tuple(_ENCODINGS)


def _pixels(msg, what: str) -> np.ndarray:
    """Validated (H, W, C) view of msg.data (uint8, or native uint16 for mono16), step cropped."""
    enc = msg.encoding
    if enc not in _ENCODINGS:
        raise ConversionError(
            f"{what}: unsupported encoding '{enc}', expected one of "
            + ", ".join(SUPPORTED_ENCODINGS)
        )
    ch, nb = _ENCODINGS[enc]
    w, h, step = int(msg.width), int(msg.height), int(msg.step)
    if w <= 0 or h <= 0:
        raise ConversionError(f"{what}: image is {w}x{h}, expected width and height > 0")
    if step < w * ch * nb:
        raise ConversionError(
            f"{what}: step {step} is less than width {w} x {ch * nb} bytes per pixel ({enc})"
        )
    n = len(msg.data)
    if n != step * h:
        raise ConversionError(
            f"{what}: data has {n} bytes, expected step {step} x height {h} = {step * h}"
        )
    rows = np.frombuffer(msg.data, dtype=np.uint8).reshape(h, step)[:, : w * ch * nb]
    if nb == 2:
        rows = rows.view(">u2" if msg.is_bigendian else "<u2")
    return rows.reshape(h, w, ch)


def _mono16_to_8(px: np.ndarray) -> np.ndarray:
    """Top byte of 16-bit pixels (as cv_bridge's mono16 -> mono8 scaling)."""
    return (px >> 8).astype(np.uint8)


def image_to_rgb(msg, what: str) -> np.ndarray:
    """sensor_msgs/Image -> RGB uint8 (H, W, 3); rgb8 without padding is a (read-only) view."""
    px = _pixels(msg, what)
    enc = msg.encoding
    if enc == "rgb8":
        return px
    if enc in ("bgr8", "8UC3"):  # 8UC3 is treated as bgr8, like cv_bridge
        return cv2.cvtColor(px, cv2.COLOR_BGR2RGB)
    if enc == "rgba8":
        return cv2.cvtColor(px, cv2.COLOR_RGBA2RGB)
    if enc == "bgra8":
        return cv2.cvtColor(px, cv2.COLOR_BGRA2RGB)
    if enc in _BAYER_TO_RGB:
        return cv2.cvtColor(np.ascontiguousarray(px[..., 0]), _BAYER_TO_RGB[enc])
    grey = _mono16_to_8(px[..., 0]) if enc == "mono16" else px[..., 0]
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)


def image_to_mono(msg, what: str) -> np.ndarray:
    """sensor_msgs/Image -> mono uint8 (H, W) for masks; colour is converted to grey."""
    enc = msg.encoding
    if enc in ("mono8", "8UC1"):
        return _pixels(msg, what)[..., 0]
    if enc == "mono16":
        return _mono16_to_8(_pixels(msg, what)[..., 0])
    return cv2.cvtColor(image_to_rgb(msg, what), cv2.COLOR_RGB2GRAY)


# --- sensor_msgs/CompressedImage --------------------------------------------------------------


def _decode(msg, what: str) -> tuple[np.ndarray, bool]:
    """imdecode msg.data unchanged; returns the array and whether its channels are RGB order."""
    fmt = msg.format
    if "compressedDepth" in fmt:
        raise ConversionError(f"{what}: format '{fmt}' (compressedDepth) is not supported")
    buf = np.frombuffer(msg.data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None or img.size == 0:
        raise ConversionError(
            f"{what}: cannot decode {buf.size} bytes of compressed image with format '{fmt}'"
            " (expected jpeg or png data)"
        )
    if img.dtype == np.uint16:
        img = _mono16_to_8(img)
    elif img.dtype != np.uint8:
        raise ConversionError(
            f"{what}: decoded {img.dtype} image (format '{fmt}'), expected 8 or 16 bit"
        )
    # image_transport: "ORIG; CODEC compressed PIXFMT"; PIXFMT rgb* means the data was encoded
    # from RGB memory, so imdecode's "BGR" array is really RGB. Default (bgr8 or none) is BGR.
    return img, "compressed rgb" in fmt


def compressed_to_rgb(msg, what: str) -> np.ndarray:
    """sensor_msgs/CompressedImage (jpeg, png, ...) -> RGB uint8 (H, W, 3)."""
    img, is_rgb = _decode(msg, what)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_RGBA2RGB if is_rgb else cv2.COLOR_BGRA2RGB)
    return img if is_rgb else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def compressed_to_mono(msg, what: str) -> np.ndarray:
    """sensor_msgs/CompressedImage -> mono uint8 (H, W) for masks; colour converted to grey."""
    img, is_rgb = _decode(msg, what)
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_RGBA2GRAY if is_rgb else cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY if is_rgb else cv2.COLOR_BGR2GRAY)


# --- building image messages ------------------------------------------------------------------


def _as_uint8_image(arr: np.ndarray) -> np.ndarray:
    """Check an (H, W) or (H, W, 3) uint8 array."""
    arr = np.asarray(arr)
    if arr.dtype != np.uint8 or not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise ValueError(f"expected uint8 (H, W) or (H, W, 3) array, got {arr.dtype} {arr.shape}")
    return arr


def _convert_for(arr: np.ndarray, encoding: str) -> np.ndarray:
    """RGB or mono uint8 array -> the pixel layout of rgb8, bgr8, rgba8, bgra8 or mono8."""
    mono = arr.ndim == 2
    if encoding in ("rgba8", "bgra8"):  # opaque alpha
        rgb = cv2.cvtColor(arr, cv2.COLOR_GRAY2RGB) if mono else arr
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2RGBA if encoding == "rgba8" else cv2.COLOR_RGB2BGRA)
    if encoding == "rgb8":
        return cv2.cvtColor(arr, cv2.COLOR_GRAY2RGB) if mono else arr
    if encoding == "bgr8":
        return cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR if mono else cv2.COLOR_RGB2BGR)
    if encoding == "mono8":
        return arr if mono else cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY)
    raise InputError(f"encoding '{encoding}' not supported here, expected rgb8, bgr8, rgba8, bgra8 or mono8")


def rgb_to_image_msg(rgb: np.ndarray, header: Header | None = None,
                     encoding: str = "rgb8") -> Image:
    """RGB (H, W, 3) or mono (H, W) uint8 -> sensor_msgs/Image in rgb8, bgr8, rgba8, bgra8 or mono8."""
    px = _convert_for(_as_uint8_image(rgb), encoding)
    h, w = px.shape[:2]
    ch = 1 if px.ndim == 2 else px.shape[2]
    msg = Image(header=header or Header(), height=h, width=w, encoding=encoding,
                is_bigendian=0, step=w * ch)
    msg.data = np.ascontiguousarray(px).tobytes()  # bytes, never numpy (slow path)
    return msg


def mono_to_image_msg(mono: np.ndarray, header: Header | None = None) -> Image:
    """Mono (H, W) uint8 mask -> sensor_msgs/Image mono8."""
    return rgb_to_image_msg(mono, header, "mono8")


def rgb_to_compressed_msg(rgb: np.ndarray, header: Header | None = None, fmt: str = "jpeg",
                          quality: int = 90) -> CompressedImage:
    """RGB or mono uint8 -> CompressedImage with an image_transport style format string."""
    arr = _as_uint8_image(rgb)
    if fmt not in ("jpeg", "png"):
        raise InputError(f"compressed format '{fmt}' not supported, expected jpeg or png")
    mono = arr.ndim == 2
    px = arr if mono else cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    if fmt == "jpeg":
        ext, params = ".jpg", [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    else:
        ext, params = ".png", []
    ok, buf = cv2.imencode(ext, px, params)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {arr.shape} image as {fmt}")
    pix = "mono8" if mono else "bgr8"
    orig = "mono8" if mono else "rgb8"
    msg = CompressedImage(header=header or Header(), format=f"{orig}; {fmt} compressed {pix}")
    msg.data = buf.tobytes()
    return msg


# --- sensor_msgs/CameraInfo -------------------------------------------------------------------


def camera_info_intrinsics(msg, what: str) -> Intrinsics:
    """CameraInfo -> the intrinsics of the images it describes, as image_geometry reads it: binning and
    ROI adjust K (and P) and the size; R and P are kept; plumb_bob, rational_polynomial, equidistant."""
    roi = msg.roi
    try:
        return intrinsics_from_camera_info(
            what, width=msg.width, height=msg.height, K=msg.k, D=msg.d, distortion_model=msg.distortion_model,
            R=msg.r, P=msg.p, binning_x=msg.binning_x, binning_y=msg.binning_y,
            roi=(roi.x_offset, roi.y_offset, roi.width, roi.height))
    except CalibrationError as e:
        raise ConversionError(str(e)) from None


def camera_info_msg(camera, header: Header | None = None) -> CameraInfo:
    """Camera -> CameraInfo: K, D (plumb_bob; rational_polynomial for 8; equidistant for a fisheye), and
    the camera's kept R and P (default R = I, P = K [I | 0]); no binning or ROI (the image as sent)."""
    D = np.asarray(camera.D, dtype=np.float64).reshape(-1)
    fisheye = getattr(camera, "distortion_model", "plumb_bob") == "equidistant"
    if fisheye:
        D = np.zeros(4) if D.size == 0 else D
        if D.size != 4:
            raise InputError(f"{camera.name}: equidistant with {D.size} distortion coefficients, expected 4")
    elif D.size == 0:
        D = np.zeros(5)
    elif D.size == 4:
        D = np.append(D, 0.0)  # OpenCV k1 k2 p1 p2 -> plumb_bob with k3 = 0
    if not fisheye and D.size not in (5, 8):
        raise InputError(f"{camera.name}: {D.size} distortion coefficients, expected 0, 4, 5 or 8")
    K = np.asarray(camera.K, dtype=np.float64).reshape(3, 3)
    R = getattr(camera, "rectification", None)
    P = getattr(camera, "rectified_projection", None)
    msg = CameraInfo(header=header or Header(), width=int(camera.width), height=int(camera.height))
    msg.distortion_model = "equidistant" if fisheye else "plumb_bob" if D.size == 5 else "rational_polynomial"
    msg.d = D.tolist()
    msg.k = K.ravel().tolist()
    msg.r = (np.eye(3) if R is None else np.asarray(R, dtype=np.float64)).ravel().tolist()
    msg.p = (np.hstack([K, np.zeros((3, 1))]) if P is None else np.asarray(P, dtype=np.float64)).ravel().tolist()
    return msg


# --- sensor_msgs/PointCloud2 ------------------------------------------------------------------

_CLOUD_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
_PF_TYPES = {PointField.FLOAT32: "f4", PointField.FLOAT64: "f8", PointField.UINT32: "u4",
             PointField.INT32: "i4"}


def pointcloud2_msg(xyz: np.ndarray, rgb: np.ndarray, header: Header | None = None) -> PointCloud2:
    """(N, 3) points and (N, 3) uint8 colours -> PointCloud2 x, y, z, rgb (FLOAT32, 0x00RRGGBB)."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.shape != xyz.shape:
        raise ValueError(f"rgb must be uint8 {xyz.shape}, got {rgb.dtype} {rgb.shape}")
    n = xyz.shape[0]
    cloud = np.empty(n, dtype=_CLOUD_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    c = rgb.astype(np.uint32)
    cloud["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]  # top byte 0: never a NaN pattern
    fields = [PointField(name=nm, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, nm in enumerate(("x", "y", "z", "rgb"))]
    msg = PointCloud2(header=header or Header(), height=1, width=n, fields=fields,
                      is_bigendian=False, point_step=16, row_step=16 * n,
                      is_dense=bool(np.isfinite(xyz).all()))
    msg.data = cloud.tobytes()
    return msg


def _cloud_rows(msg) -> np.ndarray:
    """Validated (N, point_step) uint8 view of a PointCloud2's points (row padding dropped)."""
    w, h, ps, rs = int(msg.width), int(msg.height), int(msg.point_step), int(msg.row_step)
    if rs < w * ps:
        raise ConversionError(f"PointCloud2: row_step {rs} < width {w} x point_step {ps}")
    if len(msg.data) < rs * h:
        raise ConversionError(
            f"PointCloud2: data has {len(msg.data)} bytes, expected row_step {rs} x height {h}"
        )
    buf = np.frombuffer(msg.data, dtype=np.uint8, count=rs * h).reshape(h, rs)[:, : w * ps]
    return buf.reshape(h * w, ps)


def _check_inside(rows: np.ndarray, f, size: int) -> None:
    """Refuse a field that does not fit inside point_step."""
    if f.offset + size > rows.shape[1]:
        raise ConversionError(
            f"PointCloud2: field '{f.name}' at offset {f.offset} + {size} bytes overruns"
            f" point_step {rows.shape[1]}"
        )


def _field_view(rows: np.ndarray, f, order: str) -> np.ndarray:
    """Zero-copy (N,) view of one scalar field of the point rows."""
    if f.datatype not in _PF_TYPES:
        raise ConversionError(
            f"PointCloud2: field '{f.name}' has unsupported datatype {f.datatype}"
        )
    kind = _PF_TYPES[f.datatype]
    size = int(kind[1])
    _check_inside(rows, f, size)
    return rows[:, f.offset: f.offset + size].view(order + kind)[:, 0]


def read_pointcloud2(msg) -> tuple[np.ndarray, np.ndarray | None]:
    """PointCloud2 -> (xyz float32 (N, 3), rgb uint8 (N, 3) or None), by field name and offset.

    xyz is a zero-copy strided view of msg.data for the common float32 x, y, z layout.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [k for k in "xyz" if k not in fields]
    if missing:
        raise ConversionError(f"PointCloud2: no field {', '.join(missing)}, expected x, y, z")
    rows = _cloud_rows(msg)
    order = ">" if msg.is_bigendian else "<"
    fx, fy, fz = fields["x"], fields["y"], fields["z"]
    if (fx.datatype == fy.datatype == fz.datatype == PointField.FLOAT32 and order == "<"
            and fy.offset == fx.offset + 4 and fz.offset == fx.offset + 8):
        _check_inside(rows, fx, 12)
        xyz = rows[:, fx.offset: fx.offset + 12].view("<f4")  # (N, 3) strided view, no copy
    else:
        xyz = np.stack([_field_view(rows, fields[k], order) for k in "xyz"], axis=1)
        xyz = xyz.astype(np.float32)
    col = fields.get("rgb") or fields.get("rgba")
    if col is None:
        return xyz, None
    _check_inside(rows, col, 4)
    # 0x(AA)RRGGBB packed in 4 bytes: little-endian memory B G R A, big-endian A R G B
    o = col.offset
    idx = [o + 2, o + 1, o] if order == "<" else [o + 1, o + 2, o + 3]
    return xyz, rows[:, idx]


# --- visualization_msgs/MarkerArray as CDR bytes ----------------------------------------------

ARROW, CUBE, SPHERE, CYLINDER, LINE_STRIP, LINE_LIST, CUBE_LIST, SPHERE_LIST, POINTS = range(9)
TEXT_VIEW_FACING, MESH_RESOURCE, TRIANGLE_LIST, ARROW_STRIP = 9, 10, 11, 12
ADD, DELETE, DELETEALL = 0, 2, 3


@dataclass
class MarkerSpec:
    """Every field of a Jazzy visualization_msgs/Marker, with arrays as numpy (msg defaults)."""

    frame_id: str = ""
    stamp_sec: int = 0
    stamp_nanosec: int = 0
    ns: str = ""
    id: int = 0
    type: int = 0
    action: int = ADD
    position: tuple = (0.0, 0.0, 0.0)
    orientation: tuple = (0.0, 0.0, 0.0, 1.0)  # x, y, z, w
    scale: tuple = (0.0, 0.0, 0.0)
    color: tuple = (0.0, 0.0, 0.0, 0.0)  # r, g, b, a in 0..1
    lifetime: tuple = (0, 0)  # sec, nanosec
    frame_locked: bool = False
    points: np.ndarray | None = None  # (N, 3) float
    colors: np.ndarray | None = None  # (N, 4) float rgba in 0..1, or None
    texture_resource: str = ""
    texture_frame_id: str = ""
    texture_stamp: tuple = (0, 0)
    texture_format: str = ""
    texture_data: bytes = b""
    uv_coordinates: np.ndarray | None = None  # (N, 2) float u, v
    text: str = ""
    mesh_resource: str = ""
    mesh_filename: str = ""
    mesh_data: bytes = b""
    mesh_use_embedded_materials: bool = False


class _Cdr:
    """Little-endian plain CDR (XCDR1) writer; alignment counts from after the 4-byte header.

    Padding is written as zeros; rmw_fastrtps leaves its padding bytes uninitialised, so its
    output matches ours everywhere except padding (tests set `pad_byte` to locate the padding).
    """

    pad_byte = 0

    def __init__(self) -> None:
        self.parts: list[bytes] = [b"\x00\x01\x00\x00"]
        self.n = 0

    def raw(self, b: bytes) -> None:
        self.parts.append(b)
        self.n += len(b)

    def align(self, a: int) -> None:
        pad = -self.n % a
        if pad:
            self.raw(bytes((self.pad_byte,)) * pad)

    def pack(self, fmt: str, align: int, *vals) -> None:
        self.align(align)
        self.raw(struct.pack("<" + fmt, *vals))

    def string(self, s: str) -> None:
        b = s.encode("utf-8")
        self.pack("I", 4, len(b) + 1)
        self.raw(b + b"\x00")

    def octets(self, b: bytes) -> None:
        self.pack("I", 4, len(b))
        if b:
            self.raw(bytes(b))

    def array(self, arr: np.ndarray | None, cols: int, dtype: str, what: str) -> int:
        """Sequence of fixed structs of `cols` scalars: count, then (if any) aligned raw data."""
        a = np.zeros((0, cols)) if arr is None else np.asarray(arr)
        if a.ndim != 2 or a.shape[1] != cols:
            raise ValueError(f"marker {what} must be (N, {cols}), got {a.shape}")
        self.pack("I", 4, a.shape[0])
        if a.shape[0]:
            self.align(int(dtype[-1]))
            self.raw(np.ascontiguousarray(a, dtype=dtype).tobytes())
        return a.shape[0]

    def getvalue(self) -> bytes:
        return b"".join(self.parts)


def _write_marker(w: _Cdr, m: MarkerSpec) -> None:
    """Append one Marker in field order of Marker.msg."""
    w.pack("iI", 4, m.stamp_sec, m.stamp_nanosec)
    w.string(m.frame_id)
    w.string(m.ns)
    w.pack("iii", 4, m.id, m.type, m.action)
    w.pack("7d", 8, *m.position, *m.orientation)
    w.pack("3d", 8, *m.scale)
    w.pack("4f", 4, *m.color)
    w.pack("iI", 4, *m.lifetime)
    w.pack("?", 1, bool(m.frame_locked))
    n = w.array(m.points, 3, "<f8", "points")
    nc = w.array(m.colors, 4, "<f4", "colors")
    if nc not in (0, n):
        raise ValueError(f"marker {m.ns}/{m.id}: {nc} colors for {n} points, expected 0 or {n}")
    w.string(m.texture_resource)
    w.pack("iI", 4, *m.texture_stamp)
    w.string(m.texture_frame_id)
    w.string(m.texture_format)
    w.octets(m.texture_data)
    w.array(m.uv_coordinates, 2, "<f4", "uv_coordinates")
    w.string(m.text)
    w.string(m.mesh_resource)
    w.string(m.mesh_filename)
    w.octets(m.mesh_data)
    w.pack("?", 1, bool(m.mesh_use_embedded_materials))


def marker_array_cdr(markers: list[MarkerSpec]) -> bytes:
    """Serialised visualization_msgs/MarkerArray (CDR with header), as serialize_message writes it.

    Publish with ``publisher.publish(data)``; padding bytes are zero (rclpy leaves them undefined).
    """
    w = _Cdr()
    w.pack("I", 4, len(markers))
    for m in markers:
        _write_marker(w, m)
    return w.getvalue()


def _stamp(stamp) -> tuple[int, int]:
    """(sec, nanosec) from a tuple, a builtin_interfaces/Time, or an rclpy Time."""
    if stamp is None:
        return 0, 0
    if hasattr(stamp, "seconds_nanoseconds"):
        return stamp.seconds_nanoseconds()
    if hasattr(stamp, "sec"):
        return int(stamp.sec), int(stamp.nanosec)
    sec, nsec = stamp
    return int(sec), int(nsec)


def cube_list(frame_id: str, stamp, ns: str, id: int, centres: np.ndarray,
              colors_rgb_uint8: np.ndarray | None, size: float) -> MarkerSpec:
    """CUBE_LIST marker of cubes of edge `size` at `centres`, coloured per cube (opaque)."""
    sec, nsec = _stamp(stamp)
    pts = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    cols = None
    if colors_rgb_uint8 is not None:
        rgb = np.asarray(colors_rgb_uint8).reshape(-1, 3)
        cols = np.empty((rgb.shape[0], 4), np.float32)
        cols[:, :3] = rgb * np.float32(1.0 / 255.0)
        cols[:, 3] = 1.0
    return MarkerSpec(frame_id=frame_id, stamp_sec=sec, stamp_nanosec=nsec, ns=ns, id=id,
                      type=CUBE_LIST, scale=(size, size, size), color=(1.0, 1.0, 1.0, 1.0),
                      points=pts, colors=cols)


def box_lines(frame_id: str, stamp, ns: str, id: int, vmin, vmax, width: float,
              color=(1.0, 1.0, 1.0, 1.0)) -> MarkerSpec:
    """LINE_LIST marker of the 12 edges of the axis-aligned box [vmin, vmax]."""
    sec, nsec = _stamp(stamp)
    lo, hi = np.asarray(vmin, float), np.asarray(vmax, float)
    corner = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)])  # bit k -> axis k
    edges = [(a, a | (1 << k)) for a in range(8) for k in range(3) if not a >> k & 1]
    pts = np.array([lo + corner[i] * (hi - lo) for e in edges for i in e])
    rgba = tuple(color) + (1.0,) * (4 - len(color))
    return MarkerSpec(frame_id=frame_id, stamp_sec=sec, stamp_nanosec=nsec, ns=ns, id=id,
                      type=LINE_LIST, scale=(width, 0.0, 0.0), color=rgba, points=pts)


def delete_all(frame_id: str, stamp, ns: str = "") -> MarkerSpec:
    """DELETEALL marker: clears every marker (of `ns` when given) on the receiving display."""
    sec, nsec = _stamp(stamp)
    return MarkerSpec(frame_id=frame_id, stamp_sec=sec, stamp_nanosec=nsec, ns=ns, action=DELETEALL)


def stamp_ns(header) -> int:
    """A std_msgs/Header's stamp in nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)

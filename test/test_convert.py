"""ROS message conversions: images, CameraInfo, PointCloud2 and MarkerArray CDR bytes."""

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("sensor_msgs.msg")
pytest.importorskip("visualization_msgs.msg")

import cv2  # noqa: E402
from builtin_interfaces.msg import Duration, Time  # noqa: E402
from geometry_msgs.msg import Point  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField  # noqa: E402
from std_msgs.msg import ColorRGBA, Header  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray, UVCoordinate  # noqa: E402

from voxel_carving_ros.camera import look_at  # noqa: E402
from voxel_carving_ros.ros import convert as cv  # noqa: E402
from voxel_carving_ros.ros.convert import ConversionError  # noqa: E402

H, W = 6, 5
RNG = np.random.default_rng(7)
RGB = RNG.integers(0, 256, (H, W, 3), dtype=np.uint8)
GREY = cv2.cvtColor(RGB, cv2.COLOR_RGB2GRAY)


def _img(pixels: np.ndarray, encoding: str, step: int | None = None, bigendian: bool = False,
         fill: int = 0xAB) -> Image:
    """Image message from raw pixel bytes (H, W[, C] of any dtype), with garbage row padding."""
    h, w = pixels.shape[:2]
    rows = np.ascontiguousarray(pixels).reshape(h, -1).view(np.uint8)
    step = rows.shape[1] if step is None else step
    buf = np.full((h, step), fill, np.uint8)
    buf[:, : rows.shape[1]] = rows
    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=int(bigendian), step=step)
    msg.data = buf.tobytes()
    return msg


def _raw(encoding: str) -> np.ndarray:
    """RGB as the pixel layout of `encoding` (alpha set to garbage)."""
    alpha = RNG.integers(0, 256, (H, W, 1), dtype=np.uint8)
    return {
        "rgb8": RGB, "bgr8": RGB[..., ::-1], "8UC3": RGB[..., ::-1],
        "rgba8": np.concatenate([RGB, alpha], 2), "bgra8": np.concatenate([RGB[..., ::-1], alpha], 2),
    }[encoding]


# --- images ---------------------------------------------------------------------------------

@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "8UC3", "rgba8", "bgra8"])
@pytest.mark.parametrize("pad", [0, 5])
def test_colour_encodings_round_trip(encoding, pad):
    raw = _raw(encoding)
    msg = _img(raw, encoding, step=W * raw.shape[2] + pad)
    out = cv.image_to_rgb(msg, "/cam0/image_raw")
    assert out.dtype == np.uint8 and out.shape == (H, W, 3)
    np.testing.assert_array_equal(out, RGB)
    np.testing.assert_array_equal(cv.image_to_mono(msg, "/cam0/image_raw"), GREY)


def test_rgb8_without_padding_is_zero_copy():
    msg = _img(RGB, "rgb8")
    out = cv.image_to_rgb(msg, "cam")
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))


@pytest.mark.parametrize("encoding", ["mono8", "8UC1"])
def test_mono_encodings(encoding):
    msg = _img(GREY, encoding, step=W + 3)
    np.testing.assert_array_equal(cv.image_to_mono(msg, "m"), GREY)
    np.testing.assert_array_equal(cv.image_to_rgb(msg, "m"), np.repeat(GREY[..., None], 3, 2))


def test_step_padding_width5_step20_rgb8():
    msg = _img(RGB, "rgb8", step=20, fill=0xFF)
    assert len(msg.data) == 20 * H
    np.testing.assert_array_equal(cv.image_to_rgb(msg, "cam"), RGB)


@pytest.mark.parametrize("bigendian", [False, True])
def test_mono16_scaled_and_endianness(bigendian):
    v16 = GREY.astype(np.uint16) * 256 + RNG.integers(0, 256, GREY.shape).astype(np.uint16)
    raw = v16.astype(">u2" if bigendian else "<u2")
    msg = _img(raw, "mono16", step=2 * W + 6, bigendian=bigendian)
    np.testing.assert_array_equal(cv.image_to_mono(msg, "d"), GREY)
    np.testing.assert_array_equal(cv.image_to_rgb(msg, "d")[..., 1], GREY)


def _mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """Bayer mosaic whose top-left 2x2 cell is `pattern` (e.g. 'rggb'), sampled from rgb."""
    m = np.zeros(rgb.shape[:2], np.uint8)
    for k, c in enumerate(pattern):
        dy, dx = divmod(k, 2)
        m[dy::2, dx::2] = rgb[dy::2, dx::2, "rgb".index(c)]
    return m


def test_bayer_mapping_matches_notes():
    assert cv2.COLOR_BayerRGGB2BGR == cv2.COLOR_BayerBG2BGR
    assert cv2.COLOR_BayerRGGB2RGB == cv2.COLOR_BayerBG2RGB


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_demosaic_against_synthetic_mosaic(pattern):
    # a flat colour must come back exactly away from the border (catches any swapped pattern)
    flat = np.zeros((16, 20, 3), np.uint8)
    flat[...] = (200, 90, 30)
    msg = _img(_mosaic(flat, pattern), f"bayer_{pattern}8", step=24)
    out = cv.image_to_rgb(msg, "bayer")
    np.testing.assert_array_equal(out[2:-2, 2:-2], flat[2:-2, 2:-2])
    # a smooth image comes back close
    yy, xx = np.mgrid[0:32, 0:40]
    smooth = np.stack([4 * xx + 40, 3 * yy + 60, 200 - 2 * xx - yy], 2).astype(np.uint8)
    out = cv.image_to_rgb(_img(_mosaic(smooth, pattern), f"bayer_{pattern}8"), "bayer")
    err = np.abs(out.astype(int) - smooth.astype(int))[2:-2, 2:-2]
    assert err.max() <= 4
    mono = cv.image_to_mono(_img(_mosaic(smooth, pattern), f"bayer_{pattern}8"), "bayer")
    assert mono.shape == (32, 40)


def test_wrong_data_length_rejected_with_name():
    good = _img(RGB, "rgb8", step=20)
    for n in (len(good.data) - 1, len(good.data) + 1, 0):
        bad = _img(RGB, "rgb8", step=20)
        bad.data = (bytes(good.data) * 2)[:n]
        with pytest.raises(ConversionError, match=rf"^/cam0/image_raw: data has {n} bytes, "
                                                  rf"expected step 20 x height {H} = {20 * H}"):
            cv.image_to_rgb(bad, "/cam0/image_raw")


def test_bad_step_size_and_encoding_rejected():
    msg = _img(RGB, "rgb8")
    msg.step = 3 * W - 1
    with pytest.raises(ConversionError, match="^cam1: step 14 is less than width 5"):
        cv.image_to_rgb(msg, "cam1")
    msg = _img(RGB, "rgb8")
    msg.width = 0
    with pytest.raises(ConversionError, match="^cam1: image is 0x6"):
        cv.image_to_rgb(msg, "cam1")
    msg = _img(RGB, "yuv422")
    with pytest.raises(ConversionError, match="^cam1: unsupported encoding 'yuv422'.*rgb8.*bayer_rggb8"):
        cv.image_to_rgb(msg, "cam1")
    with pytest.raises(ConversionError, match="^cam1: unsupported encoding"):
        cv.image_to_mono(msg, "cam1")


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_build_image_msg_round_trip(encoding):
    msg = cv.rgb_to_image_msg(RGB, Header(frame_id="cam0"), encoding)
    assert msg.encoding == encoding and msg.header.frame_id == "cam0"
    assert not isinstance(msg.data, np.ndarray)
    back = deserialize_message(serialize_message(msg), Image)
    if encoding == "mono8":
        np.testing.assert_array_equal(cv.image_to_mono(back, "x"), GREY)
    else:
        np.testing.assert_array_equal(cv.image_to_rgb(back, "x"), RGB)


def test_mono_to_image_msg_and_mono_into_rgb8():
    msg = cv.mono_to_image_msg(GREY)
    assert (msg.encoding, msg.step) == ("mono8", W)
    np.testing.assert_array_equal(cv.image_to_mono(msg, "mask"), GREY)
    msg = cv.rgb_to_image_msg(GREY, encoding="rgb8")
    np.testing.assert_array_equal(cv.image_to_rgb(msg, "x"), np.repeat(GREY[..., None], 3, 2))
    with pytest.raises(ValueError):
        cv.rgb_to_image_msg(RGB.astype(np.float32))
    with pytest.raises(ValueError):
        cv.rgb_to_image_msg(RGB, encoding="yuv422")
    for enc in ("rgba8", "bgra8"):  # opaque alpha added
        msg = cv.rgb_to_image_msg(RGB, encoding=enc)
        assert msg.step == 4 * W
        np.testing.assert_array_equal(cv.image_to_rgb(msg, "x"), RGB)


# --- compressed -----------------------------------------------------------------------------

_YY, _XX = np.mgrid[0:48, 0:64]
SMOOTH = np.stack([_XX * 3, _YY * 4, 255 - _XX * 2], 2).astype(np.uint8)


def test_compressed_png_exact_and_jpeg_close():
    png = cv.rgb_to_compressed_msg(SMOOTH, fmt="png")
    assert png.format == "rgb8; png compressed bgr8"
    np.testing.assert_array_equal(cv.compressed_to_rgb(png, "/c"), SMOOTH)
    np.testing.assert_array_equal(cv.compressed_to_mono(png, "/c"),
                                  cv2.cvtColor(SMOOTH, cv2.COLOR_RGB2GRAY))
    jpg = cv.rgb_to_compressed_msg(SMOOTH, Header(frame_id="f"), fmt="jpeg", quality=95)
    assert jpg.format == "rgb8; jpeg compressed bgr8" and jpg.header.frame_id == "f"
    assert not isinstance(jpg.data, np.ndarray)
    out = cv.compressed_to_rgb(deserialize_message(serialize_message(jpg), CompressedImage), "/c")
    assert np.abs(out.astype(int) - SMOOTH.astype(int)).mean() < 3


@pytest.mark.parametrize("fmt", ["jpeg", "png", "", "bgr8; jpeg compressed bgr8"])
def test_compressed_plain_formats_are_bgr(fmt):
    ok, buf = cv2.imencode(".png", cv2.cvtColor(SMOOTH, cv2.COLOR_RGB2BGR))
    msg = CompressedImage(format=fmt)
    msg.data = buf.tobytes()
    np.testing.assert_array_equal(cv.compressed_to_rgb(msg, "c"), SMOOTH)


def test_compressed_rgb_pixfmt_and_mono():
    ok, buf = cv2.imencode(".png", SMOOTH)  # RGB memory encoded as is: "compressed rgb8"
    msg = CompressedImage(format="bgr8; png compressed rgb8")
    msg.data = buf.tobytes()
    np.testing.assert_array_equal(cv.compressed_to_rgb(msg, "c"), SMOOTH)
    mono = cv.rgb_to_compressed_msg(GREY, fmt="png")
    assert mono.format == "mono8; png compressed mono8"
    np.testing.assert_array_equal(cv.compressed_to_mono(mono, "mask"), GREY)
    np.testing.assert_array_equal(cv.compressed_to_rgb(mono, "mask")[..., 2], GREY)
    ok, buf = cv2.imencode(".png", GREY.astype(np.uint16) * 257)
    msg = CompressedImage(format="mono16; png compressed ")
    msg.data = buf.tobytes()
    np.testing.assert_array_equal(cv.compressed_to_mono(msg, "depthish"), GREY)


def test_compressed_garbage_rejected():
    for data in (b"not an image at all", b""):
        msg = CompressedImage(format="rgb8; jpeg compressed bgr8")
        msg.data = data
        with pytest.raises(ConversionError, match=r"^/cam2/image/compressed: cannot decode .*"
                                                  r"'rgb8; jpeg compressed bgr8'"):
            cv.compressed_to_rgb(msg, "/cam2/image/compressed")
    msg = CompressedImage(format="16UC1; compressedDepth png")
    msg.data = b"x"
    with pytest.raises(ConversionError, match="^d: .*compressedDepth"):
        cv.compressed_to_mono(msg, "d")


# --- CameraInfo -----------------------------------------------------------------------------

def _camera(D=(0.1, -0.05, 0.001, 0.002, 0.0)):
    cam = look_at("cam0", [0, -3, 1], [0, 0, 0.5], [0, 0, 1], 640, 480, 60)
    cam.K[1, 1] *= 1.02
    cam.D = np.asarray(D, float)
    return cam


@pytest.mark.parametrize("D", [(0.1, -0.05, 0.001, 0.002, 0.01), (), tuple(np.arange(8) * 0.01)])
def test_camera_info_round_trip(D):
    cam = _camera(D)
    msg = deserialize_message(serialize_message(cv.camera_info_msg(cam, Header(frame_id="c"))),
                              CameraInfo)
    assert msg.distortion_model == ("rational_polynomial" if len(D) == 8 else "plumb_bob")
    np.testing.assert_array_equal(np.reshape(msg.r, (3, 3)), np.eye(3))
    np.testing.assert_array_equal(np.reshape(msg.p, (3, 4)), np.hstack([cam.K, np.zeros((3, 1))]))
    info = cv.camera_info_intrinsics(msg, "cam0")
    np.testing.assert_array_equal(info.K, cam.K)
    np.testing.assert_array_equal(info.D, D if len(D) else np.zeros(5))
    assert (info.width, info.height) == (640, 480)


def test_camera_info_empty_model_with_empty_d():
    msg = cv.camera_info_msg(_camera())
    msg.distortion_model, msg.d = "", []
    assert cv.camera_info_intrinsics(msg, "c").D.size == 0


@pytest.mark.parametrize("change, pattern", [
    ({"k": [0.0] * 9}, "not calibrated"),
    ({"k": [500.0, 0, 320, 0, float("nan"), 240, 0, 0, 1]}, "not calibrated"),
    ({"k": [500.0, 0, 320, 0, -500.0, 240, 0, 0, 1]}, "fy > 0"),
    ({"width": 0}, "size is 0x480"),
    ({"distortion_model": "kannala"}, "unknown distortion_model 'kannala'"),
    ({"d": [0.1, 0.2, 0.0, 0.0]}, "'plumb_bob' has 4 coefficients"),
    ({"distortion_model": "rational_polynomial"}, "'rational_polynomial' has 5 coefficients.*8"),
    ({"distortion_model": ""}, "'' has 5 coefficients"),
    ({"d": [0.1, float("inf"), 0, 0, 0]}, "non-finite"),
])
def test_camera_info_rejections(change, pattern):
    msg = cv.camera_info_msg(_camera())
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(ConversionError, match="^/cam0/camera_info: .*" + pattern):
        cv.camera_info_intrinsics(msg, "/cam0/camera_info")


def test_camera_info_binning_and_roi_as_image_geometry():
    """binning 2 and an ROI: K and P as image_geometry's PinholeCameraModel adjusts them, by hand."""
    msg = cv.camera_info_msg(_camera())
    msg.width, msg.height = 1280, 960
    msg.k = [1000.0, 0, 641.5, 0, 1004.0, 479.25, 0, 0, 1]
    msg.p = [990.0, 0, 640, -99.0, 0, 990, 480, 0, 0, 0, 1, 0]
    msg.binning_x = msg.binning_y = 2
    msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height = 100, 60, 800, 600
    info = cv.camera_info_intrinsics(msg, "/cam0/camera_info")
    np.testing.assert_allclose(info.K, [[500.0, 0, 270.75], [0, 502.0, 209.625], [0, 0, 1]])
    np.testing.assert_allclose(info.P, [[495.0, 0, 270, -49.5], [0, 495, 210, 0], [0, 0, 1, 0]])
    assert (info.width, info.height) == (400, 300)
    msg.roi.x_offset = 600  # 600 + 800 > 1280
    with pytest.raises(ConversionError, match="^/cam0/camera_info: roi .* not inside the 1280x960 image"):
        cv.camera_info_intrinsics(msg, "/cam0/camera_info")


def test_camera_info_fisheye_and_kept_R_P_round_trip():
    cam = _camera(D=(0.02, -0.01, 0.003, -0.001))
    cam.distortion_model = "equidistant"
    cam.rectification = cv2.Rodrigues(np.array([0.01, 0.02, -0.03]))[0]
    cam.rectified_projection = np.array([[480.0, 0, 330, -48.0], [0, 480, 236, 0], [0, 0, 1, 0]])
    msg = deserialize_message(serialize_message(cv.camera_info_msg(cam)), CameraInfo)
    assert msg.distortion_model == "equidistant" and list(msg.d) == [0.02, -0.01, 0.003, -0.001]
    info = cv.camera_info_intrinsics(msg, "c")
    assert info.distortion_model == "equidistant"
    np.testing.assert_array_equal(info.K, cam.K)
    np.testing.assert_allclose(info.R, cam.rectification, atol=1e-15)
    np.testing.assert_array_equal(info.P, cam.rectified_projection)


# --- PointCloud2 ----------------------------------------------------------------------------

def _cloud(n=1000):
    xyz = RNG.normal(size=(n, 3)).astype(np.float32)
    rgb = RNG.integers(0, 256, (n, 3), dtype=np.uint8)
    rgb[0] = (0xFF, 0xFF, 0xFF)
    rgb[1] = (0x80, 0x00, 0x01)
    return xyz, rgb


def test_pointcloud2_layout_and_round_trip():
    xyz, rgb = _cloud()
    msg = cv.pointcloud2_msg(xyz, rgb, Header(frame_id="world"))
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("rgb", 12, 7, 1)]
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 1000, 16, 16000)
    assert msg.is_bigendian is False and msg.is_dense is True
    assert not isinstance(msg.data, np.ndarray)
    packed = np.frombuffer(msg.data, np.uint8).reshape(-1, 16)[:, 12:16]
    assert not np.isnan(packed.copy().view("<f4")).any()  # red >= 0x80 with top byte 0: no NaN
    assert packed[1].view("<u4")[0] == 0x00800001
    back = deserialize_message(serialize_message(msg), PointCloud2)
    xyz2, rgb2 = cv.read_pointcloud2(back)
    np.testing.assert_array_equal(xyz2, xyz)
    np.testing.assert_array_equal(rgb2, rgb)
    assert xyz2.dtype == np.float32 and rgb2.dtype == np.uint8


def test_pointcloud2_nan_not_dense_and_bad_rgb():
    xyz, rgb = _cloud(4)
    xyz[2, 0] = np.nan
    assert cv.pointcloud2_msg(xyz, rgb).is_dense is False
    with pytest.raises(ValueError):
        cv.pointcloud2_msg(xyz, rgb.astype(np.float32))


@pytest.mark.parametrize("bigendian", [False, True])
def test_read_pointcloud2_other_layouts(bigendian):
    """rgba first, float64 xyz in order z, x, y, padding, point_step 40, two rows with padding."""
    xyz, rgb = _cloud(12)
    e = ">" if bigendian else "<"
    dt = np.dtype({"names": ["rgba", "z", "x", "y"], "formats": [e + "u4", e + "f8", e + "f8", e + "f8"],
                   "offsets": [0, 8, 16, 24], "itemsize": 40})
    pts = np.zeros(12, dt)
    pts["x"], pts["y"], pts["z"] = xyz.T
    c = rgb.astype(np.uint32)
    pts["rgba"] = 0xFF000000 | (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    rows = np.zeros((2, 6 * 40 + 8), np.uint8)
    rows[:, : 6 * 40] = pts.view(np.uint8).reshape(2, -1)
    fields = [PointField(name="rgba", offset=0, datatype=PointField.UINT32, count=1)] + [
        PointField(name=n, offset=o, datatype=PointField.FLOAT64, count=1)
        for n, o in (("z", 8), ("x", 16), ("y", 24))]
    msg = PointCloud2(height=2, width=6, fields=fields, is_bigendian=bigendian, point_step=40,
                      row_step=248, is_dense=True)
    msg.data = rows.tobytes()
    xyz2, rgb2 = cv.read_pointcloud2(msg)
    np.testing.assert_array_equal(xyz2, xyz)
    np.testing.assert_array_equal(rgb2, rgb)


def test_read_pointcloud2_xyz_only_and_errors():
    xyz, rgb = _cloud(5)
    msg = cv.pointcloud2_msg(xyz, rgb)
    msg.fields = msg.fields[:3]
    out, colours = cv.read_pointcloud2(msg)
    np.testing.assert_array_equal(out, xyz)
    assert colours is None
    msg.fields = msg.fields[:2]
    with pytest.raises(ConversionError, match="no field z"):
        cv.read_pointcloud2(msg)
    msg = cv.pointcloud2_msg(xyz, rgb)
    msg.point_step = 12
    with pytest.raises(ConversionError, match="field 'rgb' at offset 12 \\+ 4 bytes overruns"):
        cv.read_pointcloud2(msg)
    msg = cv.pointcloud2_msg(xyz, rgb)
    msg.data = bytes(msg.data)[:-1]
    with pytest.raises(ConversionError, match="data has 79 bytes"):
        cv.read_pointcloud2(msg)


# --- markers --------------------------------------------------------------------------------

def _to_msg(s: cv.MarkerSpec) -> Marker:
    """The slow rclpy object path, for comparison."""
    m = Marker()
    m.header.frame_id = s.frame_id
    m.header.stamp = Time(sec=s.stamp_sec, nanosec=s.stamp_nanosec)
    m.ns, m.id, m.type, m.action = s.ns, s.id, s.type, s.action
    (m.pose.position.x, m.pose.position.y, m.pose.position.z) = map(float, s.position)
    (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
     m.pose.orientation.w) = map(float, s.orientation)
    m.scale.x, m.scale.y, m.scale.z = map(float, s.scale)
    m.color = ColorRGBA(r=float(s.color[0]), g=float(s.color[1]), b=float(s.color[2]),
                        a=float(s.color[3]))
    m.lifetime = Duration(sec=s.lifetime[0], nanosec=s.lifetime[1])
    m.frame_locked = s.frame_locked
    if s.points is not None:
        m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in s.points]
    if s.colors is not None:
        m.colors = [ColorRGBA(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))
                    for c in s.colors]
    m.texture_resource = s.texture_resource
    m.texture.header.frame_id = s.texture_frame_id
    m.texture.header.stamp = Time(sec=s.texture_stamp[0], nanosec=s.texture_stamp[1])
    m.texture.format = s.texture_format
    m.texture.data = s.texture_data
    if s.uv_coordinates is not None:
        m.uv_coordinates = [UVCoordinate(u=float(u), v=float(v)) for u, v in s.uv_coordinates]
    m.text, m.mesh_resource = s.text, s.mesh_resource
    m.mesh_file.filename, m.mesh_file.data = s.mesh_filename, s.mesh_data
    m.mesh_use_embedded_materials = s.mesh_use_embedded_materials
    return m


def _specs():
    pts7 = RNG.normal(size=(7, 3))
    cols7 = RNG.random((7, 4)).astype(np.float32)
    return [
        cv.MarkerSpec(),
        cv.MarkerSpec(frame_id="w", ns="a", id=1, type=cv.CUBE_LIST, points=pts7[:1]),
        cv.MarkerSpec(frame_id="world", stamp_sec=12, stamp_nanosec=345, ns="voxels", id=-4,
                      type=cv.CUBE_LIST, scale=(0.1, 0.1, 0.1), color=(1, 0.5, 0.25, 1),
                      points=pts7, colors=cols7, lifetime=(3, 7), frame_locked=True),
        cv.MarkerSpec(frame_id="abc", ns="xy", id=2**31 - 1, type=cv.LINE_LIST, points=pts7[:6],
                      colors=None, text="hello", position=(1, 2, 3), orientation=(0.1, 0.2, 0.3, 0.9)),
        cv.MarkerSpec(frame_id="map1", ns="", type=cv.LINE_LIST, points=np.zeros((0, 3)),
                      colors=np.zeros((0, 4))),
        cv.delete_all("world", (5, 6)),
        cv.MarkerSpec(frame_id="m", ns="mesh", type=cv.MESH_RESOURCE, texture_resource="embedded://t",
                      texture_frame_id="tex", texture_stamp=(1, 2), texture_format="png",
                      texture_data=b"\x01\x02\x03", uv_coordinates=RNG.random((7, 2)).astype(np.float32),
                      points=pts7, mesh_resource="embedded://m", mesh_filename="a.stl",
                      mesh_data=b"solid x", mesh_use_embedded_materials=True, text="t"),
        cv.box_lines("world", Time(sec=3, nanosec=4), "bbox", 0, (-1, -1, 0), (1, 1, 2), 0.01,
                     (0.0, 1.0, 0.0)),
        cv.cube_list("world", (1, 2), "vox", 9, pts7, RNG.integers(0, 256, (7, 3), dtype=np.uint8),
                     0.05),
    ]


def _padding_mask(specs) -> np.ndarray:
    """True at the padding bytes of our encoding: bytes that change with the pad byte."""
    zero = cv.marker_array_cdr(specs)
    cv._Cdr.pad_byte = 0xFF
    try:
        ones = cv.marker_array_cdr(specs)
    finally:
        cv._Cdr.pad_byte = 0
    return np.frombuffer(zero, np.uint8) != np.frombuffer(ones, np.uint8)


def _assert_cdr_equal(ours: bytes, ref: bytes, pad: np.ndarray) -> None:
    """Same length and identical bytes except padding (rmw_fastrtps leaves padding uninitialised)."""
    assert len(ours) == len(ref)
    a, b = np.frombuffer(ours, np.uint8), np.frombuffer(ref, np.uint8)
    diff = np.flatnonzero((a != b) & ~pad)
    assert diff.size == 0, f"differ at {diff[:10]}: ours {a[diff[:10]]} ref {b[diff[:10]]}"
    assert not a[pad].any()  # our padding is zeros


@pytest.mark.parametrize("k", range(9))
def test_marker_cdr_matches_rclpy_single(k):
    spec = _specs()[k]
    ours = cv.marker_array_cdr([spec])
    ref = MarkerArray(markers=[_to_msg(spec)])
    _assert_cdr_equal(ours, serialize_message(ref), _padding_mask([spec]))
    assert deserialize_message(ours, MarkerArray) == ref
    assert cv.marker_array_cdr([spec]) == ours  # deterministic


def test_marker_cdr_matches_rclpy_sequence_and_round_trips():
    specs = _specs()
    ours = cv.marker_array_cdr(specs)
    ref = MarkerArray(markers=[_to_msg(s) for s in specs])
    _assert_cdr_equal(ours, serialize_message(ref), _padding_mask(specs))
    assert deserialize_message(ours, MarkerArray) == ref
    assert cv.marker_array_cdr([]) == serialize_message(MarkerArray())
    # every alignment of the points block after strings of length 0..8
    for n in range(9):
        s = [cv.MarkerSpec(frame_id="f" * n, ns="n" * (n % 3), points=np.ones((2, 3)))]
        _assert_cdr_equal(cv.marker_array_cdr(s), serialize_message(MarkerArray(markers=[
            _to_msg(s[0])])), _padding_mask(s))


def test_rclpy_padding_is_the_only_freedom():
    """Re-serialising our decoded bytes gives our bytes up to padding, and the padding is small."""
    specs = _specs()
    ours = cv.marker_array_cdr(specs)
    pad = _padding_mask(specs)
    again = serialize_message(deserialize_message(ours, MarkerArray))
    _assert_cdr_equal(ours, again, pad)
    assert 0 < pad.sum() < 0.1 * len(ours)


def test_marker_helpers():
    box = cv.box_lines("world", (0, 0), "bbox", 0, (-1, -2, 0), (1, 2, 3), 0.02, (1, 0, 0, 1))
    seg = box.points.reshape(12, 2, 3)
    d = seg[:, 1] - seg[:, 0]
    assert box.type == cv.LINE_LIST and (np.count_nonzero(d, axis=1) == 1).all()
    assert sorted(np.abs(d).sum(1)) == [2] * 4 + [3] * 4 + [4] * 4
    assert len({tuple(sorted(map(tuple, s))) for s in seg}) == 12
    cubes = cv.cube_list("w", Time(sec=1), "v", 3, np.zeros((2, 3)),
                         np.array([[255, 0, 128], [0, 0, 0]], np.uint8), 0.1)
    np.testing.assert_allclose(cubes.colors, [[1, 0, 128 / 255, 1], [0, 0, 0, 1]], rtol=1e-6)
    assert cubes.scale == (0.1, 0.1, 0.1) and cubes.type == cv.CUBE_LIST
    dele = cv.delete_all("w", (1, 2))
    assert dele.action == cv.DELETEALL == Marker.DELETEALL
    with pytest.raises(ValueError, match="3 colors for 2 points"):
        cv.marker_array_cdr([cv.MarkerSpec(points=np.zeros((2, 3)), colors=np.zeros((3, 4)))])


def test_marker_cdr_50k_points_round_trip():
    # its speed is measured in benchmarks/bench_node.py, not asserted here
    spec = cv.cube_list("world", (1, 2), "vox", 0, RNG.random((50_000, 3)),
                        RNG.integers(0, 256, (50_000, 3), dtype=np.uint8), 0.01)
    data = cv.marker_array_cdr([spec])
    assert len(data) > 50_000 * 40
    back = deserialize_message(data, MarkerArray)
    assert len(back.markers[0].points) == 50_000
    assert back.markers[0].points[123].y == spec.points[123, 1]


def test_raw_cdr_images_match_deserialisation_and_fail_cleanly():
    """ros/cdr.py reads what rclpy serialises (the bytes a raw subscription hands over), zero-copy, and
    a truncated or foreign buffer is a ConversionError naming the topic."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CompressedImage

    from voxel_carving_ros.ros import cdr
    from voxel_carving_ros.ros.convert import (ConversionError, compressed_to_rgb, image_to_rgb, rgb_to_compressed_msg,
                                               rgb_to_image_msg)

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (7, 5, 3), dtype=np.uint8)
    for enc in ("rgb8", "bgr8", "mono8"):
        msg = rgb_to_image_msg(rgb if enc != "mono8" else rgb[..., 0], encoding=enc)
        msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = 17, 123456789, "cam_frame"
        buf = serialize_message(msg)
        raw = cdr.RawImage(buf, "/cam0/image_raw")
        assert (raw.stamp_ns, raw.frame_id, raw.width, raw.height, raw.encoding, raw.step) == \
            (17_123_456_789, "cam_frame", 5, 7, enc, msg.step)
        assert cdr.stamp_ns(buf) == 17_123_456_789
        assert np.array_equal(image_to_rgb(raw, "x"), image_to_rgb(msg, "x"))
    assert np.shares_memory(image_to_rgb(cdr.RawImage(buf := serialize_message(rgb_to_image_msg(rgb)), "t"), "t"),
                            np.frombuffer(buf, np.uint8))  # rgb8: a view into the received bytes
    c = rgb_to_compressed_msg(rgb, fmt="png")
    c.header.frame_id = "f"
    rc = cdr.RawCompressedImage(serialize_message(c), "/cam0/image_raw/compressed")
    assert isinstance(c, CompressedImage) and rc.format == c.format
    assert np.array_equal(compressed_to_rgb(rc, "x"), rgb)
    with pytest.raises(ConversionError, match=r"^/cam0/image_raw: message truncated"):
        cdr.RawImage(buf[:40], "/cam0/image_raw")
    with pytest.raises(ConversionError, match=r"^/cam0/image_raw: not a CDR message"):
        cdr.RawImage(b"\x07\x07\x00\x00" + bytes(40), "/cam0/image_raw")
    assert cdr.stamp_ns(b"\x00\x01") == -1

"""Calibration importers against files written the way each tool writes them, from a rig built here.

Truth is a rig of look_at cameras in a world frame; each fixture is written from its numbers by the
format's own conventions, spelled out below (Kalibr's T_cn_cnm1 chain, COLMAP's Hamilton quaternion
and half-pixel shift, OpenCV's Rodrigues vector), then imported and round-tripped through rig.yaml.
"""
import itertools

import cv2
import numpy as np
import pytest
import yaml

from voxel_carving_ros.calibration import (CalibrationError, camera_info_intrinsics, estimate_volume, load_rig,
                                           read_camera_info, read_colmap, read_kalibr, read_opencv, transform_world)
from voxel_carving_ros.camera import look_at
from voxel_carving_ros.cli import main
from voxel_carving_ros.rig import Rig, RigError

TARGET = np.array([0.0, 0.0, 0.5])


def truth_rig():
    """Three cameras around TARGET, unequal focal lengths and off-centre principal points."""
    cams = []
    for i, (eye, size) in enumerate([([2.5, -0.4, 1.2], (640, 480)), ([-1.0, 2.2, 1.6], (752, 480)),
                                     ([-1.3, -2.0, 0.9], (800, 600))]):
        c = look_at(f"c{i}", eye, TARGET, [0, 0, 1], *size, 55 + 5 * i)
        c.K[1, 1] *= 1.013
        c.K[0, 2] += 3.25 * (i + 1)
        c.K[1, 2] -= 2.5 * (i + 1)
        cams.append(c)
    return cams


def T_cam_world(c):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = c.R, c.t
    return T


def roundtrip(rig, tmp_path):
    """Rig.save then Rig.load: what the importer's output file gives."""
    rig.volume = (np.array([-1.0, -1, 0]), np.array([1.0, 1, 1]))
    rig.save(tmp_path / "rig.yaml")
    return Rig.load(tmp_path / "rig.yaml")


def assert_same_projection(cam, truth):
    np.testing.assert_allclose(cam.P, truth.P, rtol=1e-9, atol=1e-7)
    assert (cam.width, cam.height) == (truth.width, truth.height)


def f(x):
    return repr(float(x))


def flow(values):
    return "[" + ", ".join(f(v) for v in np.ravel(values)) + "]"


# --- Kalibr ----------------------------------------------------------------------------------------
KALIBR_D = {"c0": ("radtan", [-0.28, 0.07, 0.0009, -0.0002]), "c1": ("equidistant", [-0.013, 0.05, -0.045, 0.012]),
            "c2": ("none", [])}


def write_camchain(path, cams, rotation_rows=None):
    """camchain.yaml as kalibr_calibrate_cameras writes it (yaml.dump, default_flow_style=None: sorted keys,
    flow lists, T_cn_cnm1 a block of 4 flow rows). T_cn_cnm1 = T_cn_w T_w_cnm1 takes cam(n-1) to cam(n)."""
    text = ""
    for n, c in enumerate(cams):
        model, D = KALIBR_D[c.name]
        text += f"cam{n}:\n"
        if n:
            T = T_cam_world(c) @ np.linalg.inv(T_cam_world(cams[n - 1]))
            if rotation_rows is not None and n == 1:
                T[:3, :3] = rotation_rows
            text += "  T_cn_cnm1:\n" + "".join(f"  - {flow(row)}\n" for row in T)
        overlaps = [m for m in range(len(cams)) if m != n]
        text += (f"  cam_overlaps: {overlaps}\n  camera_model: pinhole\n  distortion_coeffs: {flow(D)}\n"
                 f"  distortion_model: {model}\n  intrinsics: {flow([c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]])}\n"
                 f"  resolution: [{c.width}, {c.height}]\n  rostopic: /cam{n}/image_raw\n")
    path.write_text(text)
    return path


def test_kalibr_camchain(tmp_path):
    truth = truth_rig()
    src = write_camchain(tmp_path / "camchain.yaml", truth)
    cal = read_kalibr(src)
    assert [c.name for c in cal.cameras] == ["cam0", "cam1", "cam2"]
    # Kalibr has no world: the world is cam0's frame, so a world point X is T_c0_w X there
    T_c0_w = T_cam_world(truth[0])
    X = np.array(list(itertools.product([-0.3, 0.3], [-0.2, 0.25], [0.2, 0.8])))
    Xc0 = X @ T_c0_w[:3, :3].T + T_c0_w[:3, 3]
    rig = roundtrip(Rig(cal.cameras), tmp_path)
    for cam, t in zip(rig.cameras, truth):
        np.testing.assert_allclose(cam.project(Xc0)[0], t.project(X)[0], atol=1e-7)
        assert cam.image_topic == f"/{cam.name}/image_raw"
    np.testing.assert_allclose(rig.cameras[0].R, np.eye(3), atol=1e-15)
    # with cam0's pose in the world given, the original projection matrices come back
    transform_world(cal, np.linalg.inv(T_c0_w))
    for cam, t in zip(roundtrip(Rig(cal.cameras), tmp_path).cameras, truth):
        assert_same_projection(cam, t)
    models = [(c.distortion_model, c.D.tolist()) for c in rig.cameras]
    assert models == [("plumb_bob", KALIBR_D["c0"][1]), ("equidistant", KALIBR_D["c1"][1]), ("plumb_bob", [])]


def test_kalibr_rig_reference_and_errors(tmp_path):
    truth = truth_rig()
    write_camchain(tmp_path / "camchain.yaml", truth)
    rig = Rig.from_dict({"cameras": [
        {"name": "left", "calibration": {"format": "kalibr", "file": "camchain.yaml", "camera": "cam1"},
         "image_topic": "/left/image"},
        {"name": "right", "calibration": {"format": "kalibr", "file": "camchain.yaml", "camera": "cam2"},
         "T_world_camera": truth[2].T_world_camera.ravel().tolist()}]}, source="rig.yaml", base_dir=tmp_path)
    left, right = rig.cameras
    assert left.image_topic == "/left/image" and right.image_topic == "/cam2/image_raw"
    assert left.distortion_model == "equidistant" and left.K[0, 0] == truth[1].K[0, 0]
    # no pose beside: the chain's (cam0 = world); a pose beside wins
    np.testing.assert_allclose(left.R, truth[1].R @ truth[0].R.T, atol=1e-12)
    assert_same_projection(right, truth[2])
    for spec, what in [({"format": "kalibr", "file": "camchain.yaml", "camera": "cam7"}, "no camera 'cam7'"),
                       ({"format": "kalibr", "file": "camchain.yaml"}, "give 'camera'"),
                       ({"format": "kalibr", "file": "missing.yaml", "camera": "cam0"}, "cannot read"),
                       ({"format": "basalt", "file": "camchain.yaml"}, "'format' must be one of"),
                       ({"format": "kalibr", "file": "camchain.yaml", "camera": "cam0", "x": 1}, "unknown key")]:
        with pytest.raises(RigError, match=f"^rig.yaml: camera 'a': field 'calibration'.*{what}"):
            Rig.from_dict({"cameras": [{"name": "a", "calibration": spec}]}, source="rig.yaml", base_dir=tmp_path)
    with pytest.raises(RigError, match="'calibration' conflicts with K"):
        Rig.from_dict({"cameras": [{"name": "a", "K": [1] * 9, "calibration": {
            "format": "kalibr", "file": "camchain.yaml", "camera": "cam0"}}]}, base_dir=tmp_path)
    # a link of the chain that is not a rotation: the file and the camera are named, in one line
    write_camchain(tmp_path / "bad.yaml", truth, rotation_rows=np.diag([1.0, 1.0, 1.05]))
    with pytest.raises(CalibrationError) as e:
        read_kalibr(tmp_path / "bad.yaml")
    assert str(e.value).startswith(f"{tmp_path / 'bad.yaml'}: cam1: field 'T_cn_cnm1' is not a rotation")
    assert "\n" not in str(e.value)


# --- ROS camera_info YAML --------------------------------------------------------------------------
def write_camera_info(path, name, c, model, D, R=np.eye(3), P=None, binning=(0, 0), roi=(0, 0, 0, 0),
                      size=None):
    """As camera_calibration_parsers' writeCalibrationYml (yaml-cpp) emits it."""
    P = np.hstack([c.K, np.zeros((3, 1))]) if P is None else P
    w, h = size or (c.width, c.height)

    def m(rows, cols, data):
        return f"\n  rows: {rows}\n  cols: {cols}\n  data: [{', '.join(f(v) for v in np.ravel(data))}]"

    path.write_text(
        f"image_width: {w}\nimage_height: {h}\ncamera_name: {name}\ncamera_matrix:{m(3, 3, c.K)}\n"
        f"distortion_model: {model}\ndistortion_coefficients:{m(1, len(D), D)}\n"
        f"rectification_matrix:{m(3, 3, R)}\nprojection_matrix:{m(3, 4, P)}\n"
        f"binning_x: {binning[0]}\nbinning_y: {binning[1]}\n"
        f"roi:\n  x_offset: {roi[0]}\n  y_offset: {roi[1]}\n  height: {roi[3]}\n  width: {roi[2]}\n"
        f"  do_rectify: false\n")
    return path


def test_camera_info_yaml_with_poses_beside(tmp_path):
    truth = truth_rig()[:2]
    D8 = [0.1, -0.02, 0.001, 0.0005, 0.003, 0.09, -0.01, 0.002]
    R_rect = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]  # a stereo rectification, kept as written
    P_rect = np.array([[480.0, 0, 330, -48.0], [0, 480, 236, 0], [0, 0, 1, 0]])
    (tmp_path / "info").mkdir()
    write_camera_info(tmp_path / "info/left.yaml", "left", truth[0], "plumb_bob", [0.05, -0.1, 0.001, 0.002, 0.01])
    write_camera_info(tmp_path / "info/right.yaml", "right", truth[1], "rational_polynomial", D8, R_rect, P_rect)
    poses = [{"T_world_camera": truth[0].T_world_camera.ravel().tolist()},
             {"R": truth[1].R.ravel().tolist(), "t": truth[1].t.tolist(), "camera_info_topic": "/r/camera_info"}]
    (tmp_path / "rig_src.yaml").write_text(yaml.safe_dump({"cameras": [
        {"name": n, "calibration": {"format": "camera-info", "file": f"info/{n}.yaml"}, **p}
        for n, p in zip(("left", "right"), poses)]}))
    src = Rig.load(tmp_path / "rig_src.yaml")
    right = src.camera("right")
    np.testing.assert_allclose(right.rectification, R_rect, atol=1e-15)
    np.testing.assert_allclose(right.rectified_projection, P_rect)
    assert right.distortion_model == "rational_polynomial" and right.D.tolist() == D8
    assert right.camera_info_topic == "/r/camera_info"
    rig = roundtrip(src, tmp_path)
    for cam, t in zip(rig.cameras, truth):
        assert_same_projection(cam, t)
    assert rig.camera("left").D.tolist() == [0.05, -0.1, 0.001, 0.002, 0.01]
    # the command takes such a rig file as SRC and writes it self-contained
    assert main(["import-calibration", "camera-info", str(tmp_path / "rig_src.yaml"), "-o",
                 str(tmp_path / "out.yaml"), "--volume", "-1", "-1", "0", "1", "1", "1"]) == 0
    for cam, t in zip(Rig.load(tmp_path / "out.yaml").cameras, truth):
        assert_same_projection(cam, t)
    # the files alone have no pose: refused with what to do, as is a reference without a pose
    with pytest.raises(CalibrationError, match="have no pose in a camera-info file: write a rig file"):
        load_rig("camera-info", tmp_path / "info/left.yaml")
    with pytest.raises(RigError, match="^x.yaml: camera 'a': missing pose: .*left.yaml \\(camera-info\\) has none"):
        Rig.from_dict({"cameras": [{"name": "a", "calibration": {"format": "camera-info", "file": "info/left.yaml"}}]},
                      source="x.yaml", base_dir=tmp_path)
    assert [c.name for c in read_camera_info(tmp_path / "info").cameras] == ["left", "right"]


def test_camera_info_binning_and_roi_adjust_K_as_image_geometry(tmp_path):
    c = look_at("c", [2, 0, 1], TARGET, [0, 0, 1], 1280, 960, 60)
    c.K[:] = [[1000.0, 0, 641.5], [0, 1004.0, 479.25], [0, 0, 1]]
    P = np.array([[990.0, 0, 640, -99.0], [0, 990, 480, 0], [0, 0, 1, 0]])
    write_camera_info(tmp_path / "binned.yaml", "binned", c, "plumb_bob", [0.1, 0, 0, 0, 0], P=P,
                      binning=(2, 2), roi=(100, 60, 800, 600))
    cam = read_camera_info(tmp_path / "binned.yaml").cameras[0]
    # by hand: cx' = (cx - x_offset) / binning_x, fx' = fx / binning_x (and y); size roi / binning
    np.testing.assert_allclose(cam.K, [[500.0, 0, 270.75], [0, 502.0, 209.625], [0, 0, 1]])
    np.testing.assert_allclose(cam.rectified_projection, [[495.0, 0, 270, -49.5], [0, 495, 210, 0], [0, 0, 1, 0]])
    assert (cam.width, cam.height) == (400, 300)
    # binning 0 and an all-zero roi mean the full image
    full = camera_info_intrinsics("m", width=1280, height=960, K=c.K, D=[], distortion_model="",
                                  binning_x=0, binning_y=0, roi=(0, 0, 0, 0))
    assert (full.width, full.height, full.distortion_model) == (1280, 960, "plumb_bob")
    np.testing.assert_array_equal(full.K, c.K)
    with pytest.raises(CalibrationError, match="^m: roi .* is not inside the 1280x960 image"):
        camera_info_intrinsics("m", width=1280, height=960, K=c.K, D=[], distortion_model="", roi=(900, 0, 400, 10))


# --- OpenCV FileStorage --------------------------------------------------------------------------
def rodrigues_by_hand(axis, angle):
    """R = I + sin(a) [u]x + (1 - cos(a)) [u]x^2 for a unit axis u (Rodrigues' formula)."""
    u = np.asarray(axis, float) / np.linalg.norm(axis)
    Ux = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + np.sin(angle) * Ux + (1 - np.cos(angle)) * Ux @ Ux


def opencv_yaml_matrix(name, rows, cols, data):
    return (f"{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n"
            f"   data: [ {', '.join(f(v) for v in np.ravel(data))} ]\n")


def opencv_xml_matrix(name, rows, cols, data):
    return (f"<{name} type_id=\"opencv-matrix\">\n  <rows>{rows}</rows>\n  <cols>{cols}</cols>\n  <dt>d</dt>\n"
            f"  <data>\n    {' '.join(f(v) for v in np.ravel(data))}</data></{name}>\n")


def test_opencv_filestorage_yaml_and_xml(tmp_path):
    truth = truth_rig()[:2]
    D5, D4 = [-0.2, 0.05, 0.0007, -0.0011, 0.01], [0.02, -0.01, 0.003, -0.001]
    # cam a: YAML as the calibration tutorial's saveCameraParams writes it, with a 3x3 R and T
    (tmp_path / "a.yml").write_text(
        "%YAML:1.0\n---\ncalibration_time: \"Mon Dec 14 10:00:00 2026\"\nnr_of_frames: 25\n"
        f"image_width: {truth[0].width}\nimage_height: {truth[0].height}\nboard_width: 9\nboard_height: 6\n"
        "square_size: 2.5e-02\nflags: 0\nfisheye_model: 0\n" + opencv_yaml_matrix("camera_matrix", 3, 3, truth[0].K)
        + opencv_yaml_matrix("distortion_coefficients", 5, 1, D5) + "avg_reprojection_error: 2.1e-01\n"
        + opencv_yaml_matrix("R", 3, 3, truth[0].R) + opencv_yaml_matrix("T", 3, 1, truth[0].t))
    # cam b: XML, a fisheye calibration (fisheye_model 1, 4 coefficients), R as a rotation vector
    axis, angle = [0.3, -0.8, 0.5], 2.1
    R_b = rodrigues_by_hand(axis, angle)
    eye_b = np.array([-1.0, 2.2, 1.6])
    t_b = -R_b @ eye_b
    rvec = np.asarray(axis) / np.linalg.norm(axis) * angle
    (tmp_path / "b.xml").write_text(
        "<?xml version=\"1.0\"?>\n<opencv_storage>\n<calibration_time>\"Mon Dec 14 10:00:00 2026\"</calibration_time>\n"
        f"<image_width>{truth[1].width}</image_width>\n<image_height>{truth[1].height}</image_height>\n"
        "<flags>0</flags>\n<fisheye_model>1</fisheye_model>\n" + opencv_xml_matrix("camera_matrix", 3, 3, truth[1].K)
        + opencv_xml_matrix("distortion_coefficients", 4, 1, D4) + opencv_xml_matrix("R", 3, 1, rvec)
        + opencv_xml_matrix("T", 3, 1, t_b) + "</opencv_storage>\n")
    cal = read_opencv(tmp_path)
    assert [c.name for c in cal.cameras] == ["a", "b"] and not cal.unposed
    rig = roundtrip(load_rig("opencv", tmp_path), tmp_path)
    a, b = rig.cameras
    assert_same_projection(a, truth[0])
    np.testing.assert_allclose(b.P, truth[1].K @ np.hstack([R_b, t_b[:, None]]), rtol=1e-9, atol=1e-7)
    assert (a.distortion_model, a.D.tolist()) == ("plumb_bob", D5)
    assert (b.distortion_model, b.D.tolist()) == ("equidistant", D4)
    # a file with R but no T is refused naming it
    (tmp_path / "c.yml").write_text("%YAML:1.0\n---\nimage_width: 10\nimage_height: 10\n"
                                    + opencv_yaml_matrix("camera_matrix", 3, 3, np.diag([9.0, 9, 1]))
                                    + opencv_yaml_matrix("R", 3, 3, np.eye(3)))
    with pytest.raises(CalibrationError, match=f"^{tmp_path / 'c.yml'}: has R without T"):
        read_opencv(tmp_path / "c.yml")


# --- COLMAP --------------------------------------------------------------------------------------
def quaternion_by_hand(R):
    """Hamilton (w, x, y, z) of a rotation matrix: w = sqrt(1 + trace) / 2, x = (R32 - R23) / 4w, ..."""
    w = np.sqrt(1.0 + np.trace(R)) / 2
    return np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])


def write_colmap(folder, cams, names):
    """cameras.txt and images.txt as COLMAP's text export writes them; principal points in COLMAP's
    convention (centre of the top-left pixel at (0.5, 0.5)): cx_colmap = cx + 0.5."""
    folder.mkdir(exist_ok=True)
    a, b, c = cams
    assert a.K[0, 0] != a.K[1, 1]
    cx = [cam.K[0, 2] + 0.5 for cam in cams]
    cy = [cam.K[1, 2] + 0.5 for cam in cams]
    lines = [f"1 PINHOLE {a.width} {a.height} {f(a.K[0, 0])} {f(a.K[1, 1])} {f(cx[0])} {f(cy[0])}",
             f"2 SIMPLE_RADIAL {b.width} {b.height} {f(b.K[0, 0])} {f(cx[1])} {f(cy[1])} -0.0218531",
             f"3 OPENCV {c.width} {c.height} {f(c.K[0, 0])} {f(c.K[1, 1])} {f(cx[2])} {f(cy[2])} "
             "-0.27 0.07 0.0009 -0.0002"]
    (folder / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        "# Number of cameras: 3\n" + "\n".join(lines) + "\n")
    img = ["# Image list with two lines of data per image:",
           "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
           "#   POINTS2D[] as (X, Y, POINT3D_ID)", "# Number of images: 3, mean observations per image: 1"]
    for i, (cam, name) in enumerate(zip(cams, names)):
        q = quaternion_by_hand(cam.R)
        img.append(f"{i + 1} {' '.join(repr(float(v)) for v in q)} {' '.join(repr(float(v)) for v in cam.t)} "
                   f"{i + 1} {name}")
        img.append("" if i == 1 else "2362.39 248.498 58396 1784.7 268.254 -1")
    (folder / "images.txt").write_text("\n".join(img) + "\n")
    return folder


def test_colmap_text_model(tmp_path):
    truth = truth_rig()
    for c in truth[1:2]:
        c.K[1, 1] = c.K[0, 0]  # SIMPLE_RADIAL has one focal length
    src = write_colmap(tmp_path / "sparse", truth, ["cam_a.png", "cam_b.png", "cam_c.png"])
    rig = roundtrip(load_rig("colmap", src), tmp_path)
    assert rig.names == ["cam_a", "cam_b", "cam_c"]
    for cam, t in zip(rig.cameras, truth):
        assert_same_projection(cam, t)  # principal points back in our convention: cx_colmap - 0.5
    assert rig.cameras[0].D.size == 0
    assert rig.cameras[1].D.tolist() == [-0.0218531, 0, 0, 0, 0]
    assert rig.cameras[2].D.tolist() == [-0.27, 0.07, 0.0009, -0.0002]
    # one folder per camera: the folder names them; a rig may pick an image by NAME
    src2 = write_colmap(tmp_path / "sparse2", truth, ["left/0001.jpg", "mid/0001.jpg", "right/0001.jpg"])
    assert [c.name for c in read_colmap(src2).cameras] == ["left", "mid", "right"]
    ref = Rig.from_dict({"cameras": [{"name": "x", "calibration": {"format": "colmap", "file": "sparse2",
                                                                   "camera": "mid/0001.jpg"}}]}, base_dir=tmp_path)
    assert_same_projection(ref.cameras[0], truth[1])
    (src2 / "cameras.txt").write_text("1 FOV 640 480 500 500 320 240 0.9\n")
    with pytest.raises(CalibrationError, match=r"cameras.txt:1: camera model FOV is not supported"):
        read_colmap(src2)


# --- rotations, lens models, re-calibration ------------------------------------------------------------
def test_rotation_printed_to_6_decimals_is_reorthonormalised_and_reported():
    cam = truth_rig()[1]
    rvec = np.array([-0.74, 0.25, 1.03])
    cam.R = rodrigues_by_hand(rvec, np.linalg.norm(rvec))
    R6 = np.round(cam.R, 6)
    assert np.abs(R6 @ R6.T - np.eye(3)).max() > 1.2e-6  # beyond the old 1e-6 check
    rig = Rig.from_dict({"cameras": [{"name": "c", "width": 752, "height": 480, "K": cam.K.ravel().tolist(),
                                      "R": R6.ravel().tolist(), "t": cam.t.tolist()}]}, source="r.yaml")
    R = rig.cameras[0].R
    assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12 and np.linalg.det(R) == pytest.approx(1)
    assert 0 < rig.rotation_corrections["c"] < 1e-5
    np.testing.assert_allclose(R, cam.R, atol=1e-6)
    assert rig.notes() == [f"r.yaml: camera 'c': rotation re-orthonormalised (largest entry change "
                           f"{rig.rotation_corrections['c']:.1e})"]
    exact = Rig.from_dict({"cameras": [{"name": "c", "width": 752, "height": 480, "K": cam.K.ravel().tolist(),
                                        "R": cam.R.ravel().tolist(), "t": cam.t.tolist()}]})
    assert exact.rotation_corrections == {}


@pytest.mark.parametrize("R", [np.diag([1.0, 1.0, 1.01]), np.arange(9.0).reshape(3, 3), -np.eye(3)])
def test_clearly_not_a_rotation_is_refused(R):
    with pytest.raises(RigError) as e:
        Rig.from_dict({"cameras": [{"name": "cam3", "width": 64, "height": 48, "K": [50, 0, 32, 0, 50, 24, 0, 0, 1],
                                    "R": R.ravel().tolist(), "t": [0, 0, 1]}]}, source="r.yaml")
    msg = str(e.value)
    assert msg.startswith("r.yaml: camera 'cam3': field 'R' is not a rotation") and "\n" not in msg


def ramp_lookup(cam, uv):
    """Where in the recorded image each undistorted pixel uv comes from, read through Camera.undistort."""
    cols, rows = np.meshgrid(np.arange(cam.width, dtype=np.float32), np.arange(cam.height, dtype=np.float32))
    u, v = np.asarray(uv).T
    return np.stack([cam.undistort(cols)[v, u], cam.undistort(rows)[v, u]], -1)


def test_four_coefficients_with_equidistant_are_fisheye():
    D = [0.08, -0.02, 0.01, -0.004]
    K = [200, 0, 161.5, 0, 201, 118.25, 0, 0, 1]
    rig = Rig.from_dict({"cameras": [{"name": n, "width": 320, "height": 240, "K": K, "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                      "t": [0, 0, 0], "D": D, **extra}
                                     for n, extra in (("fish", {"distortion_model": "equidistant"}), ("bob", {}))]})
    fish, bob = rig.cameras
    assert (fish.distortion_model, bob.distortion_model) == ("equidistant", "plumb_bob")
    uv = np.array([[40, 30], [160, 120], [300, 200], [250, 60]])
    norm = (np.hstack([uv, np.ones((4, 1))]) @ np.linalg.inv(fish.K).T)[:, None, :2]
    want_fish = cv2.fisheye.distortPoints(norm, fish.K, np.array(D)).reshape(-1, 2)
    want_bob = cv2.projectPoints(np.dstack([norm, np.ones((4, 1, 1))]).reshape(-1, 3), np.zeros(3), np.zeros(3),
                                 bob.K, np.array(D))[0].reshape(-1, 2)
    np.testing.assert_allclose(ramp_lookup(fish, uv), want_fish, atol=0.05)  # remap maps hold 1/32 px
    np.testing.assert_allclose(ramp_lookup(bob, uv), want_bob, atol=0.05)
    assert np.abs(want_fish - want_bob).max() > 5  # the two lenses are far apart at the corners
    # distort is the inverse: a recorded pixel shows the undistorted point that distortPoints sends there
    cols = np.tile(np.arange(320, dtype=np.float32), (240, 1))
    rows = np.tile(np.arange(240, dtype=np.float32)[:, None], (1, 320))
    q = np.array([[50, 40], [270, 190]])
    src = np.stack([fish.distort(cols)[q[:, 1], q[:, 0]], fish.distort(rows)[q[:, 1], q[:, 0]]], -1)
    src_norm = (np.hstack([src, np.ones((2, 1))]) @ np.linalg.inv(fish.K).T)[:, None, :2]
    np.testing.assert_allclose(cv2.fisheye.distortPoints(src_norm, fish.K, np.array(D)).reshape(-1, 2), q, atol=0.05)
    # a fisheye with D = 0 is still not a pinhole (r = f theta); the rig keeps its model
    again = Rig.from_dict(Rig([fish]).to_dict()).cameras[0]
    assert again.distortion_model == "equidistant" and again.D.tolist() == D
    with pytest.raises(RigError, match="'D' has 5 coefficients, distortion_model 'equidistant' takes 4"):
        Rig.from_dict({"cameras": [{**Rig([fish]).to_dict()["cameras"][0], "D": [0.1] * 5}]})


def test_recalibration_rebuilds_the_undistortion():
    cam = look_at("c", [2, 0, 1], TARGET, [0, 0, 1], 320, 240, 60)
    cam.D = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    uv = np.array([[20, 20], [300, 220]])
    before = ramp_lookup(cam, uv)
    D = np.array([0.05, 0.01, 0.0, 0.0])
    cam.set_intrinsics(cam.K, D, 320, 240, "equidistant")  # what a new camera_info brings
    norm = (np.hstack([uv, np.ones((2, 1))]) @ np.linalg.inv(cam.K).T)[:, None, :2]
    np.testing.assert_allclose(ramp_lookup(cam, uv), cv2.fisheye.distortPoints(norm, cam.K, D).reshape(-1, 2),
                               atol=0.05)
    assert np.abs(ramp_lookup(cam, uv) - before).max() > 1


# --- working volume and the command -----------------------------------------------------------------
def test_estimated_volume_is_what_the_cameras_see_together():
    cams = [look_at(f"c{i}", [3 * np.cos(a), 3 * np.sin(a), 1.5], TARGET, [0, 0, 1], 320, 240, 50)
            for i, a in enumerate(np.linspace(0, 2 * np.pi, 6, endpoint=False))]
    est = estimate_volume(cams)
    assert est.min_views == 5 and est.near == pytest.approx(0.3) and est.far == pytest.approx(12)

    def views(X):  # independently: in front, within depth, inside the image, by K [R | t]
        n = np.zeros(len(X), int)
        for c in cams:
            p = (X @ c.R.T + c.t) @ c.K.T
            z = p[:, 2]
            u, v = p[:, 0] / z, p[:, 1] / z
            n += (z >= est.near) & (z <= est.far) & (u > -0.5) & (u < c.width - 0.5) & (v > -0.5) & (v < c.height - 0.5)
        return n

    rng = np.random.default_rng(3)
    assert np.all(est.lo < TARGET - 0.4) and np.all(est.hi > TARGET + 0.4)  # the object in the middle is inside
    assert np.all(est.hi - est.lo < 6)  # and the box stays inside the ring of cameras
    X = rng.uniform(est.lo - 3, est.hi + 3, (200000, 3))
    outside = ~np.all((X >= est.lo) & (X <= est.hi), axis=1)
    assert (views(X[outside]) >= 5).mean() < 1e-4  # nothing seen by 5 of 6 lies outside the box
    inside = rng.uniform(est.lo, est.hi, (20000, 3))
    assert (views(inside) >= 5).mean() > 0.3
    with pytest.raises(CalibrationError, match="give it \\(--volume\\)"):
        estimate_volume(cams[:1])
    # two pairs looking at two places 8 apart: no point is seen by 3 of the 4, so pairs count
    pairs = [look_at(f"p{i}", eye, tgt, [0, 0, 1], 160, 120, 30) for i, (eye, tgt) in enumerate(
        [([-1, -3, 0], [0, 0, 0]), ([1, -3, 0], [0, 0, 0]), ([7, 3, 0], [8, 0, 0]), ([9, 3, 0], [8, 0, 0])])]
    est = estimate_volume(pairs)
    assert est.min_views == 2 and np.all(est.lo < [-0.2, -0.2, -0.2]) and np.all(est.hi > [8.2, 0.2, 0.2])


def test_cli_import_calibration(tmp_path, capsys):
    truth = truth_rig()
    src = write_camchain(tmp_path / "camchain.yaml", truth)
    out = tmp_path / "rig.yaml"
    assert main(["import-calibration", "kalibr", str(src), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "3 camera(s) from kalibr" in printed and "cam1: 752x480" in printed and "distortion equidistant" in printed
    assert "(estimated: the box of the points seen by at least 3 cameras" in printed
    rig = Rig.load(out)
    assert rig.volume is not None and [c.image_topic for c in rig.cameras] == [f"/cam{i}/image_raw" for i in range(3)]
    # an existing output is refused without --overwrite, in one line
    assert main(["import-calibration", "kalibr", str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"voxel-carving import-calibration: error: {out}: exists (choose another name or give --overwrite)"
    # a given volume and world transform: the original projections, and the box as given
    T_w_c0 = np.linalg.inv(T_cam_world(truth[0]))
    assert main(["import-calibration", "kalibr", str(src), "-o", str(out), "--overwrite", "--volume",
                 "-1", "-1", "0", "1", "1", "1.5", "--world-transform", *map(f, T_w_c0.ravel())]) == 0
    assert "(given (--volume))" in capsys.readouterr().out
    rig = Rig.load(out)
    for cam, t in zip(rig.cameras, truth):
        assert_same_projection(cam, t)
    np.testing.assert_allclose(np.concatenate(rig.volume), [-1, -1, 0, 1, 1, 1.5])
    # a 6-decimal rotation in a source is noted by camera
    write_camchain(tmp_path / "rounded.yaml", truth, rotation_rows=np.round(
        (T_cam_world(truth[1]) @ np.linalg.inv(T_cam_world(truth[0])))[:3, :3], 6))
    assert main(["import-calibration", "kalibr", str(tmp_path / "rounded.yaml"), "-o", str(tmp_path / "r2.yaml")]) == 0
    notes = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("note: ")]
    assert len(notes) == 1 and "camera 'cam1': rotation re-orthonormalised (largest entry change" in notes[0]


def test_import_calibration_never_writes_over_a_referenced_file(tmp_path, capsys):
    """A rig file given as SRC makes its cameras' calibration files inputs too: -o onto one is refused,
    also with --overwrite (it would replace the camchain the rig reads)."""
    from voxel_carving_ros.cli import main

    truth = truth_rig()
    write_camchain(tmp_path / "camchain.yaml", truth)
    before = (tmp_path / "camchain.yaml").read_text()
    (tmp_path / "ref.yaml").write_text(yaml.safe_dump({"cameras": [
        {"name": "left", "calibration": {"format": "kalibr", "file": "camchain.yaml", "camera": "cam0"}}]}))
    assert main(["import-calibration", "kalibr", str(tmp_path / "ref.yaml"), "-o", str(tmp_path / "camchain.yaml"),
                 "--overwrite"]) == 2
    assert "is the input" in capsys.readouterr().err
    assert (tmp_path / "camchain.yaml").read_text() == before

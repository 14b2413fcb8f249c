"""Other tools' calibration files -> Cameras, and the working volume the cameras see together.

    read_kalibr(camchain.yaml)       Kalibr camera chain: cam0..camN, T_cn_cnm1 chain, rostopic
    read_camera_info(file|folder)    ROS camera_info YAML (camera_calibration_parsers), no pose
    read_opencv(file|folder)         OpenCV FileStorage YAML/XML: camera_matrix, distortion_coefficients[, R, T]
                                     (or CameraMatrix, DistortionCoeffs, Rotation, Translation)
    read_colmap(folder)              COLMAP text model: cameras.txt, images.txt
    estimate_volume(cameras)         the box the cameras see together

Every reader converts to our conventions (OpenCV/ROS): x_cam = R x_world + t, pixel centres at
integer coordinates, D as OpenCV orders it. Its errors name the file (and line or camera) and say
what was expected. Rotations within rig.ROTATION_TOL of orthonormal are re-orthonormalised and the
change kept in Calibration.rotation_corrections.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import yaml

from .camera import Camera
from .errors import InputError
from .rig import REPORT_TOL, Rig, RigError, _numbers, orthonormalise

FORMATS = ("kalibr", "camera-info", "opencv", "colmap")
MULTI_CAMERA_FORMATS = ("kalibr", "colmap")  # the others hold one camera per file


class CalibrationError(InputError):
    """A calibration file that does not follow its tool's format (or holds what we cannot use)."""


@dataclass
class Calibration:
    """The cameras one source holds. Cameras in `unposed` carry a placeholder pose (the file has none)."""

    source: str
    cameras: list[Camera]
    unposed: set[str] = field(default_factory=set)
    rotation_corrections: dict[str, float] = field(default_factory=dict)  # camera -> largest entry change
    aliases: dict[str, str] = field(default_factory=dict)  # another name of a camera (COLMAP image NAME)

    def camera(self, name: str) -> Camera:
        name = self.aliases.get(name, name)
        for c in self.cameras:
            if c.name == name:
                return c
        names = ", ".join(c.name for c in self.cameras)
        raise CalibrationError(f"{self.source}: no camera '{name}' (cameras: {names})")


def read_calibration(fmt: str, path) -> Calibration:
    """Read `path` in format `fmt` (one of FORMATS)."""
    readers = {"kalibr": read_kalibr, "camera-info": read_camera_info, "opencv": read_opencv, "colmap": read_colmap}
    if fmt not in readers:
        raise CalibrationError(f"format '{fmt}': expected one of {', '.join(FORMATS)}")
    return readers[fmt](path)


# --- shared checks ---------------------------------------------------------------------------------
def _nums(value, n: int, where: str, key: str) -> np.ndarray:
    try:
        return _numbers(value, n, where, key)
    except RigError as e:
        raise CalibrationError(str(e)) from None


def _rotation(R, where: str, key: str, name: str, corrections: dict) -> np.ndarray:
    try:
        R, change = orthonormalise(R, where, key)
    except RigError as e:
        raise CalibrationError(str(e)) from None
    if change > REPORT_TOL:
        corrections[name] = max(change, corrections.get(name, 0.0))
    return R


def _size(w, h, where: str) -> tuple[int, int]:
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or v <= 0 for v in (w, h)):
        raise CalibrationError(f"{where}: image size {w!r} x {h!r}, expected two positive integers")
    return int(w), int(h)


def _check_K(K: np.ndarray, where: str) -> np.ndarray:
    if K[0, 0] <= 0 or K[1, 1] <= 0 or np.abs(K[2] - [0, 0, 1]).max() > 1e-9 or abs(K[1, 0]) > 1e-9:
        raise CalibrationError(f"{where}: camera matrix {K.ravel().tolist()} is not [fx s cx; 0 fy cy; 0 0 1] "
                               f"with fx, fy > 0")
    return K


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read ({e.strerror})") from None
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        from .params import yaml_problem

        at, what = yaml_problem(e)
        raise CalibrationError(f"{path}{':' + at if at else ''}: not valid YAML: {what} (an OpenCV FileStorage file? "
                               f"use the opencv format)") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{path}: expected a YAML mapping, got {type(data).__name__}")
    return data


def _files(path, patterns: tuple[str, ...], what: str) -> list[Path]:
    """The file itself, or every file matching `patterns` in the folder."""
    path = Path(path)
    if path.is_dir():
        found = sorted(p for pat in patterns for p in path.glob(pat))
        if not found:
            raise CalibrationError(f"{path}: no {what} files ({', '.join(patterns)}) in this folder")
        return found
    if not path.is_file():
        raise CalibrationError(f"{path}: {what} file or folder not found")
    return [path]


# --- Kalibr ------------------------------------------------------------------------------------------
# Layout: Kalibr wiki "Yaml formats" (camchain.yaml) and kalibr_common/ConfigReader.py
# (CameraParameters, CameraChainParameters): camN: {camera_model, intrinsics [fu fv pu pv],
# distortion_model radtan|equidistant|none, distortion_coeffs (4, 4, 0), resolution [w, h], rostopic,
# T_cn_cnm1 (n >= 1: 4x4 rows, "takes cam(n-1) to cam(n) coordinates")}, plus keys we do not use
# (T_cam_imu, timeshift_cam_imu, cam_overlaps). radtan is OpenCV's k1 k2 p1 p2 and equidistant
# cv2.fisheye's k1..k4 (aslam_cameras RadialTangentialDistortion, EquidistantDistortion); pixels
# follow OpenCV's convention.
_KALIBR_MODELS = {"radtan": ("plumb_bob", 4), "equidistant": ("equidistant", 4), "none": ("plumb_bob", 0)}


def read_kalibr(path) -> Calibration:
    """Cameras cam0..camN of a Kalibr camchain.yaml; the world is cam0's frame; rostopic -> image_topic."""
    path = Path(path)
    data = _read_yaml(path)
    names = [k for k in data if isinstance(k, str) and k.startswith("cam") and k[3:].isdigit()]
    if not names:
        raise CalibrationError(f"{path}: no cam0..camN entries (expected a Kalibr camchain.yaml)")
    if sorted(int(n[3:]) for n in names) != list(range(len(names))):
        raise CalibrationError(f"{path}: cameras {', '.join(sorted(names))} are not cam0..cam{len(names) - 1}")
    cams, corrections = [], {}
    T_cam_world = np.eye(4)  # cam0's frame is the world
    for i in range(len(names)):
        name = f"cam{i}"
        c, where = data[name], f"{path}: {name}"
        if not isinstance(c, dict):
            raise CalibrationError(f"{where}: expected a mapping of camera parameters")
        missing = [k for k in ("camera_model", "intrinsics", "distortion_model", "distortion_coeffs", "resolution")
                   if k not in c] + (["T_cn_cnm1"] if i and "T_cn_cnm1" not in c else [])
        if missing:
            raise CalibrationError(f"{where}: missing {', '.join(missing)}")
        if c["camera_model"] != "pinhole":
            raise CalibrationError(f"{where}: camera_model '{c['camera_model']}' is not supported (pinhole only)")
        fu, fv, pu, pv = _nums(c["intrinsics"], 4, where, "intrinsics")
        if c["distortion_model"] not in _KALIBR_MODELS:
            raise CalibrationError(f"{where}: distortion_model '{c['distortion_model']}' is not supported "
                                   f"(expected {', '.join(_KALIBR_MODELS)})")
        model, n = _KALIBR_MODELS[c["distortion_model"]]
        D = _nums(c["distortion_coeffs"] or [], n, where, "distortion_coeffs")
        res = c["resolution"]
        if not isinstance(res, list) or len(res) != 2:
            raise CalibrationError(f"{where}: resolution must be [width, height], got {res!r}")
        w, h = _size(*res, where)
        if i:
            T = _nums(list(itertools.chain.from_iterable(_rows(c["T_cn_cnm1"], where))), 16, where,
                      "T_cn_cnm1").reshape(4, 4)
            if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
                raise CalibrationError(f"{where}: T_cn_cnm1 last row must be [0, 0, 0, 1], got {T[3].tolist()}")
            T[:3, :3] = _rotation(T[:3, :3], where, "T_cn_cnm1", name, corrections)
            T_cam_world = T @ T_cam_world  # T_cn_c0 = T_cn_cnm1 T_cnm1_c0
        topic = c.get("rostopic")
        if topic is not None and (not isinstance(topic, str) or not topic):
            raise CalibrationError(f"{where}: rostopic must be a topic name, got {topic!r}")
        K = _check_K(np.array([[fu, 0, pu], [0, fv, pv], [0, 0, 1.0]]), where)
        cams.append(Camera(name=name, width=w, height=h, K=K, R=T_cam_world[:3, :3], t=T_cam_world[:3, 3], D=D,
                           distortion_model=model, image_topic=topic))
    return Calibration(str(path), cams, rotation_corrections=corrections)


def _rows(value, where: str) -> list:
    if not isinstance(value, list) or not all(isinstance(r, list) for r in value):
        raise CalibrationError(f"{where}: T_cn_cnm1 must be 4 rows of 4 numbers")
    return value


# --- ROS camera_info YAML ------------------------------------------------------------------------------
# Layout: camera_calibration_parsers (image_common), src/parse_yml.cpp writeCalibrationYml /
# readCalibrationYml, which camera_info_manager and camera_calibration's ost.yaml use: image_width,
# image_height, camera_name, camera_matrix / distortion_coefficients / rectification_matrix /
# projection_matrix as {rows, cols, data}, distortion_model (absent: plumb_bob, as the parser
# assumes), optional binning_x, binning_y and roi {x_offset, y_offset, height, width, do_rectify}.
_CAMERA_INFO_MODELS = {"plumb_bob": (0, 5), "rational_polynomial": (8,), "equidistant": (4,), "": (0,)}


@dataclass
class Intrinsics:
    """What a CameraInfo tells, as image_geometry reads it: K, D, size, model, R, P of the images sent."""

    K: np.ndarray
    D: np.ndarray
    width: int
    height: int
    distortion_model: str
    R: np.ndarray
    P: np.ndarray


def camera_info_intrinsics(what: str, *, width, height, K, D, distortion_model: str, R=None, P=None,
                           binning_x: int = 0, binning_y: int = 0, roi=(0, 0, 0, 0)) -> Intrinsics:
    """The intrinsics of the images a CameraInfo describes. Binning and ROI as image_geometry's
    PinholeCameraModel::fromCameraInfo applies them (vision_opencv, pinhole_camera_model.cpp):
    binning 0 means 1, an all-zero roi (x_offset, y_offset, width, height) the full image; the
    principal point moves by the ROI offset, then row 0 of K and P is divided by binning_x and row 1
    by binning_y; the images are roi.width / binning_x by roi.height / binning_y (reducedResolution).
    (With pixel centres at integers, exact binning gives cx' = (cx - x_offset + 0.5) / b - 0.5; image_geometry
    divides, (b - 1) / 2b px apart: we keep its reading, so that ROS tools and we agree.)"""
    w, h = int(width), int(height)
    if w <= 0 or h <= 0:
        raise CalibrationError(f"{what}: camera_info size is {w}x{h}, expected width and height > 0")
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(f"{what}: camera_info K {K.ravel().tolist()} is not calibrated, expected finite with"
                               " fx > 0 and fy > 0")
    model = distortion_model
    D = np.asarray(D, dtype=np.float64).reshape(-1)
    if model not in _CAMERA_INFO_MODELS:
        raise CalibrationError(f"{what}: unknown distortion_model '{model}', expected plumb_bob, rational_polynomial,"
                               " equidistant or '' with empty d")
    if D.size not in _CAMERA_INFO_MODELS[model]:
        raise CalibrationError(f"{what}: distortion_model '{model}' has {D.size} coefficients in d, expected "
                               f"{' or '.join(map(str, _CAMERA_INFO_MODELS[model]))}")
    if not np.all(np.isfinite(D)):
        raise CalibrationError(f"{what}: camera_info d {D.tolist()} has non-finite values")
    R = np.eye(3) if R is None or not np.any(R) else np.asarray(R, dtype=np.float64).reshape(3, 3)
    if P is None or not np.any(P):
        P = np.hstack([K, np.zeros((3, 1))])
    P = np.asarray(P, dtype=np.float64).reshape(3, 4)
    bx, by = max(1, int(binning_x)), max(1, int(binning_y))
    x0, y0, rw, rh = (int(v) for v in roi)
    if (x0, y0, rw, rh) == (0, 0, 0, 0):
        rw, rh = w, h
    if rw <= 0 or rh <= 0 or x0 < 0 or y0 < 0 or x0 + rw > w or y0 + rh > h:
        raise CalibrationError(f"{what}: roi x_offset {x0}, y_offset {y0}, width {rw}, height {rh} is not inside "
                               f"the {w}x{h} image")
    if rw // bx == 0 or rh // by == 0:
        raise CalibrationError(f"{what}: binning {bx}x{by} leaves no pixel of the {rw}x{rh} roi")
    A = np.array([[1.0 / bx, 0, -x0 / bx], [0, 1.0 / by, -y0 / by], [0, 0, 1]])  # full -> sent pixel
    return Intrinsics(A @ K, D, rw // bx, rh // by, model or "plumb_bob", R, A @ P)


def _yaml_matrix(d: dict, key: str, shape, where: str, required: bool = True) -> np.ndarray | None:
    node = d.get(key)
    if node is None:
        if required:
            raise CalibrationError(f"{where}: missing {key}")
        return None
    if not isinstance(node, dict) or not {"rows", "cols", "data"} <= set(node):
        raise CalibrationError(f"{where}: {key} must be {{rows, cols, data}}")
    rows, cols = _count(node["rows"], where, f"{key}.rows"), _count(node["cols"], where, f"{key}.cols")
    data = _nums(node["data"] or [], rows * cols, where, f"{key}.data")
    if shape is not None and (rows, cols) != shape:
        raise CalibrationError(f"{where}: {key} is {rows}x{cols}, expected {shape[0]}x{shape[1]}")
    return data.reshape(rows, cols)


def read_camera_info(path) -> Calibration:
    """camera_info YAML files (one, or every *.yaml/*.yml of a folder): one camera each, named by
    camera_name (the file stem when absent or repeated), unposed."""
    cams, files = [], _files(path, ("*.yaml", "*.yml"), "camera_info YAML")
    for f in files:
        d = _read_yaml(f)
        where = str(f)
        missing = [k for k in ("image_width", "image_height", "camera_matrix", "distortion_coefficients") if k not in d]
        if missing:
            raise CalibrationError(f"{where}: missing {', '.join(missing)} (expected a camera_info YAML as "
                                   f"camera_calibration writes it)")
        D = _yaml_matrix(d, "distortion_coefficients", None, where)
        roi = d.get("roi") or {}
        if not isinstance(roi, dict):
            raise CalibrationError(f"{where}: roi must be {{x_offset, y_offset, height, width}}")
        ints = {k: _count(d.get(k), where, k) for k in ("image_width", "image_height", "binning_x", "binning_y")}
        info = camera_info_intrinsics(
            where, width=ints["image_width"], height=ints["image_height"],
            K=_yaml_matrix(d, "camera_matrix", (3, 3), where), D=D,
            distortion_model=d.get("distortion_model", "plumb_bob"),
            R=_yaml_matrix(d, "rectification_matrix", (3, 3), where, required=False),
            P=_yaml_matrix(d, "projection_matrix", (3, 4), where, required=False),
            binning_x=ints["binning_x"], binning_y=ints["binning_y"],
            roi=tuple(_count(roi.get(k), where, f"roi.{k}") for k in ("x_offset", "y_offset", "width", "height")))
        name = d.get("camera_name")
        name = name if isinstance(name, str) and name and name != "unknown" else f.stem
        cams.append(Camera(name=name, width=info.width, height=info.height, K=_check_K(info.K, where), R=np.eye(3),
                           t=np.zeros(3), D=info.D, distortion_model=info.distortion_model,
                           rectification=info.R, rectified_projection=info.P))
    _unique_names(cams, [f.stem for f in files])
    return Calibration(str(path), cams, unposed={c.name for c in cams})


def _count(value, where: str, key: str) -> int:
    """A non-negative integer field (absent: 0)."""
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise CalibrationError(f"{where}: {key} must be a non-negative integer, got {value!r}")
    return value


def _unique_names(cams: list[Camera], stems: list[str]) -> None:
    """Cameras whose name repeats take their file stem instead."""
    names = [c.name for c in cams]
    for c, stem in zip(cams, stems):
        if names.count(c.name) > 1:
            c.name = stem


# --- OpenCV FileStorage --------------------------------------------------------------------------------
# Layout: OpenCV's calibration tutorial (samples/cpp/tutorial_code/calib3d/camera_calibration/
# camera_calibration.cpp, saveCameraParams): image_width, image_height, fisheye_model (0/1),
# camera_matrix (3x3 opencv-matrix), distortion_coefficients (4/5/8 x 1; 4 = cv2.fisheye's k1..k4
# when fisheye_model is 1), written by cv::FileStorage as YAML (%YAML:1.0, !!opencv-matrix) or XML.
# We also read an optional distortion_model string, and R (3x3, or a 3x1 Rodrigues vector) with T
# (3x1): the camera's pose, x_cam = R x_world + T as calibrateCamera's rvec/tvec.
# the node names each key goes by: OpenCV's calibration sample (camera_calibration.cpp) writes the
# first; hand-written course and lab code often the second (Utrecht INFOMCV's config.xml)
OPENCV_KEYS = {"camera_matrix": ("camera_matrix", "CameraMatrix"),
               "distortion_coefficients": ("distortion_coefficients", "DistortionCoeffs"),
               "R": ("R", "Rotation"), "T": ("T", "Translation")}


def read_opencv(path, size: tuple[int, int] | None = None, scale: float = 1.0, name: str | None = None) -> Calibration:
    """OpenCV FileStorage files (one, or every .yml/.yaml/.xml of a folder): one camera each, named
    by the file stem (or `name`, for one file); posed where the file has R and T. `size` (width,
    height): the images', where the file has no image_width/image_height; `scale`: metres per unit
    of its T (0.001 for millimetres)."""
    cams, unposed, corrections = [], set(), {}
    for f in _files(path, ("*.yml", "*.yaml", "*.xml"), "OpenCV FileStorage"):
        cam, posed = _read_opencv_file(f, corrections, size, scale, name)
        cams.append(cam)
        if not posed:
            unposed.add(cam.name)
    return Calibration(str(path), cams, unposed, corrections)


def _read_opencv_file(f: Path, corrections: dict, size=None, scale: float = 1.0,
                      name: str | None = None) -> tuple[Camera, bool]:
    where = str(f)
    try:
        fs = cv2.FileStorage(str(f), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:  # the Python binding wraps a parse error's cv2.error in SystemError
        cause = e if isinstance(e, cv2.error) else e.__cause__
        if not isinstance(cause, cv2.error):
            raise
        raise CalibrationError(f"{where}: not a readable OpenCV FileStorage file ({cause.err})") from None
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{where}: not a readable OpenCV FileStorage file")

        def node_of(key):
            """The file's node for `key` under any of its names (an empty node when none is there)."""
            for k in OPENCV_KEYS.get(key, (key,)):
                node = fs.getNode(k)
                if not node.empty():
                    return k, node
            return key, node

        def mat(key):
            key, node = node_of(key)
            if node.empty() or node.isNone():
                return None
            try:
                m = node.mat() if node.isMap() else None
            except cv2.error:
                m = None
            if m is None:
                raise CalibrationError(f"{where}: {key} is not a matrix (expected an opencv-matrix; a ROS camera_info "
                                       f"YAML? use the camera-info format)")
            return m.astype(np.float64)

        def number(key):
            node = fs.getNode(key)
            if node.empty() or node.isNone():
                return None
            if not (node.isInt() or node.isReal()):
                raise CalibrationError(f"{where}: {key} must be a number")
            return node.real()

        needed = ("camera_matrix",) + (() if size is not None else ("image_width", "image_height"))
        missing = [k for k in needed if node_of(k)[1].empty()]
        if missing:
            raise CalibrationError(f"{where}: missing {', '.join(missing)} (expected camera_matrix or CameraMatrix, "
                                   f"distortion_coefficients or DistortionCoeffs, image_width, image_height)")
        if fs.getNode("image_width").empty() or fs.getNode("image_height").empty():
            w, h = size
        else:
            w, h = _size(number("image_width"), number("image_height"), where)
            if size is not None and (w, h) != tuple(size):
                raise CalibrationError(f"{where}: image_width x image_height {w}x{h}, but the images are "
                                       f"{size[0]}x{size[1]}")
        K = mat("camera_matrix")
        if K.shape != (3, 3):
            raise CalibrationError(f"{where}: camera_matrix is {K.shape[0]}x{K.shape[1]}, expected 3x3")
        D = mat("distortion_coefficients")
        D = np.zeros(0) if D is None else D.ravel()
        model_node = fs.getNode("distortion_model")
        model = model_node.string() if not model_node.empty() else None
        if model is None:
            model = "rational_polynomial" if D.size == 8 else "plumb_bob"
            model = "equidistant" if number("fisheye_model") else model
        allowed = {"plumb_bob": (0, 4, 5), "rational_polynomial": (8,), "equidistant": (4,)}
        if model not in allowed:
            raise CalibrationError(f"{where}: distortion_model '{model}' is not supported "
                                   f"(expected {', '.join(allowed)})")
        if D.size not in allowed[model]:
            raise CalibrationError(f"{where}: distortion_coefficients has {D.size} values, {model} takes "
                                   f"{' or '.join(map(str, allowed[model]))}")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
            raise CalibrationError(f"{where}: non-finite camera_matrix or distortion_coefficients")
        R, T = mat("R"), mat("T")
    finally:
        fs.release()
    if (R is None) != (T is None):
        raise CalibrationError(f"{where}: has {'R' if T is None else 'T'} without {'T' if T is None else 'R'} "
                               f"(the pose needs both)")
    name = name or f.stem
    if R is None:
        R, t = np.eye(3), np.zeros(3)
    else:
        if R.size == 3:
            R = cv2.Rodrigues(R.reshape(3, 1))[0]
        elif R.shape != (3, 3):
            raise CalibrationError(f"{where}: R is {R.shape[0]}x{R.shape[1]}, expected 3x3 or a 3x1 rotation vector")
        if T.size != 3:
            raise CalibrationError(f"{where}: T has {T.size} values, expected 3")
        R, t = _rotation(R, where, "R", name, corrections), T.ravel() * scale
    cam = Camera(name=name, width=w, height=h, K=_check_K(K, where), R=R, t=t, D=D, distortion_model=model)
    return cam, T is not None


# --- COLMAP ----------------------------------------------------------------------------------------------
# Layout: COLMAP doc/format.rst "Text Format": cameras.txt lines CAMERA_ID MODEL WIDTH HEIGHT PARAMS[];
# images.txt two lines per image, IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME then the 2D points
# (possibly an empty line): the world -> camera rotation as a Hamilton quaternion and translation,
# camera axes x right, y down, z forward (ours). Parameter lists: src/colmap/sensor/models.h
# (params_info). Pixels: doc/cameras.rst and faq.rst: the centre of the top-left pixel is (0.5, 0.5),
# so cx_opencv = cx_colmap - 0.5 (and cy); focal lengths and distortion are unchanged.
# -> (fx, fy, cx, cy, D, model) from PARAMS
_COLMAP_MODELS = {
    "SIMPLE_PINHOLE": (3, lambda p: (p[0], p[0], p[1], p[2], [], "plumb_bob")),
    "PINHOLE": (4, lambda p: (p[0], p[1], p[2], p[3], [], "plumb_bob")),
    "SIMPLE_RADIAL": (4, lambda p: (p[0], p[0], p[1], p[2], [p[3], 0, 0, 0, 0], "plumb_bob")),
    "RADIAL": (5, lambda p: (p[0], p[0], p[1], p[2], [p[3], p[4], 0, 0, 0], "plumb_bob")),
    "OPENCV": (8, lambda p: (p[0], p[1], p[2], p[3], list(p[4:8]), "plumb_bob")),
    "FULL_OPENCV": (12, lambda p: (p[0], p[1], p[2], p[3], list(p[4:12]), "rational_polynomial")),
    "OPENCV_FISHEYE": (8, lambda p: (p[0], p[1], p[2], p[3], list(p[4:8]), "equidistant")),
}


def _data_lines(path: Path) -> list[tuple[int, str]]:
    try:
        text = path.read_text()
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError:
        raise CalibrationError(f"{path}: not a text file (a binary model? convert it with "
                               f"colmap model_converter --output_type TXT)") from None
    return [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if not ln.lstrip().startswith("#")]


def _colmap_floats(tokens, path, no) -> list[float]:
    try:
        return [float(v) for v in tokens]
    except ValueError:
        raise CalibrationError(f"{path}:{no}: expected numbers, got {' '.join(tokens)!r}") from None


def read_colmap(folder) -> Calibration:
    """One camera per image of a COLMAP text model (a static rig), named by the image NAME's stem (its
    folder where stems repeat: cam0/0000.png -> cam0); the world is the model's (scale as SfM gives it)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: COLMAP model folder not found")
    cam_file, img_file = folder / "cameras.txt", folder / "images.txt"
    for f in (cam_file, img_file):
        if not f.is_file():
            binary = f.with_suffix(".bin").is_file()
            raise CalibrationError(f"{f}: not found" + (" (only the binary model is there: convert it with colmap "
                                                        "model_converter --output_type TXT)" if binary else ""))
    intrinsics = {}
    for no, ln in _data_lines(cam_file):
        tok = ln.split()
        if not tok:
            continue
        if len(tok) < 4:
            raise CalibrationError(f"{cam_file}:{no}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")
        cid, model = tok[0], tok[1]
        if model not in _COLMAP_MODELS:
            raise CalibrationError(f"{cam_file}:{no}: camera model {model} is not supported (expected "
                                   f"{', '.join(_COLMAP_MODELS)})")
        n, convert = _COLMAP_MODELS[model]
        vals = _colmap_floats(tok[2:], cam_file, no)
        if len(vals) != 2 + n:
            raise CalibrationError(f"{cam_file}:{no}: {model} takes {n} parameters, got {len(vals) - 2}")
        w, h = _size(vals[0], vals[1], f"{cam_file}:{no}")
        fx, fy, cx, cy, D, dmodel = convert(vals[2:])
        K = _check_K(np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1.0]]), f"{cam_file}:{no}")
        intrinsics[cid] = (w, h, K, np.array(D, dtype=np.float64), dmodel)
    images, expect_image = [], True
    for no, ln in _data_lines(img_file):
        tok = ln.split()
        if not expect_image:  # the POINTS2D line of the image before (may be empty)
            expect_image = True
            continue
        if not tok:
            continue
        if len(tok) < 10:
            raise CalibrationError(f"{img_file}:{no}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        q, t = np.array(_colmap_floats(tok[1:5], img_file, no)), np.array(_colmap_floats(tok[5:8], img_file, no))
        if tok[8] not in intrinsics:
            raise CalibrationError(f"{img_file}:{no}: CAMERA_ID {tok[8]} is not in {cam_file.name}")
        if not 0.5 < np.linalg.norm(q) < 2.0:
            raise CalibrationError(f"{img_file}:{no}: quaternion {q.tolist()} is not a rotation (norm "
                                   f"{np.linalg.norm(q):.3g}, expected 1)")
        images.append((no, " ".join(tok[9:]), _quaternion_matrix(q / np.linalg.norm(q)), t, intrinsics[tok[8]]))
        expect_image = False
    if not images:
        raise CalibrationError(f"{img_file}: no images")
    names = _colmap_names([name for _, name, *_ in images], img_file)
    cams = [Camera(name=n, width=w, height=h, K=K, R=R, t=t, D=D, distortion_model=m)
            for n, (_, _, R, t, (w, h, K, D, m)) in zip(names, images)]
    return Calibration(str(folder), cams, aliases={img[1]: n for n, img in zip(names, images) if img[1] != n})


def _quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit Hamilton quaternion (w, x, y, z), the convention COLMAP and Eigen use."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _colmap_names(names: list[str], img_file: Path) -> list[str]:
    stems = [Path(n).stem for n in names]
    if len(set(stems)) == len(stems):
        return stems
    folders = [Path(n).parent.name for n in names]
    if all(folders) and len(set(folders)) == len(folders):
        return folders
    dup = next(n for n in names if names.count(n) > 1 or stems.count(Path(n).stem) > 1)
    raise CalibrationError(f"{img_file}: image names repeat ({dup}): expected one image per camera of a static rig")


# --- world frame ---------------------------------------------------------------------------------------
def transform_world(cal: Calibration, T_world_source, where: str = "world transform") -> None:
    """Re-express every camera's pose in a new world, given the source frame's pose in it (4x4, row-major:
    x_world = T x_source). For Kalibr the source frame is cam0's."""
    T = _nums(list(np.asarray(T_world_source, dtype=np.float64).ravel()), 16, where, "T_world_source").reshape(4, 4)
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise CalibrationError(f"{where}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R_ws = _rotation(T[:3, :3], where, "rotation", "world", {})
    for c in cal.cameras:  # x_cam = R x_source + t and x_source = R_ws^T (x_world - t_ws)
        c.R, c.t = c.R @ R_ws.T, c.t - c.R @ R_ws.T @ T[:3, 3]


# --- building a rig ------------------------------------------------------------------------------------
def load_rig(fmt: str, src, T_world_source=None) -> Rig:
    """The rig (frame `world`, no volume) of a source. SRC may instead be a rig file whose cameras
    reference sources (the way to give camera_info files their poses): its cameras, resolved."""
    src = Path(src)
    if src.is_file() and src.suffix in (".yaml", ".yml") and _is_rig_file(src):
        rig = Rig.load(src)
        if T_world_source is not None:
            transform_world(Calibration(str(src), rig.cameras), T_world_source)
        return rig
    cal = read_calibration(fmt, src)
    if cal.unposed:
        raise CalibrationError(f"{src}: camera(s) {', '.join(sorted(cal.unposed))} have no pose in a {fmt} file: "
                               f"write a rig file referencing each (calibration: {{format: {fmt}, file: ...}}) with "
                               f"R and t or T_world_camera beside it, and import that")
    if T_world_source is not None:
        transform_world(cal, T_world_source)
    seen = set()
    for c in cal.cameras:
        if c.name in seen:
            raise CalibrationError(f"{src}: two cameras are named '{c.name}'")
        seen.add(c.name)
    return Rig(cal.cameras, "world", None, str(src), dict(cal.rotation_corrections))


def _is_rig_file(path: Path) -> bool:
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError):
        return False  # e.g. an OpenCV %YAML:1.0 file
    return isinstance(data, dict) and "cameras" in data


# --- working volume -------------------------------------------------------------------------------------
class VolumeEstimate(NamedTuple):
    lo: np.ndarray
    hi: np.ndarray
    min_views: int  # a point counts when at least this many cameras see it
    near: float  # ... at a depth from near to far in each of them
    far: float

    def describe(self) -> str:
        return (f"the box of the points seen by at least {self.min_views} cameras at {self.near:.3g} to "
                f"{self.far:.3g} in front of them")


def estimate_volume(cameras: list[Camera], samples: int = 48) -> VolumeEstimate:
    """The box the cameras see together. Rig size s = the largest distance between two camera centres;
    a point counts when it falls inside the (undistorted) image of N cameras at a depth from s/20 to
    2 s in each: N is all of them for up to 3 cameras, all but one beyond (fewer, down to 2, only when
    no point is seen by that many). The box bounds the counted points of a grid of samples^3 over the
    cameras' reach (refined once on a grid over the first box), padded by one grid step."""
    C = len(cameras)
    centres = np.array([c.centre for c in cameras])
    size = max((np.linalg.norm(a - b) for a, b in itertools.combinations(centres, 2)), default=0.0)
    if C < 2 or size <= 0:
        raise CalibrationError(f"cannot estimate the working volume of {C} camera position(s) (it needs two "
                               f"cameras apart): give it (--volume)")
    near, far = size / 20, 2 * size
    need = C if C <= 3 else C - 1
    lo, hi = centres.min(0) - far, centres.max(0) + far
    for first in (True, False):
        step = (hi - lo) / samples
        axes = [lo[i] + (np.arange(samples) + 0.5) * step[i] for i in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        count = np.zeros(len(pts), np.int32)
        for c in cameras:
            z = pts @ c.R[2] + c.t[2]
            count += c.pixel_of(pts)[2] & (z >= near) & (z <= far)
        while first and need > 2 and not np.any(count >= need):
            need -= 1
        seen = pts[count >= need]
        if not len(seen):
            raise CalibrationError(f"the cameras see no common region (no point in view of {need} of {C} cameras "
                                   f"at {near:.3g} to {far:.3g}): give the working volume (--volume)")
        lo, hi = seen.min(0) - step, seen.max(0) + step
    return VolumeEstimate(lo, hi, need, near, far)

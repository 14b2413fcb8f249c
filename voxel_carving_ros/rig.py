"""Rig file (YAML): the cameras of a capture, their calibration and the default working volume.

The format is a contract shared by the CLI, the node and users' files; see README "Rig file".
Every error names the file, the camera and the field, and says what was expected.

A camera's lens: `D` with `distortion_model` plumb_bob (4 or 5 coefficients k1 k2 p1 p2 [k3]; the
default), rational_polynomial (8; the default for 8) or equidistant (fisheye, 4: k1 k2 k3 k4).

A camera may take its calibration from another tool's file instead of K/D/width/height:

    - name: left
      calibration: {format: kalibr, file: camchain.yaml, camera: cam0}
      T_world_camera: [...]        # or R and t; optional where the source has a pose
      image_topic: /left/image_raw # optional; overrides the source's topic (Kalibr rostopic)

`format` is kalibr, camera-info, opencv or colmap (calibration.py says what each reads); `file` is
relative to the rig file (colmap: the folder holding cameras.txt and images.txt); `camera` names the
camera in a file of several (kalibr: cam0..camN; colmap: the image NAME or its camera name) and is
refused for the one-camera formats. The pose beside the reference wins; without one the source's is
used (Kalibr: cam0's frame is the world; opencv: its R and T; colmap: images.txt), and a camera-info
file, which has none, is refused. K, D, P, width, height and distortion_model beside it are refused.
Rotations (R, T_world_camera, and those the sources hold) within ROTATION_TOL of orthonormal are
re-orthonormalised (rounded decimals) and the change is kept in Rig.rotation_corrections; those
orthonormal to float precision are kept as given, so that reading a rig written again changes nothing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from .camera import Camera
from .errors import InputError

# max |R R^T - I| accepted, and re-orthonormalised (SVD): rotations printed to 6 decimals deviate by
# about 1e-6; a matrix beyond 1e-3 is not a rounded rotation but a different matrix.
ROTATION_TOL = 1e-3
REPORT_TOL = 1e-10  # a re-orthonormalisation changing an entry by more than this is reported (not float noise)
FLOAT_ORTHONORMAL = 1e-12  # max |R R^T - I| of a rotation taken as it is (float rounding, not decimals)
_TOP_KEYS = {"frame_id", "volume", "cameras"}
_CAMERA_KEYS = {
    "name", "width", "height", "K", "D", "distortion_model", "R", "t", "T_world_camera", "P",
    "image_topic", "camera_info_topic", "mask_topic", "calibration",
}
_INTRINSIC_KEYS = ("K", "P", "width", "height", "D", "distortion_model")
_CALIBRATION_KEYS = {"format", "file", "camera"}
_N_COEFFS = {"plumb_bob": (4, 5), "rational_polynomial": (8,), "equidistant": (4,)}
_TOPIC_KEYS = ("image_topic", "camera_info_topic", "mask_topic")


class RigError(InputError):
    """A rig file or rig dictionary that does not follow the format."""


@dataclass
class Rig:
    """Cameras in one world frame, with an optional default working volume (min, max)."""

    cameras: list[Camera]
    frame_id: str = "world"
    volume: tuple[np.ndarray, np.ndarray] | None = None
    source: str = field(default="<rig>", compare=False)
    # camera -> largest change of a rotation entry when it was re-orthonormalised (above REPORT_TOL)
    rotation_corrections: dict[str, float] = field(default_factory=dict, compare=False)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise RigError(f"{self.source}: no camera named '{name}' (cameras: {', '.join(self.names)})")

    def subset(self, names) -> "Rig":
        """The rig restricted to the named cameras, in the order given."""
        return Rig([self.camera(n) for n in names], self.frame_id, self.volume, self.source)

    def notes(self) -> list[str]:
        """One line per camera whose rotation was re-orthonormalised, with the size of the change."""
        return [f"{self.source}: camera '{n}': rotation re-orthonormalised (largest entry change {c:.1e})"
                for n, c in self.rotation_corrections.items()]

    def projections(self) -> np.ndarray:
        """(C, 3, 4) float64 stack of pinhole projection matrices, the kernels' input."""
        return np.ascontiguousarray(np.stack([c.P for c in self.cameras]), dtype=np.float64)

    # --- (de)serialisation --------------------------------------------------------------------
    @classmethod
    def load(cls, path, require_intrinsics: bool = True) -> "Rig":
        from .params import yaml_problem

        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:  # a binary file (an image, a bag) given as the rig
            raise RigError(f"{path}: not a text file (byte {e.start} is not UTF-8); expected a YAML rig file") from None
        except OSError as e:
            raise RigError(f"{path}: cannot read rig file ({e.strerror})") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:  # one line: file:line:column, the problem
            where, problem = yaml_problem(e)
            raise RigError(f"{path}{':' + where if where else ''}: not valid YAML: {problem}") from None
        return cls.from_dict(data, source=str(path), require_intrinsics=require_intrinsics, base_dir=path.parent)

    @property
    def has_intrinsics(self) -> bool:
        return all(c.has_intrinsics for c in self.cameras)

    @classmethod
    def from_dict(cls, data, source: str = "<rig>", require_intrinsics: bool = True, base_dir=None) -> "Rig":
        """Parse and check a rig mapping. With require_intrinsics=False a camera may omit K, D, width
        and height (all of them), to take them from its CameraInfo topic later. Calibration files are
        found relative to base_dir (default: the working directory)."""
        if not isinstance(data, dict):
            raise RigError(f"{source}: expected a mapping with 'cameras', got {type(data).__name__}")
        _no_extra(data, _TOP_KEYS, source)
        frame_id = data.get("frame_id", "world")
        if not isinstance(frame_id, str) or not frame_id:
            raise RigError(f"{source}: 'frame_id' must be a non-empty string")
        volume = None
        if data.get("volume") is not None:
            volume = _parse_volume(data["volume"], source)
        cams = data.get("cameras")
        if not isinstance(cams, list) or not cams:
            raise RigError(f"{source}: 'cameras' must be a non-empty list")
        sources = _Sources(Path(base_dir) if base_dir is not None else Path("."))
        corrections: dict[str, float] = {}
        cameras = [_parse_camera(c, i, source, require_intrinsics, sources, corrections) for i, c in enumerate(cams)]
        seen = set()
        for c in cameras:
            if c.name in seen:
                raise RigError(f"{source}: duplicate camera name '{c.name}'")
            seen.add(c.name)
        return cls(cameras, frame_id, volume, source, corrections)

    def to_dict(self) -> dict:
        out: dict = {"frame_id": self.frame_id}
        if self.volume is not None:
            out["volume"] = {"min": _floats(self.volume[0]), "max": _floats(self.volume[1])}
        cams = []
        for c in self.cameras:
            d = {"name": c.name}
            if c.has_intrinsics:
                d.update(width=c.width, height=c.height, K=_floats(c.K))
                if c.D.size or c.is_fisheye:
                    d["D"] = _floats(c.D if c.D.size else np.zeros(4))
                    d["distortion_model"] = c.distortion_model
            d["R"] = _floats(c.R)
            d["t"] = _floats(c.t)
            for k in _TOPIC_KEYS:
                if getattr(c, k):
                    d[k] = getattr(c, k)
            cams.append(d)
        out["cameras"] = cams
        return out

    def save(self, path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False, width=200))


def _floats(a) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=np.float64).ravel()]


def _no_extra(d: dict, allowed: set, where: str) -> None:
    extra = sorted(set(map(str, d)) - allowed)
    if extra:
        raise RigError(f"{where}: unknown key(s) {', '.join(extra)} (allowed: {', '.join(sorted(allowed))})")


def _numbers(value, n: int, where: str, key: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or any(isinstance(v, (list, dict, str, bool)) for v in value):
        raise RigError(f"{where}: field '{key}' must be a flat list of {n} numbers")
    if len(value) != n:
        raise RigError(f"{where}: field '{key}' must have {n} numbers, got {len(value)}")
    try:
        arr = np.array([float(v) for v in value], dtype=np.float64)
    except (TypeError, ValueError):
        raise RigError(f"{where}: field '{key}' must hold numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise RigError(f"{where}: field '{key}' has a non-finite number ({value!r})")
    return arr


def _parse_volume(v, source: str) -> tuple[np.ndarray, np.ndarray]:
    where = f"{source}: volume"
    if not isinstance(v, dict):
        raise RigError(f"{where}: expected {{min: [x, y, z], max: [x, y, z]}}")
    _no_extra(v, {"min", "max"}, where)
    if "min" not in v or "max" not in v:
        raise RigError(f"{where}: needs both 'min' and 'max'")
    lo = _numbers(v["min"], 3, where, "min")
    hi = _numbers(v["max"], 3, where, "max")
    if np.any(lo >= hi):
        raise RigError(f"{where}: min {lo.tolist()} must be below max {hi.tolist()} on every axis")
    return lo, hi


def orthonormalise(R: np.ndarray, where: str, key: str) -> tuple[np.ndarray, float]:
    """The rotation nearest R (SVD) and the largest entry change, when max |R R^T - I| <= ROTATION_TOL
    and det R > 0 (a rounded rotation); otherwise RigError naming `where` and `key`."""
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    err = np.abs(R @ R.T - np.eye(3)).max()
    det = np.linalg.det(R)
    if not err <= ROTATION_TOL or det <= 0:
        raise RigError(
            f"{where}: field '{key}' is not a rotation (max |R R^T - I| = {err:.2e}, det = {det:.6f}; "
            f"expected orthonormal with det +1 within {ROTATION_TOL:g})"
        )
    if err <= FLOAT_ORTHONORMAL:
        # orthonormal to float precision: kept bit for bit. The SVD would change only its last bits, and
        # every read of a rig written again (a bag's rig attachment, bag-to-capture) would move it: the
        # photo methods' verdicts near the threshold then differed between a capture and its own bag
        return R, 0.0
    u, _, vt = np.linalg.svd(R)
    snapped = u @ vt
    return snapped, float(np.abs(snapped - R).max())


def check_rotation(R: np.ndarray, where: str, key: str) -> np.ndarray:
    """Accept R when it is a rotation within ROTATION_TOL; return it re-orthonormalised."""
    return orthonormalise(R, where, key)[0]


def _int(value, where: str, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or int(value) != value or value <= 0:
        raise RigError(f"{where}: field '{key}' must be a positive integer, got {value!r}")
    return int(value)


def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a 3x4 projection matrix into K (K[2,2] = 1, positive focal lengths), R (det +1), t."""
    P = np.asarray(P, dtype=np.float64).reshape(3, 4)
    if np.linalg.det(P[:, :3]) < 0:  # P is defined up to scale; pick the sign that gives det R = +1
        P = -P
    K, R, C = cv2.decomposeProjectionMatrix(P)[:3]
    # RQ is unique up to signs: force a positive diagonal of K, flipping the matching rows of R.
    S = np.diag(np.sign(np.diag(K)))
    K, R = K @ S, S @ R
    K = K / K[2, 2]
    C = C[:3, 0] / C[3, 0]
    return K, R, -R @ C


def _parse_camera(c, index: int, source: str, require_intrinsics: bool = True, sources=None,
                  corrections: dict | None = None) -> Camera:
    if not isinstance(c, dict):
        raise RigError(f"{source}: cameras[{index}] must be a mapping")
    name = c.get("name")
    if not isinstance(name, str) or not name:
        raise RigError(f"{source}: cameras[{index}]: field 'name' must be a non-empty string")
    where = f"{source}: camera '{name}'"
    _no_extra(c, _CAMERA_KEYS, where)
    corrections = {} if corrections is None else corrections
    if "calibration" in c:
        return _parse_referenced(c, name, where, sources or _Sources(Path(".")), corrections)
    if not require_intrinsics and not any(k in c for k in _INTRINSIC_KEYS):
        return _parse_pose_only(c, name, where, corrections)
    for key in ("width", "height"):
        if key not in c:
            raise RigError(f"{where}: missing field '{key}'")
    width, height = _int(c["width"], where, "width"), _int(c["height"], where, "height")

    if "P" in c:
        clash = [k for k in ("K", "R", "t", "T_world_camera") if k in c]
        if clash:
            raise RigError(f"{where}: field 'P' conflicts with {', '.join(clash)} (give P alone, or K with R/t)")
        P = _numbers(c["P"], 12, where, "P").reshape(3, 4)
        if np.linalg.matrix_rank(P[:, :3]) < 3:
            raise RigError(f"{where}: field 'P' has a singular left 3x3 block")
        K, R, t = decompose_projection(P)
    else:
        if "K" not in c:
            also = ("; or none of K, D, width and height, to take them from the camera's CameraInfo topic"
                    if not require_intrinsics else "")
            raise RigError(f"{where}: missing field 'K' (or give 'P'{also})")
        K = _numbers(c["K"], 9, where, "K").reshape(3, 3)
        R, t = _pose(c, where, name, corrections)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RigError(f"{where}: field 'K' must have positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
    if abs(K[2, 2] - 1.0) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9:
        raise RigError(f"{where}: field 'K' must be upper-triangular with last row [0, 0, 1]")
    D, model = _distortion(c, where)
    return Camera(name=name, width=width, height=height, K=K, R=R, t=t, D=D, distortion_model=model,
                  **_topics(c, where))


def _rotation(R, where: str, key: str, name: str, corrections: dict) -> np.ndarray:
    R, change = orthonormalise(R, where, key)
    if change > REPORT_TOL:
        corrections[name] = max(change, corrections.get(name, 0.0))
    return R


def _pose(c: dict, where: str, name: str, corrections: dict) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera R, t from either R and t or T_world_camera."""
    if "T_world_camera" in c:
        clash = [k for k in ("R", "t") if k in c]
        if clash:
            raise RigError(f"{where}: field 'T_world_camera' conflicts with {', '.join(clash)}")
        T = _numbers(c["T_world_camera"], 16, where, "T_world_camera").reshape(4, 4)
        if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise RigError(f"{where}: field 'T_world_camera' last row must be [0, 0, 0, 1]")
        Rwc = _rotation(T[:3, :3], where, "T_world_camera", name, corrections)
        return Rwc.T, -Rwc.T @ T[:3, 3]
    missing = [k for k in ("R", "t") if k not in c]
    if missing:
        raise RigError(f"{where}: missing field(s) {', '.join(missing)} (or give 'T_world_camera')")
    R = _rotation(_numbers(c["R"], 9, where, "R").reshape(3, 3), where, "R", name, corrections)
    return R, _numbers(c["t"], 3, where, "t")


def _parse_pose_only(c: dict, name: str, where: str, corrections: dict) -> Camera:
    R, t = _pose(c, where, name, corrections)
    return Camera(name=name, width=0, height=0, K=None, R=R, t=t, **_topics(c, where))


def _distortion(c: dict, where: str) -> tuple[np.ndarray, str]:
    """D and its model; the model defaults to plumb_bob (rational_polynomial for 8 coefficients)."""
    model = c.get("distortion_model")
    if model is not None and model not in _N_COEFFS:
        raise RigError(f"{where}: field 'distortion_model' must be one of {', '.join(_N_COEFFS)}, got {model!r}")
    D = np.zeros(0)
    if c.get("D") not in (None, []):
        if not isinstance(c["D"], (list, tuple)) or len(c["D"]) not in (4, 5, 8):
            raise RigError(f"{where}: field 'D' must list 5 plumb_bob coefficients [k1, k2, p1, p2, k3] "
                           f"(4 or 8 also accepted; 4 [k1, k2, k3, k4] with distortion_model: equidistant)")
        D = _numbers(c["D"], len(c["D"]), where, "D")
    if model is None:
        model = "rational_polynomial" if D.size == 8 else "plumb_bob"
    if D.size and D.size not in _N_COEFFS[model]:
        raise RigError(f"{where}: field 'D' has {D.size} coefficients, distortion_model '{model}' takes "
                       f"{' or '.join(map(str, _N_COEFFS[model]))}")
    return D, model


class _Sources:
    """Calibration files referenced by a rig, each read once, relative to the rig file's folder."""

    def __init__(self, base: Path):
        self.base, self._read = base, {}

    def get(self, fmt: str, file: str):
        from . import calibration  # calibration.py builds on this module

        path = self.base / file
        key = (fmt, str(path.resolve()))
        if key not in self._read:
            self._read[key] = calibration.read_calibration(fmt, path)
        return self._read[key]


def _parse_referenced(c: dict, name: str, where: str, sources: _Sources, corrections: dict) -> Camera:
    """A camera whose intrinsics (and, unless given beside, pose and topics) come from another tool's file."""
    from .calibration import FORMATS, MULTI_CAMERA_FORMATS, CalibrationError

    clash = [k for k in _INTRINSIC_KEYS if k in c]
    if clash:
        raise RigError(f"{where}: field 'calibration' conflicts with {', '.join(clash)} (the calibration file "
                       f"gives the intrinsics)")
    spec = c["calibration"]
    key_where = f"{where}: field 'calibration'"
    if not isinstance(spec, dict):
        raise RigError(f"{key_where}: expected {{format: FORMAT, file: PATH[, camera: NAME]}}")
    _no_extra(spec, _CALIBRATION_KEYS, key_where)
    fmt, file = spec.get("format"), spec.get("file")
    if fmt not in FORMATS:
        raise RigError(f"{key_where}: 'format' must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if not isinstance(file, str) or not file:
        raise RigError(f"{key_where}: 'file' must be a path (relative to the rig file)")
    multi = fmt in MULTI_CAMERA_FORMATS
    if multi and not isinstance(spec.get("camera"), str):
        raise RigError(f"{key_where}: a {fmt} source holds several cameras: give 'camera' (which one)")
    if not multi and "camera" in spec:
        raise RigError(f"{key_where}: 'camera' is only for {' and '.join(MULTI_CAMERA_FORMATS)} sources "
                       f"({fmt} holds one camera per file)")
    try:
        cal = sources.get(fmt, file)
        if not multi and len(cal.cameras) != 1:
            raise CalibrationError(f"{cal.source}: holds {len(cal.cameras)} cameras, expected one {fmt} file")
        src = cal.camera(spec["camera"]) if multi else cal.cameras[0]
    except CalibrationError as e:
        raise RigError(f"{key_where}: {e}") from None
    if any(k in c for k in ("R", "t", "T_world_camera")):
        R, t = _pose(c, where, name, corrections)
    elif src.name in cal.unposed:
        raise RigError(f"{where}: missing pose: {cal.source} ({fmt}) has none; give R and t or T_world_camera "
                       f"beside 'calibration'")
    else:
        R, t = src.R, src.t
        if src.name in cal.rotation_corrections:
            corrections[name] = cal.rotation_corrections[src.name]
    topics = {k: getattr(src, k) for k in _TOPIC_KEYS if getattr(src, k)}
    topics.update(_topics(c, where))
    return Camera(name=name, width=src.width, height=src.height, K=src.K, R=R, t=t, D=src.D,
                  distortion_model=src.distortion_model, rectification=src.rectification,
                  rectified_projection=src.rectified_projection, **topics)


def _topics(c: dict, where: str) -> dict:
    topics = {}
    for k in _TOPIC_KEYS:
        if c.get(k) is not None:
            if not isinstance(c[k], str) or not c[k]:
                raise RigError(f"{where}: field '{k}' must be a topic name string")
            topics[k] = c[k]
    return topics

"""Rig file (YAML): the cameras of a capture, their calibration and the default working volume.

The format is a contract shared by the CLI, the node and users' files; see README "Rig file".
Every error names the file, the camera and the field, and says what was expected.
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

ROTATION_TOL = 1e-6
_TOP_KEYS = {"frame_id", "volume", "cameras"}
_CAMERA_KEYS = {
    "name", "width", "height", "K", "D", "R", "t", "T_world_camera", "P",
    "image_topic", "camera_info_topic", "mask_topic",
}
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

    def projections(self) -> np.ndarray:
        """(C, 3, 4) float64 stack of pinhole projection matrices, the kernels' input."""
        return np.ascontiguousarray(np.stack([c.P for c in self.cameras]), dtype=np.float64)

    # --- (de)serialisation --------------------------------------------------------------------
    @classmethod
    def load(cls, path, require_intrinsics: bool = True) -> "Rig":
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise RigError(f"{path}: cannot read rig file ({e.strerror})") from None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise RigError(f"{path}: not valid YAML ({e})") from None
        return cls.from_dict(data, source=str(path), require_intrinsics=require_intrinsics)

    @property
    def has_intrinsics(self) -> bool:
        return all(c.has_intrinsics for c in self.cameras)

    @classmethod
    def from_dict(cls, data, source: str = "<rig>", require_intrinsics: bool = True) -> "Rig":
        """Parse and check a rig mapping. With require_intrinsics=False a camera may omit K, D, width
        and height (all of them), to take them from its CameraInfo topic later."""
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
        cameras = [_parse_camera(c, i, source, require_intrinsics) for i, c in enumerate(cams)]
        seen = set()
        for c in cameras:
            if c.name in seen:
                raise RigError(f"{source}: duplicate camera name '{c.name}'")
            seen.add(c.name)
        return cls(cameras, frame_id, volume, source)

    def to_dict(self) -> dict:
        out: dict = {"frame_id": self.frame_id}
        if self.volume is not None:
            out["volume"] = {"min": _floats(self.volume[0]), "max": _floats(self.volume[1])}
        cams = []
        for c in self.cameras:
            d = {"name": c.name}
            if c.has_intrinsics:
                d.update(width=c.width, height=c.height, K=_floats(c.K))
                if c.D.size:
                    d["D"] = _floats(c.D)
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


def check_rotation(R: np.ndarray, where: str, key: str) -> np.ndarray:
    """Accept R when orthonormal with det +1 (within ROTATION_TOL); return it re-orthonormalised."""
    err = np.abs(R @ R.T - np.eye(3)).max()
    det = np.linalg.det(R)
    if err > ROTATION_TOL or abs(det - 1.0) > ROTATION_TOL:
        raise RigError(
            f"{where}: field '{key}' is not a rotation (max |R R^T - I| = {err:.2e}, det = {det:.6f}; "
            f"expected orthonormal with det +1 within {ROTATION_TOL:g})"
        )
    u, _, vt = np.linalg.svd(R)
    return u @ vt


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


def _parse_camera(c, index: int, source: str, require_intrinsics: bool = True) -> Camera:
    if not isinstance(c, dict):
        raise RigError(f"{source}: cameras[{index}] must be a mapping")
    name = c.get("name")
    if not isinstance(name, str) or not name:
        raise RigError(f"{source}: cameras[{index}]: field 'name' must be a non-empty string")
    where = f"{source}: camera '{name}'"
    _no_extra(c, _CAMERA_KEYS, where)
    if not require_intrinsics and not any(k in c for k in ("K", "P", "width", "height", "D")):
        return _parse_pose_only(c, name, where)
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
            raise RigError(f"{where}: missing field 'K' (or give 'P')")
        K = _numbers(c["K"], 9, where, "K").reshape(3, 3)
        R, t = _pose(c, where)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RigError(f"{where}: field 'K' must have positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
    if abs(K[2, 2] - 1.0) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or abs(K[1, 0]) > 1e-9:
        raise RigError(f"{where}: field 'K' must be upper-triangular with last row [0, 0, 1]")
    return Camera(name=name, width=width, height=height, K=K, R=R, t=t, D=_distortion(c, where),
                  **_topics(c, where))


def _pose(c: dict, where: str) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera R, t from either R and t or T_world_camera."""
    if "T_world_camera" in c:
        clash = [k for k in ("R", "t") if k in c]
        if clash:
            raise RigError(f"{where}: field 'T_world_camera' conflicts with {', '.join(clash)}")
        T = _numbers(c["T_world_camera"], 16, where, "T_world_camera").reshape(4, 4)
        if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise RigError(f"{where}: field 'T_world_camera' last row must be [0, 0, 0, 1]")
        Rwc = check_rotation(T[:3, :3], where, "T_world_camera")
        return Rwc.T, -Rwc.T @ T[:3, 3]
    missing = [k for k in ("R", "t") if k not in c]
    if missing:
        raise RigError(f"{where}: missing field(s) {', '.join(missing)} (or give 'T_world_camera')")
    return check_rotation(_numbers(c["R"], 9, where, "R").reshape(3, 3), where, "R"), _numbers(c["t"], 3, where, "t")


def _parse_pose_only(c: dict, name: str, where: str) -> Camera:
    R, t = _pose(c, where)
    return Camera(name=name, width=0, height=0, K=None, R=R, t=t, **_topics(c, where))


def _distortion(c: dict, where: str) -> np.ndarray:
    D = np.zeros(0)
    if c.get("D") not in (None, []):
        if not isinstance(c["D"], (list, tuple)) or len(c["D"]) not in (4, 5, 8):
            raise RigError(f"{where}: field 'D' must list 5 plumb_bob coefficients [k1, k2, p1, p2, k3] "
                           f"(4 or 8 also accepted)")
        D = _numbers(c["D"], len(c["D"]), where, "D")
    return D


def _topics(c: dict, where: str) -> dict:
    topics = {}
    for k in _TOPIC_KEYS:
        if c.get(k) is not None:
            if not isinstance(c[k], str) or not c[k]:
                raise RigError(f"{where}: field '{k}' must be a topic name string")
            topics[k] = c[k]
    return topics

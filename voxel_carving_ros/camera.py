"""Calibrated pinhole camera with OpenCV lens distortion.

Conventions (OpenCV/ROS): x_cam = R x_world + t, camera z forward, x right, y down. Pixel centres sit
at integer coordinates, so a point projecting to (u, v) falls in pixel (col, row) = (round(u),
round(v)) with round(x) = floor(x + 0.5). A point with z_cam <= 0 is never inside the image.
Distortion is removed from images and masks with OpenCV remap maps built once per camera; every
kernel then projects with the plain pinhole model K [R | t]. Lens models, as CameraInfo names them:
plumb_bob (D = k1 k2 p1 p2 [k3]) and rational_polynomial (8 coefficients) through cv2's standard
functions; equidistant (fisheye, D = k1 k2 k3 k4 of theta_d = theta (1 + k1 theta^2 + ...)) through
cv2.fisheye. An equidistant camera is never a pinhole, even with D = 0 (r = f theta, not f tan theta).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .errors import InputError

DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
_ITERATE = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)  # undistortPoints to far below a pixel


@dataclass
class Camera:
    """One calibrated view: intrinsics K, distortion D of `distortion_model` (may be empty), pose R, t.

    rectification (3x3) and rectified_projection (3x4) are a CameraInfo's R and P (stereo
    rectification), kept to be published again; the carving never uses them."""

    name: str
    width: int
    height: int
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    image_topic: str | None = None
    camera_info_topic: str | None = None
    mask_topic: str | None = None
    distortion_model: str = "plumb_bob"
    rectification: np.ndarray | None = None
    rectified_projection: np.ndarray | None = None
    _maps: tuple | None = field(default=None, init=False, repr=False, compare=False)
    _unseen: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # K None: intrinsics to come from CameraInfo (the node); width = height = 0 until then
        self.K = np.full((3, 3), np.nan) if self.K is None else np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.D = np.asarray(self.D, dtype=np.float64).reshape(-1)
        self.width = int(self.width)
        self.height = int(self.height)
        if self.distortion_model not in DISTORTION_MODELS:
            raise ValueError(f"distortion_model must be one of {DISTORTION_MODELS}, got {self.distortion_model!r}")
        if self.rectification is not None:
            self.rectification = np.asarray(self.rectification, dtype=np.float64).reshape(3, 3)
        if self.rectified_projection is not None:
            self.rectified_projection = np.asarray(self.rectified_projection, dtype=np.float64).reshape(3, 4)

    @property
    def has_intrinsics(self) -> bool:
        return self.width > 0 and self.height > 0 and bool(np.all(np.isfinite(self.K)))

    def set_intrinsics(self, K, D, width: int, height: int, distortion_model: str = "plumb_bob") -> None:
        """Adopt intrinsics (e.g. from CameraInfo, a re-calibration); the undistortion maps are rebuilt
        on next use."""
        if distortion_model not in DISTORTION_MODELS:
            raise ValueError(f"distortion_model must be one of {DISTORTION_MODELS}, got {distortion_model!r}")
        self.K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        self.D = np.asarray(D, dtype=np.float64).reshape(-1)
        self.width, self.height = int(width), int(height)
        self.distortion_model = distortion_model
        self._maps = self._unseen = None

    # --- geometry -----------------------------------------------------------------------------
    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix K [R | t] (pinhole, for undistorted pixels)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def centre(self) -> np.ndarray:
        """Optical centre in world coordinates, -R^T t."""
        return -self.R.T @ self.t

    @property
    def T_world_camera(self) -> np.ndarray:
        """4x4 pose of the camera in the world (camera -> world)."""
        T = np.eye(4)
        T[:3, :3] = self.R.T
        T[:3, 3] = self.centre
        return T

    @property
    def is_fisheye(self) -> bool:
        return self.distortion_model == "equidistant"

    @property
    def has_distortion(self) -> bool:
        """Whether images differ from the pinhole K [R | t] (always, for a fisheye)."""
        return self.is_fisheye or (self.D.size > 0 and bool(np.any(self.D != 0.0)))

    def _fisheye_D(self) -> np.ndarray:
        if self.D.size not in (0, 4):
            raise ValueError(f"camera '{self.name}': equidistant needs 4 coefficients, D has {self.D.size}")
        return np.zeros(4) if self.D.size == 0 else self.D

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinhole projection of world points (N, 3): returns uv (N, 2) and depth z_cam (N,)."""
        X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pc = X @ self.R.T + self.t
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc @ self.K.T)[:, :2] / z[:, None]
        return uv, z

    def pixel_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel (col, row) each world point falls in, and whether it is inside the image."""
        uv, z = self.project(points)
        ok = z > 0
        uv = np.where(ok[:, None], uv, -1.0)
        col = np.floor(np.clip(uv[:, 0], -2, self.width + 1) + 0.5).astype(np.int64)
        row = np.floor(np.clip(uv[:, 1], -2, self.height + 1) + 0.5).astype(np.int64)
        inside = ok & (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        return col, row, inside

    # --- images -------------------------------------------------------------------------------
    def _undistort_maps(self) -> tuple:
        if self._maps is None:
            size = (self.width, self.height)
            if self.is_fisheye:
                self._maps = cv2.fisheye.initUndistortRectifyMap(self.K, self._fisheye_D(), np.eye(3), self.K,
                                                                 size, cv2.CV_16SC2)
            else:
                D = np.zeros(5) if self.D.size == 0 else self.D
                self._maps = cv2.initUndistortRectifyMap(self.K, D, None, self.K, size, cv2.CV_16SC2)
        return self._maps

    def undistort(self, image: np.ndarray, nearest: bool = False) -> np.ndarray:
        """Remove lens distortion (maps built once); images keep size and K. No-op without D."""
        if not self.has_distortion:
            return image
        m1, m2 = self._undistort_maps()
        interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, m1, m2, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def unseen_pixels(self) -> np.ndarray | None:
        """bool (H, W): undistorted pixels whose source lies outside the distorted image (undistort
        fills them with 0, which is not background: the camera does not see there); None without D."""
        if not self.has_distortion:
            return None
        if self._unseen is None:
            m1, m2 = self._undistort_maps()
            ones = np.ones((self.height, self.width), np.uint8)
            self._unseen = cv2.remap(ones, m1, m2, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                                     borderValue=0) == 0
        return self._unseen

    def distort(self, image: np.ndarray, nearest: bool = False) -> np.ndarray:
        """Apply the lens distortion to a pinhole (undistorted) image of the same K: what the camera
        would have recorded (synthetic distorted captures; the inverse of undistort)."""
        if not self.has_distortion:
            return image
        cols, rows = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        pts = np.stack([cols, rows], -1).reshape(-1, 1, 2)
        # each distorted pixel looks up the undistorted point it images
        if self.is_fisheye:
            und = cv2.fisheye.undistortPoints(pts, self.K, self._fisheye_D(), R=np.eye(3), P=self.K,
                                              criteria=_ITERATE)
        else:
            if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x names the overload with criteria so
                und = cv2.undistortPointsIter(pts, self.K, self.D, None, self.K, _ITERATE)
            else:
                und = cv2.undistortPoints(pts, self.K, self.D, None, self.K, criteria=_ITERATE)
        maps = und.reshape(self.height, self.width, 2).astype(np.float32)
        interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, maps[..., 0], maps[..., 1], interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def same_aspect(self, image: np.ndarray) -> bool:
        """Whether an image of another size has this camera's aspect to within a pixel (a colour image
        sent at a quarter of the size beside full-size masks): it can be scaled to the camera's size."""
        h, w = image.shape[:2]
        return abs(w * self.height - h * self.width) <= max(self.width, self.height)

    def check_image(self, image: np.ndarray, what: str) -> None:
        """Raise ValueError naming `what` when an image does not match this camera's size."""
        h, w = image.shape[:2]
        if (w, h) != (self.width, self.height):
            raise InputError(
                f"{what}: image is {w}x{h}, camera '{self.name}' expects {self.width}x{self.height}"
            )


def look_at(name: str, eye, target, up, width: int, height: int, fov_deg: float) -> Camera:
    """Camera at `eye` looking at `target` (OpenCV axes), square pixels, principal point centred."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, float)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking along `up`: pick any perpendicular
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return Camera(name=name, width=width, height=height, K=K, R=R, t=-R @ eye)

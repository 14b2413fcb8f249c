"""Synchronised multi-camera video -> a capture folder (see capture.py).

    import_video(src, out)   SRC/<camera>/{video.avi, background.avi, config.xml}, one folder a camera

Each camera's folder holds its recording, a recording of the empty scene (optional) and its OpenCV
FileStorage calibration (calibration.read_opencv: camera_matrix or CameraMatrix, distortion, R/T or
Rotation/Translation; the image size is the video's). The videos are taken as frame-synchronised:
frame n of every camera is one frame set (the Utrecht INFOMCV recordings are). Writes OUT/rig.yaml
(cameras named after the folders), OUT/images/<camera>/<n:06d>.png for the frames chosen (named by
their index, so consecutive frames count up by one and `reconstruct` streams them) and
OUT/background/<camera>.png, the per-pixel median of frames spread over the empty-scene video (a
person walking through it does not stay). Decoding is OpenCV's (FFmpeg).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .calibration import Calibration, estimate_volume, read_opencv, transform_world
from .capture import CaptureError
from .errors import InputError
from .rig import Rig

BACKGROUND_FRAMES = 25  # frames of the empty-scene video the median is taken over
END = 10**9  # a frame index past any video's end: range(0, END) is every frame


class VideoError(InputError):
    """A video that cannot be read, or holds fewer frames than asked for."""


def _open(path: Path) -> cv2.VideoCapture:
    if not path.is_file():
        raise VideoError(f"{path}: no such video")
    v = cv2.VideoCapture(str(path))
    if not v.isOpened():
        raise VideoError(f"{path}: not a video OpenCV can decode")
    return v


def video_size(path: Path) -> tuple[int, int]:
    """(width, height) of a video's frames, read off its first frame."""
    v = _open(path)
    try:
        ok, frame = v.read()
    finally:
        v.release()
    if not ok:
        raise VideoError(f"{path}: no decodable frame")
    return frame.shape[1], frame.shape[0]


def read_frames(path: Path, frames: range):
    """(index, BGR frame) of the frames of `frames` a video holds, decoded in order (seeking in
    inter-coded video is not exact in every codec); stops at the video's end."""
    v = _open(path)
    try:
        n = 0
        while n < frames.stop:
            ok, frame = v.read()
            if not ok:
                return
            if n >= frames.start and (n - frames.start) % frames.step == 0:
                yield n, frame
            n += 1
    finally:
        v.release()


def _frame_count(path: Path) -> str:
    """'N frames' as the container says (decodable ones may be fewer), for messages."""
    v = _open(path)
    try:
        return f"{int(v.get(cv2.CAP_PROP_FRAME_COUNT))} frames"
    finally:
        v.release()


def median_background(path: Path, count: int = BACKGROUND_FRAMES) -> np.ndarray:
    """Per-pixel median (BGR uint8) of `count` frames spread evenly over a video of the empty scene."""
    v = _open(path)
    try:
        total = int(v.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        v.release()
    step = max(1, total // count) if total > 0 else 1
    stack = [f for _, f in read_frames(path, range(0, step * count, step))]
    if not stack:
        raise VideoError(f"{path}: no decodable frame")
    return np.median(np.stack(stack), axis=0).round().astype(np.uint8)


def camera_folders(src: Path, video: str, also: tuple = ()) -> list[Path]:
    """The subfolders of SRC that hold a `video` file, by name: one camera each. A subfolder that holds
    one of the camera files `also` (its calibration, its background video) but no `video` is refused
    by name: a camera left out of the rig without a word."""
    if not src.is_dir():
        raise CaptureError(f"{src}: source folder not found")
    for d in sorted(d for d in src.iterdir() if d.is_dir() and not (d / video).is_file()):
        has = [name for name in also if name and (d / name).is_file()]
        if has:
            raise CaptureError(f"{d}: has {' and '.join(has)} but no {video}; every camera folder needs its video "
                               f"(move the folder out of {src} to import without that camera)")
    folders = sorted(d for d in src.iterdir() if d.is_dir() and (d / video).is_file())
    if not folders:
        raise CaptureError(f"{src}: no camera folder holds a {video} (expected SRC/<camera>/{video})")
    return folders


def import_video(src, out, frames: range = range(0, END), *, video: str = "video.avi",
                 background: str | None = "background.avi", calibration: str = "config.xml",
                 scale: float = 1.0, T_world_source=None, volume=None,
                 background_frames: int = BACKGROUND_FRAMES) -> dict:
    """Write the capture folder OUT from SRC (layout in the module docstring). `frames`: the frame
    indices to take; `scale`: metres per unit of the calibration's translations; `T_world_source`:
    the calibration frame's pose in the rig's world (4x4); `volume`: (min, max), else estimated as
    the box the cameras see together. Returns what was written (frames, cameras, volume)."""
    src, out = Path(src), Path(out)
    folders = camera_folders(src, video, (calibration, background))
    cams, corrections = [], {}
    for folder in folders:
        f = folder / calibration
        if not f.is_file():
            raise CaptureError(f"{folder}: no calibration {calibration} beside {video}")
        one = read_opencv(f, size=video_size(folder / video), scale=scale, name=folder.name)
        if one.unposed:
            raise CaptureError(f"{f}: no pose (R and T, or Rotation and Translation): the rig needs each camera's")
        cams += one.cameras
        corrections.update(one.rotation_corrections)
    cal = Calibration(str(src), cams, set(), corrections)
    if T_world_source is not None:
        transform_world(cal, T_world_source)
    if volume is None:
        est = estimate_volume(cams)
        lo, hi, how = est.lo, est.hi, f"estimated: {est.describe()}"
    else:
        lo, hi = (np.asarray(v, np.float64).reshape(3) for v in volume)
        if np.any(lo >= hi):
            raise InputError(f"--volume: min {lo.tolist()} must be below max {hi.tolist()} on every axis")
        how = "given"
    rig = Rig(cams, "world", (lo, hi), str(src), dict(corrections))
    written = {}  # camera -> the frame indices written
    for folder in folders:
        dst = out / "images" / folder.name
        dst.mkdir(parents=True, exist_ok=True)
        written[folder.name] = set()
        for i, frame in read_frames(folder / video, frames):
            cv2.imwrite(str(dst / f"{i:06d}.png"), frame)
            written[folder.name].add(i)
        if not written[folder.name]:
            upto = "the end" if frames.stop >= END else frames.stop - 1
            raise VideoError(f"{folder / video}: no frame in {frames.start}..{upto} (step {frames.step}) decodes: "
                             f"its header says it holds {_frame_count(folder / video)} (frames past the last "
                             f"that decodes do not count)")
        if background:
            bg_video = folder / background
            if bg_video.is_file():
                bg = median_background(bg_video, background_frames)
                cam = rig.camera(folder.name)
                if bg.shape[:2] != (cam.height, cam.width):
                    raise VideoError(f"{bg_video}: frames are {bg.shape[1]}x{bg.shape[0]}, the camera's "
                                     f"{video} {cam.width}x{cam.height}")
                (out / "background").mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(out / "background" / f"{folder.name}.png"), bg)
    keep = set.intersection(*written.values())  # a frame set needs every camera: the frames all have
    for cam, indices in written.items():
        for i in indices - keep:
            (out / "images" / cam / f"{i:06d}.png").unlink()
    rig.save(out / "rig.yaml")
    return {"cameras": rig.names, "frames": len(keep), "per_camera": {c: len(v) for c, v in written.items()},
            "volume": (lo, hi), "volume_how": how,
            "backgrounds": sorted(p.stem for p in (out / "background").glob("*.png")) if background else []}

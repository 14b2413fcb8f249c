"""Capture folders (contract): the offline input of `reconstruct` and the output of `synth`.

    CAPTURE/rig.yaml
    CAPTURE/images/<camera>/<frame>.png|.jpg   same frame name across cameras = one frame set
    CAPTURE/masks/<camera>/<frame>.png         optional silhouettes
    CAPTURE/background/<camera>.png            optional empty-scene image
    CAPTURE/truth/<frame>.npz                  optional: occupancy, origin, voxel_size

Images are returned as RGB uint8 (converted from OpenCV's BGR at this boundary).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError
from .grid import VoxelGrid
from .rig import Rig

IMAGE_EXTS = (".png", ".jpg", ".jpeg")


class CaptureError(InputError):
    """A capture folder that does not follow the layout or does not match its rig."""


def _decode(path: Path, flags: int, what: str, expected: str) -> np.ndarray:
    """Decode an image file, or CaptureError naming it. OpenCV and libpng print their own lines about a
    corrupt file on the C stderr before failing; that stream is muted for the call, our error says it."""
    try:
        data = np.fromfile(path, np.uint8)
    except OSError as e:
        raise CaptureError(f"{path}: unreadable {what} ({e.strerror or e})") from None
    sys.stderr.flush()
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        img = cv2.imdecode(data, flags) if data.size else None
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
    if img is None:
        raise CaptureError(f"{path}: unreadable {what} (expected {expected})")
    return img


def read_rgb(path: Path, what: str = "image") -> np.ndarray:
    return cv2.cvtColor(_decode(path, cv2.IMREAD_COLOR, what, "a PNG or JPEG file"), cv2.COLOR_BGR2RGB)


def read_mono(path: Path, what: str = "mask") -> np.ndarray:
    return _decode(path, cv2.IMREAD_GRAYSCALE, what, "an 8-bit PNG")


def image_writable(path) -> bool:
    """Whether OpenCV has a writer for the file name's extension (imwrite raises for one it lacks)."""
    return cv2.haveImageWriter(str(path))


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    if not image_writable(path):
        raise CaptureError(f"{path}: not an image name OpenCV writes (use .png, .jpg or .jpeg)")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write image")


def write_mono(path: Path, mono: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), mono):
        raise OSError(f"{path}: could not write image")


def _frames_in(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in IMAGE_EXTS and p.is_file()}


class Capture:
    """A capture folder opened for reading, checked against its rig."""

    def __init__(self, root, rig: Rig | None = None, warn=None, partial: bool = False):
        """partial: list the frames that lack some camera's image too, where their names fit the others'
        (`incomplete`: frame -> the cameras lacking it; image() refuses theirs), for a caller that treats
        them as unusable frames; else they are left out, warned."""
        self.root = Path(root)
        warn = warn or (lambda msg: print(f"warning: {msg}", file=sys.stderr))
        if not self.root.is_dir():
            raise CaptureError(f"{self.root}: capture folder not found")
        if rig is None:
            rig_path = self.root / "rig.yaml"
            if not rig_path.is_file():
                raise CaptureError(f"{rig_path}: missing rig file (every capture needs rig.yaml)")
            rig = Rig.load(rig_path)
        self.rig = rig
        images = self.root / "images"
        if not images.is_dir():
            raise CaptureError(f"{images}: missing images folder (expected images/<camera>/<frame>.png)")
        folders = {p.name for p in images.iterdir() if p.is_dir()}
        missing = [n for n in rig.names if n not in folders]
        if missing:
            raise CaptureError(f"{images}: no folder for camera(s) {', '.join(missing)} of {rig.source} "
                               f"(found: {', '.join(sorted(folders)) or 'none'})")
        extra = sorted(folders - set(rig.names))
        if extra:
            warn(f"{images}: folder(s) {', '.join(extra)} are not cameras of {rig.source}; ignored")
        self.image_paths = {n: _frames_in(images / n) for n in rig.names}
        counts = {n: len(v) for n, v in self.image_paths.items()}
        empty = [n for n, k in counts.items() if k == 0]
        if empty:
            raise CaptureError(f"{images}: no PNG/JPEG frames for camera(s) {', '.join(empty)}")
        common = set.intersection(*(set(v) for v in self.image_paths.values()))
        union = set.union(*(set(v) for v in self.image_paths.values()))
        if not common:
            raise CaptureError(f"{images}: no frame name is present for every camera")
        # names that are all numbers in their numbers' order (8, 9, 10, not 10, 8, 9: unpadded names sorted
        # as text put a sequence out of order), others as text; decided by the complete frames
        numbered = all(f.isdecimal() for f in common)
        lacking = {f: [n for n in rig.names if f not in self.image_paths[n]] for f in sorted(union - common)}
        # partial: a frame some camera lacks is listed (an unusable frame) where its name fits the others'
        # (a number among numbers); a stray file (cam0/3_old.png among 0..11) is still left out
        self.incomplete = {f: c for f, c in lacking.items() if partial and (f.isdecimal() or not numbered)}
        for f, cams in lacking.items():
            if f not in self.incomplete:
                warn(f"{images}: frame '{f}' has no image for camera(s) {', '.join(cams)}; skipped")
        self.frames = sorted(common | set(self.incomplete), key=(lambda f: (int(f), f)) if numbered else None)

    def image(self, camera: str, frame: str) -> np.ndarray:
        path = self.image_paths[camera].get(frame)
        if path is None and frame in self.incomplete:
            others = [n for n in self.rig.names if n not in self.incomplete[frame]]
            raise CaptureError(f"{self.root / 'images' / camera}: no image for frame '{frame}' (camera(s) "
                               f"{', '.join(self.incomplete[frame])} lack it, {', '.join(others)} have it)")
        path = self.image_paths[camera][frame]  # (a frame of no camera: the caller's bug, a KeyError)
        img = read_rgb(path)
        self._check(img, camera, path)
        return img

    def mask_path(self, camera: str, frame: str) -> Path | None:
        folder = self.root / "masks" / camera
        for ext in IMAGE_EXTS:
            p = folder / f"{frame}{ext}"
            if p.is_file():
                return p
        return None

    def mask(self, camera: str, frame: str) -> np.ndarray:
        path = self.mask_path(camera, frame)
        if path is None:
            raise CaptureError(f"{self.root / 'masks' / camera}: no mask for frame '{frame}' "
                               f"(silhouettes 'masks' needs masks/<camera>/<frame>.png)")
        m = read_mono(path)
        self._check(m, camera, path)
        return m

    def background(self, camera: str) -> np.ndarray:
        folder = self.root / "background"
        for ext in IMAGE_EXTS:
            p = folder / f"{camera}{ext}"
            if p.is_file():
                img = read_rgb(p, "background image")
                self._check(img, camera, p)
                return img
        raise CaptureError(f"{folder}: no background image for camera '{camera}' "
                           f"(silhouettes 'background' needs background/<camera>.png)")

    def truth(self, frame: str):
        p = self.root / "truth" / f"{frame}.npz"
        return load_truth(p) if p.is_file() else None

    def _check(self, img: np.ndarray, camera: str, path: Path) -> None:
        try:
            self.rig.camera(camera).check_image(img, str(path))
        except ValueError as e:
            raise CaptureError(str(e)) from None


def select_frames(frames: list[str], spec: str | None) -> list[str]:
    """Python-style slice `A:B` (indices into the sorted frame list), a frame's name, or a single index. A
    number with a leading zero that names no frame is refused: frame names are such numbers, and taking
    000003 for the fourth frame of a capture without a frame 000003 would carve another frame."""
    if not spec:
        return frames
    if spec in frames:
        return [spec]
    if ":" not in spec and spec.lstrip("-").startswith("0") and spec.lstrip("-") != "0":
        shown = ", ".join(frames[:5]) + (", ..." if len(frames) > 5 else "")
        raise CaptureError(f"--frames {spec}: no frame named '{spec}' (frames: {shown}); an index into the sorted "
                           f"frames has no leading zero")
    try:
        if ":" in spec:
            a, b = spec.split(":", 1)
            return frames[slice(int(a) if a else None, int(b) if b else None)]
        return [frames[int(spec)]]
    except (ValueError, IndexError):
        raise CaptureError(f"--frames {spec}: expected A:B, an index into {len(frames)} frames, or a frame's "
                           f"name") from None


def save_truth(path: Path, occupancy: np.ndarray, grid: VoxelGrid, **extra) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, occupancy=occupancy.astype(np.uint8), origin=np.asarray(grid.origin),
                        voxel_size=np.float64(grid.voxel_size), **extra)


def load_truth(path: Path) -> tuple[np.ndarray, VoxelGrid, dict]:
    """Occupancy, its grid, and any extra arrays of a truth (or result) npz."""
    expected = "expected a result or truth <frame>.npz (occupancy, origin, voxel_size)"
    if Path(path).is_dir():  # (a results folder: reconstruct's --out)
        raise CaptureError(f"{path}: a folder; {expected}, such as one of the {len(list(Path(path).glob('*.npz')))} "
                           f".npz files in it")
    try:
        z = np.load(path)  # (without allow_pickle, any other file is refused as pickled data)
    except ValueError as e:
        what = "not an npz archive" if "pickle" in str(e) else f"unreadable npz ({e})"
        raise CaptureError(f"{path}: {what}; {expected}") from None
    except OSError as e:
        raise CaptureError(f"{path}: unreadable npz ({e}); {expected}") from None
    if not isinstance(z, np.lib.npyio.NpzFile):  # a .npy: one array
        raise CaptureError(f"{path}: a .npy array, not an npz archive; {expected}")
    try:
        with z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:  # a damaged member
        raise CaptureError(f"{path}: unreadable npz ({e}); {expected}") from None
    for k in ("occupancy", "origin", "voxel_size"):
        if k not in data:
            raise CaptureError(f"{path}: missing array '{k}'")
    occ = data.pop("occupancy")
    grid = VoxelGrid(tuple(float(v) for v in data.pop("origin")), float(data.pop("voxel_size")),
                     tuple(int(n) for n in occ.shape))
    return occ, grid, data

"""Importers: public calibrated multi-view data sets -> capture folders (see capture.py).

    import_middlebury(src, out)        Middlebury multi-view stereo folders (dinoSparseRing, templeSparseRing)
    import_viff(src, out, volume)      OpenCV FileStorage of 3x4 projection matrices (viff.xml + image_N.jpg)

Each writes OUT/rig.yaml (frame_id `world`, cameras named after the image stems, the working volume),
OUT/images/<camera>/0000.<ext> (a byte copy of the source image: every camera holds one view, so the
capture is one frame set `0000`) and, unless masks=False, OUT/masks/<camera>/0000.png (0/255)
thresholded from the black background. Existing files of the same names are overwritten; nothing
else in OUT is removed. Format errors raise ImportFormatError naming the file and the line.
"""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import cv2
import numpy as np

from .capture import read_rgb, write_mono
from .errors import InputError
from .params import CarverParams
from .rig import Rig, RigError
from .silhouette import from_threshold

FRAME = "0000"

# Middlebury recipe (README.txt): threshold at 0.19, dilate by 10 px, erode by 7 px. from_threshold
# takes elliptical-disk *radii*; we read "by N pixels" as a disk of radius N (the Matlab
# imdilate(strel('disk', N)) reading). Checked visually on dinoSR0001/0006 and templeSR0001/0004:
# the closing (net +3 px dilation) fills the dark self-shadows inside the dino that the bare
# threshold loses, with a conservative ~3 px rim; on the temple it also fills the narrow dark gaps
# between columns and grows faint specks of the black backdrop cloth (left of some views) into
# blobs -- the carving removes those, as no other view agrees, but their pixels lower the per-view IoU.
MIDDLEBURY_THRESHOLD = 0.19
MIDDLEBURY_DILATE = 10
MIDDLEBURY_ERODE = 7
# import-middlebury --pad, at most: the box 5x the README's on each axis; beyond, the object fills under 1 % of
# the voxels (and a pad of 1e9 makes a box whose every voxel is larger than the object)
MAX_PAD = 2.0

# Middlebury rotations are printed to ~7 significant digits (the dino's have |R R^T - I| up to
# 1.5e-6): the rig loader re-orthonormalises such rounded rotations (rig.ROTATION_TOL), a change far
# below 0.01 px, and refuses what is not a rotation.

_TRIPLE = r"\(\s*([-+0-9.eE]+)[\s,]+([-+0-9.eE]+)[\s,]+([-+0-9.eE]+)\s*\)"


class ImportFormatError(InputError):
    """A source data set whose files do not follow the expected format."""


# --- Middlebury -----------------------------------------------------------------------------------
def _single(src: Path, pattern: str, what: str, required: bool = True) -> Path | None:
    found = sorted(src.glob(pattern))
    if len(found) > 1:
        raise ImportFormatError(f"{src}: several {what} files ({', '.join(p.name for p in found)}); "
                                f"expected exactly one {pattern}")
    if not found:
        if required:
            raise ImportFormatError(f"{src}: no {what} file ({pattern}) in this folder")
        return None
    return found[0]


def read_middlebury_par(path) -> list[tuple[str, int, np.ndarray, np.ndarray, np.ndarray]]:
    """Parse a *_par.txt: [(image name, line number, K, R, t)]; P = K [R | t]."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ImportFormatError(f"{path}: cannot read calibration file ({e})") from None
    numbered = [(i + 1, ln.split()) for i, ln in enumerate(lines) if ln.strip()]
    if not numbered:
        raise ImportFormatError(f"{path}: empty calibration file (expected a count line, then one line per image)")
    first_no, first = numbered[0]
    if len(first) != 1 or not first[0].isdigit():
        raise ImportFormatError(f"{path}:{first_no}: first line must be the number of images, got {' '.join(first)!r}")
    count = int(first[0])
    entries = []
    for no, tok in numbered[1:]:
        if len(tok) != 22:
            raise ImportFormatError(
                f"{path}:{no}: expected 22 fields (imgname.png k11..k33 r11..r33 t1 t2 t3), got {len(tok)}")
        try:
            vals = np.array([float(v) for v in tok[1:]], dtype=np.float64)
        except ValueError:
            bad = next(v for v in tok[1:] if not _is_float(v))
            raise ImportFormatError(f"{path}:{no}: '{bad}' is not a number (camera {tok[0]})") from None
        if not np.all(np.isfinite(vals)):
            raise ImportFormatError(f"{path}:{no}: non-finite number in the calibration of {tok[0]}")
        entries.append((tok[0], no, vals[:9].reshape(3, 3), vals[9:18].reshape(3, 3), vals[18:]))
    if len(entries) != count:
        raise ImportFormatError(f"{path}:{first_no}: count line says {count} images but the file has "
                                f"{len(entries)} camera line(s)")
    seen = {}
    for name, no, *_ in entries:
        if name in seen:
            raise ImportFormatError(f"{path}:{no}: image {name} already listed on line {seen[name]}")
        seen[name] = no
    return entries


def _is_float(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def readme_bbox(path) -> tuple[np.ndarray, np.ndarray] | None:
    """The two `(x y z)` lines after the phrase 'bounding box' in a Middlebury README, or None."""
    path = Path(path)
    text = path.read_text(errors="replace")
    m = re.search(r"bounding\s+box", text, re.IGNORECASE)
    if m is None:
        return None
    triples = re.findall(_TRIPLE, text[m.end():])[:2]
    if len(triples) < 2:
        return None
    try:
        lo, hi = (np.array([float(x) for x in t]) for t in triples)
    except ValueError:
        raise ImportFormatError(f"{path}: bounding box {triples} does not hold numbers") from None
    if np.any(lo >= hi):
        raise ImportFormatError(f"{path}: bounding box min {lo.tolist()} is not below max {hi.tolist()}")
    return lo, hi


def middlebury_mask(rgb: np.ndarray, threshold: float = MIDDLEBURY_THRESHOLD) -> np.ndarray:
    """0/1 silhouette by the Middlebury README recipe (threshold, dilate 10 px, erode 7 px)."""
    p = CarverParams(dark_threshold=threshold, dark_dilate=MIDDLEBURY_DILATE, dark_erode=MIDDLEBURY_ERODE)
    return from_threshold(rgb, p)


def _good_list(src: Path, names: list[str]) -> list[str] | None:
    path = _single(src, "*_good_silhouette_images.txt", "good-silhouette list", required=False)
    if path is None:
        return None
    keep = []
    for no, ln in enumerate(path.read_text().splitlines(), 1):
        entry = ln.strip()
        if not entry:
            continue
        stem = Path(entry).stem
        if stem not in names:
            raise ImportFormatError(f"{path}:{no}: {entry} is not an image of the calibration file")
        keep.append(stem)
    return [n for n in names if n in keep]


def import_middlebury(src, out, pad: float = 0.1, masks: bool = True, good_only: bool = False, *,
                      volume=None, threshold: float = MIDDLEBURY_THRESHOLD) -> Path:
    """Import a Middlebury multi-view folder into the capture folder `out`; returns `out`.

    volume: (min, max) overriding the README bounding box (used as given, not padded); without it
    the README's tight box is padded by `pad` x its extent on every side.
    good_only: keep only the cameras of *_good_silhouette_images.txt when the folder has one.
    threshold: max(R,G,B)/255 threshold of the mask recipe.
    """
    src, out = Path(src), Path(out)
    if not 0.0 <= threshold <= 1.0:  # a share of full scale: above 1 no pixel is foreground
        raise ImportFormatError(f"threshold: must be from 0 to 1 (of max(R,G,B)/255), got {threshold!r}")
    if not src.is_dir():
        raise ImportFormatError(f"{src}: source folder not found")
    par = _single(src, "*_par.txt", "calibration")
    entries = read_middlebury_par(par)

    if volume is not None:
        lo, hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in volume)
    else:
        readme = src / "README.txt"
        box = readme_bbox(readme) if readme.is_file() else None
        if box is None:
            raise ImportFormatError(f"{src}: no bounding box found in README.txt (expected two '(x y z)' lines "
                                    f"after 'bounding box'); pass volume=(min, max)")
        if not (np.isfinite(pad) and 0 <= pad <= MAX_PAD):
            raise ImportFormatError(f"pad: must be a number from 0 to {MAX_PAD:g} (of the box's size on every "
                                    f"side), got {pad!r}")
        ext = box[1] - box[0]
        lo, hi = box[0] - pad * ext, box[1] + pad * ext

    images, cams = {}, []
    for name, no, K, R, t in entries:
        img_path = src / name
        if not img_path.is_file():
            raise ImportFormatError(f"{par}:{no}: image {name} not found in {src}")
        try:
            rgb = read_rgb(img_path)
        except ValueError as e:
            raise ImportFormatError(f"{par}:{no}: {e}") from None
        stem = Path(name).stem
        images[stem] = (img_path, rgb, no)
        cams.append({"name": stem, "width": int(rgb.shape[1]), "height": int(rgb.shape[0]),
                     "K": K.ravel().tolist(), "R": R.ravel().tolist(), "t": t.tolist()})

    if good_only:
        keep = _good_list(src, [c["name"] for c in cams])
        if keep is not None:
            cams = [c for c in cams if c["name"] in keep]
    rig = _rig(cams, lo, hi, par, {n: v[2] for n, v in images.items()})
    _write(out, rig, {n: images[n][:2] for n in rig.names},
           (lambda rgb: middlebury_mask(rgb, threshold)) if masks else None)
    return out


def _rig(cams: list[dict], lo, hi, source: Path, lines: dict | None = None) -> Rig:
    data = {"frame_id": "world", "volume": {"min": [float(x) for x in lo], "max": [float(x) for x in hi]},
            "cameras": cams}
    try:
        return Rig.from_dict(data, source=str(source))
    except RigError as e:
        msg = str(e)
        for name, no in (lines or {}).items():  # point at the offending line when we know it
            if f"camera '{name}'" in msg:
                raise ImportFormatError(f"{source}:{no}: {msg}") from None
        raise ImportFormatError(msg) from None


def _write(out: Path, rig: Rig, images: dict, mask_fn) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in rig.names:
        img_path, rgb = images[name]
        dst = out / "images" / name / f"{FRAME}{img_path.suffix.lower()}"
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(img_path, dst)
        if mask_fn is not None:
            write_mono(out / "masks" / name / f"{FRAME}.png", mask_fn(rgb) * np.uint8(255))
    rig.save(out / "rig.yaml")


# --- OpenCV FileStorage of projection matrices ----------------------------------------------------
def read_viff(path) -> dict[int, np.ndarray]:
    """{N: 3x4 P} from the `viffNNN_matrix` nodes of an OpenCV FileStorage file."""
    path = Path(path)
    if not path.is_file():
        raise ImportFormatError(f"{path}: calibration file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        raise ImportFormatError(f"{path}: not a readable OpenCV FileStorage file ({e})") from None
    try:
        if not fs.isOpened():
            raise ImportFormatError(f"{path}: not a readable OpenCV FileStorage file")
        root = fs.root()
        out = {}
        for key in root.keys():
            m = re.fullmatch(r"viff(\d+)_matrix", key)
            if not m:
                continue
            P = root.getNode(key).mat()
            if P is None or P.shape != (3, 4):
                raise ImportFormatError(f"{path}: node {key} must be a 3x4 matrix, got "
                                        f"{None if P is None else P.shape}")
            out[int(m.group(1))] = P.astype(np.float64)
    finally:
        fs.release()
    if not out:
        raise ImportFormatError(f"{path}: no viffNNN_matrix nodes")
    return out


def optical_axes_centre(rig: Rig) -> np.ndarray:
    """Least-squares point closest to every camera's optical axis (the object centre of a ring)."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for c in rig.cameras:
        d = c.R[2]  # optical axis in the world
        M = np.eye(3) - np.outer(d, d)
        A += M
        b += M @ c.centre
    return np.linalg.solve(A, b)


def import_viff(src, out, volume, masks: bool = True, v_threshold: int = 30,
                calibration: str = "viff.xml") -> Path:
    """Import a folder of image_N.jpg with a viff.xml of world->image projections P (viffNNN <-> image_N).

    volume: (min, max) working volume, required (the file carries none). Masks: HSV V >= v_threshold.
    """
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise ImportFormatError(f"{src}: source folder not found")
    xml = src / calibration
    Ps = read_viff(xml)
    lo, hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in volume)
    cams, images = [], {}
    for n in sorted(Ps):
        img_path = next((p for p in (src / f"image_{n}{e}" for e in (".jpg", ".jpeg", ".png")) if p.is_file()), None)
        if img_path is None:
            raise ImportFormatError(f"{xml}: node viff{n:03d}_matrix has no image image_{n}.jpg in {src}")
        try:
            rgb = read_rgb(img_path)
        except ValueError as e:
            raise ImportFormatError(str(e)) from None
        images[img_path.stem] = (img_path, rgb)
        cams.append({"name": img_path.stem, "width": int(rgb.shape[1]), "height": int(rgb.shape[0]),
                     "P": Ps[n].ravel().tolist()})
    rig = _rig(cams, lo, hi, xml)
    # V >= v_threshold  <=>  V > v_threshold - 0.5 on integer values; no morphology.
    p = CarverParams(dark_threshold=(v_threshold - 0.5) / 255.0)
    _write(out, rig, images, (lambda rgb: from_threshold(rgb, p)) if masks else None)
    return out

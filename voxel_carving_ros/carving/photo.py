"""What the photo-consistency methods share: the views of one frame set, the test settings, results.

`PhotoViews` packs undistorted RGB images (C, Hmax, Wmax, 3) uint8 with their projections and a gate
(C, Hmax, Wmax) uint8: pixels outside the gate never count in a footprint. With silhouettes the gate
is the silhouette, so footprints at a silhouette edge do not take in the background behind it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from .consistency import test_code
from .projection import focal_lengths


@dataclass
class PhotoTest:
    """The consistency test and its thresholds, as the kernels take them."""

    test: int
    tau2: float      # photo_threshold^2 (stddev, r_consistent)
    noise2: float    # image noise variance (ftest)
    fmax: float      # f_threshold (ftest)
    outliers: int
    r_pixels: int
    calibrate: bool = False  # raise the thresholds to what the hull's rim voxels need (gvc.calibrated)
    scale: float = 1.0       # how much calibration raised them

    @classmethod
    def from_params(cls, params, noise: float) -> "PhotoTest":
        return cls(test_code(params.consistency), float(params.photo_threshold) ** 2, float(noise) ** 2,
                   float(params.f_threshold), int(params.photo_outliers),
                   int(params.r_pixels) if params.consistency == "r_consistent" else 0, bool(params.photo_calibrate))

    def scaled(self, factor: float) -> "PhotoTest":
        """The same test with its limit (tau^2 or fmax) times `factor`, calibrated (not again)."""
        return dataclasses.replace(self, tau2=self.tau2 * factor, fmax=self.fmax * factor, scale=self.scale * factor,
                                   calibrate=False)

    def args(self) -> tuple:
        return self.test, self.tau2, self.noise2, self.fmax, self.outliers, self.r_pixels


@dataclass
class PhotoViews:
    P: np.ndarray       # (C, 3, 4) float64
    sizes: np.ndarray   # (C, 2) int64 width, height
    images: np.ndarray  # (C, Hmax, Wmax, 3) uint8
    gate: np.ndarray    # (C, Hmax, Wmax) uint8 0/1
    has_silhouettes: bool = False  # the gate is silhouettes (not just the image area)
    fx: np.ndarray | None = None   # (C,) focal lengths in pixels (None: from P)
    box: np.ndarray | None = None  # (C, 4) int64 x, y, w, h: the bounding box of each gate (None: found here)

    def __post_init__(self):
        if self.fx is None:
            self.fx = focal_lengths(self.P)
        if self.box is None:
            self.box = np.array([cv2.boundingRect(g) for g in self.gate], np.int64).reshape(len(self.gate), 4)

    def box_with(self, other: "PhotoViews") -> np.ndarray:
        """(C, 4) x, y, w, h holding this gate's box and `other`'s, camera by camera."""
        out = np.zeros_like(self.box)
        for c, (a, b) in enumerate(zip(self.box, other.box)):
            boxes = [x for x in (a, b) if x[2] and x[3]]
            if boxes:
                x0, y0 = min(x[0] for x in boxes), min(x[1] for x in boxes)
                x1, y1 = max(x[0] + x[2] for x in boxes), max(x[1] + x[3] for x in boxes)
                out[c] = (x0, y0, x1 - x0, y1 - y0)
        return out

    @classmethod
    def build(cls, P: np.ndarray, images: list[np.ndarray], gates: list[np.ndarray] | None = None,
              unseen: list | None = None, reuse: "PhotoViews | None" = None, fx: np.ndarray | None = None,
              box: np.ndarray | None = None) -> "PhotoViews":
        """images: list of (H, W, 3) uint8 RGB; gates: list of (H, W), nonzero = may count (None: all);
        unseen: per camera None or bool (H, W) of pixels undistortion filled (never count); reuse: views
        nobody reads any more, whose arrays are written over when they have the shapes needed; fx: the
        focal lengths of P, and box: the gates' bounding boxes, where the caller has them already."""
        P = np.ascontiguousarray(P, dtype=np.float64)
        if P.ndim != 3 or P.shape[1:] != (3, 4) or len(images) != len(P):
            raise ValueError(f"photo views: {len(images)} images for projections of shape {P.shape}")
        for c, im in enumerate(images):
            if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
                raise ValueError(f"images[{c}]: expected (H, W, 3) uint8 RGB, got {im.dtype} {im.shape}")
            if gates is not None and gates[c].shape != im.shape[:2]:
                raise ValueError(f"gates[{c}]: shape {gates[c].shape} differs from its image {im.shape[:2]}")
        hmax = max(im.shape[0] for im in images)
        wmax = max(im.shape[1] for im in images)
        if reuse is not None and reuse.images.shape == (len(images), hmax, wmax, 3):
            stack, gate = reuse.images, reuse.gate  # written whole below; the padding of smaller images zeroed here
            if any(im.shape[:2] != (hmax, wmax) for im in images):
                stack[:] = 0
                gate[:] = 0
        else:
            stack = np.zeros((len(images), hmax, wmax, 3), np.uint8)
            gate = np.zeros((len(images), hmax, wmax), np.uint8)
        sizes = np.zeros((len(images), 2), np.int64)
        for c, im in enumerate(images):
            h, w = im.shape[:2]
            stack[c, :h, :w] = im
            if gates is None:
                gate[c, :h, :w] = 1
            else:
                np.not_equal(gates[c], 0, out=gate[c, :h, :w].view(np.bool_))
            if unseen is not None and unseen[c] is not None:
                gate[c, :h, :w][unseen[c]] = 0
            sizes[c] = (w, h)
        return cls(P, sizes, stack, gate, gates is not None, fx, box)


@dataclass
class CarveResult:
    """Occupancy of a photo method, the colours of its surface voxels and what the carving did."""

    occupancy: np.ndarray                  # uint8 [nx, ny, nz]
    surface_rgb: np.ndarray | None = None  # uint8 (N, 3), for grid.surface_indices(occupancy)
    rounds: int = 0                        # sweeps rounds (space carving) or iterations (GVC)
    tested: int = 0                        # voxel tests
    carved: int = 0
    timings: dict = field(default_factory=dict)
    history: list = field(default_factory=list)  # GVC: linear indices carved per iteration
    test: PhotoTest | None = None  # the test as applied (after calibration)
    bufs: object = None            # GVC, space carving: the item buffers, exact for occupancy (a stream
    #                                updates them in place for its next frame set, and recycles their
    #                                arrays once it has let them go: read them before the next frame sets)


class SurfaceColours:
    """A stream's surface colours, kept per voxel across frame sets: a voxel's colour is taken again
    when its views changed (dirty), when it was not occupied throughout since it was taken, or never."""

    def __init__(self, size: int):
        self.rgb = np.zeros((size, 3), np.uint8)
        self.valid = np.zeros(size, np.uint8)


@dataclass
class Carry:
    """What a stream carries into a photo method from its previous frame set (temporal.py): the voxels
    to test first (the rest keep their verdicts), those whose views changed (their colours are taken
    again), the kept colours, each voxel's last inconsistency and the same with one view fewer (written
    by the method), and what to test once the carving converged."""

    todo: np.ndarray                  # linear indices
    dirty: np.ndarray                 # uint8 over the grid
    colours: SurfaceColours
    ratios: np.ndarray                # float32 over the grid, times the calibration's scale (see PhotoTest)
    spare: np.ndarray                 # the same with one view fewer (one more outlier dropped)
    more: object = None               # (occ, bufs) -> voxels to test once the carving converged (modifies both)

"""Generalized voxel coloring (Culbertson, Malzbender & Slabaugh): carving with exact visibility.

A view sees a voxel when the ray through the pixel of its centre meets that voxel first (item
buffers, visibility.py). Every voxel some view sees is tested with the views that see it; all the
inconsistent ones are carved at once and their pixels re-cast. A carve changes only what the re-cast
pixels see, and only their new owners gain views, so only those are tested next; when a round carves
nothing, every voxel left is consistent with the views that see it in the final shape. The test is
monotone (consistency.py), so the result, the photo hull, does not depend on the carving order or on
where the carving starts, as long as the start holds it. Voxels no view sees are kept: unseen space
belongs to the photo hull by definition.
"""
from __future__ import annotations

import time

import numba as nb
import numpy as np

from ..grid import VoxelGrid, surface_indices
from .consistency import inconsistency, inconsistency_into, sample_view
from .photo import CarveResult, PhotoTest, PhotoViews
from .projection import pixel_of, ray_frames, unravel, voxel_centre
from .sweep import is_surface
from .visibility import ItemBuffers, march


@nb.njit(cache=True, inline="always")
def _seen_samples(v, P, sizes, fx, images, gate, owner, origin, s, ny, nz, cams, r, means, within, nshift, active):
    """active[c]: camera c (of the `cams` marks) sees voxel v, with its sample in means/within/nshift.
    Returns v's centre."""
    i, j, k = unravel(v, ny, nz)
    x, y, z = voxel_centre(origin, s, i, j, k)
    for c in range(P.shape[0]):
        active[c] = False
        if not cams[c]:
            continue
        col, row, inside = pixel_of(P, sizes, c, x, y, z)
        if inside and owner[c, row, col] == v:
            sample_view(P, sizes, fx, images, gate, c, x, y, z, 0.5 * s, r, means, within, nshift)
            active[c] = nshift[c] > 0
    return x, y, z


@nb.njit(cache=True, nogil=True, parallel=True)
def _test_kernel(voxels, camsets, axis, occ, P, sizes, fx, images, gate, owner, origin, s, test, tau2, noise2, fmax,
                 outliers, r, min_views, ratio):
    """ratio[n]: inconsistency of voxel voxels[n] with the cameras of camsets[row] that see it (row: the
    voxel's slice along `axis`, or 0 when axis < 0); 0 for voxels that are empty."""
    nx, ny, nz = occ.shape
    C = P.shape[0]
    S = (2 * r + 1) ** 2
    N = voxels.shape[0]
    chunks = min(N, 64)
    for q in nb.prange(chunks):  # scratch arrays once per chunk, not per voxel
        means = np.empty((C, S, 3))
        within = np.zeros(C)
        nshift = np.zeros(C, np.int64)
        active = np.zeros(C, np.bool_)
        pairs = np.zeros((C, C))
        alive = np.empty(C, np.bool_)
        for n in range(q * N // chunks, (q + 1) * N // chunks):
            v = voxels[n]
            i, j, k = unravel(v, ny, nz)
            if occ[i, j, k] == 0 or not is_surface(occ, i, j, k):
                ratio[n] = 0.0
                continue
            cams = camsets[0] if axis < 0 else camsets[(i, j, k)[axis]]
            _seen_samples(v, P, sizes, fx, images, gate, owner, origin, s, ny, nz, cams, r, means, within, nshift,
                          active)
            ratio[n] = inconsistency_into(means, within, nshift, active, test, tau2, noise2, fmax, outliers, min_views,
                                          pairs, alive)


@nb.njit(cache=True, nogil=True, parallel=True)
def _colour_kernel(ijk, P, sizes, fx, images, gate, owner, origin, s, ny, nz, test, tau2, noise2, fmax, outliers, out):
    C = P.shape[0]
    cams = np.ones(C, np.uint8)
    for n in nb.prange(ijk.shape[0]):
        v = (ijk[n, 0] * ny + ijk[n, 1]) * nz + ijk[n, 2]
        vals = np.empty((C, 3))
        means = np.empty((C, 1, 3))
        within = np.zeros(C)
        nshift = np.zeros(C, np.int64)
        active = np.zeros(C, np.bool_)
        x, y, z = _seen_samples(v, P, sizes, fx, images, gate, owner, origin, s, ny, nz, cams, 0, means, within,
                                nshift, active)
        inconsistency(means, within, nshift, active, test, tau2, noise2, fmax, outliers)  # drops the outliers
        # the median over the views that see it of its centre's pixel (a footprint's mean blurs the
        # texture; the median leaves out a grazing view's mixed pixel); seen by none: over the views
        # that image it
        k = 0
        for c in range(C):
            if active[c]:
                cc, rr, _ = pixel_of(P, sizes, c, x, y, z)
                for ch in range(3):
                    vals[k, ch] = images[c, rr, cc, ch]
                k += 1
        if k == 0:
            for c in range(C):
                cc, rr, inside = pixel_of(P, sizes, c, x, y, z)
                if inside:
                    for ch in range(3):
                        vals[k, ch] = images[c, rr, cc, ch]
                    k += 1
        for ch in range(3):
            out[n, ch] = np.uint8(np.median(vals[:k, ch]) + 0.5) if k > 0 else 128


def surface_colours(views: PhotoViews, grid: VoxelGrid, bufs: ItemBuffers, occ: np.ndarray,
                    test: PhotoTest) -> np.ndarray:
    """RGB (N, 3) of surface_indices(occ): the median, over the views that see each voxel (outliers
    dropped), of its centre's pixel."""
    ijk = surface_indices(occ)
    out = np.zeros((len(ijk), 3), np.uint8)
    if len(ijk):
        _colour_kernel(ijk, views.P, views.sizes, views.fx, views.images, views.gate, bufs.owner, bufs.origin, bufs.s,
                       grid.shape[1], grid.shape[2], test.test, test.tau2, test.noise2, test.fmax, test.outliers, out)
    return out


def carve(bufs: ItemBuffers, occ: np.ndarray, carved: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """Empty `carved` (linear indices) in occ and re-cast their pixels; returns the pixels' new owners,
    the only voxels whose views changed (each once)."""
    occ.reshape(-1)[carved] = 0
    return bufs.recast(occ, carved, flags)


def test_voxels(views: PhotoViews, bufs: ItemBuffers, occ: np.ndarray, voxels: np.ndarray, test: PhotoTest,
                camsets: np.ndarray | None = None, axis: int = -1, min_views: int = 2) -> np.ndarray:
    """Inconsistency (statistic / limit; > 1 carves) of each voxel (linear indices) with the views that
    see it under the buffers; 0 for empty voxels. camsets (slices along `axis`, C): which cameras test
    a voxel of each slice (None: all)."""
    ratio = np.zeros(len(voxels))
    if len(voxels):
        if camsets is None:
            camsets, axis = np.ones((1, len(views.P)), np.uint8), -1
        _test_kernel(voxels, camsets, axis, occ, views.P, views.sizes, views.fx, views.images, views.gate, bufs.owner,
                     bufs.origin, bufs.s, *test.args(), min_views, ratio)
    return ratio


# Calibration: raise the limit until 95 % of the rim voxels pass, each with its most discordant view
# dropped (RIM_DROP: a grazing view's footprint mixes what lies along the rim). A rim voxel projects onto silhouette
# edges in at least three views: the hull is pinned to the object there (one edge alone also lines
# ghost volume the hull adds between few views). Fewer than 20 of them: no calibration.
CALIBRATION_QUANTILE = 0.95
RIM_VIEWS = 3
RIM_DROP = 1


@nb.njit(cache=True, nogil=True, parallel=True)
def _rim_kernel(ijk, hull, P, sizes, fx, images, gate, edge, centres, Minv, origin, s, test, tau2, noise2, fmax,
                outliers, r, ratio):
    """ratio[n]: inconsistency of hull voxel ijk[n] with the views that see it in the hull, when its
    centre falls on the silhouette edge of RIM_VIEWS views or more; -1 otherwise."""
    C = P.shape[0]
    S = (2 * r + 1) ** 2
    nx, ny, nz = hull.shape
    for n in nb.prange(ijk.shape[0]):
        v = (ijk[n, 0] * ny + ijk[n, 1]) * nz + ijk[n, 2]
        x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
        k = 0
        for c in range(C):
            col, row, inside = pixel_of(P, sizes, c, x, y, z)
            if inside and edge[c, row, col]:
                k += 1
        ratio[n] = -1.0
        if k < RIM_VIEWS:
            continue
        means = np.empty((C, S, 3))
        within = np.zeros(C)
        nshift = np.zeros(C, np.int64)
        active = np.zeros(C, np.bool_)
        for c in range(C):
            col, row, inside = pixel_of(P, sizes, c, x, y, z)
            if not inside or not gate[c, row, col]:
                continue
            dx = Minv[c, 0, 0] * col + Minv[c, 0, 1] * row + Minv[c, 0, 2]
            dy = Minv[c, 1, 0] * col + Minv[c, 1, 1] * row + Minv[c, 1, 2]
            dz = Minv[c, 2, 0] * col + Minv[c, 2, 1] * row + Minv[c, 2, 2]
            w, _ = march(centres[c, 0], centres[c, 1], centres[c, 2], dx, dy, dz, 0.0, origin, s, hull)
            if w == v:
                sample_view(P, sizes, fx, images, gate, c, x, y, z, 0.5 * s, r, means, within, nshift)
                active[c] = nshift[c] > 0
        ratio[n] = inconsistency(means, within, nshift, active, test, tau2, noise2, fmax, outliers)


def calibrated(views: PhotoViews, grid: VoxelGrid, hull: np.ndarray, test: PhotoTest,
               quantile: float = CALIBRATION_QUANTILE) -> PhotoTest:
    """The test with its threshold raised (never lowered) so that `quantile` of the visual hull's rim
    voxels pass with the views that see them in the hull. A rim voxel's centre falls on the silhouette
    edges of RIM_VIEWS views or more, where the hull touches the object: its inconsistency is what this
    rig's lighting (view-dependent shading on the Middlebury sets), noise and calibration make of true
    surface. It depends on the hull and the images only, not on what any carving did, so a frame
    carved from its predecessor's result calibrates as it would from scratch. A no-op without
    silhouettes or when test.calibrate is off."""
    if not test.calibrate or not views.has_silhouettes:
        return test
    import cv2

    edge = np.zeros_like(views.gate)
    for c in range(len(edge)):
        edge[c] = views.gate[c] & ~cv2.erode(views.gate[c], np.ones((3, 3), np.uint8)) & 1
    hull = np.ascontiguousarray(hull, np.uint8)
    ijk = surface_indices(hull)
    ratio = np.zeros(len(ijk))
    if len(ijk):
        centres, Minv = ray_frames(views.P)
        _rim_kernel(np.ascontiguousarray(ijk, np.int64), hull, views.P, views.sizes, views.fx, views.images,
                    views.gate, edge, centres, Minv, np.asarray(grid.origin, np.float64), grid.voxel_size,
                    test.test, test.tau2, test.noise2, test.fmax, test.outliers + RIM_DROP, test.r_pixels, ratio)
    ratio = ratio[ratio >= 0]
    if len(ratio) < 20:
        return test
    scale = float(np.quantile(ratio, quantile))
    return test.scaled(scale) if scale > 1.0 else test


def prepare(name: str, views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest,
            hull: np.ndarray | None, bufs: ItemBuffers | None) -> tuple[np.ndarray, PhotoTest, ItemBuffers]:
    """What a carving method starts with: its own copy of `start`, the test calibrated on the hull
    (default: start), and item buffers cast on start (unless given)."""
    if start.shape != grid.shape:
        raise ValueError(f"{name}: start occupancy {start.shape} does not match the grid {grid.shape}")
    occ = np.ascontiguousarray(start, dtype=np.uint8).copy()
    test = calibrated(views, grid, start if hull is None else hull, test)
    if bufs is None:
        bufs = ItemBuffers(views.P, views.sizes, views.gate, grid.origin, grid.voxel_size)
        bufs.cast(occ, surface_indices(occ))
    return occ, test, bufs


def gvc(views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest, keep_history: bool = False,
        max_iterations: int = 100_000, hull: np.ndarray | None = None, bufs: ItemBuffers | None = None) -> CarveResult:
    """Carve `start` (uint8 occupancy, not modified) to the photo hull with exact visibility.

    hull: the visual hull that calibrates the test (default: start); bufs: item buffers already cast
    on start (modified)."""
    t0 = time.perf_counter()
    occ, test, bufs = prepare("gvc", views, grid, start, test, hull, bufs)
    timings = {"cast": time.perf_counter() - t0, "test": 0.0, "recast": 0.0}
    flags = np.zeros(grid.size, np.uint8)  # scratch for the kernels that list voxels once
    result = CarveResult(occ)
    todo = bufs.owners()  # a voxel no pixel sees is kept
    while len(todo) and result.rounds < max_iterations:
        t1 = time.perf_counter()
        carved = todo[test_voxels(views, bufs, occ, todo, test) > 1.0]
        result.tested += len(todo)
        t2 = time.perf_counter()
        timings["test"] += t2 - t1
        if not len(carved):
            break
        result.carved += len(carved)
        result.rounds += 1
        if keep_history:
            result.history.append(carved)
        todo = carve(bufs, occ, carved, flags)
        timings["recast"] += time.perf_counter() - t2
    t3 = time.perf_counter()
    result.surface_rgb = surface_colours(views, grid, bufs, occ, test)
    timings["colour"] = time.perf_counter() - t3
    result.timings = timings
    result.test = test
    return result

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

from ..grid import VoxelGrid, occupied_box, surface_indices
from ..parallel import pick, pick_scan, serial_twin
from .consistency import inconsistency, inconsistency_into, sample_view
from .photo import CarveResult, Carry, PhotoTest, PhotoViews, SurfaceColours
from .projection import pixel_of, ray_frames, unravel, voxel_centre
from .sweep import is_surface
from .visibility import NO_OWNER, ItemBuffers, box_entry, march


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
                 outliers, r, min_views, ratio, spare):
    """ratio[n]: inconsistency of voxel voxels[n] with the cameras of camsets[row] that see it (row: the
    voxel's slice along `axis`, or 0 when axis < 0); 0 for voxels that are empty. spare[n] (when spare
    has N entries): for a voxel that fails, its inconsistency with one more view dropped, a bound on
    what it is once it loses any one view."""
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
        seen = np.zeros(C, np.bool_)
        pairs = np.zeros((C, C))
        alive = np.empty(C, np.bool_)
        for n in range(q * N // chunks, (q + 1) * N // chunks):
            v = voxels[n]
            i, j, k = unravel(v, ny, nz)
            if occ[i, j, k] == 0 or not is_surface(occ, i, j, k):
                ratio[n] = 0.0
                if spare.shape[0] == N:
                    spare[n] = 0.0
                continue
            cams = camsets[0] if axis < 0 else camsets[(i, j, k)[axis]]
            _seen_samples(v, P, sizes, fx, images, gate, owner, origin, s, ny, nz, cams, r, means, within, nshift,
                          active)
            seen[:] = active
            ratio[n] = inconsistency_into(means, within, nshift, active, test, tau2, noise2, fmax, outliers, min_views,
                                          pairs, alive)
            if spare.shape[0] == N:
                spare[n] = ratio[n]
                if ratio[n] > 1.0:
                    spare[n] = inconsistency_into(means, within, nshift, seen, test, tau2, noise2, fmax, outliers + 1,
                                                  min_views, pairs, alive)


_test_kernel_serial = serial_twin(_test_kernel)  # most rounds test a few dozen voxels


@nb.njit(cache=True, inline="always")
def _median(vals, k, ch, tmp):
    """Median of vals[:k, ch] (k >= 1, a few views): insertion sort into tmp, no allocation."""
    for a in range(k):
        x = vals[a, ch]
        b = a
        while b > 0 and tmp[b - 1] > x:
            tmp[b] = tmp[b - 1]
            b -= 1
        tmp[b] = x
    return tmp[k // 2] if k % 2 else 0.5 * (tmp[k // 2 - 1] + tmp[k // 2])


@nb.njit(cache=True, nogil=True, parallel=True)
def _colour_kernel(ijk, P, sizes, fx, images, gate, owner, origin, s, ny, nz, test, tau2, noise2, fmax, outliers, out,
                   seen):
    C = P.shape[0]
    cams = np.ones(C, np.uint8)
    N = ijk.shape[0]
    chunks = min(N, 64)
    for q in nb.prange(chunks):  # scratch arrays once per chunk, not per voxel
        vals = np.empty((C, 3))
        tmp = np.empty(C)
        means = np.empty((C, 1, 3))
        within = np.zeros(C)
        nshift = np.zeros(C, np.int64)
        active = np.zeros(C, np.bool_)
        for n in range(q * N // chunks, (q + 1) * N // chunks):
            v = (ijk[n, 0] * ny + ijk[n, 1]) * nz + ijk[n, 2]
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
            seen[n] = k > 0
            if k == 0:
                for c in range(C):
                    cc, rr, inside = pixel_of(P, sizes, c, x, y, z)
                    if inside:
                        for ch in range(3):
                            vals[k, ch] = images[c, rr, cc, ch]
                        k += 1
            for ch in range(3):
                out[n, ch] = np.uint8(_median(vals, k, ch, tmp) + 0.5) if k > 0 else 128


def surface_colours(views: PhotoViews, grid: VoxelGrid, bufs: ItemBuffers, occ: np.ndarray,
                    test: PhotoTest, keep: SurfaceColours | None = None,
                    dirty: np.ndarray | None = None) -> np.ndarray:
    """RGB (N, 3) of surface_indices(occ): the median, over the views that see each voxel (outliers
    dropped), of its centre's pixel. keep: colours kept from earlier frame sets, taken again only for
    the voxels marked in `dirty` (uint8 over the grid) or not valid (updated)."""
    ijk = surface_indices(occ)
    if keep is not None:
        pick_scan(_drop_left, _drop_left_serial, occ.size)(keep.valid, occ.reshape(-1))  # left the shape: stale
        lin = (ijk[:, 0] * grid.shape[1] + ijk[:, 1]) * grid.shape[2] + ijk[:, 2]
        need = (keep.valid[lin] == 0) | (dirty[lin] != 0) if dirty is not None else keep.valid[lin] == 0
        redo = lin[need]
        if len(redo):
            # a voxel no view sees takes the pixels that image it, whoever owns them: taken every time
            keep.rgb[redo], keep.valid[redo] = _colours_of(views, grid, bufs, test, ijk[need])
        return keep.rgb[lin]
    return _colours_of(views, grid, bufs, test, ijk)[0]


@nb.njit(cache=True, nogil=True, parallel=True)
def _drop_left(valid, occ):
    """valid &= occ (uint8, 1-D), reading valid 8 entries at a time: few voxels hold a colour."""
    n8 = valid.shape[0] // 8
    words = valid[:n8 * 8].view(np.uint64)
    for q in nb.prange(n8):
        if words[q]:
            for v in range(8 * q, 8 * q + 8):
                if valid[v] and not occ[v]:
                    valid[v] = 0
    for v in range(8 * n8, valid.shape[0]):
        if valid[v] and not occ[v]:
            valid[v] = 0


_drop_left_serial = serial_twin(_drop_left)  # a scan: serial where it is faster (parallel.pick_scan)


def warmup_stream() -> None:
    """Run the kernels that only a stream's frame sets reach (dropping kept colours), both variants, on
    tiny inputs: a carving from scratch, which the warm-up runs, never calls them."""
    valid, occ = np.zeros(16, np.uint8), np.zeros(16, np.uint8)
    _drop_left(valid, occ)
    _drop_left_serial(valid, occ)


def _colours_of(views, grid, bufs, test, ijk):
    """(RGB (N, 3), seen (N,) uint8: some view sees the voxel) of the voxels ijk."""
    out = np.zeros((len(ijk), 3), np.uint8)
    seen = np.zeros(len(ijk), np.uint8)
    if len(ijk):
        _colour_kernel(np.ascontiguousarray(ijk, np.int64), views.P, views.sizes, views.fx, views.images, views.gate,
                       bufs.owner, bufs.origin, bufs.s, grid.shape[1], grid.shape[2], test.test, test.tau2,
                       test.noise2, test.fmax, test.outliers, out, seen)
    return out, seen


def carve(bufs: ItemBuffers, occ: np.ndarray, carved: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """Empty `carved` (linear indices) in occ and re-cast their pixels; returns the pixels' new owners,
    the only voxels whose views changed (each once)."""
    occ.reshape(-1)[carved] = 0
    return bufs.recast(occ, carved, flags)


def test_voxels(views: PhotoViews, bufs: ItemBuffers, occ: np.ndarray, voxels: np.ndarray, test: PhotoTest,
                camsets: np.ndarray | None = None, axis: int = -1, min_views: int = 2,
                spare: np.ndarray | None = None) -> np.ndarray:
    """Inconsistency (statistic / limit; > 1 carves) of each voxel (linear indices) with the views that
    see it under the buffers; 0 for empty voxels. camsets (slices along `axis`, C): which cameras test
    a voxel of each slice (None: all); spare (len(voxels), written): for the voxels that fail, the
    inconsistency with one view fewer (_test_kernel)."""
    ratio = np.zeros(len(voxels))
    spare = NO_SPARE if spare is None else spare
    if len(voxels):
        if camsets is None:
            camsets, axis = np.ones((1, len(views.P)), np.uint8), -1
        pick(_test_kernel, _test_kernel_serial, len(voxels))(
            voxels, camsets, axis, occ, views.P, views.sizes, views.fx, views.images, views.gate, bufs.owner,
            bufs.origin, bufs.s, *test.args(), min_views, ratio, spare)
    return ratio


NO_SPARE = np.zeros(0)


# Calibration: raise the limit until 95 % of the rim voxels pass, each with its most discordant view
# dropped (RIM_DROP: a grazing view's footprint mixes what lies along the rim). A rim voxel projects onto silhouette
# edges in at least three views: the hull is pinned to the object there (one edge alone also lines
# ghost volume the hull adds between few views). Fewer than 20 of them: no calibration.
CALIBRATION_QUANTILE = 0.95
RIM_VIEWS = 3
RIM_DROP = 1


@nb.njit(cache=True, inline="always")
def _on_edge(gate, c, row, col):
    """Gated pixel with an ungated 8-neighbour (the silhouette's edge: gate & ~erode(gate, 3x3), the
    array's border replicated)."""
    if not gate[c, row, col]:
        return False
    H, W = gate.shape[1], gate.shape[2]
    for rr in range(max(row - 1, 0), min(row + 2, H)):
        for cc in range(max(col - 1, 0), min(col + 2, W)):
            if not gate[c, rr, cc]:
                return True
    return False


@nb.njit(cache=True, nogil=True, parallel=True)
def _rim_kernel(ijk, hull, lo, hi, P, sizes, fx, images, gate, centres, Minv, origin, s, test, tau2, noise2, fmax,
                outliers, r, owner, ratio):
    """ratio[n]: inconsistency of hull voxel ijk[n] with the views that see it in the hull, when its
    centre falls on the silhouette edge of RIM_VIEWS views or more; -1 otherwise. owner: item buffers
    cast on the hull, read instead of marching the ray (empty: march)."""
    C = P.shape[0]
    S = (2 * r + 1) ** 2
    nx, ny, nz = hull.shape
    cast = owner.shape[0] == C
    for n in nb.prange(ijk.shape[0]):
        v = (ijk[n, 0] * ny + ijk[n, 1]) * nz + ijk[n, 2]
        x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
        k = 0
        for c in range(C):
            col, row, inside = pixel_of(P, sizes, c, x, y, z)
            if inside and _on_edge(gate, c, row, col):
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
            if cast:  # the ray through this pixel's centre meets v first exactly when the buffer says so
                if owner[c, row, col] == v:
                    sample_view(P, sizes, fx, images, gate, c, x, y, z, 0.5 * s, r, means, within, nshift)
                    active[c] = nshift[c] > 0
                continue
            dx = Minv[c, 0, 0] * col + Minv[c, 0, 1] * row + Minv[c, 0, 2]
            dy = Minv[c, 1, 0] * col + Minv[c, 1, 1] * row + Minv[c, 1, 2]
            dz = Minv[c, 2, 0] * col + Minv[c, 2, 1] * row + Minv[c, 2, 2]
            # from where the ray enters the hull's bounding box (lo..hi): nothing of the hull lies before
            t0 = box_entry(centres[c, 0], centres[c, 1], centres[c, 2], dx, dy, dz, lo, hi)
            w, _ = march(centres[c, 0], centres[c, 1], centres[c, 2], dx, dy, dz, t0 * (1 - 1e-7), origin, s, hull)
            if w == v:
                sample_view(P, sizes, fx, images, gate, c, x, y, z, 0.5 * s, r, means, within, nshift)
                active[c] = nshift[c] > 0
        ratio[n] = inconsistency(means, within, nshift, active, test, tau2, noise2, fmax, outliers)


def rim_ratios(views: PhotoViews, grid: VoxelGrid, hull: np.ndarray, test: PhotoTest,
               ijk: np.ndarray | None = None, rows: np.ndarray | None = None,
               bufs: ItemBuffers | None = None) -> np.ndarray:
    """The inconsistencies that calibrate the test: of the hull's rim voxels among `ijk` (default: the
    hull's surface voxels) with the views that see them in the hull (see calibrated). rows: the
    hull's occupied_rows, where the caller has them; bufs: item buffers cast on the hull, where the
    caller has them (their owners say who sees what, without marching a ray)."""
    ratio = rim_ratios_of(views, grid, hull, test, surface_indices(hull, rows) if ijk is None else ijk, rows, bufs)
    return ratio[ratio >= 0]


def rim_ratios_of(views: PhotoViews, grid: VoxelGrid, hull: np.ndarray, test: PhotoTest,
                  ijk: np.ndarray, rows: np.ndarray | None = None, bufs: ItemBuffers | None = None) -> np.ndarray:
    """Per voxel of `ijk` (hull surface voxels): its rim inconsistency, -1 where it is not a rim voxel;
    bufs: as rim_ratios."""
    ratio = np.zeros(len(ijk))
    if len(ijk):
        hull = np.ascontiguousarray(hull, np.uint8)
        centres, Minv = ray_frames(views.P)
        i0, i1 = occupied_box(hull, rows)
        origin = np.asarray(grid.origin, np.float64)
        lo, hi = origin + i0 * grid.voxel_size, origin + np.maximum(i1, i0) * grid.voxel_size
        _rim_kernel(np.ascontiguousarray(ijk, np.int64), hull, lo, hi, views.P, views.sizes, views.fx, views.images,
                    views.gate, centres, Minv, np.asarray(grid.origin, np.float64), grid.voxel_size,
                    test.test, test.tau2, test.noise2, test.fmax, test.outliers + RIM_DROP, test.r_pixels,
                    NO_OWNER if bufs is None else bufs.owner, ratio)
    return ratio


def scaled_by(test: PhotoTest, ratios: np.ndarray, quantile: float = CALIBRATION_QUANTILE) -> PhotoTest:
    """The test raised so that `quantile` of the rim `ratios` pass (never lowered; fewer than 20 rim
    voxels: unchanged)."""
    if len(ratios) < 20:
        return test
    scale = float(np.quantile(ratios, quantile))
    return test.scaled(scale) if scale > 1.0 else test


def calibrated(views: PhotoViews, grid: VoxelGrid, hull: np.ndarray, test: PhotoTest,
               quantile: float = CALIBRATION_QUANTILE, rows: np.ndarray | None = None,
               bufs: ItemBuffers | None = None, ijk: np.ndarray | None = None) -> PhotoTest:
    """The test with its threshold raised (never lowered) so that `quantile` of the visual hull's rim
    voxels pass with the views that see them in the hull. A rim voxel's centre falls on the silhouette
    edges of RIM_VIEWS views or more, where the hull touches the object: its inconsistency is what this
    rig's lighting (view-dependent shading on the Middlebury sets), noise and calibration make of true
    surface. It depends on the hull and the images only, not on what any carving did, so a frame
    carved from its predecessor's result calibrates as it would from scratch. A no-op without
    silhouettes or when test.calibrate is off. rows: the hull's occupied_rows, where known; bufs: item
    buffers cast on the hull, where cast already (see rim_ratios); ijk: the hull's surface voxels, where
    listed already."""
    if not test.calibrate or not views.has_silhouettes:
        return test
    return scaled_by(test, rim_ratios(views, grid, hull, test, ijk, rows, bufs), quantile)


def hull_buffers(views: PhotoViews, grid: VoxelGrid, hull: np.ndarray,
                 ijk: np.ndarray | None = None, reuse: ItemBuffers | None = None) -> ItemBuffers:
    """Item buffers cast on `hull` (uint8 occupancy); ijk: its surface voxels, where listed already;
    reuse: buffers nobody reads any more, whose arrays these take over."""
    bufs = ItemBuffers(views.P, views.sizes, views.gate, grid.origin, grid.voxel_size, reuse=reuse)
    bufs.cast(hull, surface_indices(hull) if ijk is None else ijk)
    return bufs


def prepare(name: str, views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest,
            hull: np.ndarray | None, bufs: ItemBuffers | None) -> tuple[np.ndarray, PhotoTest, ItemBuffers]:
    """What a carving method starts with: its own copy of `start`, the test calibrated on the hull
    (default: start), and item buffers cast on start (unless given). Carving from the hull itself, the
    calibration reads who sees which rim voxel from those buffers instead of marching rays."""
    if start.shape != grid.shape:
        raise ValueError(f"{name}: start occupancy {start.shape} does not match the grid {grid.shape}")
    occ = np.ascontiguousarray(start, dtype=np.uint8).copy()
    ijk = None
    if bufs is None:
        ijk = surface_indices(occ)
        bufs = hull_buffers(views, grid, occ, ijk)
    from_hull = hull is None or hull is start
    test = calibrated(views, grid, start if hull is None else hull, test, bufs=bufs if from_hull else None,
                      ijk=ijk if from_hull else None)
    return occ, test, bufs


def gvc(views: PhotoViews, grid: VoxelGrid, start: np.ndarray, test: PhotoTest, keep_history: bool = False,
        max_iterations: int = 100_000, hull: np.ndarray | None = None, bufs: ItemBuffers | None = None,
        carry: Carry | None = None) -> CarveResult:
    """Carve `start` (uint8 occupancy, not modified) to the photo hull with exact visibility.

    hull: the visual hull that calibrates the test (default: start); bufs: item buffers already cast
    on start (modified, returned in the result); carry: a stream's (temporal.py): test carry.todo first
    instead of every voxel a view sees, and keep the colours of the voxels whose views did not change."""
    t0 = time.perf_counter()
    occ, test, bufs = prepare("gvc", views, grid, start, test, hull, bufs)
    timings = {"cast": time.perf_counter() - t0, "test": 0.0, "recast": 0.0}
    flags = np.zeros(grid.size, np.uint8)  # scratch for the kernels that list voxels once
    result = CarveResult(occ)
    todo = bufs.owners() if carry is None or carry.todo is None else carry.todo  # a voxel no pixel sees is kept
    tested = [todo]
    while result.rounds < max_iterations:
        if not len(todo):  # converged: a stream may have more to test (temporal.Shadows)
            todo = carry.more(occ, bufs) if carry is not None and carry.more is not None else todo
            if not len(todo):
                break
            tested.append(todo)
        t1 = time.perf_counter()
        spare = None if carry is None else np.empty(len(todo))
        ratio = test_voxels(views, bufs, occ, todo, test, spare=spare)
        if carry is not None:
            carry.ratios[todo] = ratio * test.scale  # in the uncalibrated limit's units: comparable across frames
            carry.spare[todo] = spare * test.scale
        carved = todo[ratio > 1.0]
        result.tested += len(todo)
        t2 = time.perf_counter()
        timings["test"] += t2 - t1
        todo = carved
        if not len(carved):
            continue
        result.carved += len(carved)
        result.rounds += 1
        if keep_history:
            result.history.append(carved)
        todo = carve(bufs, occ, carved, flags)
        tested.append(todo)
        timings["recast"] += time.perf_counter() - t2
    t3 = time.perf_counter()
    if carry is not None:  # what the carving re-cast has new views too
        for voxels in tested:
            carry.dirty[voxels] = 1
    result.surface_rgb = surface_colours(views, grid, bufs, occ, test, carry and carry.colours,
                                         carry and carry.dirty)
    timings["colour"] = time.perf_counter() - t3
    result.timings = timings
    result.test = test
    result.bufs = bufs
    return result

"""Seeding a frame with the previous frame's result: what changed, where the carving starts, and what
the start misses.

Changed pixels (the gate, or the colour beyond the noise) mark the 4^3 blocks a change can reach
(changed_blocks); the start is the previous result within the hull, and the hull (or the seed: the
previous result dilated by the motion bound) in those blocks (start_kernel). The start is checked
(temporal.py): hull voxels beyond the previous hull's reach, and silhouette pixels (or, without
silhouettes, changed pixels) whose ray meets no voxel of the start, say where something is new or
moved farther than a bound. The hull there, and the hull connected to it, joins the start.

Unexplained pixels come from the start's item buffers (owner < 0 on a gated pixel: the ray misses
it). They are opened with a 3x3 square first: one- and two-pixel slivers along the edges of the
projection are rounding between voxel centres and pixels, not a new object.
"""
from __future__ import annotations

import cv2
import numba as nb
import numpy as np

from ..grid import VoxelGrid, occupied_rows
from ..parallel import pick_scan, serial_twin
from .projection import cover, voxel_centre
from .sweep import is_surface
from .visibility import flagged

BLOCK = 4  # voxels per block edge of the detection regions
NO_BLOCKS = np.zeros((1, 1, 1), np.uint8)  # add_detections without blocks or voxels
NO_VOXELS = NO_BLOCKS
ALL_BLOCKS = np.zeros((0, 0, 0), np.uint8)  # detection_blocks over every block (never a grid's block shape)


def dilate(occ: np.ndarray, radius: int) -> np.ndarray:
    """occ (uint8 [nx, ny, nz]) dilated by `radius` voxels along each axis (a cube, which holds the
    ball of that radius), with OpenCV's separable rectangle dilation along x, y and z in turn, inside
    the occupied bounding box grown by the radius."""
    occ = np.ascontiguousarray(occ, np.uint8)
    if radius <= 0 or not occ.any():
        return occ.copy()
    nx, ny, nz = occ.shape
    idx = np.nonzero(occ.any(axis=(1, 2)))[0]
    jdx = np.nonzero(occ.any(axis=(0, 2)))[0]
    kdx = np.nonzero(occ.any(axis=(0, 1)))[0]
    lo = (max(idx[0] - radius, 0), max(jdx[0] - radius, 0), max(kdx[0] - radius, 0))
    hi = (min(idx[-1] + radius + 1, nx), min(jdx[-1] + radius + 1, ny), min(kdx[-1] + radius + 1, nz))
    sub = np.ascontiguousarray(occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
    a, b, c = sub.shape
    w = 2 * radius + 1
    # z: rows (i, j), columns k
    sub = cv2.dilate(sub.reshape(a * b, c), np.ones((1, w), np.uint8)).reshape(a, b, c)
    # x: rows i, columns (j, k)
    sub = cv2.dilate(sub.reshape(a, b * c), np.ones((w, 1), np.uint8)).reshape(a, b, c)
    # y: rows (i, k), columns j
    t = np.ascontiguousarray(sub.transpose(0, 2, 1))
    t = cv2.dilate(t.reshape(a * c, b), np.ones((1, w), np.uint8)).reshape(a, c, b)
    out = np.zeros_like(occ)
    out[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = t.transpose(0, 2, 1)
    return out


def unexplained(foreground: np.ndarray, owner: np.ndarray, box: np.ndarray | None = None,
                out: np.ndarray | None = None, written: np.ndarray | None = None) -> tuple[np.ndarray, int, int]:
    """Foreground pixels (C, H, W nonzero) whose ray meets no voxel of the start (item buffer owner < 0),
    opened (uint8 0/1), how many, and the number of foreground pixels. box: (C, 4) x, y, w, h holding
    each camera's foreground (default: the whole image). out: a zeroed (C, H, W) uint8 array to write
    them in (default: a new one); written ((C, 4), written): the box x, y, w, h outside which each
    camera's are all 0 (0 0 0 0: none), so that a caller can clear only that."""
    C, H, W = foreground.shape
    box = np.tile(np.array([0, 0, W, H], np.int64), (C, 1)) if box is None else np.asarray(box, np.int64)
    bad = np.zeros(foreground.shape, np.uint8) if out is None else out
    counts = np.zeros((C, H, 2), np.int64)  # per row: foreground pixels, and the first column unexplained
    span = np.zeros((C, H, 2), np.int64)    # the first and one past the last unexplained column, per row
    _unexplained_kernel(foreground, owner, box, bad, counts, span)
    if written is not None:
        written[:] = 0
    square = np.ones((3, 3), np.uint8)
    n_bad = 0
    for c in range(C):
        rows = np.flatnonzero(counts[c, :, 1])
        if not len(rows):
            continue
        # opened within the bounding box of what is unexplained: an opening lies inside its set, and
        # outside the box everything is 0, as the constant border says
        y0, y1 = int(rows[0]), int(rows[-1]) + 1
        x0, x1 = int(span[c, rows, 0].min()), int(span[c, rows, 1].max())
        roi = np.s_[y0:y1, x0:x1]
        bad[c][roi] = cv2.morphologyEx(bad[c][roi], cv2.MORPH_OPEN, square, borderType=cv2.BORDER_CONSTANT,
                                       borderValue=0)
        n_bad += cv2.countNonZero(bad[c][roi])
        if written is not None:
            written[c] = (x0, y0, x1 - x0, y1 - y0)
    return bad, n_bad, int(counts[:, :, 0].sum())


@nb.njit(cache=True, nogil=True, parallel=True)
def _unexplained_kernel(foreground, owner, box, bad, counts, span):
    C, H, W = foreground.shape
    for q in nb.prange(C * H):
        c, row = q // H, q % H
        if row < box[c, 1] or row >= box[c, 1] + box[c, 3]:
            continue
        fg = n = 0
        lo, hi = W, 0
        for col in range(box[c, 0], box[c, 0] + box[c, 2]):
            if foreground[c, row, col] != 0:
                fg += 1
                if owner[c, row, col] < 0:
                    bad[c, row, col] = 1
                    n += 1
                    lo, hi = min(lo, col), col + 1
        counts[c, row, 0], counts[c, row, 1] = fg, n
        span[c, row, 0], span[c, row, 1] = lo, hi


@nb.njit(cache=True, nogil=True, parallel=True)
def _cover_kernel(ijk, P, sizes, cams, origin, s, cov):
    for q in nb.prange(cams.shape[0]):  # one camera per thread: no races on its pixels
        c = cams[q]
        for n in range(ijk.shape[0]):
            x, y, z = voxel_centre(origin, s, ijk[n, 0], ijk[n, 1], ijk[n, 2])
            c0, c1, r0, r1, _ = cover(P, sizes, c, x, y, z, 0.5 * s)
            if c0 <= c1:
                cov[q, r0:r1 + 1, c0:c1 + 1] = 1


def within_reach(bad: np.ndarray, surface_ijk: np.ndarray, P: np.ndarray, sizes: np.ndarray,
                 grid: VoxelGrid) -> np.ndarray:
    """bad (modified) kept only where the cover rectangles of the hull's surface voxels reach: a pixel
    whose ray misses the hull itself (the object goes on beyond the working volume) is no sign of
    anything the seed missed."""
    cams = np.array([c for c in range(len(bad)) if cv2.countNonZero(bad[c])], np.int64)
    if len(cams) and len(surface_ijk):
        cov = np.zeros((len(cams),) + bad.shape[1:], np.uint8)
        _cover_kernel(np.ascontiguousarray(surface_ijk, np.int64), P, sizes, cams, np.asarray(grid.origin, np.float64),
                      grid.voxel_size, cov)
        bad[cams] &= cov
    elif len(cams):
        bad[:] = 0
    return bad


@nb.njit(cache=True, nogil=True, parallel=True)
def _changed_kernel(images, gate, before, gate_before, t, box, out, span, follow):
    C, H, W = gate.shape
    for q in nb.prange(C * H):
        c, row = q // H, q % H
        if row < box[c, 1] or row >= box[c, 1] + box[c, 3]:
            continue
        lo, hi = W, 0
        for col in range(box[c, 0], box[c, 0] + box[c, 2]):
            g = gate[c, row, col]
            moved = g != gate_before[c, row, col]
            if g and not moved:
                for ch in range(3):
                    d = np.int32(images[c, row, col, ch]) - np.int32(before[c, row, col, ch])  # not int(): uint64
                    if d > t or d < -t:
                        moved = True
                        break
            if moved:  # only the changed pixels are written: the rest of out stays untouched zero pages
                out[c, row, col] = 1
                lo, hi = min(lo, col), col + 1
                if follow:
                    for ch in range(3):
                        before[c, row, col, ch] = images[c, row, col, ch]
        span[c, row, 0], span[c, row, 1] = lo, hi


def changed_pixels(images: np.ndarray, gate: np.ndarray, before: np.ndarray, gate_before: np.ndarray,
                   threshold: float, box: np.ndarray | None = None, bounds: np.ndarray | None = None,
                   out: np.ndarray | None = None, follow: bool = False) -> np.ndarray:
    """(C, H, W) uint8: 1 where the gate changed, or inside the gate the colour changed by more than
    `threshold` in some channel (images (C, H, W, 3) as PhotoViews packs them). box: (C, 4) x, y, w, h
    holding both gates of each camera (default: the whole image); bounds ((C, 4), written): the
    bounding box x, y, w, h of each camera's changed pixels (0 0 0 0: none); out: a zeroed (C, H, W)
    uint8 array to write them in (default: a new one); follow: `before` is a reference (each pixel's
    colour when it last changed), and the changed pixels' colours are written into it."""
    C, H, W = gate.shape
    if box is None:
        box = np.tile(np.array([0, 0, W, H], np.int64), (C, 1))
    out = np.zeros(gate.shape, np.uint8) if out is None else out
    span = np.zeros((C, H, 2), np.int64)
    _changed_kernel(images, gate, before, gate_before, int(threshold), np.asarray(box, np.int64), out, span,
                    bool(follow))
    if bounds is not None:
        bounds[:] = span_boxes(span)
    return out


def span_boxes(spans: np.ndarray) -> np.ndarray:
    """(C, 4) x, y, w, h boxes holding each camera's row spans ((C, H, 2) columns [lo, hi) per image row,
    hi 0 for a row with none); 0 0 0 0 for a camera with none."""
    boxes = np.zeros((len(spans), 4), np.int64)
    for c in range(len(spans)):
        rows = np.flatnonzero(spans[c, :, 1])
        if len(rows):
            x0, x1 = int(spans[c, rows, 0].min()), int(spans[c, rows, 1].max())
            boxes[c] = (x0, rows[0], x1 - x0, rows[-1] + 1 - rows[0])
    return boxes


@nb.njit(cache=True, nogil=True)
def _difference_histogram(images, gate, before, gate_before, box, step, hist):
    # every step-th pixel of every step-th row of each camera's box, where both gates hold it
    for c in range(gate.shape[0]):
        for row in range(box[c, 1], box[c, 1] + box[c, 3], step):
            for col in range(box[c, 0], box[c, 0] + box[c, 2], step):
                if gate[c, row, col] and gate_before[c, row, col]:
                    for ch in range(3):
                        hist[abs(np.int32(images[c, row, col, ch]) - np.int32(before[c, row, col, ch]))] += 1


def difference_sigma(images: np.ndarray, gate: np.ndarray, before: np.ndarray, gate_before: np.ndarray,
                     box: np.ndarray, step: int = 4) -> float | None:
    """Sigma of the frame-to-frame difference of the pixels both gates hold (images (C, H, W, 3) uint8,
    box (C, 4) x, y, w, h), from the median of |I - I_before| over a sample (every `step`-th row and
    column): the noise two frames differ by where nothing moved, with neither texture (a spatial
    estimate takes that for noise) nor, while under half the pixels move, motion in it. None with
    fewer than 300 samples."""
    hist = np.zeros(256, np.int64)
    _difference_histogram(images, gate, before, gate_before, np.asarray(box, np.int64), int(step), hist)
    n = int(hist.sum())
    if n < 300:
        return None
    # the median of integer differences, interpolated within its bin: d stands for [d - 0.5, d + 0.5),
    # and 0 for [0, 0.5)
    cum = np.cumsum(hist)
    d = int(np.searchsorted(cum, n / 2.0))
    below = float(cum[d - 1]) if d else 0.0
    lo, width = (0.0, 0.5) if d == 0 else (d - 0.5, 1.0)
    median = lo + width * (n / 2.0 - below) / float(hist[d])
    return 1.4826 * median  # sigma of a normal from the median of its absolute value


def dilate_pixels(changed: np.ndarray, box: np.ndarray, reach: int, out: np.ndarray | None = None,
                  written: np.ndarray | None = None) -> np.ndarray:
    """changed (C, H, W uint8, zero outside each camera's box: x, y, w, h) dilated by a square of
    half-width `reach`: the pixels whose voxels' footprints hold a changed pixel. out: a zeroed array
    like `changed` to write them in (default: a new one); written ((C, 4), written): the box x, y, w, h
    outside which each camera's are 0."""
    near = np.zeros_like(changed) if out is None else out
    H, W = changed.shape[1:]
    if written is not None:
        written[:] = 0
    square = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * reach + 1,) * 2)
    for c, (x, y, w, h) in enumerate(box):
        if w and h:
            y0, x0 = max(y - reach, 0), max(x - reach, 0)
            y1, x1 = min(y + h + reach, H), min(x + w + reach, W)
            near[c, y0:y1, x0:x1] = cv2.dilate(changed[c, y0:y1, x0:x1], square)
            if written is not None:
                written[c] = (x0, y0, x1 - x0, y1 - y0)
    return near


def seed_blocks(hull, hull_before, previous, grown, B, candidates, counts, rows=None):
    """One pass over the hull, with grown = dilate(hull_before + previous) (2: the seed): candidates[block]
    = 1 where the block holds a hull voxel of the seed outside previous (the only blocks where
    start_kernel's choice matters); counts[i] = (hull voxels outside grown: beyond the motion bound,
    hull voxels not in hull_before: new in the silhouettes) in plane i. rows: occupied_rows(hull)."""
    kernel = pick_scan(_seed_blocks_kernel, _seed_blocks_serial, hull.size)
    kernel(hull, hull_before, previous, grown, B, candidates, counts, occupied_rows(hull) if rows is None else rows)


@nb.njit(cache=True, nogil=True, parallel=True)
def _seed_blocks_kernel(hull, hull_before, previous, grown, B, candidates, counts, rows):
    nx, ny, nz = hull.shape
    nbx = candidates.shape[0]
    for a in nb.prange(nbx):
        for i in range(a * B, min(a * B + B, nx)):
            far = new = 0
            for j in range(ny):
                if not rows[i, j]:
                    continue
                for k in range(nz):
                    if hull[i, j, k]:
                        g = grown[i, j, k]
                        far += g == 0
                        new += hull_before[i, j, k] == 0
                        if g >= 2 and not previous[i, j, k]:
                            candidates[a, j // B, k // B] = 1
            counts[i, 0], counts[i, 1] = far, new


def start_kernel(hull, previous, grown, blocks, B, ratios, doubt, start, rows=None):
    """start = hull & (previous | (seed & the marked blocks) | doubtful), seed = grown >= 2: the previous
    result where nothing changed in any view, the seed where something did, and the voxels outside
    previous with a last inconsistency (ratios, over the grid) in (0, doubt]: noise may keep them now.
    rows: occupied_rows(hull). Returns the number of voxels of start."""
    counts = np.zeros(hull.shape[0], np.int64)
    _start_kernel(hull, previous, grown, blocks, B, ratios, doubt, start, occupied_rows(hull) if rows is None else rows,
                  counts)
    return int(counts.sum())


@nb.njit(cache=True, nogil=True, parallel=True)
def _start_kernel(hull, previous, grown, blocks, B, ratios, doubt, start, rows, counts):
    nx, ny, nz = hull.shape
    for i in nb.prange(nx):
        a = i // B
        n = 0
        for j in range(ny):
            b = j // B
            if not rows[i, j]:
                start[i, j, :] = 0
                continue
            for k in range(nz):
                if not hull[i, j, k]:
                    start[i, j, k] = 0
                elif previous[i, j, k] or (grown[i, j, k] >= 2 and blocks[a, b, k // B]):
                    start[i, j, k] = 1
                else:
                    r = ratios[(i * ny + j) * nz + k]
                    start[i, j, k] = r > 0.0 and r <= doubt  # 0: never tested
                n += start[i, j, k]
        counts[i] = n


def added_indices(now, before, rows=None):
    """(N, 3) indices of the surface voxels of `now` (sweep.is_surface) that are not in `before`. rows:
    (nx, ny) nonzero at least where a row of `now` holds a voxel (default: occupied_rows(now))."""
    return pick_scan(_added_kernel, _added_serial, now.size)(now, before, occupied_rows(now) if rows is None else rows)


@nb.njit(cache=True, nogil=True, parallel=True)
def _added_kernel(now, before, rows):
    nx, ny, nz = now.shape
    counts = np.zeros(nx + 1, np.int64)
    for i in nb.prange(nx):
        n = 0
        for j in range(ny):
            if not rows[i, j]:
                continue
            for k in range(nz):
                if now[i, j, k] and not before[i, j, k] and is_surface(now, i, j, k):
                    n += 1
        counts[i + 1] = n
    for i in range(nx):
        counts[i + 1] += counts[i]
    out = np.empty((counts[nx], 3), np.int64)
    for i in nb.prange(nx):
        n = counts[i]
        for j in range(ny):
            if not rows[i, j]:
                continue
            for k in range(nz):
                if now[i, j, k] and not before[i, j, k] and is_surface(now, i, j, k):
                    out[n, 0], out[n, 1], out[n, 2] = i, j, k
                    n += 1
    return out


# scans: serial where they are faster (parallel.pick_scan)
_seed_blocks_serial = serial_twin(_seed_blocks_kernel)
_added_serial = serial_twin(_added_kernel)


def marked_ids(flags: np.ndarray, span: tuple[int, int] | None = None) -> np.ndarray:
    """Linear indices of the nonzero entries of uint8 `flags` (1-D), ascending (np.flatnonzero reads
    every byte: 5 ms on 128^3; this skips zero 8-byte words); span (lo, hi): where they can be (the
    hull's slabs: hull_span), the only part read."""
    if span is None:
        return flagged(flags)
    lo = span[0] - span[0] % 64  # whole cache lines, aligned as the array is
    ids = flagged(flags[lo:span[1]])
    ids += lo
    return ids


def hull_span(shape: tuple, rows: np.ndarray) -> tuple[int, int]:
    """The linear index range [lo, hi) of the x-slabs that hold a voxel of the occupancy whose
    occupied_rows are `rows` (an empty range when none does)."""
    slabs = np.flatnonzero(rows.any(axis=1))
    if not len(slabs):
        return 0, 0
    slab = shape[1] * shape[2]
    return int(slabs[0]) * slab, (int(slabs[-1]) + 1) * slab


def mark_owners(owner, pixels, box, occ, phase, period, B, ratios, doubt, out):
    """out[v] = 1 for the owners v of the marked `pixels` (C, H, W), those whose block of x-index a has
    a % period == phase (the rolling refresh), and those whose last inconsistency (ratios) is above
    `doubt`: noise may carve them now; box (C, 4) x, y, w, h: where pixels are owned."""
    nx, ny, nz = occ.shape
    slab = B * ny * nz  # voxels per block of x-index a: v's is v // slab
    refresh = (np.arange(-(-nx // B)) % period == phase).astype(np.uint8)
    _mark_owners_kernel(owner, pixels, np.asarray(box, np.int64), slab, 1.0 / slab, refresh, ratios, doubt, out)


@nb.njit(cache=True, nogil=True, parallel=True)
def _mark_owners_kernel(owner, pixels, box, slab, inv, refresh, ratios, doubt, out):
    C, H, W = owner.shape
    for q in nb.prange(C * H):
        c, row = q // H, q % H
        if row < box[c, 1] or row >= box[c, 1] + box[c, 3]:
            continue
        for col in range(box[c, 0], box[c, 0] + box[c, 2]):
            v = owner[c, row, col]
            if v < 0:
                continue
            if not pixels[c, row, col]:
                # v // slab without an integer division a pixel: the product is within one of it (v < 2^31)
                a = int(v * inv)
                if a * slab > v:
                    a -= 1
                elif (a + 1) * slab <= v:
                    a += 1
                if not refresh[a] and not ratios[v] > doubt:
                    continue
            out[v] = 1


@nb.njit(cache=True, nogil=True, parallel=True)
def _detect_kernel(P, sizes, cams, origin, s, B, usat, only, out):
    nbx, nby, nbz = out.shape
    half = 0.5 * B * s
    for t in nb.prange(nbx * nby * nbz):
        a, b, d = t // (nby * nbz), (t // nbz) % nby, t % nbz
        if only.shape == out.shape and not only[a, b, d]:
            continue
        # the block as one cube of edge B s: its cover holds every voxel's
        x = origin[0] + (a + 0.5) * B * s
        y = origin[1] + (b + 0.5) * B * s
        z = origin[2] + (d + 0.5) * B * s
        for q in range(cams.shape[0]):
            c = cams[q]
            c0, c1, r0, r1, _ = cover(P, sizes, c, x, y, z, half)
            if c0 > c1 or r0 > r1:
                continue
            if usat[q, r1 + 1, c1 + 1] - usat[q, r0, c1 + 1] - usat[q, r1 + 1, c0] + usat[q, r0, c0] > 0:
                out[a, b, d] = 1
                break


@nb.njit(cache=True, nogil=True, parallel=True)
def _changed_blocks_kernel(P, sizes, origin, s, B, changed, owner, tent, only, out):
    nbx, nby, nbz = out.shape
    half = 0.5 * B * s
    for t in nb.prange(nbx * nby * nbz):
        a, b, d = t // (nby * nbz), (t // nbz) % nby, t % nbz
        if not only[a, b, d]:
            continue
        x = origin[0] + (a + 0.5) * B * s
        y = origin[1] + (b + 0.5) * B * s
        z = origin[2] + (d + 0.5) * B * s
        for c in range(P.shape[0]):
            c0, c1, r0, r1, znear = cover(P, sizes, c, x, y, z, half)
            near = seen = False
            for row in range(r0, r1 + 1):
                for col in range(c0, c1 + 1):
                    near = near or changed[c, row, col] != 0
                    seen = seen or owner[c, row, col] < 0 or tent[c, row, col] >= znear
                    if near and seen:
                        break
                if near and seen:
                    break
            if near and seen:
                out[a, b, d] = 1
                break


def changed_blocks(changed: np.ndarray, bufs, P: np.ndarray, sizes: np.ndarray, grid: VoxelGrid,
                   only: np.ndarray) -> np.ndarray:
    """Block mask of the blocks marked in `only` that a change can have reached: in some view the block's
    cover holds a pixel of `changed` (the changed pixels dilated by the footprint's reach: a voxel's
    test reads its footprint, whoever owns it) and a pixel whose ray met, in the previous frame set
    (bufs: its item buffers), nothing or its first voxel at the block's depth or beyond. A view in
    which the whole block lies behind nearer voxels does not see it: a change there adds no view
    to its voxels and takes none away."""
    out = np.zeros(block_shape(grid.shape), np.uint8)
    _changed_blocks_kernel(P, sizes, np.asarray(grid.origin, np.float64), grid.voxel_size, BLOCK, changed, bufs.owner,
                           bufs.tent, only, out)
    return out


def block_shape(shape) -> tuple[int, int, int]:
    return tuple(-(-n // BLOCK) for n in shape)


def detection_blocks(bad: np.ndarray, P: np.ndarray, sizes: np.ndarray, grid: VoxelGrid,
                     only: np.ndarray = ALL_BLOCKS) -> np.ndarray:
    """Block mask (uint8, block_shape) of the blocks whose cover meets a marked pixel of `bad` (C, H, W)
    in some camera; of the blocks marked in `only` (block_shape) when given."""
    out = np.zeros(block_shape(grid.shape), np.uint8)
    cams = np.array([c for c in range(len(bad)) if cv2.countNonZero(bad[c])], np.int64)
    if not len(cams):
        return out
    usat = np.stack([cv2.integral(bad[c], sdepth=cv2.CV_32S) for c in cams])
    _detect_kernel(P, sizes, cams, np.asarray(grid.origin, np.float64), grid.voxel_size, BLOCK, usat, only, out)
    return out


@nb.njit(cache=True, nogil=True)
def add_detections(start, hull, blocks, B, grow, voxels):
    """start |= the hull's voxels in the marked blocks (edge B voxels) and the marked `voxels` (NO_VOXELS:
    none; no default: numba keys its cache by an array default's identity, a new compile each run), and with
    `grow` every hull voxel connected to them (26-neighbours) outside start: a body that is new or
    moved beyond the seed is only partly found (where other voxels cover its pixels in every view it
    is not), but it is connected. Returns how many voxels were added."""
    nx, ny, nz = start.shape
    queue = np.empty(hull.size, np.int64)
    n = 0
    if voxels.shape == start.shape:
        for i in range(nx):
            for j in range(ny):
                for k in range(nz):
                    if voxels[i, j, k] and hull[i, j, k] and not start[i, j, k]:
                        start[i, j, k] = 1
                        queue[n] = (i * ny + j) * nz + k
                        n += 1
    for a in range(blocks.shape[0]):
        for b in range(blocks.shape[1]):
            for d in range(blocks.shape[2]):
                if blocks[a, b, d]:
                    for i in range(a * B, min(a * B + B, nx)):
                        for j in range(b * B, min(b * B + B, ny)):
                            for k in range(d * B, min(d * B + B, nz)):
                                if hull[i, j, k] and not start[i, j, k]:
                                    start[i, j, k] = 1
                                    queue[n] = (i * ny + j) * nz + k
                                    n += 1
    head = 0 if grow else n
    while head < n:
        v = queue[head]
        head += 1
        i, j, k = v // (ny * nz), (v // nz) % ny, v % nz
        for a in range(max(i - 1, 0), min(i + 2, nx)):
            for b in range(max(j - 1, 0), min(j + 2, ny)):
                for d in range(max(k - 1, 0), min(k + 2, nz)):
                    if hull[a, b, d] and not start[a, b, d]:
                        start[a, b, d] = 1
                        queue[n] = (a * ny + b) * nz + d
                        n += 1
    return n


def warmup(P: np.ndarray, sizes: np.ndarray, grid: VoxelGrid) -> None:
    """Run each kernel once on tiny inputs (compile or cache load), so a stream's first seeded frame
    set does not stall on it."""
    from .visibility import ItemBuffers

    occ = np.zeros(grid.shape, np.uint8)
    occ[0, 0, 0] = 1
    bad = np.zeros((len(P), int(sizes[:, 1].max()), int(sizes[:, 0].max())), np.uint8)
    bad[:, 0, 0] = 1
    images = np.zeros(bad.shape + (3,), np.uint8)
    box = np.tile(np.array([0, 0, bad.shape[2], bad.shape[1]], np.int64), (len(P), 1))
    changed = changed_pixels(images, bad, images, bad, 10.0, box)
    difference_sigma(images, bad, images, bad, box)
    found = detection_blocks(bad, P, sizes, grid)
    add_detections(occ.copy(), occ, found, BLOCK, True, NO_VOXELS)
    add_detections(occ.copy(), occ, NO_BLOCKS, BLOCK, True, occ)
    unexplained(bad, np.full(bad.shape, -1, np.int32), box, np.zeros_like(bad), np.zeros((len(P), 4), np.int64))
    within_reach(bad, np.zeros((1, 3), np.int64), P, sizes, grid)
    counts = np.zeros((grid.shape[0], 2), np.int64)
    seed_blocks(occ, occ, occ, occ, BLOCK, found, counts)
    start_kernel(occ, occ, occ, found, BLOCK, np.zeros(grid.size, np.float32), 1.25, occ.copy())
    bufs = ItemBuffers(P, sizes, bad, grid.origin, grid.voxel_size)
    bufs.cast(occ, added_indices(occ, np.zeros_like(occ)))
    changed_blocks(changed, bufs, P, sizes, grid, found)
    flags = np.zeros(grid.size, np.uint8)
    bufs.update(occ, bad, box, added_indices(occ, np.zeros_like(occ)), flags, flags.copy())
    spans = np.zeros((len(P),) + bad.shape[1:2] + (2,), np.int64)
    bufs.update(occ, bad, box, added_indices(occ, np.zeros_like(occ)), flags, flags.copy(),
                nearer=(np.zeros_like(bad), spans))
    mark_owners(bufs.owner, bad, box, occ, 0, 16, BLOCK, np.zeros(grid.size, np.float32), 0.8, flags)
    marked_ids(flags)
    bufs.shadows(bufs.owner.copy(), bufs.tent.copy(), bad, box, occ, occ, flags)
    bufs.shadows(bufs.owner.copy(), bufs.tent.copy(), bad, box, occ, occ, flags, np.zeros_like(bad))

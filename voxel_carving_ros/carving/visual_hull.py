"""Shape from silhouettes: volume intersection (visual hull), dense and coarse-to-fine octree.

A voxel is occupied when its centre falls inside the silhouette of every camera that sees it; with
a vote tolerance `votes` = N, when fewer than N cameras put it in the background (N = 1 is the
classic hull; N = 2 survives one camera's false-negative silhouette region).
Outside-image policy: `carve` (the object lies inside every view, so a centre outside an image or
behind a camera is empty) or `keep` (such a camera does not vote). The octree (Szeliski 1993) makes
the same decision for a whole cell at once from the bounding rectangle of the projected box of the
cell's voxel centres: since rounding to pixels is monotonic, every centre lands in that rectangle, so
a summed-area table of each mask tells whether all, none or some of those pixels are foreground.
All -> the camera is satisfied for the cell and its children; none -> the camera carves every voxel
of the cell (counted in the cell's rejections, which its children inherit); the cell is empty once
`votes` cameras reject it all, full once even the mixed cameras together cannot reach `votes`, and
split otherwise.
Leaves decide by centres with the same code as the dense kernel (2x2x2 blocks of centres, see
_block_alive), so both give identical occupancy.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np

from ..errors import InputError
from ..grid import VoxelGrid
from .projection import Z_MIN, edge_steps, pixel_in, project_h

CARVE, KEEP = 0, 1
OUTSIDE_POLICIES = {"carve": CARVE, "keep": KEEP}
MAX_CAMERAS = 63  # active-camera sets are bitmasks in an int64
_EPS_PX = 1e-6    # widens cell rectangles against rounding; only ever makes a test more conservative


@dataclass
class SilhouetteStack:
    """Binary masks of all cameras packed for the kernels, with their summed-area tables."""

    P: np.ndarray      # (C, 3, 4) float64
    masks: np.ndarray  # (C, Hmax, Wmax) uint8 0/1
    sat: np.ndarray    # (C, Hmax + 1, Wmax + 1) int32: the table of each mask's foreground box (see box)
    sizes: np.ndarray  # (C, 2) int64 width, height
    box: np.ndarray | None = None    # (C, 4) int64 x, y, w, h: the foreground's bounding box (0 0 0 0: none)
    count: np.ndarray | None = None  # (C,) int64 foreground pixels of the silhouettes (unseen pixels not counted)

    @classmethod
    def build(cls, P: np.ndarray, masks: list[np.ndarray], with_sat: bool = True,
              reuse: "SilhouetteStack | None" = None, unseen: list | None = None,
              boxes: list | None = None) -> "SilhouetteStack":
        """Pack masks (nonzero = foreground). `reuse`: a previous stack of the same shape whose
        buffers are overwritten instead of allocating (and page-faulting) 12 MB per frame set.
        `unseen`: per camera None or a bool (H, W) of pixels it does not see (undistortion's fill),
        packed as foreground: under outside 'keep' a camera does not vote where it does not see.
        `boxes`: per camera the bounding box (x, y, w, h) of its mask's foreground, where the caller
        found it already (silhouette.foreground): a scan of the whole mask saved."""
        P = np.ascontiguousarray(P, dtype=np.float64)
        if P.ndim != 3 or P.shape[1:] != (3, 4):
            raise ValueError(f"projections: expected (C, 3, 4), got {P.shape}")
        if len(masks) != P.shape[0]:
            raise ValueError(f"masks: {len(masks)} masks for {P.shape[0]} cameras")
        if not 1 <= len(masks) <= MAX_CAMERAS:
            raise ValueError(f"masks: between 1 and {MAX_CAMERAS} cameras supported, got {len(masks)}")
        for c, m in enumerate(masks):
            if m.ndim != 2:
                raise ValueError(f"masks[{c}]: expected a 2-D mask, got shape {m.shape}")
        C = len(masks)
        hmax = max(m.shape[0] for m in masks)
        wmax = max(m.shape[1] for m in masks)
        if reuse is not None and reuse.masks.shape == (C, hmax, wmax) and (reuse.sat.shape[0] == C) == with_sat:
            stack, sat, sizes, box, count = reuse.masks, reuse.sat, reuse.sizes, reuse.box, reuse.count
        else:
            stack = np.empty((C, hmax, wmax), np.uint8)
            sat = np.empty((C, hmax + 1, wmax + 1), np.int32) if with_sat else np.zeros((0, 1, 1), np.int32)
            sizes = np.zeros((C, 2), np.int64)
            box = np.zeros((C, 4), np.int64)
            count = np.zeros(C, np.int64)
        for c, m in enumerate(masks):
            h, w = m.shape
            if (h, w) != (hmax, wmax):
                stack[c] = 0
            if not (m.shape == stack.shape[1:] and m.dtype == np.uint8
                    and m.__array_interface__["data"][0] == stack[c].__array_interface__["data"][0]):
                # (a mask written in this buffer already, 0/1, by its maker (in_stack) is not copied)
                np.not_equal(m, 0, out=stack[c, :h, :w].view(np.bool_))  # nonzero -> 1 in one pass (10x np.minimum)
            fill = unseen is not None and unseen[c] is not None
            if fill:  # the silhouette's own count first: the unseen pixels packed as 1 are not foreground
                count[c] = int(np.count_nonzero(stack[c, :h, :w]))
                stack[c, :h, :w][unseen[c]] = 1
            sizes[c] = (w, h)
            # the table covers the foreground's bounding box only (outside it every count is 0): its cost
            # follows the object's size, not the image's
            x, y, bw, bh = cv2.boundingRect(stack[c, :h, :w]) if boxes is None or fill else boxes[c]
            box[c] = (x, y, bw, bh)
            if with_sat and bw:
                sat[c, : bh + 1, : bw + 1] = cv2.integral(stack[c, y:y + bh, x:x + bw], sdepth=cv2.CV_32S)
            if not fill:
                count[c] = (sat[c, bh, bw] if with_sat else np.count_nonzero(stack[c, :h, :w])) if bw else 0
        return cls(P, stack, sat, sizes, box, count)


def in_stack(stack: "SilhouetteStack | None", c: int, shape: tuple) -> np.ndarray | None:
    """Camera c's mask buffer in a stack that the next build will reuse, where a mask maker can write
    its 0/1 mask straight in (and build skips the copy): None unless every mask has this `shape`."""
    if stack is None or stack.masks.shape[1:] != tuple(shape) or c >= stack.masks.shape[0]:
        return None
    return stack.masks[c]


@nb.njit(cache=True, inline="always")
def _block_accepts(P, masks, sizes, c, x0, y0, z0, s, alive, policy):
    """The centres of `alive` (bit 4a + 2b + d: the centre (x0 + a s, y0 + b s, z0 + d s) of a 2x2x2
    block) that camera c accepts. Each projects as the block's first centre plus edge steps (P X is
    affine in X): 3 additions a coordinate instead of a 3x4 product."""
    pu, pv, pz = project_h(P, c, x0, y0, z0)
    xu, xv, xz, yu, yv, yz, zu, zv, zz = edge_steps(P, c, s, s, s)
    for q in range(8):
        if not (alive >> q) & 1:
            continue
        a, b, d = q >> 2, (q >> 1) & 1, q & 1
        col, row = pixel_in(sizes, c, pu + a * xu + b * yu + d * zu, pv + a * xv + b * yv + d * zv,
                            pz + a * xz + b * yz + d * zz)
        if not ((masks[c, row, col] != 0) if col >= 0 else policy == KEEP):
            alive &= ~(np.int64(1) << q)
    return alive


@nb.njit(cache=True, inline="always")
def _block_alive(P, masks, sizes, cams, rejected, votes, origin, s, bi, bj, bk, alive, policy):
    """The centres of `alive` in the 2x2x2 block at even (bi, bj, bk) that survive (bit 4a + 2b + d:
    voxel (bi + a, bj + b, bk + d)): they have `rejected` rejections already, and the cameras of the
    bitmask `cams` are asked in turn, a centre dropped at the vote that carves it. Both kernels decide
    every centre here, through the same block, so they give identical occupancy."""
    x0, y0, z0 = origin[0] + (bi + 0.5) * s, origin[1] + (bj + 0.5) * s, origin[2] + (bk + 0.5) * s
    need = votes - rejected
    if need == 1:  # the common case (the classic hull, or a cell one vote from carving): no counting
        for c in range(P.shape[0]):
            if (cams >> c) & 1:
                alive = _block_accepts(P, masks, sizes, c, x0, y0, z0, s, alive, policy)
                if alive == 0:
                    break
        return alive
    counts = np.int64(0)  # each centre's rejections here, 8 bits each (need <= MAX_CAMERAS < 256)
    for c in range(P.shape[0]):
        if (cams >> c) & 1:
            out = alive & ~_block_accepts(P, masks, sizes, c, x0, y0, z0, s, alive, policy)
            for q in range(8):
                if (out >> q) & 1:
                    counts += np.int64(1) << (8 * q)
                    if (counts >> (8 * q)) & 255 >= need:
                        alive &= ~(np.int64(1) << q)
            if alive == 0:
                break
    return alive


@nb.njit(cache=True, inline="always")
def _in_box(bi, bj, bk, i0, i1, j0, j1, k0, k1):
    """Bitmask of the voxels of the 2x2x2 block at (bi, bj, bk) inside [i0, i1) x [j0, j1) x [k0, k1)."""
    if i0 <= bi and bi + 2 <= i1 and j0 <= bj and bj + 2 <= j1 and k0 <= bk and bk + 2 <= k1:
        return np.int64(255)
    bits = np.int64(0)
    for q in range(8):
        i, j, k = bi + (q >> 2), bj + ((q >> 1) & 1), bk + (q & 1)
        if i0 <= i < i1 and j0 <= j < j1 and k0 <= k < k1:
            bits |= np.int64(1) << q
    return bits


@nb.njit(cache=True, inline="always")
def _blocks_kept(P, masks, sizes, cams, rejected, votes, origin, s, i0, i1, j0, j1, k0, k1, policy, occ, rows):
    """Decide every centre of the box [i0, i1) x ... by the blocks it overlaps: write 1 where kept (occ is
    0 there already), and in rows[i, j] for its row (unless rows is empty), and return the number kept."""
    kept = 0
    mark = rows.shape[0] > 0
    for bi in range(i0 - i0 % 2, i1, 2):
        for bj in range(j0 - j0 % 2, j1, 2):
            for bk in range(k0 - k0 % 2, k1, 2):
                alive = _block_alive(P, masks, sizes, cams, rejected, votes, origin, s, bi, bj, bk,
                                     _in_box(bi, bj, bk, i0, i1, j0, j1, k0, k1), policy)
                for q in range(8):
                    if (alive >> q) & 1:
                        i, j = bi + (q >> 2), bj + ((q >> 1) & 1)
                        occ[i, j, bk + (q & 1)] = 1
                        if mark:
                            rows[i, j] = 1
                        kept += 1
    return kept


@nb.njit(cache=True, parallel=True, nogil=True)
def _dense_kernel(P, masks, sizes, origin, s, nx, ny, nz, policy, votes, occ):
    all_cams = (np.int64(1) << P.shape[0]) - 1
    no_rows = np.zeros((0, 0), np.uint8)  # _blocks_kept marks no rows
    for t in nb.prange((nx + 1) // 2):
        _blocks_kept(P, masks, sizes, all_cams, 0, votes, origin, s, 2 * t, min(2 * t + 2, nx), 0, ny, 0, nz,
                     policy, occ, no_rows)


@nb.njit(cache=True, inline="always")
def _rect_fg(sat, box, c, r0, r1, c0, c1):
    """Foreground pixels in rows r0..r1, columns c0..c1 of camera c: the part inside its foreground box,
    from the box's summed-area table."""
    bx, by = box[c, 0], box[c, 1]
    a0, a1 = max(c0, bx) - bx, min(c1, bx + box[c, 2] - 1) - bx
    b0, b1 = max(r0, by) - by, min(r1, by + box[c, 3] - 1) - by
    if a0 > a1 or b0 > b1:
        return 0
    return sat[c, b1 + 1, a1 + 1] - sat[c, b0, a1 + 1] - sat[c, b1 + 1, a0] + sat[c, b0, a0]


@nb.njit(cache=True, inline="always")
def _cell_test(P, sat, box, sizes, c, x0, y0, z0, ex, ey, ez, policy):
    """Camera c on the box of centres [x0, x0+ex] x ...: 0 = rejects all, 1 = accepts all, 2 = mixed."""
    # P X is affine in X: the corners are the first corner's homogeneous projection plus edge vectors,
    # and the depth range is read off the signs of the edges' depth steps without projecting
    pu, pv, pz = project_h(P, c, x0, y0, z0)
    xu, xv, xz, yu, yv, yz, zu, zv, zz = edge_steps(P, c, ex, ey, ez)
    zmin = pz + min(xz, 0.0) + min(yz, 0.0) + min(zz, 0.0)
    zmax = pz + max(xz, 0.0) + max(yz, 0.0) + max(zz, 0.0)
    if zmax <= Z_MIN:  # the whole box is behind the camera (z is linear, the box convex)
        return 1 if policy == KEEP else 0
    if zmin <= Z_MIN:
        return 2
    umin, umax, vmin, vmax = 1e300, -1e300, 1e300, -1e300
    for a in range(2):
        for b in range(2):
            qu, qv, qz = pu + a * xu + b * yu, pv + a * xv + b * yv, pz + a * xz + b * yz
            for d in range(2):
                iz = 1.0 / (qz + d * zz)
                u = (qu + d * zu) * iz
                v = (qv + d * zv) * iz
                umin, umax = min(umin, u), max(umax, u)
                vmin, vmax = min(vmin, v), max(vmax, v)
    w, h = sizes[c, 0], sizes[c, 1]
    # The rectangle is clamped to [-1, w] x [-1, h]: whether it reaches outside the image matters,
    # not how far.
    c0 = int(np.floor(min(max(umin - _EPS_PX, -1.5), w + 0.5) + 0.5))
    c1 = int(np.floor(min(max(umax + _EPS_PX, -1.5), w + 0.5) + 0.5))
    r0 = int(np.floor(min(max(vmin - _EPS_PX, -1.5), h + 0.5) + 0.5))
    r1 = int(np.floor(min(max(vmax + _EPS_PX, -1.5), h + 0.5) + 0.5))
    area = (c1 - c0 + 1) * (r1 - r0 + 1)
    ic0, ic1, ir0, ir1 = max(c0, 0), min(c1, w - 1), max(r0, 0), min(r1, h - 1)
    fg = 0
    inside = 0
    if ic0 <= ic1 and ir0 <= ir1:
        fg = _rect_fg(sat, box, c, ir0, ir1, ic0, ic1)
        inside = (ic1 - ic0 + 1) * (ir1 - ir0 + 1)
    if policy == KEEP:
        fg += area - inside  # unseen pixels vote yes
    if fg == 0:
        return 0
    if fg == area:
        return 1
    return 2


@nb.njit(cache=True, parallel=True, nogil=True)
def _octree_kernel(P, masks, sat, box, sizes, origin, s, nx, ny, nz, top, levels, leaf, policy, votes, stride, occ,
                   tested, filled, rows):
    # rows[i, j] = 1 for every row (i, j, :) that gets a voxel (rows start zeroed): occupied_rows(occ)
    # without a pass over the grid; threads only ever write 1 there
    C = P.shape[0]
    all_cams = (np.int64(1) << C) - 1
    tx = (nx + top - 1) // top
    ty = (ny + top - 1) // top
    tz = (nz + top - 1) // top
    n_top = tx * ty * tz
    for tt in nb.prange(n_top):
        # top cells in a golden-ratio order (stride coprime to n_top): each thread's contiguous share of
        # the range then samples the whole volume, not one slab of it (the object's work is uneven)
        t = (tt * stride) % n_top
        ti = t // (ty * tz)
        tj = (t // tz) % ty
        tk = t % tz
        cap = 8 * levels + 8
        st_i = np.empty(cap, np.int64)
        st_j = np.empty(cap, np.int64)
        st_k = np.empty(cap, np.int64)
        st_b = np.empty(cap, np.int64)
        st_m = np.empty(cap, np.int64)  # the cameras still undecided for the cell
        st_r = np.empty(cap, np.int64)  # how many cameras reject all of it
        st_i[0], st_j[0], st_k[0], st_b[0], st_m[0], st_r[0] = ti * top, tj * top, tk * top, top, all_cams, 0
        sp = 1
        n_tested = 0
        n_filled = 0  # occupied voxels of this top cell (the result's count, without a pass over the grid)
        while sp > 0:
            sp -= 1
            i0, j0, k0, b, mask, rejected = st_i[sp], st_j[sp], st_k[sp], st_b[sp], st_m[sp], st_r[sp]
            i1, j1, k1 = min(i0 + b, nx), min(j0 + b, ny), min(k0 + b, nz)
            n_tested += 1
            if b <= leaf:
                n_filled += _blocks_kept(P, masks, sizes, mask, rejected, votes, origin, s, i0, i1, j0, j1, k0, k1,
                                         policy, occ, rows)
                continue
            x0 = origin[0] + (i0 + 0.5) * s
            y0 = origin[1] + (j0 + 0.5) * s
            z0 = origin[2] + (k0 + 0.5) * s
            ex, ey, ez = (i1 - i0 - 1) * s, (j1 - j0 - 1) * s, (k1 - k0 - 1) * s
            mixed = 0
            for c in range(C):
                if (mask >> c) & 1:
                    r = _cell_test(P, sat, box, sizes, c, x0, y0, z0, ex, ey, ez, policy)
                    if r != 2:
                        mask &= ~(np.int64(1) << c)
                        rejected += r == 0
                        if rejected >= votes:
                            break
                    else:
                        mixed += 1
            if rejected >= votes:  # empty: enough cameras reject every voxel
                continue
            if rejected + mixed < votes:  # full: even the undecided cameras cannot carve a voxel
                occ[i0:i1, j0:j1, k0:k1] = 1
                rows[i0:i1, j0:j1] = 1
                n_filled += (i1 - i0) * (j1 - j0) * (k1 - k0)
                continue
            h = b // 2
            if h <= leaf:  # the children are leaves: their blocks decided here, not pushed and popped one by one
                n_tested += ((i1 - i0 + h - 1) // h) * ((j1 - j0 + h - 1) // h) * ((k1 - k0 + h - 1) // h)
                n_filled += _blocks_kept(P, masks, sizes, mask, rejected, votes, origin, s, i0, i1, j0, j1, k0, k1,
                                         policy, occ, rows)
                continue
            for a in range(2):
                ci = i0 + a * h
                if ci >= nx:
                    continue
                for bb in range(2):
                    cj = j0 + bb * h
                    if cj >= ny:
                        continue
                    for d in range(2):
                        ck = k0 + d * h
                        if ck >= nz:
                            continue
                        st_i[sp], st_j[sp], st_k[sp], st_b[sp], st_m[sp], st_r[sp] = ci, cj, ck, h, mask, rejected
                        sp += 1
        tested[t] = n_tested
        filled[t] = n_filled


@dataclass
class CarveStats:
    seconds: float
    cells_tested: int
    occupied: int = -1  # occupied voxels (-1: not counted)
    rows: np.ndarray | None = None  # grid.occupied_rows of the result, where the carving found them (octree)


def _policy(outside: str) -> int:
    try:
        return OUTSIDE_POLICIES[outside]
    except KeyError:
        raise InputError(f"outside: expected carve or keep, got {outside!r}") from None


def _votes(votes: int, stack: SilhouetteStack) -> int:
    if not 1 <= votes <= stack.P.shape[0]:
        raise InputError(f"carve_votes: expected 1..{stack.P.shape[0]} (the number of cameras), got {votes}")
    return int(votes)


def visual_hull_dense(stack: SilhouetteStack, grid: VoxelGrid, outside: str = "carve",
                      out: np.ndarray | None = None, votes: int = 1) -> tuple[np.ndarray, CarveStats]:
    """Test every voxel centre in every camera (early exit on the vote that carves it)."""
    occ = _out(out, grid)
    votes = _votes(votes, stack)
    t = time.perf_counter()
    _dense_kernel(stack.P, stack.masks, stack.sizes, np.asarray(grid.origin), grid.voxel_size,
                  *grid.shape, _policy(outside), votes, occ)
    return occ, CarveStats(time.perf_counter() - t, grid.size)


def octree_top_size(shape, min_top_cells: int = 8) -> int:
    """Power-of-two top cell edge giving about `min_top_cells` cells along the longest axis."""
    top = 1
    while top * min_top_cells < max(shape):
        top *= 2
    return top


def _golden_stride(n: int) -> int:
    """The integer nearest n / golden ratio that is coprime to n: t -> t * stride mod n is then a
    permutation that spreads every run of consecutive t evenly over 0..n-1."""
    stride = max(1, round(n * 0.6180339887))
    while math.gcd(stride, n) != 1:
        stride += 1
    return stride


def visual_hull_octree(stack: SilhouetteStack, grid: VoxelGrid, outside: str = "carve",
                       leaf: int = 2, out: np.ndarray | None = None, votes: int = 1) -> tuple[np.ndarray, CarveStats]:
    """Coarse-to-fine carving; `leaf` is the cell edge (voxels) below which centres are tested."""
    if stack.sat.shape[0] != stack.P.shape[0]:
        raise ValueError("visual_hull_octree: the silhouette stack was built without summed-area tables")
    occ = _out(out, grid)
    votes = _votes(votes, stack)
    top = octree_top_size(grid.shape)
    levels = max(1, int(np.log2(top)) + 1)
    n_top = int(np.prod([(n + top - 1) // top for n in grid.shape]))
    tested = np.zeros(n_top, np.int64)
    filled = np.zeros(n_top, np.int64)
    rows = np.zeros(grid.shape[:2], np.uint8)
    t = time.perf_counter()
    _octree_kernel(stack.P, stack.masks, stack.sat, stack.box, stack.sizes, np.asarray(grid.origin), grid.voxel_size,
                   *grid.shape, top, levels, max(1, int(leaf)), _policy(outside), votes, _golden_stride(n_top),
                   occ, tested, filled, rows)
    return occ, CarveStats(time.perf_counter() - t, int(tested.sum()), int(filled.sum()), rows)


def _out(out, grid: VoxelGrid) -> np.ndarray:
    if out is None:
        return np.zeros(grid.shape, np.uint8)
    if out.shape != grid.shape or out.dtype != np.uint8:
        raise ValueError(f"out: expected uint8 {grid.shape}, got {out.dtype} {out.shape}")
    out[...] = 0
    return out


def visual_hull(stack: SilhouetteStack, grid: VoxelGrid, outside: str = "carve", octree: bool = True,
                votes: int = 1):
    """Occupancy (uint8 [nx, ny, nz]) of the visual hull and carving statistics."""
    if octree:
        return visual_hull_octree(stack, grid, outside, votes=votes)
    return visual_hull_dense(stack, grid, outside, votes=votes)


def visual_hull_reference(P: np.ndarray, masks: list[np.ndarray], grid: VoxelGrid,
                          outside: str = "carve", votes: int = 1) -> np.ndarray:
    """Brute-force numpy reference: every centre projected in every view, no kernels, no octree; a
    voxel is kept when fewer than `votes` views reject it."""
    X = grid.all_centres()
    rejections = np.zeros(len(X), np.int64)
    Xh = np.hstack([X, np.ones((len(X), 1))])
    for Pc, m in zip(P, masks):
        p = Xh @ Pc.T
        z = p[:, 2]
        front = z > Z_MIN
        zs = np.where(front, z, 1.0)
        h, w = m.shape
        col = np.floor(np.clip(p[:, 0] / zs, -2, w + 1) + 0.5).astype(np.int64)
        row = np.floor(np.clip(p[:, 1] / zs, -2, h + 1) + 0.5).astype(np.int64)
        inside = front & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        fg = np.zeros(len(X), bool)
        fg[inside] = m[row[inside], col[inside]] > 0
        rejections += ~(fg | (~inside if outside == "keep" else False))
    return (rejections < votes).reshape(grid.shape).astype(np.uint8)

"""Axis-aligned voxel grid (contract): box [min, max] in the rig frame, cubic voxels of size s.

n = round((max - min) / s) per axis; voxel (i, j, k) has centre min + (i + 0.5, j + 0.5, k + 0.5) * s;
arrays are indexed [i, j, k] = [x, y, z] in C order. The grid's real max is min + n * s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from .errors import InputError
from .parallel import pick_scan, serial_twin

MAX_VOXELS = 2**31 - 1  # int32 indexing in the kernels; 2 GiB of uint8 occupancy
# Peak memory per voxel while a frame is carved: occupancy and the kernels' scratch flags (1 + 1 byte),
# colours (3), a surface mask (1), seeding's dilated copies (2) and its int64 flood-fill queue (8).
BYTES_PER_VOXEL = 16


def box_corners(lo, hi) -> np.ndarray:
    """(8, 3) corners of the axis-aligned box [lo, hi]."""
    lo, hi = np.asarray(lo, float).reshape(3), np.asarray(hi, float).reshape(3)
    return np.array([[(lo, hi)[a][0], (lo, hi)[b][1], (lo, hi)[d][2]] for a in (0, 1) for b in (0, 1) for d in (0, 1)])


class GridError(InputError):
    """A working volume or voxel size that gives no usable grid."""


def available_memory() -> int | None:
    """Bytes that can be allocated without swapping (MemAvailable in /proc/meminfo); None where the
    platform has no such file, and then no memory check is made."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def gib(n: float) -> str:
    """Bytes as GiB for messages: '22.7 GiB'."""
    return f"{n / 2**30:.3g} GiB"


@dataclass(frozen=True)
class VoxelGrid:
    origin: tuple[float, float, float]  # the min corner
    voxel_size: float
    shape: tuple[int, int, int]

    @classmethod
    def from_bounds(cls, vmin, vmax, voxel_size: float, what: str = "volume", by: str = "") -> "VoxelGrid":
        """Grid of the box [vmin, vmax] at `voxel_size`; GridError when it is empty, too big to index or
        does not fit in memory. `by` names the setting that chose the size (default: the voxel size)."""
        vmin = np.asarray(vmin, dtype=np.float64).reshape(3)
        vmax = np.asarray(vmax, dtype=np.float64).reshape(3)
        s = float(voxel_size)
        if not (np.all(np.isfinite(vmin)) and np.all(np.isfinite(vmax))):
            raise GridError(f"{what}: bounds must be finite, got min {vmin.tolist()} max {vmax.tolist()}")
        if not (np.isfinite(s) and s > 0):
            raise GridError(f"voxel_size: must be a positive number of metres, got {voxel_size!r}")
        if np.any(vmin >= vmax):
            raise GridError(f"{what}: min {vmin.tolist()} must be below max {vmax.tolist()} on every axis")
        by = by or f"voxel_size: {s} m"
        counts = (vmax - vmin) / s
        if not np.all(np.isfinite(counts)):
            raise GridError(f"{by} gives more voxels than can be counted; use larger voxels or a smaller volume")
        n = [round(float(c)) for c in counts]  # Python integers: the product below cannot overflow
        if min(n) < 1:
            raise GridError(f"{what}: empty grid: extent {(vmax - vmin).tolist()} m holds {n} voxels of {s} m")
        total = math.prod(n)
        if total > MAX_VOXELS:
            raise GridError(f"{by} gives {n} = {total:,} voxels (at most {MAX_VOXELS:,}); "
                            f"use larger voxels or a smaller volume")
        free = available_memory()
        if free is not None and total * BYTES_PER_VOXEL > free:
            raise GridError(f"{by} gives {n} = {total:,} voxels, about {gib(total * BYTES_PER_VOXEL)} to carve "
                            f"({BYTES_PER_VOXEL} bytes each), more than the {gib(free)} of memory available; "
                            f"use larger voxels or a smaller volume")
        return cls(tuple(float(x) for x in vmin), s, tuple(n))

    @classmethod
    def auto(cls, vmin, vmax, resolution: int = 128, what: str = "volume") -> "VoxelGrid":
        """Grid with `resolution` voxels along the longest axis of the box."""
        if not resolution >= 1:
            raise GridError(f"resolution: must be at least 1 voxel along the longest edge, got {resolution!r}")
        ext = np.asarray(vmax, float) - np.asarray(vmin, float)
        return cls.from_bounds(vmin, vmax, float(ext.max()) / resolution, what, by=f"resolution: {resolution}")

    @property
    def min(self) -> np.ndarray:
        return np.asarray(self.origin)

    @property
    def max(self) -> np.ndarray:
        return self.min + np.asarray(self.shape) * self.voxel_size

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def axis_centres(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre coordinates along x, y and z."""
        s = self.voxel_size
        return tuple(o + (np.arange(n) + 0.5) * s for o, n in zip(self.origin, self.shape))

    def centres(self, ijk: np.ndarray) -> np.ndarray:
        """World centres (N, 3) of voxel indices (N, 3)."""
        return self.min + (np.asarray(ijk, dtype=np.float64) + 0.5) * self.voxel_size

    def all_centres(self) -> np.ndarray:
        """Centres of every voxel, (nx*ny*nz, 3) in C order."""
        xs, ys, zs = self.axis_centres()
        X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
        return np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)

    def index_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel index (N, 3) containing each point, and whether it lies inside the grid."""
        ijk = np.floor((np.asarray(points, float) - self.min) / self.voxel_size).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < np.asarray(self.shape)), axis=1)
        return ijk, inside

    def occupancy_of(self, points: np.ndarray) -> np.ndarray:
        """uint8 occupancy with the voxels holding `points` (N, 3) set (points outside are ignored)."""
        ijk, inside = self.index_of(np.asarray(points).reshape(-1, 3))
        occ = np.zeros(self.shape, np.uint8)
        occ[tuple(ijk[inside].T)] = 1
        return occ

    def same_as(self, other: "VoxelGrid", tol: float = 1e-9) -> bool:
        return (self.shape == other.shape and abs(self.voxel_size - other.voxel_size) <= tol * self.voxel_size
                and np.allclose(self.origin, other.origin, atol=tol * max(1.0, self.voxel_size)))


@nb.njit(cache=True, inline="always")
def _is_surface(occ, i, j, k, nx, ny, nz):
    if occ[i, j, k] == 0:
        return False
    if i == 0 or j == 0 or k == 0 or i == nx - 1 or j == ny - 1 or k == nz - 1:
        return True
    return (occ[i - 1, j, k] == 0 or occ[i + 1, j, k] == 0 or occ[i, j - 1, k] == 0
            or occ[i, j + 1, k] == 0 or occ[i, j, k - 1] == 0 or occ[i, j, k + 1] == 0)


@nb.njit(cache=True, nogil=True, parallel=True)
def _surface_kernel(occ, out):
    nx, ny, nz = occ.shape
    for i in nb.prange(nx):
        for j in range(ny):
            for k in range(nz):
                out[i, j, k] = _is_surface(occ, i, j, k, nx, ny, nz)


@nb.njit(cache=True, nogil=True, parallel=True)
def _surface_index_kernel(occ, rows):
    # rows[i, j]: the row (i, j) holds an occupied voxel; counted then filled per slab i, so the
    # indices come out in C order without a surface mask in between
    nx, ny, nz = occ.shape
    counts = np.zeros(nx, np.int64)
    for i in nb.prange(nx):
        n = 0
        for j in range(ny):
            if rows[i, j]:
                for k in range(nz):
                    n += _is_surface(occ, i, j, k, nx, ny, nz)
        counts[i] = n
    starts = np.zeros(nx + 1, np.int64)
    for i in range(nx):
        starts[i + 1] = starts[i] + counts[i]
    out = np.empty((starts[nx], 3), np.int64)
    for i in nb.prange(nx):
        n = starts[i]
        for j in range(ny):
            if rows[i, j]:
                for k in range(nz):
                    if _is_surface(occ, i, j, k, nx, ny, nz):
                        out[n, 0], out[n, 1], out[n, 2] = i, j, k
                        n += 1
    return out


@nb.njit(cache=True, nogil=True, parallel=True)
def _rows_kernel(occ, rows):
    # 8 voxels at a time where a row is a whole number of 8-byte words (numpy's any() reads byte by byte)
    nx, ny, nz = occ.shape
    flat = occ.reshape(-1)
    words = flat[:flat.shape[0] // 8 * 8].view(np.uint64)
    for i in nb.prange(nx):
        for j in range(ny):
            off = (i * ny + j) * nz
            hit = False
            if nz % 8 == 0:
                for w in range(off // 8, (off + nz) // 8):
                    if words[w] != 0:
                        hit = True
                        break
            else:
                for k in range(off, off + nz):
                    if flat[k] != 0:
                        hit = True
                        break
            rows[i, j] = hit


def occupied_rows(occ: np.ndarray) -> np.ndarray:
    """(nx, ny) uint8: the row (i, j, :) of occ (C-contiguous uint8) holds a nonzero voxel: the grid
    scans skip the rest."""
    rows = np.empty(occ.shape[:2], np.uint8)
    _rows_kernel(occ, rows)
    return rows


@nb.njit(cache=True, nogil=True)
def _box_kernel(occ, rows):
    nx, ny, nz = occ.shape
    lo = np.array([nx, ny, nz], np.int64)
    hi = np.zeros(3, np.int64)
    for i in range(nx):
        for j in range(ny):
            if rows[i, j]:
                lo[0], hi[0] = min(lo[0], i), i + 1
                lo[1], hi[1] = min(lo[1], j), max(hi[1], j + 1)
                for k in range(nz):
                    if occ[i, j, k]:
                        lo[2] = min(lo[2], k)
                        break
                for k in range(nz - 1, -1, -1):
                    if occ[i, j, k]:
                        hi[2] = max(hi[2], k + 1)
                        break
    return lo, hi


def occupied_box(occ: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) voxel index bounds (hi exclusive) of the occupied voxels of occ (C-contiguous uint8);
    lo > hi when none. rows: occupied_rows(occ)."""
    return _box_kernel(occ, occupied_rows(occ) if rows is None else rows)


@nb.njit(cache=True, inline="always")
def _ones(w):
    """Each byte of w -> 1 if nonzero, else 0 (the OR of its bits folded into its lowest bit)."""
    w = w | (w >> np.uint64(4))
    w = w | (w >> np.uint64(2))
    w = w | (w >> np.uint64(1))
    return w & np.uint64(0x0101010101010101)


@nb.njit(cache=True, inline="always")
def _surface_word(words, i, j, q, nx, ny, nq):
    """The surface flags (0/1 bytes) of the 8 voxels of word q of row (i, j) (occ as uint64 words, a row
    nq words): occupied and not interior, interior = its 6 neighbours occupied, byte-wise ANDs of the
    neighbour rows' words and of the row shifted by one voxel each way (little-endian: byte k is
    bits 8k..8k+7); outside the grid counts as empty."""
    base = (i * ny + j) * nq
    x = _ones(words[base + q])
    if x == 0:
        return x
    if i == 0 or j == 0 or i == nx - 1 or j == ny - 1:
        return x
    n = (_ones(words[base - ny * nq + q]) & _ones(words[base + ny * nq + q]) & _ones(words[base - nq + q])
         & _ones(words[base + nq + q]))
    prev = _ones(words[base + q - 1]) if q > 0 else np.uint64(0)
    nxt = _ones(words[base + q + 1]) if q < nq - 1 else np.uint64(0)
    left = (x << np.uint64(8)) | (prev >> np.uint64(56))   # byte k: voxel k - 1
    right = (x >> np.uint64(8)) | (nxt << np.uint64(56))   # byte k: voxel k + 1
    return x ^ (x & n & left & right)


@nb.njit(cache=True, nogil=True, parallel=True)
def _surface_words_kernel(occ, rows):
    # 8 voxels at a time (rows of whole words, 0/1 bytes): counted then filled per slab i, in C order
    nx, ny, nz = occ.shape
    nq = nz // 8
    words = occ.reshape(-1).view(np.uint64)
    counts = np.zeros(nx + 1, np.int64)
    for i in nb.prange(nx):
        n = 0
        for j in range(ny):
            if rows[i, j]:
                for q in range(nq):
                    w = _surface_word(words, i, j, q, nx, ny, nq)
                    while w:
                        n += 1
                        w &= w - np.uint64(1)  # bytes are 0/1: one bit each
        counts[i + 1] = n
    for i in range(nx):
        counts[i + 1] += counts[i]
    out = np.empty((counts[nx], 3), np.int64)
    for i in nb.prange(nx):
        n = counts[i]
        for j in range(ny):
            if rows[i, j]:
                for q in range(nq):
                    w = _surface_word(words, i, j, q, nx, ny, nq)
                    if w:
                        for b in range(8):
                            if (w >> np.uint64(8 * b)) & np.uint64(1):
                                out[n, 0], out[n, 1], out[n, 2] = i, j, 8 * q + b
                                n += 1
    return out


def surface_indices(occ: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """Indices (N, 3) of the surface voxels, in C order (as np.argwhere(surface_voxels(occ)) gives,
    faster: rows without an occupied voxel are skipped, and 8 voxels are tested at once where rows
    are whole 8-byte words; the byte shifts assume a little-endian machine, as x86-64 and aarch64
    are). rows: occupied_rows(occ), where the caller has it (the octree's)."""
    occ = _as_occupancy(occ, "surface_indices")
    rows = occupied_rows(occ) if rows is None else rows
    if occ.shape[2] % 8 == 0:
        return pick_scan(_surface_words_kernel, _surface_words_serial, occ.size)(occ, rows)
    return pick_scan(_surface_index_kernel, _surface_index_serial, occ.size)(occ, rows)


_surface_words_serial = serial_twin(_surface_words_kernel)  # a scan: serial where it is faster (parallel.py)
_surface_index_serial = serial_twin(_surface_index_kernel)


def _as_occupancy(occ: np.ndarray, what: str) -> np.ndarray:
    occ = np.ascontiguousarray(occ)
    if occ.ndim != 3:
        raise ValueError(f"{what}: expected a 3-D occupancy array, got shape {occ.shape}")
    return occ if occ.dtype == np.uint8 else occ.astype(np.uint8)


def surface_voxels(occ: np.ndarray) -> np.ndarray:
    """Occupied voxels with at least one empty 6-neighbour (the grid's outside counts as empty)."""
    occ = _as_occupancy(occ, "surface_voxels")
    out = np.empty(occ.shape, np.bool_)
    _surface_kernel(occ, out)
    return out

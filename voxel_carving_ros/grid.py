"""Axis-aligned voxel grid (contract): box [min, max] in the rig frame, cubic voxels of size s.

n = round((max - min) / s) per axis; voxel (i, j, k) has centre min + (i + 0.5, j + 0.5, k + 0.5) * s;
arrays are indexed [i, j, k] = [x, y, z] in C order. The grid's real max is min + n * s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

MAX_VOXELS = 2**31 - 1  # int32 indexing in the kernels; 2 GiB of uint8 occupancy


class GridError(ValueError):
    """A working volume or voxel size that gives no usable grid."""


@dataclass(frozen=True)
class VoxelGrid:
    origin: tuple[float, float, float]  # the min corner
    voxel_size: float
    shape: tuple[int, int, int]

    @classmethod
    def from_bounds(cls, vmin, vmax, voxel_size: float, what: str = "volume") -> "VoxelGrid":
        vmin = np.asarray(vmin, dtype=np.float64).reshape(3)
        vmax = np.asarray(vmax, dtype=np.float64).reshape(3)
        s = float(voxel_size)
        if not (np.all(np.isfinite(vmin)) and np.all(np.isfinite(vmax))):
            raise GridError(f"{what}: bounds must be finite, got min {vmin.tolist()} max {vmax.tolist()}")
        if not (np.isfinite(s) and s > 0):
            raise GridError(f"voxel_size: must be a positive number of metres, got {voxel_size!r}")
        if np.any(vmin >= vmax):
            raise GridError(f"{what}: min {vmin.tolist()} must be below max {vmax.tolist()} on every axis")
        n = np.round((vmax - vmin) / s).astype(np.int64)
        if np.any(n < 1):
            raise GridError(
                f"{what}: empty grid: extent {(vmax - vmin).tolist()} m holds {n.tolist()} voxels of {s} m"
            )
        if int(np.prod(n)) > MAX_VOXELS:
            raise GridError(f"voxel_size: {s} m gives {n.tolist()} = {int(np.prod(n)):,} voxels "
                            f"(at most {MAX_VOXELS:,}); use larger voxels or a smaller volume")
        return cls(tuple(float(x) for x in vmin), s, tuple(int(x) for x in n))

    @classmethod
    def auto(cls, vmin, vmax, resolution: int = 128, what: str = "volume") -> "VoxelGrid":
        """Grid with `resolution` voxels along the longest axis of the box."""
        ext = np.asarray(vmax, float) - np.asarray(vmin, float)
        return cls.from_bounds(vmin, vmax, float(ext.max()) / resolution, what)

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


def surface_indices(occ: np.ndarray) -> np.ndarray:
    """Indices (N, 3) of the surface voxels, in C order (as np.argwhere(surface_voxels(occ)) gives,
    faster: rows without an occupied voxel are skipped)."""
    occ = _as_occupancy(occ, "surface_indices")
    return _surface_index_kernel(occ, occ.any(axis=2))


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

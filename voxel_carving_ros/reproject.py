"""Re-projection of a voxel model into a view, to judge real data that has no 3-D truth.

reproject_mask renders the occupied voxels as a 0/1 silhouette: each surface voxel (the interior is
hidden behind it in every view) is splatted as a filled square of half-width ceil(0.5 s f / z)
pixels around the pixel (floor(u + 0.5), floor(v + 0.5)) its centre projects to, with the pinhole
model camera.P (undistorted pixels, like the masks the carving uses). The ceil keeps neighbouring
splats overlapping, so the rendering has no cracks; it overstates the footprint by about one pixel
on each side of the silhouette. silhouette_iou compares it with a mask: the per-view IoU.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .camera import Camera
from .carving.projection import Z_MIN, project
from .grid import VoxelGrid, surface_voxels


@nb.njit(cache=True, nogil=True)
def _splat_kernel(P, centres, half_x, half_y, out):
    """P: (1, 3, 4). Fill, for every centre in front of the camera, the square of half-width ceil(half / z) pixels."""
    h, w = out.shape
    for n in range(centres.shape[0]):
        x, y, z = centres[n, 0], centres[n, 1], centres[n, 2]
        u, v, zc = project(P, 0, x, y, z)
        if zc <= Z_MIN:
            continue
        rx = math.ceil(half_x / zc)
        ry = math.ceil(half_y / zc)
        if not (abs(u) < 1e9 and abs(v) < 1e9 and rx < 1e9 and ry < 1e9):
            continue  # far off (or nearly on the camera plane): nothing to draw, no int overflow
        col = int(math.floor(u + 0.5))
        row = int(math.floor(v + 0.5))
        c0, c1 = max(col - int(rx), 0), min(col + int(rx), w - 1)
        r0, r1 = max(row - int(ry), 0), min(row + int(ry), h - 1)
        for r in range(r0, r1 + 1):
            for c in range(c0, c1 + 1):
                out[r, c] = 1


def reproject_mask(occupancy: np.ndarray, grid: VoxelGrid, camera: Camera) -> np.ndarray:
    """uint8 0/1 (height, width) silhouette of the occupied voxels seen by `camera`."""
    occ = np.asarray(occupancy)
    if occ.ndim != 3 or tuple(occ.shape) != tuple(grid.shape):
        raise ValueError(f"occupancy: shape {occ.shape} does not match the grid {tuple(grid.shape)}")
    if not isinstance(camera, Camera):
        raise TypeError(f"camera: expected a Camera, got {type(camera).__name__}")
    ijk = np.argwhere(surface_voxels(occ))
    centres = np.ascontiguousarray(grid.centres(ijk), dtype=np.float64).reshape(-1, 3)
    out = np.zeros((camera.height, camera.width), np.uint8)
    # K [R | t]: the depth row of P is the camera's z, so half-width = 0.5 s fx / z_cam.
    half = 0.5 * grid.voxel_size
    _splat_kernel(np.ascontiguousarray(camera.P)[None], centres, half * camera.K[0, 0], half * camera.K[1, 1], out)
    return out


def silhouette_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks (nonzero = foreground); 1.0 when both are empty."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"silhouette_iou: shapes differ, {a.shape} vs {b.shape}")
    a, b = a != 0, b != 0
    union = int(np.count_nonzero(a | b))
    if union == 0:
        return 1.0
    return int(np.count_nonzero(a & b)) / union

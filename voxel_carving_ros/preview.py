"""Pictures of a reconstruction: z-buffered splats of coloured voxels from virtual viewpoints.

For people, not for metrics: the README image, the demo renders and quick looks at a result.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .camera import Camera, look_at
from .carving.projection import Z_MIN, project
from .grid import VoxelGrid


@nb.njit(cache=True, nogil=True)
def _splat(xyz, rgb, P, f, half_size, width, height, image, depth):
    # P: (1, 3, 4)
    for n in range(xyz.shape[0]):
        x, y, z = xyz[n, 0], xyz[n, 1], xyz[n, 2]
        u, v, zc = project(P, 0, x, y, z)
        if zc <= Z_MIN:
            continue
        r = max(0, int(np.ceil(half_size * f / zc - 0.5)))
        cu, cv = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
        for row in range(max(cv - r, 0), min(cv + r + 1, height)):
            for col in range(max(cu - r, 0), min(cu + r + 1, width)):
                if zc < depth[row, col]:
                    depth[row, col] = zc
                    for ch in range(3):
                        image[row, col, ch] = rgb[n, ch]


def render_points(xyz: np.ndarray, rgb: np.ndarray, voxel_size: float, camera: Camera,
                  background=(30, 30, 36)) -> np.ndarray:
    """RGB image of voxel centres drawn as squares of the voxel's projected size, nearest in front."""
    image = np.empty((camera.height, camera.width, 3), np.uint8)
    image[:] = background
    depth = np.full((camera.height, camera.width), np.inf)
    if len(xyz):
        _splat(np.ascontiguousarray(xyz, dtype=np.float64), np.ascontiguousarray(rgb, dtype=np.uint8),
               np.ascontiguousarray(camera.P)[None], float(camera.K[0, 0]), 0.5 * voxel_size, camera.width,
               camera.height, image, depth)
    # depth cue: darken with distance so the shape reads without lighting
    hit = np.isfinite(depth)
    if hit.any():
        d = depth[hit]
        span = max(float(d.max() - d.min()), 1e-9)
        image[hit] = (image[hit] * (1.0 - 0.45 * ((d - d.min()) / span))[:, None]).astype(np.uint8)
    return image


def estimate_up(cameras: list[Camera]) -> np.ndarray:
    """World 'up' of a rig: normal of the plane through the camera centres (rings, domes), signed to
    agree with most cameras' image-up direction; with fewer than 3 cameras, their mean image-up."""
    ups = np.array([-c.R[1] for c in cameras])  # image up (-y_cam) in world coordinates
    if len(cameras) >= 3:
        centres = np.array([c.centre for c in cameras])
        n = np.linalg.svd(centres - centres.mean(0))[2][-1]
        return n if np.sum(np.sign(ups @ n)) >= 0 else -n
    m = ups.sum(0)
    return m / np.linalg.norm(m) if np.linalg.norm(m) > 1e-9 else np.array([0.0, 0.0, 1.0])


def orbit_cameras(lo, hi, n: int = 3, size=(320, 240), elevation_deg: float = 25.0,
                  up=(0.0, 0.0, 1.0)) -> list[Camera]:
    """`n` virtual cameras around the box [lo, hi], each framing all of it."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)
    up = np.asarray(up, float)
    # an orthonormal frame around `up` for the orbit
    a = np.cross(up, [1.0, 0, 0] if abs(up[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    el = np.radians(elevation_deg)
    cams = []
    for i in range(n):
        az = 2 * np.pi * i / n + np.pi / 6
        eye = centre + 2.4 * radius * (np.cos(el) * (np.cos(az) * a + np.sin(az) * b) + np.sin(el) * up)
        cams.append(look_at(f"view{i}", eye, centre, up, size[0], size[1], 2 * np.degrees(np.arcsin(1 / 2.4)) * 1.1))
    return cams


def contact_sheet(xyz, rgb, grid: VoxelGrid, input_image: np.ndarray | None = None, n: int = 3,
                  size=(320, 240), up=(0.0, 0.0, 1.0), from_cameras=()) -> np.ndarray:
    """One row: an input image, the model seen from each of `from_cameras` (rig cameras, at their pose:
    compare with the input), then from `n` free viewpoints; every tile scaled to `size`."""
    import cv2

    tiles = []
    if input_image is not None:
        tiles.append(cv2.resize(input_image, size, interpolation=cv2.INTER_AREA))
    for cam in from_cameras:
        tiles.append(cv2.resize(render_points(xyz, rgb, grid.voxel_size, cam), size, interpolation=cv2.INTER_AREA))
    if len(xyz):  # frame the model, not the whole working volume
        lo, hi = xyz.min(0) - grid.voxel_size, xyz.max(0) + grid.voxel_size
    else:
        lo, hi = grid.min, grid.max
    tiles += [render_points(xyz, rgb, grid.voxel_size, c) for c in orbit_cameras(lo, hi, n, size, up=up)]
    return np.hstack(tiles)

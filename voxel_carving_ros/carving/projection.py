"""The one owner of the projection and pixel rule, inlined by every kernel (hull, colour, photo, splats).

A world point (x, y, z) projects with a 3x4 matrix P (pinhole, undistorted pixels) to depth
zc = P[2] . (x, y, z, 1) and pixel coordinates (u, v) = (P[0] . X, P[1] . X) / zc; only zc > Z_MIN is
in front of the camera. Pixel centres sit at integer coordinates, so (u, v) falls in pixel
(col, row) = (floor(u + 0.5), floor(v + 0.5)). Coordinates are clamped before the int conversion so
that far-off points cannot overflow; the clamp keeps outside points outside.

A voxel's footprint in a view, for the photo-consistency tests, is the square of half-width
0.5 s f / zc pixels around its centre's pixel (the area its cube covers, seen face on), at least that
pixel. Its cover, for visibility buffers, is the bounding rectangle of the projections of its eight
corners: every pixel whose ray passes through the cube lies in that rectangle.
"""
from __future__ import annotations

import numba as nb
import numpy as np

Z_MIN = 1e-9


@nb.njit(cache=True, inline="always")
def voxel_centre(origin, s, i, j, k):
    """World centre of voxel (i, j, k) of the grid with min corner `origin` and voxel edge s."""
    return origin[0] + (i + 0.5) * s, origin[1] + (j + 0.5) * s, origin[2] + (k + 0.5) * s


@nb.njit(cache=True, inline="always")
def unravel(v, ny, nz):
    """(i, j, k) of linear voxel index v in a C-order grid (nx, ny, nz)."""
    return v // (ny * nz), (v // nz) % ny, v % nz


@nb.njit(cache=True, inline="always")
def depth(P, c, x, y, z):
    """Depth z_cam of a world point in camera c (in P's third-row units)."""
    return P[c, 2, 0] * x + P[c, 2, 1] * y + P[c, 2, 2] * z + P[c, 2, 3]


@nb.njit(cache=True, inline="always")
def project(P, c, x, y, z):
    """(u, v, zc) of a world point in camera c; u = v = -1e9 when it is not in front (zc <= Z_MIN)."""
    hu, hv, zc = project_h(P, c, x, y, z)
    if zc <= Z_MIN:
        return -1e9, -1e9, zc
    return hu / zc, hv / zc, zc


@nb.njit(cache=True, inline="always")
def pixel_index(u, n):
    """Pixel column (or row) that coordinate u falls in, for an image n pixels wide (or high).
    Results outside [0, n) mean outside the image."""
    return int(np.floor(min(max(u, -2.0), n + 1.0) + 0.5))


@nb.njit(cache=True, inline="always")
def project_h(P, c, x, y, z):
    """The homogeneous projection (hu, hv, zc) = P X of a world point in camera c: (u, v) = (hu, hv) / zc."""
    return (P[c, 0, 0] * x + P[c, 0, 1] * y + P[c, 0, 2] * z + P[c, 0, 3],
            P[c, 1, 0] * x + P[c, 1, 1] * y + P[c, 1, 2] * z + P[c, 1, 3], depth(P, c, x, y, z))


@nb.njit(cache=True, inline="always")
def edge_steps(P, c, ex, ey, ez):
    """What moving ex, ey, ez along x, y, z adds to project_h's (hu, hv, zc) in camera c (P X is affine
    in X): (xu, xv, xz, yu, yv, yz, zu, zv, zz), for kernels that step a projection along the grid."""
    return (P[c, 0, 0] * ex, P[c, 1, 0] * ex, P[c, 2, 0] * ex, P[c, 0, 1] * ey, P[c, 1, 1] * ey, P[c, 2, 1] * ey,
            P[c, 0, 2] * ez, P[c, 1, 2] * ez, P[c, 2, 2] * ez)


@nb.njit(cache=True, inline="always")
def pixel_of(P, sizes, c, x, y, z):
    """(col, row, inside): the pixel of camera c a world point falls in, and whether it is in the image."""
    hu, hv, zc = project_h(P, c, x, y, z)
    return pixel_of_h(sizes, c, hu, hv, zc)


@nb.njit(cache=True, inline="always")
def pixel_of_h(sizes, c, hu, hv, zc):
    """pixel_of from the homogeneous projection (hu, hv, zc) = P X, for kernels that step it along the grid."""
    if zc <= Z_MIN:
        return -1, -1, False
    u, v = hu / zc, hv / zc
    w, h = sizes[c, 0], sizes[c, 1]
    # inside the image exactly when 0 <= u + 0.5 < w (the clamp of pixel_index only moves points that
    # are outside either way): the common case then needs no clamp or floor, and gives the same pixel
    uh, vh = u + 0.5, v + 0.5
    if 0.0 <= uh < w and 0.0 <= vh < h:
        return int(uh), int(vh), True
    return pixel_index(u, w), pixel_index(v, h), False


@nb.njit(cache=True, inline="always")
def pixel_in(sizes, c, hu, hv, zc):
    """(col, row) of pixel_of_h when the point is in the image, else (-1, -1): for kernels that need no
    pixel outside it."""
    if zc > Z_MIN:
        uh, vh = hu / zc + 0.5, hv / zc + 0.5
        if 0.0 <= uh < sizes[c, 0] and 0.0 <= vh < sizes[c, 1]:
            return int(uh), int(vh)
    return -1, -1


@nb.njit(cache=True, inline="always")
def footprint(P, sizes, fx, c, x, y, z, half_s):
    """Footprint square (c0, c1, r0, r1, zc) of the voxel of half-edge half_s centred at (x, y, z),
    clipped to the image; c0 > c1 when the centre is not in front or the square misses the image."""
    hu, hv, zc = project_h(P, c, x, y, z)
    c0, c1, r0, r1 = footprint_h(sizes, fx, c, hu, hv, zc, half_s)
    return c0, c1, r0, r1, zc


@nb.njit(cache=True, inline="always")
def footprint_h(sizes, fx, c, hu, hv, zc, half_s):
    """footprint from the homogeneous projection (hu, hv, zc) = P X of the centre (project_h)."""
    if zc <= Z_MIN:
        return 1, 0, 1, 0
    u, v = hu / zc, hv / zc
    w, h = sizes[c, 0], sizes[c, 1]
    hw = half_s * fx[c] / zc
    c0 = max(pixel_index(u - hw, w), 0)
    c1 = min(pixel_index(u + hw, w), w - 1)
    r0 = max(pixel_index(v - hw, h), 0)
    r1 = min(pixel_index(v + hw, h), h - 1)
    return c0, c1, r0, r1


@nb.njit(cache=True, inline="always")
def cover(P, sizes, c, x, y, z, half_s):
    """Cover rectangle (c0, c1, r0, r1, zmin) of the cube of half-edge half_s at (x, y, z) in camera c:
    the pixels whose centres fall within the projections of its corners' bounding box, clipped to the
    image, and the nearest corner depth. c0 > c1 when the cube is behind the camera or misses it; the
    whole image (from depth Z_MIN) when the camera's plane cuts the cube."""
    umin, umax, vmin, vmax = 1e300, -1e300, 1e300, -1e300
    zmin = 1e300
    behind = 0
    for a in range(2):
        for b in range(2):
            for d in range(2):
                u, v, zc = project(P, c, x + (2 * a - 1) * half_s, y + (2 * b - 1) * half_s,
                                   z + (2 * d - 1) * half_s)
                if zc <= Z_MIN:
                    behind += 1
                    continue
                umin, umax = min(umin, u), max(umax, u)
                vmin, vmax = min(vmin, v), max(vmax, v)
                zmin = min(zmin, zc)
    w, h = sizes[c, 0], sizes[c, 1]
    if behind == 8:
        return 1, 0, 1, 0, Z_MIN
    if behind > 0:  # the camera's plane cuts the cube: it may cover any pixel, from depth 0 on
        return 0, w - 1, 0, h - 1, Z_MIN
    # pixel centres inside [umin, umax]: ceil(umin) .. floor(umax); widened by one for rounding
    c0 = max(pixel_index(umin, w), 0)
    c1 = min(pixel_index(umax, w), w - 1)
    r0 = max(pixel_index(vmin, h), 0)
    r1 = min(pixel_index(vmax, h), h - 1)
    return c0, c1, r0, r1, zmin


def focal_lengths(P: np.ndarray) -> np.ndarray:
    """Focal length in pixels of each P = lambda K [R | t]: |M0 x M2| / |M2|^2 = fx (zero skew), any lambda."""
    return np.array([np.linalg.norm(np.cross(Pc[0, :3], Pc[2, :3])) / np.dot(Pc[2, :3], Pc[2, :3]) for Pc in P])


def ray_frames(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres (C, 3) and inverse matrices M^-1 (C, 3, 3) of P = [M | p]: the ray of pixel (u, v)
    is centre + t M^-1 (u, v, 1), and t is then exactly the depth zc that `project` gives."""
    M = np.ascontiguousarray(P[:, :, :3])
    Minv = np.linalg.inv(M)
    centres = -np.einsum("cij,cj->ci", Minv, P[:, :, 3])
    return np.ascontiguousarray(centres), np.ascontiguousarray(Minv)

"""Surface colours come from the views that see each voxel: a view whose line of sight to a voxel is
blocked by another object must not lend that object's colour (visibility, colour.py). Truth is the
geometry (an analytic slab test against the occluder), not any depth buffer."""
import numpy as np

from voxel_carving_ros.camera import look_at
from voxel_carving_ros.colour import colour_voxels
from voxel_carving_ros.grid import VoxelGrid, surface_indices
from voxel_carving_ros.synth import BOX, SPHERE, occupancy, prim, render, to_uint8

CENTRE, RADIUS = np.array([0.0, 0.0, 0.5]), 0.25
BOX_C, BOX_H = np.array([0.42, 0.0, 0.5]), np.array([0.05, 0.22, 0.22])


def segment_hits_box(p, q, lo, hi):
    """Plain slab test: does the segment p -> q (N, 3 each) pass through the box [lo, hi]?"""
    d = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - p) / d, (hi - p) / d
    tmin = np.nanmax(np.minimum(t0, t1), axis=1)
    tmax = np.nanmin(np.maximum(t0, t1), axis=1)
    return (tmax >= np.maximum(tmin, 0.0)) & (tmin <= 1.0)


def scene():
    prims = np.stack([prim(SPHERE, (0.9, 0.1, 0.1), CENTRE, r=RADIUS),
                      prim(BOX, (0.1, 0.9, 0.1), BOX_C, BOX_H)])
    cams = [look_at(f"c{i}", CENTRE + 2.2 * np.array([np.cos(a), np.sin(a), 0.15]), CENTRE, [0, 0, 1], 200, 150, 40)
            for i, a in enumerate(np.radians([0, 55, -55, 125, -125, 180]))]
    return prims, cams


def test_occluded_view_does_not_colour_the_voxel():
    prims, cams = scene()
    rng = np.random.default_rng(0)
    images = [to_uint8(render(prims, c, floor=False)[0], 0.0, rng) for c in cams]
    grid = VoxelGrid.auto([-0.4, -0.4, 0.1], [0.55, 0.4, 0.9], 64)
    ijk = surface_indices(occupancy(prims, grid))
    X = grid.centres(ijk)
    on_sphere = np.abs(np.linalg.norm(X - CENTRE, axis=1) - RADIUS) < grid.voxel_size
    # sphere voxels whose line of sight to camera 0 runs through the green box, but which camera 1 or 2
    # sees (front-facing, unblocked): truth from geometry, not from any buffer
    n = (X - CENTRE) / np.linalg.norm(X - CENTRE, axis=1)[:, None]
    lifted = X + 1.5 * grid.voxel_size * n
    blocked0 = segment_hits_box(lifted, np.broadcast_to(cams[0].centre, X.shape), BOX_C - BOX_H, BOX_C + BOX_H)
    seen_by_other = np.zeros(len(X), bool)
    for c in cams[1:3]:
        d = c.centre - X
        front = np.einsum("ij,ij->i", n, d / np.linalg.norm(d, axis=1)[:, None]) > 0.3
        seen_by_other |= front & ~segment_hits_box(lifted, np.broadcast_to(c.centre, X.shape), BOX_C - BOX_H,
                                                   BOX_C + BOX_H)
    sel = on_sphere & blocked0 & seen_by_other & (X[:, 0] > 0.05)
    assert sel.sum() >= 30
    P = np.stack([c.P for c in cams])
    # the sphere is (0.9, 0.1, 0.1): green equals blue in its pixels, the box's green adds to green only
    rgb = colour_voxels(grid, ijk, P, images).astype(int)
    green = rgb[sel, 1] - rgb[sel, 2]
    assert (green <= 3).mean() >= 0.98, np.percentile(green, [50, 90, 99])
    assert (rgb[sel, 0] > rgb[sel, 1]).all()
    # the control: every view that images the voxel votes (no visibility): camera 0's green mixes in
    everyone = colour_voxels(grid, ijk, P, images, tol_voxels=1e9).astype(int)
    assert (everyone[sel, 1] - everyone[sel, 2] <= 3).mean() < 0.1


def test_depth_buffers_reused_hold_nothing_of_earlier_calls():
    """Buffers are kept between frame sets and cleared only where the last call wrote: after colouring
    other voxels (more of them, elsewhere), the buffers equal fresh ones pixel for pixel (+inf off
    the footprints) and so do the colours; the footprints cover a small part of the images."""
    from voxel_carving_ros.colour import ColourBuffers, depth_buffers

    prims, cams = scene()
    rng = np.random.default_rng(0)
    images = [to_uint8(render(prims, c, floor=False)[0], 0.0, rng) for c in cams]
    grid = VoxelGrid.auto([-0.4, -0.4, 0.1], [0.55, 0.4, 0.9], 48)
    ijk = surface_indices(occupancy(prims, grid))
    P = np.stack([c.P for c in cams])
    sizes = np.array([(im.shape[1], im.shape[0]) for im in images])
    fresh = ColourBuffers()
    want = colour_voxels(grid, ijk, P, images, buffers=fresh)
    reused = ColourBuffers()
    everything = np.argwhere(np.ones(grid.shape, bool))[::7]  # a larger, different set first
    colour_voxels(grid, everything, P, images, buffers=reused)
    colour_voxels(grid, ijk[: len(ijk) // 3], P, images, buffers=reused)
    np.testing.assert_array_equal(colour_voxels(grid, ijk, P, images, buffers=reused), want)
    np.testing.assert_array_equal(reused.zbuf, fresh.zbuf)
    np.testing.assert_array_equal(depth_buffers(grid, ijk, P, sizes), fresh.zbuf)
    # after the larger call, the arrays the kernels get stay C-contiguous (a slice of wider ones would be
    # another numba type: both kernels compiled again in the middle of a stream)
    assert all(a.flags.c_contiguous and a.shape == (len(P), len(ijk)) for a in reused.centres(len(P), len(ijk)))
    assert 0.01 < np.isfinite(fresh.zbuf).mean() < 0.5


def plain_depth_buffers(grid, ijk, cams, hmax, wmax):
    """Each voxel's footprint square (half-width s f / (2 z) around its centre's projection, the pixels
    the square overlaps), written voxel by voxel in plain numpy: the nearest depth per pixel; and where
    a square's edge falls within 1e-6 px of a pixel boundary (rounding may take either side), its
    pixels and their neighbours, marked as not comparable."""
    out = np.full((len(cams), hmax, wmax), np.inf, np.float32)
    unsure = np.zeros(out.shape, bool)
    X = grid.centres(ijk)
    for c, cam in enumerate(cams):
        h = X @ cam.P[:, :3].T + cam.P[:, 3]
        z = h[:, 2]
        u, v = h[:, 0] / z, h[:, 1] / z
        hw = 0.5 * grid.voxel_size * cam.K[0, 0] / z
        for n in np.flatnonzero(z > 0):
            edges = np.array([u[n] - hw[n], u[n] + hw[n], v[n] - hw[n], v[n] + hw[n]]) + 0.5
            c0, c1 = max(int(np.floor(edges[0])), 0), min(int(np.floor(edges[1])), cam.width - 1)
            r0, r1 = max(int(np.floor(edges[2])), 0), min(int(np.floor(edges[3])), cam.height - 1)
            if c0 <= c1 and r0 <= r1:
                block = out[c, r0:r1 + 1, c0:c1 + 1]
                np.minimum(block, np.float32(z[n]), out=block)
            if (np.abs(edges - np.round(edges)) < 1e-6).any():
                unsure[c, max(r0 - 1, 0):r1 + 2, max(c0 - 1, 0):c1 + 2] = True
    return out, unsure


def test_depth_buffers_match_a_plain_splat_near_and_far():
    """Footprints 1 to over 10 pixels wide (a camera near the object, one far), cameras of different
    sizes (the buffers are as wide as the widest), voxels leaving an image's edge: the buffers equal a
    plain numpy splat of the same squares pixel for pixel, but where a square's edge is within 1e-6 px
    of a pixel boundary, and no buffer pixel of a smaller camera outside its image is written."""
    from voxel_carving_ros.colour import depth_buffers

    prims, _ = scene()
    grid = VoxelGrid.auto([-0.4, -0.4, 0.1], [0.55, 0.4, 0.9], 40)
    ijk = surface_indices(occupancy(prims, grid))
    cams = [look_at("near", CENTRE + [0.0, -0.7, 0.1], CENTRE, [0, 0, 1], 320, 240, 70),
            look_at("far", CENTRE + [3.0, 1.0, 0.4], CENTRE, [0, 0, 1], 80, 60, 40),
            look_at("edge", CENTRE + [-1.2, 0.3, 0.2], CENTRE + [0.3, 0.0, 0.0], [0, 0, 1], 200, 100, 50)]
    P = np.stack([c.P for c in cams])
    sizes = np.array([(c.width, c.height) for c in cams])
    got = depth_buffers(grid, ijk, P, sizes)
    want, unsure = plain_depth_buffers(grid, ijk, cams, 240, 320)
    widths = 0.5 * grid.voxel_size * np.array([c.K[0, 0] for c in cams])[:, None] / (
        np.einsum("nj,cj->cn", grid.centres(ijk), P[:, 2, :3]) + P[:, 2, 3][:, None])
    assert widths.max() > 5.0 and widths.min() < 0.5  # footprints over 10 and of 1 pixel
    assert unsure.mean() < 0.001
    same = np.isclose(got, want, rtol=1e-6) | (np.isinf(got) & np.isinf(want))
    assert same[~unsure].all(), f"{np.count_nonzero(~same[~unsure])} pixels differ"
    for c, cam in enumerate(cams):
        assert np.isinf(got[c, cam.height:, :]).all() and np.isinf(got[c, :, cam.width:]).all()
        assert np.isfinite(got[c]).sum() > 200

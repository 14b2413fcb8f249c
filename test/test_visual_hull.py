"""Visual hull: dense kernel, octree and a brute-force numpy reference agree voxel for voxel."""
import cv2
import numpy as np
import pytest

from voxel_carving_ros.camera import look_at
from voxel_carving_ros.grid import VoxelGrid
from voxel_carving_ros.synth import CAPSULE, SPHERE, occupancy, prim, render
from voxel_carving_ros.carving.visual_hull import (SilhouetteStack, visual_hull_dense, visual_hull_octree,
                                                   visual_hull_reference)


def random_rig(rng, n, inside_camera=False):
    cams = []
    for c in range(n):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        eye = d * rng.uniform(1.4, 3.0) + np.array([0, 0, 0.5])
        target = rng.uniform(-0.2, 0.2, 3) + np.array([0, 0, 0.5])
        w, h = int(rng.integers(40, 200)), int(rng.integers(30, 150))
        cams.append(look_at(f"c{c}", eye, target, [0, 0, 1], w, h, rng.uniform(25, 70)))
    if inside_camera:  # a camera inside the volume: much of the grid is behind it
        cams.append(look_at("inside", [0.1, 0.05, 0.45], [0.6, 0.3, 0.7], [0, 0, 1], 80, 60, 90))
    return cams


def random_masks(rng, cams):
    """Silhouettes of a random blobby object, then damaged: holes, speckle and one-pixel lines."""
    prims = np.stack([prim(CAPSULE if rng.random() < 0.4 else SPHERE, (1, 1, 1),
                           rng.uniform(-0.25, 0.25, 3) + [0, 0, 0.5], rng.uniform(-0.3, 0.3, 3) + [0, 0, 0.5],
                           r=rng.uniform(0.02, 0.2)) for _ in range(int(rng.integers(1, 5)))])
    masks = []
    for cam in cams:
        m = (render(prims, cam)[1] > 0).astype(np.uint8)
        m[rng.random(m.shape) < 0.01] = 0
        m[rng.random(m.shape) < 0.002] = 1
        for _ in range(int(rng.integers(0, 3))):
            p = [(int(rng.integers(0, cam.width)), int(rng.integers(0, cam.height))) for _ in range(2)]
            cv2.line(m, p[0], p[1], 1, 1)
        masks.append(m)
    return masks


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("outside", ["carve", "keep"])
def test_dense_octree_reference_identical(seed, outside):
    rng = np.random.default_rng(seed)
    cams = random_rig(rng, int(rng.integers(1, 9)), inside_camera=seed % 3 == 0)
    masks = random_masks(rng, cams)
    P = np.stack([c.P for c in cams])
    stack = SilhouetteStack.build(P, masks)
    # non-cubic, non-power-of-two grid, offset from the origin
    s = rng.uniform(0.01, 0.04)
    lo = np.array([-0.5, -0.5, 0.0]) + rng.uniform(-0.05, 0.05, 3)
    grid = VoxelGrid.from_bounds(lo, lo + rng.uniform(0.8, 1.1, 3), s)
    ref = visual_hull_reference(P, masks, grid, outside)
    assert ref.sum() < ref.size
    if not (outside == "carve" and seed % 3 == 0):  # under carve, a camera inside the volume empties it
        assert ref.sum() > 0
    dense, _ = visual_hull_dense(stack, grid, outside)
    octree, stats = visual_hull_octree(stack, grid, outside)
    np.testing.assert_array_equal(dense, ref)
    np.testing.assert_array_equal(octree, ref)
    for leaf in (1, 4):
        np.testing.assert_array_equal(visual_hull_octree(stack, grid, outside, leaf=leaf)[0], ref)
    assert stats.cells_tested >= 1 and stats.occupied == int(ref.sum())  # counted as carved, not by a pass
    # the rows the octree marked as it carved: those of the reference that hold a voxel
    np.testing.assert_array_equal(stats.rows, ref.any(axis=2).astype(np.uint8))


def test_sphere_hull_contains_sphere_and_is_tight():
    """Eight ring views of a sphere: the hull holds every truth voxel and few more."""
    cams = [look_at(f"c{i}", [2.2 * np.cos(a), 2.2 * np.sin(a), 0.5 + 0.8 * (i % 2)], [0, 0, 0.5], [0, 0, 1],
                    160, 120, 40) for i, a in enumerate(np.linspace(0, 2 * np.pi, 8, endpoint=False))]
    prims = np.stack([prim(SPHERE, (1, 0, 0), (0.05, -0.03, 0.5), r=0.3)])
    masks = [render(prims, c)[1] for c in cams]
    grid = VoxelGrid.auto([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], 48)
    truth = occupancy(prims, grid)
    hull, _ = visual_hull_octree(SilhouetteStack.build(np.stack([c.P for c in cams]), masks), grid)
    t, h = truth.astype(bool), hull.astype(bool)
    assert (t & ~h).sum() <= 0.01 * t.sum()   # misses only voxels whose centre rounds off a mask edge
    assert h.sum() <= 1.25 * t.sum()          # eight views: the hull of a sphere is close to the sphere
    assert 0.85 < (t & h).sum() / (t | h).sum() <= 1.0


def test_outside_policy_partial_view():
    """A camera that sees only half the volume: carve removes the unseen half, keep does not."""
    wide = look_at("wide", [0, -3, 0.5], [0, 0, 0.5], [0, 0, 1], 100, 100, 60)
    half = look_at("half", [3, 0, 0.5], [0, 0.9, 0.5], [0, 0, 1], 100, 100, 30)
    masks = [np.ones((100, 100), np.uint8)] * 2
    stack = SilhouetteStack.build(np.stack([wide.P, half.P]), masks)
    grid = VoxelGrid.auto([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], 20)
    carve, _ = visual_hull_octree(stack, grid, "carve")
    keep, _ = visual_hull_octree(stack, grid, "keep")
    assert keep.all()
    assert 0 < carve.sum() < grid.size
    np.testing.assert_array_equal(carve, visual_hull_reference(stack.P, masks, grid, "carve"))


def test_input_validation():
    cam = look_at("c", [2, 0, 0], [0, 0, 0], [0, 0, 1], 10, 10, 40)
    with pytest.raises(ValueError, match="2 masks for 1 cameras"):
        SilhouetteStack.build(cam.P[None], [np.zeros((10, 10), np.uint8)] * 2)
    stack = SilhouetteStack.build(cam.P[None], [np.zeros((10, 10), np.uint8)])
    grid = VoxelGrid.auto([0, 0, 0], [1, 1, 1], 4)
    with pytest.raises(ValueError, match="outside"):
        visual_hull_octree(stack, grid, "ignore")
    with pytest.raises(ValueError, match="out"):
        visual_hull_dense(stack, grid, out=np.zeros((3, 3, 3), np.uint8))


def test_float_and_bool_masks_mean_nonzero_is_foreground():
    """Masks are 'nonzero = foreground' whatever their dtype: a float mask of 0.6 used to be cast to 0."""
    from voxel_carving_ros.carving.visual_hull import SilhouetteStack

    P = np.zeros((2, 3, 4))
    P[:, 0, 0] = P[:, 1, 1] = P[:, 2, 2] = 1.0
    masks = [np.full((4, 5), 0.6), np.array([[True, False, False, False, False]] * 4)]
    st = SilhouetteStack.build(P, masks)
    assert st.masks.dtype == np.uint8
    assert np.array_equal(st.masks[0], np.ones((4, 5), np.uint8))
    assert np.array_equal(st.masks[1], masks[1].astype(np.uint8))
    assert list(st.count) == [20, 4] and st.box.tolist() == [[0, 0, 5, 4], [0, 0, 1, 4]]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("votes", [2, 3])
def test_carve_votes_dense_octree_and_per_camera_count_agree(seed, votes):
    """carve_votes N: a voxel goes when at least N cameras reject it. Truth: the single-camera hulls,
    counted per voxel (no vote counting of the kernels or of the reference involved)."""
    rng = np.random.default_rng(100 + seed)
    cams = random_rig(rng, int(rng.integers(votes, 9)), inside_camera=seed % 3 == 0)
    masks = random_masks(rng, cams)
    P = np.stack([c.P for c in cams])
    stack = SilhouetteStack.build(P, masks)
    grid = VoxelGrid.from_bounds([-0.52, -0.49, 0.01], [0.47, 0.5, 1.03], rng.uniform(0.015, 0.04))
    for outside in ("carve", "keep"):
        rejections = sum(1 - visual_hull_reference(P[c:c + 1], [masks[c]], grid, outside).astype(int)
                         for c in range(len(cams)))
        truth = (rejections < votes).astype(np.uint8)
        assert 0 < truth.sum() < truth.size and (rejections >= 1).sum() > (rejections >= votes).sum()
        np.testing.assert_array_equal(visual_hull_dense(stack, grid, outside, votes=votes)[0], truth)
        for leaf in (1, 2, 4):
            occ, stats = visual_hull_octree(stack, grid, outside, leaf=leaf, votes=votes)
            np.testing.assert_array_equal(occ, truth)
            np.testing.assert_array_equal(stats.rows, truth.any(axis=2).astype(np.uint8))
        np.testing.assert_array_equal(visual_hull_reference(P, masks, grid, outside, votes=votes), truth)


def test_carve_votes_two_survives_one_cameras_false_negative_region():
    """A hole punched in one camera's silhouette removes the object's voxels behind it in every view
    with the classic hull; with carve_votes 2 they stay (the other views still say foreground)."""
    cams = [look_at(f"c{i}", [2.2 * np.cos(a), 2.2 * np.sin(a), 0.5 + 0.6 * (i % 2)], [0, 0, 0.5], [0, 0, 1],
                    160, 120, 40) for i, a in enumerate(np.linspace(0, 2 * np.pi, 8, endpoint=False))]
    prims = np.stack([prim(SPHERE, (1, 0, 0), (0.0, 0.0, 0.5), r=0.3)])
    masks = [(render(prims, c)[1] > 0).astype(np.uint8) for c in cams]
    masks[3][40:80, 60:100] = 0  # a false-negative region in camera 3
    grid = VoxelGrid.auto([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], 40)
    truth = occupancy(prims, grid).astype(bool)
    stack = SilhouetteStack.build(np.stack([c.P for c in cams]), masks)
    one = visual_hull_octree(stack, grid, votes=1)[0].astype(bool)
    two = visual_hull_octree(stack, grid, votes=2)[0].astype(bool)
    missed_one, missed_two = (truth & ~one).sum(), (truth & ~two).sum()
    assert missed_one > 0.05 * truth.sum()   # the hole carved a tunnel through the sphere
    assert missed_two <= 0.01 * truth.sum()  # only the rounding at silhouette edges
    assert two.sum() <= 1.3 * truth.sum()    # and the hull stays tight


def test_carve_votes_validation():
    cam = look_at("c", [2, 0, 0], [0, 0, 0], [0, 0, 1], 10, 10, 40)
    stack = SilhouetteStack.build(cam.P[None], [np.ones((10, 10), np.uint8)])
    grid = VoxelGrid.auto([-0.1] * 3, [0.1] * 3, 4)
    with pytest.raises(ValueError, match="carve_votes: expected 1..1"):
        visual_hull_octree(stack, grid, votes=2)
    with pytest.raises(ValueError, match="carve_votes"):
        visual_hull_dense(stack, grid, votes=0)


def test_octree_top_cell_order_is_a_permutation():
    """The octree visits its top cells as t -> t * stride mod n: every cell once, for any count."""
    from voxel_carving_ros.carving.visual_hull import _golden_stride

    for n in list(range(1, 300)) + [512, 1000, 4096]:
        stride = _golden_stride(n)
        assert sorted((t * stride) % n for t in range(n)) == list(range(n)), n
    # two threads' halves of 8^3 top cells each reach the whole volume, not one slab of it
    order = [(t * _golden_stride(512)) % 512 for t in range(512)]
    assert {o // 64 for o in order[:256]} == set(range(8)) == {o // 64 for o in order[256:]}


def test_a_replaced_occupancy_is_not_read_through_the_hulls_rows():
    """Reconstruction keeps the octree's occupied rows for the hull it carved; assigning another
    occupancy must give that occupancy's surface (the rows describe the hull only)."""
    from voxel_carving_ros.grid import surface_indices
    from voxel_carving_ros.pipeline import Reconstruction

    rng = np.random.default_rng(3)
    cams = random_rig(rng, 4)
    masks = random_masks(rng, cams)
    stack = SilhouetteStack.build(np.stack([c.P for c in cams]), masks)
    grid = VoxelGrid.from_bounds([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], 0.03)
    hull, stats = visual_hull_octree(stack, grid)
    assert 0 < hull.sum() < hull.size
    r = Reconstruction(hull, grid, _rows=(hull, stats.rows))
    other = np.zeros_like(hull)
    other[~stats.rows.astype(bool)] = 1  # only where the hull has no voxel
    r.occupancy = other
    np.testing.assert_array_equal(r.surface(), surface_indices(other))
    assert len(r.surface()) > 0

"""Camera and grid conventions: pixel rounding, behind-camera points, undistortion, grid contract."""
import cv2
import numpy as np
import pytest

from voxel_carving_ros.camera import Camera, look_at
from voxel_carving_ros.grid import GridError, VoxelGrid, surface_voxels


def _simple_camera(D=()):
    K = np.array([[100.0, 0, 20.0], [0, 100.0, 10.0], [0, 0, 1]])
    return Camera("c", 40, 20, K, np.eye(3), np.zeros(3), D=np.asarray(D, float))


def test_pixel_centres_at_integers():
    cam = _simple_camera()
    # u = 100 x / z + 20: x = 0.0049 -> u = 20.49 -> col 20; x = 0.0051 -> 20.51 -> col 21
    col, row, inside = cam.pixel_of(np.array([[0.0049, 0.0, 1.0], [0.0051, 0.0, 1.0], [-0.2049, -0.1049, 1.0]]))
    assert col.tolist() == [20, 21, 0] and row.tolist() == [10, 10, 0] and inside.all()
    # u = -0.51 falls in column -1: outside; u = 39.4 inside, 39.6 outside
    col, row, inside = cam.pixel_of(np.array([[-0.2051, 0, 1.0], [0.194, 0, 1.0], [0.196, 0, 1.0]]))
    assert inside.tolist() == [False, True, False]


def test_behind_camera_never_inside():
    cam = _simple_camera()
    col, row, inside = cam.pixel_of(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]))
    assert not inside.any()


def test_look_at_sees_target_at_principal_point():
    cam = look_at("c", [3, 1, 2], [0.1, 0.2, 0.3], [0, 0, 1], 64, 48, 50)
    uv, z = cam.project(np.array([[0.1, 0.2, 0.3]]))
    np.testing.assert_allclose(uv[0], [31.5, 23.5], atol=1e-9)
    assert z[0] > 0
    np.testing.assert_allclose(cam.centre, [3, 1, 2])
    # world up projects upwards (smaller row): y_cam points down
    uv_up, _ = cam.project(np.array([[0.1, 0.2, 0.5]]))
    assert uv_up[0, 1] < 23.5


def test_undistort_inverts_opencv_distortion():
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    D = np.array([-0.25, 0.08, 0.001, -0.0015, 0.0])
    cam = Camera("c", 320, 240, K, np.eye(3), np.zeros(3), D=D)
    # a point seen through the distorting lens appears at the distorted pixel; after undistortion it
    # must sit where the pinhole model puts it
    X = np.array([[0.25, -0.15, 1.0]])
    ideal, _ = cam.project(X)
    distorted, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, D)
    img = np.zeros((240, 320), np.uint8)
    cv2.circle(img, tuple(int(round(v)) for v in distorted[0, 0]), 3, 255, -1)
    und = cam.undistort(img, nearest=True)
    ys, xs = np.nonzero(und)
    assert abs(xs.mean() - ideal[0, 0]) < 1.0 and abs(ys.mean() - ideal[0, 1]) < 1.0
    assert _simple_camera().undistort(img) is img  # no distortion: untouched


def test_grid_contract():
    g = VoxelGrid.from_bounds([-1, -1, 0], [1, 1, 2], 0.1)
    assert g.shape == (20, 20, 20)
    np.testing.assert_allclose(g.centres(np.array([[0, 0, 0], [19, 0, 5]])),
                               [[-0.95, -0.95, 0.05], [0.95, -0.95, 0.55]])
    g2 = VoxelGrid.from_bounds([0, 0, 0], [1.04, 0.5, 0.26], 0.1)  # n = round(extent / s)
    assert g2.shape == (10, 5, 3)
    ijk, inside = g.index_of(np.array([[-0.95, -0.95, 0.05], [1.5, 0, 0]]))
    assert ijk[0].tolist() == [0, 0, 0] and inside.tolist() == [True, False]
    c = g.all_centres()
    assert c.shape == (8000, 3)
    np.testing.assert_allclose(c[20 * 20 + 20 + 1], g.centres(np.array([[1, 1, 1]]))[0])  # C order, [i, j, k]
    assert VoxelGrid.auto([0, 0, 0], [2, 1, 1], 64).shape == (64, 32, 32)


@pytest.mark.parametrize("args, fragment", [
    (([0, 0, 0], [1, 1, 1], 0.0), "voxel_size"),
    (([0, 0, 0], [1, 1, 1], -1), "voxel_size"),
    (([0, 0, 0], [1, 0, 1], 0.1), "below max"),
    (([0, 0, 0], [1, 0.01, 1], 0.1), "empty grid"),
    (([0, 0, 0], [100, 100, 100], 0.01), "voxels"),
])
def test_grid_errors(args, fragment):
    with pytest.raises(GridError, match=fragment):
        VoxelGrid.from_bounds(*args)


def test_surface_voxels():
    occ = np.zeros((5, 5, 5), np.uint8)
    occ[1:4, 1:4, 1:4] = 1
    s = surface_voxels(occ)
    assert s.sum() == 26 and not s[2, 2, 2]
    full = np.ones((3, 3, 3), np.uint8)
    assert surface_voxels(full).sum() == 26  # the grid boundary counts as outside


def _plain_surface(occ):
    """Occupied voxels with an empty (or out-of-grid) 6-neighbour, written out with numpy padding."""
    o = np.pad(occ != 0, 1)
    inner = o[1:-1, 1:-1, 1:-1]
    interior = inner.copy()
    for axis in range(3):
        for shift in (-1, 1):
            interior &= np.roll(o, shift, axis)[1:-1, 1:-1, 1:-1]
    return inner & ~interior


def test_surface_indices_against_plain_numpy():
    """surface_indices (rows skipped; 8 voxels a word where rows are whole words) against a numpy
    rule, for occupancies of any nonzero value, rows of whole words or not, and the grid boundary."""
    from voxel_carving_ros.grid import occupied_box, occupied_rows, surface_indices

    rng = np.random.default_rng(3)
    for shape in [(13, 9, 16), (16, 8, 24), (5, 5, 8), (1, 1, 8), (3, 4, 11), (20, 17, 64)]:
        for share in (0.0, 0.05, 0.5, 0.95, 1.0):
            occ = (rng.random(shape) < share).astype(np.uint8) * rng.integers(1, 256, shape).astype(np.uint8)
            want = _plain_surface(occ)
            assert np.array_equal(surface_indices(occ), np.argwhere(want)), (shape, share)
            assert np.array_equal(surface_voxels(occ).astype(bool), want)
            assert np.array_equal(occupied_rows(occ).astype(bool), occ.any(axis=2))
            lo, hi = occupied_box(occ)
            if occ.any():
                idx = np.argwhere(occ)
                assert np.array_equal(lo, idx.min(0)) and np.array_equal(hi, idx.max(0) + 1)
            else:
                assert (lo > hi).any() or (hi == 0).all()

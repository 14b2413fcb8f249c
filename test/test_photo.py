"""Photo-consistency carving against analytic truth, and a certificate checked by plain numpy code.

The truth is the scene's analytic occupancy (`synth.occupancy`), not a hull from the code under test.
The certificate test re-derives, with its own ray/box intersections and statistics, that every voxel
GVC carved was inconsistent in the shape it was carved from, and every surface voxel left is
consistent with the views that see it.
"""
import json

import numpy as np
import pytest

from voxel_carving_ros.capture import Capture
from voxel_carving_ros.carving.gvc import gvc
from voxel_carving_ros.carving.photo import PhotoTest, PhotoViews
from voxel_carving_ros.carving.visual_hull import SilhouetteStack, visual_hull_octree
from voxel_carving_ros.carving.voxel_coloring import OrdinalVisibilityError
from voxel_carving_ros.metrics import compare, resample
from voxel_carving_ros.params import CarverParams, ParamError
from voxel_carving_ros.pipeline import Reconstructor


@pytest.fixture(scope="module")
def bowl(tmp_path_factory):
    """An open bowl with a ball in it, 8 cameras looking down at 45 degrees: they see into the bowl."""
    from voxel_carving_ros.synth import synthesize

    return synthesize("bowl", tmp_path_factory.mktemp("bowl"), n_cameras=8, size=(320, 240), layout="oblique",
                      resolution=48)


def run(cap_dir, **params):
    cap = Capture(cap_dir)
    frame = cap.frames[0]
    rec = Reconstructor(cap.rig, CarverParams(silhouettes="masks", resolution=48, **params))
    r = rec.reconstruct({c: cap.image(c, frame) for c in cap.rig.names}, {c: cap.mask(c, frame) for c in cap.rig.names})
    truth, tgrid, _ = cap.truth(frame)
    return r, compare(r.occupancy, resample(truth, tgrid, r.grid))


@pytest.fixture(scope="module")
def hull_score(bowl):
    return run(bowl, method="visual_hull")[1]


@pytest.mark.parametrize("method", ["gvc", "space_carving", "voxel_coloring"])
def test_photo_hull_sees_into_the_bowl(bowl, hull_score, method):
    r, m = run(bowl, method=method)
    assert hull_score["iou"] < 0.45  # the hull fills the bowl to its rim
    assert m["recall"] >= 0.96, m    # the true surface is kept (0.97+ at 64 voxels and up: README)
    gain = 0.1 if method != "voxel_coloring" else 0.0
    assert m["iou"] >= hull_score["iou"] + gain, (m, hull_score)
    assert r.surface_rgb is not None and len(r.surface_rgb) == len(r.surface())
    assert r.photo.carved > 0 and r.photo.tested >= r.photo.carved


@pytest.mark.parametrize("consistency,key", [("stddev", "photo_threshold"), ("ftest", "f_threshold"),
                                             ("r_consistent", "photo_threshold")])
def test_threshold_range_does_not_collapse(bowl, hull_score, consistency, key):
    default = getattr(CarverParams(), key)
    scores = [run(bowl, method="gvc", consistency=consistency, **{key: default * f})[1] for f in (0.5, 1.0, 2.0)]
    for f, m in zip((0.5, 1.0, 2.0), scores):
        assert m["iou"] >= hull_score["iou"] - 0.01, (consistency, f, m)  # never worse than the hull
        assert m["recall"] >= 0.85, (consistency, f, m)                     # never eaten away
    assert scores[0]["recall"] <= scores[2]["recall"] + 1e-9  # a looser threshold keeps at least as much


def test_voxel_coloring_refuses_a_ring():
    from voxel_carving_ros.camera import look_at
    from voxel_carving_ros.rig import Rig

    def rig(z):  # six cameras on a circle at height z around the unit box
        cams = [look_at(f"c{i}", (2.5 * np.cos(a), 2.5 * np.sin(a), z), (0, 0, 0.5), (0, 0, 1), 64, 48, 50)
                for i, a in enumerate(np.linspace(0, 2 * np.pi, 6, endpoint=False))]
        return Rig(cams, "world", (np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.0])))

    with pytest.raises(OrdinalVisibilityError, match="ordinal visibility.*space_carving or gvc"):
        Reconstructor(rig(0.5), CarverParams(method="voxel_coloring", resolution=16))
    Reconstructor(rig(1.6), CarverParams(method="voxel_coloring", resolution=16))  # all above: a plane separates


def test_no_silhouettes_needs_a_photo_method():
    with pytest.raises(ParamError, match="silhouettes: none"):
        CarverParams(silhouettes="none", method="visual_hull").validate()


def test_reconstruct_cli_photo_method(bowl, tmp_path):
    from voxel_carving_ros.cli import main

    assert main(["reconstruct", str(bowl), "--out", str(tmp_path), "--method", "space_carving",
                 "--resolution", "32"]) == 0
    record = json.loads((tmp_path / "metrics.json").read_text())["frames"][0]
    assert record["photo"]["carved"] > 0 and record["ms"]["photo"] > 0
    png = tmp_path / "view.png"
    assert main(["preview", str(tmp_path / f"{record['frame']}.npz"), "-o", str(png), "--capture", str(bowl),
                 "--camera", "cam3", "--from-camera", "--views", "2"]) == 0
    from voxel_carving_ros.capture import read_rgb

    sheet = read_rgb(png, "preview")
    assert sheet.shape == (240, 4 * 320, 3)  # input, the model from cam3's pose, two free views
    # drawn from cam3's pose, the model covers what cam3's mask covers
    cap = Capture(bowl)
    drawn = np.any(sheet[:, 320:640] != (30, 30, 36), axis=2)
    mask = cap.mask("cam3", record["frame"]) > 127
    assert (drawn & mask).sum() / (drawn | mask).sum() > 0.8


# --- certificate: plain numpy, no code shared with the kernels ----------------------------------------
def _plain_stats(occ, grid, P, images, gates, ijk):
    """The samples of voxel ijk in the views that see it in the shape occ (the ray through the pixel of
    its centre meets it first): per view, the (mean colour, within-footprint variance) of each footprint
    that rounding allows (a footprint edge on a pixel boundary k + 0.5 within 1e-9 is a tie: both
    pixels are tried). Also whether a hit was within rounding of another (ambiguous)."""
    import itertools

    s = grid.voxel_size
    boxes_lo = grid.min + np.argwhere(occ) * s
    boxes_hi = boxes_lo + s
    me = np.flatnonzero((np.argwhere(occ) == np.asarray(ijk)).all(1))[0]
    x = grid.min + (np.asarray(ijk) + 0.5) * s
    samples, ambiguous = [], False
    for Pc, image, gate in zip(P, images, gates):
        M = Pc[:, :3]
        Minv = np.linalg.inv(M)
        centre = -Minv @ Pc[:, 3]
        p = Pc @ np.append(x, 1.0)
        zc = p[2]
        h, w = gate.shape
        if zc <= 0:
            continue
        u, v = p[0] / zc, p[1] / zc
        col, row = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
        if not (0 <= col < w and 0 <= row < h and gate[row, col]):
            continue
        d = Minv @ np.array([col, row, 1.0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (boxes_lo - centre) / d, (boxes_hi - centre) / d
        near = np.max(np.minimum(t1, t2), axis=1)
        far = np.min(np.maximum(t1, t2), axis=1)
        hit = np.flatnonzero((near <= far) & (far > 0))
        if not len(hit):
            continue
        order = hit[np.argsort(near[hit])]
        if len(order) > 1 and near[order[1]] - near[order[0]] < 1e-9 * abs(near[order[0]]):
            ambiguous |= me in order[:2]
        if order[0] != me:
            continue
        fx = np.linalg.norm(np.cross(M[0], M[2])) / (M[2] @ M[2])
        hw = 0.5 * s * fx / zc

        def rounded(e):  # the pixels edge e may round to: both sides of a boundary it lies on
            k = np.rint(e + 0.5)
            return {int(k), int(k) - 1} if abs(e + 0.5 - k) < 1e-9 else {int(np.floor(e + 0.5))}

        options = []
        for c0, c1, r0, r1 in itertools.product(rounded(u - hw), rounded(u + hw), rounded(v - hw), rounded(v + hw)):
            cols = range(max(c0, 0), min(c1, w - 1) + 1)
            rows = range(max(r0, 0), min(r1, h - 1) + 1)
            px = np.array([image[r, c] for r in rows for c in cols if gate[r, c]], np.float64)
            if len(px):
                options.append((px.mean(0), float(np.mean(px.var(0)))))
        samples.append(options)
    return samples, ambiguous


def _plain_verdict(samples, tau2):
    """Whether every pair of views agrees (stddev test, no outliers) for every choice among the tied
    footprints: (consistent, ambiguous), ambiguous when the choices or the rounding of the limit decide."""
    import itertools

    verdicts, near = set(), False
    for choice in itertools.islice(itertools.product(*samples), 4096):
        means = [m[None] for m, _ in choice]
        ok, n = _plain_pair_consistent(means, [wv for _, wv in choice], "stddev", tau2, 0.0, 0.0, 0)
        verdicts.add(ok)
        near |= n
    return verdicts == {True}, near or len(verdicts) > 1


def _plain_pair_consistent(means, within, test, tau2, noise2, fmax, outliers):
    """Plain form of every test: a pair agrees when its (closest shifts') colour variance, less the
    texture allowance, is within tau^2 (stddev, r_consistent), or its variance ratio within fmax."""
    import itertools

    n = len(means)

    def ratio(a, b):
        d2 = min(float(((ma - mb) ** 2).sum()) for ma in means[a] for mb in means[b]) / 6.0
        allowance = 0.25 * (within[a] + within[b])
        if test == "ftest":
            return d2 / (fmax * (noise2 + allowance))
        return max(d2 - allowance, 0.0) / tau2

    ratios = {(a, b): ratio(a, b) for a in range(n) for b in range(a + 1, n)}
    near = any(abs(r - 1.0) < 1e-9 for r in ratios.values())
    for k in range(outliers + 1):
        for drop in itertools.combinations(range(n), k):
            if all(r <= 1.0 for (a, b), r in ratios.items() if a not in drop and b not in drop):
                return True, near
    return False, near


@pytest.mark.parametrize("test", ["stddev", "ftest", "r_consistent"])
@pytest.mark.parametrize("outliers", [0, 1, 2])
def test_consistency_kernel_matches_plain_and_is_monotone(outliers, test):
    from voxel_carving_ros.carving.consistency import TESTS, inconsistency

    rng = np.random.default_rng(outliers)
    tau2, noise2, fmax, differ = 64.0, 9.0, 4.0, 0
    S = 9 if test == "r_consistent" else 1  # r = 1: the footprint and its 8 shifts
    for trial in range(600):
        C = int(rng.integers(2, 9))
        means = rng.normal(128, rng.choice([3.0, 10.0, 25.0]), (C, 1, 3)) + rng.normal(0, 4.0, (C, S, 3))
        nshift = rng.integers(1, S + 1, C) if S > 1 else np.ones(C, np.int64)
        within = rng.exponential(20.0, C)
        seen = rng.random(C) < 0.8

        def kernel(active):
            return inconsistency(means, within, nshift, active.copy(), TESTS[test], tau2, noise2, fmax,
                                 outliers) <= 1.0

        idx = np.flatnonzero(seen)
        want, near = _plain_pair_consistent([means[c, :nshift[c]] for c in idx], within[idx], test, tau2, noise2,
                                            fmax, outliers)
        got = kernel(seen)
        if not near:
            assert got == want, (trial, test)
        # monotone: a view more can only make a consistent voxel inconsistent, never the reverse
        got_more = kernel(seen | (rng.random(C) < 0.5))
        assert got or not got_more, trial
        differ += got != got_more
    assert differ > 10  # the trials do reach the limit


def small_bowl(synth_capture):
    """The oblique bowl at 24^3, 6 cameras 120x90: its grid, projections, 0/1 masks, images and hull."""
    cap = Capture(synth_capture("bowl", n_cameras=6, size=(120, 90), layout="oblique", resolution=24))
    frame = cap.frames[0]
    _, grid, _ = cap.truth(frame)
    P = cap.rig.projections()
    masks = [(cap.mask(c, frame) > 127).astype(np.uint8) for c in cap.rig.names]
    images = [cap.image(c, frame) for c in cap.rig.names]
    return grid, P, masks, images, visual_hull_octree(SilhouetteStack.build(P, masks), grid)[0]


def test_gvc_certificate(synth_capture):
    grid, P, masks, images, hull = small_bowl(synth_capture)
    tau = 8.0
    test = PhotoTest(test=0, tau2=tau * tau, noise2=4.0, fmax=16.0, outliers=0, r_pixels=0)
    r = gvc(PhotoViews.build(P, images, masks), grid, hull, test, keep_history=True)
    assert len(r.history) >= 2 and r.carved == sum(len(h) for h in r.history)
    rng = np.random.default_rng(0)
    checked = ambiguous = 0
    # every carved voxel was inconsistent in the shape of its iteration
    for k in sorted({0, len(r.history) // 2, len(r.history) - 1}):
        shape = r.occupancy.copy().reshape(-1)
        for later in r.history[k:]:
            shape[later] = 1
        shape = shape.reshape(grid.shape)
        for v in rng.choice(r.history[k], size=min(25, len(r.history[k])), replace=False):
            samples, amb = _plain_stats(shape, grid, P, images, masks, np.unravel_index(v, grid.shape))
            ok, near = _plain_verdict(samples, tau * tau)
            if amb or near:
                ambiguous += 1
                continue
            assert not ok, f"voxel {np.unravel_index(v, grid.shape)} carved in iteration {k} is consistent"
            checked += 1
    # every surface voxel left is consistent in the views that see it
    from voxel_carving_ros.grid import surface_indices

    surf = surface_indices(r.occupancy)
    for ijk in surf[rng.choice(len(surf), size=min(80, len(surf)), replace=False)]:
        samples, amb = _plain_stats(r.occupancy, grid, P, images, masks, ijk)
        ok, near = _plain_verdict(samples, tau * tau)
        if amb or near:
            ambiguous += 1
            continue
        assert ok, f"surface voxel {tuple(ijk)} is inconsistent"
        checked += 1
    assert checked >= 60 and ambiguous <= checked // 10, (checked, ambiguous)


@pytest.mark.parametrize("method", ["gvc", "space_carving"])
def test_serial_twins_give_what_the_parallel_kernels_give(synth_capture, monkeypatch, method):
    """Rounds of few voxels run serial twins of the test and re-cast kernels (parallel.py): the same
    code compiled without parallel, so the same photo hull and colours whichever runs."""
    from voxel_carving_ros import parallel
    from voxel_carving_ros.carving import photo_method

    grid, P, masks, images, hull = small_bowl(synth_capture)
    test = PhotoTest(test=0, tau2=64.0, noise2=4.0, fmax=16.0, outliers=0, r_pixels=0)
    out = []
    for small, scan in ((parallel.SMALL, parallel.SCAN_SMALL), (0, 0), (10**9, 10**12)):
        # as shipped, every kernel parallel, every one serial (scans included)
        monkeypatch.setattr(parallel, "_small", small)
        monkeypatch.setattr(parallel, "_scan_small", scan)
        r = photo_method(method)(PhotoViews.build(P, images, masks), grid, hull, test)
        out.append((r.occupancy, r.surface_rgb))
    assert 0 < out[0][0].sum() < hull.sum()
    for occ, rgb in out[1:]:
        assert np.array_equal(occ, out[0][0]) and np.array_equal(rgb, out[0][1])


def test_a_rig_beyond_the_kernels_camera_limit_is_refused_by_name():
    """64 cameras: the kernels' camera sets are 64-bit masks (63 at most); refused when the reconstructor
    is made, naming the rig, not by a kernel's ValueError at every frame set."""
    from voxel_carving_ros.camera import look_at
    from voxel_carving_ros.errors import InputError
    from voxel_carving_ros.rig import Rig

    def rig(n):
        cams = [look_at(f"c{i}", (2 * np.cos(a), 2 * np.sin(a), 1.0), (0, 0, 0.5), (0, 0, 1), 32, 24, 50)
                for i, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False))]
        return Rig(cams, volume=(np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.0])), source="big.yaml")

    with pytest.raises(InputError, match=r"^big.yaml: 64 cameras; the carving kernels take at most 63"):
        Reconstructor(rig(64), CarverParams(resolution=8))
    rec = Reconstructor(rig(63), CarverParams(resolution=8))
    rec.warmup()
    images = {c.name: np.zeros((24, 32, 3), np.uint8) for c in rec.rig.cameras}
    masks = {c.name: np.full((24, 32), 255, np.uint8) for c in rec.rig.cameras}
    # all foreground: a voxel stays exactly where its centre is in every camera's image (outside: carve)
    X = np.c_[rec.grid.all_centres(), np.ones(rec.grid.size)]
    inside = np.ones(rec.grid.size, bool)
    for cam in rec.rig.cameras:
        u, v, w = (X @ cam.P.T).T
        inside &= (w > 0) & (u / w >= -0.5) & (u / w < 31.5) & (v / w >= -0.5) & (v / w < 23.5)
    occ = rec.reconstruct(images, masks).occupancy
    assert 0 < inside.sum() < rec.grid.size and np.array_equal(occ.reshape(-1).astype(bool), inside)


def test_warmup_stays_inside_a_grid_of_one_voxel(synth_capture):
    """The warm-up carves a corner of the real grid, never more: a 2x2x2 one beyond a 1-voxel grid met
    the cameras and voxel coloring's depth-order check refused a volume the reconstructor had taken."""
    cap = Capture(synth_capture("moving", n_cameras=4, frames=1, size=(80, 60), resolution=32))
    rec = Reconstructor(cap.rig, CarverParams(method="voxel_coloring", resolution=1))
    rec.warmup()
    assert rec.grid.shape == (1, 1, 1)


def test_ftest_noise_is_not_frozen_by_a_frame_set_without_object(synth_capture):
    """Without backgrounds the image noise comes from the object's pixels; a first frame set with none
    (an empty scene) has nothing to estimate from: the floor stands in for it, and the next frame set
    with an object is estimated (it was frozen at the floor for the stream's life)."""
    from voxel_carving_ros.carving.consistency import estimate_noise

    cap = Capture(synth_capture("moving", n_cameras=4, frames=1, size=(160, 120), resolution=32))
    frame = cap.frames[0]
    rec = Reconstructor(cap.rig, CarverParams(method="gvc", consistency="ftest", resolution=24))
    images = [cap.image(c, frame) for c in cap.rig.names]
    sils = [(cap.mask(c, frame) > 127).astype(np.uint8) for c in cap.rig.names]
    empty = [np.zeros_like(m) for m in sils]
    assert estimate_noise(images, empty) is None
    assert rec.photo_test(images, empty).noise2 == 0.25  # the floor, 0.5
    want = estimate_noise(images, sils)
    assert want > 1.0 and rec.photo_test(images, sils).noise2 == pytest.approx(want ** 2)


def test_photo_hull_does_not_depend_on_order_or_start(bowl):
    """The test is monotone, so GVC, space carving's sweeps and GVC started from any shape between the
    photo hull and the visual hull end at the same voxels (what seeding a frame with the previous
    frame's result relies on)."""
    from voxel_carving_ros.carving.gvc import calibrated
    from voxel_carving_ros.carving.space_carving import space_carving

    cap = Capture(bowl)
    frame = cap.frames[0]
    _, grid, _ = cap.truth(frame)
    P = cap.rig.projections()
    masks = [(cap.mask(c, frame) > 127).astype(np.uint8) for c in cap.rig.names]
    views = PhotoViews.build(P, [cap.image(c, frame) for c in cap.rig.names], masks)
    hull, _ = visual_hull_octree(SilhouetteStack.build(P, masks), grid)
    test = PhotoTest(1, 64.0, 4.0, 0.05, 0, 0, True)  # ftest at 0.05: calibration raises it
    assert calibrated(views, grid, hull, test).scale > 2
    r = gvc(views, grid, hull, test)
    photo_hull = r.occupancy
    assert 0.3 * hull.sum() < photo_hull.sum() < 0.9 * hull.sum()
    assert np.array_equal(space_carving(views, grid, hull, test, hull=hull).occupancy, photo_hull)
    rng = np.random.default_rng(3)
    for share in (0.05, 0.5):
        start = (photo_hull | ((rng.random(grid.shape) < share) & (hull > 0))).astype(np.uint8)
        again = gvc(views, grid, start, test, hull=hull)
        assert again.test.scale == r.test.scale  # calibrated on the hull, whatever the start
        assert np.array_equal(again.occupancy, photo_hull), share


# --- the node: method parameter at runtime --------------------------------------------------------------
def test_node_photo_method_live(env, synth_capture):
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter
    from test_carver_node import Harness

    h = Harness(env, synth_capture("moving", n_cameras=4, frames=2), method="gvc", resolution=32)
    h.frame(0)
    assert h.wait(1)
    photo = h.occupancy()
    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    values = {kv.key: kv.value for kv in carver_diagnostics(h.node).status[1].values}
    assert values["method"] == "gvc" and int(values["photo.tested"]) >= int(values["photo.carved"]) > 0
    assert float(values["photo_ms.median"]) > 0
    # one frame set: its parts' medians are its parts; they lie within their stages (pipeline.PARTS);
    # carved from scratch, it has no seeded start
    parts = sum(float(values[f"{k}_ms.median"]) for k in ("views", "cast", "calibrate"))
    assert 0 < parts <= float(values["photo_ms.median"]) and "seed_ms.median" not in values
    assert 0 < float(values["hull_ms.median"]) <= float(values["carve_ms.median"])
    r = h.node.set_parameters([Parameter("method", value="carving")])[0]
    assert not r.successful and "method" in r.reason
    r = h.node.set_parameters([Parameter("method", value="visual_hull")])[0]
    assert r.successful
    h.frame(2)  # the same images (frame 0) under a new stamp
    assert h.wait(2)
    hull = h.occupancy()
    assert 0 < photo.sum() < hull.sum() and not (photo & ~hull).any()  # the photo hull lies inside the hull


def test_node_mask_topic_method_changes_keep_the_synchroniser(env, synth_capture):
    """Started with a photo method on mask topics without colour: the images are subscribed for it, and
    stay in the synchroniser through later method and slop changes (they keep arriving)."""
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter
    from test_carver_node import Harness

    h = Harness(env, synth_capture("moving", n_cameras=4, frames=2), method="gvc", resolution=24,
                silhouettes="mask_topic", colour=False)
    h.frame(0, masks=True)
    assert h.wait(1)
    for change in (("method", "visual_hull"), ("sync_slop", 0.02), ("method", "space_carving")):
        assert h.node.set_parameters([Parameter(change[0], value=change[1])])[0].successful, change
    h.frame(1, masks=True)
    assert h.wait(2)
    assert h.node.drops["error"] == 0 and h.node.params.method == "space_carving"
    assert h.node.timing["photo"].summary()["n"] == 2  # the two photo-method sets, timed for /diagnostics


def test_node_refuses_what_its_subscriptions_cannot_feed(env, synth_capture):
    """Started on mask topics with colour off and the visual hull, the node has no image subscriptions:
    a photo method or colour would need them, so the change is refused with a reason, not broken."""
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter
    from test_carver_node import Harness

    h = Harness(env, synth_capture("moving", n_cameras=4, frames=2), resolution=24, silhouettes="mask_topic",
                colour=False)
    for name, value in (("method", "gvc"), ("colour", True)):
        r = h.node.set_parameters([Parameter(name, value=value)])[0]
        assert not r.successful and "restart" in r.reason and "images" in r.reason, (name, r.reason)
    h.frame(0, masks=True)
    assert h.wait(1) and h.node.params.method == "visual_hull"


def test_sweep_camera_sets_beyond_64_cameras():
    """Which cameras lie before each slice, for a rig of 70 (no bitmask limit)."""
    from voxel_carving_ros.carving.space_carving import _camsets
    from voxel_carving_ros.grid import VoxelGrid

    grid = VoxelGrid((0.0, 0.0, 0.0), 0.25, (4, 4, 4))
    centres = np.zeros((70, 3))
    centres[:, 0] = np.linspace(-1.0, 2.0, 70)
    for direction in (1, -1):
        sets = _camsets(centres, 0, direction, grid)
        for i in range(4):
            lo, hi = i * 0.25, (i + 1) * 0.25
            expect = centres[:, 0] < lo if direction > 0 else centres[:, 0] > hi
            assert np.array_equal(sets[i].astype(bool), expect), (direction, i)


def test_incremental_recast_equals_a_fresh_cast():
    """Item buffers kept by re-casting what each carve opened equal buffers cast anew (cameras of
    different sizes, one inside the grid), but for rays through a cell edge or corner, where two
    marches from different starts may step into either cell (float ties): at most 1 pixel in 1000."""
    from voxel_carving_ros.camera import look_at
    from voxel_carving_ros.carving.gvc import carve
    from voxel_carving_ros.carving.visibility import ItemBuffers
    from voxel_carving_ros.grid import VoxelGrid, surface_indices

    rng = np.random.default_rng(1)
    grid = VoxelGrid((-0.5, -0.5, -0.5), 0.0625, (16, 16, 16))
    idx = np.indices(grid.shape)
    occ = (((idx - 7.3) ** 2).sum(0) < 36).astype(np.uint8)
    occ[6:10, 6:10, 6:10] = 0
    cams = [look_at(f"c{i}", (2.2 * np.cos(a), 2.2 * np.sin(a), 0.7 * np.sin(3 * a)), (0, 0, 0), (0, 0, 1),
                    40 + 3 * i, 30 + 2 * i, 45) for i, a in enumerate(np.linspace(0, 2 * np.pi, 7, endpoint=False))]
    cams.append(look_at("inside", (0.0, 0.0, 0.03), (1, 0.2, 0.1), (0, 0, 1), 20, 16, 90))
    P = np.array([c.P for c in cams])
    sizes = np.array([[c.width, c.height] for c in cams])
    gate = np.zeros((len(cams), sizes[:, 1].max(), sizes[:, 0].max()), np.uint8)
    for c, cam in enumerate(cams):
        gate[c, :cam.height, :cam.width] = 1
    kept = ItemBuffers(P, sizes, gate, grid.origin, grid.voxel_size)
    kept.cast(occ, surface_indices(occ))
    flags = np.zeros(grid.size, np.uint8)
    differ = owned = 0
    for _ in range(25):
        owners = kept.owners()
        chosen = rng.choice(owners, size=min(len(owners), int(rng.integers(1, 40))), replace=False).astype(np.int64)
        changed = carve(kept, occ, chosen, flags)
        assert not flags.any() and occ.reshape(-1)[changed].all()
        fresh = ItemBuffers(P, sizes, gate, grid.origin, grid.voxel_size)
        fresh.cast(occ, surface_indices(occ))
        differ += int(np.count_nonzero(fresh.owner != kept.owner))
        owned += int(np.count_nonzero(fresh.owner >= 0))
    assert differ <= owned // 1000, (differ, owned)
    assert occ.sum() < 500


def test_item_buffers_on_recycled_arrays_cast_as_fresh_ones():
    """A frame set's first cast takes over the arrays of buffers the stream let go (no 30 MB allocated
    and faulted in): the owners and entry depths are a fresh cast's, whatever the arrays held, and the
    shared depth buffer is left all inf for update."""
    from voxel_carving_ros.camera import look_at
    from voxel_carving_ros.carving.visibility import ItemBuffers
    from voxel_carving_ros.grid import VoxelGrid, surface_indices

    grid = VoxelGrid((-0.5, -0.5, -0.5), 0.0625, (16, 16, 16))
    idx = np.indices(grid.shape)
    ball = (((idx - 7.3) ** 2).sum(0) < 36).astype(np.uint8)
    box = np.zeros(grid.shape, np.uint8)
    box[2:9, 3:14, 5:12] = 1
    # cameras of different sizes: the padding of the smaller ones must stay unowned
    cams = [look_at(f"c{i}", (2.2 * np.cos(a), 2.2 * np.sin(a), 0.5), (0, 0, 0), (0, 0, 1), 40 + 4 * i, 30 + 3 * i,
                    45) for i, a in enumerate(np.linspace(0, 2 * np.pi, 5, endpoint=False))]
    P = np.array([c.P for c in cams])
    sizes = np.array([[c.width, c.height] for c in cams])
    gate = np.zeros((len(cams), sizes[:, 1].max(), sizes[:, 0].max()), np.uint8)
    for c, cam in enumerate(cams):
        gate[c, :cam.height, :cam.width] = 1
    gate[:, ::7, ::5] = 0  # some ungated pixels inside the images
    old = ItemBuffers(P, sizes, gate, grid.origin, grid.voxel_size)
    old.cast(box, surface_indices(box))
    old.update(ball, gate, np.array([[0, 0, w, h] for w, h in sizes]), surface_indices(ball),
               np.zeros(grid.size, np.uint8), np.zeros(grid.size, np.uint8))
    fresh = ItemBuffers(P, sizes, gate, grid.origin, grid.voxel_size)
    fresh.cast(ball, surface_indices(ball))
    arrays = old.owner, old.tent
    recycled = ItemBuffers(P, sizes, gate, grid.origin, grid.voxel_size, reuse=old)
    assert recycled.owner is arrays[0] and recycled.tent is arrays[1] and old.owner is None  # changed hands
    recycled.cast(ball, surface_indices(ball))
    assert np.array_equal(recycled.owner, fresh.owner) and (fresh.owner >= 0).sum() > 500
    owned = fresh.owner >= 0
    assert np.array_equal(recycled.tent[owned], fresh.tent[owned])
    assert np.isinf(recycled._depth()).all() and np.isinf(fresh._depth()).all()


def test_node_photo_method_carves_without_a_camera_whose_image_is_missing(env, synth_capture):
    """mask_topic + gvc, cam3's images stop (its masks keep coming): sets are carved with the cameras that
    brought both, not dropped as invalid because the photo method lacks cam3's colours."""
    pytest.importorskip("rclpy")
    from test_carver_node import Harness

    from voxel_carving_ros.ros.convert import mono_to_image_msg
    from ros_util import header

    h = Harness(env, synth_capture("moving", n_cameras=4, frames=2), method="gvc", resolution=24,
                silhouettes="mask_topic", camera_timeout=0.3)
    h.frame(0, masks=True)
    assert h.wait(1)
    alive = h.cap.rig.names[:3]
    for i in range(1, 20):
        frame, stamp = h.cap.frames[i % 2], 10**9 + i * 33_000_000
        h.pub.publish(frame, stamp, cameras=alive, masks=True)
        h.pub.mask_pubs["cam3"].publish(mono_to_image_msg(h.cap.mask("cam3", frame), header(stamp, "cam3")))
        env.spin_for(0.03)
    assert env.spin_until(lambda: len(h.clouds) >= 10, timeout=10), len(h.clouds)
    assert h.node.drops["invalid"] == 0, dict(h.node.drops)


def test_views_take_the_boxes_and_focal_lengths_the_pipeline_has(synth_capture):
    """The pipeline hands PhotoViews the silhouettes' boxes (the stack's) and the rig's focal lengths
    instead of finding them again: they are what OpenCV and the projections give, for background
    silhouettes and for masks."""
    import cv2

    from voxel_carving_ros.carving.projection import focal_lengths

    cap = Capture(synth_capture("moving", n_cameras=4, frames=2))
    frame = cap.frames[1]
    images = {c: cap.image(c, frame) for c in cap.rig.names}
    for params, masks in ((dict(silhouettes="masks"), {c: cap.mask(c, frame) for c in cap.rig.names}),
                          (dict(silhouettes="background"), None)):
        backgrounds = {c: cap.background(c) for c in cap.rig.names}
        rec = Reconstructor(cap.rig, CarverParams(resolution=24, method="gvc", **params), backgrounds)
        rec.reconstruct(images, masks)
        views = rec.stream.views
        assert np.array_equal(views.box, [cv2.boundingRect(g) for g in views.gate]) and views.box[:, 2].all()
        assert np.allclose(views.fx, focal_lengths(cap.rig.projections()))


def test_frame_set_time_counts_each_part_once(synth_capture):
    """A frame set's time is its stages; the parts (hull in carve; views, calibration and seeding in
    photo) are reported beside them, not added again (process's summary summed them twice)."""
    cap = Capture(synth_capture("moving", n_cameras=4, frames=2))
    rec = Reconstructor(cap.rig, CarverParams(resolution=24, method="gvc", silhouettes="masks"))
    for frame in cap.frames:
        r = rec.reconstruct({c: cap.image(c, frame) for c in cap.rig.names},
                            {c: cap.mask(c, frame) for c in cap.rig.names})
    t = r.timings
    assert {"hull", "views", "calibrate", "seed"} <= set(t)
    assert r.seconds == t["silhouettes"] + t["carve"] + t["photo"]
    assert t["hull"] <= t["carve"] and t["views"] + t["calibrate"] + t["seed"] <= t["photo"]
    assert r.seconds < sum(t.values())

"""Moving scenes: carving each frame set from the previous result gives what carving from scratch gives.

Truth is the scenes' analytic occupancy (synth), and the scratch run of the same frames; the seeded run
must score within 0.01 IoU of the scratch run on every frame, including frames where a body appears,
jumps farther than the seed radius or enters through the side of the volume.
"""
import dataclasses
import json

import numpy as np
import pytest

from voxel_carving_ros.capture import Capture
from voxel_carving_ros.carving import seeding
from voxel_carving_ros.errors import InputError
from voxel_carving_ros.metrics import compare, resample
from voxel_carving_ros.params import CarverParams
from voxel_carving_ros.pipeline import Reconstructor

TOLERANCE = 0.01


@pytest.fixture(autouse=True)
def always_seed(monkeypatch):
    """Seed every frame set, even where seeding costs more than carving from scratch (where a stream
    pauses it): these tests are about the seeded answer."""
    from voxel_carving_ros import temporal

    monkeypatch.setattr(temporal, "COST_MARGIN", float("inf"))


def run_stream(cap_dir, frames=None, stamps=None, **params):
    """Per frame: (occupancy, IoU vs truth, seed report) for one Reconstructor fed the frames in order."""
    cap = Capture(cap_dir)
    rec = Reconstructor(cap.rig, CarverParams(**{"silhouettes": "masks", "resolution": 40, **params}))
    out = []
    for n, frame in enumerate(frames or cap.frames):
        r = rec.reconstruct({c: cap.image(c, frame) for c in cap.rig.names},
                            {c: cap.mask(c, frame) for c in cap.rig.names},
                            stamp=None if stamps is None else stamps[n])
        truth, tgrid, _ = cap.truth(frame)
        out.append((r.occupancy, compare(r.occupancy, resample(truth, tgrid, r.grid))["iou"], r.seed))
    return out, rec


def load(cap: Capture, frame: str) -> tuple[dict, dict]:
    """One frame's images and masks, camera by camera."""
    return ({c: cap.image(c, frame) for c in cap.rig.names}, {c: cap.mask(c, frame) for c in cap.rig.names})


SCENES = {  # scene -> synth arguments
    "moving": dict(n_cameras=8, frames=8),               # large motion; a capsule appears at frame 4
    "fast": dict(n_cameras=8, frames=6),                 # a ball jumps across; a box slides in from -x
    "rolling": dict(n_cameras=8, frames=6, layout="oblique"),  # a ball rolls inside a bowl, seen from above
}


@pytest.mark.parametrize("scene,method", [("moving", "visual_hull"), ("moving", "gvc"), ("fast", "gvc"),
                                          ("fast", "space_carving"), ("rolling", "gvc"),
                                          ("rolling", "voxel_coloring"), ("rolling", "space_carving")])
def test_seeded_matches_scratch(synth_capture, scene, method):
    cap = synth_capture(scene, **SCENES[scene])
    # seed_reset_share 1: never give up on seeding, so the detections must find what appears
    seeded, rec = run_stream(cap, method=method, dynamic=True, seed_reset_share=1.0)
    scratch, _ = run_stream(cap, method=method, dynamic=False)
    for n, ((occ_s, iou_s, rep), (occ_f, iou_f, _)) in enumerate(zip(seeded, scratch)):
        if method in ("visual_hull", "voxel_coloring"):  # from scratch, every frame (pipeline.py says why)
            assert not rep.seeded and (n == 0 or rep.reason.startswith(method)) and not rep.reset, rep
        else:
            assert rep.seeded == (n > 0), (n, rep)
        assert abs(iou_s - iou_f) <= TOLERANCE, (scene, method, n, iou_s, iou_f)
        # the two results themselves: rolling's photo hull flickers with the image noise from frame set
        # to frame set (bowl voxels near the threshold), and verdicts carried over do not flicker with it
        agree = compare(occ_s, occ_f)["iou"]
        assert agree >= 1 - (2.5 if scene == "rolling" else 1) * TOLERANCE, (scene, method, n, agree)
        if method in ("gvc", "space_carving"):
            # monotone: a smaller start can only carve more, except for the verdicts carried over where
            # no view changed (the same pixels, other noise)
            extra = np.count_nonzero(occ_s & ~occ_f) / max(np.count_nonzero(occ_f), 1)
            assert extra <= 0.005, (scene, method, n, extra)
        assert iou_f > 0.3, (n, iou_f)  # the scene is reconstructed at all
    if method in ("gvc", "space_carving"):
        assert all(rep.seed_share < 0.6 for _, _, rep in seeded[1:])  # the seed is a part of the volume
    if scene == "fast":
        # the jumping ball is outside every seed: found by its unexplained pixels, every frame
        assert all(rep.detections > 0 for _, _, rep in seeded[1:])
    assert rec.stream.seeded_frames == (0 if method in ("visual_hull", "voxel_coloring") else len(seeded) - 1)
    assert rec.stream.resets == 0


def test_a_seeded_stream_is_the_same_with_serial_or_parallel_scans(synth_capture, monkeypatch):
    """The scans of the seeded start and of the carving (surface lists, flag lists, the start) run a
    serial twin on small grids (parallel.pick_scan): the same code, so the same stream either way."""
    from voxel_carving_ros import parallel

    cap = synth_capture("moving", **SCENES["moving"])
    runs = []
    for scan in (0, 10**12):  # every scan parallel, every scan serial
        monkeypatch.setattr(parallel, "_scan_small", scan)
        out, rec = run_stream(cap, method="gvc", dynamic=True, seed_reset_share=1.0)
        assert rec.stream.seeded_frames == len(out) - 1
        runs.append(out)
    for n, ((occ_a, _, _), (occ_b, _, _)) in enumerate(zip(*runs)):
        assert np.array_equal(occ_a, occ_b), n
    assert runs[0][-1][0].any()


@pytest.mark.parametrize("scene", ["moving", "rolling"])
def test_the_first_shadow_round_reads_only_where_rays_stop_nearer(synth_capture, monkeypatch, scene):
    """Only a ray that now stops nearer than the previous result's can hide what that result saw
    (ItemBuffers.update records those pixels; the carving only moves owners back): the first shadow
    round reads only them, and finds what reading every pixel of the gates' boxes finds."""
    from voxel_carving_ros import temporal

    cap = synth_capture(scene, **SCENES[scene])
    original, call = temporal.Shadows.__init__, temporal.Shadows.__call__
    runs = {}
    for masked in (True, False):
        found = []

        def init(self, *a, **k):
            original(self, *a, **k)
            assert self.nearer is not None and self.nearer[0].shape == self.state.views.gate.shape
            if not masked:
                self.nearer = None  # every pixel of the box

        def record(self, occ, bufs):
            ids = call(self, occ, bufs)
            found.append(ids.copy())
            return ids

        monkeypatch.setattr(temporal.Shadows, "__init__", init)
        monkeypatch.setattr(temporal.Shadows, "__call__", record)
        out, rec = run_stream(cap, method="gvc", dynamic=True, seed_reset_share=1.0)
        assert rec.stream.seeded_frames == len(out) - 1
        runs[masked] = ([occ for occ, _, _ in out], found)
    assert sum(len(ids) for ids in runs[False][1]) > 0  # the scenes hide voxels anew
    assert len(runs[True][1]) == len(runs[False][1])
    for a, b in zip(runs[True][1], runs[False][1]):
        assert np.array_equal(a, b)
    for n, (a, b) in enumerate(zip(runs[True][0], runs[False][0])):
        assert np.array_equal(a, b), n


def test_the_start_count_is_the_start(synth_capture, monkeypatch):
    """SeedReport.start_voxels (counted by the kernel that writes the start, plus what the detections add)
    is the number of voxels of the start the carving is handed, on every seeded frame set, detections
    included (the jumping ball of `fast`)."""
    import voxel_carving_ros.pipeline as pipeline_module

    seen = []

    class Counted(pipeline_module.SeededStart):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            seen.append((self.report.seeded, self.report.start_voxels, int(np.count_nonzero(self.start)),
                         self.report.detections))

    monkeypatch.setattr(pipeline_module, "SeededStart", Counted)
    run_stream(synth_capture("fast", **SCENES["fast"]), method="gvc", dynamic=True, seed_reset_share=1.0)
    seeded = [s for s in seen if s[0]]
    assert len(seeded) == len(seen) == SCENES["fast"]["frames"] - 1 and all(s[3] > 0 for s in seeded)
    assert all(reported == counted > 0 for _, reported, counted, _ in seeded), seeded


def test_a_small_seed_radius_still_follows_motion(synth_capture):
    """With a motion bound far below the motion, moved voxels are outside the seed: the detections keep
    the model right (slower, not wrong)."""
    cap = synth_capture("moving", **SCENES["moving"])
    seeded, _ = run_stream(cap, method="gvc", seed_radius=0.01, seed_reset_share=1.0)
    scratch, _ = run_stream(cap, method="gvc", dynamic=False)
    for (occ_s, iou_s, rep), (occ_f, iou_f, _) in zip(seeded[1:], scratch[1:]):
        assert abs(iou_s - iou_f) <= TOLERANCE and rep.detections > 0


def test_reset_rules(synth_capture):
    cap = synth_capture("fast", **SCENES["fast"])
    stamps = [0.0, 0.1, 0.2, 5.0, 5.1, 4.0]  # a gap of 4.8 s, then a stamp that goes back
    out, rec = run_stream(cap, stamps=stamps, method="gvc", seed_max_gap=0.5, seed_reset_share=1.0)
    reasons = [rep.reason for _, _, rep in out]
    assert [rep.reset for _, _, rep in out] == [True, False, False, True, False, True]
    assert reasons[0] == "first frame set" and reasons[1] == reasons[2] == reasons[4] == ""
    assert reasons[3].startswith("gap 4.800 s > seed_max_gap 0.5") and reasons[5].startswith("stamp went back")
    assert rec.stream.resets == 2 and rec.stream.seeded_frames == 3
    # a frame set without a time does not erase the last time: the gap after it is still measured from it
    out, rec = run_stream(cap, frames=Capture(cap).frames[:4], stamps=[0.0, 0.1, None, 5.0], method="gvc",
                          seed_max_gap=0.5, seed_reset_share=1.0)
    assert [rep.reset for _, _, rep in out] == [True, False, False, True]
    assert out[3][2].reason.startswith("gap 4.900 s > seed_max_gap 0.5")
    # and a time that is not one is refused, naming it, before anything of the stream changes
    for bad in (float("nan"), float("inf"), "5.0", True, 10 ** 400):
        with pytest.raises(InputError, match=r"^stamp: expected a finite time in seconds or None, got "):
            rec.reconstruct(*load(Capture(cap), Capture(cap).frames[0]), stamp=bad)
    assert rec.stream.stamp == 5.0 and rec.stream.frames == 4
    # the share rule: the ball jumps, so some silhouette is unexplained every frame
    out, rec = run_stream(cap, frames=Capture(cap).frames[:3], method="gvc", seed_reset_share=0.0)
    assert [rep.seeded for _, _, rep in out] == [False, False, False]
    assert out[1][2].reason.startswith("unexplained") and out[1][2].unexplained_share > 0
    # such a frame set's time (a seeding given up, then carving from scratch) is no measure of either mode's
    # cost: the stream weighs nothing by it (it weighed it as scratch's, making seeding look cheap)
    from voxel_carving_ros import temporal

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(temporal, "COST_MARGIN", 1.1)  # the stream weighs costs, as the product runs
        out, rec = run_stream(cap, frames=Capture(cap).frames[:3], method="gvc", seed_reset_share=0.0)
        assert [rep.reset for _, _, rep in out] == [True, True, True]
        assert rec.stream.cost == {True: None, False: None}
    # reset() and dynamic off
    rec.stream.reset("~/reset")
    assert rec.stream.begin(True, None, 1.0) == ("~/reset", True)
    out, rec = run_stream(cap, frames=Capture(cap).frames[:2], method="gvc", dynamic=False)
    assert [rep.reason for _, _, rep in out] == ["dynamic off"] * 2 and rec.stream.resets == 0


def test_visual_hull_counts_no_resets_and_seed_time_is_only_the_seeded_sets(synth_capture):
    """visual_hull never seeds, so a gap or stamps going back reset nothing (they were counted as
    resets); the seeded start's time is reported for the frame sets that have one, not as ~0 for the
    others (a median over both hid its cost)."""
    cap = synth_capture("fast", **SCENES["fast"])
    stamps = [0.0, 0.1, 5.0, 4.0]  # a gap, then a stamp that goes back
    out, rec = run_stream(cap, frames=Capture(cap).frames[:4], stamps=stamps, method="visual_hull")
    assert [rep.reset for _, _, rep in out] == [False] * 4 and rec.stream.resets == 0
    assert all(rep.reason.startswith("visual_hull: the octree carves from scratch") for _, _, rep in out)
    seen = []
    c = Capture(cap)
    rec = Reconstructor(c.rig, CarverParams(silhouettes="masks", resolution=40, method="gvc"))
    for frame in c.frames[:3]:
        r = rec.reconstruct({n: c.image(n, frame) for n in c.rig.names}, {n: c.mask(n, frame) for n in c.rig.names})
        seen.append((r.seed.seeded, "seed" in r.timings))
    assert seen == [(False, False), (True, True), (True, True)]


def test_voxel_coloring_carves_every_frame_set_from_scratch(synth_capture):
    """voxel_coloring sweeps all of its start, so a seeded start saved it little (slower on `moving`), and
    its layers carry no verdicts: a ball that vanished left the seeded result 0.07 IoU from scratch's. With
    dynamic on it carves every frame set from scratch, saying so, counting no reset and weighing no cost:
    the same voxels as with dynamic off."""
    cap = synth_capture("rolling", **SCENES["rolling"])
    frames = Capture(cap).frames[:4]
    out, rec = run_stream(cap, frames=frames, method="voxel_coloring", stamps=[0.0, 0.1, 5.0, 1.0])
    off, _ = run_stream(cap, frames=frames, method="voxel_coloring", dynamic=False)
    assert [rep.reason for _, _, rep in out] == ["voxel_coloring: every frame set from scratch (its sweep visits "
                                                 "all of its start: seeding saves it little and drifts)"] * 4
    assert not any(rep.seeded or rep.reset for _, _, rep in out)
    assert rec.stream.resets == rec.stream.seeded_frames == 0 and rec.stream.cost == {True: None, False: None}
    assert all(np.array_equal(a, b) for (a, _, _), (b, _, _) in zip(out, off))


def test_a_frame_set_that_fails_half_way_resets_the_stream(synth_capture, monkeypatch):
    """A frame set that raises after seeding updated the carried buffers (here: the colours fail once)
    leaves nothing half done behind: the next one carves from scratch, says why, and gives what a
    reconstructor that never failed gives; one refused at its inputs keeps the stream seeded."""
    from voxel_carving_ros.carving import gvc

    cap = Capture(synth_capture("fast", **SCENES["fast"]))
    load = [({c: cap.image(c, f) for c in cap.rig.names}, {c: cap.mask(c, f) for c in cap.rig.names})
            for f in cap.frames[:4]]
    params = CarverParams(silhouettes="masks", resolution=40, method="gvc", dynamic=True, seed_reset_share=1.0)
    rec, clean = Reconstructor(cap.rig, params), Reconstructor(cap.rig, dataclasses.replace(params, dynamic=False))
    rec.reconstruct(*load[0])
    colours = gvc.surface_colours

    def broken(*args, **kwargs):
        raise RuntimeError("a bug in the colours")

    monkeypatch.setattr(gvc, "surface_colours", broken)
    with pytest.raises(RuntimeError, match="a bug in the colours"):
        rec.reconstruct(*load[1])
    monkeypatch.setattr(gvc, "surface_colours", colours)
    after = rec.reconstruct(*load[2])
    assert not after.seed.seeded and after.seed.reset and after.seed.reason == "the previous frame set failed"
    assert np.array_equal(after.occupancy, clean.reconstruct(*load[2]).occupancy)
    # one refused before anything was carved (an image of the wrong size) changes nothing in the stream
    bad_images = dict(load[3][0])
    name = cap.rig.names[0]
    bad_images[name] = bad_images[name][:-1]
    with pytest.raises(ValueError, match=name):
        rec.reconstruct(bad_images, load[3][1])
    assert rec.reconstruct(*load[3]).seed.seeded


@pytest.mark.parametrize("dynamic", [False, True])
def test_a_cast_that_fails_leaves_the_recycled_buffers_usable(synth_capture, monkeypatch, dynamic):
    """A cast from scratch takes over the arrays of the buffers the stream let go; one that raises half
    way (here: once, on purpose) must not leave the reconstructor pointing at buffers whose arrays it
    gave away (every later frame set failed with an AttributeError): the next ones carve as a
    reconstructor that never failed does."""
    from voxel_carving_ros.carving.visibility import ItemBuffers

    cap = Capture(synth_capture("fast", **SCENES["fast"]))
    load = [({c: cap.image(c, f) for c in cap.rig.names}, {c: cap.mask(c, f) for c in cap.rig.names})
            for f in cap.frames[:6]]
    params = CarverParams(silhouettes="masks", resolution=40, method="gvc", dynamic=dynamic)
    rec, clean = Reconstructor(cap.rig, params), Reconstructor(cap.rig, dataclasses.replace(params, dynamic=False))
    for n, (images, masks) in enumerate(load[:3]):
        if n == 2 and dynamic:  # carved from scratch after a seeded one: the stream lets its buffers go
            rec.stream.pause = 1
        rec.reconstruct(images, masks)
    assert rec._spare_bufs is not None
    cast = ItemBuffers.cast

    def broken(self, *args):
        raise MemoryError("the cast ran out of memory")

    monkeypatch.setattr(ItemBuffers, "cast", broken)
    rec.stream.pause = 1  # (with dynamic: this one from scratch too)
    with pytest.raises(MemoryError):
        rec.reconstruct(*load[3])
    monkeypatch.setattr(ItemBuffers, "cast", cast)
    for n, (images, masks) in enumerate(load[4:]):
        r, want = rec.reconstruct(images, masks), clean.reconstruct(images, masks).occupancy
        if n == 0 or not dynamic:  # from scratch (with dynamic: the failure reset the stream)
            assert not r.seed.seeded and np.array_equal(r.occupancy, want)
        else:
            assert r.seed.seeded and compare(r.occupancy, want)["iou"] >= 1 - TOLERANCE


def test_a_stream_that_pauses_seeding_and_resumes_matches_scratch(synth_capture, monkeypatch):
    """Seeding paused after every seeded frame set (the cost rule made to fire each time): the frame
    sets the stream carves from scratch are scratch's voxels exactly, and the seeded ones that follow
    them, with what the scratch ones carried, agree with scratch to the tolerance."""
    from voxel_carving_ros import temporal

    monkeypatch.setattr(temporal, "COST_MARGIN", 0.0)
    monkeypatch.setattr(temporal, "PAUSE", 1)
    cap = synth_capture("moving", **SCENES["moving"])
    for method in ("gvc", "space_carving"):
        seeded, _ = run_stream(cap, method=method, dynamic=True, seed_reset_share=1.0)
        scratch, _ = run_stream(cap, method=method, dynamic=False)
        modes = [rep.seeded for _, _, rep in seeded]
        assert modes == [False, True, False, True, False, True, False, True], (method, modes)
        for n, ((occ_s, iou_s, rep), (occ_f, iou_f, _)) in enumerate(zip(seeded, scratch)):
            if not rep.seeded:
                assert np.array_equal(occ_s, occ_f), (method, n, rep.reason)
            else:
                assert abs(iou_s - iou_f) <= TOLERANCE and compare(occ_s, occ_f)["iou"] >= 1 - TOLERANCE, (method, n)


def test_static_parts_are_not_tested_again(synth_capture):
    """What did not move keeps its verdict: with the capsule standing still after it appears, the seeded
    frames test a fraction of the voxels scratch tests, and still agree with scratch."""
    cap = synth_capture("moving", n_cameras=8, frames=12)
    frames = Capture(cap).frames[6:]  # the capsule is there and still from frame 6 on
    seeded, rec = run_stream(cap, frames=frames, method="gvc", resolution=48)
    scratch, rec_f = run_stream(cap, frames=frames, method="gvc", resolution=48, dynamic=False)
    assert [rep.seeded for _, _, rep in seeded] == [False] + [True] * 5
    for (occ_s, iou_s, _), (occ_f, iou_f, _) in zip(seeded, scratch):
        assert abs(iou_s - iou_f) <= TOLERANCE and compare(occ_s, occ_f)["iou"] >= 1 - TOLERANCE


def test_shadows_keep_the_stream_with_scratch(synth_capture, monkeypatch):
    """The ball rolling in the bowl hides, frame after frame, bowl voxels it exposed before: without
    re-adding what the result hides again (Shadows), carried carves ratchet away from scratch (the
    control); with it the gap closes to well within the tolerance."""
    from voxel_carving_ros import temporal

    cap = synth_capture("rolling", n_cameras=8, frames=8, layout="oblique", size=(320, 240))
    scratch, _ = run_stream(cap, method="gvc", resolution=64, dynamic=False)
    worst = {}
    for rounds in (0, temporal.SHADOW_ROUNDS):
        monkeypatch.setattr(temporal, "SHADOW_ROUNDS", rounds)
        seeded, _ = run_stream(cap, method="gvc", resolution=64)
        worst[rounds] = max(abs(a[1] - b[1]) for a, b in zip(seeded, scratch))
    assert worst[0] > 0.004, worst                      # the ratchet is there to close
    assert worst[temporal.SHADOW_ROUNDS] <= 0.5 * worst[0] and worst[temporal.SHADOW_ROUNDS] <= TOLERANCE, worst


@pytest.mark.parametrize("scene", ["moving", "wave"])
def test_kept_colours_are_the_colours_scratch_takes(synth_capture, scene):
    """Colours carried over where no view changed, taken again where one did: voxel for voxel on the
    surface both results share, what scratch takes, to the image noise."""
    from voxel_carving_ros.grid import surface_indices

    cap_dir = synth_capture(scene, n_cameras=8, frames=8)
    cap = Capture(cap_dir)
    rec_s = Reconstructor(cap.rig, CarverParams(silhouettes="masks", resolution=40, method="gvc"))
    rec_f = Reconstructor(cap.rig, CarverParams(silhouettes="masks", resolution=40, method="gvc", dynamic=False))
    for frame in cap.frames:
        images = {c: cap.image(c, frame) for c in cap.rig.names}
        masks = {c: cap.mask(c, frame) for c in cap.rig.names}
        a, b = rec_s.reconstruct(images, masks), rec_f.reconstruct(images, masks)
        where = {tuple(x): n for n, x in enumerate(surface_indices(a.occupancy))}
        pairs = [(where[tuple(x)], n) for n, x in enumerate(surface_indices(b.occupancy)) if tuple(x) in where]
        assert len(pairs) > 100
        diff = np.array([np.abs(a.surface_rgb[i].astype(int) - b.surface_rgb[j].astype(int)).max() for i, j in pairs])
        assert np.median(diff) <= 1 and np.percentile(diff, 95) <= 8, (scene, frame, np.percentile(diff, [50, 95]))


def test_seeding_pauses_where_it_costs_more(monkeypatch):
    """The cost rule, on its own: one frame set from scratch to weigh against, then a pause of PAUSE frame
    sets whenever the seeded time's average passes COST_MARGIN times the scratch one's; not a reset."""
    from voxel_carving_ros import temporal

    monkeypatch.setattr(temporal, "COST_MARGIN", 1.1)
    monkeypatch.setattr(temporal, "PAUSE", 3)
    st = temporal.StreamState()
    st.previous = np.zeros((2, 2, 2), np.uint8)  # a stream under way

    def frame(seconds):
        why, reset = st.begin(True, None, 1.0)
        st.timed(not why, seconds[not why])
        return "seeded" if not why else ("probe" if "once" in why else "paused"), reset

    slow = {True: 0.05, False: 0.04}  # seeding costs 1.25x
    kinds = [frame(slow) for _ in range(7)]
    assert kinds == [("seeded", False), ("probe", False), ("seeded", False), ("paused", False), ("paused", False),
                     ("paused", False), ("seeded", False)], kinds
    fast = {True: 0.02, False: 0.04}
    st.cost = {True: None, False: None}
    st.pause = 0
    assert [frame(fast)[0] for _ in range(6)] == ["seeded", "probe"] + ["seeded"] * 4
    # where seeding pays, scratch's cost is weighed again every REPROBE seeded frame sets: one slow probe
    # does not keep a stream seeding for good
    monkeypatch.setattr(temporal, "REPROBE", 4)
    st.cost = {True: None, False: None}
    st.pause = st.seeded_run = 0
    st.reprobe = 4
    assert [frame(fast)[0] for _ in range(12)] == ["seeded", "probe"] + (["seeded"] * 4 + ["probe"]) * 2
    st.cost = {True: None, False: None}
    st.pause = st.seeded_run = 0
    st.reprobe = 4
    # the probe came out slow (0.03 against 0.02 seeded: seeding pays); the next probe measures scratch at
    # 0.015, and the stream pauses seeding
    costs = iter([0.02, 0.03] + [0.02] * 4 + [0.015] + [0.02] * 2)
    kinds = []
    for _ in range(9):
        why, _ = st.begin(True, None, 1.0)
        st.timed(not why, next(costs))
        kinds.append("seeded" if not why else ("probe" if "once" in why else "paused"))
    assert kinds == ["seeded", "probe"] + ["seeded"] * 4 + ["probe", "seeded", "paused"], kinds
    # the runs between probes double from REPROBE_FIRST to REPROBE: a slow first probe is outweighed
    # soon, and a stream that seeding speeds up is then rarely carved from scratch
    monkeypatch.setattr(temporal, "REPROBE_FIRST", 2)
    monkeypatch.setattr(temporal, "REPROBE", 8)
    st.reset("~/reset")
    st.previous, st.cost = np.zeros((2, 2, 2), np.uint8), {True: None, False: None}
    kinds = [frame(fast)[0] for _ in range(30)]
    runs = [len(r) for r in "".join("s" if k == "seeded" else "|" for k in kinds[2:]).split("|")]
    assert kinds[:2] == ["seeded", "probe"] and runs[:4] == [2, 4, 8, 8], kinds
    st.reset("~/reset")
    assert st.pause == 0 and st.seeded_run == 0 and not st.probe and st.reprobe == 2
    # a new stream's first seeded frame set pays for first use (its scratch arrays): 10x the next ones
    # here. The second seeded cost replaces it: without that, the average (0.146 after one more) stays
    # above scratch's 0.04 and the stream pauses a seeding that pays (paused at the fourth)
    st = temporal.StreamState()
    st.previous = np.zeros((2, 2, 2), np.uint8)
    costs = iter([0.2, 0.04] + [0.02] * 4)
    kinds = []
    for _ in range(6):
        why, _ = st.begin(True, None, 1.0)
        st.timed(not why, next(costs))
        kinds.append("seeded" if not why else ("probe" if "once" in why else "paused"))
    assert kinds == ["seeded", "probe", "seeded", "seeded", "probe", "seeded"], kinds  # (REPROBE_FIRST 2)
    assert st.cost[True] == pytest.approx(0.02)


def test_update_gives_the_buffers_a_cast_gives():
    """ItemBuffers.update from the previous frame set's buffers: the owners and entry depths of a cast of
    the new occupancy under the new gate, for voxels added, removed and gate pixels that come and go."""
    from voxel_carving_ros.carving.visibility import ItemBuffers
    from voxel_carving_ros.grid import VoxelGrid, surface_indices
    from voxel_carving_ros.synth import rig_for

    rig = rig_for(((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 4, 80, 60)
    P = rig.projections()
    sizes = np.array([(c.width, c.height) for c in rig.cameras])
    grid = VoxelGrid.auto((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0), resolution=24)
    rng = np.random.default_rng(3)
    i, j, k = np.indices(grid.shape)
    before = (((i - 12) ** 2 + (j - 12) ** 2 + (k - 10) ** 2) < 36).astype(np.uint8)
    now = before.copy()
    now[(rng.random(grid.shape) < 0.3) & (before == 1)] = 0              # removed, inside and on the surface
    now[9:13, 3:7, 4:8] = 1                                               # a body that came
    gate_before = (rng.random((4, 60, 80)) < 0.97).astype(np.uint8)
    gate = gate_before.copy()
    gate[:, 10:20, 10:30] ^= 1                                            # gate pixels that come and go
    bufs = ItemBuffers(P, sizes, gate_before, grid.origin, grid.voxel_size)
    bufs.cast(before, surface_indices(before))
    gained, lost = np.zeros(grid.size, np.uint8), np.zeros(grid.size, np.uint8)
    owner_before, tent_before = bufs.owner.copy(), bufs.tent.copy()
    box = np.tile(np.array([0, 0, 80, 60], np.int64), (4, 1))
    bounded = ItemBuffers(P, sizes, gate_before, grid.origin, grid.voxel_size)  # the same, rays from a box
    bounded.cast(before, surface_indices(before))
    nearer = np.zeros(gate.shape, np.uint8), np.zeros((4, 60, 2), np.int64)
    nearer[1][:, :, 0] = 80
    bufs.update(now, gate, box, seeding.added_indices(now, before), gained, lost, nearer=nearer)
    ijk = np.argwhere(now)
    corners = (grid.origin + ijk.min(0) * grid.voxel_size, grid.origin + (ijk.max(0) + 1) * grid.voxel_size)
    bounded.update(now, gate, box, seeding.added_indices(now, before), gained.copy() * 0, lost.copy() * 0,
                   bounds=corners)
    cast = ItemBuffers(P, sizes, gate, grid.origin, grid.voxel_size)
    cast.cast(now, surface_indices(now))
    assert np.array_equal(bufs.owner, cast.owner) and np.array_equal(bounded.owner, cast.owner)
    seen = cast.owner >= 0
    assert np.array_equal(cast.owners(), np.unique(cast.owner[seen]))
    assert np.allclose(bufs.tent[seen], cast.tent[seen], rtol=1e-5)
    # and against a plain check that shares no code with the kernels: camera 0's rays sampled every
    # voxel/40 in numpy, the first occupied voxel met (a ray grazing an edge may differ: a few pixels)
    K, R, t = rig.cameras[0].K, rig.cameras[0].R, rig.cameras[0].t
    centre = -R.T @ t
    rows, cols = np.nonzero(gate[0, :60, :80])
    rays = (R.T @ np.linalg.inv(K) @ np.stack([cols, rows, np.ones_like(cols)]).astype(float)).T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    steps = np.arange(0.0, 4.0, grid.voxel_size / 40)
    plain = np.full(len(rows), -1)
    for n, d in enumerate(rays):
        ijk = np.floor((centre + steps[:, None] * d - grid.origin) / grid.voxel_size).astype(int)
        inside = np.all((ijk >= 0) & (ijk < np.array(grid.shape)), axis=1)
        ijk = ijk[inside]
        hit = np.nonzero(now[ijk[:, 0], ijk[:, 1], ijk[:, 2]])[0]
        if len(hit):
            plain[n] = np.ravel_multi_index(tuple(ijk[hit[0]]), grid.shape)
    assert (plain >= 0).sum() > 150
    assert np.sum(bufs.owner[0, rows, cols] != plain) <= 3            # the updated buffers: this frame's rays
    assert np.sum(owner_before[0, rows, cols] != plain) > 15          # the control: the old ones are not
    moved = owner_before != cast.owner
    assert moved.sum() > 100
    assert np.array_equal(np.flatnonzero(gained), np.unique(cast.owner[moved & seen]))
    assert np.array_equal(np.flatnonzero(lost), np.unique(owner_before[moved & (owner_before >= 0)]))
    # where a ray now stops nearer (a new owner where none was, or a smaller entry), and the row spans
    stops = (bufs.owner >= 0) & ((owner_before < 0) | (bufs.tent < tent_before))
    assert stops.sum() > 50 and np.array_equal(nearer[0].astype(bool), stops)
    for c, row in zip(*np.nonzero(stops.any(axis=2))):
        cols = np.flatnonzero(stops[c, row])
        assert tuple(nearer[1][c, row]) == (cols[0], cols[-1] + 1)
    assert np.all(nearer[1][~stops.any(axis=2)] == (80, 0))


def test_unseen_is_whether_the_voxel_would_own_its_centre_pixel_in_no_view():
    """ItemBuffers.unseen (the shadows' join of voxels no view would see) against doing it: occupy the voxel
    alone, cast again, and look whether it owns the pixel of its centre in some camera (the views a test
    reads). Empty voxels inside, in front of, behind and beside a hollow ball, under a random gate."""
    from voxel_carving_ros.carving.projection import pixel_of
    from voxel_carving_ros.carving.visibility import ItemBuffers
    from voxel_carving_ros.grid import VoxelGrid, surface_indices
    from voxel_carving_ros.synth import rig_for

    rig = rig_for(((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 4, 80, 60)
    P = rig.projections()
    sizes = np.array([(c.width, c.height) for c in rig.cameras])
    grid = VoxelGrid.auto((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0), resolution=16)
    i, j, k = np.indices(grid.shape)
    r2 = (i - 8) ** 2 + (j - 8) ** 2 + (k - 7) ** 2
    ball = ((r2 < 20) & (r2 >= 6)).astype(np.uint8)  # a hollow ball: what is inside no view sees
    gate = (np.random.default_rng(5).random((4, 60, 80)) < 0.9).astype(np.uint8)
    bufs = ItemBuffers(P, sizes, gate, grid.origin, grid.voxel_size)
    bufs.cast(ball, surface_indices(ball))
    empty = np.flatnonzero(ball.reshape(-1) == 0)
    got = bufs.unseen(empty, grid.shape)
    want = np.zeros(len(empty), bool)
    for n, v in enumerate(empty):
        occ = ball.copy()
        occ.reshape(-1)[v] = 1
        one = ItemBuffers(P, sizes, gate, grid.origin, grid.voxel_size)
        one.cast(occ, surface_indices(occ))
        x, y, z = grid.origin + (np.array(np.unravel_index(v, grid.shape)) + 0.5) * grid.voxel_size
        want[n] = not any(inside and one.owner[c, row, col] == v
                          for c in range(4) for col, row, inside in [pixel_of(P, sizes, c, x, y, z)])
    assert 20 < want.sum() < len(want) - 20  # both kinds present
    assert np.array_equal(got, want), np.flatnonzero(got != want)


def test_grid_scans_against_numpy():
    rng = np.random.default_rng(5)
    now = (rng.random((13, 9, 11)) < 0.5).astype(np.uint8)
    before = (rng.random(now.shape) < 0.5).astype(np.uint8)
    from voxel_carving_ros.grid import surface_voxels

    want = np.argwhere(now.astype(bool) & ~before.astype(bool) & surface_voxels(now))
    assert np.array_equal(seeding.added_indices(now, before), want)
    from voxel_carving_ros.carving.gvc import _drop_left

    for n in (1003, 64, 5):  # the kept colours of voxels that left the shape are dropped
        valid, occ = (rng.random(n) < 0.3).astype(np.uint8), (rng.random(n) < 0.5).astype(np.uint8)
        want = valid & occ
        _drop_left(valid, occ)
        assert np.array_equal(valid, want)
    for n, share in ((1003, 0.05), (64 * 256 * 3 + 77, 0.001), (64 * 256 * 2, 0.5), (63, 0.2), (0, 0)):
        flags = (rng.random(n) < share).astype(np.uint8) * rng.integers(1, 256, n).astype(np.uint8)
        assert np.array_equal(seeding.marked_ids(flags), np.flatnonzero(flags)), n  # chunks, a tail, lines only
        if n > 200:  # read only within a span that holds every flag (its start not on a cache line)
            lo, hi = 130, n - 70
            flags[:lo] = flags[hi:] = 0
            assert np.array_equal(seeding.marked_ids(flags, (lo, hi)), np.flatnonzero(flags)), n
    rows = np.zeros(now.shape[:2], np.uint8)  # the x-slabs holding the hull: 2 and 4
    rows[2, 1] = rows[4, 0] = 1
    slab = now.shape[1] * now.shape[2]
    assert seeding.hull_span(now.shape, rows) == (2 * slab, 5 * slab)
    assert seeding.hull_span(now.shape, np.zeros_like(rows)) == (0, 0)
    hull, grown = now, rng.integers(0, 3, now.shape).astype(np.uint8)
    cand = np.zeros(seeding.block_shape(now.shape), np.uint8)
    counts = np.zeros((now.shape[0], 2), np.int64)
    hull_before = (rng.random(now.shape) < 0.5).astype(np.uint8)
    seeding.seed_blocks(hull, hull_before, before, grown, seeding.BLOCK, cand, counts)
    assert np.array_equal(counts[:, 0], ((hull == 1) & (grown == 0)).sum(axis=(1, 2)))
    assert np.array_equal(counts[:, 1], ((hull == 1) & (hull_before == 0)).sum(axis=(1, 2)))
    want = np.zeros_like(cand)
    for i, j, k in np.argwhere((hull == 1) & (grown >= 2) & (before == 0)):
        want[i // 4, j // 4, k // 4] = 1
    assert np.array_equal(cand, want)
    blocks = (rng.random(cand.shape) < 0.5).astype(np.uint8)
    start = np.empty_like(hull)
    ratios = rng.choice(np.array([0.0, 0.5, 1.1, 1.2, 3.0], np.float32), hull.size)
    seeding.start_kernel(hull, before, grown, blocks, seeding.BLOCK, ratios, 1.25, start)
    bx = blocks.repeat(4, 0).repeat(4, 1).repeat(4, 2)[:13, :9, :11]
    doubt = ((ratios > 0) & (ratios <= 1.25)).reshape(hull.shape)
    assert np.array_equal(start, hull & (before | ((grown >= 2) & bx) | doubt))


def test_without_silhouettes_changes_are_found(synth_capture):
    """silhouettes none: the photo hull of the whole volume; what changed between frames stands in for
    the silhouettes when asking what the seed leaves unexplained."""
    cap = synth_capture("fast", n_cameras=8, frames=3)
    seeded, _ = run_stream(cap, method="gvc", silhouettes="none", resolution=32, seed_reset_share=1.0)
    scratch, _ = run_stream(cap, method="gvc", silhouettes="none", resolution=32, dynamic=False)
    for (occ_s, iou_s, rep), (occ_f, iou_f, _) in zip(seeded[1:], scratch[1:]):
        assert rep.seeded
        assert abs(iou_s - iou_f) <= TOLERANCE, (iou_s, iou_f)


def test_difference_sigma_is_the_frame_to_frame_noise():
    """The noise two frames differ by: textured images (a spatial estimate would call the texture noise)
    with sigma 3 between the frames, a third of the pixels moved: about 3 sqrt(2), and the plain median
    of the same samples; from the pixels both gates hold, in each camera's box."""
    rng = np.random.default_rng(4)
    before = rng.integers(0, 256, (2, 120, 160, 3)).astype(np.uint8)  # texture: neighbours unrelated
    now = np.clip(np.rint(before + rng.normal(0, 3.0, before.shape)), 0, 255).astype(np.uint8)
    moved = rng.random(before.shape[:3]) < 1 / 3
    now[moved] = rng.integers(0, 256, (int(moved.sum()), 3))
    gate = np.ones((2, 120, 160), np.uint8)
    gate_before = gate.copy()
    gate_before[1, :60] = 0  # half of camera 1 was not in its gate before
    box = np.array([[0, 0, 160, 120], [0, 0, 160, 120]], np.int64)
    got = seeding.difference_sigma(now, gate, before, gate_before, box, step=1)
    both = (gate & gate_before).astype(bool)
    d = np.abs(now.astype(int) - before.astype(int))[both]
    assert got == pytest.approx(1.4826 * np.median(d), abs=0.6)  # (the plain median of integers, uninterpolated)
    assert got == pytest.approx(3.0 * np.sqrt(2), rel=0.2)
    assert seeding.difference_sigma(now, gate, before, gate_before, box) == pytest.approx(got, rel=0.1)  # sampled
    assert seeding.difference_sigma(now, gate, before, gate_before, np.zeros((2, 4), np.int64)) is None


def test_a_colour_that_changes_inside_an_unchanged_silhouette_is_carved_again(tmp_path, monkeypatch):
    """The ball in the bowl changes colour in place (blue to teal; its silhouettes do not change): the
    seeded frame set finds the change and gives scratch's photo hull and colours. The change threshold
    from the object's spatial noise (texture: 12 against a true 2 here) missed it: 40 stale colours and
    IoU 0.996 against scratch."""
    from voxel_carving_ros import synth
    from voxel_carving_ros.grid import surface_voxels

    def recoloured(f, n):
        rows = synth._bowl(f, n).copy()
        if f >= 1:
            rows[2, 2:5] = (0.3, 0.5, 0.6)  # the ball's colour, from frame 1 on
        return rows

    monkeypatch.setitem(synth.SCENES, "recolour", synth.Scene("recolour", synth.SCENES["bowl"].volume, 2,
                                                              recoloured, "the bowl, its ball recoloured"))
    cap = Capture(synth.synthesize("recolour", tmp_path / "cap", n_cameras=8, frames=2, size=(160, 120),
                                   layout="oblique", resolution=40))
    load = [({c: cap.image(c, f) for c in cap.rig.names}, {c: cap.mask(c, f) for c in cap.rig.names})
            for f in cap.frames]
    params = dict(silhouettes="masks", resolution=40, method="gvc")
    seeded = Reconstructor(cap.rig, CarverParams(**params, dynamic=True))
    seeded.reconstruct(*load[0])
    a = seeded.reconstruct(*load[1])
    b = Reconstructor(cap.rig, CarverParams(**params, dynamic=False)).reconstruct(*load[1])
    assert a.seed.seeded
    assert compare(a.occupancy, b.occupancy)["iou"] >= 0.999
    both = surface_voxels(a.occupancy) & surface_voxels(b.occupancy)
    ca, cb = a.dense_colours(), b.dense_colours()
    stale = (np.abs(ca[both].astype(int) - cb[both].astype(int)).max(axis=1) > 20).sum()
    assert both.sum() > 1000 and stale <= 5, (int(both.sum()), int(stale))


def test_a_camera_facing_away_does_not_make_every_pixel_near_a_change():
    """footprint_reach: how far around a changed pixel voxels read it. A camera with the whole volume
    behind it sees none of it and reaches nothing; it made the reach the whole image (every seeded
    frame set then re-tested everything). A camera inside the volume still does."""
    from types import SimpleNamespace

    from voxel_carving_ros.camera import look_at
    from voxel_carving_ros.grid import VoxelGrid
    from voxel_carving_ros.temporal import footprint_reach

    grid = VoxelGrid((-0.5, -0.5, 0.0), 1 / 32, (32, 32, 32))
    front = look_at("front", (2.5, 0.0, 0.5), (0, 0, 0.5), (0, 0, 1), 320, 240, 50)
    away = look_at("away", (2.5, 0.0, 0.5), (5, 0, 0.5), (0, 0, 1), 320, 240, 50)
    inside = look_at("inside", (0.0, 0.0, 0.5), (1, 0, 0.5), (0, 0, 1), 320, 240, 50)

    def reach(cams):
        P = np.array([c.P for c in cams])
        fx = np.array([c.K[0, 0] for c in cams])
        return footprint_reach(SimpleNamespace(P=P, fx=fx, gate=np.zeros((len(cams), 240, 320), np.uint8)), grid, 1)

    assert reach([front]) < 10
    assert reach([front, away]) == reach([front])
    assert reach([front, inside]) == 240 + 320


def test_a_slow_exposure_drift_is_carved_as_scratch_carves_it():
    """One camera's exposure drifts 1 % a frame set for 12 frame sets (auto-exposure), never past the change
    threshold between two frame sets: a static scene, every frame within 0.01 IoU of scratch against the
    truth. Compared with the previous frame set's colours, no pixel ever changed and the verdicts made on
    the first colours stood (up to 0.014 behind scratch); each pixel is compared with its colour when it
    last changed, so the drift is found once it adds up."""
    from voxel_carving_ros import synth

    prims = np.stack([synth.prim(synth.BOX, (0.3, 0.45, 0.85), (0.15, -0.1, 0.12), (0.1, 0.1, 0.12), r=0.01),
                      synth.prim(synth.SPHERE, (0.85, 0.3, 0.3), (-0.15, 0.1, 0.4), r=0.13),
                      synth.prim(synth.CAPSULE, (0.35, 0.8, 0.4), (0.0, -0.25, 0.5), (0.1, -0.15, 0.8), r=0.05)])
    rig = synth.rig_for(((-0.5, -0.5, 0.0), (0.5, 0.5, 1.0)), 8, 320, 240)
    rng = np.random.default_rng(0)
    views = [synth.render(prims, cam) for cam in rig.cameras]
    params = dict(silhouettes="masks", resolution=48, method="gvc")
    seeded = Reconstructor(rig, CarverParams(**params, dynamic=True))
    scratch = Reconstructor(rig, CarverParams(**params, dynamic=False))
    truth = synth.occupancy(prims, seeded.grid)
    worst, seeded_frames = 0.0, 0
    for f in range(24):
        images = {}
        for c, (cam, (rgb, _)) in enumerate(zip(rig.cameras, views)):
            img = synth.to_uint8(rgb, 2.0, rng)
            if c == 0:  # the drift: 1 % brighter a frame set, 12 % in all
                img = np.clip(np.rint(img * (1.0 + 0.01 * min(f, 12))), 0, 255).astype(np.uint8)
            images[cam.name] = img
        masks = {cam.name: mask for cam, (_, mask) in zip(rig.cameras, views)}
        a, b = seeded.reconstruct(images, masks), scratch.reconstruct(images, masks)
        seeded_frames += a.seed.seeded
        worst = max(worst, abs(compare(a.occupancy, truth)["iou"] - compare(b.occupancy, truth)["iou"]))
    assert seeded_frames == 23 and worst <= TOLERANCE, (seeded_frames, worst)


def test_changed_pixels_against_plain_numpy():
    rng = np.random.default_rng(1)
    before = rng.integers(0, 256, (3, 20, 30, 3), dtype=np.uint8)
    now = np.clip(before.astype(int) + rng.integers(-5, 6, before.shape), 0, 255).astype(np.uint8)  # noise
    now[1, 5:9, 10:20, 2] = np.where(before[1, 5:9, 10:20, 2] > 127, 0, 255)  # one channel of a patch moves
    gate = np.ones((3, 20, 30), np.uint8)
    gate_before = gate.copy()
    gate_before[2, 0, 0] = 0                                                    # a gate pixel appears
    got = seeding.changed_pixels(now, gate, before, gate_before, 20.0)
    want = (np.abs(now.astype(int) - before.astype(int)).max(axis=3) > 20) | (gate != gate_before)
    assert np.array_equal(got.astype(bool), want) and want[1].sum() == 40 and want[2, 0, 0]
    box = np.array([[0, 0, 30, 20], [12, 6, 5, 2], [0, 0, 1, 1]], np.int64)  # x, y, w, h: only there
    inside = np.zeros_like(want)
    inside[0] = want[0]
    inside[1, 6:8, 12:17] = want[1, 6:8, 12:17]
    inside[2, 0, 0] = want[2, 0, 0]
    bounds = np.ones((3, 4), np.int64)
    assert np.array_equal(seeding.changed_pixels(now, gate, before, gate_before, 20.0, box, bounds).astype(bool),
                          inside)
    for c in range(3):  # the bounding box of each camera's changed pixels
        rows, cols = np.nonzero(inside[c])
        want_box = (cols.min(), rows.min(), cols.max() + 1 - cols.min(), rows.max() + 1 - rows.min()) if len(rows) \
            else (0, 0, 0, 0)
        assert tuple(bounds[c]) == want_box, (c, bounds[c], want_box)
    # follow: `before` is a reference that takes the colours of the pixels that changed, and only theirs
    reference = before.copy()
    got = seeding.changed_pixels(now, gate, reference, gate_before, 20.0, follow=True)
    assert np.array_equal(got.astype(bool), want)
    assert np.array_equal(reference[want], now[want]) and np.array_equal(reference[~want], before[~want])


# --- the pieces, against plain code ---------------------------------------------------------------------
def test_dilate_is_the_cube_dilation():
    rng = np.random.default_rng(0)
    occ = (rng.random((23, 17, 29)) < 0.01).astype(np.uint8)
    for r in (0, 1, 3):
        want = np.zeros_like(occ)
        for i, j, k in np.argwhere(occ):
            want[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1, max(k - r, 0):k + r + 1] = 1
        assert np.array_equal(seeding.dilate(occ, r), want), r
    assert not seeding.dilate(np.zeros((4, 4, 4), np.uint8), 2).any()


def test_detections_grow_along_the_hull():
    hull = np.zeros((16, 16, 16), np.uint8)
    hull[2:6, 2:6, 2:6] = 1      # a body, partly in the start
    hull[2:4, 10:14, 2:4] = 1    # another one, not touched by any detection
    hull[6:9, 4, 4] = 1          # a bridge from the first body into the next block row
    start = np.zeros_like(hull)
    start[2:4, 2:4, 2:4] = 1
    blocks = np.zeros(seeding.block_shape(hull.shape), np.uint8)
    blocks[1, 1, 1] = 1          # voxels 4..7: the far corner of the first body
    added = seeding.add_detections(start, hull, blocks, seeding.BLOCK, True, seeding.NO_VOXELS)
    want = hull.copy()
    want[2:4, 10:14, 2:4] = 0
    assert np.array_equal(start, want) and added == int(want.sum()) - 8
    start = np.zeros_like(hull)
    seeding.add_detections(start, hull, blocks, seeding.BLOCK, False, seeding.NO_VOXELS)  # no growth: the block only
    assert np.array_equal(start[4:8, 4:8, 4:8], hull[4:8, 4:8, 4:8]) and start.sum() == hull[4:8, 4:8, 4:8].sum()


# --- the CLI and the node ---------------------------------------------------------------------------------
def test_reconstruct_cli_dynamic(synth_capture, tmp_path):
    from voxel_carving_ros.cli import main

    cap = synth_capture("moving", **SCENES["moving"])
    for flag, seeded in (([], True), (["--no-dynamic"], False)):
        out = tmp_path / ("dyn" if seeded else "scratch")
        assert main(["reconstruct", str(cap), "--out", str(out), "--method", "gvc", "--resolution", "32",
                     "--frames", "0:3", *flag]) == 0
        frames = json.loads((out / "metrics.json").read_text())["frames"]
        assert [f["seed"]["seeded"] for f in frames] == [False, seeded, seeded]
    for frame in ("000001", "000002"):
        a, b = (np.load(tmp_path / d / f"{frame}.npz")["occupancy"] for d in ("dyn", "scratch"))
        assert compare(a, b)["iou"] >= 1 - TOLERANCE


def test_where_frames_break_names_the_names_that_break_the_run():
    from voxel_carving_ros.cli import where_frames_break

    assert where_frames_break(["000007", "000008", "000009"]) == where_frames_break(["3"]) == ""
    assert where_frames_break(["000001", "000002", "000004"]) == "frame names do not count up by one (000002 -> 000004)"
    assert where_frames_break(["0", "2", "4", "6", "7", "9"]) == \
        "frame names do not count up by one (0 -> 2, 2 -> 4, 4 -> 6 and 1 more)"
    assert where_frames_break(["000001", "left", "right"]) == "frame names are not numbers ('left', 'right')"


def test_reconstruct_restarts_the_stream_where_frames_skip_a_name(synth_capture, tmp_path, capsys):
    """Frame 000003 missing: reconstruct starts a new stream at 000004 (carved from scratch, then seeded
    again), and says so in one line naming the gap, and in 000004's reason; given dynamic (a flag, --set
    or a params file), it seeds 000004 from 000002 as asked, with a note naming the gap."""
    import shutil

    from voxel_carving_ros.cli import main

    cap = tmp_path / "cap"
    shutil.copytree(synth_capture("moving", **SCENES["moving"]), cap)
    for f in cap.rglob("000003*"):
        f.unlink()
    gap = "frame names do not count up by one (000002 -> 000004)"
    params = tmp_path / "params.yaml"
    params.write_text("voxel_carver:\n  ros__parameters:\n    dynamic: true\n")

    def run(*extra) -> tuple[list, list]:
        out = tmp_path / f"out{len(list(tmp_path.glob('out*')))}"
        assert main(["reconstruct", str(cap), "--out", str(out), "--method", "gvc", "--resolution", "32",
                     "--frames", "1:5", *extra]) == 0
        return (capsys.readouterr().err.splitlines(),
                [(f["frame"], f["seed"]["seeded"], f["seed"]["reason"])
                 for f in json.loads((out / "metrics.json").read_text())["frames"]])

    err, frames = run()
    assert [line for line in err if gap in line] == [
        f"{gap}: a new stream at each break (its first frame carved from scratch); --dynamic to carve them as one "
        f"stream"]
    assert frames == [("000001", False, "first frame set"), ("000002", True, ""),
                      ("000004", False, "frame 000004 does not follow 000002"), ("000005", True, "")]
    for given in (["--dynamic"], ["--set", "dynamic=true"], ["--params", str(params)]):
        err, frames = run(*given)
        assert [line for line in err if gap in line] == [
            f"note: {gap}: each frame seeded from the one before it all the same (dynamic given)"], given
        assert [(f, seeded) for f, seeded, _ in frames] == [("000001", False), ("000002", True), ("000004", True),
                                                            ("000005", True)], given
    err, frames = run("--no-dynamic")
    assert not [line for line in err if gap in line] and {reason for *_, reason in frames} == {"dynamic off"}


def test_reconstruct_keep_going_skips_an_unreadable_frame_and_keeps_the_rest(synth_capture, tmp_path, capsys):
    """One camera's image of frame 000002 is corrupt: without --keep-going the run stops at it in one line
    naming the file, the frame and the flag, and writes nothing; with it the other frames are written,
    each the occupancy a run without that frame gives (the stream starts again after the gap), the
    skipped frame is named on stderr and in metrics.json, the exit status is 1, and eval says what it
    cannot score."""
    import shutil

    from voxel_carving_ros.capture import Capture, load_truth
    from voxel_carving_ros.cli import main

    cap = tmp_path / "cap"
    shutil.copytree(synth_capture("moving", **SCENES["moving"]), cap)
    bad = sorted((cap / "images").glob("*/000002.png"))[1]
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)  # a PNG signature and nothing readable after it
    args = ["reconstruct", str(cap), "--method", "gvc", "--resolution", "32", "--frames", "0:5"]
    out = tmp_path / "out"
    assert main(args + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"voxel-carving reconstruct: error: frame 000002: {bad}: unreadable image") and \
        err.endswith("; nothing written (--keep-going skips such frames and keeps the rest)"), err
    assert not out.exists()
    assert main(args + ["--out", str(out), "--keep-going"]) == 1
    err = capsys.readouterr().err
    assert f"error: frame 000002: {bad}: unreadable" in err and "1 of 5 frame(s) skipped" in err, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert [f["frame"] for f in metrics["frames"]] == ["000000", "000001", "000003", "000004"]
    assert [s["frame"] for s in metrics["skipped"]] == ["000002"] and str(bad) in metrics["skipped"][0]["error"]
    assert [f["seed"]["seeded"] for f in metrics["frames"]] == [False, True, False, True]
    # the control: the same frames as two streams of their own, the good capture without frame 000002
    for f in (cap / "images").glob("*/000002.png"):
        f.unlink()
    for f in cap.rglob("masks/*/000002.png"):
        f.unlink()
    ref = tmp_path / "ref"
    assert main(["reconstruct", str(cap), "--method", "gvc", "--resolution", "32", "--out", str(ref)]) == 0
    for frame in ("000000", "000001", "000003", "000004"):
        assert np.array_equal(load_truth(out / f"{frame}.npz")[0], load_truth(ref / f"{frame}.npz")[0]), frame
    assert Capture(cap).frames[:4] == ["000000", "000001", "000003", "000004"]
    capsys.readouterr()
    assert main(["eval", str(out), "--truth", str(cap)]) == 0
    assert "reconstruct skipped 1 frame(s) for unusable input (000002): not scored" in capsys.readouterr().err


def test_process_bundled_bag_matches_reconstruct_from_scratch(tmp_path):
    """The demo bag, processed by the node with seeding, against reconstruct --no-dynamic on the frames
    exported from the same bag (the same JPEG pixels)."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from voxel_carving_ros.bag import read_bag
    from voxel_carving_ros.cli import find_sample_bag
    from voxel_carving_ros.pipeline import grid_for
    from voxel_carving_ros.ros.bagtools import bag_to_capture, process_bag
    from voxel_carving_ros.ros.convert import read_pointcloud2

    bag = find_sample_bag()
    p = CarverParams(method="gvc", resolution=48, output_voxels="all", silhouettes="background")
    st = process_bag(bag, tmp_path / "out.mcap", p, report=lambda line: None)
    assert st["clouds"] == 12 and st["seeding"]["seeded_frames"] >= 9, st["seeding"]
    bag_to_capture(bag, tmp_path / "cap", report=lambda line: None)
    cap = Capture(tmp_path / "cap")
    rec = Reconstructor(cap.rig, dataclasses.replace(p, dynamic=False),
                        {n: cap.background(n) for n in cap.rig.names})
    grid = grid_for(cap.rig, p)
    clouds = [deserialize_message(m.data, PointCloud2) for m in read_bag(tmp_path / "out.mcap",
                                                                         topics=["/voxel_carver/occupancy"])]
    for cloud, frame in zip(clouds, cap.frames):
        seeded = grid.occupancy_of(read_pointcloud2(cloud)[0])
        scratch = rec.reconstruct({c: cap.image(c, frame) for c in cap.rig.names}).occupancy
        assert compare(seeded, scratch)["iou"] >= 1 - TOLERANCE, frame


def test_offline_commands_weigh_seeding_by_work_not_by_time(synth_capture, tmp_path, monkeypatch):
    """The live node pauses seeding while it takes longer than carving from scratch, which the machine's
    speed decides (two `process` runs of one bag seeded 7 and 8 frame sets, IoU 0.988 apart). reconstruct
    and process weigh the carving's work instead (voxels tested, and re-casts): with the clock made
    erratic, run after run seeds the same frame sets and gives the same voxels and clouds."""
    import random
    import types

    pytest.importorskip("rclpy")
    from voxel_carving_ros import pipeline, temporal
    from voxel_carving_ros.bag import read_bag
    from voxel_carving_ros.capture import load_truth
    from voxel_carving_ros.cli import find_sample_bag, main
    from voxel_carving_ros.ros.bagtools import process_bag
    from voxel_carving_ros.ros.convert import read_pointcloud2
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    monkeypatch.setattr(temporal, "COST_MARGIN", 1.1)  # the product's rule (the fixture turns it off)
    cap = synth_capture("moving", **SCENES["moving"])
    runs = []
    for n in range(2):
        rng, now = random.Random(n), [0.0]

        def erratic() -> float:
            now[0] += rng.expovariate(50.0)
            return now[0]

        monkeypatch.setattr(pipeline, "time", types.SimpleNamespace(perf_counter=erratic))
        out = tmp_path / f"rec{n}"
        assert main(["reconstruct", str(cap), "--out", str(out), "--method", "gvc", "--resolution", "40"]) == 0
        frames = json.loads((out / "metrics.json").read_text())["frames"]
        occupancy = [load_truth(out / f"{f['frame']}.npz")[0] for f in frames]
        p = CarverParams(method="gvc", resolution=32, silhouettes="background")
        st = process_bag(find_sample_bag(), tmp_path / f"out{n}.mcap", p, report=lambda line: None)
        # (decoded: the serializer leaves the CDR padding between fields as it finds the memory)
        clouds = [np.concatenate([a.view(np.uint8).ravel() for a in read_pointcloud2(
            deserialize_message(m.data, PointCloud2))])
            for m in read_bag(tmp_path / f"out{n}.mcap", topics=["/voxel_carver/occupancy"])]
        runs.append(([f["seed"]["seeded"] for f in frames], occupancy, st["seeding"]["seeded_frames"], clouds))
    (seeded_a, occ_a, bag_a, clouds_a), (seeded_b, occ_b, bag_b, clouds_b) = runs
    assert seeded_a == seeded_b and all(np.array_equal(a, b) for a, b in zip(occ_a, occ_b))
    assert bag_a == bag_b and len(clouds_a) == 12 and all(np.array_equal(a, b) for a, b in zip(clouds_a, clouds_b))
    assert 0 < sum(seeded_a) < len(seeded_a) - 1  # it seeded some and paused some: the rule did decide


def test_node_restarts_a_stream_when_its_cameras_come_back(env, synth_capture):
    """A camera dies (the others are carved as another stream) and comes back: the full set's stream
    last carved frame sets ago, so it starts from scratch."""
    pytest.importorskip("rclpy")
    from test_carver_node import Harness

    h = Harness(env, synth_capture("moving", n_cameras=4, frames=2), method="gvc", resolution=24,
                camera_timeout=0.3)
    h.frame(0)
    assert h.wait(1)
    alive = h.cap.rig.names[:3]
    for i in range(1, 20):  # cam3 is silent: degraded sets of three cameras
        h.frame(i, cameras=alive)
        h.env.spin_for(0.03)
    assert h.wait(3) and "cameras changed: 3 of 4" in h.node.seeding["last_reset"]
    n = len(h.clouds)
    for i in range(20, 26):  # cam3 is back (its first sets may still go out without it)
        h.frame(i)
        h.env.spin_for(0.05)
    assert h.env.spin_until(lambda: h.node.seeding["last_reset"] == "cameras changed: 4 of 4 live", timeout=5), \
        h.node.seeding
    assert len(h.clouds) > n


def test_node_reports_seeding_and_resets(env, synth_capture, monkeypatch):
    pytest.importorskip("rclpy")
    from test_carver_node import Harness

    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, synth_capture("moving", **SCENES["moving"]), method="gvc", resolution=32)
    for f in range(3):
        h.frame(f)
        assert h.wait(f + 1)

    def values():
        return {kv.key: kv.value for kv in carver_diagnostics(h.node).status[1].values}

    v = values()
    assert v["dynamic"] == "True" and int(v["seed.seeded_frames"]) == 2 and int(v["seed.resets"]) == 0
    assert 0 < float(v["seed.carved_again_share"]) < 1
    from std_srvs.srv import Trigger

    h.node._srv_reset(Trigger.Request(), Trigger.Response())
    h.frame(3)
    assert h.wait(4)
    v = values()
    assert int(v["seed.resets"]) == 1 and v["seed.last_reset"] == "~/reset" and v["seed.last_reason"] == "~/reset"
    h.frame(4)
    assert h.wait(5)
    assert int(values()["seed.seeded_frames"]) == 3 and values()["seed.last_reason"] == ""
    # where seeding costs more than scratch the stream carves from scratch for a while: the reason shows
    from voxel_carving_ros import temporal

    monkeypatch.setattr(temporal, "COST_MARGIN", 0.0)
    for f in (5, 6):
        h.frame(f)
        assert h.wait(f + 1)
    v = values()
    assert v["seed.last_reason"].startswith("from scratch once, to weigh seeding's cost"), v["seed.last_reason"]
    assert int(v["seed.seeded_frames"]) == 4 and int(v["seed.resets"]) == 1


def test_node_parameter_changes_reset_streams_only_where_the_carving_changes(env, synth_capture):
    """Any successful parameter set used to start every stream from scratch, even one of what is
    published, or a value set to what it was (a dashboard re-sending its parameters kept the node from
    ever seeding). Now: output and queue parameters and unchanged values keep the streams; the stream
    rules (seed_*) apply in place; a carving parameter resets, naming itself."""
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter
    from test_carver_node import Harness

    from voxel_carving_ros.ros.diagnostics import carver_diagnostics

    h = Harness(env, synth_capture("moving", **SCENES["moving"]), method="gvc", resolution=32)

    def values():
        return {kv.key: kv.value for kv in carver_diagnostics(h.node).status[1].values}

    def step(f, *params):
        for p in params:
            assert h.node.set_parameters([p])[0].successful, p
        h.frame(f)
        assert h.wait(f + 1)
        return values()

    step(0)
    v = step(1, Parameter("publish_markers", value=False), Parameter("method", value="gvc"),
             Parameter("worker_queue", value=4), Parameter("seed_max_gap", value=5.0))
    assert int(v["seed.resets"]) == 0 and int(v["seed.seeded_frames"]) == 1, v
    rec = h.node._reconstructor(tuple(h.cap.rig.names))
    assert rec.params.seed_max_gap == 5.0 and rec.stream.frames == 2  # the same stream, its rule changed
    v = step(2, Parameter("photo_threshold", value=9.0))
    assert int(v["seed.resets"]) == 1 and v["seed.last_reset"] == "parameters changed (photo_threshold)", v
    assert int(v["seed.seeded_frames"]) == 1


def _wave_hull(synth_capture):
    """(P, grid, views, hull, surface voxels) of the `wave` scene's first frame set at 40 voxels."""
    from voxel_carving_ros.carving.photo import PhotoViews
    from voxel_carving_ros.carving.visual_hull import SilhouetteStack, visual_hull_octree
    from voxel_carving_ros.grid import surface_indices
    from voxel_carving_ros.pipeline import grid_for

    cap = Capture(synth_capture("wave", n_cameras=8, frames=1))
    grid = grid_for(cap.rig, CarverParams(resolution=40))
    P = cap.rig.projections()
    frame = cap.frames[0]
    sils = [cap.mask(c, frame) > 0 for c in cap.rig.names]
    views = PhotoViews.build(P, [cap.image(c, frame) for c in cap.rig.names], sils)
    hull, _ = visual_hull_octree(SilhouetteStack.build(P, sils), grid, "carve")
    return P, grid, views, hull, surface_indices(hull)


def test_rim_voxels_against_an_erosion(synth_capture):
    """A rim voxel's centre falls on the silhouette edge (gate & ~erode) of 3 views or more: the rim
    kernel's edge test against OpenCV's erosion and a numpy projection."""
    import cv2

    from voxel_carving_ros.carving import gvc
    from voxel_carving_ros.carving.photo import PhotoTest

    P, grid, views, hull, ijk = _wave_hull(synth_capture)
    rim = gvc.rim_ratios_of(views, grid, hull, PhotoTest(0, 64.0, 4.0, 3.0, 0, 0), ijk) >= 0
    xyz = np.hstack([grid.centres(ijk), np.ones((len(ijk), 1))])
    count = np.zeros(len(ijk), int)
    for c, g in enumerate(views.gate):
        edge = g & ~cv2.erode(g, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
        q = xyz @ P[c].T
        col, row = np.floor(q[:, 0] / q[:, 2] + 0.5).astype(int), np.floor(q[:, 1] / q[:, 2] + 0.5).astype(int)
        h, w = g.shape
        inside = (q[:, 2] > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        count[inside] += edge[row[inside], col[inside]] & 1
    assert rim.sum() > 50
    assert np.array_equal(rim, count >= gvc.RIM_VIEWS)


def test_rim_visibility_from_item_buffers_is_the_marched_one(synth_capture):
    """Calibrating from the hull's item buffers (who owns the pixel of a rim voxel's centre) gives the rim
    ratios that marching each view's ray from the hull's bounding box gives, voxel for voxel."""
    from voxel_carving_ros.carving import gvc
    from voxel_carving_ros.carving.photo import PhotoTest

    _, grid, views, hull, ijk = _wave_hull(synth_capture)
    test = PhotoTest(0, 64.0, 4.0, 3.0, 0, 0)
    marched = gvc.rim_ratios_of(views, grid, hull, test, ijk)
    read = gvc.rim_ratios_of(views, grid, hull, test, ijk, bufs=gvc.hull_buffers(views, grid, hull, ijk))
    assert (marched >= 0).sum() > 200 and (marched > 0).sum() > 20
    assert np.array_equal(marched, read)
    # and through prepare: carving from the hull calibrates to the scale of marching rays
    cal = PhotoTest(0, 64.0, 4.0, 3.0, 0, 0, True)
    marched_scale = gvc.calibrated(views, grid, hull, cal).scale
    assert gvc.prepare("gvc", views, grid, hull, cal, None, None)[1].scale == marched_scale


def test_unexplained_pixels_against_an_opening():
    """Foreground pixels no voxel of the start explains, opened with a 3x3 square inside each camera's
    box: seeding.unexplained (opened only around what it finds) against OpenCV on the whole box."""
    import cv2

    rng = np.random.default_rng(11)
    C, H, W = 3, 40, 50
    fg = (rng.random((C, H, W)) < 0.7).astype(np.uint8)
    owner = np.where(rng.random((C, H, W)) < 0.5, -1, 7).astype(np.int32)
    owner[:, 5:15, 10:30] = -1  # a blob that survives the opening
    fg[:, 6:14, 12:28] = 1
    box = np.array([[2, 3, 40, 30], [0, 0, W, H], [10, 10, 0, 0]], np.int64)
    bad, n_bad, total = seeding.unexplained(fg, owner, box)
    out, written = np.zeros_like(fg), np.full((C, 4), 99, np.int64)
    assert seeding.unexplained(fg, owner, box, out, written)[0] is out and np.array_equal(out, bad)
    want = np.zeros_like(bad)
    count = 0
    for c, (x, y, w, h) in enumerate(box):
        if w and h:
            roi = np.s_[y:y + h, x:x + w]
            count += int(fg[c][roi].sum())
            want[c][roi] = cv2.morphologyEx(fg[c][roi] & (owner[c][roi] < 0), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8),
                                            borderType=cv2.BORDER_CONSTANT, borderValue=0)
    assert total == count
    assert want.sum() > 150 and np.array_equal(bad, want) and n_bad == int(want.sum())
    # each camera's written box holds all it found (none: 0 0 0 0), and is its bounding box before the opening
    for c in range(C):
        x, y, w, h = written[c]
        inside = np.zeros((H, W), bool)
        inside[y:y + h, x:x + w] = True
        assert not want[c][~inside].any()
        unopened = np.argwhere(fg[c] & (owner[c] < 0) & np.pad(np.ones(box[c, 3:1:-1], bool), (
            (box[c, 1], H - box[c, 1] - box[c, 3]), (box[c, 0], W - box[c, 0] - box[c, 2]))))
        if len(unopened):
            assert (y, x, y + h, x + w) == (*unopened.min(0), *(unopened.max(0) + 1))
        else:
            assert (x, y, w, h) == (0, 0, 0, 0)


def test_mark_owners_against_the_plain_rule():
    """The owners marked for testing: of a changed pixel, in the slab the rolling refresh takes, or last
    found doubtful; the kernel (slab index without a division) against a plain loop, owners on the slab
    boundaries included, on grids whose planes are not powers of two."""
    from voxel_carving_ros.carving import seeding

    rng = np.random.default_rng(0)
    B, period = seeding.BLOCK, 3
    for shape in [(40, 40, 40), (37, 53, 29), (130, 64, 64)]:
        n = int(np.prod(shape))
        C, H, W = 3, 50, 60
        owner = rng.integers(-1, n, (C, H, W)).astype(np.int32)
        slab = B * shape[1] * shape[2]
        edges = np.arange(200) // 2 * slab - np.arange(200) % 2  # a slab's first voxel and the one before
        owner.flat[:200] = np.where(edges < n, edges, -1)
        pixels = (rng.random((C, H, W)) < 0.1).astype(np.uint8)
        box = np.array([[3, 5, 50, 40]] * C)
        ratios = rng.random(n).astype(np.float32)
        for phase in range(period):
            out = np.zeros(n, np.uint8)
            seeding.mark_owners(owner, pixels, box, np.zeros(shape, np.uint8), phase, period, B, ratios, 0.9, out)
            want = np.zeros(n, np.uint8)
            for c in range(C):
                for row in range(5, 45):
                    for col in range(3, 53):
                        v = int(owner[c, row, col])
                        plane = v // (shape[1] * shape[2])
                        if v >= 0 and (pixels[c, row, col] or (plane // B) % period == phase or ratios[v] > 0.9):
                            want[v] = 1
            assert np.array_equal(out, want), (shape, phase)


def test_node_only_parameters_change_nothing_the_reconstructor_gives(synth_capture):
    """The node keeps its streams when a params.NODE_ONLY parameter changes: so none may change what a
    Reconstructor gives (occupancy, colours, seeding), or a running node would keep the old behaviour.
    Each changed alone against the defaults, over a seeded stream."""
    from voxel_carving_ros.params import NODE_ONLY

    cap = Capture(synth_capture("moving", n_cameras=4, frames=2))
    frames = [({c: cap.image(c, f) for c in cap.rig.names}, {c: cap.mask(c, f) for c in cap.rig.names})
              for f in cap.frames + cap.frames[:1]]
    other = {"output_voxels": "all", "publish_markers": False, "max_marker_voxels": 5, "publish_silhouettes": True,
             "worker_queue": 7, "background_frames": 3, "sync_slop": 0.5, "camera_timeout": 9.0,
             "degraded_mode": "wait", "queue_size": 3}
    assert set(other) == NODE_ONLY

    def run(**change):
        rec = Reconstructor(cap.rig, CarverParams(silhouettes="masks", resolution=24, method="gvc", **change))
        return [(r.occupancy.copy(), r.surface_rgb.copy(), r.seed.seeded)
                for r in (rec.reconstruct(*f) for f in frames)]

    want = run()
    assert [s for _, _, s in want] == [False, True, True]
    for name, value in other.items():
        got = run(**{name: value})
        assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]
                   for a, b in zip(got, want)), name


WARM_CHECK = """
import json, sys
from numba.core.registry import CPUDispatcher
from voxel_carving_ros.capture import Capture
from voxel_carving_ros.params import CarverParams
from voxel_carving_ros.pipeline import Reconstructor

cap, params = Capture(sys.argv[1]), json.loads(sys.argv[2])
bg = {c: cap.background(c) for c in cap.rig.names} if params.get("silhouettes") == "background" else None
rec = Reconstructor(cap.rig, CarverParams(**params), backgrounds=bg)

def signatures():
    return {f"{n}.{k}": len(v.signatures) for n, m in list(sys.modules.items()) if n.startswith("voxel_carving_ros")
            for k, v in vars(m).items() if isinstance(v, CPUDispatcher)}

rec.warmup()
before = signatures()
for frame in cap.frames:
    masks = {c: cap.mask(c, frame) for c in cap.rig.names} if params.get("silhouettes") == "masks" else None
    rec.reconstruct({c: cap.image(c, frame) for c in cap.rig.names}, masks)
print(json.dumps(sorted(k for k, n in signatures().items() if n > before.get(k, 0))))
"""


@pytest.mark.parametrize("params", [{"method": "gvc", "silhouettes": "masks"},
                                    {"method": "visual_hull", "silhouettes": "background"},
                                    # the grid's corner in no camera's view (as the Middlebury dino's)
                                    {"method": "gvc", "silhouettes": "masks", "volume_min": [-4.0, -4.0, -4.0]}])
def test_after_warmup_the_frame_sets_compile_nothing(synth_capture, params):
    """Reconstructor.warmup runs every kernel a stream's frame sets reach, so a node's first frame sets
    do not stall on a compile (a kernel it missed took 2 s on a first run, with 20 sets dropped): in a
    process of its own (numba's signatures are per process), the frame sets after warm-up add none.
    Misses found: the surface list of rows of whole words (the warm-up grid is 2^3), kept colours, and every
    photo test kernel where the warm-up carved the grid's corner and no camera saw it (54 s on the first
    frame of the Middlebury dino: it now carves the grid's middle)."""
    import json
    import subprocess
    import sys

    cap = synth_capture("moving", n_cameras=4, frames=3)
    run = subprocess.run([sys.executable, "-c", WARM_CHECK, str(cap), json.dumps({"resolution": 40, **params})],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads(run.stdout.strip().splitlines()[-1]) == [], run.stdout

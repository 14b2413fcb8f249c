"""Moving scenes: the temporal state of one stream, and where each frame set's carving starts.

Photo methods (Prock & Dyer; Dyer's survey, dynamic scenes): where nothing changed in any view since
the previous frame set, the previous result stands; where something did, the carving starts from the
previous result dilated by seed_radius (the seed), within the hull. What is new, or moved farther
than the bound, is found in the same frame set and joins the start (SeededStart, carving/seeding.py).
Only the voxels whose views changed are tested: those that gained a pixel, and those whose footprint
holds a changed pixel. The item buffers and the colours are carried over from the previous frame
set and updated where it changed (visibility.ItemBuffers.update is exact). The test is calibrated
from scratch every frame set (gvc.calibrated): its threshold moves every verdict.

Why this is the answer carving from scratch gives: the photo test is monotone (carving/consistency.py),
so carving from any start between the photo hull and the visual hull ends at the photo hull. Where no
pixel of any view changed, a voxel is tested on the same pixels as before (to the noise), so it keeps
its verdict. The start holds the photo hull when what moved moved at most seed_radius or is found as
new; something new hidden behind others in every camera is found by nothing: that is the residual
(README, moving scenes). Verdicts carried over drift with the noise, so each frame set refreshes one
slab in REFRESH of the volume as if it had all changed.

The visual hull is carved from scratch every frame set: the octree costs about a millisecond at 128^3,
less than any bookkeeping of what changed (README, moving scenes).

Carved from scratch instead of seeded: the first frame set, after reset() (the node's ~/reset, a
parameter change), after a gap longer than seed_max_gap, when stamps go back, and when the unexplained
share passes seed_reset_share (resets); and, not a reset, for a while when seeding costs more than
carving from scratch (StreamState.timed: most of the surface moves every frame set).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .carving import seeding
from .carving.photo import Carry, PhotoTest, PhotoViews, SurfaceColours
from .carving.visibility import ItemBuffers
from .grid import VoxelGrid, box_corners, occupied_box, occupied_rows, surface_indices


@dataclass
class SeedReport:
    """What seeding did for one frame set."""

    seeded: bool
    reason: str = ""                # why it was carved from scratch
    reset: bool = False             # from scratch by a reset rule (not: dynamic off, visual_hull, no gain)
    seed_share: float = 1.0         # the share of the volume carved again (1 from scratch)
    unexplained_share: float = 0.0  # unexplained silhouette (or changed) cells / silhouette cells
    detections: int = 0             # hull voxels new in the silhouettes, or added for unexplained pixels
    start_voxels: int = 0           # voxels the carving started from
    unexplained_pixels: int = 0     # foreground pixels whose ray missed the start (before within_reach)


class StreamState:
    """The temporal state of one stream: its previous result, hull, views and item buffers (exact for
    that result), stamp, the surface colours and last inconsistencies, and counters."""

    def __init__(self, by_work: bool = False):
        # the cost that decides whether seeding pauses (timed): seconds, or with by_work the carving's work
        # (voxels tested, and re-casts), which the input alone decides: the same run, the same result
        self.by_work = by_work
        self.previous: np.ndarray | None = None  # the method's result
        self.hull: np.ndarray | None = None      # and the visual hull it was carved from
        self.views: PhotoViews | None = None     # what the previous frame set saw (its arrays are recycled
        #                                          two frame sets later: pipeline's _spare_views)
        self.bufs: ItemBuffers | None = None     # item buffers of previous under views.gate (gvc, space carving)
        self.colours: SurfaceColours | None = None
        self.ratios: np.ndarray | None = None      # float32 over the grid: each voxel's last inconsistency
        self.spare: np.ndarray | None = None       # and with one view fewer (Shadows)
        self.everywhere: np.ndarray | None = None  # a seed of the whole grid (seed_radius 0), kept
        self.owner_before = self.tent_before = None  # the buffers as the previous frame set left them
        self.reference: np.ndarray | None = None  # (C, H, W, 3): each pixel's colour when it last changed
        self.reference_valid = False               # (inside the gates' boxes; see changes)
        self._flags: dict = {}                     # scratch flag arrays over the grid (flags())
        self.cost: dict = {True: None, False: None}  # photo carving cost a frame set (seconds or work; EMA)
        self.pause = 0  # frame sets left carved from scratch because seeding cost more
        self.probe = False  # the next of them only weighs scratch's cost again
        self.probing = False  # this frame set is such a probe
        self.seeded_run = 0  # seeded frame sets since the last one carved from scratch
        self.seeded_costs = 0  # seeded frame sets timed (the first is first use: see timed)
        self.reprobe = REPROBE_FIRST  # seeded frame sets in a row after which scratch is weighed again
        self.stamp: float | None = None
        self.frames = self.seeded_frames = self.resets = self.detections = 0
        self.phase = 0  # the slab this frame set refreshes
        self._reason = "first frame set"

    def reset(self, reason: str) -> None:
        """Carve the next frame set from scratch (and say why)."""
        self.previous = self.hull = self.views = self.bufs = self.stamp = self.colours = self.ratios = self.spare = None
        self.pause = self.seeded_run = self.seeded_costs = 0  # (its flag arrays are new again: first use)
        self.reprobe = REPROBE_FIRST
        self.probe = self.probing = False
        self._flags = {}  # a frame set that failed may have left flags set
        self.reference_valid = False
        self._reason = reason

    def begin(self, dynamic: bool, stamp: float | None, max_gap: float) -> tuple[str, bool]:
        """Once per frame set, before carving: why it is not seeded ('' when it is), and whether that is
        a reset."""
        if not dynamic:
            return "dynamic off", False
        if self.previous is None:
            return self._reason, True
        if stamp is not None and self.stamp is not None:
            if stamp < self.stamp:
                return f"stamp went back {self.stamp - stamp:.3f} s", True
            if stamp - self.stamp > max_gap:
                return f"gap {stamp - self.stamp:.3f} s > seed_max_gap {max_gap:g} s", True
        if self.pause:
            self.pause -= 1
            if self.cost[False] is None or self.probe:
                self.probe, self.probing = False, True
                return "from scratch once, to weigh seeding's cost against", False
            if self.by_work:
                return (f"seeding paused ({self.pause} more frame sets): it did {self.cost[True]:.0f} units of work "
                        f"a frame set (voxel tests; re-casts, rounds and the seeded start counted in them: "
                        f"carving_work), from scratch {self.cost[False]:.0f}"), False
            return (f"seeding paused ({self.pause} more frame sets): it took {1e3 * self.cost[True]:.1f} ms a frame "
                    f"set, from scratch {1e3 * self.cost[False]:.1f}"), False
        return "", False

    def timed(self, seeded: bool, cost: float) -> None:
        """The photo carving's time for this frame set (not a reset's: first use costs more), or its work
        with by_work (StreamState). Where
        seeding costs more than carving from scratch (most of the surface moves every frame set), the
        stream carves from scratch for PAUSE frame sets, then seeds again and weighs again; after
        REPROBE_FIRST seeded frame sets in a row it carves one from scratch to weigh that cost again,
        then after twice as many, up to REPROBE: a slow first probe (the first frame sets of a stream
        run slower) is outweighed within a few frame sets. The stream's first seeded frame set allocates
        and first touches its scratch arrays (25 ms more than the next on `wave` at 128^3): the second
        replaces its cost instead of being averaged with it. The answer is the same either way."""
        if not math.isfinite(COST_MARGIN):  # never pause (the tests of the seeded answer)
            return
        old = self.cost[seeded]
        # a probe, rare, is the new measure of scratch's cost, and the second seeded cost the first measure
        # of seeding's; the rest are averaged
        first_use = seeded and self.seeded_costs == 1
        weight = 1.0 if (self.probing and not seeded) or first_use else COST_WEIGHT
        self.seeded_costs += seeded
        self.probing = False
        self.cost[seeded] = cost if old is None else old + weight * (cost - old)
        self.seeded_run = self.seeded_run + 1 if seeded else 0
        if seeded and self.cost[False] is None:
            self.pause = 1
        elif seeded and self.cost[True] > COST_MARGIN * self.cost[False]:
            self.pause = PAUSE
        elif seeded and self.seeded_run >= self.reprobe:  # weigh again: one slow probe must not decide for good
            self.pause, self.probe = 1, True
            self.reprobe = min(2 * self.reprobe, REPROBE)  # soon after the stream starts, then rarely

    def changes(self, views: PhotoViews, grid: VoxelGrid, test: PhotoTest) -> "Changes | None":
        """What changed in the views since the previous frame set (None: nothing to compare with)."""
        before = self.views
        if self.previous is None or before is None or before.images.shape != views.images.shape:
            return None
        box = views.box_with(before)
        # the noise of a difference of two frames: the smaller of the test's (sqrt(2) sigma, estimated
        # in space: texture inflates it, 2.5x and 6x on the synthetic scenes) and the frame-to-frame
        # difference's own (motion inflates it): each bounds the true noise from above, so the smaller
        # is the tighter bound, and a colour that changed inside an unchanged silhouette is found
        sigma = math.sqrt(2.0) * math.sqrt(test.noise2)
        measured = seeding.difference_sigma(views.images, views.gate, before.images, before.gate, box)
        threshold = CHANGE_SIGMAS * (sigma if measured is None else min(sigma, measured)) + CHANGE_MARGIN
        bounds = np.zeros_like(box)
        # Colours are compared with each pixel's colour when it last changed (the reference), not with the
        # previous frame set's: a pixel that changes has every voxel that reads it tested again, and until
        # it changes it stays within the threshold of its reference, so a verdict carried over was made on
        # colours within twice the threshold of today's, however slowly they drifted (auto-exposure, a
        # dimming light: compared frame to frame, a drift that never passes the threshold was never found).
        # Into the stream's scratch arrays, cleared next time over the boxes written (not 2 x 2.5 MB zeroed).
        changed = seeding.changed_pixels(views.images, views.gate, self._reference(before, box), before.gate,
                                         threshold, box, bounds, self.pixels("changed", views.gate.shape),
                                         follow=True)
        self.pixels_written("changed", bounds)
        reach = np.zeros_like(bounds)
        near = seeding.dilate_pixels(changed, bounds, footprint_reach(views, grid, test.r_pixels),
                                     self.pixels("near", views.gate.shape), reach)
        self.pixels_written("near", reach)
        return Changes(box, changed, near)

    def _reference(self, before: PhotoViews, box: np.ndarray) -> np.ndarray:
        """The reference colours (changes): after a frame set carved from scratch, the previous frame set's
        images inside `box` (its pixels' verdicts were all made on them). Outside the boxes the reference is
        never read while it stands: a pixel ungated in both frame sets is not compared, and one that comes
        into a gate changes (its gate did), which writes its colour."""
        if self.reference is None or self.reference.shape != before.images.shape:
            self.reference, self.reference_valid = np.empty_like(before.images), False
        if not self.reference_valid:
            for c, (x, y, w, h) in enumerate(box):
                self.reference[c, y:y + h, x:x + w] = before.images[c, y:y + h, x:x + w]
            self.reference_valid = True
        return self.reference

    def flags(self, name: str, size: int) -> np.ndarray:
        """A zeroed uint8 scratch array of `size`, the stream's own, reused frame set after frame set (one
        at a time): zeroed where its last user said it left flags (flagged), else whole. A frame set
        would otherwise allocate and fault in a dozen arrays over the grid."""
        out, used = self._flags.get(name, (None, None))
        if out is None or len(out) != size:
            out = np.zeros(size, np.uint8)
        elif used is None:
            out.fill(0)
        else:
            out[used] = 0
        self._flags[name] = (out, None)
        return out

    def pixels(self, name: str, shape: tuple) -> np.ndarray:
        """A zeroed uint8 (C, H, W) scratch array, the stream's own, reused like flags(): zeroed over the
        boxes its last user said it wrote in (pixels_written), else whole."""
        out, boxes = self._flags.get(name, (None, None))
        if out is None or out.shape != tuple(shape):
            out = np.zeros(shape, np.uint8)
        elif boxes is None:
            out.fill(0)
        else:
            for c, (x, y, w, h) in enumerate(boxes):
                out[c, y:y + h, x:x + w] = 0
        self._flags[name] = (out, None)
        return out

    def pixels_written(self, name: str, boxes: np.ndarray) -> None:
        """pixels(name) is 0 outside these boxes ((C, 4) x, y, w, h) now."""
        self._flags[name] = (self._flags[name][0], boxes)

    def flagged(self, name: str, ids: np.ndarray) -> None:
        """Only the entries `ids` (linear indices) of flags(name) are nonzero now."""
        self._flags[name] = (self._flags[name][0], ids)

    def fresh_carry(self, grid: VoxelGrid) -> Carry:
        """What a frame set carved from scratch carries: nothing yet (every colour taken, every voxel
        tested), and the arrays the next frame set reads."""
        if self.colours is None or len(self.colours.valid) != grid.size:
            self.colours, self.ratios = SurfaceColours(grid.size), np.zeros(grid.size, np.float32)
            self.spare = np.zeros(grid.size, np.float32)
        self.colours.valid[:] = 0
        self.ratios[:] = 0
        self.spare[:] = 0
        return Carry(None, self.flags("dirty", grid.size), self.colours, self.ratios, self.spare)

    def keep_before(self, bufs: ItemBuffers) -> tuple[np.ndarray, np.ndarray]:
        """Where the buffers, before they are updated, are copied (ItemBuffers.update's keep): what the
        views saw in the previous result (Shadows compares the new result's with it)."""
        if self.owner_before is None or self.owner_before.shape != bufs.owner.shape:
            self.owner_before, self.tent_before = np.empty_like(bufs.owner), np.empty_like(bufs.tent)
        return self.owner_before, self.tent_before

    def commit(self, occupancy: np.ndarray, hull: np.ndarray, views: PhotoViews | None, bufs: ItemBuffers | None,
               stamp: float | None, report: SeedReport) -> None:
        """Keep what the next frame set starts from."""
        self.previous, self.hull, self.views, self.bufs = occupancy, hull, views, bufs
        # a frame set without a time leaves the last one: a gap is then measured from the last stamped one
        self.stamp = self.stamp if stamp is None else stamp
        self.reference_valid = self.reference_valid and report.seeded  # carved from scratch: its images next
        self.resets += report.reset and self.frames > 0
        self.frames += 1
        self.seeded_frames += report.seeded
        self.detections += report.detections
        self.phase = (self.phase + 1) % REFRESH


@dataclass
class Changes:
    """What changed in the views since the previous frame set."""

    box: np.ndarray      # (C, 4) x, y, w, h holding both frame sets' gates, camera by camera
    changed: np.ndarray  # (C, H, W) uint8: the gate changed, or the colour beyond the noise
    near: np.ndarray     # changed dilated by footprint_reach: the pixels whose voxels read a changed one


def seed_voxels(grid: VoxelGrid, radius: float) -> int:
    """seed_radius in voxels (rounded up: the seed must hold the motion bound)."""
    return int(math.ceil(radius / grid.voxel_size - 1e-9))


# Each frame set refreshes the voxels in one x-slab of blocks in REFRESH as if all its pixels had
# changed (start from the seed there, test every voxel a view sees there, recolour it): with
# seed_radius 0, no verdict of a voxel a view sees is older than REFRESH frame sets (half a second
# at 30 Hz); a bound keeps carved hull voxels beyond it out of the refresh too.
REFRESH = 16

# Seeding pauses for PAUSE frame sets when it costs more than COST_MARGIN times carving from scratch
# (costs: moving averages of the photo carving's time, COST_WEIGHT the newest one's weight; the margin
# keeps timing noise from pausing a stream that seeding speeds up a little).
PAUSE = 16
COST_WEIGHT = 0.3
COST_MARGIN = 1.1
REPROBE = 32  # seeded frame sets in a row after which one is carved from scratch to weigh again
REPROBE_FIRST = 4  # the first such run of a stream (then doubled, up to REPROBE)
# Offline (by_work) a frame set's cost is its carving's work, in voxel tests (about 0.5 us each on `wave` at
# 128^3): WORK_PER_CARVE for each voxel carved (its pixels re-cast: about 2.5 us), WORK_PER_ROUND for each
# round (the calls' own cost: about 0.2 ms), and what the mode alone pays: the seeded start (mostly
# fixed, about 6 ms, 0.66 ns a voxel of the grid, and 1.6 us for each foreground pixel whose ray missed
# the start: the detections' blocks, reach and second buffer update, which real video's noisy silhouettes
# keep busy, 6,800 such pixels a frame set on the Utrecht recordings at 96^3) or the hull's item buffers
# from scratch (1.3 ms and 1.8 ns a pixel). Counting the tests alone, offline seeding was never paused
# where it cost more (`wave` at 96^3 from 8 x 320x240: seeded 19.1 ms a frame set, from scratch 13.7).
WORK_PER_CARVE = 5
WORK_PER_ROUND = 400
START_WORK, START_VOXELS_PER_WORK, WORK_PER_MISSED_PIXEL = 12_000, 760, 3.2
CAST_WORK, CAST_PIXELS_PER_WORK = 2_600, 280


def carving_work(seeded: bool, tested: int, carved: int, rounds: int, voxels: int, pixels: int,
                 missed: int = 0) -> float:
    """A photo frame set's work (by_work: the input alone decides it), in voxel tests. missed: the seeded
    start's foreground pixels whose ray missed it (SeedReport.unexplained_pixels)."""
    if seeded:
        fixed = START_WORK + voxels / START_VOXELS_PER_WORK + WORK_PER_MISSED_PIXEL * missed
    else:
        fixed = CAST_WORK + pixels / CAST_PIXELS_PER_WORK
    return tested + WORK_PER_CARVE * carved + WORK_PER_ROUND * rounds + fixed


# A verdict is carried over only when it is clear: a voxel kept with an inconsistency above KEPT_DOUBT
# (1 carves), or carved with one of at most CARVED_DOUBT, is tested again every frame set, because
# image noise alone may turn it (scratch flickers there from frame set to frame set).
KEPT_DOUBT = 0.8
SHADOW_ROUNDS = 8
CARVED_DOUBT = 1.25

# Changed pixels: a channel moved by more than this many noise sigmas (of the difference of two
# frames, sqrt(2) sigma) plus a margin.
CHANGE_SIGMAS = 4.0
CHANGE_MARGIN = 8.0


def footprint_reach(views: PhotoViews, grid: VoxelGrid, r_pixels: int) -> int:
    """Pixels around a changed pixel whose voxels read it: the largest half-extent of a voxel's cover
    rectangle in any view (at the working volume's nearest point to the camera), plus the test's
    r_pixels; the image size when a camera is inside the volume."""
    corners = box_corners(grid.origin, np.asarray(grid.origin) + np.asarray(grid.shape) * grid.voxel_size)
    reach = 1.0
    for c in range(len(views.P)):
        z = corners @ views.P[c, :, :3].T + views.P[c, :, 3]
        zmin = float(z[:, 2].min())
        if float(z[:, 2].max()) <= 0.0:  # the whole volume behind the camera: it sees none of it
            continue
        if zmin <= grid.voxel_size:
            return int(views.gate.shape[1] + views.gate.shape[2])
        reach = max(reach, 0.87 * grid.voxel_size * float(views.fx[c]) / zmin)
    return int(math.ceil(reach)) + 1 + int(r_pixels)


class SeededStart:
    """Where a photo method starts on a seeded frame set, the item buffers cast on that start, and the
    voxels to test.

    Changed pixels (the gate, or the colour beyond the noise) mark the blocks of the volume whose
    cover meets one in some view. The start is the previous result within the hull, and in those
    blocks also the seed (the previous result dilated by seed_radius) within the hull. What moved
    farther or is new is found two ways, and the hull connected to it joins the start (with
    silhouettes):
    - hull voxels outside the previous hull dilated by seed_radius: the hull only grows there when a
      silhouette grew, so something came;
    - foreground pixels (silhouettes; without them, changed pixels) whose ray misses the start, but
      not the hull: the hull in the blocks they project from.
    """

    def __init__(self, state: StreamState, views: PhotoViews, hull: np.ndarray, grid: VoxelGrid, params,
                 test: PhotoTest, n_hull: int | None = None, rows: np.ndarray | None = None):
        self.bufs: ItemBuffers | None = None
        self.carry: Carry | None = None  # what the method is handed: voxels to test, colours, verdicts
        self.start = hull
        n_hull = int(np.count_nonzero(hull)) if n_hull is None else n_hull  # the octree counted it
        before = state.views
        if before is None or before.images.shape != views.images.shape:
            self.report = SeedReport(False, "no previous views", True, start_voxels=n_hull)
            return
        if state.ratios is None or len(state.ratios) != grid.size:  # a method that writes none (voxel coloring)
            state.ratios, state.spare = np.zeros(grid.size, np.float32), np.zeros(grid.size, np.float32)
        # the carried inconsistencies are in the uncalibrated limit's units: this frame set's limit is scale
        scale = test.scale
        changes = state.changes(views, grid, test)
        box, changed, near = changes.box, changes.changed, changes.near
        foreground = views.gate if views.has_silhouettes else changed
        r = seed_voxels(grid, params.seed_radius)
        # one dilation for two: 2 = the previous result, 1 = the rest of its hull (the result lies in it)
        if params.seed_radius > 0:
            grown = seeding.dilate(state.hull + state.previous, r)
        else:  # no motion bound: the hull wherever a view changed
            if state.everywhere is None or state.everywhere.shape != hull.shape:
                state.everywhere = np.full(hull.shape, 2, np.uint8)
            grown = state.everywhere
        candidates = np.zeros(seeding.block_shape(grid.shape), np.uint8)
        counts = np.zeros((grid.shape[0], 2), np.int64)
        rows = occupied_rows(hull) if rows is None else rows  # the octree's, where it carved the hull
        span = seeding.hull_span(grid.shape, rows)  # where the voxels flagged below can be: all in the hull
        i0, i1 = occupied_box(hull, rows)  # and the box holding the start (in the hull): rays start there
        bounds = (grid.origin + i0 * grid.voxel_size, grid.origin + np.maximum(i1, i0) * grid.voxel_size)
        seeding.seed_blocks(hull, state.hull, state.previous, grown, seeding.BLOCK, candidates, counts, rows)
        if state.bufs is not None:
            blocks = seeding.changed_blocks(near, state.bufs, views.P, views.sizes, grid, candidates)
        else:  # no buffers of the previous result (voxel coloring): wherever a change projects
            blocks = seeding.detection_blocks(changed, views.P, views.sizes, grid, candidates)
        blocks[state.phase::REFRESH] = 1  # the slab refreshed this frame set
        start = np.empty_like(hull)
        n_start = seeding.start_kernel(hull, state.previous, grown, blocks, seeding.BLOCK, state.ratios,
                                       CARVED_DOUBT * scale, start, rows)
        added = 0
        if views.has_silhouettes and counts[:, 0].any():
            new = hull & (grown == 0)
            added += int(seeding.add_detections(start, hull, seeding.NO_BLOCKS, seeding.BLOCK, True, new))
        n_start += added
        # gained: voxels to test first; dirty: those whose views changed (lost a pixel, or to test)
        gained, dirty = state.flags("gained", grid.size), state.flags("dirty", grid.size)
        bufs = state.bufs
        updated = bufs is not None
        if bufs is None:  # a method without item buffers of its own (voxel coloring): cast them
            bufs = ItemBuffers(views.P, views.sizes, views.gate, grid.origin, grid.voxel_size)
            bufs.cast(start, surface_indices(start))
        else:  # (and where a ray now stops nearer: only there can the result hide what the previous saw)
            nearer = (state.pixels("nearer", views.gate.shape), _empty_spans(views.gate.shape))
            bufs.update(start, views.gate, box, seeding.added_indices(start, state.previous, rows), gained, dirty,
                        keep=state.keep_before(bufs), bounds=bounds, nearer=nearer)
        written = np.zeros((len(box), 4), np.int64)
        bad, n_bad, total = seeding.unexplained(foreground, bufs.owner, box, state.pixels("bad", foreground.shape),
                                                written)
        state.pixels_written("bad", written)  # within_reach and the rest only clear pixels of it
        missed = int(n_bad)
        if n_bad:
            bad = seeding.within_reach(bad, surface_indices(hull, rows), views.P, views.sizes, grid)
            n_bad = np.count_nonzero(bad)
        share = float(n_bad) / total if total else 0.0
        if share > params.seed_reset_share:
            state.bufs = None  # updated for a start that is not carved
            self.report = SeedReport(False, f"unexplained {share:.2f} > seed_reset_share {params.seed_reset_share:g}",
                                     True, 1.0, share, 0, n_hull)
            return
        found = seeding.detection_blocks(bad, views.P, views.sizes, grid)
        if found.any():
            before_found = start.copy()
            more = int(seeding.add_detections(start, hull, found, seeding.BLOCK, views.has_silhouettes,
                                              seeding.NO_VOXELS))
            if more:
                bufs.update(start, views.gate, box, seeding.added_indices(start, before_found, rows), gained, dirty,
                            bounds=bounds, nearer=nearer if updated else None)
            added += more
            n_start += more
        # test the voxels that gained a pixel, those whose footprint holds a changed pixel, and the slab
        seeding.mark_owners(bufs.owner, near, box, start, state.phase, REFRESH, seeding.BLOCK, state.ratios,
                            KEPT_DOUBT * scale, gained)
        todo = seeding.marked_ids(gained, span)
        state.flagged("gained", todo)
        dirty[todo] = 1
        more = None
        if updated:
            nearer_box = seeding.span_boxes(nearer[1])
            state.pixels_written("nearer", nearer_box)
            more = Shadows(state, before.gate, box, hull, dirty, scale, span, (nearer[0], nearer_box))
        self.carry = Carry(todo, dirty, state.colours, state.ratios, state.spare, more)
        self.start, self.bufs = start, bufs
        carved_again = min(float(np.count_nonzero(blocks & candidates)) * seeding.BLOCK ** 3 / grid.size, 1.0)
        self.report = SeedReport(True, "", False, carved_again, share, added + int(counts[:, 1].sum()), n_start,
                                 missed)


def _empty_spans(shape: tuple) -> np.ndarray:
    """(C, H, 2) int64 column spans [lo, hi) per image row, all empty (W, 0): ItemBuffers.update's."""
    C, H, W = shape
    spans = np.empty((C, H, 2), np.int64)
    spans[:, :, 0], spans[:, :, 1] = W, 0
    return spans


class Shadows:
    """Called by a photo method once its carving has converged (Carry.more): the hull voxels that the
    result hides from a view through which the previous result saw them (behind a nearer owner, up to
    the old one) lost that view, so they may be consistent now although nothing changed where they
    are: they join the occupancy to be tested (what they hide in turn, next round), those whose
    inconsistency with one view fewer (Carry.spare) passes. That bounds losing one view; a voxel
    hidden again in two views at once whose spare fails is left to the refresh. Without this,
    verdicts carried over ratchet: a voxel carved while exposed stays carved once it is hidden again,
    where carving from scratch keeps it. Each voxel joins once a frame set, for SHADOW_ROUNDS rounds."""

    def __init__(self, state: StreamState, gate_before: np.ndarray, box: np.ndarray, hull: np.ndarray,
                 dirty: np.ndarray, scale: float, span: tuple[int, int] | None = None,
                 nearer: tuple[np.ndarray, np.ndarray] | None = None):
        """nearer: (mask, box): the pixels where the seeded start's buffers stop nearer than the previous
        result's (ItemBuffers.update), and the (C, 4) box holding them: the first round reads only those
        (elsewhere an owner is the old one or behind it, and the carving only moves owners back); None:
        every pixel of `box`."""
        self.state, self.gate_before, self.box, self.hull, self.dirty = state, gate_before, box, hull, dirty
        self.nearer = nearer
        self.scale = scale
        self.span = span  # where the voxels it flags can be (the hull's slabs)
        self.rounds = SHADOW_ROUNDS
        self.done: np.ndarray | None = None
        self.taken: np.ndarray | None = None  # (C, 4) the box of the pixels the last round's voxels took

    def __call__(self, occ: np.ndarray, bufs: ItemBuffers) -> np.ndarray:
        """The voxels to test next (linear indices; none: the carving is done)."""
        if self.rounds <= 0:
            return np.zeros(0, np.int64)
        self.rounds -= 1
        if self.done is None:
            self.done, self.shadow = self.state.flags("done", occ.size), self.state.flags("shadow", occ.size)
            self.gained = self.state.flags("shadow_gained", occ.size)
            self.joined = []
        # after the first round, only the pixels the last round's voxels took can hide anything new:
        # between rounds the carving only removes voxels, so an owner moves back (hiding less), and a
        # voxel it empties was refuted with this frame set's views, which only grow while nothing is
        # added: joined again, it would be carved again (the test is monotone)
        if self.taken is not None:
            box, only = self.taken, None
        elif self.nearer is not None:
            only, box = self.nearer
        else:
            box, only = self.box, None
        bufs.shadows(self.state.owner_before, self.state.tent_before, self.gate_before, box, self.hull, occ,
                     self.shadow, only)
        ids = seeding.marked_ids(self.shadow, self.span)
        self.shadow[ids] = 0
        self.state.flagged("shadow", ids[:0])
        # once each, and only those that one view fewer could make consistent, or that no view sees now
        # (they are kept: a pocket of the hull whose occluders came back in every view); the rest stay carved
        ids = ids[self.done[ids] == 0]
        join = self.state.spare[ids] <= self.scale
        if not join.all():
            join[~join] = bufs.unseen(ids[~join], occ.shape)
        ids = ids[join]
        if not len(ids):
            return ids
        self.done[ids] = 1
        self.joined.append(ids)
        self.state.flagged("done", np.concatenate(self.joined))
        occ.reshape(-1)[ids] = 1
        ijk = np.stack(np.unravel_index(ids, occ.shape), axis=1)
        self.taken = bufs.update(occ, bufs.gate, np.zeros_like(self.box), ijk, self.gained, self.dirty)  # lost: dirty
        ids = seeding.marked_ids(self.gained, self.span)
        self.gained[ids] = 0
        self.state.flagged("shadow_gained", ids[:0])
        return ids

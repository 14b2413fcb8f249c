"""One frame set in, one reconstruction out: silhouettes/colours -> carving -> occupancy.

The visual hull (or, without silhouettes, the whole volume) is where the photo methods start; in a
stream with `dynamic`, the hull inside the previous result's seed (temporal.py).

`Reconstructor` is shared by the offline CLI and the ROS node: it owns the grid, the undistortion
maps (built once per camera) and the background model, and validates every input against the rig.
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from . import health, silhouette
from .colour import ColourBuffers, colour_voxels
from .errors import InputError
from .grid import VoxelGrid, surface_indices, surface_voxels
from .parallel import parallel_always
from .params import SEEDED_METHODS, CarverParams, ParamError
from .rig import Rig
from .carving import photo_method, seeding, visibility
from .carving.consistency import estimate_noise
from .carving.gvc import calibrated, hull_buffers, warmup_stream
from .carving.photo import PhotoTest, PhotoViews
from .carving.projection import focal_lengths
from .carving.voxel_coloring import check_ordinal_visibility
from .carving.visual_hull import MAX_CAMERAS, SilhouetteStack, in_stack, visual_hull_dense, visual_hull_octree
from .temporal import SeedReport, SeededStart, StreamState, carving_work


# voxel_coloring's one sweep visits every voxel of its start in depth order, so a seeded start saves it
# little (8 x 640x480 at 128^3: rolling 347 against 354 ms from scratch, moving 87 against 68), and its
# layers carry no verdicts to re-test the doubtful carves by: a ball vanishing or leaving the volume left the
# seeded result 0.05-0.08 IoU from scratch's for many frame sets. It carves every frame set from scratch.
VOXEL_COLORING_SCRATCH = ("voxel_coloring: every frame set from scratch (its sweep visits all of its start: "
                          "seeding saves it little and drifts)")


def _finite_number(x) -> bool:
    """A real number (not a bool) that is finite as a float (an int past 1e308 is not)."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


class FrameSetError(InputError):
    """A frame set that does not fit the rig (missing camera, wrong image size, no silhouette source)."""


@nb.njit(cache=True, parallel=True)
def _parallel_touch(a):
    for i in nb.prange(a.shape[0]):
        a[i] = i


def numba_threading_layer() -> str:
    """The layer numba's parallel kernels run on in this process (omp, tbb or workqueue, chosen at the
    first parallel call: a tiny one is made if none has run yet). Only omp and tbb take parallel
    kernels from several threads at once; workqueue aborts the process."""
    try:
        return nb.threading_layer()
    except ValueError:
        _parallel_touch(np.zeros(2))
        return nb.threading_layer()


def grid_for(rig: Rig, p: CarverParams) -> VoxelGrid:
    """The working grid: the rig's volume with the corners the parameters give (volume_min, volume_max)
    in its place, at voxel_size or resolution."""
    given = [name for name in ("volume_min", "volume_max") if getattr(p, name)]
    if rig.volume is None and len(given) < 2:
        no = "no volume_min/volume_max was" if not given else f"only {given[0]} was"
        raise FrameSetError(f"volume: {rig.source} has no 'volume' and {no} given "
                            f"(use --bounds XMIN YMIN ZMIN XMAX YMAX ZMAX)")
    lo = np.asarray(p.volume_min, float) if p.volume_min else rig.volume[0]
    hi = np.asarray(p.volume_max, float) if p.volume_max else rig.volume[1]
    what = (f"{rig.source}: volume" if not given else "/".join(given) if len(given) == 2
            else f"{given[0]} with {rig.source}'s volume")
    if np.any(np.asarray(lo) >= np.asarray(hi)):  # (a corner given alone may pass the rig's other one)
        raise FrameSetError(f"{what}: min {np.round(lo, 6).tolist()} must be below max {np.round(hi, 6).tolist()} "
                            f"on every axis")
    if p.voxel_size > 0:
        return VoxelGrid.from_bounds(lo, hi, p.voxel_size, what)
    return VoxelGrid.auto(lo, hi, p.resolution, what)


# The stages of Reconstruction.timings that follow each other and add up to the frame set: photo (a
# photo method, its colours included) or colour (the visual hull's); the other keys are parts of one of
# them: hull (the octree, in carve, without packing the masks), views, cast (the hull's item buffers,
# from scratch), calibrate and seed (the seeded start) in photo
STAGES = ("silhouettes", "carve", "photo", "colour")
PARTS = {"hull": "carve", "views": "photo", "cast": "photo", "calibrate": "photo", "seed": "photo"}


def _seen_block(grid: VoxelGrid, cameras) -> VoxelGrid:
    """The warm-up's grid: 2^3 voxels of the real grid (never beyond it: voxel coloring's depth-order check
    runs on it too) where the most cameras image it, of a 5^3 lattice of places. At the grid's corner,
    which no camera saw on the Middlebury dino, no voxel was tested, and the first frame set compiled the
    photo test's kernels (54 s)."""
    shape = tuple(min(2, n) for n in grid.shape)
    lattice = np.stack(np.meshgrid(*[np.linspace(0, n - m, 5).round() for n, m in zip(grid.shape, shape)],
                                   indexing="ij"), axis=-1).reshape(-1, 3)
    centres = grid.centres(lattice + 0.5 * (np.array(shape) - 1))
    seen = np.zeros(len(lattice), np.int64)
    for cam in cameras:
        _, _, inside = cam.pixel_of(centres)
        seen += inside
    corner = lattice[int(np.argmax(seen))].astype(int)  # the first best: the corner when all are alike
    return VoxelGrid(tuple(o + c * grid.voxel_size for o, c in zip(grid.origin, corner)), grid.voxel_size, shape)


@dataclass
class Reconstruction:
    occupancy: np.ndarray                 # uint8 [nx, ny, nz]; the stream's own (the next frame set is
    #                                       seeded from it): copy it before changing it
    grid: VoxelGrid
    surface_rgb: np.ndarray | None = None  # uint8 (N, 3), the colours of surface() voxels
    timings: dict = field(default_factory=dict)  # seconds per stage (STAGES) and per part of one (PARTS)
    cells_tested: int = 0
    photo: object = None  # CarveResult of a photo method (rounds, voxels tested, carved, timings); its item
    #                       buffers (bufs) are the stream's, their arrays recycled once the stream lets them go
    seed: SeedReport | None = None  # what seeding from the previous frame set did
    findings: list = field(default_factory=list)  # degenerate inputs or result (health.py)
    occupied: int = -1  # occupied voxels (counted once, by the octree where it carved)
    # the 0/1 undistorted silhouettes it carved from, per rig camera (None: none); the reconstructor's
    # own buffers, valid until its next frame set (copy them to keep them)
    silhouettes: list | None = field(default=None, repr=False)

    _surface: np.ndarray | None = field(default=None, repr=False)
    _rows: tuple | None = field(default=None, repr=False)  # (array, its grid.occupied_rows), where known

    @property
    def seconds(self) -> float:
        """The frame set's time: its stages, each part counted once (in its stage)."""
        return sum(self.timings.get(k, 0.0) for k in STAGES)

    def surface(self) -> np.ndarray:
        """Indices (N, 3) of the surface voxels (computed once)."""
        if self._surface is None:
            # the octree's rows, only for the array they were found for (occupancy may have been replaced)
            rows = self._rows[1] if self._rows is not None and self._rows[0] is self.occupancy else None
            self._surface = surface_indices(self.occupancy, rows)
        return self._surface

    def dense_colours(self) -> np.ndarray | None:
        """Colours as uint8 [nx, ny, nz, 3] (zero off the surface), the npz layout."""
        if self.surface_rgb is None:
            return None
        out = np.zeros(self.occupancy.shape + (3,), np.uint8)
        ijk = self.surface()
        out[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = self.surface_rgb
        return out

    def voxels(self, which: str = "surface") -> np.ndarray:
        """Indices (N, 3) of the surface or of all occupied voxels."""
        return self.surface() if which == "surface" else np.argwhere(self.occupancy)

    def points(self, which: str = "surface") -> tuple[np.ndarray, np.ndarray]:
        """Voxel centres (N, 3) float32 and their RGB (N, 3) uint8 (grey without colours)."""
        ijk = self.voxels(which)
        xyz = self.grid.centres(ijk).astype(np.float32)
        if self.surface_rgb is None:
            return xyz, np.full((len(ijk), 3), 200, np.uint8)
        if which == "surface":
            return xyz, self.surface_rgb
        return xyz, self.dense_colours()[ijk[:, 0], ijk[:, 1], ijk[:, 2]]


class Undistorted:
    """One frame set's images undistorted, each camera's once and on first use: the silhouettes, the
    colours and the photo views share them (an RGB remap is about 1.5 ms a 640x480 image)."""

    def __init__(self, rig: Rig, images: dict):
        self.rig, self.images, self._done = rig, images, {}

    def __getitem__(self, camera: str) -> np.ndarray:
        img = self._done.get(camera)
        if img is None:
            img = self._done[camera] = self.rig.camera(camera).undistort(self.images[camera])
        return img

    def all(self) -> list[np.ndarray]:
        """Every rig camera's, in rig order."""
        return [self[c.name] for c in self.rig.cameras]


class Reconstructor:
    """Carves frame sets of one rig with one parameter set."""

    def __init__(self, rig: Rig, params: CarverParams | None = None, backgrounds: dict | None = None,
                 cost_by_work: bool = False):
        """A stream pauses seeding while it costs more than carving from scratch, by the carving's time (the
        live node), or with cost_by_work by its work (temporal.carving_work), which the input alone
        decides: the same input, the same result, whatever the machine's speed (reconstruct, process)."""
        self.rig = rig
        self.params = (params or CarverParams()).validate()
        self.grid = grid_for(rig, self.params)
        if len(rig.cameras) > MAX_CAMERAS:  # refused here, by the rig's name, not by a kernel at every frame set
            raise InputError(f"{rig.source}: {len(rig.cameras)} cameras; the carving kernels take at most "
                             f"{MAX_CAMERAS} (their camera sets are 64-bit masks): carve with a subset")
        if self.params.carve_votes > len(rig.cameras):
            raise ParamError(f"carve_votes: {self.params.carve_votes} is more than the {len(rig.cameras)} cameras "
                             f"of {rig.source}")
        if self.params.method == "voxel_coloring":  # refuse a rig without a depth order now, not per frame
            check_ordinal_visibility(np.array([c.centre for c in rig.cameras]), self.grid)
        self._P = None      # projections, taken at the first frame set (intrinsics may come late)
        self._fx = None     # and their focal lengths
        self._geometry: list = []  # findings of the rig and volume (health.py), with the projections
        self._stack = None
        self._colour_buffers = ColourBuffers()
        self._noise = None  # image noise sigma for ftest, estimated once
        self.stream = StreamState(cost_by_work)  # one stream's temporal state (moving scenes)
        self._spare_views = None
        self._spare_bufs = None  # item buffers the stream let go: the next cast's arrays
        self.backgrounds = {}  # camera -> undistorted empty-scene image
        self._bg_noise: dict = {}  # camera -> its background-subtraction threshold, kept across frame sets
        self._mask01: dict = {}    # camera -> its uint8 masks are 0/1 (not 0/255), from its first non-empty one
        self._unseen_count = None  # per camera, the pixels undistortion fills (outside: keep)
        for name, bg in (backgrounds or {}).items():
            self.set_background(name, bg)

    def warmup(self) -> float:
        """Run every kernel once on a tiny grid so numba's compile (or cache load) is not a frame's cost."""
        t = time.perf_counter()
        cams = self.rig.cameras
        masks = [np.ones((c.height, c.width), np.uint8) for c in cams]
        stack = SilhouetteStack.build(self.rig.projections(), masks)
        tiny = _seen_block(self.grid, cams)
        occ, _ = visual_hull_octree(stack, tiny, self.params.outside)
        visual_hull_dense(stack, tiny, self.params.outside)
        colour_voxels(tiny, np.zeros((1, 3), np.int64), stack.P, [np.zeros((c.height, c.width, 3), np.uint8)
                                                                  for c in cams])
        surface_voxels(occ)
        for twins in (False, True):  # the scans' serial twins (small grids), then the parallel kernels
            with parallel_always() if twins else contextlib.nullcontext():
                surface_indices(occ)
                surface_indices(np.zeros((2, 2, 8), np.uint8))  # rows of whole words: the other kernel
        if self.params.silhouettes == "background":  # its kernels, compiled before the first frame set
            tiny_rgb = np.zeros((4, 4, 3), np.uint8)
            silhouette.from_background(tiny_rgb, tiny_rgb, self.params)
            n = len(cams)  # the rig's count: the kernel is compiled per tuple length (images.camera_tuple)
            silhouette.foreground_many([tiny_rgb] * n, [tiny_rgb] * n, self.params, [None] * n, [None] * n)
        if self.params.method != "visual_hull":
            images = [np.zeros((c.height, c.width, 3), np.uint8) for c in cams]
            test = PhotoTest.from_params(self.params, 1.0)
            views = PhotoViews.build(stack.P, images, masks)
            for twins in (False, True):  # the kernels for few voxels (serial twins), then the parallel ones
                with parallel_always() if twins else contextlib.nullcontext():
                    photo_method(self.params.method)(views, tiny, occ, test)
                    visibility.warmup(views.P, views.sizes, views.gate, tiny.origin, tiny.voxel_size)
            if self.params.dynamic:
                for twins in (False, True):
                    with parallel_always() if twins else contextlib.nullcontext():
                        seeding.warmup(stack.P, stack.sizes, tiny)
                warmup_stream()  # (kept colours)
        return time.perf_counter() - t

    def set_background(self, camera: str, image: np.ndarray) -> None:
        cam = self.rig.camera(camera)
        cam.check_image(image, f"background of camera '{camera}'")
        self.backgrounds[camera] = cam.undistort(image)
        self._bg_noise[camera] = silhouette.NoiseThreshold()  # re-estimated for the new background

    def silhouettes(self, images: dict, masks: dict | None = None,
                    undistorted: Undistorted | None = None) -> list[np.ndarray] | None:
        """0/1 undistorted silhouettes, one per rig camera, from the configured source (None: none).
        `undistorted`: the frame set's images undistorted, shared with the stages after this one."""
        p = self.params
        self._boxes = None  # each silhouette's bounding box, where the subtraction found it
        if undistorted is None:
            undistorted = Undistorted(self.rig, images)
        if p.silhouettes == "none":
            return None
        out = []
        boxes = [None] * len(self.rig.cameras)
        subtract = []  # (camera index, image, background, noise threshold, mask buffer)
        for cam in self.rig.cameras:
            if p.silhouettes in ("masks", "mask_topic"):
                m = (masks or {}).get(cam.name)
                if m is None:
                    raise FrameSetError(f"camera '{cam.name}': no mask in this frame set "
                                        f"(silhouettes: {p.silhouettes})")
                cam.check_image(m, f"mask of camera '{cam.name}'")
                # normalised first (remap takes no bool), then undistorted: nearest keeps it 0/1; whether a
                # camera's masks are 0/1 is decided once, by its first mask with foreground
                if cam.name not in self._mask01 and m.dtype == np.uint8 and m.any():
                    self._mask01[cam.name] = int(m.max()) == 1
                sil = cam.undistort(silhouette.from_mask(m, p.mask_threshold, self._mask01.get(cam.name, False)),
                                    nearest=True)
            else:
                if images.get(cam.name) is None:
                    raise FrameSetError(f"camera '{cam.name}': no image in this frame set")
                img = undistorted[cam.name]
                if p.silhouettes == "background":
                    bg = self.backgrounds.get(cam.name)
                    if bg is None:
                        raise FrameSetError(f"camera '{cam.name}': no background image "
                                            f"(silhouettes: background needs one per camera)")
                    # written straight into the mask stack the frame set's build reuses (not under outside:
                    # keep, where the build marks unseen pixels in that buffer)
                    buf = in_stack(self._stack, len(out), img.shape[:2]) if p.outside != "keep" else None
                    subtract.append((len(out), img, bg, self._bg_noise[cam.name], buf))
                    sil = None  # all cameras' subtractions at once, below
                else:
                    sil = silhouette.from_threshold(img, p)
            out.append(sil)
        if subtract:
            k, imgs, bgs, noises, bufs = zip(*subtract)
            for c, (sil, box) in zip(k, silhouette.foreground_many(list(imgs), list(bgs), p, list(noises), list(bufs))):
                out[c], boxes[c] = sil, box
        self._boxes = boxes if all(b is not None for b in boxes) else None
        return out

    def photo_test(self, undistorted: list[np.ndarray], sils: list[np.ndarray] | None) -> PhotoTest:
        """The consistency test; the image noise for ftest is estimated once: from the background images,
        else from the object's pixels (silhouettes) of the first frame set that has enough of them (100 in
        a view), else from whole images. Until then the floor (0.5) stands in, and is not kept."""
        p = self.params
        if p.photo_noise > 0:
            return PhotoTest.from_params(p, p.photo_noise)
        if self._noise is None:
            if self.backgrounds:
                self._noise = estimate_noise(list(self.backgrounds.values()))
            else:
                self._noise = estimate_noise(undistorted, sils)
        return PhotoTest.from_params(p, max(self._noise or 0.0, 0.5))

    def reconstruct(self, images: dict, masks: dict | None = None, stamp: float | None = None) -> Reconstruction:
        """One frame set; `images` and `masks` map camera name -> array (RGB / mono). Consecutive calls are
        one stream: with `dynamic`, each is carved from the previous result (temporal.py); `stamp`
        (seconds) lets a gap in the stream restart from scratch (None: this frame set has no time; the gap
        rules then measure from the last one that had)."""
        if stamp is not None and not _finite_number(stamp):
            raise InputError(f"stamp: expected a finite time in seconds or None, got {stamp!r}")
        self._streaming = False
        try:
            return self._reconstruct(images, masks, stamp)
        except BaseException:
            # a frame set that failed half way may have updated the stream's buffers for a start it never
            # carved: the next one carves from scratch (one refused before that, a bad image, changes nothing)
            if self._streaming:
                self.stream.reset("the previous frame set failed")
            raise

    def _reconstruct(self, images: dict, masks: dict | None, stamp: float | None) -> Reconstruction:
        p = self.params
        for name, img in images.items():
            self.rig.camera(name).check_image(img, f"image of camera '{name}'")
        photo = p.method != "visual_hull"
        if photo:
            missing = [n for n in self.rig.names if n not in images]
            if missing:
                raise FrameSetError(f"camera '{missing[0]}': no image in this frame set (method {p.method} "
                                    f"tests colours in every view)")
        timings = {}
        t0 = time.perf_counter()
        undistorted = Undistorted(self.rig, images)
        sils = self.silhouettes(images, masks, undistorted)
        if self._P is None:
            self._P, self._fx = self.rig.projections(), None
            sizes = np.array([(c.width, c.height) for c in self.rig.cameras])
            self._geometry = health.geometry_findings(self.rig.names, self._P, sizes, self.grid, p.outside)
        t1 = time.perf_counter()
        timings["silhouettes"] = t1 - t0
        rows = None  # the hull's grid.occupied_rows, where the octree found them
        if sils is None:
            hull, cells, n_hull = np.ones(self.grid.shape, np.uint8), 0, self.grid.size
        else:
            # the mask/summed-area buffers are reused from the previous frame set (one caller at a time)
            # under outside: keep, the pixels undistortion filled do not vote (the camera does not see there)
            unseen = [c.unseen_pixels() for c in self.rig.cameras] if p.outside == "keep" else None
            stack = self._stack = SilhouetteStack.build(self._P, sils, with_sat=p.octree, reuse=self._stack,
                                                        unseen=unseen, boxes=self._boxes)
            hull, stats = (visual_hull_octree if p.octree else visual_hull_dense)(stack, self.grid, p.outside,
                                                                                  votes=p.carve_votes)
            cells, rows = stats.cells_tested, stats.rows
            timings["hull"] = stats.seconds
            n_hull = stats.occupied if stats.occupied >= 0 else int(np.count_nonzero(hull))
        t2 = time.perf_counter()
        timings["carve"] = t2 - t1
        self._streaming = True  # from here on the stream's state may change
        why, reset = self.stream.begin(p.dynamic, stamp, p.seed_max_gap)
        if p.dynamic and photo and p.method not in SEEDED_METHODS:  # never seeded: no reset applies (visual hull)
            why, reset = VOXEL_COLORING_SCRATCH, False
        result = Reconstruction(hull, self.grid, None, timings, cells, silhouettes=sils,
                                _rows=None if rows is None else (hull, rows))
        findings = list(self._geometry)
        if sils is not None:
            pixels = stack.sizes[:, 0] * stack.sizes[:, 1]
            if unseen is not None:  # a share of the pixels the camera sees (counted once: the lens is fixed)
                if self._unseen_count is None:
                    self._unseen_count = np.array([0 if u is None else int(np.count_nonzero(u)) for u in unseen])
                pixels = pixels - self._unseen_count
            fg = stack.count
            found = health.silhouette_findings(self.rig.names, fg, pixels, p.carve_votes)
            if p.silhouettes == "background" and found:  # (only then: a look at a sample of the pixels)
                found = health.grey_against_colour(found, images, self.backgrounds)
            findings += found
        views = None
        if photo:
            rgb = undistorted.all()
            unseen_px = [c.unseen_pixels() for c in self.rig.cameras]
            if self._fx is None:
                self._fx = focal_lengths(self._P)
            # the silhouettes' boxes are the stack's where no pixel is unseen (the gate is the silhouette)
            box = stack.box.copy() if sils is not None and all(u is None for u in unseen_px) else None
            views = PhotoViews.build(self._P, rgb, sils, unseen_px, reuse=self._spare_views, fx=self._fx,
                                     box=box)
            test = self.photo_test(rgb, sils)
            method = photo_method(p.method)
            t3 = time.perf_counter()
            timings["views"] = t3 - t2
            bufs = ijk = None  # item buffers cast on the hull (and its surface), where carved from it
            if p.method != "voxel_coloring" and (why or not p.dynamic):
                # from scratch: the carving's first buffers, in the arrays of buffers nobody reads any more
                # (they also say who sees which rim voxel)
                ijk = surface_indices(hull, rows)
                spare, self._spare_bufs = self._spare_bufs, None  # (taken over even if the cast fails)
                bufs = hull_buffers(views, self.grid, hull, ijk, reuse=spare)
                timings["cast"] = time.perf_counter() - t3
                t3 += timings["cast"]  # (calibrate's clock starts after the cast)
            if p.dynamic and p.method in SEEDED_METHODS:  # the threshold first: carried verdicts are read by it
                test = dataclasses.replace(calibrated(views, self.grid, hull, test, rows=rows, bufs=bufs, ijk=ijk),
                                           calibrate=False)
            t4 = time.perf_counter()
            timings["calibrate"] = t4 - t3
            seeded = None if why else SeededStart(self.stream, views, hull, self.grid, p, test, n_hull, rows)
            if seeded is not None:  # (the seeded start's cost, on the frame sets that have one)
                timings["seed"] = time.perf_counter() - t4
            seed = SeedReport(False, why, reset, start_voxels=n_hull) if seeded is None else seeded.report
            if not p.dynamic or p.method not in SEEDED_METHODS:  # (voxel_coloring: layered, nothing to carry)
                carved = method(views, self.grid, hull if seeded is None else seeded.start, test, hull=hull,
                                bufs=bufs)
            elif seed.seeded:
                carved = method(views, self.grid, seeded.start, test, hull=hull, bufs=seeded.bufs, carry=seeded.carry)
            else:  # carried state is only kept for a frame set the next may seed from
                carry = None if self.stream.pause else self.stream.fresh_carry(self.grid)
                carved = method(views, self.grid, hull, test, hull=hull, carry=carry, bufs=bufs)
            result.occupancy, result.surface_rgb, result.photo = carved.occupancy, carved.surface_rgb, carved
            timings["photo"] = time.perf_counter() - t2
            # (not a reset's time, nor that of a seeding given up for the unexplained share: neither is
            # what carving from scratch costs)
            if p.dynamic and not seed.reset and p.method in SEEDED_METHODS:
                work = carving_work(seed.seeded, carved.tested, carved.carved, carved.rounds, self.grid.size,
                                    views.gate.size, seed.unexplained_pixels)
                self.stream.timed(seed.seeded, work if self.stream.by_work else timings["photo"])
            if not p.colour:
                result.surface_rgb = None
        else:
            # the visual hull: the octree carves 128^3 in about a millisecond, less than any bookkeeping
            # of what changed would cost, and from scratch it is exact
            # (so no rule resets it either: a gap or a ~/reset changes nothing here)
            seed = SeedReport(False, "visual_hull: the octree carves from scratch, cheaper than seeding",
                              start_voxels=n_hull)
            # from the cameras whose images came: one that sends only masks carves, and colours nothing
            seen = [c for c, cam in enumerate(self.rig.cameras) if cam.name in images]
            if p.colour and seen:
                result.surface_rgb = colour_voxels(self.grid, result.surface(), self._P[seen],
                                                   [undistorted[self.rig.cameras[c].name] for c in seen],
                                                   buffers=self._colour_buffers)
                timings["colour"] = time.perf_counter() - t2
        result.seed = seed
        result.occupied = n_hull if result.occupancy is hull else int(np.count_nonzero(result.occupancy))
        if sils is not None:
            findings += health.result_findings(result.occupied, bool(fg.any()), result.occupancy)
            if photo:
                name = p.threshold_name
                findings += health.photo_findings(p.method, result.occupied, n_hull,
                                                  f"{name} (now {getattr(p, name):g})", result.photo.test.scale)
        result.findings = findings
        # the views of the frame set before this one are read by nobody now: the next frame set's go there
        self._spare_views = self.stream.views if self.stream.views is not views else None
        before = self.stream.bufs
        self.stream.commit(result.occupancy, hull, views, result.photo.bufs if photo else None, stamp, seed)
        if before is not None and before is not self.stream.bufs:  # so are the item buffers the stream let go
            self._spare_bufs = before
        return result

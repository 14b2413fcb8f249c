"""carver_node: synchronised calibrated cameras in, occupancy out (PointCloud2, markers, diagnostics).

Data flow: camera callbacks take the serialized bytes (raw subscriptions: no deserialisation in the
executor), read the stamp and queue them in the synchroniser; complete frame sets go to a worker
thread through a short queue (worker_queue sets; when it is full the oldest is dropped and counted as
`busy`, or `burst` when a worker was free but more sets came at once), so subscriptions keep flowing
while the numba kernels (nogil) carve. The worker parses the images (zero-copy, ros/cdr.py),
segments, carves and publishes. With `workers` > 1 several workers carve sets side by side, each with
its own reconstructors; a ticket per set taken keeps conversion and publication in stamp order. One
bad message is logged with its topic and dropped; the node carries on.
"""
from __future__ import annotations

import dataclasses
import sys
import threading
import time
import traceback
from collections import Counter, deque
from contextlib import contextmanager, nullcontext
from pathlib import Path

import cv2
import numba
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ..background import BackgroundLearner
from ..capture import CaptureError, read_rgb
from ..errors import InputError
from ..params import NODE_ONLY, PHOTO_METHODS, STREAM_RULES, CarverParams, ParamError
from ..pipeline import PARTS, STAGES, FrameSetError, Reconstructor, grid_for, numba_threading_layer
from ..progress import COMPILE_NOTICE, COMPILE_NOTICE_S, notice_if_slow
from ..rig import Rig
from ..stats import RateMeter, Samples
from ..sync import ApproxTimeSync, FrameSet
from . import cdr, parameters
from .qos import NO_PUBLISHER, PUBLISHER_GONE, CameraLink, camera_qos
from .spin import name_os_thread, run_node, run_until_shutdown
from .taker import Taker
from .convert import (ConversionError, box_lines, camera_info_intrinsics, compressed_to_mono, compressed_to_rgb,
                      cube_list, image_to_mono, image_to_rgb, marker_array_cdr, mono_to_image_msg, pointcloud2_msg,
                      stamp_ns)
from .diagnostics import carver_diagnostics

MASK = "/mask"  # channel suffix of a camera's mask topic in the synchroniser


def camera_of(channel: str) -> str:
    """The camera a synchroniser channel belongs to (its images, or its masks)."""
    return channel[: -len(MASK)] if channel.endswith(MASK) else channel


AWAIT_LOG_S = 5.0     # a node with no input says what it awaits after this long, then every 30 s
ERROR_WINDOW = 10.0  # seconds: failed frame sets in this window make /diagnostics ERROR
# seconds a stopping node waits for its workers to finish the frame set they carve: more than any carve,
# less than a compile (a method changed at runtime compiles its kernels on the worker: Ctrl-C then
# waited 5 s)
WORKER_JOIN_S = 1.0


class Stopped(Exception):
    """A worker waiting for its turn while the node shuts down: its frame set is abandoned."""


class CarverNode(parameters.NamesUndeclared, Node):
    """The live carver. `threaded=False` processes every set inline (deterministic, for bag processing)."""

    camera_of = staticmethod(camera_of)  # (diagnostics reads it: a synchroniser channel's camera)

    def __init__(self, node_name: str = "voxel_carver", *, threaded: bool = True, rig: Rig | None = None,
                 sync_clock=None, now_ns=None, backgrounds: dict | None = None, cost_by_work: bool = False,
                 imageless=(), **node_kwargs):
        """`rig` replaces rig_file; `sync_clock` (seconds) replaces the wall clock of the camera
        timeouts, and `now_ns` (nanoseconds) the node's clock for latency and /diagnostics stamps, e.g.
        with bag time when processing a recording; `backgrounds` (camera -> RGB) are empty-scene images
        from elsewhere (a bag's attachments); background_dir overrides them; cost_by_work: Reconstructor's
        (for a recording: its clouds then depend on the bag alone, not on the machine's speed); imageless:
        cameras known to send masks and no images (a recording without their image topics): their images
        are neither subscribed nor waited for, and they carve from their masks (images only colour then:
        silhouettes mask_topic, method visual_hull)."""
        super().__init__(node_name, **node_kwargs)
        self._cost_by_work = cost_by_work
        self._imageless = frozenset(imageless)
        self._dead_logged: dict = {}  # dead channels as logged -> their messages received when logged
        self._sync_clock = sync_clock or time.monotonic
        self.now_ns = now_ns or (lambda: self.get_clock().now().nanoseconds)
        self.on_output = None  # called with (frame set, outputs) after each publication
        self.params = parameters.declare(self)
        parameters.refuse_undeclared(self)
        if self.params.silhouettes == "masks":  # live, masks can only come from each camera's mask topic
            self.params = self.params.replace(silhouettes="mask_topic")
        self.rig = rig or self._load_rig(self.params.rig_file)
        unknown = sorted(self._imageless - set(self.rig.names))
        if unknown:
            raise ValueError(f"imageless: {', '.join(unknown)} not among the rig's cameras "
                             f"({', '.join(self.rig.names)})")
        if self.params.carve_votes > len(self.rig.cameras):
            raise ParamError(f"carve_votes: {self.params.carve_votes} is more than the {len(self.rig.cameras)} cameras "
                             f"of {self.rig.source}")
        self.frame_id = self.rig.frame_id
        self._lock = threading.RLock()
        self._threaded = threaded
        # which cameras take their intrinsics from CameraInfo (none in the rig file)
        self._info_cameras = {c.name for c in self.rig.cameras if not c.has_intrinsics}
        self._info_pending: dict = {}
        self.backgrounds: dict = dict(backgrounds or {})
        self._background_files: dict = {}  # camera -> the background_dir file its background came from
        self.learner: BackgroundLearner | None = None
        self._reconstructors: dict = {}
        self.state = "starting"
        self.drops = Counter()           # set-level drops by cause
        self.sync_drops_reported = Counter()  # the synchroniser's drops by cause at the last /diagnostics
        self.bad = Counter()             # per-camera rejected messages
        self.diag_totals: dict = {}      # diagnostics: running totals at the last report, and when each grew
        self.rates = {c: RateMeter() for c in self.rig.names}
        self.set_rate = RateMeter()
        self.out_rate = RateMeter()
        self.error_rate = RateMeter(ERROR_WINDOW)  # /diagnostics is ERROR while sets fail, not forever after one
        self.busy_rate = RateMeter(ERROR_WINDOW)  # sets dropped because every worker was carving (overload)
        self.formed_rate = RateMeter(ERROR_WINDOW)  # and the sets formed, over the same window
        self.findings: list = []  # degenerate inputs or result of the last frame set (health.py)
        self.carved_without: list = []  # the rig's cameras the last published frame set was carved without
        # the frame set's stages, then the parts of carve and photo (pipeline.PARTS) where a method has them
        self.timing = {k: Samples() for k in ("convert", *STAGES, "messages", "total", "latency", *PARTS)}
        self.occupied = 0
        self.photo_last: dict = {}  # the last photo-method carve: rounds, voxels tested and carved, threshold scale
        # moving scenes: what seeding from the previous frame set did (the streams' state lives in the
        # reconstructors, one per camera subset; these counters outlive them)
        self.seeding = {"seeded_frames": 0, "resets": 0, "detections": 0, "last_reset": "", "carved_again_share": 1.0,
                        "unexplained_share": 0.0, "last_reason": ""}
        # why the next stream starts from scratch, until each worker's next reconstructor has said so
        self._reset_reason: str | None = "first frame set"
        self._reason_told: set = set()
        self._last_present: dict = {}  # worker -> the cameras of the last frame set it carved
        self.processed = 0
        self._warned: dict = {}
        if self.params.background_dir:
            self._load_backgrounds(Path(self.params.background_dir))
            if self.params.silhouettes != "background":
                self.get_logger().warning(
                    f"background_dir is set but silhouettes is {self.params.silhouettes}: the backgrounds are "
                    f"not used (silhouettes: background subtracts them)")
        self._check_backgrounds()
        # fixed for the node's life: the synchroniser's channels follow the subscriptions, not the params
        self._image_subscriptions = self._wants_images(self.params)
        self._make_sync()

        p = self.params
        # live, the camera messages are taken on a thread of their own (taker.py: half the executor's cost
        # per image); inline processing (bags) keeps them on the executor, in order with everything else
        self._taker = Taker(self) if threaded else None  # its thread starts when the node is built
        self.links: dict = {}  # topic -> CameraLink of the image and mask subscriptions
        self._subs = []
        for cam in self.rig.cameras:
            img_topic = cam.image_topic or f"/{cam.name}/image_raw"
            if self._image_subscriptions and cam.name not in self._imageless:
                cls = CompressedImage if p.image_transport == "compressed" else Image
                topic = img_topic + "/compressed" if cls is CompressedImage else img_topic
                self._link(cam.name, topic, cls)
            if p.silhouettes == "mask_topic":
                mtopic = cam.mask_topic or f"/{cam.name}/mask"
                cls = CompressedImage if p.mask_transport == "compressed" else Image
                self._link(cam.name + MASK, mtopic + "/compressed" if cls is CompressedImage else mtopic, cls)
            if cam.name in self._info_cameras:  # intrinsics from CameraInfo only where the rig has none
                info_topic = cam.camera_info_topic or f"/{cam.name}/camera_info"
                self._subs.append(self.create_subscription(CameraInfo, info_topic, self._info_cb(cam.name, info_topic),
                                                           camera_qos(p)))
        self._link_ticks = 0
        self.create_timer(0.25, self._check_links)
        self.create_timer(AWAIT_LOG_S, self._say_what_is_awaited)

        self.pub_cloud = self.create_publisher(PointCloud2, "~/occupancy", 2)
        self.pub_markers = self.create_publisher(MarkerArray, "~/markers", 2)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._pub_sil: dict = {}
        self.create_service(Trigger, "~/capture_background", self._srv_capture_background)
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_timer(0.05, self._poll)
        self.create_timer(p.diagnostics_period, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._pending: deque = deque()  # frame sets waiting for the workers (at most worker_queue)
        self._cond = threading.Condition()
        self._stop = False
        # with several workers, each set taken gets a ticket; its preparation (conversion, background
        # learning) and its publication wait for their turn, so both happen in stamp order
        self._tickets = 0
        self._carving = 0  # workers carving a set now (the rest wait for one)
        self._turn = {"prepare": 0, "publish": 0}
        self._passed = {"prepare": set(), "publish": set()}  # tickets through a stage ahead of their turn
        self._workers: list = []
        if self.rig.has_intrinsics:
            with notice_if_slow(COMPILE_NOTICE_S, lambda: self.get_logger().info(COMPILE_NOTICE)):
                # (Ctrl-C and SIGTERM end a first run's compile at once, not minutes later)
                t = run_until_shutdown(Reconstructor(self.rig, self.params).warmup, self.context)
            self.get_logger().info(f"numba kernels ready in {t:.2f} s")
        if threaded:
            n = self.params.workers
            layer = numba_threading_layer()
            if n > 1 and layer not in ("omp", "tbb"):  # workqueue aborts the process on a second caller
                raise ParamError(f"workers: {n} needs numba's omp or tbb threading layer to carve on several "
                                 f"threads at once; this process has {layer}: set workers: 1 (or install tbb)")
            for w in range(n):
                t = threading.Thread(target=self._work, args=(w, n), name=f"voxel_carver_worker{w}", daemon=True)
                t.start()
                self._workers.append(t)
        self._update_state()
        self.get_logger().info(
            f"carving {len(self.rig.cameras)} cameras ({', '.join(self.rig.names)}) from {self.rig.source}, "
            f"silhouettes from {p.silhouettes}, method {p.method}; {self.state}")
        if self._taker is not None:  # last: a node that fails to build leaves no thread behind
            self._taker.start()

    # --- set-up ------------------------------------------------------------------------------
    @staticmethod
    def _load_rig(path: str) -> Rig:
        if not path:
            raise ParamError("rig_file: not set (give the rig YAML: --ros-args -p rig_file:=rig.yaml)")
        return Rig.load(path, require_intrinsics=False)

    def _load_backgrounds(self, folder: Path) -> None:
        if not folder.is_dir():
            raise CaptureError(f"background_dir: {folder} " + ("is a file" if folder.exists() else "does not exist")
                               + f" (expected a folder of <camera>.png images: {self.rig.names[0]}.png, ...)")
        for cam in self.rig.cameras:
            for ext in (".png", ".jpg", ".jpeg"):
                f = folder / f"{cam.name}{ext}"
                if f.is_file():
                    self.backgrounds[cam.name] = read_rgb(f, "background image")
                    self._background_files[cam.name] = f
                    break
            else:
                raise CaptureError(f"background_dir: {folder} has no {cam.name}.png for camera '{cam.name}'")

    def _check_backgrounds(self) -> None:
        """Refuse, while the node is built, a background of another size than its camera's images (where
        the rig gives the size; a camera sized by CameraInfo later is checked when its frame sets are).
        Only where they are used: a bag's stale attachment does not stop carving from its masks."""
        if self.params.silhouettes != "background":
            return
        files = self._background_files
        for cam in self.rig.cameras:
            bg = self.backgrounds.get(cam.name)
            if bg is not None and cam.width > 0 and cam.height > 0:
                cam.check_image(bg, f"background_dir: {files[cam.name]}" if cam.name in files
                                else f"background of camera '{cam.name}'")

    @staticmethod
    def _wants_images(p: CarverParams) -> bool:
        """Camera images are needed for silhouettes from images, for colour and for the photo methods."""
        return p.silhouettes != "mask_topic" or p.colour or p.method in PHOTO_METHODS

    def _channels(self) -> list[str]:
        p = self.params
        if p.silhouettes == "mask_topic":
            images = [c for c in self.rig.names if c not in self._imageless] if self._image_subscriptions else []
            return [c + MASK for c in self.rig.names] + images
        return list(self.rig.names)

    def _make_sync(self) -> None:
        p = self.params
        old = getattr(self, "sync", None)
        self.sync = ApproxTimeSync(self._channels(), p.sync_slop, p.queue_size, p.camera_timeout, p.degraded_mode,
                                   clock=self._sync_clock)
        if old is not None:
            old.reset("reconfigure")  # what it held is counted, not forgotten
            self.sync.stats, self.sync.sets_emitted, self.sync.jumps = old.stats, old.sets_emitted, old.jumps

    # --- camera links: QoS per topic --------------------------------------------------------------
    def _link(self, channel: str, topic: str, cls) -> None:
        link = self.links[topic] = CameraLink(channel, topic, cls, self._image_cb(channel, topic, cls), raw=True,
                                              taker=self._taker)
        link.event_callbacks = SubscriptionEventCallbacks(message_lost=self._lost_cb(link))  # transport losses
        link.follow(self, self.params)

    def _check_links(self) -> None:
        """Every 0.25 s while a topic has no publisher yet, else once a second: follow the publishers'
        reliability (auto; the messages in flight while a subscription is remade are lost, so this
        settles fast when cameras start), and say what can never match."""
        self._link_ticks += 1
        waiting = any(link.why.startswith((NO_PUBLISHER, PUBLISHER_GONE)) for link in self.links.values())
        if not waiting and self._link_ticks % 4:
            return
        for link in self.links.values():
            link.follow(self, self.params)
            bad = link.incompatible(self)
            link.qos_problem = (f"{bad} best-effort publisher(s) never reach this reliable subscription "
                                f"(image_reliability: {self.params.image_reliability}); use auto or best_effort"
                                if bad else "")  # (the synchronisation status says it too)
            if bad:
                self._warn_once(("qos", link.topic), f"{link.topic}: {link.qos_problem}", period=30.0)

    def _say_what_is_awaited(self) -> None:
        """Cameras that never published are logged (and WARNed in /diagnostics), by topic: at once again
        when the other topics start delivering (a stream that starts after the node, without some topic)."""
        never = [link for link in self.links.values() if self.sync.stats[link.channel].received == 0]
        if not never:
            return
        topics = ", ".join(link.topic for link in never)
        wrong = self._other_transport(never)
        if len(never) == len(self.links):
            self._warn_once("awaited", f"no message yet on {topics}: "
                                       + (wrong or "is each camera driver publishing there? (ros2 topic info "
                                                   "<topic>; the rig file sets the topics)"), period=30.0)
            return
        hint = wrong or ("is each camera driver publishing there? (ros2 topic info <topic>; the rig file sets the "
                         "topics)")
        if self.params.silhouettes == "mask_topic" and all(link.channel.endswith(MASK) for link in never):
            hint = ("silhouettes: mask_topic carves from masks published there (the node's default, masks, means "
                    "mask_topic); for background subtraction set silhouettes: background (config/carver.yaml does), "
                    "with background_dir or ~/capture_background")
        self._warn_once("awaited_some", f"messages arrive on {len(self.links) - len(never)} of {len(self.links)} "
                                        f"camera topics, none yet on {topics}: {hint}", period=30.0)

    def _other_transport(self, links: list) -> str:
        """For silent topics whose other transport has publishers (`/cam0/image_raw/compressed` where the
        node reads `/cam0/image_raw`, or the reverse): which parameter to set; '' where none has."""
        said = {}
        for link in links:
            found = link.other_transport(self)
            if found:
                name = "mask_transport" if link.channel.endswith(MASK) else "image_transport"
                said.setdefault((name, found[1]), found[0])
        return "; ".join(f"{other} is published: {name}: {value}?" for (name, value), other in said.items())

    def _lost_cb(self, link: CameraLink):
        def cb(info):
            link.lost = int(info.total_count)
            # on a reliable link, publishing reliable is what it does already: only the profile helps
            other = "" if link.reliability == "reliable" else ", or to publish reliable"
            self._warn_once(("lost", link.topic),
                            f"{link.topic}: the transport lost {link.lost} messages so far on this {link.reliability} "
                            f"link; images between processes on one host (large ones, or several moderate ones a "
                            f"frame set: Fast DDS's shared memory segment is 512 KB) need the publisher to run with "
                            f"FASTRTPS_DEFAULT_PROFILES_FILE=$(voxel-carving fastdds-profile){other} "
                            f"(README: Large images between processes)", period=30.0)
        return cb

    # --- callbacks (executor thread): cheap ------------------------------------------------------
    def _image_cb(self, channel: str, topic: str, cls=Image):
        """Callback for an Image or CompressedImage (`cls`) topic: serialized bytes (raw subscriptions),
        or a message object (bag processing)."""
        cam = camera_of(channel)

        def cb(msg):
            # a camera's rate: its images, or its masks where no images come (none subscribed, or its image
            # topic logged silent)
            if not channel.endswith(MASK) or not self._image_subscriptions or cam in self._imageless or \
                    cam in self._dead_logged:
                self.rates[cam].tick()
            stamp = cdr.stamp_ns(msg) if isinstance(msg, bytes) else stamp_ns(msg.header)
            if stamp <= 0:  # no header (a truncated message), a stamp before 1970, or none set (0)
                self.bad[cam] += 1
                why = (f"message of {len(msg)} bytes has no header" if isinstance(msg, bytes) and len(msg) < 12
                       else "header.stamp is 0: the driver does not stamp its images, or a simulation has not "
                            "started its clock yet (expected each image's capture time, seconds since 1970 or sim "
                            "time)" if stamp == 0
                       else f"header.stamp {stamp / 1e9:.3f} s is negative (expected seconds since 1970 or sim time)")
                self._warn_once(("bad", cam), f"{topic}: {why}; dropped")
                return
            with self._lock:  # sets are queued under the lock: the taker and the executor's poll form them
                jumps = self.sync.jumps
                sets = self.sync.add(channel, stamp, (topic, cls, msg))
                if self.sync.jumps != jumps:
                    self.get_logger().info(f"{topic}: time went back (a bag looped or replayed again?): "
                                           f"{self.sync.jump_reason}; synchroniser restarted")
                for s in sets:
                    self._submit(s)
        return cb

    def _info_cb(self, cam: str, topic: str):
        def cb(msg):
            self._info_pending[cam] = (topic, msg)
        return cb

    def _poll(self) -> None:
        with self._lock:  # in order with the taker's (a set formed on either thread goes out in stamp order)
            for s in self.sync.poll():
                self._submit(s)
            dead = set(self.sync.dead())
            received = {ch: st.received for ch, st in self.sync.stats.items()}
            off = self.sync.off_clock(camera_of) if self.set_rate.since_last() > self.set_rate.window else ""
        if off:  # messages arrive and are dropped as too far apart: whose stamps, in the log too
            self._warn_once("off_clock", f"no frame set forms: {off}", period=10.0)
        # a camera logged silent stays so until it sends again: the whole stream pausing (every camera
        # silent: no camera is dead then) brings none back (it logged "messages again" for cameras that
        # never published)
        dead |= {ch for ch, n in self._dead_logged.items() if received.get(ch) == n}
        if dead != set(self._dead_logged):  # a camera going silent, or back: in the log, not only /diagnostics
            for ch in sorted(dead - set(self._dead_logged)):
                self.get_logger().warning(f"{self._channel_topic(ch)}: no message for over "
                                          f"{self.params.camera_timeout:g} s while the other cameras publish: "
                                          f"{self.without_a_camera([ch])}")
            for ch in sorted(set(self._dead_logged) - dead):
                if ch in received:
                    self.get_logger().info(f"{self._channel_topic(ch)}: messages again")
            self._dead_logged = {ch: self._dead_logged.get(ch, received.get(ch)) for ch in dead}

    def without_a_camera(self, channels=()) -> str:
        """What the node does while a camera is dead (degraded_mode), in the words of its log and status;
        channels: the dead ones. A camera whose images stopped and whose masks come still carves where
        images only colour (silhouettes mask_topic, method visual_hull)."""
        p = self.params
        if p.degraded_mode != "continue":
            return "waiting for it"
        dead = set(self.sync.dead())
        colour_only = (p.silhouettes == "mask_topic" and p.method not in PHOTO_METHODS)
        paint = [ch for ch in channels if colour_only and not ch.endswith(MASK) and ch + MASK not in dead]
        if not paint:
            return "carving without it"
        if len(channels) == 1:
            return "colouring without it (its masks still carve)"
        gone = sorted({camera_of(ch) for ch in channels if ch not in paint} - set(paint))
        said = f"colouring without {', '.join(paint)} (" + ("its masks" if len(paint) == 1 else "their masks") + \
            " still carve)"
        return said + (f"; carving without {', '.join(gone)}" if gone else "")

    def _channel_topic(self, channel: str) -> str:
        """The topic a synchroniser channel listens on (the channel's name where none is linked)."""
        return next((link.topic for link in self.links.values() if link.channel == channel), channel)

    def flush_sync(self) -> None:
        """End of input (a bag): the synchroniser emits what it holds for a better match."""
        with self._lock:
            for s in self.sync.flush():
                self._submit(s)

    def _submit(self, fs: FrameSet) -> None:
        self.set_rate.tick()
        self.formed_rate.tick()
        if not self._threaded:
            self._process_safely(fs)
            return
        with self._cond:
            while len(self._pending) >= self.params.worker_queue:
                self._pending.popleft()  # the newest sets matter most live
                # busy: every worker is carving, and sets come faster than they carve; burst: a worker
                # waits, but more sets came at once than the queue holds (messages that arrived late
                # together, or held for a camera until it was declared dead)
                busy = self._carving >= len(self._workers)
                self.drops["busy" if busy else "burst"] += 1
                if busy:
                    self.busy_rate.tick()
            self._pending.append(fs)
            self._cond.notify_all()  # not notify(): it could wake a worker waiting for its turn, not an idle one

    # --- worker -------------------------------------------------------------------------------
    def _work(self, worker: int, workers: int) -> None:
        name_os_thread("vc_worker" if workers == 1 else f"vc_worker{worker}")
        if workers > 1:  # thread-local: each worker's kernels share the cores with the other workers'
            numba.set_num_threads(max(1, numba.config.NUMBA_NUM_THREADS // workers))
        while True:
            with self._cond:
                while not self._pending and not self._stop:
                    self._cond.wait(0.5)
                if self._stop:
                    return
                fs = self._pending.popleft()
                ticket = self._tickets if workers > 1 else None
                self._tickets += 1
                self._carving += 1
            try:
                self._process_safely(fs, worker, ticket)
            finally:
                with self._cond:
                    self._carving -= 1

    @contextmanager
    def _turn_of(self, stage: str, ticket: int | None):
        """Run the block when every set taken before `ticket` has passed `stage` (no ticket: at once);
        a node shutting down abandons the set (Stopped)."""
        if ticket is None:
            yield
            return
        with self._cond:
            while self._turn[stage] < ticket and not self._stop:
                self._cond.wait(0.5)
            if self._stop:
                raise Stopped
        try:
            yield
        finally:
            self._pass(stage, ticket)

    def _pass(self, stage: str, ticket: int | None) -> None:
        """`ticket` is through `stage`: the turn moves on over every ticket through it in a row (a set
        dropped early passes here ahead of its turn, and must not let the sets after it overtake the
        ones before it)."""
        if ticket is not None:
            with self._cond:
                passed = self._passed[stage]
                if ticket >= self._turn[stage]:
                    passed.add(ticket)
                while self._turn[stage] in passed:
                    passed.discard(self._turn[stage])
                    self._turn[stage] += 1
                self._cond.notify_all()

    def _process_safely(self, fs: FrameSet, worker: int = 0, ticket: int | None = None) -> None:
        try:
            self.process(fs, worker, ticket)
        except Stopped:  # the node is shutting down: the set is abandoned
            return
        except Exception as e:  # one bad set must never kill the node
            if not self.context.ok() or self._stop:  # shutting down (Ctrl-C, SIGTERM): nowhere left to publish it
                return
            with self._lock:
                self.drops["error"] += 1
            self.error_rate.tick()
            # bad input (a background of another size than a camera's CameraInfo) in one line; a bug
            # with its traceback
            why = str(e) if isinstance(e, InputError) else f"{e}\n{traceback.format_exc()}"
            # rate-limited per kind of failure (its type and where it was raised): a second, different one is
            # logged too, not only counted
            tb = traceback.extract_tb(e.__traceback__)[-1:] or [None]
            where = (tb[0].filename, tb[0].lineno) if tb[0] is not None else None
            self._warn_once(("error", type(e), where), f"frame set at {fs.stamp_ns} ns failed: {why}", error=True)
        finally:  # a set that failed or was dropped half way must not hold up the ones after it
            self._pass("prepare", ticket)
            self._pass("publish", ticket)

    def _warn_once(self, key, text: str, error: bool = False, period: float = 5.0) -> None:
        """Log at most once per `period` seconds per key (a bad camera at 30 Hz must not flood)."""
        now = time.monotonic()
        if now - self._warned.get(key, -1e9) >= period:
            self._warned[key] = now
            # one call site per severity: rclpy refuses a second severity from the same line (ValueError)
            if error:
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)

    def _adopt_camera_info(self, cam, image_shape) -> None:
        """Take a pending CameraInfo for a camera without rig intrinsics, if it matches the image."""
        item = self._info_pending.pop(cam.name, None)
        if item is None:
            return
        topic, msg = item
        try:
            info = camera_info_intrinsics(msg, topic)  # binning, ROI and the lens model as image_geometry reads them
        except ConversionError as e:
            self.bad[cam.name] += 1
            self._warn_once(("info", cam.name), str(e))
            return
        K, D, w, h, model = info.K, info.D, info.width, info.height, info.distortion_model
        ih, iw = image_shape[:2]
        if (w, h) != (iw, ih):
            self._warn_once(("info", cam.name), f"{topic}: CameraInfo says {w}x{h} but camera '{cam.name}' "
                                                f"images are {iw}x{ih}; not trusted")
            return
        if not cam.has_intrinsics or not np.allclose(cam.K, K) or not np.array_equal(cam.D, D) or \
                cam.distortion_model != model:
            with self._lock:
                cam.set_intrinsics(K, D, w, h, model)
                self._reconstructors.clear()
                self._note_reset(f"intrinsics of camera '{cam.name}' changed")
            self.get_logger().info(f"camera '{cam.name}': intrinsics from {topic} (fx {K[0, 0]:.1f}, {w}x{h})")

    def _convert(self, fs: FrameSet) -> tuple[dict, dict]:
        """RGB images and mono masks by camera; a rejected message is in neither (and counted)."""
        images, masks = {}, {}
        for channel, (topic, cls, msg) in fs.items.items():
            is_mask = channel.endswith(MASK)
            cam_name = camera_of(channel)
            cam = self.rig.camera(cam_name)
            compressed = isinstance(msg, CompressedImage) if cls is None else cls is CompressedImage
            try:
                if isinstance(msg, bytes):
                    msg = cdr.RawCompressedImage(msg, topic) if compressed else cdr.RawImage(msg, topic)
                if is_mask:
                    arr = compressed_to_mono(msg, topic) if compressed else image_to_mono(msg, topic)
                elif compressed:
                    arr = compressed_to_rgb(msg, topic)
                else:
                    arr = image_to_rgb(msg, topic)
                if cam.name in self._info_cameras:
                    self._adopt_camera_info(cam, arr.shape)
                if cam.has_intrinsics and arr.shape[:2] != (cam.height, cam.width):
                    if not is_mask and self.params.silhouettes == "mask_topic" and cam.same_aspect(arr):
                        arr = cv2.resize(arr, (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)
                    else:
                        raise ConversionError(f"{topic}: image is {arr.shape[1]}x{arr.shape[0]}, camera "
                                              f"'{cam.name}' is {cam.width}x{cam.height}")
            except ConversionError as e:
                self.bad[cam_name] += 1
                self._warn_once(("bad", cam_name), f"{e}; message dropped")
                continue
            (masks if is_mask else images)[cam_name] = arr
        return images, masks

    def _update_state(self, extra: str | None = None) -> str:
        p = self.params
        no_info = [c.name for c in self.rig.cameras if not c.has_intrinsics]
        if extra:
            self.state = extra
        elif no_info:
            self.state = f"waiting for camera_info of {', '.join(no_info)}"
        elif p.silhouettes == "background" and len(self.backgrounds) < len(self.rig.cameras):
            missing = [n for n in self.rig.names if n not in self.backgrounds]
            self.state = (f"no background for {', '.join(missing)}: call ~/capture_background with the scene "
                          f"empty, or set background_dir")
            learner = self.learner  # the worker clears it when learning is done: read it once
            if learner is not None:
                got, n = learner.progress
                self.state = f"learning background: {got}/{n} frame sets"
        else:
            self.state = "ok"
        return self.state

    def _note_reset(self, why: str) -> None:
        """The reconstructors were cleared: the next stream of every worker starts from scratch, for `why`."""
        self._reset_reason, self._reason_told = why, set()

    def _reconstructor(self, names: tuple, worker: int = 0) -> Reconstructor:
        with self._lock:
            rec = self._reconstructors.get((worker, names))
            if rec is None:
                bgs = {n: self.backgrounds[n] for n in names if n in self.backgrounds}
                # carve_votes is bounded by the cameras live (degraded mode carves with fewer)
                p = self.params.replace(carve_votes=min(self.params.carve_votes, len(names)))
                rec = Reconstructor(self.rig.subset(names), p, bgs if self.params.silhouettes == "background" else None,
                                    cost_by_work=self._cost_by_work)
                # why this stream starts from scratch: the node's first frame set, a reset or parameter
                # change (which cleared the reconstructors), or another set of live cameras
                told = worker in self._reason_told
                rec.stream.reset((None if told else self._reset_reason)
                                 or f"cameras changed: {len(names)} of {len(self.rig.names)} live")
                self._reason_told.add(worker)
                # kept: the whole rig's and this subset's (each holds grid-sized buffers and a stream whose
                # state is stale once another subset carved): cameras that come and go add none
                whole = tuple(self.rig.names)
                for key in [k for k in self._reconstructors if k[0] == worker and k[1] != whole]:
                    del self._reconstructors[key]
                self._reconstructors[(worker, names)] = rec
            return rec

    def process(self, fs: FrameSet, worker: int = 0, ticket: int | None = None) -> dict | None:
        """Convert, segment, carve and publish one frame set; returns the outputs published (or None).
        With several workers (`ticket` given) the conversion and the publication take their turn in the
        order the sets were taken; the carving runs beside the other workers'."""
        t0 = time.perf_counter()
        p = self.params
        with self._turn_of("prepare", ticket):
            waited = time.perf_counter() - t0
            prepared = self._prepare(fs, p, worker)
        if prepared is None:
            return None
        images, masks, present, rec, t_convert = prepared
        # a reconstructor's first set may be the first use of a method's kernels since they changed (a
        # runtime method change): numba compiles them for minutes, so say so instead of looking hung
        say = (lambda: self.get_logger().info(f"the first frame set with method {p.method} is still carving after "
                                              f"{COMPILE_NOTICE_S:g} s: numba is compiling its kernels (once: "
                                              f"they are cached for the next start)"))
        try:
            with notice_if_slow(COMPILE_NOTICE_S, say) if not rec.stream.frames else nullcontext():
                r = rec.reconstruct({n: images[n] for n in present if n in images},
                                    {n: masks[n] for n in present} if masks else None, stamp=fs.stamp_ns / 1e9)
        except FrameSetError as e:
            with self._lock:
                self.drops["invalid"] += 1
            self._warn_once("invalid", str(e))
            return None
        if self._stop:  # the node stopped while this set carved (destroy_node waits only WORKER_JOIN_S)
            raise Stopped()
        t2 = time.perf_counter()
        header = Header(frame_id=self.frame_id)
        header.stamp.sec, header.stamp.nanosec = divmod(fs.stamp_ns, 1_000_000_000)
        xyz, rgb = r.points(p.output_voxels)
        cloud = pointcloud2_msg(xyz, rgb, header)
        markers = None
        if p.publish_markers and (not self._threaded or self.pub_markers.get_subscription_count() > 0):
            markers = self.marker_bytes(r, header)
        t3 = time.perf_counter()
        with self._turn_of("publish", ticket):
            waited += time.perf_counter() - t3
            times = {"convert": t_convert, "messages": t3 - t2, "total": time.perf_counter() - t0 - waited}
            return self._publish(fs, p, rec, r, cloud, markers, header, times)

    def _prepare(self, fs: FrameSet, p: CarverParams, worker: int) -> tuple | None:
        """The frame set's images and masks, the cameras it carves with and their reconstructor (None: the
        set is dropped, and counted)."""
        t0 = time.perf_counter()
        images, masks = self._convert(fs)
        t_convert = time.perf_counter() - t0
        with self._lock:  # ~/reset and ~/capture_background replace it from the executor thread
            learner = self.learner
        if learner is not None and learner.add(images):
            bgs = learner.result()
            with self._lock:
                if self.learner is learner:  # not reset or restarted meanwhile
                    self.backgrounds.update(bgs)
                    self._reconstructors.clear()
                    self._note_reset("background learned")
                    self.learner = None
                    self.get_logger().info(f"background learned for {', '.join(sorted(bgs))}")
        # a camera counts when it brought what carving needs: its mask (mask_topic), its image (silhouettes
        # from images, and the photo methods, which test colours in every view they carve with); an image
        # rejected where images only colour leaves its mask to carve (a rejected message is in neither dict)
        needs_image = p.silhouettes != "mask_topic" or p.method in PHOTO_METHODS
        present = [n for n in self.rig.names
                   if (p.silhouettes != "mask_topic" or n in masks) and (not needs_image or n in images)]
        if len(present) < len(self.rig.names) and (p.degraded_mode == "wait" or not present):
            with self._lock:
                self.drops["incomplete"] += 1
            return None
        if self._update_state() != "ok":
            with self._lock:
                self.drops["not_ready"] += 1
            return None
        rec = self._reconstructor(tuple(present), worker)
        if self._last_present.get(worker) not in (None, tuple(present)) and rec.stream.frames:
            # this camera subset's stream last carved before another subset did: its result is stale
            rec.stream.reset(f"cameras changed: {len(present)} of {len(self.rig.names)} live")
        self._last_present[worker] = tuple(present)
        return images, masks, present, rec, t_convert

    def _publish(self, fs: FrameSet, p: CarverParams, rec: Reconstructor, r, cloud, markers, header,
                 times: dict) -> dict:
        """Publish a carved frame set and account for it (its turn: one publisher at a time, in order)."""
        t0 = time.perf_counter()
        self.pub_cloud.publish(cloud)
        if markers is not None:
            self.pub_markers.publish(markers)
        if p.publish_silhouettes:
            self._publish_silhouettes(rec, r.silhouettes, header)
        publish = time.perf_counter() - t0
        self.out_rate.tick()
        self.processed += 1
        self.occupied = r.occupied
        tm = self.timing
        tm["convert"].add(times["convert"])
        # the stages this frame set had (a photo method's colours are in photo), and their parts: the
        # octree alone; a photo method's views, calibration and seeded start
        for key in (*STAGES, *PARTS):
            if key in r.timings:
                tm[key].add(r.timings[key])
        if r.photo is not None:
            self.photo_last = {"rounds": r.photo.rounds, "tested": r.photo.tested, "carved": r.photo.carved,
                               "threshold_scale": r.photo.test.scale if r.photo.test is not None else 1.0}
        self._count_seeding(r.seed)
        self.findings = r.findings
        self.carved_without = [n for n in self.rig.names if n not in rec.rig.names]  # silent, or rejected
        for f in r.findings:
            self._warn_once(("finding",) + f.key, f.text, period=30.0)
        tm["messages"].add(times["messages"])
        tm["total"].add(times["total"] + publish)
        tm["latency"].add((self.now_ns() - fs.stamp_ns) / 1e9)
        outputs = {"cloud": cloud, "markers": markers, "reconstruction": r, "missing": fs.missing}
        if self.on_output is not None:
            self.on_output(fs, outputs)
        return outputs

    def _count_seeding(self, seed) -> None:
        sd = self.seeding
        sd["carved_again_share"], sd["unexplained_share"] = seed.seed_share, seed.unexplained_share
        sd["detections"] += seed.detections
        sd["seeded_frames"] += seed.seeded
        # why the last frame set was carved from scratch ('' when seeded): a pause because seeding cost
        # more than scratch, dynamic off, visual_hull, a reset
        sd["last_reason"] = seed.reason
        if seed.reset and self.processed > 1:
            sd["resets"] += 1
            sd["last_reset"] = seed.reason

    def marker_bytes(self, r, header) -> bytes:
        """Serialized MarkerArray: a CUBE_LIST of the output voxels and the volume's box."""
        xyz, rgb = r.points(self.params.output_voxels)
        if len(xyz) > self.params.max_marker_voxels:
            keep = np.linspace(0, len(xyz) - 1, self.params.max_marker_voxels).astype(np.int64)
            xyz, rgb = xyz[keep], rgb[keep]
        g = r.grid
        return marker_array_cdr([
            cube_list(header.frame_id, header.stamp, "voxels", 0, xyz, rgb, g.voxel_size),
            box_lines(header.frame_id, header.stamp, "volume", 1, g.min, g.max, g.voxel_size * 0.5,
                      (0.8, 0.8, 0.2, 1.0)),
        ])

    def _publish_silhouettes(self, rec: Reconstructor, sils: list | None, header) -> None:
        """The silhouettes the frame set was carved from (none when silhouettes: none)."""
        for cam, sil in zip(rec.rig.cameras, sils or []):
            pub = self._pub_sil.get(cam.name)
            if pub is None:
                pub = self._pub_sil[cam.name] = self.create_publisher(Image, f"~/silhouette/{cam.name}", 2)
            pub.publish(mono_to_image_msg(sil * 255, header))

    # --- services, parameters, diagnostics ------------------------------------------------------
    def _srv_capture_background(self, request, response):
        n = self.params.background_frames
        with self._lock:
            self.learner = BackgroundLearner(self.rig.names, n)
        response.success = True
        response.message = f"learning the empty scene from the next {n} frame sets (watch /diagnostics)"
        self.get_logger().info(response.message)
        return response

    def _srv_reset(self, request, response):
        with self._lock:
            self.sync.reset()
            self.learner = None
            self._reconstructors.clear()
            self._note_reset("~/reset")
            with self._cond:  # under the lock: no set formed before the reset is queued after it
                self._pending.clear()
        response.success = True
        response.message = "synchroniser queues and temporal state cleared"
        self.get_logger().info(f"~/reset: {response.message}")
        return response

    def _on_set_parameters(self, params):
        # silhouettes: masks is the node's mask_topic (as at start), so its own value is no change
        params = [Parameter("silhouettes", value="mask_topic") if p.name == "silhouettes" and p.value == "masks" else p
                  for p in params]
        result, new, rebuild = parameters.check_change(self.params, params)
        if result.successful and self._wants_images(new) and not self._image_subscriptions:
            what = f"method {new.method}" if new.method in PHOTO_METHODS else "colour: true"
            result.successful = False
            result.reason = (f"{what} needs the camera images, which this node does not subscribe to (it started "
                             f"with silhouettes: mask_topic, colour: false, method visual_hull): restart it with "
                             f"the new values")
        if result.successful and self._imageless and new.method in PHOTO_METHODS:  # (silhouettes: never live)
            result.successful = False
            result.reason = (f"method {new.method} needs every camera's images, and "
                             f"{', '.join(sorted(self._imageless))} sends none (only masks)")
        if result.successful and new.carve_votes > len(self.rig.cameras):
            result.successful = False
            result.reason = (f"carve_votes: {new.carve_votes} is more than the {len(self.rig.cameras)} cameras of "
                             f"the rig")
        if result.successful:
            try:  # what the rig cannot run (voxel_coloring around the volume, a grid larger than memory,
                # more carve_votes than cameras) is refused here, not per frame; the grid needs no intrinsics
                if self.rig.has_intrinsics:
                    Reconstructor(self.rig, new)
                else:
                    grid_for(self.rig, new)
            except InputError as e:
                result.successful, result.reason = False, str(e)
        if result.successful:
            changed = [f.name for f in dataclasses.fields(new) if getattr(new, f.name) != getattr(self.params, f.name)]
            carving = [n for n in changed if n not in NODE_ONLY and n not in STREAM_RULES]
            with self._lock:
                self.params = new
                if carving:  # the reconstruction's inputs or rules changed: every stream from scratch
                    self._reconstructors.clear()
                    self._note_reset(f"parameters changed ({', '.join(carving)})")
                else:  # what is published, queued or synchronised, or when a stream resets: streams go on
                    rules = {n: getattr(new, n) for n in changed if n in STREAM_RULES}
                    for rec in self._reconstructors.values():
                        rec.params = rec.params.replace(**rules)
                if "sync" in rebuild:
                    self._make_sync()
                if "grid" in rebuild:
                    self.get_logger().info("grid parameters changed: grid rebuilt")
        return result

    def _publish_diagnostics(self) -> None:
        self._update_state()
        self.pub_diag.publish(carver_diagnostics(self))

    def destroy_node(self):
        if self._taker is not None:  # no callback after this
            self._taker.stop()
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        deadline = time.monotonic() + WORKER_JOIN_S
        for t in self._workers:
            t.join(timeout=max(deadline - time.monotonic(), 0.0))
        busy = [t.name for t in self._workers if t.is_alive()]
        if busy:  # a daemon: it ends with the process (after a method change it may compile for a minute)
            self.get_logger().info(f"not waiting for {', '.join(busy)}: still carving a frame set (numba compiling "
                                   f"a method's kernels?)")
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(CarverNode, "carver_node", args, usage=parameters.usage(
        "carver_node", "The live carver: synchronised camera images (and masks) in; occupancy (PointCloud2 "
                       "~/occupancy), markers (~/markers) and /diagnostics out. rig_file is required."))


if __name__ == "__main__":
    sys.exit(main())

"""silhouette_node: one camera's images in, its mono8 silhouette (and optionally a small colour image) out.

Runs next to a camera driver so that only masks cross the network to a carver with
`silhouettes: mask_topic`. Same background model and services as the carver (~/capture_background,
~/reset), same silhouette parameters (CarverParams), and /diagnostics.
"""
from __future__ import annotations

import sys
import threading
import time

import cv2
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image
from std_srvs.srv import Trigger

from .. import silhouette
from ..background import BackgroundLearner
from ..capture import CaptureError, read_rgb
from ..params import ParamError
from ..rig import Rig
from ..stats import RateMeter, Samples
from . import parameters
from .spin import run_node
from .qos import CameraLink, camera_qos
from .taker import Taker
from .convert import (ConversionError, compressed_to_rgb, image_to_rgb, mono_to_image_msg, rgb_to_compressed_msg,
                      rgb_to_image_msg)


AWAIT_LOG_S = 5.0  # a node with no input says so after this long, then every 30 s
# the CarverParams fields it reads (--help lists these; the carver's others are taken and unused, so that
# one params file serves both nodes)
READS = ("rig_file", "silhouettes", "bg_threshold", "bg_noise_k", "bg_shadow_min", "bg_chroma_threshold", "morph_open",
         "morph_close", "dark_threshold", "chroma_key", "chroma_threshold", "dark_dilate", "dark_erode",
         "image_transport", "image_reliability", "image_qos_depth", "background_frames", "background_dir",
         "diagnostics_period")


class SilhouetteNode(parameters.NamesUndeclared, Node):
    def __init__(self, node_name: str = "silhouette", **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        self.params = parameters.declare(self)
        camera = self.declare_parameter("camera", "", ParameterDescriptor(
            description="camera name in rig_file (gives the topics and the background file name)")).value
        colour_scale = self.declare_parameter("colour_scale", 0.0, ParameterDescriptor(
            description="also publish ~/colour, the image scaled by this factor (0 = off)")).value
        parameters.refuse_undeclared(self)
        if not self.params.rig_file or not camera:
            raise ParamError("rig_file/camera: both are needed (which camera of which rig this node serves)")
        rig = Rig.load(self.params.rig_file, require_intrinsics=False)
        self.cam = rig.camera(camera)
        if not 0.0 <= float(colour_scale) <= 1.0:
            raise ParamError(f"colour_scale: expected 0..1, got {colour_scale}")
        self.colour_scale = float(colour_scale)
        self.background = None
        if self.params.background_dir:
            f = f"{self.params.background_dir}/{self.cam.name}.png"
            try:
                self.background = read_rgb(f, "background image")
            except CaptureError:
                raise CaptureError(f"background_dir: no readable {f} for camera '{self.cam.name}'") from None
        self.learner = None
        self._learn_lock = threading.Lock()  # the learner: started/cancelled by services, fed by the taker
        self._mismatch = ""  # why images get no mask (a background of another size), for /diagnostics
        self.rate, self.timing, self.rejected, self.published = RateMeter(), Samples(), 0, 0
        self._last_warn = -1e9
        p = self.params
        topic = self.cam.image_topic or f"/{self.cam.name}/image_raw"
        cls = CompressedImage if p.image_transport == "compressed" else Image
        # the input follows its publishers' reliability (image_reliability auto), as the carver's do; its
        # images are taken, and their masks made, on a thread of their own (taker.py: half the executor's
        # cost per image), so timers, services and parameter changes never wait behind an image
        self._taker = Taker(self, name="vc_silhouette")
        self.link = CameraLink(self.cam.name, topic + "/compressed" if cls is CompressedImage else topic, cls,
                               self._on_image, taker=self._taker)
        self.link.follow(self, p)
        self.create_timer(0.25, lambda: self.link.follow(self, self.params))
        self.topic = topic
        # raw and compressed (PNG mask, JPEG colour) side by side, as image_transport does; each is
        # encoded only while someone subscribes to it
        mtopic = self.cam.mask_topic or f"/{self.cam.name}/mask"
        self.pub_mask = self.create_publisher(Image, mtopic, camera_qos(p, publisher=True))
        self.pub_mask_c = self.create_publisher(CompressedImage, mtopic + "/compressed", camera_qos(p, publisher=True))
        self.pub_colour = self.pub_colour_c = None
        if self.colour_scale > 0:
            self.pub_colour = self.create_publisher(Image, "~/colour", camera_qos(p, publisher=True))
            self.pub_colour_c = self.create_publisher(CompressedImage, "~/colour/compressed",
                                                      camera_qos(p, publisher=True))
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # compile (or load from numba's cache) the background kernel now, not on the first image: a
        # first image that waits seconds for it has the camera's next ones pile up behind it
        t = time.perf_counter()
        tiny = np.zeros((2, 2, 3), np.uint8)
        silhouette.from_background(tiny, tiny, self.params)
        self.get_logger().info(f"numba kernels ready in {time.perf_counter() - t:.2f} s")
        self.create_service(Trigger, "~/capture_background", self._srv_capture)
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_timer(p.diagnostics_period, self._diagnostics)
        self.add_on_set_parameters_callback(self._on_set)
        self.get_logger().info(f"camera '{self.cam.name}': waiting for images on {self.link.topic}")
        self._started = time.monotonic()
        self.create_timer(AWAIT_LOG_S, self._say_what_is_awaited)
        self._taker.start()  # last: a node that fails to build leaves no thread behind

    def destroy_node(self):
        self._taker.stop()  # no image callback after this
        return super().destroy_node()

    def _awaited(self) -> str:
        """What the node waits for ('' when images flow)."""
        if self.rate.count == 0:
            return f"waiting for the first image on {self.link.topic}"
        if not self.rate.recent():
            return f"no image on {self.link.topic} for over {self.rate.window:g} s"
        return ""

    def _say_what_is_awaited(self) -> None:
        what = self._awaited()
        if what and time.monotonic() - self._last_warn > 30:
            self._last_warn = time.monotonic()
            found = self.link.other_transport(self)
            ask = (f"{found[0]} is published: image_transport: {found[1]}?" if found else
                   f"is the camera driver publishing there? ros2 topic info {self.link.topic}")
            self.get_logger().warning(f"{what} ({time.monotonic() - self._started:.0f} s since start; {ask})")

    def _on_image(self, msg) -> None:
        self.rate.tick()
        t0 = time.perf_counter()
        try:
            convert = compressed_to_rgb if isinstance(msg, CompressedImage) else image_to_rgb
            rgb = convert(msg, self.topic)
        except ConversionError as e:
            self.rejected += 1
            if time.monotonic() - self._last_warn > 5:
                self._last_warn = time.monotonic()
                self.get_logger().warning(f"{e}; message dropped")
            return
        p = self.params
        with self._learn_lock:
            learner = self.learner
        # fed on this thread only; the median (of background_frames images) outside the lock, so that
        # ~/reset and ~/capture_background never wait behind it
        if learner is not None and learner.add({self.cam.name: rgb}):
            background = learner.result()[self.cam.name]
            with self._learn_lock:
                learned = self.learner is learner  # not replaced or cancelled meanwhile
                if learned:
                    self.background, self.learner = background, None
            if learned:
                self.get_logger().info("background learned")
        if p.silhouettes == "threshold":
            mask = silhouette.from_threshold(rgb, p)
        elif self.background is not None and self.background.shape == rgb.shape:
            mask = silhouette.from_background(rgb, self.background, p)
            self._mismatch = ""
        else:  # no (fitting) background: publish nothing misleading, and say why
            if self.background is not None:
                bh, bw = self.background.shape[:2]
                self._mismatch = (f"the background is {bw}x{bh} but {self.topic} images are {rgb.shape[1]}x"
                                  f"{rgb.shape[0]}: no masks published (call ~/capture_background with the scene "
                                  f"empty, or give a background_dir of this camera's size)")
                if time.monotonic() - self._last_warn > 30:
                    self._last_warn = time.monotonic()
                    self.get_logger().warning(self._mismatch)
            return
        mask255 = mask * np.uint8(255)
        if self.pub_mask.get_subscription_count():
            self.pub_mask.publish(mono_to_image_msg(mask255, msg.header))
        if self.pub_mask_c.get_subscription_count():
            self.pub_mask_c.publish(rgb_to_compressed_msg(mask255, msg.header, fmt="png"))
        if self.pub_colour is not None:
            small = cv2.resize(rgb, None, fx=self.colour_scale, fy=self.colour_scale, interpolation=cv2.INTER_AREA)
            if self.pub_colour.get_subscription_count():
                self.pub_colour.publish(rgb_to_image_msg(small, msg.header))
            if self.pub_colour_c.get_subscription_count():
                self.pub_colour_c.publish(rgb_to_compressed_msg(small, msg.header, fmt="jpeg", quality=90))
        self.published += 1
        self.timing.add(time.perf_counter() - t0)

    def _srv_capture(self, request, response):
        with self._learn_lock:
            self.learner = BackgroundLearner([self.cam.name], self.params.background_frames)
        response.success, response.message = True, f"learning the empty scene from the next " \
                                                   f"{self.params.background_frames} images"
        return response

    def _srv_reset(self, request, response):
        with self._learn_lock:
            self.learner = None
        response.success, response.message = True, "background capture cancelled"
        return response

    def _on_set(self, params):
        result, new, _ = parameters.check_change(self.params, params)
        if result.successful:
            self.params = new
        return result

    def _diagnostics(self) -> None:
        s = DiagnosticStatus(name=f"{self.get_name()}: silhouettes", hardware_id=self.cam.name)
        ready = self.params.silhouettes == "threshold" or self.background is not None
        awaited = self._awaited()
        s.level = DiagnosticStatus.OK if ready and not awaited and not self._mismatch else DiagnosticStatus.WARN
        s.message = awaited or self._mismatch or (
            "ok" if ready else "no background: call ~/capture_background with the scene empty")
        sm = self.timing.summary()
        s.values = [KeyValue(key="input_rate_hz", value=f"{self.rate.rate():.3g}"),
                    KeyValue(key="published", value=str(self.published)),
                    KeyValue(key="rejected_messages", value=str(self.rejected)),
                    KeyValue(key="processing_ms.median", value=f"{1e3 * sm['median']:.3g}"),
                    KeyValue(key=f"{self.cam.name}.qos", value=f"{self.link.reliability} ({self.link.why})")]
        arr = DiagnosticArray(status=[s])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)


def node_name_for(argv: list) -> str:
    """The node's default name: silhouette_<camera> where the command line sets `-p camera:=<name>`, so that
    one node per camera gets names (and parameter services, diagnostics) of its own; `silhouette` where
    it does not (a params file; `-r __node:=...` names it either way)."""
    ros = argv[argv.index("--ros-args") + 1:] if "--ros-args" in argv else []
    for flag, value in zip(ros, ros[1:]):
        if flag in ("-p", "--param") and value.startswith("camera:="):
            # a node name takes letters, digits and _: cam-3 names silhouette_cam_3
            camera = "".join(ch if ch.isascii() and (ch.isalnum() or ch == "_") else "_"
                             for ch in value.split(":=", 1)[1].strip().strip("'\""))
            if camera:
                return f"silhouette_{camera}"
    return "silhouette"


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    return run_node(lambda: SilhouetteNode(node_name_for(argv)), "silhouette_node", args, usage=parameters.usage(
        "silhouette_node", "One camera's images in, its mono8 silhouette out on the camera's mask_topic (raw and "
                           "/compressed); rig_file and camera are required. The carver's other parameters are "
                           "taken and unused (one params file serves both).",
        {"camera": ("", "camera name in rig_file (its topics and background file name)"),
         "colour_scale": (0.0, "also publish ~/colour, the image scaled by this factor (0 = off)")}, names=READS))


if __name__ == "__main__":
    sys.exit(main())

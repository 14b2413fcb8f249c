"""Bags <-> capture folders, and offline processing of a bag through the carver node.

capture_to_bag: Image (or CompressedImage) and CameraInfo per camera, stamped from the frame index
and a rate, with the rig (and backgrounds, truth, frame names) stored as attachments.
process_bag: the carver node in-process with no executor and no threads: every message of the bag
goes straight into the node's callbacks in file order, every frame set is carved (none dropped for
lack of time), and the outputs are written with the input stamps. Same bag in, same bag out.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import rclpy
import yaml
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ..bag import MAX_RATE_HZ, MIN_RATE_HZ, RIG_ATTACHMENT, BagContents, BagError, BagWriter, qos_yaml, read_bag
from ..capture import Capture, CaptureError, write_mono, write_rgb
from ..errors import InputError
from ..params import PHOTO_METHODS, CarverParams
from ..rig import Rig
from ..sync import ApproxTimeSync
from .convert import (ConversionError, camera_info_intrinsics, camera_info_msg, compressed_to_mono, compressed_to_rgb,
                      image_to_mono, image_to_rgb, rgb_to_compressed_msg, rgb_to_image_msg, stamp_ns)
from .msgtypes import message_class

FRAMES_ATTACHMENT = "frames.yaml"      # frame name -> stamp (ns): keeps names through a round trip
DEFAULT_START_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00:00Z: fixed, so the same capture gives the same bag
SENSOR_QOS = qos_yaml("best_effort", "volatile", 5)
# capture_to_bag's rate, Hz: a frame at least every 1000 s and at most every microsecond keeps the integer-ns
# stamps exact to 0.1 % of a period and, for any capture's frame count, far inside int64


def _topics(cam) -> tuple[str, str, str]:
    return (cam.image_topic or f"/{cam.name}/image_raw", cam.camera_info_topic or f"/{cam.name}/camera_info",
            cam.mask_topic or f"/{cam.name}/mask")


def _header(stamp_ns: int, frame_id: str):
    from std_msgs.msg import Header

    h = Header(frame_id=frame_id)
    h.stamp.sec, h.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return h


def _png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb)
    return buf.tobytes()


def capture_to_bag(capture, out, rate: float = 30.0, compressed: str | None = None, masks: bool = False,
                   compression: str = "zstd", start_ns: int = DEFAULT_START_NS, progress=None) -> dict:
    """Write a capture folder as a bag; returns counts, `gaps`: the neighbouring frame names ('a -> b')
    whose numbers skip some (`gap_seconds`: the time between them), and `same_number`: those that give
    one number ('1 = 01'). `compressed` is None, 'jpeg' or 'png'. Frames named by numbers are stamped
    by number (frame n at n / rate after the first), so a gap in the names is a gap in time, to which
    process and the node apply seed_max_gap as to a live stream's; other names, and numbers given
    twice, are stamped by order."""
    cap = capture if isinstance(capture, Capture) else Capture(capture)
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and MIN_RATE_HZ <= rate <= MAX_RATE_HZ):
        raise InputError(f"--rate: expected a frame rate from {MIN_RATE_HZ:g} to {MAX_RATE_HZ:,.0f} Hz, got {rate!r}")
    if compressed not in (None, "jpeg", "png"):
        raise InputError(f"--compressed: expected jpeg or png, got {compressed!r}")
    if masks and not any(cap.mask_path(c.name, f) for c in cap.rig.cameras for f in cap.frames):
        raise InputError(f"--masks: {cap.root} has no masks (masks/<camera>/<frame>.png): no mask topic to write")
    frames, n_masks = {}, 0
    numbers = [int(f) for f in cap.frames] if all(f.isdecimal() for f in cap.frames) else None
    # two names of one number (1 and 01; the capture lists them side by side): by order, said
    same = [f"{a} = {b}" for a, b, na, nb in zip(cap.frames, cap.frames[1:], numbers or [], (numbers or [])[1:])
            if na == nb]
    if same:
        numbers = None
    named = list(zip(cap.frames, cap.frames[1:], numbers or [], (numbers or [])[1:]))
    skips = [(a, b, (nb - na) / rate) for a, b, na, nb in named if nb - na != 1]
    gaps = [f"{a} -> {b}" for a, b, _ in skips]
    with BagWriter(out, compression=compression) as w:
        w.attach(RIG_ATTACHMENT, yaml.safe_dump(cap.rig.to_dict(), sort_keys=False).encode(), start_ns)
        for cam in cap.rig.cameras:
            try:
                w.attach(f"background/{cam.name}.png", _png(cap.background(cam.name)), start_ns, "image/png")
            except CaptureError:
                pass
        for i, frame in enumerate(cap.frames):
            stamp = start_ns + int(round((numbers[i] - numbers[0] if numbers else i) * 1e9 / rate))
            frames[frame] = stamp
            for cam in cap.rig.cameras:
                img_topic, info_topic, mask_topic = _topics(cam)
                h = _header(stamp, cam.name)
                w.write(info_topic, "sensor_msgs/msg/CameraInfo", serialize_message(camera_info_msg(cam, h)), stamp,
                        qos=SENSOR_QOS)
                rgb = cap.image(cam.name, frame)
                if compressed:
                    msg = rgb_to_compressed_msg(rgb, h, fmt=compressed, quality=92)
                    w.write(img_topic + "/compressed", "sensor_msgs/msg/CompressedImage", serialize_message(msg),
                            stamp, qos=SENSOR_QOS)
                else:
                    w.write(img_topic, "sensor_msgs/msg/Image", serialize_message(rgb_to_image_msg(rgb, h)), stamp,
                            qos=SENSOR_QOS)
                if masks and cap.mask_path(cam.name, frame):
                    w.write(mask_topic, "sensor_msgs/msg/Image",
                            serialize_message(rgb_to_image_msg(cap.mask(cam.name, frame), h, "mono8")), stamp,
                            qos=SENSOR_QOS)
                    n_masks += 1
            truth = cap.root / "truth" / f"{frame}.npz"
            if truth.is_file():
                w.attach(f"truth/{frame}.npz", truth.read_bytes(), stamp, "application/x-npz")
            if progress:
                progress(i + 1, len(cap.frames))
        w.attach(FRAMES_ATTACHMENT, yaml.safe_dump(frames).encode(), start_ns)
        count = w.count
    return {"frames": len(frames), "messages": count, "gaps": gaps, "gap_seconds": [t for _, _, t in skips],
            "same_number": same, "masks": n_masks, "mask_slots": len(frames) * len(cap.rig.cameras) if masks else 0}


@dataclass
class BagRig:
    """What a bag says about its rig: the rig, backgrounds, truth and frame names (attachments)."""

    rig: Rig
    backgrounds: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)   # frame name -> npz bytes
    frames: dict = field(default_factory=dict)  # frame name -> stamp ns
    problems: list = field(default_factory=list)  # the container's damage (truncated, bad CRC...), found reading it
    rig_differs: str = ""  # how a rig file given for the bag differs from the one it carries ('' the same)


def rig_difference(rig: Rig, own: Rig) -> str:
    """How `rig` differs from the rig a bag carries, `own`, in a few words ('' where it does not)."""
    only = sorted(set(rig.names) - set(own.names))
    if only:
        return (f"camera(s) {', '.join(only)} of {rig.source} are not in the rig the bag carries "
                f"({', '.join(own.names)})")
    moved = []
    for cam in rig.cameras:
        other = own.camera(cam.name)
        shift = float(np.linalg.norm(cam.centre - other.centre))
        turn = float(np.degrees(np.arccos(np.clip((np.trace(cam.R @ other.R.T) - 1) / 2, -1.0, 1.0))))
        how = ([f"moved {shift:.3g}"] if shift > 1e-6 * max(1.0, float(np.linalg.norm(other.centre))) else []) + \
            ([f"turned {turn:.2g} degrees"] if turn > 1e-4 else [])
        if how:
            moved.append(f"'{cam.name}' {' and '.join(how)}")
        elif cam.has_intrinsics and other.has_intrinsics and not np.allclose(cam.K, other.K, rtol=1e-6, atol=1e-9):
            moved.append(f"'{cam.name}' with other intrinsics")
    if not moved:
        return ""
    return (f"{rig.source} is not the rig the bag carries: camera {moved[0]}"
            + (f", and {len(moved) - 1} more camera(s) differ" if len(moved) > 1 else ""))


def bag_attachments(path, rig_file=None) -> BagRig:
    contents = BagContents()
    for _ in read_bag(path, topics=(), contents=contents):
        pass
    att = contents.attachments
    if rig_file:
        rig = Rig.load(rig_file, require_intrinsics=False)
    elif RIG_ATTACHMENT in att:
        rig = Rig.from_dict(yaml.safe_load(att[RIG_ATTACHMENT].decode()), source=f"{path}:{RIG_ATTACHMENT}",
                            require_intrinsics=False)
    elif contents.problems:  # a damaged file: its damage is the news, not the attachment it lost with it
        raise BagError(f"{contents.problems[0]}; no {RIG_ATTACHMENT} attachment could be read "  # (it names the file)
                       f"(give the rig file with --rig to use what is left)")
    else:
        raise BagError(f"{path}: no {RIG_ATTACHMENT} attachment; give the rig file (--rig RIG.yaml)")
    out = BagRig(rig, problems=list(contents.problems))
    if rig_file and RIG_ATTACHMENT in att:  # said, not refused: a corrected calibration is a reason to give one
        try:
            own = Rig.from_dict(yaml.safe_load(att[RIG_ATTACHMENT].decode()), source=f"{path}:{RIG_ATTACHMENT}",
                                require_intrinsics=False)
        except InputError:
            own = None
        out.rig_differs = "" if own is None else rig_difference(rig, own)
    for name, data in att.items():
        if name.startswith("background/") and name.endswith(".png"):
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if img is not None:
                out.backgrounds[name[len("background/"):-4]] = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        elif name.startswith("truth/") and name.endswith(".npz"):
            out.truth[name[len("truth/"):-4]] = data
    if FRAMES_ATTACHMENT in att:
        out.frames = {str(k): int(v) for k, v in yaml.safe_load(att[FRAMES_ATTACHMENT].decode()).items()}
    return out


def _camera_topics(rig: Rig) -> dict:
    """topic -> (camera, kind) for every topic a camera may be recorded on."""
    m = {}
    for cam in rig.cameras:
        img, info, mask = _topics(cam)
        m[img], m[img + "/compressed"] = (cam.name, "image"), (cam.name, "image")
        m[info], m[mask], m[mask + "/compressed"] = (cam.name, "info"), (cam.name, "mask"), (cam.name, "mask")
    return m


def _one_transport(topics: dict, have: set, p: CarverParams, report) -> dict:
    """topics (_camera_topics) less, where a bag holds a camera's images or masks both raw and compressed
    (a silhouette_node publishes both), the one the transport parameter does not name: each frame would
    be fed twice (the second copy dropped as stale, and counted so)."""
    out = dict(topics)
    for topic, (cam, kind) in topics.items():
        if kind == "info" or topic.endswith("/compressed") or not {topic, topic + "/compressed"} <= have:
            continue
        name = "mask_transport" if kind == "mask" else "image_transport"
        keep, drop = ((topic + "/compressed", topic) if getattr(p, name) == "compressed" else
                      (topic, topic + "/compressed"))
        del out[drop]
        report(f"{topic} is recorded raw and compressed: reading {keep} ({name}: {getattr(p, name)})")
    return out


def _decode(bm, cls, report, bad: dict):
    try:
        return deserialize_message(bm.data, cls)
    except Exception as e:  # noqa: BLE001 (any CDR damage)
        bad[bm.topic] = bad.get(bm.topic, 0) + 1
        if bad[bm.topic] == 1:
            report(f"{bm.topic}: message at {bm.log_time} ns does not deserialize as {bm.type_name} ({e}); skipped")
        return None


def bag_to_capture(path, out, rig_file=None, slop: float = 0.0, report=print) -> dict:
    """Write a bag's camera images (and masks) as a capture folder; frame sets by stamp within `slop`
    (0 = auto: a quarter of the fastest camera's frame period, see sync.py). Returns counts, with what
    was not written by channel and cause (the keys of process_bag's: sync_drops, left_incomplete,
    bad_messages)."""
    meta = bag_attachments(path, rig_file)
    if meta.rig_differs:
        report(f"{path}: {meta.rig_differs}: the capture gets {rig_file}")
    rig = meta.rig
    out = Path(out)
    topics = _camera_topics(rig)
    with_masks = _has_mask_topics(path, rig)
    channels = rig.names + ([n + "/mask" for n in rig.names] if with_masks else [])
    sync = ApproxTimeSync(channels, slop, queue_size=100, timeout=1e9)
    names_by_stamp = {v: k for k, v in meta.frames.items()}
    bad: dict = {}
    n_sets = 0
    contents = BagContents()

    def write_set(fs):
        nonlocal n_sets
        name = names_by_stamp.get(fs.stamp_ns, f"{n_sets:06d}")
        for channel, arr in fs.items.items():
            if channel.endswith("/mask"):
                write_mono(out / "masks" / channel[:-5] / f"{name}.png", arr)
            else:
                write_rgb(out / "images" / channel / f"{name}.png", arr)
        if name in meta.truth:
            (out / "truth").mkdir(parents=True, exist_ok=True)
            (out / "truth" / f"{name}.npz").write_bytes(meta.truth[name])
        n_sets += 1

    for bm in read_bag(path, topics=list(topics), contents=contents):
        cam_name, kind = topics[bm.topic]
        cls = message_class(bm.type_name)
        if cls is None or (kind == "info" and rig.camera(cam_name).has_intrinsics):
            continue
        msg = _decode(bm, cls, report, bad)
        if msg is None:
            continue
        if kind == "info":  # a pose-only rig camera: its intrinsics from its first CameraInfo, as the node takes them
            try:
                info = camera_info_intrinsics(msg, bm.topic)
            except ConversionError as e:
                report(f"{e}; skipped")
                bad[bm.topic] = bad.get(bm.topic, 0) + 1
                continue
            rig.camera(cam_name).set_intrinsics(info.K, info.D, info.width, info.height, info.distortion_model)
            continue
        stamp = stamp_ns(msg.header)
        compressed = isinstance(msg, CompressedImage)
        try:
            if kind == "mask":
                arr = compressed_to_mono(msg, bm.topic) if compressed else image_to_mono(msg, bm.topic)
            else:
                arr = compressed_to_rgb(msg, bm.topic) if compressed else image_to_rgb(msg, bm.topic)
        except ConversionError as e:
            report(f"{e}; skipped")
            bad[bm.topic] = bad.get(bm.topic, 0) + 1
            continue
        arr = _check_size(path, bm.topic, arr, rig.camera(cam_name), rig, resize=kind != "mask")
        for fs in sync.add(cam_name + ("/mask" if kind == "mask" else ""), stamp, arr):
            write_set(fs)
    for fs in sync.flush():  # the end of the bag: a set held for a better match is final now
        write_set(fs)
    for p in contents.problems:
        report(p)
    sync_drops = {c: dict(s.drops) for c, s in sync.stats.items() if s.drops}
    left = {c: sync.queued(c) for c in sync.channels if sync.queued(c)}
    if n_sets == 0:
        lost = "; ".join(f"{what}: {', '.join(f'{c} {v}' for c, v in sorted(d.items()))}" for what, d in
                         (("dropped by the synchroniser", {c: sum(v.values()) for c, v in sync_drops.items()}),
                          ("left in incomplete sets", left)) if d)
        raise BagError(f"{path}: no complete frame set of cameras {', '.join(rig.names)} on their image topics"
                       + (f" ({lost})" if lost else ""))
    lacking = [c.name for c in rig.cameras if not c.has_intrinsics]
    if lacking:  # a capture no command could read
        raise BagError(f"{path}: no intrinsics for camera(s) {', '.join(lacking)}: the rig gives only their poses and "
                       f"the bag has no CameraInfo on {', '.join(_topics(rig.camera(c))[1] for c in lacking[:3])}"
                       f"{' ...' if len(lacking) > 3 else ''}; give a rig file with intrinsics (--rig)")
    backgrounds = {cam: bg for cam, bg in meta.backgrounds.items() if cam in rig.names}  # (the rig's cameras')
    for cam, bg in backgrounds.items():
        backgrounds[cam] = _check_size(path, f"background/{cam}.png", bg, rig.camera(cam), rig, resize=True)
    out.mkdir(parents=True, exist_ok=True)
    rig.save(out / "rig.yaml")
    for cam, bg in backgrounds.items():
        write_rgb(out / "background" / f"{cam}.png", bg)
    return {"frames": n_sets, "skipped_messages": sum(bad.values()), "sync_drops": sync_drops,
            "left_incomplete": left, "bad_messages": dict(bad)}


def _check_size(path, what: str, arr: np.ndarray, cam, rig: Rig, resize: bool = False) -> np.ndarray:
    """The bag image at its rig camera's size: of the same aspect (within a pixel) and resize, scaled
    as the node scales it (a silhouette node's quarter-size colour beside full-size masks); of another,
    the rig is not the bag's (a capture written with it could not be read back: every image refused)."""
    if not cam.has_intrinsics or arr.shape[:2] == (cam.height, cam.width):
        return arr
    if resize and cam.same_aspect(arr):
        return cv2.resize(arr, (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)
    raise BagError(f"{path}: {what}: image is {arr.shape[1]}x{arr.shape[0]}, camera '{cam.name}' of {rig.source} is "
                   f"{cam.width}x{cam.height}: that rig is not this bag's (--rig)")


def _bag_topics(path) -> set:
    """The topics a bag holds; read once per file as it is (process asks three times: each read scans the
    file, 0.1 s for 14 MB)."""
    st = Path(path).stat()
    return set(_topics_of(str(Path(path).resolve()), st.st_size, st.st_mtime_ns))


@functools.lru_cache(maxsize=8)
def _topics_of(path: str, size: int, mtime_ns: int) -> frozenset:
    contents = BagContents()
    for _ in read_bag(path, topics=(), contents=contents):
        pass
    return frozenset(ch.topic for ch in contents.channels.values())


def _has_mask_topics(path, rig: Rig) -> bool:
    masks = {t for t, (_, kind) in _camera_topics(rig).items() if kind == "mask"}
    return bool(masks & _bag_topics(path))


def absent_cameras(path, rig: Rig, p: CarverParams) -> tuple[dict, dict]:
    """(camera -> why) for the rig cameras the bag cannot carve with (no mask topic where silhouettes
    come from masks, no image topic where they come from images or a photo method tests colours), and
    for those it has masks of but no images to colour from."""
    have = _bag_topics(path)
    absent, uncoloured = {}, {}
    for cam in rig.cameras:
        img, _, mask = _topics(cam)
        need = [("mask", mask)] if p.silhouettes == "mask_topic" else []
        if p.silhouettes != "mask_topic" or p.method in PHOTO_METHODS:
            need.append(("image", img))
        for kind, topic in need:
            if not {topic, topic + "/compressed"} & have and cam.name not in absent:
                absent[cam.name] = f"camera '{cam.name}' has no {kind} topic ({topic} or {topic}/compressed)"
        if cam.name not in absent and p.colour and not {img, img + "/compressed"} & have:
            uncoloured[cam.name] = f"camera '{cam.name}' has no image topic ({img} or {img}/compressed)"
    return absent, uncoloured


def resolve_silhouettes(path, meta: BagRig, p: CarverParams, report=None, asked: str | None = None) -> CarverParams:
    """The offline default `masks` means, in a bag: its mask topics if it has them, else background
    subtraction (said through `report`). asked: where the user gave `silhouettes: masks` themselves
    (a --set, a params file): then a bag without mask topics is refused, as `reconstruct` refuses a
    capture without masks, instead of carving something else than was asked for."""
    p = p.validate()
    if p.silhouettes == "masks":
        if _has_mask_topics(path, meta.rig):
            return p.replace(silhouettes="mask_topic")
        if asked:
            raise BagError(f"{path}: no mask topics for the rig's cameras, and {asked} asks for silhouettes: masks "
                           f"(leave it out for background subtraction, or set silhouettes: background or threshold)")
        have = _bag_topics(path)
        images = [_topics(cam)[0] for cam in meta.rig.cameras]
        if not any({t, t + "/compressed"} & have for t in images):  # said before a fallback it cannot carve with
            damage = f"{meta.problems[0]}; and it has" if meta.problems else f"{path}:"  # (the damage first)
            raise BagError(f"{damage} no image or mask topics for the rig's cameras ({images[0]} or "
                           f"{images[0]}/compressed, {_topics(meta.rig.cameras[0])[2]}, ...): nothing to carve")
        if not p.background_dir and not meta.backgrounds:
            damage = f"{meta.problems[0]}; and it has" if meta.problems else f"{path}:"  # (the damage first)
            raise BagError(f"{damage} no mask topics for the rig's cameras and no background images (attachments) "
                           f"to subtract: set background_dir, or silhouettes: threshold for a dark backdrop")
        p = p.replace(silhouettes="background")
        if report is not None:
            source = (f"the images in background_dir {p.background_dir}" if p.background_dir
                      else "the bag's background images")
            report(f"{path} has no mask topics for the rig's cameras: silhouettes from background subtraction "
                   f"of {source} (--set silhouettes=threshold for a dark backdrop)")
    return p


def process_bag(path, out, params: CarverParams | None = None, rig_file=None, copy_inputs: bool = False,
                compression: str = "zstd", report=print, progress=None, info=None, attachments=None,
                masks_asked: str | None = None) -> dict:
    """Run the carver on every frame set of a bag; write occupancy, markers and diagnostics. `report`
    gets what went wrong, `info` what was decided for the user (silhouettes from background);
    `attachments` (name -> bytes) go into the output beside the rig; masks_asked: as
    resolve_silhouettes' `asked`."""
    from .carver_node import CarverNode
    from .diagnostics import carver_diagnostics

    meta = bag_attachments(path, rig_file)
    if meta.rig_differs:
        report(f"{path}: {meta.rig_differs}: carving with {rig_file}")
    p = resolve_silhouettes(path, meta, params or CarverParams(), info, masks_asked)
    absent, uncoloured = absent_cameras(path, meta.rig, p)
    # carved from its masks, its images neither subscribed nor waited for (the node's imageless)
    blind = bool(uncoloured) and len(uncoloured) == len(meta.rig.cameras) - len(absent)  # none to colour from
    for why in uncoloured.values():
        report(f"{path}: {why}: " + ("the clouds are not coloured" if blind
                                     else "carved from its masks, coloured from the other cameras"))
    if blind:
        p = p.replace(colour=False)
    if absent:  # known for the whole bag: carve every set with the others (live, such a camera times out)
        if p.degraded_mode == "wait" or len(absent) == len(meta.rig.cameras):
            whys = list(absent.values())
            damage = f"{meta.problems[0]}; then " if meta.problems else ""  # cameras lost in a truncated file
            raise BagError(f"{path}: {damage}no frame set can be carved"
                           + (" (degraded_mode: wait)" if p.degraded_mode == "wait" else "") + ": "
                           + "; ".join(whys[:3]) + (f" and {len(whys) - 3} more" if len(whys) > 3 else ""))
        kept = [n for n in meta.rig.names if n not in absent]
        for why in absent.values():
            report(f"{path}: {why}: carving with the other {len(kept)} cameras")
        meta.rig = meta.rig.subset(kept)
        if p.carve_votes > len(kept):  # as live, where votes are bounded by the cameras that publish
            p = p.replace(carve_votes=len(kept))
    # (after the cameras the bag has nothing of are set aside: those need no background either)
    missing = [c for c in meta.rig.names if c not in meta.backgrounds]
    if p.silhouettes == "background" and not p.background_dir and missing:
        raise BagError(f"{path}: silhouettes 'background' but no background attachment for {', '.join(missing)}; "
                       f"set background_dir or use another silhouette source")
    topics = _one_transport(_camera_topics(meta.rig), _bag_topics(path), p, info or (lambda line: None))
    overrides = [Parameter(k, value=v) for k, v in p.to_dict().items() if k != "rig_file"
                 and not (isinstance(v, list) and not v)]
    bag_now = [0.0]
    ctx = Context()
    rclpy.init(context=ctx, args=[])  # the command line is ours, not ROS arguments
    writer = BagWriter(out, compression=compression)
    stats = {"sets": 0, "clouds": 0, "skipped": {}, "carve_ms": [], "total_ms": []}
    try:
        # offline, the node's info lines (QoS links to publishers that will never exist) are noise; its
        # warnings and errors still show
        rclpy.logging.set_logger_level("voxel_carver", rclpy.logging.LoggingSeverity.WARN)
        node = CarverNode(context=ctx, threaded=False, rig=meta.rig, sync_clock=lambda: bag_now[0],
                          now_ns=lambda: int(round(bag_now[0] * 1e9)),
                          backgrounds={c: bg for c, bg in meta.backgrounds.items() if c in meta.rig.names},
                          parameter_overrides=overrides, cost_by_work=True,  # same bag in, same clouds out
                          imageless=() if not p.colour else set(uncoloured))
        rig_yaml = yaml.safe_dump(meta.rig.to_dict(), sort_keys=False).encode()
        writer.attach(RIG_ATTACHMENT, rig_yaml)
        for name, data in (attachments or {}).items():
            writer.attach(name, data)
        base = f"/{node.get_name()}"
        cloud_qos = qos_yaml("reliable", "volatile", 2)

        def on_output(fs, o):
            stats["clouds"] += 1
            r = o["reconstruction"]
            stats["carve_ms"].append(1e3 * (r.timings.get("carve", 0.0) + r.timings.get("photo", 0.0)))
            stats["total_ms"].append(1e3 * r.seconds)  # the stages, not their parts again
            writer.write(f"{base}/occupancy", "sensor_msgs/msg/PointCloud2", serialize_message(o["cloud"]),
                         fs.stamp_ns, qos=cloud_qos)
            if o["markers"] is not None:
                writer.write(f"{base}/markers", "visualization_msgs/msg/MarkerArray", o["markers"], fs.stamp_ns,
                             qos=cloud_qos)

        node.on_output = on_output
        callbacks = {}
        for topic, (cam, kind) in topics.items():
            if kind == "info":
                callbacks[topic] = node._info_cb(cam, topic)
            elif kind == "mask" and p.silhouettes == "mask_topic":
                callbacks[topic] = node._image_cb(cam + "/mask", topic, None)
            elif kind == "image" and (p.silhouettes != "mask_topic" or p.colour):
                callbacks[topic] = node._image_cb(cam, topic, None)
        contents = BagContents()
        bad: dict = {}
        last_diag = None
        n = 0
        for bm in read_bag(path, contents=contents):
            if copy_inputs:
                writer.write(bm.topic, bm.type_name, bm.data, bm.log_time, bm.publish_time,
                             qos=bm.channel.metadata.get("offered_qos_profiles"))
            cb = callbacks.get(bm.topic)
            if cb is None:
                continue
            cls = message_class(bm.type_name)
            if cls is None or cls not in (Image, CompressedImage, CameraInfo):
                if bm.topic not in stats["skipped"]:
                    report(f"{bm.topic}: type {bm.type_name!r} is not a camera message; skipped")
                stats["skipped"][bm.topic] = stats["skipped"].get(bm.topic, 0) + 1
                continue
            msg = _decode(bm, cls, report, bad)
            if msg is None:
                continue
            bag_now[0] = bm.log_time / 1e9
            cb(msg)
            n += 1
            if last_diag is None or bm.log_time - last_diag >= p.diagnostics_period * 1e9:
                last_diag = bm.log_time
                writer.write("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                             serialize_message(carver_diagnostics(node)), bm.log_time)
            if progress and n % 50 == 0:
                progress(n)
        node.flush_sync()  # the end of the bag: a set held for a better match is final now
        stats["left_incomplete"] = {c: node.sync.queued(c) for c in node.sync.channels if node.sync.queued(c)}
        writer.write("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                     serialize_message(carver_diagnostics(node)), int(bag_now[0] * 1e9))
        for line in contents.problems:
            report(line)
        stats["sets"] = node.sync.sets_emitted
        stats["drops"] = dict(node.drops)
        stats["sync_drops"] = {c: dict(s.drops) for c, s in node.sync.stats.items() if s.drops}
        stats["bad_messages"] = dict(node.bad) | {k: v for k, v in bad.items()}
        stats["seeding"] = dict(node.seeding)
        node.destroy_node()
    finally:
        writer.close()
        rclpy.shutdown(context=ctx)
    return stats

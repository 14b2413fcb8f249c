"""`voxel-carving`: offline command line (synthesise, import, reconstruct, evaluate captures)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from .bag import MAX_RATE_HZ, MIN_RATE_HZ
from .capture import Capture, CaptureError, image_writable, load_truth, select_frames, write_rgb
from .carving.visual_hull import MAX_CAMERAS
from .errors import InputError
from .export import save_result, write_ply
from .importers import MAX_PAD
from . import outputs
from .metrics import compare, outside_share, resample
from .outputs import CAPTURE_FILES, OutputError, check_folder, check_output, output_path
from .params import (METHODS, SEEDED_METHODS, CarverParams, ParamError, load_yaml, params_file_values,
                     unknown_parameters)
from .pipeline import Reconstruction, Reconstructor, grid_for
from .preview import contact_sheet, estimate_up
from .progress import COMPILE_NOTICE, COMPILE_NOTICE_S, Progress, notice_if_slow
from .video import END as VIDEO_END, import_video

# bad input (every InputError names it) and files that cannot be read or written; anything else is a
# bug and keeps its traceback
USER_ERRORS = (InputError, OSError)
MAX_PIXELS = 2**30  # OpenCV's default CV_IO_MAX_IMAGE_PIXELS: a larger image would not read back
IMPORT_FILES = ("rig.yaml", "images/*/*", "masks/*/*.png")  # what the image importers write (and may replace)
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}  # metres per unit of a calibration's translations
RECONSTRUCT_OUTPUTS = ("*.npz", "*.ply", "*_preview.png", "metrics.json")  # what --overwrite may replace
OUTSIDE_WARN = 0.01  # eval warns when more of the truth than this lies outside the reconstructed box
EXIT_SIGPIPE = 141  # 128 + SIGPIPE: what the shell reports for a C tool whose reader went away
MAX_VIEWS = 64  # preview --views: a contact sheet of more tiles than this is no longer a preview
# capture-to-bag --rate: stamps are integer nanoseconds from 2026; a frame at least every 1000 s and at most
# every microsecond (no camera is faster; the rounding of a stamp stays under 0.1 % of a period) keeps them exact
# and, for any number of frames a capture holds, within int64
# parameters only the live node reads (topics, transport, synchroniser, workers, outputs on topics)
LIVE_ONLY = frozenset({"rig_file", "sync_slop", "camera_timeout", "degraded_mode", "queue_size", "worker_queue",
                       "workers", "image_transport", "mask_transport", "image_reliability", "image_qos_depth",
                       "background_frames", "publish_markers", "max_marker_voxels", "publish_silhouettes",
                       "diagnostics_period", "seed_max_gap"})
DEMO_RENDERS = ("frame_*.png",)  # what demo writes in OUT/ (and replaces there on a rerun)
DEMO_MARK = "voxel-carving-demo.yaml"  # attachment that marks OUT.mcap as demo's own (a rerun may replace it)


class _Formatter(argparse.HelpFormatter):
    """Help that states each option's default and choices; a fixed width, so that the README's synopsis
    (voxel-carving synopsis) does not depend on the terminal."""

    def __init__(self, prog):
        super().__init__(prog, width=100, max_help_position=32)

    def _get_help_string(self, action):
        text = action.help or ""  # choices show in the option's {a,b}
        d = action.default
        shown = d not in (None, False, argparse.SUPPRESS, []) and "default" not in text
        if shown and (action.option_strings or action.nargs in ("?", "*")):
            text += " (default: %(default)s)"
        return text


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line, `voxel-carving CMD: error: ...` and exit 2, like the commands' own errors;
    the subcommands' parsers are of this class too (argparse makes them with the parent's class)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return n


def int_range(lo: int, hi: int | None = None, why: str = ""):
    """argparse type: an integer from `lo` to `hi` (no upper bound when None); `why` explains the bound."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is None or n < lo or (hi is not None and n > hi):
            want = f"an integer from {lo} to {hi}" if hi is not None else f"an integer >= {lo}"
            raise argparse.ArgumentTypeError(f"expected {want}{why}, got {text!r}")
        return n
    return parse


def number(lo: float = 0.0, hi: float | None = None, above: bool = False, unit: str = ""):
    """argparse type: a finite number >= lo (> lo with `above`), at most `hi` when given."""
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            x = math.nan
        low_ok = x > lo if above else x >= lo
        if not (math.isfinite(x) and low_ok and (hi is None or x <= hi)):
            if hi is not None:
                want = f"a number from {_num(lo)} to {_num(hi)}{unit}"
            else:
                want = f"a finite number {'>' if above else '>='} {_num(lo)}{unit}"
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return x
    return parse


def _num(x: float) -> str:
    """1000000.0 -> '1,000,000', 0.001 -> '0.001' (bounds in messages)."""
    return f"{x:,.0f}" if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def remap_item(text: str) -> str:
    """argparse type: FROM:=TO, both valid ROS topic names (rclpy's own check, where rclpy is installed)."""
    if ":=" not in text:
        raise argparse.ArgumentTypeError(f"expected FROM:=TO, got {text!r}")
    try:
        from .ros.replay import topic_problem
    except ImportError:  # no ROS here: the replay command says so
        return text
    for name in (part.strip() for part in text.split(":=", 1)):
        why = topic_problem(name)
        if why:
            raise argparse.ArgumentTypeError(f"{text!r}: {name!r} is not a valid topic name ({why})")
    return text


def frame_range(text: str) -> range:
    """argparse type: video frame indices START:STOP[:STEP] (STOP excluded, as a Python slice; STOP may be
    empty: to the end)."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        start = int(parts[0] or 0)
        stop = int(parts[1]) if parts[1] else VIDEO_END
        step = int(parts[2]) if len(parts) == 3 and parts[2] else 1
        if start < 0 or stop <= start or step < 1:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP[:STEP] with 0 <= START < STOP and STEP >= 1 "
                                         f"(e.g. 0:400:10), got {text!r}") from None
    return range(start, stop, step)


def fraction(text: str) -> float:
    """argparse type: a number in [0, 1]."""
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number from 0 to 1, got {text!r}")
    return x


def image_size(text: str) -> tuple[int, int]:
    """argparse type: WIDTHxHEIGHT in pixels, at most MAX_PIXELS in all."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        w = h = 0
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 320x240, got {text!r}")
    if w * h > MAX_PIXELS:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_PIXELS:,} pixels (OpenCV's read limit), got {text} "
                                         f"= {w * h:,}")
    return w, h


def image_name(text: str) -> str:
    """argparse type: an output file name whose extension OpenCV can write."""
    if not image_writable(text):
        raise argparse.ArgumentTypeError(f"expected an image file name ending in .png, .jpg or .jpeg, got {text!r}")
    return text


def _params_from(args, **defaults) -> CarverParams:
    """Defaults <- --params FILE <- --set k=v and dedicated flags; validated, errors name the parameter.
    A parameter given both ways with two values is refused (which one was meant is not ours to guess)."""
    base = CarverParams.from_yaml(args.params) if args.params else CarverParams(**defaults)
    changes = {}
    for item in args.set or []:
        if "=" not in item:
            raise ParamError(f"--set: expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        value = load_yaml(v)  # numbers read as a ROS params file reads them (1e-2 is a float)
        if k.strip() in changes and changes[k.strip()] != value:  # which one was meant is not ours to guess
            raise ParamError(f"--set {k.strip()}={changes[k.strip()]} and --set {item.strip()} disagree: give "
                             f"{k.strip()} once")
        changes[k.strip()] = value
    flags = {}
    for flag, name in (("method", "method"), ("voxel_size", "voxel_size"), ("resolution", "resolution"),
                       ("silhouettes", "silhouettes"), ("outside", "outside"), ("ply", "output_voxels")):
        if getattr(args, flag, None) is not None:
            flags[name] = (f"--{flag.replace('_', '-')} {getattr(args, flag)}", getattr(args, flag))
    if getattr(args, "bounds", None):
        given = "--bounds " + " ".join(f"{v:g}" for v in args.bounds)
        flat = [a for a, lo, hi in zip("xyz", args.bounds[:3], args.bounds[3:]) if not lo < hi]
        if flat:  # (named as given, not as the parameters it sets)
            raise ParamError(f"{given}: expected XMIN YMIN ZMIN XMAX YMAX ZMAX, each minimum below its maximum "
                             f"(not so along {', '.join(flat)})")
        flags["volume_min"], flags["volume_max"] = (given, list(args.bounds[:3])), (given, list(args.bounds[3:]))
    if getattr(args, "dense", False):
        flags["octree"] = ("--dense", False)
    if getattr(args, "dynamic", None) is not None:
        flags["dynamic"] = ("--dynamic" if args.dynamic else "--no-dynamic", args.dynamic)
    for name, (given, value) in flags.items():
        if name in changes and changes[name] != value:
            raise ParamError(f"--set {name}={changes[name]} and {given} disagree: give {name} once")
        changes[name] = value
    if changes.get("voxel_size") and "resolution" in changes:  # one of them would be ignored without a word
        raise ParamError(f"voxel_size {changes['voxel_size']} and resolution {changes['resolution']} both given: "
                         f"resolution counts voxels along the volume's longest edge only when voxel_size is 0; "
                         f"give one of them")
    unknown_parameters(changes, "--set")
    if "rig_file" in changes:  # (in a params file it is the node's, shared with it, and left alone)
        source = ("the bag's rig.yaml attachment, or --rig FILE" if hasattr(args, "rig") else
                  "the capture's rig.yaml" if hasattr(args, "capture") else "the bag's rig.yaml attachment")
        raise ParamError(f"--set rig_file: the node's parameter; this command takes the rig from {source}")
    return dataclasses.replace(base, **changes).validate()


def cmd_synth(args) -> int:
    from .synth import SCENES, synthesize

    w, h = args.size
    scene = SCENES.get(args.scene)
    n = args.frames if args.frames is not None else (scene.frames if scene else 1)
    bar = Progress(n, f"synth {args.scene}")
    t = time.perf_counter()
    # a folder of its own: old files of another scene would be reconstructed with the new ones
    with output_path(args.out, (), args.overwrite, ours=CAPTURE_FILES) as tmp:
        synthesize(args.scene, tmp, n_cameras=args.cameras, frames=n, size=(w, h), layout=args.layout,
                   resolution=args.resolution, noise=args.noise, seed=args.seed, progress=bar.update)
    print(f"wrote {args.out}: scene {args.scene}, {args.cameras} cameras ({args.layout}) at {w}x{h}, "
          f"{n} frame(s) with truth, in {time.perf_counter() - t:.1f} s")
    return 0


def cmd_reconstruct(args) -> int:
    params = _params_from(args)
    cap = Capture(args.capture, partial=True)  # a frame lacking a camera's image is an unusable frame (below)
    frames = select_frames(cap.frames, args.frames)
    if not frames:
        raise CaptureError(f"--frames {args.frames}: selects no frame of {len(cap.frames)}")
    backgrounds = None
    fallback = ""  # why the default silhouettes: masks became background subtraction
    if params.silhouettes == "masks" and not _given(args, "silhouettes", args.silhouettes) \
            and not (cap.root / "masks").is_dir() and (cap.root / "background").is_dir():
        # (as process and demo do on a bag without mask topics: bag-to-capture writes such a folder)
        params = params.replace(silhouettes="background")
        fallback = (f"{cap.root} has no masks/: silhouettes from background subtraction of its background/ "
                    f"(--silhouettes threshold for a dark backdrop)")
    if params.silhouettes == "masks" and not (cap.root / "masks").is_dir():  # (not a per-frame error for each)
        raise CaptureError(f"{cap.root}: no masks/ folder for silhouettes: masks"
                           f"{'' if _given(args, 'silhouettes', args.silhouettes) else ' (the default)'}; "
                           f"--silhouettes background needs background/<camera>.png, threshold suits a dark "
                           f"backdrop, none carves by colour alone")
    if params.silhouettes == "background":
        backgrounds = {n: cap.background(n) for n in cap.rig.names}
    if params.silhouettes == "mask_topic":
        raise ParamError("silhouettes: mask_topic is for the ROS node; offline use masks")
    explicit = _given(args, "dynamic", args.dynamic)
    photo = params.method in SEEDED_METHODS  # (visual_hull and voxel_coloring carve every frame from scratch)
    gap = where_frames_break(frames)
    off = ""  # why reconstruct turned dynamic off on its own
    restarts = {}  # frame -> why the stream restarts there (numbered frames that skip some)
    if gap and params.dynamic and not explicit:
        restarts = stream_restarts(frames)
        if not restarts:  # names that are not numbers: stills, not a sequence
            params, off = params.replace(dynamic=False), gap
    rec = Reconstructor(cap.rig, params, backgrounds, cost_by_work=True)  # the capture alone decides the result
    _refuse_a_volume_no_camera_sees(cap.rig, rec.grid, params)
    # results are built beside --out and renamed into place at the end: no stale frames for eval, and a
    # failed run leaves an earlier run's results as they were
    with output_path(args.out, [cap.root] + _param_files(args), args.overwrite, ours=RECONSTRUCT_OUTPUTS) as out:
        out.mkdir(parents=True)
        g = rec.grid
        print(f"grid {g.shape[0]}x{g.shape[1]}x{g.shape[2]} voxels of {g.voxel_size:.4g} m, {len(cap.rig.cameras)} "
              f"cameras, {len(frames)} frame(s), "
              f"{'no silhouettes' if params.silhouettes == 'none' else 'silhouettes from ' + params.silhouettes}, "
              f"{'octree' if params.octree else 'dense'}, "
              f"{'dynamic' if params.dynamic and photo else 'each frame from scratch'}",
              file=sys.stderr)
        if fallback:
            print(fallback, file=sys.stderr)
        if params.method != "visual_hull" and params.silhouettes == "none" and params.photo_calibrate:
            # (the calibration reads the hull's rim: without silhouettes there is none, and photo_threshold
            # alone decides; on the Middlebury dino the default carved most of the object away)
            limit = (f"f_threshold {params.f_threshold:g}" if params.consistency == "ftest"
                     else f"photo_threshold {params.photo_threshold:g}")
            print(f"note: {params.method} without silhouettes: the photo test is not calibrated (photo_calibrate "
                  f"needs the hull's rim); {limit} alone decides what is carved", file=sys.stderr)
        unused = sorted({i.split("=", 1)[0].strip() for i in args.set or []} & LIVE_ONLY)
        if unused:  # (a params file shared with the node may hold them: said only for --set)
            print(f"note: --set {', '.join(unused)}: the live node's, not used by reconstruct", file=sys.stderr)
        if off and photo:
            print(f"{off}: each frame carved from scratch; --dynamic to carve them as one stream", file=sys.stderr)
        elif restarts and photo:
            print(f"{gap}: a new stream at each break (its first frame carved from scratch); --dynamic to carve "
                  f"them as one stream", file=sys.stderr)
        elif gap and params.dynamic and photo:
            print(f"note: {gap}: each frame seeded from the one before it all the same (dynamic given)",
                  file=sys.stderr)
        with notice_if_slow(COMPILE_NOTICE_S, lambda: print(COMPILE_NOTICE, file=sys.stderr, flush=True)):
            warm = rec.warmup()
        print(f"numba start-up {warm:.2f} s (compile on first run, cache load after)", file=sys.stderr)
        bar = Progress(len(frames), "reconstruct")
        records = []
        warned: set = set()  # degenerate inputs and results, warned once per cause and camera
        skipped = []  # (frame, why): with --keep-going, the frames whose input could not be used
        for n, frame in enumerate(frames, 1):
            t0 = time.perf_counter()
            if frame in restarts:
                rec.stream.reset(restarts[frame])
            try:
                images = {c: cap.image(c, frame) for c in cap.rig.names}
                masks = {c: cap.mask(c, frame) for c in cap.rig.names} if params.silhouettes == "masks" else None
                t_load = time.perf_counter() - t0
                r = rec.reconstruct(images, masks)
            except InputError as e:  # this frame's files or images (a bug's error is not caught)
                if not args.keep_going:
                    raise InputError(f"frame {frame}: {e}; nothing written (--keep-going skips such frames and "
                                     f"keeps the rest)") from None
                skipped.append((frame, str(e)))
                print(f"error: frame {frame}: {e}: skipped (--keep-going)", file=sys.stderr)
                rec.stream.reset(f"the frame before, {frame}, was skipped (unusable input)")
                bar.update(n, f"{frame}: skipped")
                continue
            for finding in r.findings:
                if finding.key not in warned:
                    warned.add(finding.key)
                    print(f"warning: frame {frame}: {finding.text}", file=sys.stderr)
            t1 = time.perf_counter()
            save_result(out / f"{frame}.npz", r.occupancy, r.grid, r.dense_colours())
            write_ply(out / f"{frame}.ply", *r.points(params.output_voxels))
            if args.preview:
                write_rgb(out / f"{frame}_preview.png",
                          contact_sheet(*r.points("surface"), r.grid, images[cap.rig.names[0]],
                                        up=estimate_up(cap.rig.cameras)))
            ms = {k: round(v * 1e3, 3) for k, v in r.timings.items()}
            ms["load"] = round(t_load * 1e3, 3)
            ms["write"] = round((time.perf_counter() - t1) * 1e3, 3)
            occupied = r.occupied
            record = {"frame": frame, "occupied": occupied, "points": int(len(r.voxels(params.output_voxels))),
                      "cells_tested": r.cells_tested, "ms": ms}
            if r.photo is not None:
                record["photo"] = {"rounds": r.photo.rounds, "tested": r.photo.tested, "carved": r.photo.carved}
            record["seed"] = dataclasses.asdict(r.seed)
            if off and photo:  # (visual_hull's own reason says why it never seeds)
                record["seed"]["reason"] = f"{off}: dynamic turned off by reconstruct"
            records.append(record)
            bar.update(n, f"{frame}: {occupied} voxels, carve {ms['carve'] + ms.get('photo', 0.0):.1f} ms")
        if not records:  # nothing written: the folder is not made (never a success with nothing)
            raise InputError(f"{cap.root}: no frame could be reconstructed; the first skipped, {skipped[0][0]}: "
                             f"{skipped[0][1]}")
        carve = [r["ms"]["carve"] + r["ms"].get("photo", 0.0) for r in records]  # hull + photo carving
        (out / "metrics.json").write_text(json.dumps({
            "capture": str(cap.root), "grid": {"origin": list(g.origin), "voxel_size": g.voxel_size,
                                               "shape": list(g.shape)},
            "params": params.to_dict(), "frames": records,
            "skipped": [{"frame": f, "error": why} for f, why in skipped],
            "carve_ms_median": statistics.median(carve)}, indent=1))
    st, out = rec.stream, Path(args.out)
    print(f"wrote {len(records)} frame(s) to {out}: occupied voxels median "
          f"{int(statistics.median(r['occupied'] for r in records))}, carve median {statistics.median(carve):.1f} ms "
          f"(visual hull{' + ' + params.method if params.method != 'visual_hull' else ''})"
          + (f"; seeded {st.seeded_frames}/{st.frames} frame(s), {st.resets} reset(s), {st.detections} voxel(s) "
             f"new in the silhouettes or unexplained"
             if params.dynamic and photo and len(records) > 1 else ""))
    if skipped:  # a partial result: kept, and not a success
        shown = ", ".join(f for f, _ in skipped[:5]) + (f" and {len(skipped) - 5} more" if len(skipped) > 5 else "")
        print(f"error: {len(skipped)} of {len(frames)} frame(s) skipped for unusable input ({shown}): "
              f"metrics.json lists them with their errors", file=sys.stderr)
        return 1
    return 0


def _refuse_a_volume_no_camera_sees(rig, grid, params) -> None:
    """A working volume outside every camera's view carves nothing in any frame, and one that carve_votes
    cameras do not image at all is carved whole under outside: carve: refused before the run, in one
    line (the node, which cannot refuse a frame set it has not seen, warns instead)."""
    from .health import geometry_findings

    sizes = np.array([(c.width, c.height) for c in rig.cameras])
    findings = geometry_findings(rig.names, rig.projections(), sizes, grid, params.outside)
    units = "".join(f"; {f.text}" for f in findings if f.cause == "units")
    for f in findings:
        if f.cause == "outside_every_view":
            raise InputError(f"{f.text} (here: --bounds, or the rig file's volume){units}")
    blind = [f.camera for f in findings if f.cause == "no_view"]
    # (without silhouettes no camera carves by its view: a photo method starts from the whole volume)
    if params.outside == "carve" and params.silhouettes != "none" and len(blind) >= params.carve_votes:
        names = ", ".join(f"'{n}'" for n in blind[:4]) + (f" and {len(blind) - 4} more" if len(blind) > 4 else "")
        raise InputError(f"the working volume {grid.min.round(3).tolist()} .. {grid.max.round(3).tolist()} does not "
                         f"project into the images of camera(s) {names}: under outside: carve "
                         f"{'it carves' if len(blind) == 1 else 'they carve'} every voxel, so every frame would "
                         f"be empty (here: --bounds, or the rig file's volume; or --outside keep)")


def _param_files(args) -> list:
    """--params FILE, an input like any other (never written over)."""
    return [args.params] if getattr(args, "params", None) else []


def _breaks(frames: list[str]) -> list[tuple[str, str]]:
    """The pairs (a, b) of neighbouring frame names, all integers, where b's number is not a's plus one."""
    return [(a, b) for a, b in zip(frames, frames[1:]) if int(b) - int(a) != 1]


def stream_restarts(frames: list[str]) -> dict:
    """For frame names that are integers: frame -> why a stream restarts there (its number does not follow
    the one before by one); {} when a name is not a number, or none breaks the run."""
    if not all(f.isdecimal() for f in frames):
        return {}
    return {b: f"frame {b} does not follow {a}" for a, b in _breaks(frames)}


def where_frames_break(frames: list[str], shown: int = 3) -> str:
    """'' when the frame names are integers counting up by one (a sequence, not a set of stills), else
    which names break the run, for a user to find them."""
    def listed(items: list) -> str:
        return ", ".join(items[:shown]) + (f" and {len(items) - shown} more" if len(items) > shown else "")

    numbers = [int(f) if f.isdecimal() else None for f in frames]
    if None in numbers:
        return f"frame names are not numbers ({listed([repr(f) for f, n in zip(frames, numbers) if n is None])})"
    gaps = [f"{a} -> {b}" for a, b in _breaks(frames)]
    return f"frame names do not count up by one ({listed(gaps)})" if gaps else ""


def _record(result_dir: Path) -> dict:
    """A results folder's metrics.json as reconstruct wrote it ({}: no readable record, results of another
    tool)."""
    try:
        record = json.loads((result_dir / "metrics.json").read_text())
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def _given(args, name: str, flag) -> bool:
    """Whether the user gave parameter `name` (its dedicated flag's value `flag`, --set or a --params file),
    rather than leaving it to its default."""
    return (flag is not None or any(i.split("=", 1)[0].strip() == name for i in args.set or [])
            or args.params is not None and _params_file_gives(args.params, name))


def _masks_asked(args) -> str | None:
    """Where the user asked for silhouettes: masks themselves (--set, a --params file), or None."""
    for item in reversed(args.set or []):  # the last --set of it decides, over a params file
        name, _, value = item.partition("=")
        if name.strip() == "silhouettes":
            return f"--set {item}" if value.strip() == "masks" else None
    if args.params is not None and params_file_values(args.params).get("silhouettes") == "masks":
        return f"--params {args.params}"
    return None


def _params_file_gives(path, name: str) -> bool:
    """Whether a params file (read and checked by CarverParams.from_yaml before) gives parameter `name`,
    rather than leaving it to its default."""
    return name in params_file_values(path)


def cmd_eval(args) -> int:
    result_dir, cap_dir = Path(args.results), Path(args.truth)
    for out in (args.json, args.plot):  # refused before anything is computed
        if out:
            check_output(out, [result_dir, cap_dir], args.overwrite)
    files = sorted(result_dir.glob("*.npz"))
    if not files:
        raise CaptureError(f"{result_dir}: no <frame>.npz results (run `voxel-carving reconstruct` first)")
    if not (cap_dir / "truth").is_dir():
        raise CaptureError(f"{cap_dir}/truth: not found (expected the capture's truth/<frame>.npz, as `synth` "
                           f"writes them)")
    record = _record(result_dir)
    capture = record.get("capture")  # the capture reconstruct carved them from (None: no readable record)
    carved_from = Path(capture) if isinstance(capture, str) else None
    # (a relative record is the cwd reconstruct ran in: only a capture found there is compared)
    if carved_from is not None and (carved_from / "rig.yaml").is_file() and carved_from.resolve() != cap_dir.resolve():
        print(f"warning: {result_dir} was carved from {carved_from} (its metrics.json), not from {cap_dir}: the "
              f"scores compare another capture's results with this truth", file=sys.stderr)
    skipped = record.get("skipped")
    if isinstance(skipped, list) and skipped:  # reconstruct --keep-going: frames with no result to score
        names = [str(s.get("frame")) if isinstance(s, dict) else str(s) for s in skipped]
        print(f"warning: {result_dir}: reconstruct skipped {len(names)} frame(s) for unusable input "
              f"({', '.join(names[:5])}{' ...' if len(names) > 5 else ''}): not scored", file=sys.stderr)
    rows = []
    skipped_outside = 0
    for f in files:
        truth_path = cap_dir / "truth" / f.name
        if not truth_path.is_file():
            print(f"warning: {truth_path}: no truth for frame '{f.stem}'; skipped", file=sys.stderr)
            continue
        occ, grid, _ = load_truth(f)
        t_occ, t_grid, extra = load_truth(truth_path)
        if args.key != "occupancy":
            if args.key not in extra:
                raise CaptureError(f"{truth_path}: no array '{args.key}' (has occupancy"
                                   f"{''.join(', ' + k for k in extra if extra[k].ndim == 3)})")
            t_occ = extra[args.key]
        inside = resample(t_occ, t_grid, grid)
        if not inside.any() and np.any(t_occ):
            # an empty box against an empty box would score 1.0: nothing of the truth is looked at
            print(f"warning: {f}: none of the truth of frame '{f.stem}' lies inside the reconstructed box "
                  f"{tuple(np.round(grid.min, 3))} .. {tuple(np.round(grid.max, 3))}; not scored", file=sys.stderr)
            skipped_outside += 1
            continue
        m = compare(occ, inside)
        rows.append({"frame": f.stem, **m, "truth_outside": outside_share(t_occ, t_grid, grid)})
    if not rows and skipped_outside:
        raise CaptureError(f"{result_dir}: the truth of every frame lies outside the reconstructed box: nothing to "
                           f"score (reconstruct with --bounds around the object)")
    if not rows:
        raise CaptureError(f"{cap_dir}/truth: no truth matches any result in {result_dir}")
    print(f"{'frame':>12} {'IoU':>7} {'precision':>9} {'recall':>7} {'outside':>7}   (against truth '{args.key}'; "
          f"outside: its share beyond the box)")
    for r in rows:
        print(f"{r['frame']:>12} {r['iou']:7.4f} {r['precision']:9.4f} {r['recall']:7.4f} {r['truth_outside']:7.2%}")
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("iou", "precision", "recall", "truth_outside")}
    print(f"{'mean':>12} {mean['iou']:7.4f} {mean['precision']:9.4f} {mean['recall']:7.4f} "
          f"{mean['truth_outside']:7.2%}")
    worst = max(rows, key=lambda r: r["truth_outside"])
    if worst["truth_outside"] > OUTSIDE_WARN:
        print(f"warning: {worst['truth_outside']:.1%} of the truth of frame '{worst['frame']}' lies outside the "
              f"reconstructed box, where the scores above do not look; reconstruct with --bounds around all of it",
              file=sys.stderr)
    if args.json:
        with output_path(args.json, [result_dir, cap_dir], args.overwrite) as tmp:
            tmp.write_text(json.dumps({"key": args.key, "frames": rows, "mean": mean}, indent=1))
        print(f"wrote {args.json}")  # as --plot says what it wrote
    if args.plot:
        _plot_eval(args.plot, rows, result_dir, args.key)
    return 0


def _plot_eval(path, rows: list, result_dir: Path, key: str) -> None:
    """eval --plot: the per-frame scores, and the reconstruction time per frame from metrics.json (the
    stages of reconstruct, without reading and writing files)."""
    from .plot import frame_chart

    ms = None
    metrics = result_dir / "metrics.json"
    if metrics.is_file():
        per = {f["frame"]: f.get("ms", {}) for f in json.loads(metrics.read_text()).get("frames", [])}
        if all(r["frame"] in per for r in rows):
            ms = [sum(v for k, v in per[r["frame"]].items() if k not in ("load", "write")) for r in rows]
    scores = {k: [r[k] for r in rows] for k in ("iou", "precision", "recall")}
    with output_path(path, [result_dir], True) as tmp:  # checked against the inputs before eval began
        write_rgb(tmp, frame_chart([r["frame"] for r in rows], scores, ms,
                                   f"{result_dir} against truth '{key}': {len(rows)} frames"))
    print(f"wrote {path}")


def cmd_preview(args) -> int:
    inputs = [args.result] + ([args.capture] if args.capture else [])
    check_output(args.out, inputs, args.overwrite)  # refused before anything is read
    occ, grid, extra = load_truth(Path(args.result))
    if not occ.any():
        print(f"warning: {args.result}: 0 occupied voxels; the views show an empty box", file=sys.stderr)
    r = Reconstruction(occ, grid)
    if "colours" in extra:
        ijk = r.surface()
        r.surface_rgb = extra["colours"][ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    image, up, from_cameras = None, (0.0, 0.0, 1.0), []
    if args.from_camera and not args.capture:
        raise CaptureError("preview --from-camera: needs --capture (the rig the camera belongs to)")
    if args.camera and not args.capture:
        raise CaptureError("preview --camera: needs --capture (the rig the camera belongs to)")
    if args.capture:
        cap = Capture(args.capture)
        cam = args.camera or cap.rig.names[0]
        if cam not in cap.rig.names:
            raise CaptureError(f"--camera {cam}: not a camera of {cap.rig.source} "
                               f"(cameras: {', '.join(cap.rig.names)})")
        frame = Path(args.result).stem
        if frame not in cap.frames:
            raise CaptureError(f"{cap.root}: no frame '{frame}' to show beside {args.result}")
        image, up = cap.image(cam, frame), estimate_up(cap.rig.cameras)
        if args.from_camera:
            from_cameras = [cap.rig.camera(cam)]
    with output_path(args.out, inputs, args.overwrite) as tmp:
        write_rgb(tmp, contact_sheet(*r.points("surface"), grid, image, n=args.views, up=up,
                                     from_cameras=from_cameras))
    print(f"wrote {args.out}")
    return 0


def cmd_params(args) -> int:
    """Every parameter with its default, range or choices and how a running node applies a change."""
    p = CarverParams()
    if args.yaml:
        print(yaml.safe_dump({"voxel_carver": {"ros__parameters": p.to_dict()}}, sort_keys=False), end="")
        return 0
    print("| parameter | default | range / choices | change at runtime | meaning |\n|---|---|---|---|---|")
    for f in dataclasses.fields(p):
        m = f.metadata
        rng = ", ".join(m["choices"]) if m["choices"] else (f"{m['lo']} .. {m['hi']}" if m["lo"] is not None else "")
        print(f"| `{f.name}` | `{getattr(p, f.name)!r}` | {rng} | {m['apply']} | {m['doc']} |")
    return 0


def _ros(what: str):
    """Import the ROS layer for a command that needs it, with a one-line hint when it is missing."""
    import importlib.util

    try:
        found = importlib.util.find_spec("rclpy") is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise CaptureError(f"{what} needs ROS 2 (rclpy): pip install \".[ros]\" or source a ROS 2 Jazzy install")


def cmd_fastdds_profile(args) -> int:
    """The Fast DDS profile for large images (camera drivers on the same host need it too)."""
    from .ros import transport  # no rclpy import: the path is a file beside the module

    print(transport.PROFILE)
    return 0


def _gap_against_reconstruct(skips: list[float], rate: float) -> str:
    """Where process on the bag and reconstruct on the capture start streams differently: reconstruct at
    every skip in the numbers, process only past seed_max_gap (its default here). skips: seconds."""
    limit = CarverParams().seed_max_gap
    within = [t for t in skips if t <= limit]
    if not within:
        return ""
    # between one frame's step (seeded) and the shortest skip (a restart)
    value = 0.5 * (1.0 / rate + min(skips))
    return (f"; {len(within)} of them, up to {max(within):.3g} s, are within seed_max_gap's {limit:g} s: process "
            f"seeds across those where reconstruct on the capture restarts (--set seed_max_gap={value:.3g} "
            f"restarts at every skip)")


def cmd_capture_to_bag(args) -> int:
    _ros("capture-to-bag")
    from .ros.bagtools import capture_to_bag

    bar = Progress(1, "capture-to-bag")
    with output_path(args.out, [args.capture], args.overwrite) as tmp:  # also refused: OUT inside the capture
        r = capture_to_bag(args.capture, tmp, rate=args.rate, compressed=args.compressed, masks=args.masks,
                           compression=args.compression,
                           progress=lambda i, n: (setattr(bar, "total", n), bar.update(i)))
    size = Path(args.out).stat().st_size
    with_masks = f", {r['masks']} masks" if args.masks else ""
    print(f"wrote {args.out}: {r['frames']} frame sets, {r['messages']} messages{with_masks}, {size / 1e6:.2f} MB, "
          f"rig attached")
    if args.masks and r["masks"] < r["mask_slots"]:  # (process then waits for the missing ones, or times them out)
        print(f"note: --masks: {r['mask_slots'] - r['masks']} of {r['mask_slots']} camera frames have no mask in "
              f"{args.capture}/masks: their mask topics skip those frame sets", file=sys.stderr)
    if r["gaps"]:
        shown = ", ".join(r["gaps"][:3]) + (f" and {len(r['gaps']) - 3} more" if len(r["gaps"]) > 3 else "")
        print(f"note: frame names skip numbers ({shown}): stamped by number ({args.rate:g} a second), so the "
              f"stamps keep the gaps (process and the node restart a stream where one is longer than "
              f"seed_max_gap){_gap_against_reconstruct(r['gap_seconds'], args.rate)}", file=sys.stderr)
    if r["same_number"]:
        shown = ", ".join(r["same_number"][:3]) + (f" and {len(r['same_number']) - 3} more"
                                                   if len(r["same_number"]) > 3 else "")
        print(f"note: frame names give one number twice ({shown}): every frame stamped by order, 1 / {args.rate:g} "
              f"s apart (gaps in the numbers are not kept)", file=sys.stderr)
    return 0


def cmd_bag_to_capture(args) -> int:
    _ros("bag-to-capture")
    from .ros.bagtools import bag_to_capture

    # an existing CAPTURE is replaced (with --overwrite) only when it holds nothing but what we write
    with output_path(args.capture, [args.bag] + ([args.rig] if args.rig else []), args.overwrite,
                     ours=CAPTURE_FILES) as tmp:
        r = bag_to_capture(args.bag, tmp, rig_file=args.rig, slop=args.slop,
                           report=lambda line: print(f"warning: {line}", file=sys.stderr))
    print(f"wrote {args.capture}: {r['frames']} frame sets ({r['skipped_messages']} messages skipped)")
    for key, label in _SUMMARY:
        if r.get(key):
            print(f"  {label}: {_counts(r[key])}")
    return 0


def _params_for_bag(args) -> CarverParams:
    return _params_from(args)


def cmd_process(args) -> int:
    _ros("process")
    from .ros.bagtools import process_bag

    params = _params_for_bag(args)
    t = time.perf_counter()
    with output_path(args.out, [args.bag] + ([args.rig] if args.rig else []) + _param_files(args),
                     args.overwrite) as tmp:
        st = process_bag(args.bag, tmp, params, rig_file=args.rig, copy_inputs=args.copy_inputs,
                         report=lambda line: print(f"warning: {line}", file=sys.stderr),
                         info=lambda line: print(line, file=sys.stderr), masks_asked=_masks_asked(args))
        if not st["clouds"]:  # nothing carved: no output, and say why (the bag is kept as it was)
            why = "; ".join(f"{label}: {_counts(st[key])}" for key, label in _SUMMARY if st.get(key))
            raise CaptureError(f"{args.bag}: no frame set carved from {st['sets']} formed"
                               f"{' (' + why + ')' if why else ''}; {args.out} not written")
    _print_process_summary(st, args.out, time.perf_counter() - t)
    return 0


_SUMMARY = (("drops", "frame sets not carved"), ("sync_drops", "messages dropped by the synchroniser"),
            ("bad_messages", "messages rejected"), ("left_incomplete", "messages left in incomplete sets"),
            ("skipped", "messages on other topics skipped"))


def _counts(d) -> str:
    """{'cam0': {'stale': 2}, 'cam1': 3} -> 'cam0 stale 2, cam1 3'."""
    if not isinstance(d, dict):
        return str(d)
    return ", ".join(f"{k} {_counts(v)}" for k, v in sorted(d.items()))


def _print_process_summary(st: dict, out, seconds: float) -> None:
    carve, total = statistics.median(st["carve_ms"]), statistics.median(st["total_ms"])
    print(f"wrote {out}: {st['clouds']} occupancy clouds from {st['sets']} frame sets in {seconds:.1f} s; "
          f"median per set: carve {carve:.1f} ms, silhouettes + carve + colour {total:.1f} ms")
    for key, label in _SUMMARY:
        if st.get(key):
            print(f"  {label}: {_counts(st[key])}")


def cmd_replay(args) -> int:
    _ros("replay")
    from .ros.replay import parse_remaps, replay
    from .ros.transport import use_large_image_profile

    print(use_large_image_profile(), file=sys.stderr)  # replay publishes images: its segment carries them
    t = time.perf_counter()
    try:
        r = replay(args.bag, rate=args.rate, fast=args.fast, loop=args.loop, topics=args.topics, delay=args.delay,
                   remap=parse_remaps(args.remap), report=lambda line: print(f"warning: {line}", file=sys.stderr))
    except Terminated:  # a supervisor stopping us: not a success (main says so, exit 143)
        raise
    except KeyboardInterrupt:  # before replay() took over (opening the bag, waiting for subscribers)
        r = {"sent": {}, "interrupted": True}
    n = sum(r["sent"].values())
    if r["interrupted"]:  # Ctrl-C: how a (looped) replay ends; a success only when something was published
        print(f"replay: stopped after {n} messages", file=sys.stderr)
        return 0 if n else 130
    if not n:  # nothing published: not a success
        why = "; ".join([f"{t}: {w}" for t, w in sorted(r["skipped"].items())]
                        + [f"{t}: {k} message(s) that do not deserialize" for t, k in sorted(r["bad"].items())])
        raise InputError(f"{args.bag}: no message replayed{' (' + why + ')' if why else ''}")
    print(f"replayed {n} messages on {len(r['sent'])} topics in {time.perf_counter() - t:.1f} s")
    remaps = parse_remaps(args.remap)
    for topic, k in sorted(r["sent"].items()):
        print(f"  {topic}{' as ' + remaps[topic] if topic in remaps else ''}: {k}")
    for topic, why in sorted(r["skipped"].items()):
        print(f"  {topic}: not replayed ({why})")
    return 0


def find_sample_bag() -> Path:
    """The bundled sample: bags/ in a clone (or cwd), else the installed share folder."""
    here = Path(__file__).resolve().parents[1] / "bags" / "sample.mcap"
    installed = Path(sys.prefix) / "share" / "voxel_carving_ros" / "bags" / "sample.mcap"
    for p in (Path("bags") / "sample.mcap", here, installed):
        if p.is_file():
            return p
    raise CaptureError("demo: no bags/sample.mcap here or in the installed package (run from the repository, "
                       "or give --bag)")


def cmd_demo(args) -> int:
    _ros("demo")
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CompressedImage, Image, PointCloud2

    from .bag import read_bag
    from .ros.bagtools import bag_attachments, process_bag, resolve_silhouettes
    from .ros.convert import compressed_to_rgb, image_to_rgb, read_pointcloud2, stamp_ns

    bag = Path(args.bag) if args.bag else find_sample_bag()
    out = str(args.out)[:-len(".mcap")] if str(args.out).endswith(".mcap") else str(args.out)  # OUT.mcap given
    out_bag, out_dir = Path(f"{out}.mcap"), Path(out)
    sources = [bag] + _param_files(args)
    # decided before any work: OUT.mcap and OUT/ are never an input, in one or holding one; OUT/ holds
    # nothing but demo's renders; both are replaced when an earlier demo wrote OUT.mcap (or --overwrite)
    replace = args.overwrite or _written_by_demo(out_bag)
    check_output(out_dir, sources, overwrite=True)
    check_folder(out_dir, DEMO_RENDERS, overwrite=replace)
    check_output(out_bag, sources, overwrite=True)
    if out_bag.exists() and not replace:
        raise OutputError(f"{out_bag}: exists and was not written by demo (no {DEMO_MARK} attachment); choose "
                          f"another --out or give --overwrite to replace it")
    meta = bag_attachments(bag)
    # every occupied voxel, not just the surface, so the table below scores volumes against the truth
    params = resolve_silhouettes(bag, meta, _params_from(args, output_voxels="all", resolution=96), print,
                                 _masks_asked(args))
    grid = grid_for(meta.rig, params)  # (its own defaults: 96 voxels, every occupied voxel in the clouds)
    which = "every occupied voxel" if params.output_voxels == "all" else "the surface voxels"
    print(f"demo: {bag} ({bag.stat().st_size / 1e6:.1f} MB): {len(meta.rig.cameras)} cameras, "
          f"{len(meta.frames) or '?'} frame sets; carving {'x'.join(map(str, grid.shape))} voxels "
          f"(clouds of {which}) with silhouettes from {params.silhouettes}")
    t = time.perf_counter()
    # OUT.mcap and OUT/ are written beside their names and renamed into place together at the end: an
    # interrupted or failed demo leaves both or neither (an earlier run's as they were)
    with outputs.committed_together() as commit, output_path(out_bag, sources, replace) as tmp_bag, \
            output_path(out_dir, sources, True, ours=DEMO_RENDERS) as tmp_dir:
        st = process_bag(bag, tmp_bag, params, report=lambda line: print(f"warning: {line}", file=sys.stderr),
                         attachments={DEMO_MARK: yaml.safe_dump({"written_by": "voxel-carving demo",
                                                                 "input": str(bag)}).encode()})
        if not st["clouds"]:
            raise CaptureError(f"{bag}: no frame set carved from {st['sets']} formed; see the warnings above; "
                               f"{out_bag} not written")
        seconds = time.perf_counter() - t
        # the results, read back from the output bag like any user would
        first_cam = meta.rig.cameras[0]
        raw = first_cam.image_topic or f"/{first_cam.name}/image_raw"
        inputs = {}  # the first camera's images, raw or compressed, by stamp: the renders' input column
        for bm in read_bag(bag, topics=[raw, raw + "/compressed"]):
            if bm.topic == raw:
                m = deserialize_message(bm.data, Image)
                inputs[stamp_ns(m.header)] = image_to_rgb(m, bm.topic)
            else:
                m = deserialize_message(bm.data, CompressedImage)
                inputs[stamp_ns(m.header)] = compressed_to_rgb(m, bm.topic)
        names = {v: k for k, v in meta.frames.items()}
        from .grid import VoxelGrid, surface_voxels

        tmp_dir.mkdir()
        rows, pngs = [], []
        clouds = [deserialize_message(bm.data, PointCloud2)
                  for bm in read_bag(tmp_bag, topics=["/voxel_carver/occupancy"])]
        for k, cloud in enumerate(clouds):
            stamp = stamp_ns(cloud.header)
            xyz, rgb = read_pointcloud2(cloud)
            name = names.get(stamp, f"{k:06d}")
            occ = grid.occupancy_of(xyz)
            if name in meta.truth:
                import io as _io

                with np.load(_io.BytesIO(meta.truth[name])) as z:
                    tgrid = VoxelGrid(tuple(z["origin"]), float(z["voxel_size"]), z["occupancy"].shape)
                    scores = []
                    for key in ("occupancy", "visual_hull"):  # the object itself, and its visual hull
                        t = resample(z[key], tgrid, grid)
                        scores.append(compare(occ, surface_voxels(t).astype(np.uint8)
                                              if params.output_voxels == "surface" else t)["iou"])
                rows.append((name, len(xyz), *scores))
            if k in (0, len(clouds) // 2, len(clouds) - 1) and stamp in inputs:
                png = f"frame_{name}.png"
                ijk, inside = grid.index_of(xyz)
                shell = surface_voxels(occ)[tuple(ijk.clip(0, np.array(grid.shape) - 1).T)] & inside  # the visible ones
                write_rgb(tmp_dir / png, contact_sheet(xyz[shell], rgb[shell], grid, inputs[stamp],
                                                       up=estimate_up(meta.rig.cameras)))
                pngs.append(out_dir / png)
        commit()  # from here until both are in place, Ctrl-C and SIGTERM wait
    _print_process_summary(st, out_bag, seconds)
    if not params.dynamic:  # nothing seeded: a second pass would compare carving from scratch with itself
        print("dynamic off: every frame set carved from scratch, so no comparison with seeding (without "
              "dynamic=false, a photo method seeds each from the previous one and demo compares the two)")
    elif params.method == "visual_hull":
        print("visual_hull: every frame set from the octree, which is exact and cheaper than seeding (about 1 ms "
              "at 128^3); `--set method=gvc` compares seeded photo carving with carving from scratch")
    elif params.method not in SEEDED_METHODS:
        print(f"{params.method}: every frame set from scratch (its one sweep visits all of its start, so seeding "
              f"saves it little); `--set method=gvc` compares seeded photo carving with carving from scratch")
    else:
        _compare_with_scratch(bag, out_bag, params, st)
    if rows:
        print(f"{'frame':>8} {'voxels':>8} {'IoU vs object':>13} {'IoU vs hull':>11}   (method {params.method})")
        for name, n, iou, iou_hull in rows:
            print(f"{name:>8} {n:>8} {iou:13.3f} {iou_hull:11.3f}")
        print(f"{'mean':>8} {'':>8} {np.mean([r[2] for r in rows]):13.3f} {np.mean([r[3] for r in rows]):11.3f}")
    if pngs:
        print(f"renders: {', '.join(str(p) for p in pngs)}")
    else:
        print(f"renders: none ({bag} has no image of camera '{first_cam.name}' at the stamps of the clouds "
              f"rendered, on {raw} or {raw}/compressed)")
    return 0


def _written_by_demo(path: Path) -> bool:
    """Whether `path` is a bag that an earlier `demo` wrote (it carries DEMO_MARK): demo replaces it
    without --overwrite, and nothing else."""
    from .bag import BagContents, read_bag

    if not path.is_file():
        return False
    contents = BagContents()
    try:
        for _ in read_bag(path, topics=(), contents=contents):
            pass
    except InputError:  # not a bag: not ours
        return False
    return DEMO_MARK in contents.attachments


def _compare_with_scratch(bag: Path, out_bag: Path, params, st: dict) -> None:
    """Process the bag again with every frame set carved from scratch: the times of both, and how far
    apart the two results are (seeding is an acceleration, so they should not be)."""
    import tempfile

    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from .bag import read_bag
    from .metrics import compare
    from .ros.bagtools import bag_attachments, process_bag
    from .ros.convert import read_pointcloud2

    topic = ["/voxel_carver/occupancy"]
    with tempfile.TemporaryDirectory() as tmp:
        scratch_bag = Path(tmp) / "scratch.mcap"
        sc = process_bag(bag, scratch_bag, params.replace(dynamic=False), report=lambda line: None)
        grid = grid_for(bag_attachments(bag).rig, params)
        clouds = [[grid.occupancy_of(read_pointcloud2(deserialize_message(m.data, PointCloud2))[0])
                   for m in read_bag(b, topics=topic)] for b in (out_bag, scratch_bag)]
    worst = min((compare(a, b)["iou"] for a, b in zip(*clouds)), default=1.0)
    seeded_ms = statistics.median(st["carve_ms"][1:] or st["carve_ms"] or [float("nan")])
    scratch_ms = statistics.median(sc["carve_ms"][1:] or sc["carve_ms"] or [float("nan")])
    sd = st["seeding"]
    print(f"dynamic: {sd['seeded_frames']} of {st['clouds']} frame sets seeded from the previous one ({sd['resets']} "
          f"reset(s), {sd['detections']} voxel(s) new in the silhouettes or unexplained), carve median "
          f"{seeded_ms:.1f} ms "
          f"per set; from scratch: {scratch_ms:.1f} ms; IoU between the two on every frame set >= {worst:.4f}")


def _print_import(out: Path) -> None:
    cap = Capture(out)
    print(f"wrote {out}: {len(cap.rig.cameras)} cameras, volume {cap.rig.volume[0].round(4).tolist()} .. "
          f"{cap.rig.volume[1].round(4).tolist()}")


def cmd_import_viff(args) -> int:
    from .importers import import_viff

    lo, hi = args.volume[:3], args.volume[3:]
    # built beside OUT and renamed at the end: a failed import leaves an earlier one as it was
    with output_path(args.out, [args.src], args.overwrite, ours=IMPORT_FILES) as tmp:
        import_viff(args.src, tmp, (lo, hi), masks=not args.no_masks, v_threshold=args.v_threshold,
                    calibration=args.calibration)
    _print_import(Path(args.out))
    return 0


def cmd_import_video(args) -> int:
    with output_path(args.out, [args.src], args.overwrite, ours=IMPORT_FILES + ("background/*.png",)) as tmp:
        r = import_video(args.src, tmp, args.frames, video=args.video, background=args.background or None,
                         calibration=args.calibration, scale=UNITS[args.units], T_world_source=args.world_transform,
                         volume=(args.volume[:3], args.volume[3:]) if args.volume else None,
                         background_frames=args.background_frames)
    lo, hi = r["volume"]
    without = [c for c in r["cameras"] if c not in r["backgrounds"]]
    print(f"wrote {args.out}: {len(r['cameras'])} camera(s) ({', '.join(r['cameras'])}), {r['frames']} frame set(s)"
          + (f", backgrounds of {', '.join(r['backgrounds'])}" if r["backgrounds"] else ""))
    if without and args.background:
        print(f"note: no {args.background} for {', '.join(without)}: no background (silhouettes: background "
              f"needs one per camera)")
    if len(set(r["per_camera"].values())) > 1:
        print(f"note: the videos hold different frame counts in that range ({r['per_camera']}): kept the frames "
              f"every camera has")
    asked = len(args.frames) if args.frames.stop < VIDEO_END else None
    if asked is not None and max(r["per_camera"].values()) < asked:  # the range ran past the videos' end
        print(f"note: --frames {args.frames.start}:{args.frames.stop}"
              + (f":{args.frames.step}" if args.frames.step != 1 else "")
              + f" asks for {asked} frames; the videos end after {max(r['per_camera'].values())} of them")
    print(f"volume {np.round(lo, 4).tolist()} .. {np.round(hi, 4).tolist()} ({r['volume_how']}"
          + ("; give --volume to set it)" if r["volume_how"] != "given" else ")"))
    return 0


def cmd_import_middlebury(args) -> int:
    from .importers import import_middlebury

    with output_path(args.out, [args.src], args.overwrite, ours=IMPORT_FILES) as tmp:  # as import-viff
        import_middlebury(args.src, tmp, pad=args.pad, masks=not args.no_masks, good_only=args.good_only,
                          threshold=args.threshold)
    _print_import(Path(args.out))
    return 0


def cmd_synopsis(args) -> int:
    """Every command's usage, as the README's command synopsis shows it (a test keeps the two equal)."""
    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        if name != "synopsis":
            first, *rest = p.format_usage().removeprefix("usage: ").rstrip().splitlines()
            print("\n".join([first] + ["    " + line.strip() for line in rest]))
    return 0


def _referenced_files(src) -> list:
    """The calibration files a rig file's cameras reference (`calibration: {file: ...}`), resolved
    against the rig file's folder; [] for anything that is not such a rig file."""
    path = Path(src)
    if not path.is_file():
        return []
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return []  # not a rig file: the importer says what it is
    cams = data.get("cameras") if isinstance(data, dict) else None
    refs = [c["calibration"].get("file") for c in cams or []
            if isinstance(c, dict) and isinstance(c.get("calibration"), dict)]
    return [path.parent / r for r in refs if isinstance(r, str)]


def cmd_import_calibration(args) -> int:
    from .calibration import estimate_volume, load_rig
    from .outputs import check_output
    from .rig import Rig

    sources = [args.src] + _referenced_files(args.src)  # a rig file's calibration files are inputs too
    check_output(args.out, sources, args.overwrite)  # refuse before reading anything
    rig = load_rig(args.format, args.src, args.world_transform)
    if args.volume:
        lo, hi = np.array(args.volume[:3], float), np.array(args.volume[3:], float)
        if np.any(lo >= hi):
            raise InputError(f"--volume: min {lo.tolist()} must be below max {hi.tolist()} on every axis")
        how = "given (--volume)"
    else:
        est = estimate_volume(rig.cameras)
        lo, hi, how = est.lo, est.hi, f"estimated: {est.describe()}; give --volume to set it"
    rig.volume = (lo, hi)
    with output_path(args.out, sources, args.overwrite) as tmp:
        rig.save(tmp)
        Rig.load(tmp)  # what we write must load (paths are relative to it, none are written)
    print(f"wrote {args.out}: {len(rig.cameras)} camera(s) from {args.format} {args.src} (world: "
          f"{'--world-transform' if args.world_transform else 'the source frame'})")
    for c in rig.cameras:
        lens = c.distortion_model if c.has_distortion else "none"
        print(f"  {c.name}: {c.width}x{c.height}, fx {c.K[0, 0]:.1f}, distortion {lens}"
              + (f", image_topic {c.image_topic}" if c.image_topic else ""))
    for note in rig.notes():
        print(f"note: {note}")
    print(f"volume {np.round(lo, 4).tolist()} .. {np.round(hi, 4).tolist()} ({how})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = _Parser(prog="voxel-carving", description=__doc__)
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render a synthetic calibrated capture with ground truth")
    from .synth import LAYOUTS, SCENES

    s.add_argument("scene", choices=sorted(SCENES), help="; ".join(f"{k}: {v.doc}" for k, v in SCENES.items()))
    s.add_argument("out", help="capture folder to write (new or empty)")
    s.add_argument("--cameras", type=int_range(1, MAX_CAMERAS, " (the carving kernels' limit)"), default=8,
                   help=f"cameras of the rig, at most {MAX_CAMERAS}")
    s.add_argument("--frames", type=positive_int, default=None, help="frames (default: the scene's)")
    s.add_argument("--size", type=image_size, default="320x240", help="image WIDTHxHEIGHT")
    s.add_argument("--layout", default="ring", choices=LAYOUTS, help="where the cameras stand")
    s.add_argument("--resolution", type=positive_int, default=128, help="truth voxels along the longest volume edge")
    s.add_argument("--noise", type=number(0.0), default=2.0, help="image noise sigma (8-bit units), >= 0")
    s.add_argument("--seed", type=int_range(0), default=0, help="random seed of the noise and textures, >= 0")
    s.add_argument("--overwrite", action="store_true",
                   help="replace an earlier synth's capture in OUT (refused if OUT holds other files)")
    s.set_defaults(func=cmd_synth)

    r = sub.add_parser("reconstruct", help="reconstruct every frame set of a capture folder")
    r.add_argument("capture", help="capture folder (rig.yaml, images/, masks/ or background/)")
    r.add_argument("--out", required=True, help="output folder for <frame>.npz/.ply and metrics.json")
    r.add_argument("--method", choices=METHODS, default=None, help="reconstruction method (default: visual_hull)")
    r.add_argument("--voxel-size", dest="voxel_size", type=float, default=None, help="metres (default: auto)")
    r.add_argument("--resolution", type=positive_int, default=None,
                   help=f"voxels along the longest edge when auto (default: {CarverParams().resolution})")
    r.add_argument("--bounds", type=float, nargs=6, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                   help="working volume in the rig frame, metres (default: the rig's volume)")
    r.add_argument("--frames", default=None,
                   help="A:B slice of the sorted frames (indices, as in Python; a negative start as --frames=-2:), "
                        "one index, or one frame's name (default: all)")
    r.add_argument("--silhouettes", choices=("masks", "background", "threshold", "none"), default=None,
                   help="silhouette source (default: masks)")
    r.add_argument("--outside", choices=("carve", "keep"), default=None,
                   help="voxels outside a camera's image: carve (default) or keep")
    r.add_argument("--ply", choices=("surface", "all"), default=None,
                   help="which voxels go to the PLY (default: surface)")
    r.add_argument("--dense", action="store_true", help="dense kernel instead of the octree")
    r.add_argument("--dynamic", action=argparse.BooleanOptionalAction, default=None,
                   help="carve each frame from the previous one's result (default: when the frame names count "
                        "up by one; it says when they do not)")
    r.add_argument("--preview", action="store_true", help="also write <frame>_preview.png renders")
    r.add_argument("--keep-going", action="store_true",
                   help="skip a frame whose images or masks cannot be read or used (each named on stderr and in "
                        "metrics.json), keep the others, exit 1; without it the first such frame stops the run "
                        "and nothing is written")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the results of an earlier run in OUT (refused if OUT holds other files)")
    r.add_argument("--params", help="YAML parameter file (plain or ROS params file)")
    r.add_argument("--set", action="append", metavar="NAME=VALUE", help="override any parameter")
    r.set_defaults(func=cmd_reconstruct)

    e = sub.add_parser("eval", help="IoU, precision and recall of results against a capture's truth")
    e.add_argument("results", help="folder written by reconstruct")
    e.add_argument("--truth", required=True, help="capture folder with truth/<frame>.npz")
    e.add_argument("--key", default="occupancy",
                   help="truth array: occupancy (the object) or visual_hull (brute-force hull reference)")
    e.add_argument("--json", help="also write the table as JSON here (not inside RESULTS or TRUTH)")
    e.add_argument("--plot", type=image_name, metavar="PNG",
                   help="also draw per-frame IoU, precision, recall and the time per frame (from metrics.json)")
    e.add_argument("--overwrite", action="store_true", help="replace an existing JSON or PNG")
    e.set_defaults(func=cmd_eval)

    v = sub.add_parser("preview", help="PNG of a result from a few viewpoints, beside an input image")
    v.add_argument("result", help="a <frame>.npz written by reconstruct")
    v.add_argument("-o", "--out", required=True, type=image_name, help="PNG (or .jpg) to write")
    v.add_argument("--capture", help="capture folder: show this frame's input image first")
    v.add_argument("--camera", help="which camera's image to show (default: the first)")
    v.add_argument("--from-camera", action="store_true",
                   help="also draw the model from that camera's own pose, beside its image")
    v.add_argument("--views", type=int_range(1, MAX_VIEWS), default=3,
                   help=f"free viewpoints around the model, at most {MAX_VIEWS}")
    v.add_argument("--overwrite", action="store_true", help="replace OUT if it exists (never an input)")
    v.set_defaults(func=cmd_preview)

    sy = sub.add_parser("synopsis", help="every command's usage (the README's synopsis)")
    sy.set_defaults(func=cmd_synopsis)

    pp = sub.add_parser("params", help="list every parameter (Markdown table, or a ROS params file)")
    pp.add_argument("--yaml", action="store_true", help="print a params file with the defaults")
    pp.set_defaults(func=cmd_params)

    def carve_options(p):
        p.add_argument("--params", help="YAML parameter file (plain or ROS params file)")
        p.add_argument("--set", action="append", metavar="NAME=VALUE", help="override any parameter")

    b = sub.add_parser("capture-to-bag", help="capture folder -> rosbag2 MCAP (Image/CameraInfo, rig attached)")
    b.add_argument("capture", help="capture folder to record")
    b.add_argument("-o", "--out", required=True, help="MCAP file to write")
    b.add_argument("--rate", type=number(MIN_RATE_HZ, MAX_RATE_HZ, unit=" Hz"), default=30.0,
                   help=f"frame rate for the stamps (Hz), {_num(MIN_RATE_HZ)} to {_num(MAX_RATE_HZ)}")
    b.add_argument("--compressed", nargs="?", const="jpeg", choices=("jpeg", "png"), default=None,
                   help="CompressedImage on <image_topic>/compressed (jpeg unless png)")
    b.add_argument("--masks", action="store_true", help="also write masks on each camera's mask_topic")
    b.add_argument("--compression", default="zstd", choices=("none", "lz4", "zstd"), help="MCAP chunk compression")
    b.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    b.set_defaults(func=cmd_capture_to_bag)

    c = sub.add_parser("bag-to-capture", help="rosbag2 MCAP -> capture folder")
    c.add_argument("bag", help="MCAP file with camera images (and CameraInfo, masks)")
    c.add_argument("capture", help="capture folder to write")
    c.add_argument("--rig", help="rig file (default: the bag's rig.yaml attachment)")
    c.add_argument("--slop", type=number(0.0), default=0.0,
                   help="max stamp spread of a frame set (s); 0 = auto: a quarter of the fastest camera's frame "
                        "period")
    c.add_argument("--overwrite", action="store_true",
                   help="replace an earlier capture in CAPTURE (refused if it holds other files)")
    c.set_defaults(func=cmd_bag_to_capture)

    pr = sub.add_parser("process", help="run the carver node on every frame set of a bag (deterministic)")
    pr.add_argument("bag", help="MCAP file with camera images (the rig attached, or --rig)")
    pr.add_argument("-o", "--out", required=True, help="output MCAP: occupancy, markers, diagnostics")
    pr.add_argument("--rig", help="rig file (default: the bag's rig.yaml attachment)")
    pr.add_argument("--copy-inputs", action="store_true", help="copy the input topics through")
    pr.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    carve_options(pr)
    pr.set_defaults(func=cmd_process)

    fp = sub.add_parser("fastdds-profile",
                        help="path of the Fast DDS profile for large images "
                             "(export FASTRTPS_DEFAULT_PROFILES_FILE=$(voxel-carving fastdds-profile))")
    fp.set_defaults(func=cmd_fastdds_profile)
    rp = sub.add_parser("replay", help="publish a bag's messages with their timing")
    rp.add_argument("bag", help="MCAP file to publish")
    rp.add_argument("--rate", type=number(0.0, above=True), default=1.0, help="speed factor (> 0)")
    rp.add_argument("--fast", action="store_true", help="no waiting between messages")
    rp.add_argument("--loop", action="store_true",
                    help="start over at the end (stamps go back: the node restarts its synchroniser)")
    rp.add_argument("--delay", type=number(0.0), default=5.0,
                    help="seconds at most to wait for subscribers before the first message")
    rp.add_argument("--topics", nargs="+", help="publish only these topics (default: all)")
    rp.add_argument("--remap", nargs="+", type=remap_item, metavar="FROM:=TO", default=[],
                    help="publish topic FROM as TO")
    rp.set_defaults(func=cmd_replay)

    d = sub.add_parser("demo", help="process the bundled sample bag; write demo_out.mcap and PNG renders")
    d.add_argument("--bag", help="another bag (default: bags/sample.mcap)")
    d.add_argument("--out", default="demo_out",
                   help="writes OUT.mcap and OUT/frame_*.png (--out OUT.mcap: the same); a rerun replaces them (an "
                        "OUT.mcap that demo did not write, or renders in OUT without it, need --overwrite; an input, "
                        "or other files in OUT, are never replaced)")
    d.add_argument("--overwrite", action="store_true",
                   help="also replace an OUT.mcap, and OUT/frame_*.png, that demo did not write")
    carve_options(d)
    d.set_defaults(func=cmd_demo)

    for mod in ("recorder", "baginfo"):
        try:
            module = __import__(f"voxel_carving_ros.ros.{mod}", fromlist=["add_parser"])
        except ImportError:
            try:
                module = __import__(f"voxel_carving_ros.{mod}", fromlist=["add_parser"])
            except ImportError:
                continue
        module.add_parser(sub)

    m = sub.add_parser("import-middlebury", help="capture folder from a Middlebury multi-view set (_par.txt)")
    m.add_argument("src", help="folder with *_par.txt, images and README.txt")
    m.add_argument("out", help="capture folder to write")
    m.add_argument("--pad", type=number(0.0, MAX_PAD), default=0.1,
                   help=f"pad the README bounding box by this fraction of its size on every side (0 to {MAX_PAD:g})")
    m.add_argument("--no-masks", action="store_true", help="do not threshold masks (README recipe)")
    m.add_argument("--good-only", action="store_true", help="only views in *_good_silhouette_images.txt")
    m.add_argument("--threshold", type=fraction, default=0.19,
                   help="mask threshold on max(R,G,B)/255 (README recipe 0.19; 0.3 drops the temple's backdrop cloth)")
    m.add_argument("--overwrite", action="store_true", help="write into OUT although it exists")
    m.set_defaults(func=cmd_import_middlebury)

    ic = sub.add_parser("import-calibration", help="rig file from another tool's calibration (Kalibr, camera_info, "
                                                   "OpenCV, COLMAP)")
    ic.add_argument("format", choices=("kalibr", "camera-info", "opencv", "colmap"),
                    help="kalibr: camchain.yaml; camera-info: ROS camera_info YAML; opencv: FileStorage YAML/XML "
                         "(a file or a folder of them); colmap: a text model folder (cameras.txt, images.txt)")
    ic.add_argument("src", help="the calibration file or folder; or a rig file whose cameras reference such files "
                                "(calibration: {format, file}) with poses beside (required for camera-info)")
    ic.add_argument("-o", "--out", required=True, help="rig file to write (required)")
    ic.add_argument("--volume", type=float, nargs=6, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                    help="working volume in the rig's world (default: estimated as the box the cameras see together)")
    ic.add_argument("--world-transform", type=float, nargs=16, metavar="T", default=None,
                    help="4x4 row-major pose of the source frame in the rig's world, x_world = T x_source (default: "
                         "the source frame is the world: Kalibr's cam0, COLMAP's model, OpenCV's R/T frame)")
    ic.add_argument("--overwrite", action="store_true", help="replace OUT if it exists (default: refuse)")
    ic.set_defaults(func=cmd_import_calibration)

    iv = sub.add_parser("import-video", help="capture folder from synchronised videos, one folder a camera "
                                             "(video, empty-scene video, OpenCV FileStorage calibration)")
    iv.add_argument("src", help="folder of camera folders SRC/<camera>/ (the camera's name), each with VIDEO, "
                                "BACKGROUND and CALIBRATION")
    iv.add_argument("out", help="capture folder to write")
    iv.add_argument("--frames", type=frame_range, default=range(0, VIDEO_END), metavar="START:STOP[:STEP]",
                    help="video frames to take (indices; STOP excluded; default: all)")
    iv.add_argument("--video", default="video.avi", help="the recording in each camera folder")
    iv.add_argument("--background", default="background.avi",
                    help="the empty-scene recording in each camera folder ('' for none): its per-pixel median is "
                         "the camera's background")
    iv.add_argument("--background-frames", type=positive_int, default=25,
                    help="frames spread over the empty-scene video the median is taken of")
    iv.add_argument("--calibration", default="config.xml",
                    help="OpenCV FileStorage in each camera folder: camera_matrix/CameraMatrix, distortion, R/T or "
                         "Rotation (3x3 or Rodrigues)/Translation; the image size is the video's")
    iv.add_argument("--units", choices=sorted(UNITS), default="m", help="unit of the calibration's translations")
    iv.add_argument("--world-transform", type=float, nargs=16, metavar="T", default=None,
                    help="4x4 row-major pose of the calibration's frame in the rig's world, x_world = T x_source, "
                         "in metres (e.g. a z-down frame turned z-up: 1 0 0 0  0 -1 0 0  0 0 -1 0  0 0 0 1)")
    iv.add_argument("--volume", type=float, nargs=6, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                    help="working volume in the rig's world, metres (default: the box the cameras see together)")
    iv.add_argument("--overwrite", action="store_true", help="write into OUT although it exists")
    iv.set_defaults(func=cmd_import_video)

    vf = sub.add_parser("import-viff", help="capture folder from images with an OpenCV FileStorage of 3x4 projections "
                                            "(viff.xml: viffNNN_matrix for image_N.jpg)")
    vf.add_argument("src", help="folder with viff.xml and image_N.jpg")
    vf.add_argument("out", help="capture folder to write")
    vf.add_argument("--volume", type=float, nargs=6, required=True,
                    metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                    help="working volume in the projections' world frame (the file carries none)")
    vf.add_argument("--calibration", default="viff.xml", help="the FileStorage file in SRC")
    vf.add_argument("--v-threshold", type=int, default=30,
                    help="mask: HSV value >= this is foreground (black backdrop)")
    vf.add_argument("--no-masks", action="store_true", help="do not threshold masks")
    vf.add_argument("--overwrite", action="store_true", help="write into OUT although it exists")
    vf.set_defaults(func=cmd_import_viff)
    return ap


def _node_main(program: str, module: str) -> int:
    """The node executables' entry: without ROS 2 installed, one line saying what to install."""
    try:
        _ros(program)
    except InputError as e:
        print(f"{program}: error: {e}", file=sys.stderr)
        return 2
    import importlib

    return importlib.import_module(f"voxel_carving_ros.ros.{module}").main()


def carver_node_main() -> int:
    return _node_main("carver_node", "carver_node")


def silhouette_node_main() -> int:
    return _node_main("silhouette_node", "silhouette_node")


class Terminated(KeyboardInterrupt):
    """SIGTERM (`kill`, a process manager stopping us), raised where Ctrl-C's KeyboardInterrupt would be,
    so that an interrupted command cleans up the same way: no partial output left behind."""


_TERMINATED = [False]  # a SIGTERM came: set even where Python swallows the exception the handler raises


def _on_sigterm(signum, frame):
    _TERMINATED[0] = True
    raise Terminated()


def _unraisable(hook):
    """sys.unraisablehook that stays quiet about a swallowed Terminated (the flag raises it again; the
    user sees one 'terminated' line, no traceback) and passes anything else to `hook`."""
    def quiet(unraisable):
        if not isinstance(unraisable.exc_value, Terminated):
            hook(unraisable)
    return quiet


def _raise_if_terminated() -> None:
    """A SIGTERM whose Terminated was swallowed (raised inside a weakref callback or a destructor, where
    Python only prints "Exception ignored in ..."): raised again here, at a point where it is not."""
    if _TERMINATED[0]:
        raise Terminated()


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import signal
    import threading

    previous = None
    # not where a program embedding us runs rclpy: its SIGTERM handler is installed in C, invisible to
    # signal.getsignal, and would be lost (commands that init rclpy install theirs over ours)
    rclpy_running = "rclpy" in sys.modules and sys.modules["rclpy"].ok()
    if threading.current_thread() is threading.main_thread() and not rclpy_running \
            and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
        _TERMINATED[0] = False
        outputs.COMMIT_CHECKS.append(_raise_if_terminated)  # no output replaces its target after a SIGTERM
        hook, sys.unraisablehook = sys.unraisablehook, _unraisable(sys.unraisablehook)
    try:
        code = args.func(args)
        if previous is not None:
            _raise_if_terminated()
        sys.stdout.flush()  # a reader gone (`| head`) shows here when the output fit in the buffer
        return code
    except BrokenPipeError:
        return _stdout_gone()
    except USER_ERRORS as e:
        print(f"voxel-carving {args.command}: error: {e}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"voxel-carving {args.command}: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"voxel-carving {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
            outputs.COMMIT_CHECKS.remove(_raise_if_terminated)
            sys.unraisablehook = hook


def _stdout_gone() -> int:
    """The reader of stdout went away: stop without a message, as `cat` would. stdout now goes to
    /dev/null so the interpreter's own flush at exit does not fail again (Python docs, signal: Note on SIGPIPE)."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return EXIT_SIGPIPE


if __name__ == "__main__":
    sys.exit(main())

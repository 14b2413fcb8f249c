"""Reconstruction parameters: one dataclass, the single source of truth for CLI, node and tests.

Each field carries its description and its valid range or choices in `metadata`; the CLI builds
its options from them, the ROS layer its parameter descriptors, and `validate()` checks them with
errors that name the parameter.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .errors import InputError


class ParamError(InputError):
    """A parameter value outside its documented range or choices."""


def _p(default, doc, *, lo=None, hi=None, choices=None, live=False, rebuild=False):
    # how a running node applies a change: live (next frame set), rebuild (new grid/synchroniser,
    # temporal state cleared) or neither (needs a restart: refused at runtime)
    apply = "live" if live else "rebuild" if rebuild else "restart"
    meta = {"doc": doc, "lo": lo, "hi": hi, "choices": choices, "apply": apply}
    if isinstance(default, (list, tuple)):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


# Parameters a running node applies without touching the reconstruction (what it publishes, how it
# queues and synchronises): changing one keeps every stream's temporal state. A change of any other
# starts every stream from scratch, except STREAM_RULES: how far a stream's seed reaches and when it
# resets, read every frame set and applied in place (any start between the photo hull and the hull
# carves to the same result).
NODE_ONLY = frozenset({"output_voxels", "publish_markers", "max_marker_voxels", "publish_silhouettes", "worker_queue",
                       "background_frames", "sync_slop", "camera_timeout", "degraded_mode", "queue_size"})
STREAM_RULES = frozenset({"seed_radius", "seed_max_gap", "seed_reset_share"})

PHOTO_THRESHOLD, F_THRESHOLD = 8.0, 2.0  # defaults, chosen on the synthetic scenes and real sets (README)
METHODS = ("visual_hull", "voxel_coloring", "space_carving", "gvc")
PHOTO_METHODS = METHODS[1:]
# the methods a stream seeds (dynamic); visual_hull and voxel_coloring carve every frame set from scratch
# (pipeline.py says why)
SEEDED_METHODS = ("space_carving", "gvc")
CONSISTENCY_TESTS = ("stddev", "ftest", "r_consistent")
SILHOUETTE_SOURCES = ("masks", "background", "threshold", "mask_topic", "none")


@dataclass
class CarverParams:
    # --- grid --------------------------------------------------------------------------------
    voxel_size: float = _p(0.0, "voxel edge in metres; 0 = volume's longest edge / resolution", lo=0.0, hi=10.0,
                           rebuild=True)
    resolution: int = _p(128, "voxels along the longest volume edge when voxel_size is 0", lo=1, hi=2048,
                         rebuild=True)
    volume_min: list = _p([], "working volume min corner [x, y, z] in the rig frame; empty = the rig's volume's",
                          rebuild=True)
    volume_max: list = _p([], "working volume max corner [x, y, z]; empty = the rig's volume's", rebuild=True)
    # --- carving -----------------------------------------------------------------------------
    method: str = _p("visual_hull", "reconstruction method: visual_hull (silhouettes only), or the photo hull by "
                                    "voxel_coloring (one depth-ordered pass; cameras on one side of the volume), "
                                    "space_carving (plane sweeps) or gvc (exact visibility)", choices=METHODS,
                     rebuild=True)
    consistency: str = _p("stddev", "photo methods: consistency test: stddev (spread of the views' colours "
                                    "against photo_threshold), ftest (variance ratio against the image noise), "
                                    "r_consistent (stddev, each view's footprint may shift by r_pixels)",
                          choices=CONSISTENCY_TESTS, live=True)
    photo_threshold: float = _p(PHOTO_THRESHOLD, "photo methods: max std-dev of a voxel's colour across the views "
                                                 "that see it, 8-bit RGB units (stddev, r_consistent)",
                                lo=0.0, hi=255.0, live=True)
    f_threshold: float = _p(F_THRESHOLD, "photo methods: max ratio of a voxel's colour variance across views to "
                                         "the image noise variance (ftest)", lo=0.0, hi=1e6, live=True)
    photo_noise: float = _p(0.0, "photo methods: image noise sigma (8-bit units) for ftest; 0 = estimate from "
                                 "the background images, else from the first frame set", lo=0.0, hi=100.0,
                            live=True)
    r_pixels: int = _p(1, "photo methods: r_consistent: how far (pixels) a view's footprint may shift to absorb "
                          "calibration error", lo=0, hi=10, live=True)
    photo_calibrate: bool = _p(True, "photo methods with silhouettes: per frame set, raise the threshold until 95% "
                                     "of the visual hull's rim voxels (on silhouette edges in 3 views, so on the "
                                     "object; their most discordant view dropped) pass: the consistency this rig's "
                                     "lighting and calibration allow",
                               live=True)
    photo_outliers: int = _p(0, "photo methods: views a voxel may drop before the test (the most discordant: "
                                "highlights, segmentation or calibration errors); refuting a voxel then takes "
                                "photo_outliers + 2 views that see it", lo=0, hi=3, live=True)
    # --- moving scenes -------------------------------------------------------------------------
    dynamic: bool = _p(True, "gvc and space_carving carve each frame set of a stream from the previous result: only "
                             "where a view changed, and what a change now hides, is carved again (an "
                             "acceleration: scored against the truth, within 0.01 IoU of carving from "
                             "scratch, tested)", live=True)
    seed_radius: float = _p(0.0, "dynamic: largest motion between frame sets, metres: where a view changed, "
                                 "the carving starts from the previous result dilated by it (0: from the hull "
                                 "there, which needs no bound)", lo=0.0, hi=100.0, live=True)
    seed_max_gap: float = _p(0.5, "dynamic: carve from scratch after a gap in the stream longer than this, "
                                  "seconds", lo=0.0, hi=1e6, live=True)
    seed_reset_share: float = _p(0.3, "dynamic: carve from scratch when this share of the silhouettes (or "
                                      "changed pixels) is unexplained by the seed", lo=0.0, hi=1.0, live=True)
    octree: bool = _p(True, "coarse-to-fine octree carving (identical result to dense, faster)",
                      live=True)
    outside: str = _p("carve", "voxels outside a camera's image: carve (object in every view) or keep",
                      choices=("carve", "keep"), live=True)
    carve_votes: int = _p(1, "visual hull: a voxel is carved when at least this many cameras see it as background "
                             "(1 = the classic hull; 2 survives one camera's false-negative silhouette region); "
                             "at most the number of cameras", lo=1, hi=63, live=True)
    # --- silhouettes -------------------------------------------------------------------------
    silhouettes: str = _p("masks", "silhouette source (the node and bag processing read masks from each "
                                   "camera's mask_topic; none: photo methods carve from the whole volume)",
                          choices=SILHOUETTE_SOURCES)
    mask_threshold: int = _p(127, "mask pixels above this are foreground", lo=0, hi=254, live=True)
    bg_threshold: float = _p(30.0, "background subtraction: min RGB distance for foreground", lo=0.0,
                             hi=442.0, live=True)
    bg_noise_k: float = _p(4.0, "background subtraction: threshold at least k x robust noise sigma",
                           lo=0.0, hi=100.0, live=True)
    bg_shadow_min: float = _p(0.4, "darker pixels with brightness ratio >= this and the background's "
                                   "chromaticity are shadows, not foreground (1 = no shadow test)",
                              lo=0.0, hi=1.0, live=True)
    bg_chroma_threshold: float = _p(15.0, "max chroma distortion (RGB units) of a shadow pixel", lo=0.0,
                                    hi=442.0, live=True)
    morph_open: int = _p(1, "opening radius in pixels (removes speckle)", lo=0, hi=50, live=True)
    morph_close: int = _p(2, "closing radius in pixels (fills pinholes)", lo=0, hi=50, live=True)
    dark_threshold: float = _p(0.19, "threshold silhouettes: max(R,G,B)/255 above this is foreground",
                               lo=0.0, hi=1.0, live=True)
    chroma_key: list = _p([], "threshold silhouettes: backdrop colour [R, G, B] (0..255) whose chromaticity is "
                              "background (green screen); empty = off", live=True)
    chroma_threshold: float = _p(0.08, "threshold silhouettes: min (r, g) chromaticity distance from chroma_key "
                                       "for foreground", lo=0.0, hi=1.0, live=True)
    dark_dilate: int = _p(0, "threshold silhouettes: dilate radius in pixels", lo=0, hi=50, live=True)
    dark_erode: int = _p(0, "threshold silhouettes: erode radius in pixels (after dilation)", lo=0,
                         hi=50, live=True)
    # --- output ------------------------------------------------------------------------------
    output_voxels: str = _p("surface", "voxels written as points: surface or all occupied",
                            choices=("surface", "all"), live=True)
    colour: bool = _p(True, "colour voxels from the views that see them", live=True)
    # --- live node (ROS); the offline CLI ignores these ----------------------------------------
    rig_file: str = _p("", "rig YAML (cameras, topics, extrinsics, volume)")
    sync_slop: float = _p(0.0, "max stamp spread within a frame set, seconds; 0 = auto: a quarter of the "
                               "fastest camera's frame period (10 ms until the rate is known)",
                          lo=0.0, hi=10.0, rebuild=True)
    camera_timeout: float = _p(1.0, "seconds of silence after which a camera counts as dead", lo=0.01,
                               hi=3600.0, rebuild=True)
    degraded_mode: str = _p("continue", "with a dead camera: carve with the others, or wait",
                            choices=("continue", "wait"), rebuild=True)
    queue_size: int = _p(10, "per-camera synchroniser queue (messages)", lo=1, hi=1000, rebuild=True)
    worker_queue: int = _p(3, "frame sets waiting for the carving worker; when full the oldest is dropped "
                              "(busy, or burst while a worker is free): absorbs bursts from the transport, "
                              "bounds the latency", lo=1, hi=100, live=True)
    workers: int = _p(1, "frame sets carved side by side, each on a thread of its own with its share of the "
                         "numba threads, published in stamp order: more sets a second where one set's stages "
                         "do not keep the cores busy, at some latency; a photo method with dynamic carves "
                         "each set from the one before, so needs 1", lo=1, hi=16)
    image_transport: str = _p("raw", "camera images as sensor_msgs/Image (raw) or CompressedImage "
                                     "(compressed, on <image_topic>/compressed)", choices=("raw", "compressed"))
    mask_transport: str = _p("raw", "mask topics as sensor_msgs/Image (raw) or CompressedImage PNG "
                                    "(compressed, on <mask_topic>/compressed: ~100x fewer bytes)",
                             choices=("raw", "compressed"))
    image_reliability: str = _p("auto", "QoS reliability of camera subscriptions: auto = that of each topic's "
                                        "publishers, re-checked as they come (best effort until one appears); a "
                                        "reliable subscriber never matches a best-effort publisher",
                                choices=("auto", "best_effort", "reliable"))
    image_qos_depth: int = _p(5, "QoS history depth of camera subscriptions", lo=1, hi=1000)
    background_frames: int = _p(10, "frame sets ~/capture_background takes the median of", lo=1, hi=1000,
                                live=True)
    background_dir: str = _p("", "folder of empty-scene images <camera>.png loaded at start")
    publish_markers: bool = _p(True, "publish ~/markers (CUBE_LIST and the volume's box)", live=True)
    max_marker_voxels: int = _p(250000, "at most this many cubes in ~/markers (evenly subsampled)", lo=1,
                                hi=10_000_000, live=True)
    publish_silhouettes: bool = _p(False, "publish ~/silhouette/<camera> debug masks", live=True)
    diagnostics_period: float = _p(1.0, "seconds between /diagnostics messages", lo=0.1, hi=60.0)

    def validate(self) -> "CarverParams":
        for f in dataclasses.fields(self):
            check_value(f, getattr(self, f.name))
        if self.chroma_key and not all(0 <= v <= 255 for v in self.chroma_key):
            raise ParamError(f"chroma_key: expected [R, G, B] in 0..255, got {self.chroma_key}")
        if self.silhouettes == "none" and self.method not in PHOTO_METHODS:
            raise ParamError(f"silhouettes: none needs a photo method (method: {', '.join(PHOTO_METHODS)}); "
                             f"visual_hull carves by silhouettes only")
        if self.workers > 1 and self.dynamic and self.method in SEEDED_METHODS:
            raise ParamError(f"workers: {self.workers} carves frame sets side by side, but method {self.method} with "
                             f"dynamic: true carves each from the one before: set workers: 1 or dynamic: false")
        # one corner alone replaces that corner of the rig's volume (grid_for checks the box it makes): one
        # parameter at a time is how `ros2 param set` and the set_parameters service change them
        if self.volume_min and self.volume_max and any(a >= b for a, b in zip(self.volume_min, self.volume_max)):
            raise ParamError(f"volume_min: {self.volume_min} must be below volume_max {self.volume_max} "
                             f"on every axis")
        return self

    @property
    def threshold_name(self) -> str:
        """The parameter that bounds the photo test this consistency uses."""
        return "f_threshold" if self.consistency == "ftest" else "photo_threshold"

    def replace(self, **changes) -> "CarverParams":
        return dataclasses.replace(self, **changes).validate()

    @classmethod
    def from_dict(cls, d: dict, source: str = "parameters") -> "CarverParams":
        unknown_parameters(d, source)
        return cls(**d).validate()

    @classmethod
    def from_yaml(cls, path, node: str = "voxel_carver") -> "CarverParams":
        """A plain mapping, or a ROS params file whose sections are matched by node name as ROS does
        (params_file_values). Unknown keys and bad values are errors naming the file too."""
        path = Path(path)
        data = params_file_values(path, node)
        try:
            return cls.from_dict(data, source=str(path))
        except ParamError as e:  # a bad value names its parameter; say which file it came from too
            if str(e).startswith(f"{path}:"):
                raise
            raise ParamError(f"{path}: {e}") from None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_KINDS = {int: "number", float: "number", str: "string", list: "list", bool: "boolean"}


def params_file_values(path, node: str = "voxel_carver") -> dict:
    """The parameter values a params file gives node `node`: a plain mapping, or a ROS params file whose
    sections are matched by node name as ROS does: `/**` (every node), then `node` or `/node`, the
    node's own values winning. A file that is not YAML, empty or not a mapping, or has no section for
    the node is an error naming the file."""
    path = Path(path)
    data = load_yaml_file(path, ParamError, "params file")
    if data is None or data == {}:  # it ran with every default, silently: most likely the wrong file
        raise ParamError(f"{path}: holds no parameters (empty, only comments, null or {{}}); expected a ROS params "
                         f"file `{node}: {{ros__parameters: {{name: value, ...}}}}` or a mapping of parameter "
                         f"names to values")
    if not isinstance(data, dict):
        kind = _KINDS.get(type(data), type(data).__name__)
        raise ParamError(f"{path}: expected a mapping of parameter names to values (or a ROS params file "
                         f"`{node}: {{ros__parameters: ...}}`), got a {kind}")
    if not any(isinstance(v, dict) and "ros__parameters" in v for v in data.values()):
        return data
    sections = [k for k in ("/**", node, "/" + node) if k in data]
    if not sections:
        raise ParamError(f"{path}: no section for node '{node}' or '/**' (sections: {', '.join(map(str, data))})")
    merged = {}
    for k in sections:
        params = (data[k] or {}).get("ros__parameters") if isinstance(data[k], dict) else None
        if not isinstance(params, dict):
            raise ParamError(f"{path}: section '{k}': expected ros__parameters: {{name: value, ...}}")
        merged.update(params)
    return merged


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading plain numbers as YAML 1.2 (and ROS's params file parser) does:
    PyYAML follows YAML 1.1, where a float needs a '.' and a signed exponent, so `1e-2`, `1e3` and
    `1.5e3` are strings there but floats for rcl, which gives the node the same file."""


# YAML 1.2 core schema floats with an exponent or a '.', which YAML 1.1's resolver leaves as strings
# (integers, '.inf' and '.nan' keep the resolvers they have); quoted scalars stay strings, as in ROS
_Loader.add_implicit_resolver("tag:yaml.org,2002:float",
                              re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$"),
                              list("-+0123456789."))


def load_yaml(text: str):
    """yaml.safe_load, with numbers read as ROS reads a params file (1e-2 is a float): see _Loader."""
    return yaml.load(text, Loader=_Loader)


def yaml_problem(e: yaml.YAMLError) -> tuple[str, str]:
    """(where, what) of a YAML error in one line each: ('3:5', "could not find expected ':'"); PyYAML's
    own text takes four lines, with the context and a caret. `where` is '' when it has no position."""
    mark = getattr(e, "problem_mark", None)
    if isinstance(e, yaml.reader.ReaderError):  # a control character: binary data that decoded as text
        char = e.character if isinstance(e.character, int) else ord(e.character)
        return "", f"character #x{char:04x} at offset {e.position} ({e.reason}); not a text file?"
    problem = getattr(e, "problem", None) or (str(e).strip().splitlines() or [type(e).__name__])[0]
    return (f"{mark.line + 1}:{mark.column + 1}" if mark is not None else ""), problem


def load_yaml_file(path, error=InputError, what: str = "YAML file"):
    """The YAML document of a file, numbers as load_yaml reads them; a file that cannot be read, is not
    UTF-8 text (a binary file) or not valid YAML is `error`, one line naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{path}: not a text file (byte {e.start} is not UTF-8); expected a YAML {what}") from None
    except OSError as e:
        raise error(f"{path}: cannot read {what} ({e.strerror})") from None
    try:
        return load_yaml(text)
    except yaml.YAMLError as e:
        where, problem = yaml_problem(e)
        raise error(f"{path}{':' + where if where else ''}: not valid YAML: {problem}") from None


def unknown_parameters(d: dict, source: str) -> None:
    """Raise ParamError for keys that are no parameter, each with the closest known name."""
    import difflib

    names = [f.name for f in dataclasses.fields(CarverParams)]
    extra = sorted(set(map(str, d)) - set(names))
    if extra:
        hints = []
        for k in extra:
            close = difflib.get_close_matches(k, names, n=1)
            hints.append(f"{k} (did you mean {close[0]}?)" if close else k)
        raise ParamError(f"{source}: unknown parameter(s) {', '.join(hints)}")


def check_value(f: dataclasses.Field, value) -> None:
    """Raise ParamError naming the field when `value` breaks its type, range or choices."""
    m, name = f.metadata, f.name
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParamError(f"{name}: expected true or false, got {value!r}")
        return
    if isinstance(default, list):
        if not isinstance(value, (list, tuple)) or len(value) not in (0, 3) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
            raise ParamError(f"{name}: expected [] or three finite numbers, got {value!r}")
        return
    if isinstance(default, str):
        if m["choices"] and value not in m["choices"]:
            raise ParamError(f"{name}: expected one of {', '.join(m['choices'])}, got {value!r}")
        return
    if isinstance(default, int) and (not isinstance(value, int) or isinstance(value, bool)):
        raise ParamError(f"{name}: expected an integer, got {value!r}")
    if isinstance(default, float) and (not isinstance(value, (int, float)) or isinstance(value, bool)
                                       or not math.isfinite(value)):
        raise ParamError(f"{name}: expected a finite number, got {value!r}")
    if (m["lo"] is not None and value < m["lo"]) or (m["hi"] is not None and value > m["hi"]):
        raise ParamError(f"{name}: {value!r} is outside [{m['lo']}, {m['hi']}]")

"""The DDS transport our executables use: Fast DDS with shared-memory segments large enough for images.

Fast DDS's default shared-memory segment (512 KB) cannot hold one 640x480 rgb8 image, and it is the
publisher's segment that carries a message: larger messages fall back to UDP fragments, which a
best-effort reader mostly loses and a reliable one gets late and in bursts (README, "Large images
between processes", measured with benchmarks/bench_node.py --cross-process). carver_node,
silhouette_node and `voxel-carving replay` therefore load fastdds_large_images.xml, unless the user
chose a profile (FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE set, even empty),
chose built-in transports (FASTDDS_BUILTIN_TRANSPORTS) or another RMW. It must happen before
rclpy.init: Fast DDS reads its profiles when the first participant is created.
"""
from __future__ import annotations

import os
from pathlib import Path

PROFILE = Path(__file__).with_name("fastdds_large_images.xml")
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def use_large_image_profile(environ=os.environ) -> str:
    """Point Fast DDS at our profile unless the user configured the transport; returns what was done
    (one line for the log)."""
    rmw = environ.get("RMW_IMPLEMENTATION", "") or "rmw_fastrtps_cpp"
    if not rmw.startswith("rmw_fastrtps"):
        return f"transport: {rmw} as configured (the Fast DDS large-image profile applies to rmw_fastrtps only)"
    for var in PROFILE_VARS:
        if var in environ:
            return f"transport: Fast DDS profile from {var}={environ[var]!r}"
    if "FASTDDS_BUILTIN_TRANSPORTS" in environ:
        return f"transport: Fast DDS built-in transports {environ['FASTDDS_BUILTIN_TRANSPORTS']!r}"
    environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(PROFILE)
    return (f"transport: Fast DDS profile {PROFILE} (64 MB shared-memory segments, for large images; "
            f"set FASTRTPS_DEFAULT_PROFILES_FILE to use another, empty for Fast DDS defaults)")

"""voxel_carving_ros: volumetric multi-view reconstruction.

The package root and its modules (camera, rig, grid, silhouette, visual_hull, ...) are the pure
algorithm library: numpy, numba and OpenCV only, no ROS import. The ROS layer lives in
``voxel_carving_ros.ros`` and is imported only by the node executables.
"""
import os
import sys

__version__ = "0.1.0"


def numba_cache_dir() -> str | None:
    """Where our numba kernels are cached: NUMBA_CACHE_DIR when set, else the user's cache folder
    (XDG_CACHE_HOME or ~/.cache)/voxel_carving_ros/numba; None where neither can be named."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser(os.path.join("~", ".cache"))
    return os.path.join(base, "voxel_carving_ros", "numba") if os.path.isabs(base) else None


# numba caches a kernel beside its source by default: inside an installed package those are files pip
# does not know, so an uninstall leaves voxel_carving_ros/ behind (a namespace package without
# __init__.py) and it hides an editable install made after it. Set before any kernel is defined; a
# folder that cannot be written makes numba fall back to the source's __pycache__. It is the process's
# setting: other numba code here and in child processes caches there too (by source folder, harmless).
_CACHE = numba_cache_dir()
if _CACHE:
    os.environ["NUMBA_CACHE_DIR"] = _CACHE  # (an empty NUMBA_CACHE_DIR counts as unset, as numba reads it)
    if "numba" in sys.modules:  # imported before us: its configuration has read the environment already
        sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

# OpenMP (numba's threading layer here) makes a thread that waits at the end of a parallel region spin
# for 300,000 turns first. With as many busy threads as cores (camera drivers, a viewer, the
# middleware beside the node) the spinning thread holds the core its partner needs, and every region
# lasts a scheduler time slice: on 2 cores beside 2 busy processes a seeded gvc frame set took 497
# against 53 ms waiting passively, which costs little on a quiet machine (benchmarks/bench_contention.py,
# README "Busy machines"). libgomp reads this once, when numba first starts its threads; a setting of
# the user's (either variable) is kept.
if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
    os.environ["OMP_WAIT_POLICY"] = "passive"

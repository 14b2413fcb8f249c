"""Result files: per-frame npz (occupancy, origin, voxel_size, colours) and binary PLY point sets."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError
from .grid import VoxelGrid

_PLY_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply(path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    """Binary little-endian PLY: x y z float32, red green blue uchar per vertex."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    rgb = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
    if len(xyz) != len(rgb):
        raise ValueError(f"write_ply: {len(xyz)} points but {len(rgb)} colours")
    v = np.empty(len(xyz), _PLY_DTYPE)
    v["x"], v["y"], v["z"] = xyz.T
    v["red"], v["green"], v["blue"] = rgb.T
    header = ("ply\nformat binary_little_endian 1.0\ncomment voxel_carving_ros voxel centres\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(v.tobytes())


def read_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Read back a PLY written by write_ply: xyz float32 (N, 3), rgb uint8 (N, 3)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii")
    if "format binary_little_endian 1.0" not in header:
        raise InputError(f"{path}: not a binary little-endian PLY")
    n = int(header.split("element vertex ")[1].split()[0])
    v = np.frombuffer(data, _PLY_DTYPE, count=n, offset=end)
    return np.stack([v["x"], v["y"], v["z"]], 1), np.stack([v["red"], v["green"], v["blue"]], 1)


def save_result(path, occupancy: np.ndarray, grid: VoxelGrid, colours: np.ndarray | None) -> None:
    arrays = dict(occupancy=occupancy.astype(np.uint8), origin=np.asarray(grid.origin, dtype=np.float64),
                  voxel_size=np.float64(grid.voxel_size))
    if colours is not None:
        arrays["colours"] = colours
    np.savez_compressed(path, **arrays)

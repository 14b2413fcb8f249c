"""Agreement of a reconstruction with ground truth occupancy: IoU, precision, recall."""
from __future__ import annotations

import numpy as np

from .grid import VoxelGrid


def resample(occ: np.ndarray, grid: VoxelGrid, onto: VoxelGrid) -> np.ndarray:
    """Nearest-voxel sample of `occ` (on `grid`) at the voxel centres of `onto` (outside = empty)."""
    if grid.same_as(onto):
        return occ
    xs, ys, zs = onto.axis_centres()
    idx = [np.floor((c - o) / grid.voxel_size).astype(np.int64) for c, o in zip((xs, ys, zs), grid.origin)]
    valid = [(ix >= 0) & (ix < n) for ix, n in zip(idx, grid.shape)]
    clipped = [np.clip(ix, 0, n - 1) for ix, n in zip(idx, grid.shape)]
    out = occ[np.ix_(*clipped)].copy()
    out &= (valid[0][:, None, None] & valid[1][None, :, None] & valid[2][None, None, :]).astype(out.dtype)
    return out


def outside_share(occ: np.ndarray, grid: VoxelGrid, box: VoxelGrid) -> float:
    """Share of the occupied voxels of `occ` (on `grid`) whose centres lie outside `box`: truth that a
    comparison on `box` cannot see, so its recall and IoU say nothing about it."""
    total = np.count_nonzero(occ)
    if not total:
        return 0.0
    inside = [(c >= lo) & (c < hi) for c, lo, hi in zip(grid.axis_centres(), box.min, box.max)]
    return 1.0 - np.count_nonzero(occ[np.ix_(*inside)]) / total


def compare(pred: np.ndarray, truth: np.ndarray) -> dict:
    """IoU, precision and recall of occupancy `pred` against `truth` on the same grid."""
    if pred.shape != truth.shape:
        raise ValueError(f"compare: shapes differ, {pred.shape} vs {truth.shape}")
    p, t = pred.astype(bool), truth.astype(bool)
    tp = int(np.count_nonzero(p & t))
    fp = int(np.count_nonzero(p & ~t))
    fn = int(np.count_nonzero(~p & t))
    union = tp + fp + fn
    return {
        "iou": tp / union if union else 1.0,
        "precision": tp / (tp + fp) if tp + fp else 1.0,
        "recall": tp / (tp + fn) if tp + fn else 1.0,
        "tp": tp, "fp": fp, "fn": fn,
    }

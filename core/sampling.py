"""Voxel subsampling: one representative point per occupied cubic cell."""

from __future__ import annotations

import numpy as np


def voxel_keys(points: np.ndarray, cell: float) -> np.ndarray:
    ijk = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    return (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]


def voxel_reps(points: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices of one representative per voxel (the point nearest the voxel's mean) and,
    for every point, the number of the voxel it falls in (an index into the reps)."""
    keys = voxel_keys(points, cell)
    _, voxel, counts = np.unique(keys, return_inverse=True, return_counts=True)
    voxel = voxel.ravel()
    mean = np.zeros((len(counts), 3))
    np.add.at(mean, voxel, points)
    mean /= counts[:, None]
    d2 = np.sum((points - mean[voxel]) ** 2, axis=1)
    # the nearest point per voxel: sort by (voxel, distance) and take each run's first
    order = np.lexsort((d2, voxel))
    first = np.ones(len(order), bool)
    first[1:] = voxel[order[1:]] != voxel[order[:-1]]
    reps = order[first]
    return reps, voxel


def voxel_count(points: np.ndarray, cell: float) -> int:
    return int(len(np.unique(voxel_keys(points, cell))))

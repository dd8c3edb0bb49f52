"""Voxel subsampling: one representative point per occupied cubic cell."""

from __future__ import annotations

import numpy as np


def voxel_grid(points: np.ndarray, cell: float, pad: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The key of every point's cubic cell of size `cell` and the grid's cells per axis.
    With `pad`, the grid has `pad` empty cells on every side, so the keys of cells up to
    `pad` away from an occupied one are valid too. Built column by column: no (N,3)
    temporaries at millions of points."""
    lo = points.min(axis=0)
    dims = np.floor((points.max(axis=0) - lo) / cell).astype(np.int64) + 1 + 2 * pad
    key = np.zeros(len(points), np.int64)
    for axis in range(3):
        key *= dims[axis]
        key += np.floor((points[:, axis] - lo[axis]) / cell).astype(np.int64) + pad
    return key, dims


def voxel_keys(points: np.ndarray, cell: float) -> np.ndarray:
    return voxel_grid(points, cell)[0]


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

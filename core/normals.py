"""Local surface frames from neighbours: PCA normals (unoriented) and open-border flags."""

from __future__ import annotations

import numpy as np

from .neighbours import Grid

_CHUNK = 10_000  # queries per batch; `check` is called between batches


def local_frames(grid: Grid, queries: np.ndarray, k: int = 16,
                 check=lambda: None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each query: the PCA normal of its k nearest points (sign is arbitrary: the
    cutting planes pass through the normal *line*) and whether it lies on an open border
    of the scan (its neighbours sit on one side of it in the tangent plane), and whether
    its neighbours line up along a curve (a part too thin for this sampling to show a
    surface). `check()` is called between batches (it raises to cancel)."""
    normals = np.empty((len(queries), 3))
    border = np.empty(len(queries), bool)
    linear = np.empty(len(queries), bool)
    for lo in range(0, len(queries), _CHUNK):
        check()
        q = queries[lo : lo + _CHUNK]
        idx, dist = grid.knn(q, k)
        nb = grid.points[idx]
        mean = nb.mean(axis=1)
        rel = nb - mean[:, None, :]
        cov = np.einsum("nki,nkj->nij", rel, rel)
        vals, vecs = np.linalg.eigh(cov)
        n = vecs[:, :, 0]
        linear[lo : lo + len(q)] = vals[:, 1] < 0.3 * vals[:, 2]
        normals[lo : lo + len(q)] = n
        off = mean - q
        off -= np.einsum("ni,ni->n", off, n)[:, None] * n
        border[lo : lo + len(q)] = np.linalg.norm(off, axis=1) > 0.4 * dist[:, 1:].mean(axis=1)
    return normals, border, linear

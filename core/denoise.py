"""Scan noise: measured on the finest level, and averaged out before any plane is cut.

A clean surface is flat at the scale of its sampling: the 8 nearest points of a point
lie in a plane to within a few hundredths of the point spacing. Scanner noise spreads
them into a shell: measured on the benchmark's 1%-of-the-diagonal noise, the shell is 0.55
to 0.8 spacings thick (clean shapes: 0.02 to 0.05; real meshes 0.15 to 0.3, and the noisy
horse of the contraction paper 0.56). On such a shell every local normal is a guess
and the gap between two legs fills with strays, so a noisy cloud's positions are
replaced by the mean of their 24 nearest before the pyramid is built (a tube shrinks by
some R^2 / 4r there, which moves no centre). The points' indices stay as they are: only
the positions the planes are evaluated on change.
"""

from __future__ import annotations

import numpy as np

from .neighbours import Grid

NOISY = 0.4  # median thickness of 8 nearest points, in spacings, above which a cloud is noisy
_AVERAGED = 24  # a noisy position becomes the mean of this many nearest (noise / 5)
_PROBES = 2000  # points the thickness is measured on


def thickness(grid: Grid, spacing: float, rng: np.random.Generator) -> float:
    """Median RMS distance of a point's 8 nearest from their best-fit plane, in spacings."""
    pts = grid.points
    probe = pts[rng.choice(len(pts), size=min(len(pts), _PROBES), replace=False)]
    idx, _ = grid.knn(probe, min(8, len(pts)))
    nb = pts[idx]
    rel = nb - nb.mean(axis=1, keepdims=True)
    smallest = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", rel, rel) / idx.shape[1])[:, 0]
    return float(np.median(np.sqrt(np.maximum(smallest, 0.0)))) / spacing


def averaged(points: np.ndarray, voxel: np.ndarray, reps: np.ndarray, spacing: float) -> np.ndarray:
    """Per voxel (`reps`: one point per voxel of side `spacing`), the mean of the input
    points in the _AVERAGED nearest voxels, each voxel weighted by its count: at 20k
    points a voxel holds one point; at a million, some 25, and the average spans the same
    neighbourhood."""
    count = np.bincount(voxel, minlength=len(reps)).astype(np.float64)
    total = np.stack([np.bincount(voxel, weights=points[:, c], minlength=len(reps)) for c in range(3)], axis=1)
    # cells wider than the 24th neighbour's distance (some 5 spacings on a noisy shell)
    # answer almost every query in one scan
    grid = Grid(reps, 6.0 * spacing)
    out = np.empty_like(total)
    for lo in range(0, len(reps), 50_000):
        idx, _ = grid.knn(reps[lo : lo + 50_000], min(_AVERAGED, len(reps)))
        out[lo : lo + len(idx)] = total[idx].sum(axis=1) / count[idx].sum(axis=1)[:, None]
    return out

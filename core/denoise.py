"""Scan noise: measured, and averaged out before any plane is cut.

A clean surface is flat at the scale of its sampling: the 8 nearest points of a point
lie in a plane to within a few hundredths of the point spacing. Scanner noise spreads
them into a shell. Measured on a 20k-point subset (median RMS distance from the plane,
in spacings): the benchmark's 1%-of-the-diagonal noise 0.58, clean shapes 0.02 to 0.07,
real meshes 0.07 to 0.26, the noisy horse of the contraction paper 0.56. On such a shell
every local normal is a guess and the gap between two legs fills with strays, so a noisy
cloud's positions are replaced by the mean of their 24 nearest before the pyramid is
built (a tube shrinks by some R^2 / 4r there, which moves no centre). The points' indices
stay as they are: only the positions the planes are evaluated on change.
"""

from __future__ import annotations

import numpy as np

from .neighbours import Grid

NOISY = 0.4  # median thickness of 8 nearest points, in spacings, above which a cloud is noisy
# An averaging pass leaves a fifth of the noise: the benchmark's 1% noise then measures
# 0.15-0.26, heavy noise (3-4% of the diagonal) 0.33-0.40; over CLEAN another pass follows
CLEAN = 0.3
PASSES = 3
_AVERAGED = 24  # a noisy position becomes the mean of this many nearest (noise / 5)
_PROBES = 2000  # points the thickness is measured on
_SCALE_POINTS = 20_000  # both are judged on a random subset this large: the same patch at any size


def subset(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The random subset of at most _SCALE_POINTS points noise is judged and averaged on.
    Noise is a length: on a denser cloud the 8 or 24 nearest span a smaller patch, and at
    a million points 24 neighbours lie within the noise itself and average nothing out."""
    if len(points) <= _SCALE_POINTS:
        return points
    return points[rng.choice(len(points), size=_SCALE_POINTS, replace=False)]


def thickness(points: np.ndarray, spacing: float, rng: np.random.Generator) -> float:
    """Median RMS distance of a point's 8 nearest from their best-fit plane, in spacings
    (the sampling of `points`)."""
    probe = points[rng.choice(len(points), size=min(len(points), _PROBES), replace=False)]
    idx, _ = Grid(points, 3.0 * spacing).knn(probe, min(8, len(points)))
    nb = points[idx]
    rel = nb - nb.mean(axis=1, keepdims=True)
    smallest = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", rel, rel) / idx.shape[1])[:, 0]
    return float(np.median(np.sqrt(np.maximum(smallest, 0.0)))) / spacing


def averaged(points: np.ndarray, spacing: float, reps: np.ndarray) -> np.ndarray:
    """Each of `reps` moved to the mean of its _AVERAGED nearest `points` (of sampling
    `spacing`)."""
    # cells wider than the 24th neighbour's distance (some 5 spacings on a noisy shell)
    # answer almost every query in one scan
    grid = Grid(points, 6.0 * spacing)
    out = np.empty_like(reps)
    for lo in range(0, len(reps), 50_000):
        idx, _ = grid.knn(reps[lo : lo + 50_000], min(_AVERAGED, len(points)))
        out[lo : lo + len(idx)] = points[idx].mean(axis=1)
    return out

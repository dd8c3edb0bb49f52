"""A pyramid of voxel subsamples, each with its spatial index and surface frames.

Planes are evaluated on the level whose spacing fits the local radius (a ring of some
12-25 points), so a thin tail and a thick torso cost about the same per seed and the work
does not grow with the size of the scan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .denoise import NOISY, averaged, thickness
from .neighbours import Grid
from .normals import local_frames
from .sampling import voxel_count, voxel_reps


@dataclass(frozen=True)
class Level:
    spacing: float
    points: np.ndarray  # (n,3) representatives
    grid: Grid
    normals: np.ndarray  # (n,3) unoriented
    border: np.ndarray  # (n,) bool, on an open border of the scan
    thin: np.ndarray  # (n,) bool, neighbours line up: the part is too thin for this level
    base: np.ndarray  # (n,) index of each representative among the level-0 representatives
    owner: np.ndarray  # (n0,) the representative (index into this level) of each level-0 one


def sample_spacing(points: np.ndarray, rng: np.random.Generator) -> float:
    """Median distance to the nearest other point, on a random subset."""
    pick = rng.choice(len(points), size=min(len(points), 4000), replace=False)
    sub = points[pick]
    cell = float(np.ptp(sub, axis=0).max()) / 20.0 or 1.0
    _, dist = Grid(sub, cell).knn(sub, 2)
    # a subset of m points out of N is sparser by sqrt(N/m) on a surface
    return float(np.median(dist[:, 1])) * np.sqrt(len(pick) / len(points))


def build_levels(points: np.ndarray, max_points: int, neighbours: int,
                 rng: np.random.Generator) -> tuple[list[Level], np.ndarray, float]:
    """Levels from fine to coarse, the level-0 voxel of every input point, and the
    noise measured on level 0 (see denoise: above NOISY, positions are averaged)."""
    spacing = sample_spacing(points, rng) * 0.9
    while voxel_count(points, spacing) > max_points:
        spacing *= 1.25
    reps, voxel = voxel_reps(points, spacing)
    base_pts = points[reps]
    noise = thickness(Grid(base_pts, 2.0 * spacing), spacing, rng)
    if noise > NOISY:
        base_pts = averaged(points, voxel, base_pts, spacing)
    levels: list[Level] = []
    current = np.arange(len(reps))
    owner = np.arange(len(reps))
    h = spacing
    while True:
        pts = base_pts[current]
        grid = Grid(pts, 2.0 * h)
        normals, border, thin = local_frames(grid, pts, neighbours)
        levels.append(Level(h, pts, grid, normals, border, thin, current, owner))
        if len(current) < 400:
            break
        sub, cell = voxel_reps(pts, 2.0 * h)
        current = current[sub]
        owner = cell[owner]  # voxel v's representative is point v of the next level
        h *= 2.0
    return levels, voxel, noise

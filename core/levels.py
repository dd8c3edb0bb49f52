"""A pyramid of voxel subsamples, each with its spatial index and surface frames.

Planes are evaluated on the level whose spacing fits the local radius (a ring of some
12-25 points), so a thin tail and a thick torso cost about the same per seed and the work
does not grow with the size of the scan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .denoise import CLEAN, NOISY, PASSES, averaged, subset, thickness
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


@dataclass(frozen=True)
class Fine:
    """Level 0 at the scan's own positions: one point per voxel of level 0's first
    spacing, before any averaging. On a clean scan it is level 0 itself; on a noisy one
    the parts too thin for a ring are followed here (core/thin.py), where averaging has not
    pulled a twig back into its branch or two close cables into one."""

    points: np.ndarray  # (m,3)
    spacing: float
    of_point: np.ndarray  # (N,) the fine point of every conditioned point
    base: np.ndarray  # (m,) the level-0 point each fine point stands on


def sample_spacing(points: np.ndarray, rng: np.random.Generator) -> float:
    """Median distance to the nearest other point, on a random subset."""
    pick = rng.choice(len(points), size=min(len(points), 4000), replace=False)
    sub = points[pick]
    cell = float(np.ptp(sub, axis=0).max()) / 20.0 or 1.0
    _, dist = Grid(sub, cell).knn(sub, 2)
    # a subset of m points out of N is sparser by sqrt(N/m) on a surface
    return float(np.median(dist[:, 1])) * np.sqrt(len(pick) / len(points))


def build_levels(points: np.ndarray, max_points: int, neighbours: int, rng: np.random.Generator,
                 check=lambda: None) -> tuple[list[Level], Fine, bool]:
    """Levels from fine to coarse, the unaveraged level 0 (`Fine`: which also maps every
    conditioned point to its level-0 point), and whether the scan was noisy (see denoise:
    thicker than NOISY), which gives it an averaged level 0. `check()` is called between
    the steps (it raises to cancel)."""
    raw_spacing = sample_spacing(points, rng)
    spacing = raw_spacing * 0.9
    sub = subset(points, rng)
    sub_spacing = sample_spacing(sub, rng) if len(sub) < len(points) else raw_spacing
    check()
    while voxel_count(points, spacing) > max_points:
        check()
        spacing *= 1.25
    reps, voxel = voxel_reps(points, spacing)
    base_pts = points[reps]
    fine = Fine(base_pts, spacing, voxel, np.arange(len(reps)))
    check()
    noisy = thickness(sub, sub_spacing, rng) > NOISY
    if noisy:
        base_pts, spacing, on_base = _denoised_base(points, reps, sub, sub_spacing, max_points, rng)
        fine = Fine(fine.points, fine.spacing, voxel, on_base)
    check()
    levels: list[Level] = []
    current = np.arange(len(base_pts))
    owner = np.arange(len(base_pts))
    h = spacing
    while True:
        pts = base_pts[current]
        grid = Grid(pts, 2.0 * h)
        normals, border, thin = local_frames(grid, pts, neighbours, check)
        levels.append(Level(h, pts, grid, normals, border, thin, current, owner))
        check()
        if len(current) < 400:
            break
        keep, cell = voxel_reps(pts, 2.0 * h)
        current = current[keep]
        owner = cell[owner]  # voxel v's representative is point v of the next level
        h *= 2.0
    return levels, fine, noisy


def _denoised_base(points: np.ndarray, reps: np.ndarray, sub: np.ndarray, sub_spacing: float,
                   max_points: int, rng: np.random.Generator) -> tuple[np.ndarray, float, np.ndarray]:
    """Level 0 of a noisy cloud: the averaged subset, voxelised at the subset's sampling,
    and the level-0 point of every voxel representative `reps`: the one nearest its
    averaged position. A noisy shell fills more voxels than its surface, so voxelising the
    raw cloud and averaging afterwards would stack several representatives over one spot
    of the surface (at a million points) and leave gaps beside them. The spacing stays the
    raw subset's: on the averaged surface the points lie closer, but at their own finer
    spacing the fifth of the noise that is left would be a spacing wide. Noise heavier than
    one pass removes (what is left still measures over CLEAN) gets another pass over the
    averaged points, up to PASSES."""
    smooth, rep_smooth = sub, points[reps]
    for _ in range(PASSES):
        both = averaged(smooth, sub_spacing, np.vstack([smooth, rep_smooth]))  # one search for both
        smooth, rep_smooth = both[: len(sub)], both[len(sub) :]
        # measured on its own generator: `rng` goes on as after one pass
        if thickness(smooth, sub_spacing, np.random.default_rng(0)) <= CLEAN:
            break
    spacing = sub_spacing * 0.9
    while voxel_count(smooth, spacing) > max_points:
        spacing *= 1.25
    keep, _ = voxel_reps(smooth, spacing)
    base_pts = smooth[keep]
    nearest = Grid(base_pts, 2.0 * spacing).knn(rep_smooth, 1)[0][:, 0]
    return base_pts, spacing, nearest

# SPDX-License-Identifier: GPL-3.0-or-later
"""The optimal cutting plane of a seed (core/cutting.py) on clouds whose answer is known."""

from __future__ import annotations

import numpy as np

from slice_rig.core.cutting import optimal_cuts, sweep_angles
from slice_rig.core.neighbours import Grid

R = 1.0  # tube radius
SPACING = 0.12


def _tube(axis_y: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals of a tube of radius R along z (length 16 R), its axis at
    (0, axis_y): a lattice SPACING apart, jittered by a tenth of that (a scan's voxel
    subsample is about this even)."""
    phi, z = np.meshgrid(np.arange(0.0, 2 * np.pi, SPACING / R), np.arange(-8 * R, 8 * R, SPACING))
    phi = phi.ravel() + rng.normal(0.0, 0.1 * SPACING / R, phi.size)
    z = z.ravel() + rng.normal(0.0, 0.1 * SPACING, z.size)
    normal = np.stack([np.cos(phi), np.sin(phi), np.zeros(len(phi))], axis=1)
    return normal * R + [0.0, axis_y, 0.0] + z[:, None] * [0.0, 0.0, 1.0], normal


def test_a_slab_that_also_cuts_the_tube_beside_still_gives_the_seeds_own_ring():
    """Two parallel tubes, their walls 1.6 radii apart (two legs, an arm beside a torso).
    A seed on the inner wall of one: the slab across its tube also crosses the other,
    whose far wall lies beyond the rim of the search ball (2.8 radii), so the slab as a
    whole looks cut short. The slice is the seed's own ring all the same: centred on its
    tube's axis, one radius round, closed and valid, with no point of the other tube."""
    rng = np.random.default_rng(0)
    a, na = _tube(0.0, rng)
    b, nb = _tube(3.6 * R, rng)
    points, normals = np.vstack([a, b]), np.vstack([na, nb])
    grid = Grid(points, 2.0 * SPACING)
    seeds = np.flatnonzero((a[:, 1] > 0.97 * R) & (np.abs(a[:, 2]) < 3.0 * R))[:40]
    cuts = optimal_cuts(grid, normals, np.zeros(len(points), bool), a[seeds], na[seeds], rho=2.8 * R,
                        thickness=1.5 * SPACING, angle_step=5.0, link=2.0 * SPACING)
    good = cuts.valid & cuts.closed
    assert good.mean() >= 0.9, f"only {good.sum()} of {len(seeds)} seeds got a ring"
    off_axis = np.hypot(cuts.centre[good, 0], cuts.centre[good, 1])
    assert np.all(off_axis < 0.1 * R), f"centres off the axis by up to {off_axis.max():.2f} R"
    assert np.all(np.abs(cuts.radius[good] - R) < 0.1 * R)
    assert np.all(np.abs(np.abs(cuts.normal[good, 2]) - 1.0) < 0.02)  # across the tube
    assert np.all(cuts.take(good).member_idx < len(a)), "a slice holds points of the other tube"


def test_the_panels_single_precision_angle_step_sweeps_the_command_lines_planes():
    """The sidebar stores the angle step as float32 radians: 5 degrees comes back as
    4.99999985. It swept one plane more (a copy of the first, which took a place among the
    planes evaluated exactly): the elephant rigged in Blender lost a junction and 14 % of
    its coverage against the same scan from the command line."""
    import math

    stored = math.degrees(float(np.float32(math.radians(5.0))))
    assert stored != 5.0
    for a, b in zip(sweep_angles(5.0), sweep_angles(stored)):
        assert a.shape == b.shape and np.allclose(a, b, rtol=0, atol=1e-6)
    alphas, phis = sweep_angles(5.0)
    assert (len(alphas), len(phis)) == (36, 35) and np.isclose(np.degrees(phis[-1]), 85.0)
    alphas, _ = sweep_angles(7.0)  # a step that does not divide 180 stops below it
    assert np.isclose(np.degrees(alphas[-1]), 175.0)

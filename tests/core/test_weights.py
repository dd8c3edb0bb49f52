# SPDX-License-Identifier: GPL-3.0-or-later
"""Binding: weights from slice memberships, checked by what a posed mesh would show."""

from __future__ import annotations

import numpy as np
import pytest

from slice_rig.core.bones import Bones, skeleton_to_bones
from slice_rig.core.errors import SliceRigError
from slice_rig.core.samples import make_sample
from slice_rig.core.weights import bind_weights

R = 0.1  # radius of the "tube" sample (length 1 along z)


def tube_slices(points: np.ndarray, n_slices: int = 700, thickness: float = 0.015, tilt_deg: float = 5.0, seed: int = 0):
    """Slices like the cutting stage makes on a straight tube along z: planes through
    seed points, off the cross-section by up to one sweep step (5 degrees), members in a
    slab of 1.5 sample spacings (the extractor's defaults; 6000 points on this tube are
    0.01 apart), about 10 slices per point. Returns (point_ptr, point_idx, centre, radius)."""
    rng = np.random.default_rng(seed)
    seeds = points[rng.choice(len(points), n_slices, replace=False)]
    tilt = np.radians(tilt_deg) * np.sqrt(rng.random(n_slices))
    phi = rng.random(n_slices) * 2 * np.pi
    normal = np.stack([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), np.cos(tilt)], axis=1)
    member = np.abs(normal @ points.T - np.einsum("sj,sj->s", normal, seeds)[:, None]) < thickness / 2  # (S,N)
    centre = (member @ points) / member.sum(1, keepdims=True)
    radius = np.array([np.linalg.norm(points[m] - c, axis=1).mean() for m, c in zip(member, centre)])
    pt, sl = np.nonzero(member.T)  # sorted by point
    ptr = np.concatenate([[0], np.cumsum(np.bincount(pt, minlength=len(points)))])
    return ptr, sl.astype(np.int64), centre, radius


def two_bones(joint: float = 0.5) -> Bones:
    head = np.array([[0, 0, 0], [0, 0, joint]], float)
    tail = np.array([[0, 0, joint], [0, 0, 1.0]], float)
    return Bones(("a.001", "a.002"), head, tail, np.array([-1, 0]), np.array([False, True]),
                 np.array([[0, -1.0, 0], [0, -1.0, 0]]), np.array([0, 0]))


@pytest.fixture(scope="module")
def tube():
    points = make_sample("tube", "clean", 6000, seed=1).points
    return points, tube_slices(points)


def test_rows_sum_to_one_with_at_most_four_bones(tube):
    points, (ptr, idx, centre, radius) = tube
    bones = skeleton_to_bones(np.linspace([0, 0, 0], [0, 0, 1], 41), np.stack([np.arange(40), np.arange(1, 41)], 1),
                              np.full(41, R), bone_length=1.5)
    w = bind_weights(points, np.arange(len(points)), ptr, idx, centre, radius, bones)
    assert w.bone.shape == w.weight.shape == (len(points), 4)
    assert w.bone.dtype == np.int32 and w.weight.dtype == np.float32
    assert np.allclose(w.weight.sum(1), 1.0, atol=1e-6)
    assert np.all(w.weight >= 0) and np.all((w.weight > 0).sum(1) <= 4)
    assert np.all(bones.deform[w.bone[w.weight > 0]])  # the root control bone gets nothing
    assert np.all((w.bone >= 0) & (w.bone < len(bones)))


def test_rigid_far_from_the_joint_and_blended_at_it(tube):
    points, (ptr, idx, centre, radius) = tube
    w = bind_weights(points, np.arange(len(points)), ptr, idx, centre, radius, two_bones())
    own = (points[:, 2] > 0.5).astype(int)
    gap = np.abs(points[:, 2] - 0.5)
    far = (gap > R) & (np.diff(ptr) > 0)
    share = np.where(w.bone == own[:, None], w.weight, 0).sum(1)
    assert share[far].min() > 0.99
    at = gap < 0.1 * R
    both = np.stack([np.where(w.bone == k, w.weight, 0).sum(1) for k in (0, 1)], 1)
    assert at.sum() > 20 and np.all(both[at] > 0.2)


def test_point_without_slices_falls_back_to_nearest_bone(tube):
    points, (ptr, idx, centre, radius) = tube
    # empty the rows of three points (one near each end, one in the middle)
    lonely = np.array([np.argmin(points[:, 2]), np.argmin(np.abs(points[:, 2] - 0.3)), np.argmax(points[:, 2])])
    counts = np.diff(ptr)
    keep = np.repeat(~np.isin(np.arange(len(points)), lonely), counts)
    counts[lonely] = 0
    ptr2 = np.concatenate([[0], np.cumsum(counts)])
    w = bind_weights(points, np.arange(len(points)), ptr2, idx[keep], centre, radius, two_bones())
    expected_fallback = int(np.sum(counts == 0))
    assert w.fallback == expected_fallback >= 3
    assert np.array_equal(w.bone[lonely, 0], [0, 0, 1]) and np.all(w.weight[lonely, 0] == 1)


def test_rebind_uses_only_the_new_bones(tube):
    """An artist moves the joint and adds a bone: binding again needs no skeleton nodes."""
    points, (ptr, idx, centre, radius) = tube
    head = np.array([[0, 0, 0], [0, 0, 0.3], [0, 0, 0.7], [0.5, 0, 0.5]], float)
    tail = np.array([[0, 0, 0.3], [0, 0, 0.7], [0, 0, 1.0], [0.6, 0, 0.5]], float)
    bones = Bones(("a", "b", "c", "ik"), head, tail, np.array([-1, 0, 1, -1]), np.array([False, True, True, False]),
                  np.tile([0, -1.0, 0], (4, 1)), np.array([0, 0, 0, -1]), np.array([True, True, True, False]))
    w = bind_weights(points, np.arange(len(points)), ptr, idx, centre, radius, bones)
    main = w.bone[:, 0]
    z = points[:, 2]
    assert np.all(main[(z > 0.05) & (z < 0.3 - R)] == 0)
    assert np.all(main[(z > 0.3 + R) & (z < 0.7 - R)] == 1)
    assert np.all(main[z > 0.7 + R] == 2)
    assert not np.any(w.bone[w.weight > 0] == 3)  # a non-deforming bone is never bound


def _rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_linear_blend_skinning_bend_is_smooth(tube):
    """Bend the second bone 60 degrees about its head with LBS: the rest stays rigid, and
    the fold at the joint stretches no neighbourhood more than 3x."""
    points, (ptr, idx, centre, radius) = tube
    w = bind_weights(points, np.arange(len(points)), ptr, idx, centre, radius, two_bones())
    joint = np.array([0, 0, 0.5])
    rigid = [points, (points - joint) @ _rotation_x(np.radians(60)).T + joint]
    posed = sum(np.where(w.bone == k, w.weight, 0).sum(1)[:, None] * rigid[k] for k in (0, 1))

    own = (points[:, 2] > 0.5).astype(int)
    far = np.abs(points[:, 2] - 0.5) > R
    err = np.linalg.norm(posed - np.where(own[:, None] == 1, rigid[1], rigid[0]), axis=1)
    assert err[far].max() < 0.01 * R

    # each point and its 8 nearest rest neighbours; away from the joint both ends of a
    # pair move rigidly together, so only the band around it is measured (stricter)
    band = np.flatnonzero(np.abs(points[:, 2] - 0.5) < 1.5 * R)
    pool = np.flatnonzero(np.abs(points[:, 2] - 0.5) < 2.0 * R)
    q, c = points[band], points[pool]
    d = (q * q).sum(1)[:, None] + (c * c).sum(1)[None] - 2 * q @ c.T  # squared distances
    d[np.arange(len(band)), np.searchsorted(pool, band)] = np.inf  # not its own neighbour
    nb = pool[np.argpartition(d, 7, axis=1)[:, :8]]
    rest = np.linalg.norm(points[band, None] - points[nb], axis=2)
    now = np.linalg.norm(posed[band, None] - posed[nb], axis=2)
    assert np.percentile(now / rest, 99.9) < 3.0


def test_points_sharing_a_group_are_weighted_as_their_own_slices(tube):
    """The extractor keeps one slice list per group (a point of the level it cut on) and
    the group of every point: binding through the groups gives what binding each point's
    own copy of its list gives."""
    points, (ptr, idx, centre, radius) = tube
    bones = two_bones()
    rng = np.random.default_rng(3)
    group = rng.integers(0, len(points), 4000)
    near = points[group] + 0.002 * rng.standard_normal((len(group), 3))  # points standing on their group's
    counts = np.diff(ptr)[group]
    own_ptr = np.concatenate([[0], np.cumsum(counts)])
    own_idx = np.concatenate([idx[ptr[g]:ptr[g + 1]] for g in group])
    grouped = bind_weights(near, group, ptr, idx, centre, radius, bones)
    each = bind_weights(near, np.arange(len(near)), own_ptr, own_idx, centre, radius, bones)
    np.testing.assert_array_equal(grouped.bone, each.bone)
    np.testing.assert_allclose(grouped.weight, each.weight, atol=1e-6)


def test_bad_tables_are_reported():
    points = np.zeros((3, 3))
    with pytest.raises(SliceRigError, match="point -> slice"):
        bind_weights(points, np.zeros(2, int), np.array([0, 1]), np.array([0]), np.zeros((1, 3)), np.ones(1),
                     two_bones())
    with pytest.raises(SliceRigError, match="corrupt"):
        bind_weights(points, np.array([0, 1, 2]), np.array([0, 1]), np.array([0]), np.zeros((1, 3)), np.ones(1),
                     two_bones())
    with pytest.raises(SliceRigError, match="missing slices"):
        bind_weights(points, np.arange(3), np.array([0, 1, 1, 2]), np.array([0, 5]), np.zeros((1, 3)), np.ones(1),
                     two_bones())
    b = two_bones()
    no_deform = Bones(b.names, b.head, b.tail, b.parent, b.connected, b.z_axis, b.chain, np.zeros(2, bool))
    with pytest.raises(SliceRigError, match="Deform"):
        bind_weights(points, np.arange(3), np.array([0, 0, 0, 0]), np.zeros(0, np.int64), np.zeros((1, 3)), np.ones(1),
                     no_deform)


def test_binds_100k_points_in_one_piece():
    """100k points in ~10 slices each, 40 bones: every row filled (the time is measured by
    benchmarks/rig.py, not here: shared machines make timed asserts flaky)."""
    rng = np.random.default_rng(0)
    n, s, b = 100_000, 10_000, 40
    z = rng.random(n)
    points = np.stack([np.cos(7 * z), np.sin(7 * z), 10 * z], 1) + 0.1 * rng.standard_normal((n, 3))
    slice_z = np.sort(rng.random(s))
    centre = np.stack([np.cos(7 * slice_z), np.sin(7 * slice_z), 10 * slice_z], 1)
    # each point in the 10 slices nearest along the curve
    first = np.clip(np.searchsorted(slice_z, z) - 5, 0, s - 10)
    idx = (first[:, None] + np.arange(10)).ravel()
    ptr = np.arange(0, 10 * n + 1, 10)
    joints = np.linspace(0, 1, b + 1)
    nodes = np.stack([np.cos(7 * joints), np.sin(7 * joints), 10 * joints], 1)
    bones = Bones(tuple(f"b.{i:03d}" for i in range(b)), nodes[:-1], nodes[1:], np.arange(b) - 1,
                  np.arange(b) > 0, np.tile([1.0, 0, 0], (b, 1)), np.zeros(b, np.int64))
    w = bind_weights(points, np.arange(len(points)), ptr, idx, centre, np.full(s, 0.1), bones)
    assert np.allclose(w.weight.sum(1), 1, atol=1e-6) and w.fallback == 0

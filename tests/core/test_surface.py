# SPDX-License-Identifier: GPL-3.0-or-later
"""The skin surface of a point scan (core/surface.py): closed, over the points, facing out,
one sheet (no inner wall inside a hollow scan), and bound through the points' slices."""

import numpy as np
import pytest

from slice_rig.core.levels import sample_spacing
from slice_rig.core.samples import make_sample, quadruped_cloud
from slice_rig.core.surface import boundary_edges, nearest_points, skin_surface, surface_distance


@pytest.fixture(scope="module")
def quadruped():
    points = quadruped_cloud(20000).points
    verts, tris = skin_surface(points)
    return points, verts, tris


def test_the_skin_of_the_sample_is_closed_and_holds_every_point_within_one_and_a_half_spacings(quadruped):
    points, verts, tris = quadruped
    assert boundary_edges(tris) == 0, "watertight: every edge has a triangle on both sides"
    h = sample_spacing(points, np.random.default_rng(0))
    d = surface_distance(points, verts, tris)
    assert d.max() <= 1.5 * h, f"farthest point {d.max() / h:.2f} spacings from the surface"
    assert np.median(d) < 0.5 * h
    assert 20_000 < len(verts) < 150_000, "about as detailed as the scan, not a voxel dump"


def test_the_skin_faces_out_and_has_no_inner_wall(quadruped):
    points, verts, tris = quadruped
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert volume > 0, "outward triangles enclose a positive volume"
    # the sample's body is a tube of radius about 0.11 m around its spine (z = 0.6 m): a
    # hollow shell of points, yet no skin vertex lies deep inside it
    spine = np.abs(verts[:, 1]) < 0.02
    inside = spine & (np.abs(verts[:, 0]) < 0.3) & (np.abs(verts[:, 2] - 0.6) < 0.05)
    assert not inside.any(), "a hollow scan gets one outer sheet, no inner wall"


def test_a_hollow_shell_is_one_sheet_with_the_volume_of_the_solid():
    """A sphere of points (a closed shell): the skin encloses the ball, whatever the hole
    between the points."""
    rng = np.random.default_rng(1)
    d = rng.standard_normal((8000, 3))
    points = d / np.linalg.norm(d, axis=1, keepdims=True)
    verts, tris = skin_surface(points)
    assert boundary_edges(tris) == 0
    r = np.linalg.norm(verts, axis=1)
    assert r.min() > 0.9 and r.max() < 1.1, (r.min(), r.max())
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert abs(volume / (4 / 3 * np.pi) - 1) < 0.05


def test_every_skin_vertex_is_bound_through_its_nearest_point():
    sample = make_sample("y_branch", "clean", 6000)
    verts, _ = skin_surface(sample.points)
    near = nearest_points(verts, sample.points)
    brute = np.argmin(((verts[::97, None, :] - sample.points[None]) ** 2).sum(axis=2), axis=1)
    np.testing.assert_array_equal(near[::97], brute)
    h = sample_spacing(sample.points, np.random.default_rng(0))
    gap = np.linalg.norm(verts - sample.points[near], axis=1)
    assert np.median(gap) < 1.5 * h and np.percentile(gap, 99) < 3 * h, "a vertex sits by the point it is bound as"

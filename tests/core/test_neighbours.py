# SPDX-License-Identifier: GPL-3.0-or-later
"""The spatial grid every stage queries: exact neighbours, against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from slice_rig.core.neighbours import Grid, run_positions


def test_run_positions_concatenates_the_runs():
    rng = np.random.default_rng(1)
    starts, counts = rng.integers(0, 500, 80), rng.integers(0, 5, 80)
    expected = np.concatenate([np.arange(s, s + c) for s, c in zip(starts, counts)])
    assert np.array_equal(run_positions(starts, counts), expected)
    assert len(run_positions(np.array([3]), np.array([0]))) == 0


@pytest.mark.parametrize("flat", [False, True])
def test_radius_and_knn_match_brute_force(flat):
    """Inside the cloud and beyond its grid's edge (queries up to half its size outside;
    a flat cloud is one cell thick, so every query's cube crosses the edge)."""
    rng = np.random.default_rng(2)
    points = rng.random((3000, 3)) * ([1.0, 1.0, 0.0] if flat else 1.0)
    queries = np.vstack([rng.random((50, 3)), rng.random((50, 3)) * 2.0 - 0.5])
    d = np.linalg.norm(queries[:, None] - points[None], axis=2)
    grid = Grid(points, 0.05)
    ptr, idx = grid.radius(queries, 0.12)
    for i in range(len(queries)):
        assert set(idx[ptr[i]:ptr[i + 1]].tolist()) == set(np.flatnonzero(d[i] <= 0.12).tolist())
    nb, dist = grid.knn(queries, 8)
    assert np.array_equal(np.sort(nb, axis=1), np.sort(np.argsort(d, axis=1)[:, :8], axis=1))
    assert np.allclose(dist, np.sort(d, axis=1)[:, :8])

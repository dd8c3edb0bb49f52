# SPDX-License-Identifier: GPL-3.0-or-later
"""The skeleton graph's bridging of parts that the slices left apart (core/graph.py)."""

from __future__ import annotations

import numpy as np

from slice_rig.core.graph import _long_bridges
from slice_rig.core.neighbours import Grid

R = 0.05  # tube radius


def _two_chains(gap_from: float = 0.3, gap_to: float = 0.6):
    """Two chains on the z axis, [0, gap_from] and [gap_to, 1], nodes half a radius apart."""
    a = np.arange(0.0, gap_from + 1e-9, R / 2)
    b = np.arange(gap_to, 1.0 + 1e-9, R / 2)
    pos = np.zeros((len(a) + len(b), 3))
    pos[:, 2] = np.concatenate([a, b])
    edges = np.array([(i, i + 1) for i in range(len(a) - 1)]
                     + [(len(a) + i, len(a) + i + 1) for i in range(len(b) - 1)], np.int64)
    rad = np.full(len(pos), R)
    axis = np.tile([0.0, 0.0, 1.0], (len(pos), 1))
    return pos, rad, axis, edges, len(a)


def _tube(z_ranges, n: int = 6000) -> Grid:
    rng = np.random.default_rng(0)
    z = np.concatenate([rng.uniform(lo, hi, n) for lo, hi in z_ranges])
    phi = rng.uniform(0, 2 * np.pi, len(z))
    pts = np.stack([R * np.cos(phi), R * np.sin(phi), z], axis=1)
    return Grid(pts, R / 4)


def test_a_part_joins_the_part_its_end_runs_into_through_the_scan():
    pos, rad, axis, edges, n_a = _two_chains()
    bridges = _long_bridges(pos, rad, axis, edges, _tube([(0.0, 1.0)]))
    # the end at z = 0.3 runs up the tube into the chain beyond (and that one's end back down)
    assert {tuple(sorted(b)) for b in bridges.tolist()} == {(n_a - 1, n_a)}


def test_parts_with_air_between_them_stay_apart():
    pos, rad, axis, edges, _ = _two_chains()
    # two tubes end to end with 0.3 of nothing between them (two objects in one scan)
    assert len(_long_bridges(pos, rad, axis, edges, _tube([(0.0, 0.3), (0.6, 1.0)]))) == 0


def test_an_end_pointing_elsewhere_is_not_bridged():
    pos, rad, axis, edges, n_a = _two_chains()
    # the lower chain's last node turned sideways: its end points out of the tube
    pos[n_a - 1] = pos[n_a - 2] + [R / 2, 0.0, 0.0]
    bridges = _long_bridges(pos, rad, axis, edges, _tube([(0.0, 1.0)]))
    assert all(n_a - 1 not in b for b in bridges.tolist())

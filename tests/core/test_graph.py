# SPDX-License-Identifier: GPL-3.0-or-later
"""The skeleton graph (core/graph.py): the bridging of parts that the slices left apart, and
the joins of branches into their junctions."""

from __future__ import annotations

import numpy as np

from slice_rig.core.graph import (TRIM, TRIM_MIN, _from_an_end, _join_axis, _long_bridges, _straight_axis,
                                  _through_scan, _unreliable_end, collapse_junctions, place_junctions, prune_twigs)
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


def _legs(gap: float, n: int = 6000) -> Grid:
    """Two upright tubes of radius R side by side on the x axis, `gap` between their walls."""
    rng = np.random.default_rng(1)
    z = rng.uniform(0.0, 1.0, 2 * n)
    phi = rng.uniform(0, 2 * np.pi, 2 * n)
    x0 = np.where(np.arange(2 * n) < n, -1.0, 1.0) * (R + gap / 2)
    return Grid(np.stack([x0 + R * np.cos(phi), R * np.sin(phi), z], axis=1), R / 4)


def test_a_gap_along_a_tube_is_bridged_through_it_and_never_across_to_the_leg_beside_it():
    """A bridge runs through the part it continues: along the tube the slab across the way
    holds the tube's ring around it; across to the leg beside it the slab between them
    holds no point, even with radii bloated 1.5-fold by oblique slices."""
    scan = _legs(gap=2.0 * R)
    x = R + R  # each leg's axis
    pos = np.array([[-x, 0, 0.3], [-x, 0, 0.45], [-x, 0, 0.5], [x, 0, 0.5]])
    rad = np.array([R, R, 1.5 * R, 1.5 * R])
    pairs = np.array([[0, 1], [2, 3]])
    np.testing.assert_array_equal(_through_scan(pos, rad, pairs, scan), [True, False])


def test_a_bridge_across_a_hole_in_one_side_of_the_tube_is_kept():
    """Three of the four quadrants round the way hold the ring: a hole in one side (a scan
    gap) is no reason to leave the tube in two parts."""
    rng = np.random.default_rng(2)
    z, phi = rng.uniform(0.0, 1.0, 6000), rng.uniform(0, 2 * np.pi, 6000)
    hole = (np.abs(z - 0.5) < 0.1) & (np.cos(phi) > 0) & (np.sin(phi) > 0)  # a quarter of the ring
    pts = np.stack([R * np.cos(phi), R * np.sin(phi), z], axis=1)[~hole]
    pos = np.array([[0.0, 0, 0.35], [0.0, 0, 0.65]])
    assert _through_scan(pos, np.full(2, 2 * R), np.array([[0, 1]]), Grid(pts, R / 4)).all()


def test_a_gap_is_crossed_from_where_a_part_stops_never_between_the_middles_of_two_parts():
    """Two chains, each a part of its own: a bridge from either's end may continue it; one
    between two nodes inside both chains, or from the tip of a twig (pruned later as the
    final tree's twigs are), would join two legs side by side."""
    pos, rad, axis, edges, n_a = _two_chains()
    twig = len(pos)  # a short twig off the first chain's fourth node, pointing at the other
    pos = np.vstack([pos, pos[3] + [R / 2, 0.0, 0.0], [[0.3, 0.3, 0.3]]])
    rad = np.append(rad, [R, R])
    edges = np.vstack([edges, [[3, twig]]])
    pairs = np.array([[3, n_a + 3], [n_a - 1, n_a + 3], [n_a - 1, n_a], [0, twig - 1], [twig, n_a + 3],
                      [twig + 1, 3]])  # the last: a node no edge reached (a part of one node)
    np.testing.assert_array_equal(_from_an_end(pos, rad, edges, pairs, 1.6), [False, True, True, True, False, True])
    assert _from_an_end(pos, rad, edges, np.zeros((0, 2), np.int64), 1.6).shape == (0,)


def test_a_leg_leaves_the_hip_on_a_quarter_circle():
    """A leg hanging 0.08 beside a spine joins it on the quarter circle of radius 0.08
    that the corner between the spine and the leg's axis allows, then runs straight."""
    hip = np.zeros(3)
    first = np.array([0.0, 0.08, -0.2])  # the leg's first reliable node
    leg = (np.array([0.0, 0.08, -0.3]), np.array([0.0, 0.0, 1.0]))
    spine = (np.array([0.3, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    join = _join_axis(hip, first, leg + spine)
    centre = np.array([0.0, 0.0, -0.08])
    assert np.allclose(np.linalg.norm(join - centre, axis=1), 0.08)
    assert np.allclose(join[-1], [0.0, 0.08, -0.08])  # from there straight down to `first`
    assert np.all(np.diff(join[:, 1]) > 0) and np.all(np.diff(join[:, 2]) < 0)
    # no axes: the straight chord
    chord = _join_axis(hip, first, None)
    assert np.allclose(np.cross(chord, first), 0.0)


def test_a_chain_end_that_curls_is_dropped_before_the_tip_and_a_straight_one_kept():
    """The last nodes of a chain are dropped before its tip is extended only where they
    stop being cross-sections: nodes curling round near an open end (their slices tilted
    across it) go; a straight end keeps all but its last quarter radius."""
    z = np.arange(0.0, 0.5, R / 4)[::-1]  # the end node first, at z = 0.4875
    straight = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    up = np.tile([0.0, 0.0, 1.0], (len(z), 1))
    assert _unreliable_end(straight, up, R) == TRIM_MIN * R
    # the same chain ending in a curl: four nodes round a circle of 0.12 R beyond its end
    phi = np.linspace(0.0, 1.5 * np.pi, 4)[::-1]
    curl = np.stack([0.12 * R * np.cos(phi) - 0.12 * R, 0.12 * R * np.sin(phi), np.full(4, 0.5)], axis=1)
    tilted = np.tile([1.0, 0.0, 0.0], (4, 1))
    q, ax = np.vstack([curl, straight]), np.vstack([tilted, up])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
    assert _unreliable_end(q, ax, R) >= s[4]  # the curl goes, the straight part from its start stays
    assert _unreliable_end(q, ax, R) <= TRIM * R


def test_a_straight_branch_axis_is_fitted_long_and_a_curving_one_short():
    """The axis a branch leaves its junction along: a straight noisy leg is fitted over
    its whole length (one stray node does not tilt it); a curving tail only near the
    junction, so the axis is the tail's tangent there, not a chord of the curve."""
    rng = np.random.default_rng(0)
    r = 0.04
    arc = np.arange(0.0, 0.6, r / 2)
    leg = np.stack([np.zeros_like(arc), np.zeros_like(arc), -arc], axis=1) + rng.normal(0, 0.05 * r, (len(arc), 3))
    leg[12] += [0.4 * r, 0.0, 0.0]  # a stray node
    c, d, straight = _straight_axis(leg, arc, 0.1, r)
    assert straight and abs(d[2]) > np.cos(np.radians(1.0))
    # a tail on a circle of radius 10 r, leaving along +x
    bend = 10 * r
    tail = np.stack([bend * np.sin(arc / bend), np.zeros_like(arc), bend * (np.cos(arc / bend) - 1)], axis=1)
    c, d, straight = _straight_axis(tail, arc, 0.1, r)
    assert not straight
    mid = 0.1 + 0.5 * 4 * r  # the middle of the first stretch: 4 radii from the start
    tangent = np.array([np.cos(mid / bend), 0.0, -np.sin(mid / bend)])
    assert abs(d @ tangent) > np.cos(np.radians(2.0))



def _chains(pieces, step: float = 0.25):
    """Straight chains (start node, direction, length, radius), nodes `step` apart; node 0
    is a junction at the origin and a chain may start at the last node of an earlier one
    (start -k: the end of the k-th chain from the last). Positions, radii, adjacency."""
    pos, rad, adj, ends = [np.zeros(3)], [pieces[0][3]], [set()], []
    for start, direction, length, r in pieces:
        prev = 0 if start == 0 else ends[start]
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        base = pos[prev]
        for s in np.arange(step, length + 1e-9, step):
            pos.append(base + s * d)
            rad.append(r)
            adj.append({prev})
            adj[prev].add(len(pos) - 1)
            prev = len(pos) - 1
        ends.append(prev)
    return np.array(pos), np.array(rad), adj


def _skin(pos, rad, adj, per_edge: int = 60) -> Grid:
    """The scan around chains: rings of each node's radius round every edge, and a
    sphere of its radius round node 0 (the junction), closing the body there."""
    rng = np.random.default_rng(3)
    pts = [pos[0] + rad[0] * _unit(rng.normal(size=(2000, 3)))]
    for a in range(len(adj)):
        for b in adj[a]:
            if b < a:
                continue
            t = rng.uniform(0.0, 1.0, (per_edge, 1))
            axis = _unit(pos[b] - pos[a])
            side = _unit(np.cross(axis, rng.normal(size=(per_edge, 3))))
            pts.append(pos[a] + t * (pos[b] - pos[a]) + rad[a] * side)
    return Grid(np.vstack(pts), float(rad.min()) / 2)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_a_limb_stub_that_sticks_out_of_a_thick_body_is_kept_and_a_bump_is_pruned():
    """A body of radius 2 (long up and down); sideways, a stub 3 long: thin (radius 0.8)
    it reaches a radius of its own beyond the body's surface, a limb (an elephant's
    arm); as thick as the body, it is a bump of the body's own slices."""
    for stub_r, kept in ((0.8, True), (2.0, False)):
        pos, rad, adj = _chains([(0, (0, 0, 1), 10.0, 2.0), (0, (0, 0, -1), 10.0, 2.0), (0, (1, 0, 0), 3.0, stub_r)])
        prune_twigs(pos, rad, adj, 1.6)
        assert (len(adj[0]) == 3) == kept, stub_r


def test_a_limb_stub_is_measured_against_the_body_not_its_wide_junction():
    """The same body and stubs, the junction's own radius 3.5: its slices cut across the
    stub leaving it and come out wider than the body (the elephant's shoulder, 0.133
    where the torso around it is 0.107). The thin stub still reaches beyond the body's
    surface and is kept; the thick one is still a bump."""
    for stub_r, kept in ((0.8, True), (2.0, False)):
        pos, rad, adj = _chains([(0, (0, 0, 1), 10.0, 2.0), (0, (0, 0, -1), 10.0, 2.0), (0, (1, 0, 0), 3.0, stub_r)])
        rad[0] = 3.5
        prune_twigs(pos, rad, adj, 1.6)
        assert (len(adj[0]) == 3) == kept, stub_r


def test_a_fork_is_a_joint_of_its_own_at_its_own_size_from_a_thick_junction():
    """A junction of radius 3 (a torso, long sideways) and, 4 above it, a fork into two
    branches: a thin fork (radius 1, a head's) is a joint of its own; a fork as thick as
    the torso's junction is the same joint."""
    for fork_r, joints in ((1.0, 2), (3.0, 1)):
        pos, rad, adj = _chains([(0, (1, 0, 0), 10.0, 3.0), (0, (-1, 0, 0), 10.0, 3.0), (0, (0, 0, 1), 4.0, fork_r),
                                 (-1, (1, 0, 1), 10.0, fork_r), (-2, (-1, 0, 1), 10.0, fork_r)])
        collapse_junctions(pos, rad, adj, 2.0)
        assert sum(len(a) >= 3 for a in adj) == joints, fork_r


def test_a_junction_moves_only_where_its_branch_axes_fix_it():
    """A dog's hip, its scattered centre sagged 0.6 down and 0.7 back: legs hanging from
    a horizontal spine fix it both ways, back onto the spine above the legs. A standing
    figure's hip: the spine up and the legs down, converging by 15 degrees (their axes
    cross 3.7 below, in the air between the thighs): along the upright the axes hardly
    constrain it, so it stays where its slices put it and only moves across."""
    pos, rad, adj = _chains([(0, (1, 0, 0), 10.0, 2.0), (0, (-1, 0, 0), 10.0, 2.0),
                             (0, (0, 0.2, -1), 8.0, 0.8), (0, (0, -0.2, -1), 8.0, 0.8)])
    scan = _skin(pos, rad, adj)
    pos[0] = (0.7, 0.0, -0.6)
    place_junctions(pos, rad, adj, scan)
    assert np.linalg.norm(pos[0]) < 0.05, pos[0]
    tilt = np.tan(np.radians(15.0))
    pos, rad, adj = _chains([(0, (0, 0, 1), 10.0, 2.0), (0, (1, 0, 0), 1.0, 1.0), (-1, (-tilt, 0, -1), 10.0, 1.0),
                             (0, (-1, 0, 0), 1.0, 1.0), (-1, (tilt, 0, -1), 10.0, 1.0)])
    scan = _skin(pos, rad, adj)
    pos[0] = (0.3, 0.0, 0.0)
    place_junctions(pos, rad, adj, scan)
    assert abs(pos[0][2]) < 0.05 and abs(pos[0][0]) < 0.05, pos[0]


def test_a_junction_never_moves_out_of_the_scan_where_its_branch_axes_meet_in_the_air():
    """Three branches (radius 1) fanning out from a rounded junction, side by side within
    17 degrees of one another: their straight axes meet 1.5 behind the junction, out in
    the air beyond its rounded back, so it stays where its slices put it. The same
    branches from a junction whose scan reaches back there (a body going on behind it)
    move it back to where the axes meet, also where the scan is open on one side (seen
    from one side only, its lower half missing, as the camel's flank is): there every
    place's points lie to one side, the junction's old place's as much as its new one's."""
    apex = np.array([-1.5, 0.0, 0.0])
    dirs = _unit(np.array([[1.0, 0.3 * np.cos(a), 0.3 * np.sin(a)] for a in (0.0, 2.1, 4.2)]))
    pos, rad, adj = [np.zeros(3)], [1.0], [set()]
    for d in dirs:
        prev = 0
        for s in np.arange(2.0, 12.0, 0.25):  # from just beyond the junction out along the axis
            pos.append(apex + s * d)
            rad.append(1.0)
            adj.append({prev})
            adj[prev].add(len(pos) - 1)
            prev = len(pos) - 1
    pos, rad = np.array(pos), np.array(rad)
    for body_behind, open_side in ((False, False), (True, False), (True, True)):
        p, a = pos.copy(), [set(n) for n in adj]
        scan = _skin(p, rad, a)
        if body_behind:  # a torso of radius 1.5 running on behind, along -x, in place of the rounded back
            rng = np.random.default_rng(4)
            x = rng.uniform(-6.0, 0.0, 6000)
            phi = rng.uniform(0, 2 * np.pi, 6000)
            front = scan.points[scan.points[:, 0] >= 0.0]
            scan = Grid(np.vstack([front, np.stack([x, 1.5 * np.cos(phi), 1.5 * np.sin(phi)], axis=1)]), 0.5)
        if open_side:
            scan = Grid(scan.points[scan.points[:, 2] > 0.0], 0.5)
        place_junctions(p, rad, a, scan)
        want = apex if body_behind else np.zeros(3)
        assert np.linalg.norm(p[0] - want) < 0.1, (body_behind, open_side, p[0])

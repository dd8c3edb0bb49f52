# SPDX-License-Identifier: GPL-3.0-or-later
"""What real scans bring and synthetic clouds do not: repeated points, coarse meshes,
stray points, any unit and any distance from the origin, parts too thin for a ring, and
(when ../shared/data is there) the real models themselves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slice_rig.core.errors import SliceRigError
from slice_rig.core.params import SkeletonParams
from slice_rig.core.pointio import read_scan
from slice_rig.core.samples import make_sample
from slice_rig.core.skeleton import extract_skeleton
from slice_rig.core.graph import component_labels
from slice_rig.core.thin import _geodesic, follow_thin

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"{DATA} not found (third-party shapes, never in the repo)")


def _parts(n: int, edges: np.ndarray) -> int:
    lab = component_labels(n, edges[:, 0], edges[:, 1])
    return len(np.unique(lab[np.bincount(edges.ravel(), minlength=n) > 0]))


def _axis_error(nodes: np.ndarray, length: float, radius: float) -> np.ndarray:
    """Distance of each node from the x axis, in tube radii, for nodes within the tube's length."""
    inside = (nodes[:, 0] > 0.05 * length) & (nodes[:, 0] < 0.95 * length)
    return np.hypot(nodes[inside, 1], nodes[inside, 2]) / radius


def tube_mesh(length: float = 1.0, radius: float = 0.08, around: int = 8, rings: int | None = None):
    """A closed, coarsely tessellated tube along x: `around` vertices per ring, rings about
    1.5 radii apart (as the neuron meshes are), end caps fanned from a centre vertex."""
    rings = rings or int(length / (1.5 * radius)) + 1
    x = np.linspace(0.0, length, rings)
    a = 2 * np.pi * np.arange(around) / around
    ring = np.stack([np.repeat(x, around), radius * np.tile(np.cos(a), rings), radius * np.tile(np.sin(a), rings)], 1)
    verts = np.vstack([ring, [[0.0, 0, 0], [length, 0, 0]]])
    faces = []
    for r in range(rings - 1):
        for k in range(around):
            i, j = r * around + k, r * around + (k + 1) % around
            faces += [(i, j, j + around), (i, j + around, i + around)]
    c0, c1 = len(verts) - 2, len(verts) - 1
    for k in range(around):
        faces += [(c0, (k + 1) % around, k), (c1, (rings - 1) * around + k, (rings - 1) * around + (k + 1) % around)]
    return verts, np.array(faces)


# --------------------------------------------------------------------------- conditioning


def test_repeated_points_are_merged_and_every_copy_is_bound():
    """A triangle soup repeats every vertex; the extractor used to divide by a zero spacing."""
    sample = make_sample("tube", "clean", 6000, seed=2)
    soup = np.vstack([sample.points, sample.points, sample.points + 1e-9])
    sk = extract_skeleton(soup)
    assert (sk.junctions, sk.ends, _parts(len(sk.nodes), sk.edges)) == (0, 2, 1)
    assert sk.meta["merged"] == 2 * 6000 and sk.meta["distinct"] == 6000
    counts = sk.slice_count
    assert len(counts) == len(soup) and counts.min() > 0
    # each copy of a point has exactly its original's slices
    np.testing.assert_array_equal(sk.slices_of(0), sk.slices_of(6000))


@pytest.mark.parametrize("scale,offset", [(1e-5, 0.0), (1e6, 0.0), (1.0, 1e9), (1e-3, -3e7)])
def test_units_and_distance_from_the_origin_do_not_matter(scale, offset):
    sample = make_sample("y_branch", "clean", 8000, seed=1)
    base = extract_skeleton(sample.points)
    moved = extract_skeleton(sample.points * scale + offset)
    assert (moved.junctions, moved.ends) == (base.junctions, base.ends) == (1, 3)
    # the same skeleton up to rounding: every node near one of the other's (they lie half
    # a radius apart along a chain), radii alike
    back = (moved.nodes - offset) / scale
    r = float(np.median(base.radius))
    gap = np.linalg.norm(back[:, None] - base.nodes[None], axis=2)
    assert gap.min(axis=1).max() < 0.3 * r and gap.min(axis=0).max() < 0.3 * r
    assert abs(np.median(moved.radius) / scale - r) < 0.02 * r


def test_isolated_points_are_dropped_but_still_weighted():
    sample = make_sample("tube", "clean", 6000, seed=4)
    rng = np.random.default_rng(0)
    strays = rng.uniform(-1.5, 2.5, size=(12, 3))
    strays[:, 1:] += 1.0  # well off the tube
    sk = extract_skeleton(np.vstack([sample.points, strays]))
    assert sk.meta["outliers"] >= 10
    assert (sk.junctions, sk.ends, _parts(len(sk.nodes), sk.edges)) == (0, 2, 1)
    assert sk.slice_count[-12:].min() > 0  # the strays join their nearest kept point's slices


def test_a_coarse_mesh_is_sampled_by_its_faces():
    """Eight vertices round the tube, rings 1.5 radii apart: the vertices alone hold no
    ring of points; the faces, sampled by area, do."""
    verts, faces = tube_mesh()
    sk = extract_skeleton(verts, faces=faces)
    assert (sk.junctions, sk.ends, _parts(len(sk.nodes), sk.edges)) == (0, 2, 1)
    assert sk.meta["surface_samples"] >= 20_000
    assert sk.meta["mesh_smoothed"] is False  # coarse, not noisy: its faces all bulge outward
    assert np.median(_axis_error(sk.nodes, 1.0, 0.08)) < 0.1
    assert len(sk.point_group) == len(verts) and sk.slice_count.min() > 0  # every vertex bound
    with pytest.raises(SliceRigError, match="at least 200"):
        extract_skeleton(verts)  # without its faces, 114 vertices are too few


def test_a_low_poly_beam_rigs_along_its_length():
    """A box of 8 vertices and 12 triangles, 1 long and 0.1 square: every vertex is a
    corner, farther from the axis than its local radius, so judged by its vertices it
    was refused as reaching 0 % of the scan. Judged by its surface it is a beam."""
    box = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 0.1) for z in (0.0, 0.1)])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    sk = extract_skeleton(box, faces=faces)
    assert (sk.junctions, sk.ends, _parts(len(sk.nodes), sk.edges)) == (0, 2, 1)
    assert np.ptp(sk.nodes[:, 0]) > 0.95 and np.abs(sk.nodes[:, 1:] - 0.05).max() < 0.01
    assert sk.meta["coverage"] > 0.6 and sk.meta["outliers"] == 0


def test_a_spike_of_four_vertices_rigs_along_its_height():
    """A triangular pyramid, 1 tall on a base 0.3 wide: each of its 4 vertices has only 3
    others, so all of them were dropped as isolated, and then the extractor crashed (an
    empty cloud). A triangle's corner lies on the surface: never a stray."""
    spike = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.3, 0.0], [0.1, 0.1, 1.0]])
    sk = extract_skeleton(spike, faces=np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]]))
    assert (sk.junctions, sk.ends) == (0, 2) and np.ptp(sk.nodes[:, 2]) > 0.9
    assert sk.meta["outliers"] == 0 and len(sk.point_group) == 4


def test_a_noisy_mesh_is_smoothed_over_its_edges():
    """Vertices pushed off a finely tessellated tube by half its radius at random (4 % of
    the diagonal): as a cloud the samples fill a volume and are refused; smoothed over the
    mesh's edges first, the tube is one centred chain."""
    r = 0.08
    verts, faces = tube_mesh(1.0, r, around=32, rings=int(1.0 / (2 * np.pi * r / 32)) + 1)
    noisy = verts + np.random.default_rng(1).normal(0.0, 0.5 * r, verts.shape)
    sk = extract_skeleton(noisy, faces=faces)
    assert sk.meta["mesh_smoothed"] is True
    assert (sk.junctions, sk.ends, _parts(len(sk.nodes), sk.edges)) == (0, 2, 1)
    assert np.median(_axis_error(sk.nodes, 1.0, r)) < 0.15
    assert len(sk.point_group) == len(verts) and sk.slice_count.min() > 0


@pytest.mark.parametrize("caps", [True, False])
def test_coarse_is_told_from_noisy_whichever_way_the_faces_wind(caps):
    """A coarse tube's faces turn 45 degrees against each other, as noise makes them, but
    its vertices all bulge the same way: not noisy, with the faces wound either way and
    with its ends open (no inside to tell which way is out). Noise of a fifth of its
    radius on the vertices of a fine tube is."""
    from slice_rig.core.denoise import mesh_noisy

    verts, faces = tube_mesh(around=8)
    if not caps:
        faces = faces[np.all(faces < len(verts) - 2, axis=1)]
    for wound in (faces, faces[:, ::-1]):
        assert not mesh_noisy(verts, wound)
    fine, fine_faces = tube_mesh(around=32, rings=80)
    noisy = fine + np.random.default_rng(2).normal(0.0, 0.2 * 0.08, fine.shape)
    assert mesh_noisy(noisy, fine_faces) and mesh_noisy(noisy, fine_faces[:, ::-1])
    assert not mesh_noisy(fine, fine_faces)


def test_slab_thickness_is_in_point_spacings():
    """The same value means the same on every scan: 3 spacings is a thick slab, still one chain."""
    sample = make_sample("tube", "clean", 8000, seed=1)
    for scale in (1.0, 1000.0):
        sk = extract_skeleton(sample.points * scale, params=SkeletonParams(thickness=3.0))
        assert (sk.junctions, sk.ends) == (0, 2) and sk.meta["thickness"] == 3.0
        assert sk.meta["coverage"] > 0.95
    with pytest.raises(SliceRigError, match="0.5 to 6 point spacings"):
        SkeletonParams(thickness=0.01).check()


def test_a_blob_is_refused_not_returned():
    """The surface of a potato (an ellipsoid 1 : 1.3 : 1.6) is no tube: a result would
    reach a sliver of it, or be a stub with nothing to bend. (A solid ball is refused
    earlier, as a volume: test_bad_input.)"""
    rng = np.random.default_rng(3)
    blob = rng.normal(size=(20_000, 3))
    blob *= np.array([1.0, 1.3, 1.6]) / np.linalg.norm(blob, axis=1)[:, None]
    with pytest.raises(SliceRigError, match="not made of tube-like parts|not tubular|blob or a box"):
        extract_skeleton(blob)


# ----------------------------------------------------------------------------- thin parts


def _line_tree(rng: np.random.Generator, spacing: float = 0.004, jitter: float = 0.001):
    """A trunk and two branches as lines of points (a lidar twig: one point across)."""
    def line(a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        t = np.arange(0.0, 1.0, spacing / np.linalg.norm(b - a))
        return a + t[:, None] * (b - a) + rng.normal(scale=jitter, size=(len(t), 3))

    return np.vstack([line((0, 0, 0), (0, 0, 1)), line((0, 0, 1), (0.5, 0, 1.6)), line((0, 0, 1), (-0.4, 0.2, 1.7))])


def test_parts_thinner_than_the_sampling_are_followed_along_their_points():
    points = _line_tree(np.random.default_rng(5))
    sk = extract_skeleton(points)
    assert sk.meta["thin_nodes"] > 0
    assert sk.junctions >= 1 and _parts(len(sk.nodes), sk.edges) == 1
    # every tip is reached: the skeleton comes within a few spacings of each end
    for tip in ((0, 0, 0), (0.5, 0, 1.6), (-0.4, 0.2, 1.7)):
        assert np.min(np.linalg.norm(sk.nodes - tip, axis=1)) < 0.06
    # and it stays on the points: every node within 3 spacings of one
    from slice_rig.core.neighbours import Grid

    d = Grid(points, 0.01).knn(sk.nodes, 1)[1][:, 0]
    assert np.percentile(d, 95) < 0.012
    assert sk.meta["coverage"] > 0.9


def test_the_short_end_twigs_of_a_cable_are_kept():
    """A cable of points (a neuron's, a lidar twig's: one point across) with four side
    twigs 6.5 spacings long: each twig's tip is reached. In bands as thick as a slab
    (1.5 spacings) a twig this short stays inside the band it leaves from for most of its
    length and is pruned as scatter: 16 of these 20 tips were reached, 19 now."""
    spacing, length = 0.004, 0.026
    reached = 0
    for seed in range(5):
        rng = np.random.default_rng(seed)

        def line(a, b):
            a, b = np.asarray(a, float), np.asarray(b, float)
            t = np.arange(0.0, 1.0, spacing / np.linalg.norm(b - a))
            return a + t[:, None] * (b - a) + rng.normal(scale=0.001, size=(len(t), 3))

        tips = [(length * np.cos(k * np.pi / 2), length * np.sin(k * np.pi / 2), z)
                for k, z in enumerate(np.linspace(0.2, 0.8, 4))]
        points = np.vstack([line((0, 0, 0), (0, 0, 1))] + [line((0, 0, tip[2]), tip) for tip in tips])
        sk = extract_skeleton(points)
        assert _parts(len(sk.nodes), sk.edges) == 1
        reached += sum(np.min(np.linalg.norm(sk.nodes - tip, axis=1)) < 2.5 * spacing for tip in tips)
    assert reached >= 18, f"{reached} of 20 twig tips reached"


def test_only_a_part_of_narrow_pieces_is_a_cable():
    """Nine in ten of a part's band pieces within CABLE spacings of their centre make it a
    cable; a leaf's strips (a tenth or more of its pieces wider) do not."""
    from slice_rig.core.thin import CABLE, _cables

    spacing = 0.01
    # part 0: 20 narrow pieces; part 1: 17 narrow and 3 strips; part 2: 10 narrow, 1 wide
    rad = np.r_[np.full(20, 1.0), np.full(17, 1.0), np.full(3, 8.0), np.full(10, 1.0), 8.0] * spacing
    part_of_piece = np.r_[np.zeros(20), np.ones(20), np.full(11, 2)].astype(np.int64)
    piece = np.repeat(np.arange(len(rad)), 3)  # three points a piece
    cable = _cables(rad, piece, part_of_piece[piece], spacing)
    assert list(cable[:3]) == [True, False, True]
    # the rule is the radius, not the count: the same part with its strips at CABLE is one
    rad[37:40] = CABLE * spacing
    assert _cables(rad, piece, part_of_piece[piece], spacing)[1]


def test_a_run_cut_off_from_its_root_joins_its_part_again():
    """Pieces 0-1-2 grew from the skeleton (0 is joined to node 0); the band links broke
    between 2 and 3, so 3-4 is a run of its own: it joins at its piece nearest to the
    skeleton grown so far (3 to 2), not left as a second tree. A part that never touched
    the skeleton (5-6, an island) stays apart."""
    from slice_rig.core.thin import _rejoin

    centre = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3.2, 0, 0], [4, 0, 0], [9, 9, 0], [10, 9, 0]], float)
    pairs = np.array([[0, 1], [1, 2], [3, 4], [5, 6]])
    attach = np.array([[0, 0]])
    part = np.array([0, 0, 0, 0, 0, 1, 1])
    nodes = np.array([[-1.0, 0, 0]])
    pairs, attach = _rejoin(centre, pairs, attach, np.ones(7, bool), part, np.array([0]), nodes, 0.1)
    assert [2, 3] in pairs.tolist() or [3, 2] in pairs.tolist()
    assert attach.tolist() == [[0, 0]]
    assert _parts(7, pairs) == 2  # the island 5-6 is its own


def test_a_strip_along_a_cable_is_cut_into_band_long_pieces():
    """Where the geodesic front reaches a cable from the side (a link from a denser part
    beside it), one band runs along the cable: a strip, whose centroid sits beside the
    cable's middle for its length. Cut into pieces one band long, each lies on the cable.
    A ring across a cable and a leaf's strip (no cable) stay whole."""
    from slice_rig.core.thin import CABLE_BAND, _pieces, _split_strips

    spacing = 0.01
    rng = np.random.default_rng(0)
    strip = np.c_[np.linspace(0.0, 10 * spacing, 40), rng.normal(scale=0.2 * spacing, size=(40, 2))]
    angle = np.linspace(0.0, 2 * np.pi, 20, endpoint=False)
    ring = np.c_[np.zeros(20), 2 * spacing * np.cos(angle), 2 * spacing * np.sin(angle)] + [0.5, 0, 0]
    leaf = strip + [0, 0.5, 0]
    at = np.vstack([strip, ring, leaf])
    piece = np.repeat([0, 1, 2], [40, 20, 40])
    in_cable = np.repeat([True, True, False], [40, 20, 40])
    new, count, centre, rad = _split_strips(at, piece, _pieces(at, piece, spacing)[1], in_cable, spacing)
    strip_pieces = np.unique(new[:40])
    assert len(strip_pieces) == 10
    for p in strip_pieces:  # each a band long, on the cable's line
        along = at[new == p, 0]
        assert np.ptp(along) <= CABLE_BAND * spacing
        assert np.linalg.norm(centre[p, 1:]) < 0.5 * spacing
    assert len(np.unique(new[40:60])) == 1 and len(np.unique(new[60:])) == 1
    assert count.sum() == len(at) and len(count) == 12


def test_a_run_that_stays_near_the_slice_skeleton_is_no_part():
    """Points out of the slice skeleton's reach that never get farther than 2.5 of its
    local radii from it are a patch of the body it runs through (a deep rump whose slices
    did not close: followed, a tangle of forks over the surface); the same run reaching
    farther out grows out of the body, and is followed."""
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 1.0, 0.004)
    twig = np.stack([rng.normal(scale=0.001, size=len(t)), rng.normal(scale=0.001, size=len(t)), t], axis=1)
    nodes, radius = np.array([[0.0, 0.0, -0.1]]), np.array([0.1])
    far = np.ones(len(twig), bool)
    out = np.linalg.norm(twig - nodes[0], axis=1) / radius[0]  # 1 to 11 radii
    grown = follow_thin(twig, 0.004, far, out, nodes, radius)
    assert len(grown.nodes) > 20 and len(grown.edges) == len(grown.nodes) - 1
    near = np.minimum(out, 2.5)
    assert len(follow_thin(twig, 0.004, far, near, nodes, radius).nodes) == 0


def test_a_flap_as_wide_as_it_is_long_is_no_part():
    """A part must be LONG times longer than half its widest band piece: a ring's radius,
    half the width of a strip across a sheet. A flap (an elephant's ear) as long as it is
    wide, grown from the skeleton along one edge, is no part: followed, its bands give a
    scribble of forks over it. The same sheet four times longer (a leaf) is followed, in
    one chain along its length."""
    spacing = 0.004
    rng = np.random.default_rng(0)
    nodes, radius = np.array([[0.0, 0.0, -0.02]]), np.array([0.02])

    def sheet(length):
        x, z = np.meshgrid(np.arange(-0.1, 0.1, spacing), np.arange(0.0, length, spacing))
        pts = np.c_[x.ravel(), np.zeros(x.size), z.ravel()] + rng.normal(scale=0.05 * spacing, size=(x.size, 3))
        far = pts[:, 2] > 2 * spacing  # the first rows are the slice skeleton's reach: the part grows from them
        depth = np.linalg.norm(pts - nodes[0], axis=1) / radius[0]
        return follow_thin(pts, spacing, far, depth, nodes, radius)

    assert len(sheet(0.2).nodes) == 0
    leaf = sheet(0.8)
    assert len(leaf.nodes) > 50 and len(leaf.attach) >= 1
    tips = np.bincount(leaf.edges.ravel(), minlength=len(leaf.nodes)) == 1
    assert np.ptp(leaf.nodes[tips, 2]) > 0.5, "one chain from the base to the leaf's end"


def test_geodesic_distance_follows_the_graph():
    # a path 0-1-2-3 and a shortcut 0-3 that is longer than the path
    u, v, w = np.array([0, 1, 2, 0]), np.array([1, 2, 3, 3]), np.array([1.0, 1.0, 1.0, 5.0])
    d = _geodesic(4, np.r_[u, v], np.r_[v, u], np.r_[w, w], np.array([0]))
    np.testing.assert_allclose(d, [0, 1, 2, 3])
    np.testing.assert_array_equal(component_labels(5, np.array([0, 3]), np.array([1, 4])), [0, 0, 2, 3, 3])


# ---------------------------------------------------------------------------- real models


# the models that used to crash or be refused (repeated vertices, an empty bridge, a NOFF
# header without normals, a tessellation too coarse to cut); benchmarks/realdata.py runs all
FORMERLY_BROKEN = ["RiggedFigure.glb", "RiggedSimple.glb", "tobacco_v8098.off", "misalign1_result_xyz_0.02.off",
                   "tree7.xyz", "neuron_754534424.obj"]


@needs_data
@pytest.mark.parametrize("name", FORMERLY_BROKEN)
def test_real_models_that_used_to_break(name):
    """Each gives a skeleton, or a refusal that says why; never a traceback."""
    scan = read_scan(DATA / name)
    try:
        sk = extract_skeleton(scan.points, scan.normals, faces=scan.faces)
    except SliceRigError as ex:
        assert str(ex)
        return
    assert len(sk.edges) and sk.meta["coverage"] >= 0.5
    # nearly every point has slices (the rest, off every followed part, bind to the nearest bone)
    assert len(sk.point_group) == len(scan.points) and np.mean(sk.slice_count > 0) > 0.75


@needs_data
@pytest.mark.parametrize("name, noisy", [
    ("Dinopet_gaussian_0.001000.off", True), ("Dinopet_random_0.030000.off", True), ("horse1_0.5.off", True),
    ("horse1.off", False), ("elephant.obj", False), ("RiggedFigure.glb", False), ("torus.obj", False),
    ("neuron_754534424.obj", False), ("neuron_1734350908.obj", False),
])
def test_real_meshes_are_told_noisy_or_coarse(name, noisy):
    """Vertex noise (the noise series; the Dinopet's nearly clean copy is as rough) is
    smoothed away; clean meshes and the neurons' coarse cables, whose faces turn as much
    as noisy ones', are left as they are."""
    from slice_rig.core.condition import condition

    scan = read_scan(DATA / name)
    assert condition(scan.points.astype(np.float64), scan.faces, np.random.default_rng(0)).smoothed is noisy


@needs_data
def test_a_noisy_real_mesh_gives_its_shape_not_a_scribble():
    """The Dinopet with uniform noise of 3 % of the diagonal on its vertices: its body, head,
    arms, legs and tail, not hundreds of forks wandering over the noise (472 junctions
    before its mesh was smoothed; the clean copy has 7-12)."""
    scan = read_scan(DATA / "Dinopet_random_0.030000.off")
    sk = extract_skeleton(scan.points, faces=scan.faces)
    assert sk.meta["mesh_smoothed"] is True
    assert sk.junctions <= 20 and 8 <= sk.ends <= 25
    # the chains reach into the head (top, z up) and the feet: the skeleton spans the body
    lo, hi = scan.points[:, 2].min(), scan.points[:, 2].max()
    assert sk.nodes[:, 2].min() < lo + 0.2 * (hi - lo) and sk.nodes[:, 2].max() > hi - 0.2 * (hi - lo)


@needs_data
def test_an_open_torso_whose_slices_do_not_close_is_no_tangle():
    """The camel is scanned from one side (one flank is missing): its rump's and humps'
    slices do not close; their points lie out of the slice skeleton's reach but within 2.5
    of its radii. Followed as a thin part they drew 21 forks over the rump (25 junctions);
    the camel has 2 to 4."""
    scan = read_scan(DATA / "camel3n.off")
    sk = extract_skeleton(scan.points, scan.normals)
    assert sk.junctions <= 4 and 5 <= sk.ends <= 7


# ------------------------------------------------------------------ chains named on real scans

_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # a y-up file's frame to z-up


@pytest.mark.parametrize("name, up, turn, facing, expect", [
    ("quadruped (sample)", "z", 0, (1, 0, 0), {"leg_fore.L", "leg_fore.R", "leg_hind.L", "leg_hind.R", "spine", "neck", "tail"}),
    ("wolf.obj", "z", 0, (0, -1, 0), {"leg_fore.L", "leg_fore.R", "leg_hind.L", "leg_hind.R", "spine", "neck", "tail"}),
    ("horse1.off", "y", 0, (0, -1, 0), {"leg_fore.L", "leg_fore.R", "leg_hind.L", "leg_hind.R", "spine", "neck", "tail"}),
    ("elephant.obj", "y", 0, (0, -1, 0), {"leg.L", "leg.R", "spine", "neck"}),
    ("RiggedFigure.glb", "y", 0, (0, -1, 0), {"leg.L", "leg.R", "arm.L", "arm.R", "neck"}),
    ("RiggedFigure.glb", "y", 180, (0, 1, 0), {"leg.L", "leg.R", "arm.L", "arm.R", "neck"}),
    ("RiggedFigure.glb", "y", 90, (1, 0, 0), {"leg.L", "leg.R", "arm.L", "arm.R", "neck"}),
])
def test_real_scans_chains_are_legs_arms_spine_head_and_tail_on_the_right_side(name, up, turn, facing, expect):
    """Extracted, then named: each leg (and arm) on the body's own side (its left is
    up x forward), fore legs nearer the head than hind legs. A standing figure's front
    is where its feet point: turned about the vertical (`turn` degrees) to face +y or +x,
    its left is still its left."""
    from slice_rig.core.bones import skeleton_to_bones
    from slice_rig.core.samples import quadruped_cloud

    if name.endswith(")"):
        points, faces = quadruped_cloud(20000).points, None
    else:
        if not DATA.is_dir():
            pytest.skip(f"{DATA} not found (third-party shapes, never in the repo)")
        scan = read_scan(DATA / name)
        a = np.radians(turn)
        about_z = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        points, faces = scan.points @ (_Y_UP.T if up == "y" else np.eye(3)) @ about_z.T, scan.faces
    sk = extract_skeleton(points, faces=faces)
    b = skeleton_to_bones(sk.nodes, sk.edges, sk.radius)
    tips = {}
    for i, n in enumerate(b.names):
        if b.deform[i]:
            tips["neck" if n == "head" else n.rsplit(".", 1)[0]] = b.tail[i]
    assert expect <= set(tips), f"{name}: chains {sorted(tips)}"
    left = np.cross((0.0, 0.0, 1.0), facing)
    for limb in {k.split(".")[0] for k in expect if k.endswith(".L")}:
        assert (tips[f"{limb}.L"] - tips[f"{limb}.R"]) @ left > 0, f"{name}: {limb}.L is on the body's right"
    if "leg_fore.L" in expect:
        assert (tips["leg_fore.L"] - tips["leg_hind.L"]) @ np.asarray(facing, float) > 0, f"{name}: fore legs behind"
    assert "head" in b.names

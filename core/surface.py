"""A skinnable surface for a point cloud: a closed triangle mesh over the points.

Exporters and engines skin triangles, not points: three.js, Unity, Unreal and Godot load a
glTF POINTS primitive as unskinned points, so a rigged point scan would only move inside
Blender. The surface is built on a voxel grid (numpy only):

1. occupancy: the voxels (side about one point spacing) that hold a point;
2. closing: grown by a voxel or a few so the scan's gaps close, the inside filled (every
   empty voxel not connected to the grid's border becomes solid), shrunk back as much; a
   hollow shell of points so becomes one solid, and the mesh has no inner wall;
3. contour (surface nets): a vertex in every cell whose eight voxels are not all alike, at
   the mean of the crossings on its edges, and two triangles across every face between a
   solid and an empty voxel, facing out; the mesh is closed by construction;
4. smoothing: Taubin passes over the mesh edges, so the voxel steps do not show while the
   volume stays (a plain average would shrink every thin part); then each vertex settles
   on its nearest points' plane, and the few points still more than a spacing away (at
   the bottom of a crease the closing bridged) pull their nearest vertex onto them.

Each surface vertex is then bound as its nearest scan point is (`nearest_points`): the
same slices, the same weights.
"""

from __future__ import annotations

import numpy as np

from .graph import component_labels
from .levels import sample_spacing
from .neighbours import Grid
from .sampling import voxel_count

CELL = 1.5  # voxel side in point spacings: a random sampling leaves few of them empty
MAX_CLOSE = 3  # voxels the occupancy grows (and then shrinks) by at most: gaps up to 2 x 3 voxels close
SEALED = 0.25
MAX_CELLS = 25_000  # occupied voxels at most: a denser scan gets wider voxels, not a heavier mesh
MAX_POINTS = 500_000  # the surface is built on a random subset of at most this many (they fill MAX_CELLS voxels many times over)
MAX_VOXELS = 24_000_000  # grid cells at most (a few bytes each); a larger one gets coarser voxels
ONTO = 8  # a vertex settles on the plane of this many nearest points ...
REACH = 1.5  # ... moving at most this many voxels
SMOOTH_PASSES = 3  # Taubin pass pairs
_TAUBIN = (0.5, -0.53)


def skin_surface(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed triangle mesh (vertices (V,3), triangles (T,3) facing out) around the
    points (N,3) of a scan."""
    p = np.asarray(points, np.float64)
    if len(p) > MAX_POINTS:  # a denser scan only makes the same surface slower
        p = p[np.sort(np.random.default_rng(0).choice(len(p), MAX_POINTS, replace=False))]
    spacing = sample_spacing(p, np.random.default_rng(0))
    lo, hi = p.min(axis=0), p.max(axis=0)
    # voxels CELL point spacings wide, wider where the surface would cross more than
    # MAX_CELLS of them (its vertex count grows with that count, some 3-fold)
    cell = CELL * spacing * max(1.0, np.sqrt(voxel_count(p, CELL * spacing) / MAX_CELLS))
    pad = MAX_CLOSE + 2
    while np.prod(np.floor((hi - lo) / cell) + 1 + 2 * pad) > MAX_VOXELS:
        cell *= 1.25
    solid, origin = _occupancy(p, lo, cell, pad)
    verts, tris = _surface_nets(_closed(solid))
    verts = origin + (_taubin(verts, tris, SMOOTH_PASSES) + 0.5) * cell
    verts = _onto_points(verts, tris, p, cell)
    return _through_far_points(verts, p, spacing, cell), tris


def nearest_points(vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The nearest point of every surface vertex (V,): a vertex is bound as that point is,
    through its slices (its weights; the two lie within a spacing or so of each other,
    while weights change over a radius)."""
    spacing = sample_spacing(points, np.random.default_rng(0))
    return Grid(points, 2.0 * spacing).knn(np.asarray(vertices, np.float64), 1)[0][:, 0]


def boundary_edges(tris: np.ndarray) -> int:
    """Edges used by one triangle only (0 for a closed mesh)."""
    a, b = tris.ravel().astype(np.int64), tris[:, [1, 2, 0]].ravel().astype(np.int64)
    n = int(tris.max()) + 1 if len(tris) else 0
    _, counts = np.unique(np.minimum(a, b) * n + np.maximum(a, b), return_counts=True)
    return int(np.sum(counts == 1))


def surface_distance(points: np.ndarray, vertices: np.ndarray, tris: np.ndarray, per_triangle: int = 24) -> np.ndarray:
    """Distance of every point to the mesh, from above: to the nearest of `per_triangle`
    random samples on each triangle and of the vertices (a few percent of a triangle's
    size too far at most). For checks and benchmarks of a surface."""
    rng = np.random.default_rng(0)
    a, b, c = vertices[tris[:, 0]], vertices[tris[:, 1]], vertices[tris[:, 2]]
    r = rng.random((len(tris), per_triangle, 2))
    flip = r.sum(axis=2) > 1
    r[flip] = 1 - r[flip]
    s = (a[:, None] + r[..., :1] * (b - a)[:, None] + r[..., 1:] * (c - a)[:, None]).reshape(-1, 3)
    cell = float(np.median(np.linalg.norm(b - a, axis=1)))
    return Grid(np.vstack([s, vertices]), cell).knn(points, 1)[1][:, 0]


def _occupancy(p: np.ndarray, lo: np.ndarray, cell: float, pad: int) -> tuple[np.ndarray, np.ndarray]:
    ijk = np.floor((p - lo) / cell).astype(np.int64) + pad
    dims = ijk.max(axis=0) + 1 + pad
    grid = np.zeros(dims, bool)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    return grid, lo - pad * cell


def _grown(grid: np.ndarray, steps: int) -> np.ndarray:
    """`grid` grown by `steps` voxels along every axis and diagonal (a cube of side
    2 * steps + 1 around each voxel; the border cells stay clear for steps < pad)."""
    g = grid.copy()
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        for _ in range(steps):
            lo[axis], hi[axis] = slice(1, None), slice(None, -1)
            n = g.copy()
            n[tuple(lo)] |= g[tuple(hi)]
            n[tuple(hi)] |= g[tuple(lo)]
            g = n
    return g


def _closed(occupied: np.ndarray) -> np.ndarray:
    """Grown by a few voxels, filled, shrunk back (the outside grown back). The growth is
    the least, up to MAX_CLOSE, after which the inside no longer leaks out: filled, it
    holds at least SEALED times the grown shell's voxels (a hollow scan's torso many
    times; a shell with holes, where the outside runs in, almost none). A shape too thin
    to have an inside takes MAX_CLOSE."""
    for steps in range(1, MAX_CLOSE + 1):
        grown = _grown(occupied, steps)
        outside = _outside(~grown)
        if np.count_nonzero(~outside) >= (1 + SEALED) * np.count_nonzero(grown):
            break
    return ~_grown(outside, steps)


def _outside(empty: np.ndarray) -> np.ndarray:
    """The empty voxels connected (across faces) to the grid's first voxel, which is on the
    empty border. Runs of empty voxels along the last axis are labelled and joined where
    they touch in the neighbouring columns: far fewer items than voxels."""
    flat = empty.ravel()
    nz = empty.shape[2]
    start = flat.copy()
    start[1:] &= ~flat[:-1]
    start[::nz] = flat[::nz]  # a column's first voxel starts a run
    run = np.cumsum(start) - 1  # run number of each voxel (valid where empty)
    u, v = [], []
    for axis in (0, 1):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        both = empty[tuple(a)] & empty[tuple(b)]
        # one link per stretch where both columns are empty: where it begins
        first = both.copy()
        first[:, :, 1:] &= ~both[:, :, :-1]
        at = np.flatnonzero(first)
        coords = np.unravel_index(at, both.shape)
        ia = np.ravel_multi_index(coords, empty.shape)
        shifted = list(coords)
        shifted[axis] = shifted[axis] + 1
        ib = np.ravel_multi_index(tuple(shifted), empty.shape)
        u.append(run[ia])
        v.append(run[ib])
    n_runs = int(run[-1]) + 1 if len(run) else 0
    label = component_labels(n_runs, np.concatenate(u), np.concatenate(v))
    outside_label = label[run[0]]
    return (flat & (label[run] == outside_label)).reshape(empty.shape)


# the eight corners of a cell, and its twelve edges as pairs of corner numbers
_CORNERS = np.array([(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)])
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                   if np.abs(_CORNERS[a] - _CORNERS[b]).sum() == 1])


def _surface_nets(solid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (in voxel-centre units) and outward triangles of the solid's boundary."""
    nx, ny, nz = solid.shape
    cells = (nx - 1, ny - 1, nz - 1)
    count = np.zeros(cells, np.uint8)
    for c in _CORNERS:
        count += solid[c[0] : c[0] + cells[0], c[1] : c[1] + cells[1], c[2] : c[2] + cells[2]]
    active = np.flatnonzero((count > 0) & (count < 8))
    vid = np.full(int(np.prod(cells)), -1, np.int64)
    vid[active] = np.arange(len(active))
    ci = np.stack(np.unravel_index(active, cells), axis=1)
    corner = np.stack([solid[ci[:, 0] + c[0], ci[:, 1] + c[1], ci[:, 2] + c[2]] for c in _CORNERS], axis=1)
    total = np.zeros((len(active), 3))
    crossings = np.zeros(len(active))
    for a, b in _EDGES:
        cross = corner[:, a] != corner[:, b]
        total += cross[:, None] * (0.5 * (_CORNERS[a] + _CORNERS[b]))[None, :]
        crossings += cross
    verts = ci + total / np.maximum(crossings, 1)[:, None]
    quads = []
    for axis in range(3):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        inner, outer = solid[tuple(lo)], solid[tuple(hi)]
        change = inner != outer
        at = np.stack(np.nonzero(change), axis=1)
        facing_out = inner[change]  # solid on the low side: the face looks along +axis
        ring = []
        for db, dc in ((-1, -1), (0, -1), (0, 0), (-1, 0)):  # counter-clockwise about +axis
            cell = at.copy()
            cell[:, b] += db
            cell[:, c] += dc
            ring.append(vid[np.ravel_multi_index(cell.T, cells)])
        ring = np.stack(ring, axis=1)
        ring[~facing_out] = ring[~facing_out][:, ::-1]
        quads.append(ring)
    q = np.concatenate(quads)
    tris = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return verts, tris


def _onto_points(verts: np.ndarray, tris: np.ndarray, points: np.ndarray, cell: float) -> np.ndarray:
    """Each vertex moved along its normal onto the plane of its ONTO nearest points (at
    most REACH voxels): the voxel surface lies up to a voxel outside the scan, and where
    the closing bridged a gap it stays a bridge."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    face = np.cross(b - a, c - a)  # area-weighted
    normal = np.zeros_like(verts)
    for k in range(3):
        np.add.at(normal, tris[:, k], face)
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    idx, _ = Grid(points, 2.0 * cell).knn(verts, min(ONTO, len(points)))
    step = np.einsum("ij,ij->i", points[idx].mean(axis=1) - verts, normal)
    return verts + np.clip(step, -REACH * cell, REACH * cell)[:, None] * normal


def _through_far_points(verts: np.ndarray, points: np.ndarray, spacing: float, cell: float) -> np.ndarray:
    """Where the closing bridged a crease (a leg against the body), the points at its
    bottom stay under the surface: the nearest vertex of every point farther than one
    spacing from all of them is moved onto it (onto their mean, if several)."""
    near, dist = Grid(verts, cell).knn(points, 1)
    far = dist[:, 0] > spacing
    if not far.any():
        return verts
    v = near[far, 0]
    total = np.zeros_like(verts)
    np.add.at(total, v, points[far])
    count = np.bincount(v, minlength=len(verts))
    out = verts.copy()
    moved = count > 0
    out[moved] = total[moved] / count[moved, None]
    return out


def _taubin(verts: np.ndarray, tris: np.ndarray, passes: int) -> np.ndarray:
    """Taubin smoothing (a shrinking and an inflating Laplacian step per pass)."""
    # every edge of a closed, consistently facing mesh runs once each way: from a vertex,
    # the edges that leave it reach each of its neighbours once
    u, v = tris.ravel(), tris[:, [1, 2, 0]].ravel()
    degree = np.bincount(u, minlength=len(verts)).astype(np.float64)
    p = verts.copy()
    for _ in range(passes):
        for factor in _TAUBIN:
            mean = np.stack([np.bincount(u, weights=p[v, k], minlength=len(p)) for k in range(3)], axis=1)
            p += factor * (mean / np.maximum(degree, 1)[:, None] - p)
    return p

"""Scan noise: measured, and averaged out before any plane is cut.

A clean surface is flat at the scale of its sampling: the 8 nearest points of a point
lie in a plane to within a few hundredths of the point spacing. Scanner noise spreads
them into a shell. Measured on a 20k-point subset (median RMS distance from the plane,
in spacings): the benchmark's 1%-of-the-diagonal noise 0.58, clean shapes 0.02 to 0.07,
real meshes 0.07 to 0.26, the noisy horse of the contraction paper 0.56. On such a shell
every local normal is a guess and the gap between two legs fills with strays, so a noisy
cloud's positions are replaced by the mean of their 24 nearest before the pyramid is
built (a tube shrinks by some R^2 / 4r there, which moves no centre). The points' indices
stay as they are: only the positions the planes are evaluated on change.

A mesh's noise is removed on the mesh itself, before its triangles are sampled
(core/condition.py): vertices pushed off the surface at random make adjacent faces turn
against each other by 40-45 degrees (median) where a clean mesh's turn by 2-8, and they
bend in and out alike (half the vertices bulge outward, where a closed clean surface or
a coarse tube bulges out at 72-100 % of its vertices). A neuron's coarse cables turn by
37-39 degrees too, but bulge out at 81-86 %: coarse, not noisy, and smoothing would
thin them. Which way is out is not needed (an open scan has no inside): only whether
most vertices bulge the same way. A noisy mesh gets MESH_PASSES of Taubin's smoothing
over its own edges (a step halfway to the neighbours' mean, then one back a little
further, which keeps the volume): the mesh's connectivity never links two parts across a
gap, as the averaging of nearest points would once it spans the noise (on the noisy
Dinopet some ten spacings).
"""

from __future__ import annotations

import numpy as np

from .neighbours import Grid

NOISY = 0.4  # median thickness of 8 nearest points, in spacings, above which a cloud is noisy
# An averaging pass leaves a fifth of the noise: the benchmark's 1% noise then measures
# 0.15-0.26, heavy noise (3-4% of the diagonal) 0.33-0.40; over CLEAN another pass follows
CLEAN = 0.3
PASSES = 3
_AVERAGED = 24  # a noisy position becomes the mean of this many nearest (noise / 5)
_PROBES = 2000  # points the thickness is measured on
_SCALE_POINTS = 20_000  # both are judged on a random subset this large: the same patch at any size
NOISY_TURN = 20.0  # median angle between adjacent faces, degrees, above which a mesh is rough ...
BULGE = 2.0 / 3.0  # ... and noisy when fewer of its vertices than this bulge the same way
# Taubin passes on a noisy mesh: on the noise series (Dinopet at 3 and 4.4 % of the
# diagonal, the noisy horse; medians of three draws) 40 passes keep 0.68-0.99 of the clean
# copy's skeleton, 80 no more (0.69-0.99)
MESH_PASSES = 40
_TAUBIN = (0.5, -0.53)  # the two steps of a pass (Taubin 1995: lambda, mu)


def subset(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The random subset of at most _SCALE_POINTS points noise is judged and averaged on.
    Noise is a length: on a denser cloud the 8 or 24 nearest span a smaller patch, and at
    a million points 24 neighbours lie within the noise itself and average nothing out."""
    if len(points) <= _SCALE_POINTS:
        return points
    return points[rng.choice(len(points), size=_SCALE_POINTS, replace=False)]


def thickness(points: np.ndarray, spacing: float, rng: np.random.Generator) -> float:
    """Median RMS distance of a point's 8 nearest from their best-fit plane, in spacings
    (the sampling of `points`)."""
    probe = points[rng.choice(len(points), size=min(len(points), _PROBES), replace=False)]
    idx, _ = Grid(points, 3.0 * spacing).knn(probe, min(8, len(points)))
    nb = points[idx]
    rel = nb - nb.mean(axis=1, keepdims=True)
    smallest = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", rel, rel) / idx.shape[1])[:, 0]
    return float(np.median(np.sqrt(np.maximum(smallest, 0.0)))) / spacing


def averaged(points: np.ndarray, spacing: float, reps: np.ndarray) -> np.ndarray:
    """Each of `reps` moved to the mean of its _AVERAGED nearest `points` (of sampling
    `spacing`)."""
    # cells wider than the 24th neighbour's distance (some 5 spacings on a noisy shell)
    # answer almost every query in one scan
    grid = Grid(points, 6.0 * spacing)
    out = np.empty_like(reps)
    for lo in range(0, len(reps), 50_000):
        idx, _ = grid.knn(reps[lo : lo + 50_000], min(_AVERAGED, len(points)))
        out[lo : lo + len(idx)] = points[idx].mean(axis=1)
    return out


def _edge_keys(faces: np.ndarray, n: int) -> np.ndarray:
    """(3F,) a key per side of every triangle (sides 0-1, then 1-2, then 2-0), the same for
    the two triangles that share it: low vertex * n + high vertex."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return e[:, 0] * n + e[:, 1]


def _mesh_edges(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Each undirected edge of the triangles once, both ways (u, v)."""
    e = np.unique(_edge_keys(faces, n))
    a, b = e // n, e % n
    return np.concatenate([a, b]), np.concatenate([b, a])


def _neighbour_mean(points: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Each point's mean over its edges (u, v); a point on no edge stays where it is."""
    count = np.bincount(u, minlength=len(points))[:, None]
    total = np.stack([np.bincount(u, weights=points[v, a], minlength=len(points)) for a in range(3)], axis=1)
    return np.where(count > 0, total / np.maximum(count, 1), points)


def mesh_noisy(points: np.ndarray, faces: np.ndarray) -> bool:
    """Whether a mesh (its distinct vertices and non-degenerate triangles) is noisy: its
    adjacent faces turn by over NOISY_TURN degrees (median) and its vertices bulge both
    ways alike, fewer than BULGE of them the same way (see the module's note)."""
    if len(faces) < 2:
        return False
    normal = np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
    unit = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    # faces sharing an edge: sorted edge keys side by side
    n = len(points)
    key = _edge_keys(faces, n)
    order = np.argsort(key, kind="stable")
    pair = np.flatnonzero(key[order[1:]] == key[order[:-1]])
    if not len(pair):
        return False
    face = np.tile(np.arange(len(faces)), 3)
    cos = np.einsum("ij,ij->i", unit[face[order[pair]]], unit[face[order[pair + 1]]])
    if np.degrees(np.arccos(np.clip(np.median(np.abs(cos)), 0.0, 1.0))) <= NOISY_TURN:
        return False
    # a vertex bulges one way when its neighbours' mean lies behind it along its normal
    # (the winding's); which way is out does not matter, only that most agree (an open
    # scan encloses no volume that would tell)
    vertex_normal = np.zeros_like(points)
    for k in range(3):
        np.add.at(vertex_normal, faces[:, k], normal)
    u, v = _mesh_edges(faces, n)
    used = np.bincount(u, minlength=n) > 0
    bend = np.einsum("ij,ij->i", _neighbour_mean(points, u, v) - points, vertex_normal)
    share = float(np.mean(bend[used] < 0))
    return max(share, 1.0 - share) < BULGE


def smoothed_mesh(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The vertices after MESH_PASSES of Taubin's smoothing over the triangles' edges."""
    u, v = _mesh_edges(faces, len(points))
    p = points.copy()
    for _ in range(MESH_PASSES):
        for step in _TAUBIN:
            p += step * (_neighbour_mean(p, u, v) - p)
    return p

"""Input conditioning, one stage before cutting: the cloud the planes are cut on.

A scan arrives as it was made: meshes whose vertices repeat (triangle soups, unmerged UV
seams, glTF's split vertices), coarse tessellations whose vertices are one or two radii
apart along a thin part, stray points far from any surface, and coordinates in any unit
at any distance from the origin. Here, and only here, that becomes a cloud the later
stages can rely on:

- coordinates relative to the scan: centred on its bounding box and divided by its
  diagonal, so that scale (1e-5 to 1e6) and offset (to 1e9) never matter and float32
  work downstream keeps its precision; results go back through `to_world`;
- exact and near-exact duplicates (closer than MERGE of the diagonal) merged;
- a noisy mesh smoothed over its own edges first (core/denoise.py);
- a mesh's triangles sampled uniformly by area, SAMPLES_PER_EDGE points along a typical
  edge, so every cross-section holds a ring of points whatever the tessellation;
- isolated points dropped: a point with fewer than OUTLIER_K others within some OUTLIER
  point spacings belongs to no surface (a corner of a mesh's triangles always does);
  first of all those that lie apart from the rest by more than the scan is wide (a stray
  return kilometres off), which would otherwise set the bounding box the scan is
  measured by.

Every input point keeps a place (`of_input`): its merged copy, or for a dropped outlier
the nearest kept point, so binding still weights every original vertex.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .denoise import mesh_noisy, smoothed_mesh
from .errors import SliceRigError
from .levels import sample_spacing
from .neighbours import Grid
from .sampling import voxel_grid

MERGE = 1e-6  # points closer than this share of the diagonal are one point
SAMPLES_PER_EDGE = 3.0  # surface samples per typical (median) mesh edge length
MESH_SAMPLES = (20_000, 300_000)  # least and most surface samples of a mesh
OUTLIER_K = 4  # a point with fewer others than this ...
OUTLIER = 10.0  # ... in the 3 x 3 x 3 cells of this many spacings around it is isolated
FAR_SHARE = 0.01  # a group of under this share of the points, set apart by more than the scan is wide, is stray


@dataclass(frozen=True, eq=False)
class Conditioned:
    points: np.ndarray  # (M,3) relative coordinates: the merged input points, then the surface samples
    of_input: np.ndarray  # (N,) the conditioned point each input point is
    offset: np.ndarray  # (3,) world = relative * scale + offset
    scale: float
    merged: int  # input points that were duplicates of another
    outliers: int  # input points dropped as isolated
    samples: int  # surface samples added from the faces
    smoothed: bool  # a noisy mesh, smoothed over its edges before sampling (core/denoise.py)

    def to_world(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p) * self.scale + self.offset


def condition(points: np.ndarray, faces: np.ndarray | None, rng: np.random.Generator) -> Conditioned:
    """The conditioned cloud of checked, finite points (N,3) and optional triangles (F,3)."""
    far = _far_apart(points)
    if far.any():
        # conditioned without them (and without the triangles they span); each stands as
        # the input point nearest it
        keep = np.flatnonzero(~far)
        new_id = np.full(len(points), -1, np.int64)
        new_id[keep] = np.arange(len(keep))
        if faces is not None and len(faces):
            tri = new_id[np.asarray(faces, np.int64)]
            faces = tri[np.all(tri >= 0, axis=1)]
        inner = condition(points[keep], faces, rng)
        of_input = np.empty(len(points), np.int64)
        of_input[keep] = inner.of_input
        of_input[far] = inner.of_input[_nearest(points[keep], points[far])]
        return Conditioned(inner.points, of_input, inner.offset, inner.scale, inner.merged,
                           inner.outliers + int(far.sum()), inner.samples, inner.smoothed)
    lo, hi = points.min(axis=0), points.max(axis=0)
    offset = 0.5 * (lo + hi)
    extent = hi - lo
    with np.errstate(over="ignore", under="ignore"):  # handled just below
        scale = float(np.linalg.norm(extent))
    widest = float(extent.max())
    if (scale == 0.0 or not np.isfinite(scale)) and widest > 0.0:
        # the extents squared under- or overflow (a scan in units of 1e-300 or 1e300)
        scale = widest * float(np.linalg.norm(extent / widest))
    if scale <= 0.0:
        raise SliceRigError("All points are at one place: there is no shape to cut. "
                            "Check that the object's vertices are not all merged into one.")
    rel = (points - offset) / scale
    if not np.isfinite(scale) or not np.all(np.isfinite(rel)):
        raise SliceRigError("The coordinates are too large to compute with (near the largest number a "
                            "computer holds, 1.8e308); scale the scan down and try again.")
    # duplicates: one point per cell of MERGE, then again on a grid shifted by half a cell
    # (two copies either side of a cell wall share the shifted cell)
    first, of_input = _merge(rel, 0.0)
    again, of_first = _merge(rel[first], 0.5)
    first, of_input = first[again], of_first[of_input]
    unique, surface, smoothed = rel[first], rel, False
    if faces is not None and len(faces):
        faces = np.asarray(faces, np.int64)
        # a noisy mesh is smoothed over its own edges, between its distinct vertices (a
        # seam's copies move as one)
        tri = of_input[faces]
        tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 2] != tri[:, 0])]
        if mesh_noisy(unique, tri):
            unique, smoothed = smoothed_mesh(unique, tri), True
            surface = unique[of_input]
    # the typical gap only sizes search grids: its own generator leaves `rng` as it was
    gap = sample_spacing(unique, np.random.default_rng(0))
    kept, outliers = _isolated(unique, gap)
    if faces is not None and len(faces):
        # a corner of a triangle lies on the surface however coarse the mesh (a box of
        # eight vertices): only loose vertices can be strays
        kept |= np.bincount(tri.ravel(), minlength=len(unique)) > 0
        outliers = int(np.sum(~kept))
    if not kept.any():  # all alone alike: none is a stray among the others
        kept[:], outliers = True, 0
    if outliers:
        # an outlier input point stands as its nearest kept point
        new_id = np.cumsum(kept) - 1
        nearest = Grid(unique[kept], 4.0 * gap).knn(unique[~kept], 1)[0][:, 0]
        new_id[~kept] = nearest
        of_input = new_id[of_input]
        unique = unique[kept]
    samples = np.zeros((0, 3))
    if faces is not None and len(faces):
        samples = _surface_samples(surface, faces, rng)
    cloud = np.vstack([unique, samples]) if len(samples) else unique
    return Conditioned(cloud, of_input, offset, scale, len(points) - len(first), outliers, len(samples), smoothed)


def _far_apart(points: np.ndarray) -> np.ndarray:
    """Which points lie apart from the rest, along some axis, by more than the bulk of the
    scan is wide (its 5th to 95th percentile), in groups of under FAR_SHARE of the points
    (and never more than OUTLIER_K on a small scan): stray returns a scanner put far off.
    The scan is sized by its bounding box, so they would leave the scan itself a speck in
    every later grid."""
    far = np.zeros(len(points), bool)
    lo, hi = np.percentile(points, [5.0, 95.0], axis=0)
    size = float((hi - lo).max())
    if size <= 0.0 or (np.all(points.min(axis=0) >= lo - size) and np.all(points.max(axis=0) <= hi + size)):
        return far  # a gap wider than `size` needs a point that far outside the bulk
    few = max(OUTLIER_K, int(FAR_SHARE * len(points)))
    for axis in range(3):
        idx = np.flatnonzero(~far)
        x = points[idx, axis]
        order = np.argsort(x, kind="stable")
        group = np.concatenate([[0], np.cumsum(np.diff(x[order]) > size)])
        alone = np.bincount(group)[group] <= few
        if alone.all():  # nothing but specks: no bulk to be apart from
            return np.zeros(len(points), bool)
        far[idx[order[alone]]] = True
    return far


def _nearest(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Index of the point nearest each query, by brute force in bounded chunks (queries
    far from the points, where a grid over the points would search empty cells)."""
    out = np.empty(len(queries), np.int64)
    step = max(1, 20_000_000 // max(len(points), 1))
    for lo in range(0, len(queries), step):
        q = queries[lo : lo + step]
        d2 = ((q[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
        out[lo : lo + len(q)] = d2.argmin(axis=1)
    return out


def _merge(rel: np.ndarray, shift: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per cell of MERGE (grid shifted by `shift` cells): the index of each
    cell's first point and the cell of every point. rel + 1 lies in [0.5, 1.5], so each
    cell index fits 21 bits and the key 63 (sorted keys, no per-point loop)."""
    key = np.zeros(len(rel), np.int64)
    for axis in range(3):  # column by column: no (N,3) temporaries at five million points
        key *= 2**21
        key += np.floor((rel[:, axis] + 1.0) / MERGE + shift).astype(np.int64)
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return first, inverse.ravel()


def _isolated(points: np.ndarray, gap: float) -> tuple[np.ndarray, int]:
    """Which points to keep and how many were isolated: fewer than OUTLIER_K others in the
    block of 3 x 3 x 3 cells of OUTLIER spacings (`gap`) around their own. Counted per
    cell over sorted cell keys, so a million points cost a few vectorised passes."""
    key, dims = voxel_grid(points, OUTLIER * gap, pad=1)  # a margin for the neighbouring cells
    cells, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    cell_ijk = np.stack([cells // (dims[1] * dims[2]), cells // dims[2] % dims[1], cells % dims[2]], axis=1)
    around = np.zeros(len(cells), np.int64)
    for off in np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), axis=-1).reshape(-1, 3):
        other = cell_ijk + off
        k = (other[:, 0] * dims[1] + other[:, 1]) * dims[2] + other[:, 2]
        at = np.minimum(np.searchsorted(cells, k), len(cells) - 1)
        around += np.where(cells[at] == k, counts[at], 0)
    keep = (around[inverse.ravel()] - 1) >= OUTLIER_K
    return keep, int(np.sum(~keep))


def _surface_samples(rel: np.ndarray, faces: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Points spread uniformly by area over the triangles, SAMPLES_PER_EDGE per typical
    edge length (between MESH_SAMPLES)."""
    a, b, c = rel[faces[:, 0]], rel[faces[:, 1]], rel[faces[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = float(area.sum())
    edges = np.linalg.norm(np.concatenate([b - a, c - b, a - c]), axis=1)
    edge = float(np.median(edges[edges > 0])) if np.any(edges > 0) else 0.0
    if total <= 0.0 or edge <= 0.0:
        return np.zeros((0, 3))
    h = edge / SAMPLES_PER_EDGE
    count = int(np.clip(total / (h * h), *MESH_SAMPLES))
    tri = rng.choice(len(faces), size=count, p=area / total)
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    return a[tri] + u[:, None] * (b[tri] - a[tri]) + v[:, None] * (c[tri] - a[tri])

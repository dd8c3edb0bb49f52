"""The extractor: points (and optional normals) -> a curve-skeleton with correspondences."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import Cancelled, SliceRigError
from .graph import build_tree
from .levels import build_levels
from .neighbours import Grid, csr_rows, run_positions
from .params import SkeletonParams
from .slices import find_slices

MIN_POINTS = 200

Progress = Callable[[float, str], None]


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A curve-skeleton tree and the slices that made it.

    Slice members and the slices of every point are CSR arrays (ptr, idx) over the input
    points, so memory stays linear in the number of points."""

    nodes: np.ndarray  # (M,3) world-space skeleton points
    edges: np.ndarray  # (E,2) tree edges, one tree per connected part
    radius: np.ndarray  # (M,) local radius
    axis: np.ndarray  # (M,3) unit local axis direction
    slice_centre: np.ndarray  # (S,3)
    slice_normal: np.ndarray  # (S,3) plane normal
    slice_radius: np.ndarray  # (S,) mean distance from the centre to its points
    slice_node: np.ndarray  # (S,) skeleton node the slice belongs to
    slice_ptr: np.ndarray  # (S+1,) members of slice s: slice_idx[slice_ptr[s]:slice_ptr[s+1]]
    slice_idx: np.ndarray  # input point indices
    point_ptr: np.ndarray  # (N+1,) slices of point i: point_idx[point_ptr[i]:point_ptr[i+1]]
    point_idx: np.ndarray  # slice indices
    seconds: float
    noisy: bool  # the scan measured noisy: its positions were averaged before cutting (core/denoise.py)

    @property
    def junctions(self) -> int:
        return int(np.sum(self.degree >= 3))

    @property
    def ends(self) -> int:
        return int(np.sum(self.degree == 1))

    @property
    def degree(self) -> np.ndarray:
        return np.bincount(self.edges.ravel(), minlength=len(self.nodes))


def validate_points(points: np.ndarray, normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Checked float64 copies, or SliceRigError saying what is wrong and what to do."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise SliceRigError(f"Points must be an (N, 3) array of x, y, z; got shape {p.shape}.")
    if len(p) == 0:
        raise SliceRigError("The object has no points. Select a mesh or point cloud with vertices.")
    bad = ~np.all(np.isfinite(p), axis=1)
    if bad.any():
        raise SliceRigError(f"{int(bad.sum())} of {len(p)} points have NaN or infinite coordinates. "
                            "Remove them (e.g. Mesh > Clean Up) and try again.")
    if len(p) < MIN_POINTS:
        raise SliceRigError(f"Only {len(p)} points: the cutting planes need at least {MIN_POINTS}. "
                            "Use a denser scan or subdivide the mesh.")
    centred = p - p.mean(axis=0)
    sv = np.linalg.svd(centred[:: max(1, len(p) // 20000)], compute_uv=False)
    if sv[0] <= 0 or sv[1] < 1e-6 * sv[0]:
        raise SliceRigError("All points lie on one line: there is no cross-section to cut. "
                            "Slice Rig needs a scan of a solid, tube-like shape.")
    if sv[2] < 1e-6 * sv[0]:
        raise SliceRigError("All points lie on one plane: a flat sheet has no cross-section to cut. "
                            "Slice Rig needs a scan of a solid, tube-like shape.")
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != p.shape:
            raise SliceRigError(f"Normals must match the points: {n.shape} vs {p.shape}.")
        length = np.linalg.norm(n, axis=1)
        if not np.all(np.isfinite(length)) or np.any(length < 1e-12):
            n = None  # unusable normals are estimated again, never trusted half-way
        else:
            n = n / length[:, None]
    return p, n


def extract_skeleton(points: np.ndarray, normals: np.ndarray | None = None,
                     params: SkeletonParams = SkeletonParams(), progress: Progress | None = None,
                     cancel: Callable[[], bool] | None = None, seed: int = 0) -> Skeleton:
    """Curve-skeleton of a tube-like cloud by optimal cutting planes.

    `progress(fraction, message)` is called as the work advances; `cancel()` is polled
    between batches (well under a second apart) and, when it returns True, the work
    stops with `Cancelled`. Normals are optional (unoriented is fine): the planes are
    evaluated on a subsample whose normals are estimated by PCA either way, which is what
    keeps noisy scans from steering the sweeps.
    """
    start = time.perf_counter()
    params.check()
    p, _ = validate_points(points, normals)
    report = progress or (lambda f, m: None)

    def check() -> None:
        if cancel is not None and cancel():
            raise Cancelled()

    rng = np.random.default_rng(seed)
    report(0.0, "indexing points")
    levels, voxel, noisy = build_levels(p, params.max_points, params.neighbours, rng)
    check()
    slices = find_slices(levels, params, report, check)
    spacing = np.array([lv.spacing for lv in levels])

    report(0.8, "building the skeleton tree")
    check()
    tree = build_tree(slices.centre, slices.normal, slices.radius, slices.level, spacing, slices.member_ptr,
                      slices.member_idx, levels[0].points, params.prune, params.merge, params.smooth)

    # every slice belongs to the nearest node of the final tree
    cell = max(float(np.median(tree.radius)), levels[0].spacing)
    slice_node = Grid(tree.nodes, cell).knn(slices.centre, 1)[0][:, 0]

    report(0.9, "mapping slices to points")
    point_ptr, point_idx, slice_ptr, slice_idx = _expand_members(slices.member_ptr, slices.member_idx, voxel, len(levels[0].points))
    axis = _node_axes(tree.nodes, tree.edges)
    report(1.0, "done")
    return Skeleton(tree.nodes, tree.edges, tree.radius, axis, slices.centre, slices.normal,
                    slices.radius, slice_node, slice_ptr, slice_idx, point_ptr, point_idx,
                    time.perf_counter() - start, noisy)


def _expand_members(ptr: np.ndarray, idx: np.ndarray, voxel: np.ndarray, n_vox: int):
    """Slice membership over level-0 voxels -> over every input point (both directions).

    At a million points there are some 45 million memberships: the index arrays are
    int32 whenever they fit, and both directions are gathered from the small voxel-level
    tables (one int64 temporary of the output's size each), never argsorted at full size."""
    n_slices = len(ptr) - 1
    rows = csr_rows(ptr)
    # voxel -> slices (CSR), and voxel -> its input points (CSR)
    order = np.argsort(idx, kind="stable")
    v_ptr = np.concatenate([[0], np.cumsum(np.bincount(idx, minlength=n_vox))])
    v_slices = rows[order]
    vox_count = np.bincount(voxel, minlength=n_vox)
    vp_ptr = np.concatenate([[0], np.cumsum(vox_count)])
    vp_points = np.argsort(voxel, kind="stable")
    # point -> slices: each point takes its voxel's list
    counts = np.diff(v_ptr)[voxel]
    point_ptr = np.concatenate([[0], np.cumsum(counts)])
    total = int(point_ptr[-1])
    wide = np.int64 if max(total, len(voxel), n_slices) >= 2**31 - 1 else np.int32
    point_idx = v_slices.astype(wide)[run_positions(v_ptr[voxel], counts)]
    # slice -> points: each slice takes the points of its voxels, voxel by voxel
    per_member = vox_count[idx]
    slice_ptr = np.concatenate([[0], np.cumsum(np.bincount(rows, weights=per_member, minlength=n_slices).astype(np.int64))])
    slice_idx = vp_points.astype(wide)[run_positions(vp_ptr[idx], per_member)]
    return point_ptr, point_idx, slice_ptr, slice_idx


def _node_axes(nodes: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Unit tangent per node: the mean direction of its edges, signs aligned."""
    axis = np.zeros_like(nodes)
    if len(edges):
        d = nodes[edges[:, 1]] - nodes[edges[:, 0]]
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        np.add.at(axis, edges[:, 0], d)
        np.add.at(axis, edges[:, 1], d)
    length = np.linalg.norm(axis, axis=1)
    axis[length < 1e-9] = (0.0, 0.0, 1.0)
    return axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)

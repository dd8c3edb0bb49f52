"""The extractor: points (and optional normals) -> a curve-skeleton with correspondences."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .condition import condition
from .errors import Cancelled, SliceRigError
from .graph import Tree, build_tree, minimum_spanning_forest, node_axes
from .levels import build_levels, sample_spacing
from .neighbours import Grid, csr_rows, run_positions
from .params import SkeletonParams
from .slices import Slices, find_slices
from .thin import ThinParts, follow_thin, uncovered

MIN_POINTS = 200
MIN_COVERAGE = 0.5  # a skeleton that reaches less of the scan's points is a failure, not a result
# a skeleton shorter than this many of its widest radii has nothing to bend: the shape is a
# blob or a box (a cube: 2.6; the least elongated real scan, the elephant: 8.8)
MIN_ELONGATION = 4.0
# neighbour counts around a level-0 point, from GROWTH_SCALE to twice as many spacings,
# grow 4-fold on a surface and 8-fold in a volume; over MAX_GROWTH the cloud is a solid
# (uniform balls, boxes, slabs, rods of 5k-200k points: 5.9-6.9; surfaces: 2.3-5.0, the
# noisiest real scan, Dinopet at 1% gaussian noise, 5.0 once averaged)
GROWTH_SCALE = 8.0
MAX_GROWTH = 5.5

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
    # what was used and found, in scene units where a length: points, distinct, merged,
    # outliers, surface_samples, spacing, thickness (in spacings), angle_step, noisy,
    # slice_nodes, thin_nodes, coverage (share of the points within reach of the skeleton)
    meta: dict = field(default_factory=dict)

    @property
    def junctions(self) -> int:
        return int(np.sum(self.degree >= 3))

    @property
    def ends(self) -> int:
        return int(np.sum(self.degree == 1))

    @property
    def degree(self) -> np.ndarray:
        return np.bincount(self.edges.ravel(), minlength=len(self.nodes))


def validate_points(points: np.ndarray, faces: np.ndarray | None = None) -> np.ndarray:
    """A checked float64 copy of the points, or SliceRigError saying what is wrong and what
    to do. With faces, fewer points will do: the triangles are sampled."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise SliceRigError(f"Points must be an (N, 3) array of x, y, z; got shape {p.shape}.")
    if len(p) == 0:
        raise SliceRigError("The object has no points. Select a mesh or point cloud with vertices.")
    bad = ~np.all(np.isfinite(p), axis=1)
    if bad.any():
        raise SliceRigError(f"{int(bad.sum())} of {len(p)} points have NaN or infinite coordinates. "
                            "Remove them (e.g. Mesh > Clean Up) and try again.")
    if faces is not None and len(faces) and len(p) >= 4:
        return p
    if len(p) < MIN_POINTS:
        raise SliceRigError(f"Only {len(p)} points: the cutting planes need at least {MIN_POINTS}. "
                            "Use a denser scan or subdivide the mesh.")
    return p


def _check_solid(p: np.ndarray) -> None:
    """A line or a flat sheet has no cross-section (checked on the relative coordinates)."""
    centred = p - p.mean(axis=0)
    sv = np.linalg.svd(centred[:: max(1, len(p) // 20000)], compute_uv=False)
    if len(p) < MIN_POINTS:
        raise SliceRigError(f"Only {len(p)} distinct points: the cutting planes need at least {MIN_POINTS}. "
                            "Use a denser scan or subdivide the mesh.")
    if sv[0] <= 0 or sv[1] < 1e-6 * sv[0]:
        raise SliceRigError("All points lie on one line: there is no cross-section to cut. "
                            "Slice Rig needs a scan of a solid, tube-like shape.")
    if sv[2] < 1e-6 * sv[0]:
        raise SliceRigError("All points lie on one plane: a flat sheet has no cross-section to cut. "
                            "Slice Rig needs a scan of a solid, tube-like shape.")


def _check_surface(p: np.ndarray) -> None:
    """A cloud that fills a volume has no rings to cut (checked on level 0, where a noisy
    shell has been averaged onto its surface while a solid stays solid)."""
    growth = _neighbour_growth(p)
    if growth > MAX_GROWTH:
        raise SliceRigError(f"The points fill a volume (doubling the radius around a point takes in {growth:.1f} "
                            "times as many points, as in a solid; a scanned surface gives about 4): Slice Rig cuts "
                            "the surface of a shape. Use the scan's outer surface (points or a mesh) instead.")


def _neighbour_growth(p: np.ndarray) -> float:
    """Median ratio of the points within 2R to those within R = GROWTH_SCALE spacings of a
    point: about 4 on a surface (area grows as R^2), 8 in a volume (R^3), 2 along a line.
    Measured on its own random subset of at most 20k points, so the extractor's random
    stream is not touched."""
    rng = np.random.default_rng(0)
    sub = p if len(p) <= 20_000 else p[rng.choice(len(p), 20_000, replace=False)]
    probe = sub[rng.choice(len(sub), min(len(sub), 300), replace=False)]
    near = GROWTH_SCALE * sample_spacing(sub, rng)
    grid = Grid(sub, near)
    inner = np.diff(grid.radius(probe, near)[0])
    outer = np.diff(grid.radius(probe, 2.0 * near)[0])
    return float(np.median(outer / np.maximum(inner, 1)))


def extract_skeleton(points: np.ndarray, normals: np.ndarray | None = None,
                     params: SkeletonParams = SkeletonParams(), progress: Progress | None = None,
                     cancel: Callable[[], bool] | None = None, seed: int = 0,
                     faces: np.ndarray | None = None) -> Skeleton:
    """Curve-skeleton of a tube-like scan by optimal cutting planes.

    `faces` (F,3), when the scan is a mesh, are sampled by area (core/condition.py), so a
    coarse tessellation still gives every cross-section a ring of points. `progress(fraction,
    message)` is called as the work advances; `cancel()` is polled between batches (well
    under a second apart) and, when it returns True, the work stops with `Cancelled`.
    `normals` are accepted and not needed: the planes are evaluated on a subsample whose
    normals are estimated by PCA either way, which keeps noisy scans from steering the sweeps.
    """
    start = time.perf_counter()
    params.check()
    p = validate_points(points, faces)
    report = progress or (lambda f, m: None)

    def check() -> None:
        if cancel is not None and cancel():
            raise Cancelled()

    rng = np.random.default_rng(seed)
    report(0.0, "conditioning points")
    check()
    cond = condition(p, faces, rng)
    check()
    _check_solid(cond.points)
    report(0.02, "indexing points")
    levels, fine, noisy = build_levels(cond.points, params.max_points, params.neighbours, rng, check)
    _check_surface(levels[0].points)
    check()
    slices = find_slices(levels, params, report, check)
    spacing = np.array([lv.spacing for lv in levels])

    report(0.8, "building the skeleton tree")
    check()
    base = levels[0]
    if len(slices.centre):
        tree = build_tree(slices.centre, slices.normal, slices.radius, slices.level, spacing, slices.member_ptr,
                          slices.member_idx, base.points, params.prune, params.merge, params.smooth, check)
    else:
        tree = Tree(np.zeros((0, 3)), np.zeros((0, 2), np.int64), np.zeros(0))
    report(0.85, "following thin parts")
    check()
    # followed on the unaveraged points: a band piece's centroid averages the noise itself
    beyond = uncovered(fine.points, fine.spacing, tree.nodes, tree.edges, tree.radius, check)
    thin = follow_thin(fine.points, fine.spacing, beyond & ~slices.reached[fine.base], tree.nodes, tree.radius,
                       check)
    check()
    slice_nodes = len(tree.nodes)
    tree, slices = _with_thin(tree, slices, thin, fine.base)
    if len(tree.edges) == 0:
        raise SliceRigError("No cross-section closed around any seed and no part could be followed along its "
                            "points: the shape is not tubular at any scale the points resolve. Check that the "
                            "object is a scan of a body, limb, plant or pipe.")
    # how much of the scan the skeleton reaches, over the input points: those within the
    # slice skeleton's reach or on a followed thin part
    beyond[thin.member_idx] = False
    coverage = 1.0 - float(np.mean(beyond[fine.of_point[cond.of_input]]))
    if coverage < MIN_COVERAGE:
        raise SliceRigError(f"The skeleton reaches only {coverage:.0%} of the points (within a local radius and two "
                            "point spacings): "
                            "the scan is not made of tube-like parts at any scale its points resolve (a blob, a "
                            "sheet, or far too noisy). Check the object, or clean the scan and try again.")

    length = float(np.linalg.norm(tree.nodes[tree.edges[:, 0]] - tree.nodes[tree.edges[:, 1]], axis=1).sum())
    if length < MIN_ELONGATION * float(tree.radius.max()):
        raise SliceRigError(f"The skeleton is only {length / float(tree.radius.max()):.1f} times as long as the "
                            "scan's widest radius: the shape is a blob or a box, not made of tube-like parts, and "
                            "a rig would have nothing to bend. Check the object (a body, limb, plant or pipe).")
    # every slice belongs to the nearest node of the final tree
    cell = max(float(np.median(tree.radius)), base.spacing)
    slice_node = Grid(tree.nodes, cell).knn(slices.centre, 1)[0][:, 0]

    report(0.9, "mapping slices to points")
    check()
    point_voxel = fine.base[fine.of_point[cond.of_input]]  # input point -> conditioned -> fine -> level 0
    point_ptr, point_idx, slice_ptr, slice_idx = _expand_members(slices.member_ptr, slices.member_idx,
                                                                 point_voxel, len(levels[0].points))
    axis = node_axes(tree.nodes, tree.edges)
    report(1.0, "done")
    k = cond.scale
    meta = {"points": len(p), "distinct": len(p) - cond.merged, "merged": cond.merged, "outliers": cond.outliers,
            "surface_samples": cond.samples, "spacing": float(base.spacing * k), "thickness": params.thickness,
            "angle_step": params.angle_step, "noisy": bool(noisy), "slice_nodes": slice_nodes,
            "thin_nodes": len(thin.nodes), "coverage": round(coverage, 4)}
    return Skeleton(cond.to_world(tree.nodes), tree.edges, tree.radius * k, axis, cond.to_world(slices.centre),
                    slices.normal, slices.radius * k, slice_node, slice_ptr, slice_idx, point_ptr, point_idx,
                    time.perf_counter() - start, noisy, meta)


def _with_thin(tree: Tree, slices: Slices, thin: ThinParts, on_base: np.ndarray) -> tuple[Tree, Slices]:
    """The slice skeleton with the thin parts added (their band pieces as nodes and as
    slices, members on the level-0 points `on_base` of their fine points, each once), one
    tree per connected part."""
    if not len(thin.nodes):
        return tree, slices
    piece = csr_rows(thin.member_ptr)
    pairs = np.unique(np.stack([piece, on_base[thin.member_idx]], axis=1), axis=0)  # sorted by piece
    member_ptr = np.concatenate([[0], np.cumsum(np.bincount(pairs[:, 0], minlength=len(thin.nodes)))])
    k = len(tree.nodes)
    nodes = np.vstack([tree.nodes, thin.nodes])
    joins = np.stack([thin.attach[:, 1], thin.attach[:, 0] + k], axis=1)
    edges = np.vstack([tree.edges, thin.edges + k, joins]).astype(np.int64)
    edges = minimum_spanning_forest(nodes, edges, keep_first=len(tree.edges))
    m = slices.member_ptr[-1]
    return (Tree(nodes, edges, np.concatenate([tree.radius, thin.radius])),
            Slices(np.vstack([slices.centre, thin.nodes]), np.vstack([slices.normal, thin.normal]),
                   np.concatenate([slices.radius, thin.radius]),
                   np.concatenate([slices.level, np.zeros(len(thin.nodes), slices.level.dtype)]),
                   np.concatenate([slices.member_ptr, m + member_ptr[1:]]),
                   np.concatenate([slices.member_idx, pairs[:, 1]]), slices.reached))


def _expand_members(ptr: np.ndarray, idx: np.ndarray, voxel: np.ndarray, n_vox: int):
    """Slice membership over level-0 voxels -> over every input point (both directions).

    At five million points there are some 55 million memberships: the index arrays are
    int32 whenever they fit, and both directions are gathered from the small voxel-level
    tables a few million entries at a time (no temporary of the output's size), never
    argsorted at full size."""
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
    point_idx = _gather(v_slices.astype(wide), v_ptr[:-1], np.diff(v_ptr), voxel, point_ptr)
    # slice -> points: each slice takes the points of its voxels, voxel by voxel
    member_ptr = np.concatenate([[0], np.cumsum(vox_count[idx])])  # where each membership's points begin
    slice_ptr = member_ptr[ptr]  # memberships are in slice order
    slice_idx = _gather(vp_points.astype(wide), vp_ptr[:-1], vox_count, idx, member_ptr)
    return point_ptr, point_idx, slice_ptr, slice_idx


_GATHER = 1 << 22  # entries gathered at once (a 32 MB int64 position buffer)


def _gather(source: np.ndarray, start: np.ndarray, count: np.ndarray, items: np.ndarray,
            out_ptr: np.ndarray) -> np.ndarray:
    """The runs source[start[i]:start[i]+count[i]] for i in `items`, one after the other
    (`out_ptr`: where each item's run begins, and the total), built in pieces of about
    _GATHER entries so that the int64 positions never take the output's size."""
    out = np.empty(int(out_ptr[-1]), source.dtype)
    lo = 0
    while lo < len(items):
        hi = int(np.searchsorted(out_ptr, out_ptr[lo] + _GATHER, side="right")) - 1
        hi = min(max(hi, lo + 1), len(items))
        part = items[lo:hi]
        out[out_ptr[lo] : out_ptr[hi]] = source[run_positions(start[part], count[part])]
        lo = hi
    return out

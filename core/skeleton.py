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
from .neighbours import Grid, csr_rows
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
    """A curve-skeleton tree and the slices that made it, with the slices of every input point."""

    nodes: np.ndarray  # (M,3) world-space skeleton points
    edges: np.ndarray  # (E,2) tree edges, one tree per connected part
    radius: np.ndarray  # (M,) local radius
    axis: np.ndarray  # (M,3) unit local axis direction
    slice_centre: np.ndarray  # (S,3)
    slice_normal: np.ndarray  # (S,3) plane normal
    slice_radius: np.ndarray  # (S,) mean distance from the centre to its points
    slice_node: np.ndarray  # (S,) skeleton node the slice belongs to
    # the slices of every input point, as cut: point i is in the slices of its group
    # g = point_group[i], group_idx[group_ptr[g]:group_ptr[g+1]] (a group is one point of
    # the level the planes were cut on, so a five-million-point scan keeps a table of its
    # few hundred thousand groups, not one of some fifty million memberships)
    point_group: np.ndarray  # (N,)
    group_ptr: np.ndarray  # (G+1,)
    group_idx: np.ndarray  # slice indices
    seconds: float
    noisy: bool  # the scan measured noisy: its positions were averaged before cutting (core/denoise.py)
    # what was used and found, in scene units where a length: points, distinct, merged,
    # outliers, surface_samples, mesh_smoothed (a noisy mesh smoothed before sampling), spacing,
    # thickness (in spacings), angle_step, noisy, slice_nodes, thin_nodes, coverage (share of
    # the points within reach of the skeleton)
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

    def slices_of(self, point: int) -> np.ndarray:
        """The slices input point `point` belongs to."""
        g = self.point_group[point]
        return self.group_idx[self.group_ptr[g] : self.group_ptr[g + 1]]

    @property
    def slice_count(self) -> np.ndarray:
        """(N,) how many slices each input point belongs to."""
        return np.diff(self.group_ptr)[self.point_group]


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
    if faces is not None and len(faces):
        _check_faces(faces, len(p))
        if len(p) >= 4:
            return p
    if len(p) < MIN_POINTS:
        raise SliceRigError(f"Only {len(p)} points: the cutting planes need at least {MIN_POINTS}. "
                            "Use a denser scan or subdivide the mesh.")
    return p


def _check_faces(faces, n: int) -> None:
    """Triangles (F,3) of whole-number indices of the `n` points, or SliceRigError."""
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise SliceRigError(f"Faces must be an (F, 3) array of vertex indices, one triangle per row; got shape "
                            f"{f.shape}. Triangulate the mesh first.")
    if not np.issubdtype(f.dtype, np.integer):
        if not (np.issubdtype(f.dtype, np.number) and np.all(np.isfinite(f)) and np.all(f == np.round(f))):
            raise SliceRigError(f"Faces must hold whole-number vertex indices; got {f.dtype} values such as "
                                f"{f.ravel()[0]!r}.")
    low, high = f.min(), f.max()
    if low < 0 or high >= n:
        raise SliceRigError(f"Faces refer to vertex {int(low if low < 0 else high)}, but there are {n} points "
                            f"(indices 0 to {n - 1}): the faces belong to another vertex list.")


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
    slices = find_slices(levels, params, report, check, noisy)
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
    # followed on the unaveraged points: a band piece's centroid averages the noise itself;
    # every point out of the tree's reach, on a slice's ring or not (a slice merged into
    # junction scatter or on a pruned twig explains none of its points)
    beyond, depth = uncovered(fine.points, fine.spacing, tree.nodes, tree.edges, tree.radius, check)
    thin = follow_thin(fine.points, fine.spacing, beyond, depth, tree.nodes,
                       tree.radius, check)
    check()
    slice_nodes = len(tree.nodes)
    tree, slices = _with_thin(tree, slices, thin, fine.base)
    if len(tree.edges) == 0:
        raise SliceRigError("No cross-section closed around any seed and no part could be followed along its "
                            "points: the shape is not tubular at any scale the points resolve. Check that the "
                            "object is a scan of a body, limb, plant or pipe.")
    # how much of the scan the skeleton reaches: the share of its points (of a mesh, its
    # surface samples, which spread by area where the vertices sit at corners and details)
    # within the slice skeleton's reach or on a followed thin part
    beyond[thin.member_idx] = False
    measured = fine.of_point[len(cond.points) - cond.samples:] if cond.samples else fine.of_point[cond.of_input]
    coverage = 1.0 - float(np.mean(beyond[measured]))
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
    point_group = fine.base[fine.of_point[cond.of_input]]  # input point -> conditioned -> fine -> level 0
    group_ptr, group_idx = _slices_of_groups(slices.member_ptr, slices.member_idx, len(levels[0].points))
    axis = node_axes(tree.nodes, tree.edges)
    report(1.0, "done")
    k = cond.scale
    meta = {"points": len(p), "distinct": len(p) - cond.merged, "merged": cond.merged, "outliers": cond.outliers,
            "surface_samples": cond.samples, "mesh_smoothed": cond.smoothed, "spacing": float(base.spacing * k),
            "thickness": params.thickness, "angle_step": params.angle_step, "noisy": bool(noisy),
            "slice_nodes": slice_nodes, "thin_nodes": len(thin.nodes), "coverage": round(coverage, 4)}
    return Skeleton(cond.to_world(tree.nodes), tree.edges, tree.radius * k, axis, cond.to_world(slices.centre),
                    slices.normal, slices.radius * k, slice_node, point_group.astype(_index(len(group_ptr))),
                    group_ptr.astype(_index(len(group_idx))), group_idx.astype(_index(len(slices.centre))),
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
                   np.concatenate([slices.member_idx, pairs[:, 1]])))


def _slices_of_groups(ptr: np.ndarray, idx: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """Slice members over the level-0 points (CSR ptr, idx) -> the slices of every
    level-0 point (CSR over the points, slices in order)."""
    rows = csr_rows(ptr)
    order = np.argsort(idx, kind="stable")
    group_ptr = np.concatenate([[0], np.cumsum(np.bincount(idx, minlength=n_groups))])
    return group_ptr, rows[order]


def _index(count: int):
    """The integer type for indices up to `count`: int32 whenever it holds them."""
    return np.int32 if count < 2**31 - 1 else np.int64

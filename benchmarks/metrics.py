# SPDX-License-Identifier: GPL-3.0-or-later
"""Skeleton quality against a ground-truth centreline (core.samples.Centreline).

Distances are measured point-to-segment on both polylines and divided by the true radius
at the closest true point, so a thin tail and a thick torso count alike. numpy only.
"""

from __future__ import annotations

import numpy as np

from ..core.samples import Centreline

_BLOCK = 16  # segments per bounding sphere in the nearest-segment search
_PAIR_BUDGET = 1 << 15  # query x block pairs per batch: bounds memory (~50 MB worst case)


def _morton_order(mid: np.ndarray) -> np.ndarray:
    """Order of 3-D points along a Z-order curve, so consecutive ones are close in space."""
    lo, span = mid.min(0), np.ptp(mid, axis=0).max() or 1.0
    q = ((mid - lo) / span * 1023).astype(np.uint64)
    code = np.zeros(len(mid), np.uint64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(code, kind="stable")


def _nearest_on_segments(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each query, the distance to the nearest segment (a[i], b[i]), its index and t.

    Exact, and near-linear: segments are grouped into spatially compact blocks with a
    bounding sphere. Each query first measures the block its sphere says is closest,
    which bounds the answer from above; then only blocks whose sphere comes within
    that bound are measured.
    """
    order = _morton_order((a + b) / 2)
    nblk = -(-len(order) // _BLOCK)
    seg = order[np.minimum(np.arange(nblk * _BLOCK), len(order) - 1)].reshape(nblk, _BLOCK)
    blk_a, blk_d = a[seg], (b - a)[seg]  # (nblk, _BLOCK, 3), gathered once
    blk_sq = np.maximum(np.einsum("bkj,bkj->bk", blk_d, blk_d), 1e-300)
    ends = np.concatenate([blk_a, blk_a + blk_d], axis=1)
    centre = ends.mean(axis=1)
    ball = np.linalg.norm(ends - centre[:, None], axis=2).max(axis=1)

    def measure(p: np.ndarray, bi: np.ndarray):
        """Nearest segment of block bi[k] to p[k]: distance, slot in the block, t."""
        w = p[:, None] - blk_a[bi]
        t = np.clip(np.einsum("pkj,pkj->pk", w, blk_d[bi]) / blk_sq[bi], 0.0, 1.0)
        w -= t[..., None] * blk_d[bi]
        d2 = np.einsum("pkj,pkj->pk", w, w)
        k = d2.argmin(axis=1)
        rows = np.arange(len(k))
        return np.sqrt(d2[rows, k]), k, t[rows, k]

    dist = np.empty(len(q))
    best = np.empty(len(q), np.int64)
    best_t = np.empty(len(q))
    chunk = max(64, _PAIR_BUDGET // nblk)
    for first in range(0, len(q), chunk):
        p = q[first : first + chunk]
        to_centre = np.linalg.norm(p[:, None] - centre[None], axis=2)
        lower = to_centre - ball[None]
        upper = measure(p, to_centre.argmin(axis=1))[0]
        qi, bi = np.nonzero(lower <= upper[:, None])
        pair_d, k, t = measure(p[qi], bi)
        # Several candidate blocks per query: keep the closest pair of each query.
        pick = np.lexsort((pair_d, qi))
        pick = pick[np.r_[True, qi[pick][1:] != qi[pick][:-1]]]
        rows = first + qi[pick]
        dist[rows] = pair_d[pick]
        best[rows] = seg[bi[pick], k[pick]]
        best_t[rows] = t[pick]
    return dist, best, best_t


def _densify(nodes: np.ndarray, edges: np.ndarray, spacing: float):
    """Midpoints of equal pieces (<= spacing) of every edge.

    Returns the points, each piece's length, its edge and its fraction along the edge.
    """
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    length = np.linalg.norm(b - a, axis=1)
    pieces = np.maximum(1, np.ceil(length / spacing)).astype(np.int64)
    edge = np.repeat(np.arange(len(edges)), pieces)
    start = np.cumsum(pieces) - pieces
    frac = (np.arange(len(edge)) - start[edge] + 0.5) / pieces[edge]
    return a[edge] + frac[:, None] * (b - a)[edge], (length / pieces)[edge], edge, frac


def _components(count: int, edges: np.ndarray) -> int:
    """Connected components: hook roots to smaller roots, then pointer-jump to the root."""
    label = np.arange(count)
    if len(edges) == 0:
        return count
    while True:
        la, lb = label[edges[:, 0]], label[edges[:, 1]]
        if np.array_equal(la, lb):
            return int(np.unique(label).size)
        np.minimum.at(label, np.maximum(la, lb), np.minimum(la, lb))
        while True:
            jumped = label[label]
            if np.array_equal(jumped, label):
                break
            label = jumped


def evaluate(nodes: np.ndarray, edges: np.ndarray, truth: Centreline) -> dict:
    """Score an extracted skeleton (nodes (M,3), edges (E,2)) against the ground truth.

    - centredness_mean / _p95: distance of dense samples of the skeleton edges (and of
      isolated nodes) to the true centreline, over the true radius there.
    - completeness: share, by length, of the true centreline within 0.5 r of the
      skeleton's edges (isolated nodes do not count).
    - junctions / ends / parts: degree >= 3 and degree-1 nodes, connected components;
      with the truth's values and topology_ok (same junctions and ends, one part).
    """
    nodes = np.asarray(nodes, float).reshape(-1, 3)
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    ta, tb = truth.nodes[truth.edges[:, 0]], truth.nodes[truth.edges[:, 1]]
    ra, rb = truth.radius[truth.edges[:, 0]], truth.radius[truth.edges[:, 1]]
    spacing = 0.05 * float(truth.radius.min())
    degree = np.bincount(edges.ravel(), minlength=len(nodes))

    result: dict = {}
    if len(nodes):
        samples = _densify(nodes, edges, spacing)[0]
        samples = np.vstack([samples, nodes[degree == 0]])
        d, i, t = _nearest_on_segments(samples, ta, tb)
        rel = d / (ra[i] + t * (rb[i] - ra[i]))
        result["centredness_mean"] = float(rel.mean())
        result["centredness_p95"] = float(np.percentile(rel, 95))
    else:
        result["centredness_mean"] = result["centredness_p95"] = float("inf")

    true_pts, weight, edge, frac = _densify(truth.nodes, truth.edges, spacing)
    r_true = ra[edge] + frac * (rb[edge] - ra[edge])
    # Against the edges only: a cloud of loose nodes along the truth is not a skeleton.
    if len(edges):
        d = _nearest_on_segments(true_pts, nodes[edges[:, 0]], nodes[edges[:, 1]])[0]
    else:
        d = np.full(len(true_pts), np.inf)
    result["completeness"] = float(weight[d <= 0.5 * r_true].sum() / weight.sum())

    result["junctions"] = int((degree >= 3).sum())
    result["ends"] = int((degree == 1).sum())
    result["parts"] = _components(len(nodes), edges)
    result["truth_junctions"] = truth.junctions
    result["truth_ends"] = truth.ends
    result["topology_ok"] = bool(
        result["junctions"] == truth.junctions and result["ends"] == truth.ends and result["parts"] == 1
    )
    return result

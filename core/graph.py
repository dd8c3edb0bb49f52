"""Skeleton points -> a clean curve-skeleton tree.

The paper joins skeleton points with a minimum spanning tree and leaves the rest open.
Here: slice centres are clustered into nodes; two nodes may be joined only if their
slices share scan points (so two legs that touch in space but not on the surface are
never joined); the MST of that graph is pruned of noise twigs, junction scatter is
collapsed into one joint, stray specks of a few nodes are dropped, chains are re-centred
on the slices across them and smoothed, and tips are trimmed and extended to the end of
the shape, where slices stop being cross-sections.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cutting import frame
from .neighbours import Grid, csr_rows
from .sampling import voxel_keys

TRIM, TRIM_MIN = 1.0, 0.25  # radii of a chain's end dropped before its tip is extended: at most, at least
PROTRUDE = 0.75  # a twig reaching this many of its own radii beyond the body's radius at its junction is a part
TIP_ANGLE = 20.0  # degrees: an end's nodes are kept where their slices and the nodes beyond keep to the chain
AXIS_FIT = 4.0  # a branch axis at a junction is fitted over this many of its radii (at least the reach) ...
BENT = 1.3  # ... or 2 or 3 times that while a quadratic explains its nodes no better than by this factor
# a junction moves only along directions its branch axes constrain at least this share of
# the best-fixed one (sin^2 of 10 degrees: branches all within some 10 degrees of one line
# leave their meeting point along it to chance)
PINNED = 0.03
# a junction moves nowhere its nearby scan points lie more to one side (_sidedness) than
# round its place by more than this: out of the scan (moves out of closed surfaces raised
# it by 0.43-0.68 on the real scans, moves within the camel's open scan by 0.21-0.23)
OUTWARD = 0.3
MIN_AROUND = 8  # a place with fewer scan points than this around it is outside the scan
BLEND = 2.0  # a straight branch's nodes from 1 to this many reaches out of a junction are eased onto its axis
TIP_BAND = 0.5  # a tip is the middle of the points within this many radii of the shape's end
RECENTRE = 0.5  # a chain point moves to the median centre of the slices within this many radii
ACROSS = 0.8  # ... that run across the chain there (|cos| of plane normal and chain tangent)
# A part still apart after that, whose end carries on along its axis (within 25 degrees)
# into another part up to LONG_REACH of its radii away, joins it where the straight way
# there runs inside the scan: every step within INSIDE of the end's radii of a point, or
# within two radii of the node it meets (a leg whose middle got no slices, between its
# hoof and the shoulder)
LONG_REACH = 40.0
INSIDE = 1.5
THICKER = 2.0  # an end bridges to a node within 6 of its own radii plus this many of the node's
# A bridge across a gap in the slices runs through the part it continues: at every step,
# the scan's points in a slab across the bridge (half as thick as the thinner node's
# radius) surround the way within INSIDE of the thicker node's radius, in at least
# SURROUND of the four quadrants around it (one may be a hole). Between two legs or two
# feet the slab across the gap holds none of them.
SURROUND = 3


@dataclass(frozen=True)
class Tree:
    nodes: np.ndarray  # (M,3)
    edges: np.ndarray  # (E,2)
    radius: np.ndarray  # (M,)


# ----------------------------------------------------------------------------- nodes


def cluster_centres(centre: np.ndarray, radius: np.ndarray, level: np.ndarray, spacing: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slice centres grouped per level into cells of 1.5 level spacings (about half a
    local radius): node positions, node radii and the node of every slice."""
    keys = np.empty(len(centre), np.int64)
    offset = 0
    for lv in np.unique(level):
        sel = level == lv
        k = voxel_keys(centre[sel], 1.5 * spacing[lv])
        _, inv = np.unique(k, return_inverse=True)
        keys[sel] = inv.ravel() + offset
        offset += int(inv.max()) + 1
    _, node_of = np.unique(keys, return_inverse=True)
    node_of = node_of.ravel()
    count = np.bincount(node_of)
    pos = np.zeros((len(count), 3))
    np.add.at(pos, node_of, centre)
    pos /= count[:, None]
    rad = np.bincount(node_of, weights=radius) / count
    return pos, rad, node_of


def shared_point_edges(node_of_slice: np.ndarray, member_ptr: np.ndarray, member_idx: np.ndarray) -> np.ndarray:
    """Pairs of nodes whose slices share at least one point."""
    slice_of = csr_rows(member_ptr)
    n_nodes = int(node_of_slice.max()) + 1 if len(node_of_slice) else 1
    # (point, node) pairs as one sorted int64 key: 1-D unique is far faster than rows
    key = np.unique(member_idx.astype(np.int64) * n_nodes + node_of_slice[slice_of])
    pt, nd = key // n_nodes, key % n_nodes
    out = []
    for o in range(1, 64):
        same = pt[o:] == pt[:-o]
        if not same.any():
            break
        a, b = nd[:-o][same], nd[o:][same]
        out.append(np.minimum(a, b) * n_nodes + np.maximum(a, b))
    if not out:
        return np.zeros((0, 2), np.int64)
    pairs = np.unique(np.concatenate(out))
    return np.stack([pairs // n_nodes, pairs % n_nodes], axis=1)


# ----------------------------------------------------------------------------- tree


def component_labels(n: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Connected-component label (the least index reached) of each of n items over the
    edges (u, v): min-label spreading with pointer jumping, a few vectorised rounds."""
    lab = np.arange(n)
    if not len(u):
        return lab
    while True:
        low = np.minimum(lab[u], lab[v])
        new = lab.copy()
        np.minimum.at(new, u, low)
        np.minimum.at(new, v, low)
        new = new[new]  # jump: a label's own label
        while True:
            jumped = new[new]
            if np.array_equal(jumped, new):
                break
            new = jumped
        if np.array_equal(new, lab):
            return lab
        lab = new


def minimum_spanning_forest(pos: np.ndarray, edges: np.ndarray, keep_first: int = 0,
                            weight: np.ndarray | None = None) -> np.ndarray:
    """Kruskal over the candidate edges (weights: Euclidean lengths unless given): one tree
    per connected part. The first `keep_first` edges (a forest already) are taken before
    any other."""
    w = np.linalg.norm(pos[edges[:, 0]] - pos[edges[:, 1]], axis=1) if weight is None else weight.astype(float)
    w[:keep_first] = -1.0
    parent = list(range(len(pos)))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    keep = []
    for e in np.argsort(w, kind="stable"):
        a, b = find(int(edges[e, 0])), find(int(edges[e, 1]))
        if a != b:
            parent[a] = b
            keep.append(e)
    return edges[np.array(keep, np.int64)] if keep else np.zeros((0, 2), np.int64)


def _near_pairs(pos: np.ndarray, rad: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Node pairs closer than 1.5 times the sum of their radii, along both nodes' axes
    (within 60 degrees): a gap is bridged along a tube, never across to the part beside
    it (two legs, where an oblique slice bloats one node's radius)."""
    reach = 1.5 * (rad + rad.max())
    ptr, idx = Grid(pos, float(np.median(reach))).radius(pos, reach)
    a = csr_rows(ptr)
    d = pos[idx] - pos[a]
    length = np.linalg.norm(d, axis=1)
    d /= np.maximum(length, 1e-300)[:, None]
    along = np.minimum(np.abs(np.einsum("ij,ij->i", d, axis[a])), np.abs(np.einsum("ij,ij->i", d, axis[idx])))
    ok = (a < idx) & (length < 1.5 * (rad[a] + rad[idx])) & (along >= 0.5)
    return np.stack([a[ok], idx[ok]], axis=1).astype(np.int64).reshape(-1, 2)


def _end_bridges(pos: np.ndarray, rad: np.ndarray, axis: np.ndarray, edges: np.ndarray,
                 reach: float = 6.0) -> np.ndarray:
    """Pairs (end, node of another part) where a chain's end, carried on along its own
    direction, meets another part within `reach` of its radii (plus THICKER radii of the
    node it meets, which lies one radius inside its own part's surface), or twice that
    when it meets an end that points back at it: the chain stopped at a gap in the scan (a hole
    at the fork of a Y, a thin tail's sparse stretch) and the part beyond continues it.
    Only an end that runs along its own tube's axis (its slices' normals) carries on: a tip
    curled sideways by its last slices points at whatever lies beside it."""
    part, ends, out_dir = _carrying_ends(pos, axis, edges)
    if part.max() < 1:
        return np.zeros((0, 2), np.int64)
    grid = Grid(pos, float(np.median(rad)))
    out = []
    for a in ends:
        idx = grid.radius(pos[a][None], max(2.0 * reach * rad[a], reach * rad[a] + THICKER * float(rad.max())))[1]
        idx = idx[part[idx] != part[a]]
        d = pos[idx] - pos[a]
        dist = np.linalg.norm(d, axis=1)
        ahead = d @ out_dir[a] > 0.7 * dist
        facing = -np.einsum("ij,ij->i", d, out_dir[idx]) > 0.5 * dist
        # a node of a thicker part lies its own radius inside that part's surface, and a
        # limb's root has no slices for about as much again
        ok = ahead & ((dist <= reach * rad[a] + THICKER * rad[idx]) | (facing & (dist <= 2.0 * reach * rad[a])))
        out += [(int(a), int(b)) for b in idx[ok]]
    return np.array(out, np.int64).reshape(-1, 2)


def _carrying_ends(pos: np.ndarray, axis: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each node's part (-1: no edge), the chain ends that run along their own tube's axis
    (their slices' normals: a tip curled sideways by its last slices points at whatever
    lies beside it), and each end's outward direction (from the node three steps in)."""
    adj = _adjacency(len(pos), edges)
    part = np.full(len(pos), -1)
    for k, nodes in enumerate(connected_parts(adj)):
        part[nodes] = k
    ends = np.flatnonzero([len(s) == 1 for s in adj])
    out_dir = np.zeros((len(pos), 3))
    for a in ends:
        path = _walk(adj, int(a), next(iter(adj[a])))
        t = pos[a] - pos[path[min(3, len(path) - 1)]]
        out_dir[a] = t / max(float(np.linalg.norm(t)), 1e-12)
    along = np.abs(np.einsum("ij,ij->i", out_dir[ends], axis[ends])) >= 0.5
    return part, ends[along], out_dir


def _long_bridges(pos: np.ndarray, rad: np.ndarray, axis: np.ndarray, edges: np.ndarray, grid: Grid) -> np.ndarray:
    """Pairs (end, node of another part) per LONG_REACH and INSIDE; `grid` holds the
    scan's points."""
    part, ends, out_dir = _carrying_ends(pos, axis, edges)
    if part.max() < 1:
        return np.zeros((0, 2), np.int64)
    out = []
    for a in ends:
        d = pos - pos[a]
        dist = np.linalg.norm(d, axis=1)
        cand = np.flatnonzero((part >= 0) & (part != part[a]) & (d @ out_dir[a] > 0.9 * dist)
                              & (dist <= LONG_REACH * rad[a]))
        for b in cand[np.argsort(dist[cand])][:8]:
            steps = max(2, int(np.ceil(dist[b] / (0.5 * min(rad[a], rad[b])))))
            t = np.linspace(0.0, 1.0, steps + 1)[1:-1]
            way = pos[a] + t[:, None] * d[b]
            gap = grid.knn(way, 1)[1][:, 0]
            if np.all((gap <= INSIDE * rad[a]) | (np.linalg.norm(way - pos[b], axis=1) <= 2.0 * rad[b])):
                out.append((int(a), int(b)))
                break
    return np.array(out, np.int64).reshape(-1, 2)


def _adjacency(n: int, edges: np.ndarray) -> list[set[int]]:
    adj: list[set[int]] = [set() for _ in range(n)]
    for a, b in edges.tolist():
        adj[a].add(b)
        adj[b].add(a)
    return adj


def _walk(adj: list[set[int]], start: int, nxt: int) -> list[int]:
    """Nodes from `start` through `nxt` up to the next node whose degree is not 2."""
    path = [start, nxt]
    while len(adj[path[-1]]) == 2:
        a, b = adj[path[-1]]
        step = a if a != path[-2] else b
        if step == start:  # a loop (cannot happen in a tree, kept safe)
            break
        path.append(step)
    return path


def _length(pos: np.ndarray, path: list[int]) -> float:
    p = pos[path]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def prune_twigs(pos: np.ndarray, rad: np.ndarray, adj: list[set[int]], factor: float) -> None:
    """Remove end chains shorter than `factor` radii of the junction they hang from (unless
    they reach PROTRUDE of their own radii beyond the body's radius there, the median of
    the other nodes within the junction's radius: a thin limb's stub on a thick body, an
    elephant's arm), and end chains that only double another chain (every
    node of theirs within half a radius of a node of the rest: two rows of slice centres
    along one thin tube), the shortest first, until none is left."""
    grid = Grid(pos, max(float(np.median(rad)), 1e-12))
    while True:
        twigs = []
        for leaf in range(len(adj)):
            if len(adj[leaf]) != 1:
                continue
            path = _walk(adj, leaf, next(iter(adj[leaf])))
            joint = path[-1]
            if len(adj[joint]) < 3:
                continue  # a whole chain, not a twig
            length = _length(pos, path)
            # the body's radius there: a junction's own slices cut across the branches
            # leaving it and come out wider than the body around it (the elephant's
            # shoulder 0.133, the torso around it 0.107)
            around = [n for n in grid.radius(pos[joint][None], rad[joint])[1].tolist() if adj[n] and n not in path[:-1]]
            body = float(np.median(rad[around])) if around else float(rad[joint])
            short = length < factor * rad[joint] and length - body < PROTRUDE * float(np.median(rad[path[:-1]]))
            if short or _doubles(pos, rad, adj, path, grid):
                twigs.append((length, path))
        if not twigs:
            return
        twigs.sort(key=lambda t: t[0])
        removed = set()
        for _, path in twigs:
            joint = path[-1]
            if joint in removed or len(adj[joint]) < 3 or any(p in removed for p in path[:-1]):
                continue
            for a, b in zip(path[:-1], path[1:]):
                adj[a].discard(b)
                adj[b].discard(a)
            removed.update(path[:-1])


def _doubles(pos: np.ndarray, rad: np.ndarray, adj: list[set[int]], path: list[int], grid: Grid) -> bool:
    """Whether every node of the twig `path` (its junction excluded) has a node of the
    rest of the tree within half its radius."""
    own = set(path)
    ptr, idx = grid.radius(pos[path[:-1]], 0.5 * rad[path[:-1]])
    for k in range(len(path) - 1):
        if not any(j not in own and adj[j] for j in idx[ptr[k] : ptr[k + 1]].tolist()):
            return False
    return True


def connected_parts(adj) -> list[list[int]]:
    """Node lists of the connected parts that have at least one edge (`adj[i]`: the
    neighbours of node i, any iterable)."""
    seen = np.zeros(len(adj), bool)
    out = []
    for s in range(len(adj)):
        if seen[s] or not adj[s]:
            continue
        seen[s] = True
        stack, part = [s], []
        while stack:
            v = stack.pop()
            part.append(v)
            for w in adj[v]:
                if not seen[w]:
                    seen[w] = True
                    stack.append(w)
        out.append(part)
    return out


def drop_specks(pos: np.ndarray, rad: np.ndarray, adj: list[set[int]], factor: float = 0.5) -> None:
    """Parts shorter than `factor` of their own largest radius (a few stray slices at a tip
    that no bridge reached) are not limbs: their edges go, unless nothing else is left.
    The points they covered are weighted to the nearest bone instead."""
    parts = [(sum(float(np.linalg.norm(pos[a] - pos[b])) for a in part for b in adj[a] if a < b), part)
             for part in connected_parts(adj)]
    if len(parts) < 2:
        return
    longest = max(length for length, _ in parts)
    for length, part in parts:
        if length < longest and length < factor * float(rad[part].max()):
            for a in part:
                adj[a].clear()


def _sidedness(x: np.ndarray, r: float, grid: Grid) -> float:
    """How much the scan's points within `r` of `x` (`grid` holds them) lie to one side
    of it: the length of their mean direction from it, 1 with fewer than MIN_AROUND of
    them. Inside a closed tube they lie all round (0.0-0.45 at the junctions of the real
    scans); a radius outside a surface, to one side (0.7-0.8); inside a scan open on one
    side (the camel's missing flank), half way (0.35-0.65)."""
    idx = grid.radius(x[None], r)[1]
    if len(idx) < MIN_AROUND:
        return 1.0
    d = grid.points[idx] - x
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    return float(np.linalg.norm(d.mean(axis=0)))


def place_junctions(pos: np.ndarray, rad: np.ndarray, adj: list[set[int]], grid: Grid) -> tuple[dict, dict]:
    """Move every junction to where its branches' axes meet. Returns {junction: R}, the
    reach (the widest branch's radius) within which its chains are re-routed, and
    {(junction, first node of a branch): (point, direction, parent point, parent
    direction)}, each branch's axis and that of the thickest other branch.

    Near a junction no slice is a clean cross-section, so the scattered centres there
    sag towards the thinner branches (the hip of an animal ends up at the top of the legs
    instead of on the spine). Each branch's axis is fitted to its nodes from R to R plus
    four of its own radii (at least 2R) out, where slices are reliable; the junction goes to the least-squares
    intersection of those lines, weighted by radius squared (a thick branch is the surer
    and constrains across its axis: legs hanging from a torso fix the hip along the
    spine, the spine fixes its height; a thin tail barely pulls). Along a direction the
    axes hardly constrain (PINNED) the junction keeps its place, and it never moves out of
    the scan (`grid` holds its points; see _sidedness, OUTWARD): branches that fan out from a
    junction (curved, or leaving side by side) have axes that meet behind it, in the air."""
    reach: dict[int, float] = {}
    axes: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    for j in range(len(adj)):
        if len(adj[j]) < 3:
            continue
        paths = [_walk(adj, j, nb) for nb in adj[j]]
        big = max(float(np.median(rad[path[1:4]])) for path in paths)
        big = max(big, float(rad[j]))
        a, b = np.zeros((3, 3)), np.zeros(3)
        lines = {}
        for path in paths:
            q = pos[path]
            arc = _arc(q)
            fitted = _straight_axis(q, arc, big, float(np.median(rad[path])))
            if fitted is None:
                continue
            c, d, long = fitted
            w = float(np.median(rad[path])) ** 2  # thick axes are sure
            m = np.eye(3) - np.outer(d, d)
            a += w * m
            b += w * (m @ c)
            lines[(j, path[1])] = (c, d, w, long)
        if len(lines) < 3:  # two axes alone meet anywhere along a bend
            continue
        # only where the axes fix it: along a direction they hardly constrain (branches
        # nearly parallel to it: a standing figure's legs and spine, all upright) their
        # meeting point is a guess, so there the junction stays where its slices put it
        value, vector = np.linalg.eigh(a)
        fixed = value >= PINNED * value.max()
        x = pos[j] + vector[:, fixed] @ ((vector[:, fixed].T @ (b - a @ pos[j])) / value[fixed])
        # the axes must really meet there: spurious junctions between the turns of a coil
        # have axes that pass each other far apart
        miss = sum(w * float(np.sum(((np.eye(3) - np.outer(d, d)) @ (x - c)) ** 2)) for c, d, w, _ in lines.values())
        miss = np.sqrt(miss / sum(w for _, _, w, _ in lines.values()))
        # (the scan around both places is looked up only for a move the axes allow)
        if (np.linalg.norm(x - pos[j]) <= 2.0 * big and miss <= 0.5 * big
                and _sidedness(x, 2.0 * big, grid) - _sidedness(pos[j], 2.0 * big, grid) <= OUTWARD):
            pos[j] = x
            reach[j] = big
            for key, (c, d, w, long) in lines.items():
                # the branch leaves along the thickest other branch's axis (a leg turns
                # down from the spine; a tail curving away from the torso's end does so
                # where its axis meets the torso's, not above the hip)
                parent = max((v for k, v in lines.items() if k != key), key=lambda v: v[2])
                axes[key] = (c, d, parent[0], parent[1], long)
    return reach, axes


def _line(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares line through points (point, unit direction, the points it was fitted
    to): fitted again without those farther than twice the median distance, since one
    stray node made of a few slices tilts a short fit."""
    for _ in range(2):
        c = q.mean(axis=0)
        d = np.linalg.svd(q - c, full_matrices=False)[2][0]
        off = q - c
        dist = np.linalg.norm(off - np.outer(off @ d, d), axis=1)
        keep = dist <= 2.0 * np.median(dist)
        if keep.sum() < 2 or keep.all():
            break
        q = q[keep]
    return c, d, q


def _bent(q: np.ndarray, c: np.ndarray, d: np.ndarray) -> bool:
    """Whether points scatter about the line (c, d) by more than BENT times their scatter
    about a quadratic along it: a curve, not a straight tube's noise."""
    if len(q) < 6:
        return True
    off = q - c
    t = off @ d
    lateral = off - np.outer(t, d)
    basis = np.stack([np.ones_like(t), t, t * t], axis=1)
    rest = lateral - basis @ np.linalg.lstsq(basis, lateral, rcond=None)[0]
    return float(np.sum(lateral ** 2)) > BENT ** 2 * float(np.sum(rest ** 2)) + 1e-18


def _straight_axis(q: np.ndarray, arc: np.ndarray, start: float, r: float) -> tuple[np.ndarray, np.ndarray, bool] | None:
    """A branch's axis line out of a junction (point, unit direction, whether the branch
    was found straight): fitted to its nodes from arc length `start` over AXIS_FIT of its
    radii `r` (at least `start`), and over twice and three times that while the branch
    stays straight (_bent) or the fit has fewer than 6 nodes: a longer fit of a straight
    leg tilts less, of a curving tail it would be a chord, but 3 or 4 nodes of a thin
    noisy tail tilt it by 6 degrees."""
    best, count = None, 0
    base = max(AXIS_FIT * r, start)
    for k in (1, 2, 3):
        sel = (arc >= start) & (arc <= start + k * base)
        if sel.sum() < 2:
            break
        c, d, kept = _line(q[sel])
        if count >= 6 and _bent(kept, c, d):
            break
        best, count = (c, d, count >= 6), len(kept)
    return best


def _join_axis(junction: np.ndarray, first: np.ndarray, axis: tuple[np.ndarray, ...] | None) -> np.ndarray:
    """Points strictly between a junction and a branch's first reliable node: a circular
    fillet in the corner where the branch axis comes nearest its parent's (the thickest
    other branch), straight on either side of it, so the chain leaves the junction along
    the parent and meets its own axis tangentially: a leg that hangs beside a torso curves
    out of the hip instead of cutting the corner (a parabola through that corner cut 0.16
    leg radii inside it), and a tail that curves down from the torso's end leaves along
    the torso, not above it (its axis, fitted on the curve, passes above the hip: 0.4 tail
    radii too high with the hip's foot on it). Without a corner: the straight chord."""
    corner = None
    if axis is not None:
        c, d, pc, pd = axis
        b, w = d @ pd, c - pc
        if abs(b) < 0.99:  # the point of the branch axis nearest the parent's axis
            corner = c + ((b * (pd @ w) - d @ w) / (1.0 - b * b)) * d
        else:  # along it: the junction's foot on the branch axis
            corner = c + ((junction - c) @ d) * d
        if np.linalg.norm(corner - junction) >= np.linalg.norm(first - junction):
            corner = None
    if corner is not None:
        u, v = junction - corner, first - corner
        lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    if corner is None or min(lu, lv) < 1e-12:
        t = np.linspace(0.0, 1.0, 10)[1:-1, None]
        return (1 - t) * junction + t * first
    # as wide as the shorter side of the corner allows, the rest straight: a rational
    # quadratic Bezier with the corner as control point
    reach = min(lu, lv)
    a, z = corner + u * (reach / lu), corner + v * (reach / lv)
    weight = np.sqrt(max(0.5 * (1.0 - float(u @ v) / (lu * lv)), 0.0))  # sin of half the corner's angle
    s = np.linspace(0.0, 1.0, 17)[:, None]
    num = (1 - s) ** 2 * a + 2 * s * (1 - s) * weight * corner + s * s * z
    arc = num / ((1 - s) ** 2 + 2 * s * (1 - s) * weight + s * s)
    return arc[int(reach >= lu - 1e-12): len(arc) - int(reach >= lv - 1e-12)]


def collapse_junctions(pos: np.ndarray, rad: np.ndarray, adj: list[set[int]], factor: float) -> None:
    """Junctions joined by a chain shorter than `factor` local radii are one joint: the
    chain is contracted into its first junction, placed at the chain's middle. The local
    radius is the thinner junction's: a fork is as far from a thick body's junction as
    its own size says (a head's fork above a torso's)."""
    changed = True
    while changed:
        changed = False
        for j in range(len(adj)):
            if len(adj[j]) < 3:
                continue
            for nb in list(adj[j]):
                path = _walk(adj, j, nb)
                other = path[-1]
                if other == j or len(adj[other]) < 3:
                    continue
                if _length(pos, path) >= factor * min(rad[j], rad[other]):
                    continue
                pos[j] = pos[path].mean(axis=0)
                rad[j] = max(rad[j], rad[other])
                for p in path[1:]:
                    for q in list(adj[p]):
                        adj[q].discard(p)
                        if q != j and q not in path:
                            adj[q].add(j)
                            adj[j].add(q)
                    adj[p].clear()
                adj[j].discard(j)
                changed = True
                break
            if changed:
                break


def chains(adj: list[set[int]]) -> list[list[int]]:
    """The tree cut at every node whose degree is not 2, each chain once."""
    seen: set[tuple[int, int]] = set()
    out = []
    for s in range(len(adj)):
        if len(adj[s]) in (0, 2):
            continue
        for nb in adj[s]:
            if (s, nb) in seen:
                continue
            path = _walk(adj, s, nb)
            seen.add((path[-1], path[-2]))
            seen.add((s, nb))
            out.append(path)
    return out


def node_axes(nodes: np.ndarray, edges: np.ndarray) -> np.ndarray:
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


# ----------------------------------------------------------------------------- chains


def _arc(p: np.ndarray) -> np.ndarray:
    """Arc length from the first point of a polyline to each of its points."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _resample(p: np.ndarray, r: np.ndarray, step: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    s = _arc(p)
    total = s[-1]
    n = max(int(np.ceil(total / max(float(np.mean(step)), 1e-12))), 1)
    t = np.linspace(0.0, total, n + 1)
    return (np.stack([np.interp(t, s, p[:, i]) for i in range(3)], axis=1), np.interp(t, s, r))


def _smooth(p: np.ndarray, passes: int) -> np.ndarray:
    """Taubin smoothing (a shrinking and an inflating pass): removes the zig-zag of the
    scatter without pulling bends inwards the way plain Laplacian passes do."""
    p = p.copy()
    for _ in range(passes):
        for factor in (0.5, -0.53):
            p[1:-1] += factor * (0.5 * (p[:-2] + p[2:]) - p[1:-1])
    return p


def _recentre(p: np.ndarray, r: np.ndarray, centres: np.ndarray, normals: np.ndarray, grid: Grid,
              reach: float, stay: np.ndarray) -> np.ndarray:
    """Inner chain points (but those flagged `stay`) moved across the chain to the median
    of the centres of the slices across it within `reach` radii: a node made of a few
    stray slices is a bump the smoothing only spreads."""
    out = p.copy()
    tangent = np.gradient(p, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    ptr, idx = grid.radius(p[1:-1], reach * r[1:-1])
    for i in range(1, len(p) - 1):
        if stay[i]:
            continue
        mine = idx[ptr[i - 1]:ptr[i]]
        mine = mine[np.abs(normals[mine] @ tangent[i]) >= ACROSS]
        near = centres[mine]
        if len(near) < 3:
            continue
        shift = np.median(near - p[i], axis=0)
        out[i] = p[i] + shift - (shift @ tangent[i]) * tangent[i]
    return out


def _unreliable_end(q: np.ndarray, node_axis: np.ndarray, r: float) -> float:
    """How much of a chain's end (arc length from its end node q[0]) to drop before the
    tip is extended: up to its first node whose slices run across the chain (their axis
    within TIP_ANGLE of the chain's direction over the next half radius) and beyond which
    the chain runs on ahead (every later node within TIP_ANGLE of that direction); at
    least TRIM_MIN and at most TRIM radii. A flat end's last slices follow a bend to the
    end (a muzzle turning down); a rounded or open end's are tilted across it, their
    nodes curl."""
    s = _arc(q)
    cone = np.cos(np.radians(TIP_ANGLE))
    for i in np.flatnonzero(s <= TRIM * r):
        ahead = np.flatnonzero(s >= s[i] + 0.5 * r)
        if not len(ahead):
            break
        d = q[i] - q[ahead[0]]
        d /= max(np.linalg.norm(d), 1e-12)
        if abs(float(node_axis[i] @ d)) < cone:
            continue
        rel = q[:i] - q[i]
        if np.all(rel @ d >= cone * np.linalg.norm(rel, axis=1)):
            return max(float(s[i]), TRIM_MIN * r)
    return TRIM * r


def _tip(points: np.ndarray, tip: np.ndarray, inner: np.ndarray, r: float) -> np.ndarray:
    """Where the shape ends beyond `tip`, along the direction `inner` -> `tip`, centred on
    the points at that end."""
    d = tip - inner
    d /= max(np.linalg.norm(d), 1e-12)
    rel = points - tip
    along = rel @ d
    lateral = np.linalg.norm(rel - along[:, None] * d, axis=1)
    near = (along > -r) & (lateral < 1.5 * r) & (along < 3.0 * r)
    if not near.any():
        return tip
    reach = float(np.percentile(along[near], 99.5))
    end = tip + max(reach, 0.0) * d
    # across the direction, the tip sits in the middle of the shape's last TIP_BAND radii:
    # a direction a little off (a curved muzzle) would otherwise end on the cap's rim
    band = near & (along >= reach - TIP_BAND * r)
    if band.sum() >= 3:
        end += (rel[band] - along[band][:, None] * d).mean(axis=0)
    return end


def _through_scan(pos: np.ndarray, rad: np.ndarray, pairs: np.ndarray, grid: Grid) -> np.ndarray:
    """Which bridges `pairs` run through the scan (`grid` holds its points), per SURROUND."""
    if not len(pairs):
        return np.zeros(0, bool)
    a, b = pairs[:, 0], pairs[:, 1]
    d = pos[b] - pos[a]
    length = np.linalg.norm(d, axis=1)
    d /= np.maximum(length, 1e-300)[:, None]
    thin, thick = np.minimum(rad[a], rad[b]), np.maximum(rad[a], rad[b])
    steps = np.maximum(1, np.ceil(length / thin).astype(np.int64))  # way points at most a radius apart
    bridge = np.repeat(np.arange(len(pairs)), steps)
    first = np.concatenate([[0], np.cumsum(steps)[:-1]])
    t = (np.arange(len(bridge)) - first[bridge] + 0.5) / steps[bridge]
    way = pos[a[bridge]] + (t * length[bridge])[:, None] * d[bridge]
    ptr, idx = grid.radius(way, INSIDE * thick[bridge])
    w = csr_rows(ptr)
    rel = grid.points[idx] - way[w]
    dw = d[bridge[w]]
    off = np.einsum("ij,ij->i", rel, dw)
    in_slab = np.abs(off) <= 0.5 * thin[bridge[w]]
    flat = rel - off[:, None] * dw
    u, v = frame(d)
    x = np.einsum("ij,ij->i", flat, u[bridge[w]])
    y = np.einsum("ij,ij->i", flat, v[bridge[w]])
    quadrant = (x >= 0).astype(np.int64) * 2 + (y >= 0)
    seen = np.zeros((len(way), 4), bool)
    seen[w[in_slab], quadrant[in_slab]] = True
    inside = seen.sum(axis=1) >= SURROUND
    return np.bincount(bridge, weights=~inside, minlength=len(pairs)) == 0


def _from_an_end(pos: np.ndarray, rad: np.ndarray, edges: np.ndarray, pairs: np.ndarray, prune: float) -> np.ndarray:
    """Which bridges `pairs` leave from where a part stops: the end of a chain of `edges`
    (the tree so far) once its twigs are pruned (`prune`, as the final tree's are), or a
    node no edge reached. A gap is crossed from a part's end; two nodes inside their
    chains, or a twig's tip, belong to parts side by side (two legs halfway down, where
    oblique slices lean towards the other leg and the way between them catches both legs'
    walls)."""
    if not len(pairs):
        return np.zeros(0, bool)
    adj = _adjacency(len(pos), edges)
    prune_twigs(pos, rad, adj, prune)
    end = np.array([len(s) == 1 for s in adj]) | (np.bincount(edges.ravel(), minlength=len(pos)) == 0)
    return end[pairs].any(axis=1)


def _slice_axes(slice_normal: np.ndarray, node_of: np.ndarray, count: int) -> np.ndarray:
    """Each node's axis: the principal direction of its slices' (unsigned) plane normals."""
    outer = np.zeros((count, 3, 3))
    np.add.at(outer, node_of, slice_normal[:, :, None] * slice_normal[:, None, :])
    return np.linalg.eigh(outer)[1][:, :, -1]


def _bridge_cost(pos: np.ndarray, axis: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Length of each bridge over how well it runs along the axis of one of its nodes: a
    part continuing across a gap is cheap, two parts side by side (two legs, two feet)
    are dear, so a gap is bridged along its own tube when it can be."""
    d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    length = np.linalg.norm(d, axis=1)
    d /= np.maximum(length[:, None], 1e-12)
    a = np.abs(np.einsum("ij,ij->i", d, axis[pairs[:, 0]]))
    b = np.abs(np.einsum("ij,ij->i", d, axis[pairs[:, 1]]))
    return length / np.maximum(np.maximum(a, b), 0.05)


def build_tree(slice_centre: np.ndarray, slice_normal: np.ndarray, slice_radius: np.ndarray,
               slice_level: np.ndarray, spacing: np.ndarray, member_ptr: np.ndarray, member_idx: np.ndarray,
               points: np.ndarray, prune: float, merge: float, smooth: int, check=lambda: None) -> Tree:
    """The whole graph stage. `points` are the level-0 representatives the members index.
    `check()` is called between its steps (it raises to cancel)."""
    pos, rad, node_of = cluster_centres(slice_centre, slice_radius, slice_level, spacing)
    check()
    axis = _slice_axes(slice_normal, node_of, len(pos))
    cand = shared_point_edges(node_of, member_ptr, member_idx)
    # neighbours along a tube are about half a radius apart: a long edge jumps a gap
    length = np.linalg.norm(pos[cand[:, 0]] - pos[cand[:, 1]], axis=1)
    cand = cand[length <= 2.0 * np.maximum(rad[cand[:, 0]], rad[cand[:, 1]])]
    mst = minimum_spanning_forest(pos, cand)
    check()
    # a part whose slices never overlap its neighbour's (the root of a thin tail, where
    # no seed closed; a hole in the scan) would be a tree of its own: bridge the gap where
    # it is short, or where a chain's end points at the part beyond, from where a part
    # stops and through the scan (never across the air between two legs or two feet)
    cgrid = Grid(points, max(float(spacing[0]) * 2.0, 1e-12))
    near = np.vstack([_near_pairs(pos, rad, axis), _end_bridges(pos, rad, axis, mst)])
    part = component_labels(len(pos), mst[:, 0], mst[:, 1])
    near = near[part[near[:, 0]] != part[near[:, 1]]]  # a pair within one part would close a loop
    near = near[_from_an_end(pos, rad, mst, near, prune)]
    near = near[_through_scan(pos, rad, near, cgrid)]
    both = np.vstack([mst, near])
    cost = np.concatenate([np.zeros(len(mst)), _bridge_cost(pos, axis, near)])
    mst = minimum_spanning_forest(pos, both, keep_first=len(mst), weight=cost)
    check()
    far = _long_bridges(pos, rad, axis, mst, cgrid)
    if len(far):
        mst = minimum_spanning_forest(pos, np.vstack([mst, far]), keep_first=len(mst))
    check()
    adj = _adjacency(len(pos), mst)
    prune_twigs(pos, rad, adj, prune)
    collapse_junctions(pos, rad, adj, merge)
    prune_twigs(pos, rad, adj, prune)
    drop_specks(pos, rad, adj)
    check()
    reroute, axes = place_junctions(pos, rad, adj, cgrid)
    check()

    # rebuild as resampled, smoothed chains; key nodes (ends, junctions) are shared
    key_id: dict[int, int] = {}
    out_p: list[np.ndarray] = []
    out_r: list[float] = []
    out_e: list[tuple[int, int]] = []

    def key(n: int, p: np.ndarray, r: float) -> int:
        if n not in key_id:
            key_id[n] = len(out_p)
            out_p.append(p)
            out_r.append(r)
        return key_id[n]

    sgrid = Grid(slice_centre, max(float(np.median(slice_radius)), 1e-12))
    for path in chains(adj):
        # nodes within a re-placed junction's reach are scatter: the chain runs from the
        # junction to its first node beyond, joining that branch's axis smoothly
        p, r = pos[path].copy(), rad[path].copy()
        drawn = []  # junctions whose join here follows the branch's axis
        for end in (0, -1):
            j = path[end]
            if j not in reroute or len(p) < 3:
                continue
            if end == -1:
                p, r = p[::-1], r[::-1]
            far = np.flatnonzero(np.linalg.norm(p[1:-1] - p[0], axis=1) >= reroute[j])
            first = 1 + (int(far[0]) if len(far) else len(p) - 2)
            lines = axes.get((j, path[1] if end == 0 else path[-2]))
            if lines is not None:
                drawn.append(j)
                if lines[4]:
                    # a straight branch's nodes just beyond the reach still lean towards the
                    # parent (a leg's top, in the torso's wall): eased onto its axis
                    # (never the chain's far end: a junction shared with other chains)
                    c, d, near = lines[0], lines[1], p[first:-1]
                    dist = np.linalg.norm(near - p[0], axis=1)
                    wgt = np.clip((BLEND * reroute[j] - dist) / ((BLEND - 1.0) * reroute[j]), 0.0, 1.0)[:, None]
                    near += wgt * (c + ((near - c) @ d)[:, None] * d - near)
            bend = _join_axis(p[0], p[first], None if lines is None else lines[:4])
            p = np.vstack([p[:1], bend, p[first:]])
            r = np.concatenate([r[:1], np.interp(np.linspace(0, 1, len(bend) + 2)[1:-1], [0, 1], [r[0], r[first]]),
                                r[first:]])
            if end == -1:
                p, r = p[::-1], r[::-1]
        step = 0.5 * r.mean()
        p, r = _resample(p, r, step)
        for end in (0, -1):
            n = path[0] if end == 0 else path[-1]
            if len(adj[n]) != 1 or len(p) < 3:
                continue
            # slices near a tip may no longer be cross-sections: trim those, then extend
            raw = path if end == 0 else path[::-1]
            cut = _unreliable_end(pos[raw], axis[raw], float(rad[n]))
            s = _arc(p)
            if end == -1:
                s = s[-1] - s
            keep = s >= min(cut, 0.3 * s.max())
            if keep.sum() >= 2:
                p, r = p[keep], r[keep]
            tip = p[end]
            inner = p[1] if end == 0 else p[-2]
            back = p[min(3, len(p) - 1)] if end == 0 else p[max(-4, -len(p))]
            near_i = cgrid.radius(tip[None], 3.5 * r[end])[1]
            new_tip = _tip(points[near_i], tip, back if np.linalg.norm(tip - back) > 0 else inner, float(r[end]))
            if end == 0:
                p = np.vstack([new_tip, p])
                r = np.concatenate([[r[0]], r])
            else:
                p = np.vstack([p, new_tip])
                r = np.concatenate([r, [r[-1]]])
        if len(p) > 2:
            # a join drawn along the branch's axis stays as drawn: no slice there is a
            # cross-section of the branch (a tail's join would rise to the torso's end
            # caps); a plain chord (no axis fitted: too few nodes beyond the junction's
            # reach) takes what the slices say
            joined = np.zeros(len(p), bool)
            for j in drawn:
                joined |= np.linalg.norm(p - pos[j], axis=1) < reroute[j]
            p = _recentre(p, r, slice_centre, slice_normal, sgrid, RECENTRE, joined)
        p = _smooth(p, smooth) if len(p) > 2 else p
        p, r = _resample(p, r, step)
        a = key(path[0], p[0], float(r[0]))
        b = key(path[-1], p[-1], float(r[-1]))
        if len(adj[path[0]]) == 1:
            out_p[a] = p[0]
        if len(adj[path[-1]]) == 1:
            out_p[b] = p[-1]
        prev = a
        for i in range(1, len(p) - 1):
            out_p.append(p[i])
            out_r.append(float(r[i]))
            out_e.append((prev, len(out_p) - 1))
            prev = len(out_p) - 1
        out_e.append((prev, b))
    if not out_p:  # a single cluster: one node
        return Tree(pos[:1], np.zeros((0, 2), np.int64), rad[:1])
    return Tree(np.array(out_p), np.array(out_e, np.int64).reshape(-1, 2), np.array(out_r))

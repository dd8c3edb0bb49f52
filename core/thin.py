"""Parts too thin for a ring: followed along the points' own line.

Where the scan is sampled too coarsely for a slab to hold a ring (a tree's twigs in a
lidar scan, a neuron's cables, a sparse tail) no cutting plane resolves and the slice
skeleton stops. The points there still line up along the part. They are followed the way
tree-scan tools follow branches: over a neighbour graph of the points (level 0 before a
noisy scan's averaging, core/levels.Fine: averaging would pull a twig back into its
branch, and the pieces' centroids average the noise themselves), the geodesic
distance from where the slice skeleton ends (or from one end of a part it never reached)
is cut into bands BAND spacings wide; each connected piece of a band is a node at its
points' centroid (the middle of the part there, for a ring of surface points and for a
line of them alike), and pieces of consecutive bands that touch are joined. A fork shows
as a band that falls into two pieces. A cable (a part whose pieces are nearly all within
CABLE spacings: a neuron's cable, a twig, no ring at this sampling) is cut again into
bands CABLE_BAND wide, as thin as the sampling, so that a short end twig forks off
before the band it leaves from closes over it; a leaf or a wing keeps the slab-thick
bands (one spacing would break its strips into a scribble of forks). A cable's piece
should be a ring across it; where the front reached the cable from the side (a neighbour
link from a denser part beside it, a bundle of neuron cables) a band runs along the
cable instead, a strip whose centroid sits beside the cable: such strips are cut into
lengths of one band (STRIP).

Only points farther from the slice skeleton than COVERED of its local radius (plus
COVERED_SPACINGS spacings) are followed, on a slice's ring or not (a slice the tree left
out, in junction scatter or on a pruned twig, explains none of its points); a run
shorter than MIN_BANDS bands or than LONG times the half-width of its widest piece (a
ring's radius, half a strip's length across a sheet: a flap as long as it is wide, an
elephant's ear, is no part: its bands fork all over it), or with fewer than MIN_POINTS
points, is no part, and neither is one that never gets farther than PATCH local radii
from the slice skeleton: a patch of the body the skeleton runs through, whose slices did not close
(the camel's rump and humps, scanned from one side: 2.5 radii out at most, followed a tangle of 21 forks
over its surface; a run on the noisy horse, 1.9), not a part that grows out of it (a
twig, a leaf, a finger, a cable: 3-375 radii out on the real scans; one neuron run of 46
points, 2.7, is dropped). Every band piece is also a slice of the
result (centre, radius, its points), so binding sees these parts like any other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .graph import _adjacency, component_labels, minimum_spanning_forest, node_axes, prune_twigs
from .neighbours import Grid, run_positions

BAND = 1.5  # band width of the geodesic distance, in level-0 spacings: as thick as a cutting slab
NEIGHBOURS = 8  # the neighbour graph links each point to this many nearest ...
GAP = 4.0  # ... and a clump of them to another clump up to this many spacings away
COVERED = 1.0  # a point within this many local radii of the slice skeleton is covered ...
COVERED_SPACINGS = 2.0  # ... plus this many spacings
MIN_POINTS = 12  # a run of uncovered points smaller than this is no part
MIN_BANDS = 3  # ... and so is one shorter than this many bands
LONG = 3.0  # ... or than this many times its widest piece's half-width (see _half_width)
PATCH = 3.0  # ... or one that stays within this many local radii of the slice skeleton
TWIG = 2.0  # a twig shorter than this many (fork radius + band) is scatter, pruned
CABLE = 2.5  # a part whose pieces are (nine in ten) at most this many spacings in radius is a cable ...
CABLE_BAND = 1.0  # ... cut into bands this many spacings wide
STRIP = 2.0  # a cable piece spread along one axis this many times more than across is a strip along it
_BATCH = 10_000  # points per neighbour query between cancel polls


@dataclass(frozen=True)
class ThinParts:
    nodes: np.ndarray  # (T,3) band-piece centroids
    radius: np.ndarray  # (T,)
    normal: np.ndarray  # (T,3) the part's direction at each piece
    edges: np.ndarray  # (E,2) among the new nodes (indices 0..T-1)
    attach: np.ndarray  # (A,2) (new node, node of the slice skeleton) joins
    member_ptr: np.ndarray  # (T+1,) level-0 points of each piece, CSR
    member_idx: np.ndarray


def _geodesic(n: int, u: np.ndarray, v: np.ndarray, w: np.ndarray, source: np.ndarray) -> np.ndarray:
    """Shortest-path length from the nearest of `source` over the symmetric edges (u, v, w),
    by label-correcting sweeps (each a vectorised relaxation of the edges leaving the
    points whose distance just fell)."""
    dist = np.full(n, np.inf)
    dist[source] = 0.0
    order = np.argsort(u, kind="stable")
    u, v, w = u[order], v[order], w[order]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(u, minlength=n))])
    active = np.unique(source)
    while len(active):
        at = run_positions(ptr[active], ptr[active + 1] - ptr[active])
        cand = dist[u[at]] + w[at]
        target = v[at]
        before = dist[target]
        np.minimum.at(dist, target, cand)
        active = np.unique(target[dist[target] < before])
    return dist


def _least_per_group(group: np.ndarray, value: np.ndarray) -> np.ndarray:
    """For each group (in sorted order), the index of its smallest `value` (the first such
    on ties). `group` must not be empty."""
    order = np.lexsort((value, group))
    return order[np.r_[True, group[order[1:]] != group[order[:-1]]]]


def _graph(points: np.ndarray, spacing: float, check=lambda: None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Symmetric edges (u, v, length): each point to its NEIGHBOURS nearest (no length
    bound: a sparse or noisy stretch stays linked to its part), and a clump whose nearest
    all lie within it (a tuft of leaves, a stretch of cable between two gaps in the scan)
    to the nearest point of another clump up to GAP spacings away."""
    grid = Grid(points, 2.0 * spacing)
    idx = np.empty((len(points), NEIGHBOURS + 1), np.int64)
    dist = np.empty((len(points), NEIGHBOURS + 1))
    for lo in range(0, len(points), _BATCH):
        check()
        idx[lo:lo + _BATCH], dist[lo:lo + _BATCH] = grid.knn(points[lo:lo + _BATCH], NEIGHBOURS + 1)
    check()
    u = np.repeat(np.arange(len(points)), idx.shape[1] - 1)
    v, w = idx[:, 1:].ravel(), dist[:, 1:].ravel()
    for _ in range(2):
        lab = component_labels(len(points), u, v)
        size = np.bincount(lab, minlength=len(points))
        small = np.flatnonzero(size[lab] < size.max())
        if not len(small):
            break
        ptr, near = grid.radius(points[small], GAP * spacing)
        rows = np.repeat(small, np.diff(ptr))
        other = lab[near] != lab[rows]
        rows, near = rows[other], near[other]
        if not len(rows):
            break
        d = np.linalg.norm(points[near] - points[rows], axis=1)
        # per clump, its one shortest link out
        first = _least_per_group(lab[rows], d)
        u, v, w = np.append(u, rows[first]), np.append(v, near[first]), np.append(w, d[first])
    return np.concatenate([u, v]), np.concatenate([v, u]), np.concatenate([w, w])


def uncovered(points: np.ndarray, spacing: float, nodes: np.ndarray, edges: np.ndarray,
              radius: np.ndarray, check=lambda: None) -> tuple[np.ndarray, np.ndarray]:
    """Which points lie farther from the skeleton (its edges, sampled every half spacing)
    than COVERED local radii plus COVERED_SPACINGS spacings, out of its reach, and every
    point's distance from it in its local radii (inf without a skeleton). `check()` is
    called between batches of points (it raises to cancel)."""
    if not len(nodes):
        return np.ones(len(points), bool), np.full(len(points), np.inf)
    samples, rad = [nodes], [radius]
    if len(edges):
        a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
        steps = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / (0.5 * spacing)).astype(np.int64), 1)
        e = np.repeat(np.arange(len(edges)), steps)
        t = (np.arange(len(e)) - np.repeat(np.cumsum(steps) - steps, steps)) / np.repeat(steps, steps)
        samples.append(a[e] + t[:, None] * (b[e] - a[e]))
        rad.append((1 - t) * radius[edges[e, 0]] + t * radius[edges[e, 1]])
    samples, rad = np.concatenate(samples), np.concatenate(rad)
    # cells about a radius wide: most points lie a radius or so from the skeleton
    grid = Grid(samples, max(float(np.median(radius)), spacing))
    out = np.empty(len(points), bool)
    depth = np.empty(len(points))
    for lo in range(0, len(points), _BATCH):
        check()
        near, dist = grid.knn(points[lo:lo + _BATCH], 1)
        r = rad[near[:, 0]]
        out[lo:lo + _BATCH] = dist[:, 0] > COVERED * r + COVERED_SPACINGS * spacing
        depth[lo:lo + _BATCH] = dist[:, 0] / r
    return out, depth


def follow_thin(points: np.ndarray, spacing: float, far: np.ndarray, depth: np.ndarray, nodes: np.ndarray,
                radius: np.ndarray, check=lambda: None) -> ThinParts:
    """The parts of `points` (level-0 points, sampling `spacing`) made of the points `far`
    (out of the slice skeleton's reach, see `uncovered`, whether or not a slice's ring
    holds them: a slice the tree left out explains nothing; `depth`
    is each point's distance from the slice skeleton in its local radii), followed by
    geodesic bands and joined to the skeleton (nodes, radius) where they touch it.
    `check()` is called between the steps (it raises to cancel)."""
    empty = ThinParts(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 2), np.int64),
                      np.zeros((0, 2), np.int64), np.zeros(1, np.int64), np.zeros(0, np.int64))
    if far.sum() < MIN_POINTS:
        return empty
    gu, gv, gw = _graph(points, spacing, check)
    check()
    # the uncovered points' own graph, and where it touches covered points (the roots)
    ids = np.flatnonzero(far)
    local = np.full(len(points), -1)
    local[ids] = np.arange(len(ids))
    inner = far[gu] & far[gv]
    u, v, w = local[gu[inner]], local[gv[inner]], gw[inner]
    border = np.zeros(len(ids), bool)
    border[local[gu[far[gu] & ~far[gv]]]] = True
    part = component_labels(len(ids), u, v)
    check()
    # a part that touches no covered point starts at one of its ends: the point farthest
    # (geodesically) from any of its points
    roots = border.copy()
    loose = np.setdiff1d(np.unique(part), np.unique(part[border]))
    if len(loose):
        first = np.unique(part, return_index=True)[1]
        d0 = _geodesic(len(ids), u, v, w, first[np.isin(part[first], loose)])
        d0[~np.isin(part, loose) | ~np.isfinite(d0)] = -1.0
        firsts = _least_per_group(part, -d0)
        roots[firsts[np.isin(part[firsts], loose)]] = True
        check()
    dist = _geodesic(len(ids), u, v, w, np.flatnonzero(roots))
    check()
    dist[~np.isfinite(dist)] = 0.0  # every part has a root; kept safe all the same
    at = points[ids]
    width_of = np.full(len(ids), BAND * spacing)  # each point's band width, by its part
    band, piece, count, centre, rad = _bands(at, dist, width_of, u, v, spacing)
    # a cable (nine in ten of its pieces within CABLE spacings of their centre: a line of
    # points or a tube too narrow for a ring, not a strip across a sheet) is cut again into
    # bands as thin as the sampling: its end twigs fork off within a wider band
    cable = _cables(rad, piece, part, spacing)
    if cable.any():
        width_of = np.where(cable[part], CABLE_BAND * spacing, width_of)
        band, piece, count, centre, rad = _bands(at, dist, width_of, u, v, spacing)
    # a part must be longer than it is wide (its widest band piece across), and hold MIN_POINTS
    width = np.zeros(len(ids))
    np.maximum.at(width, part, np.maximum(_half_width(at, piece, centre), 0.5 * spacing)[piece])
    length = np.zeros(len(ids))
    np.maximum.at(length, part, dist)
    if cable.any():
        # where the front reached a cable from the side, a band runs along it: cut
        piece, count, centre, rad = _split_strips(at, piece, centre, cable[part], spacing)
    n_pieces = len(count)
    check()
    piece_part = np.zeros(n_pieces, np.int64)
    piece_part[piece] = part
    size = np.bincount(part, minlength=len(ids))
    deepest = np.zeros(len(ids))
    np.maximum.at(deepest, part, depth[ids])
    good = ((size >= MIN_POINTS) & (length >= np.maximum(MIN_BANDS * BAND * spacing, LONG * width))
            & (deepest > PATCH))[piece_part]
    # pieces of successive bands that touch are joined; the tree of that graph by length
    # (a link across a gap may skip a band; the cut lengths of one strip touch within it)
    step = ((band[v] > band[u]) | ((band[v] == band[u]) & (piece[u] < piece[v]))) & good[piece[u]] & good[piece[v]]
    pairs = np.unique(np.stack([piece[u[step]], piece[v[step]]], axis=1), axis=0)
    pairs = minimum_spanning_forest(centre, pairs) if len(pairs) else pairs.reshape(-1, 2)
    check()
    piece_width = np.zeros(n_pieces)
    piece_width[piece] = width_of
    pairs = _prune(centre, rad + piece_width, pairs)
    check()
    centre = _smooth(centre, pairs)
    # the first band of a part that grew from the slice skeleton joins its nearest node
    attach = np.zeros((0, 2), np.int64)
    root_pieces = np.unique(piece[border & good[piece]])
    if len(nodes) and len(root_pieces):
        near = Grid(nodes, max(float(np.median(radius)), spacing)).knn(centre[root_pieces], 1)[0][:, 0]
        attach = np.stack([root_pieces, near], axis=1).astype(np.int64)
    used = np.zeros(n_pieces, bool)
    used[pairs.ravel()] = True  # a piece left with no edge is no part
    attach = attach[used[attach[:, 0]]]
    if not used.any():
        return empty
    pairs, attach = _rejoin(centre, pairs, attach, used, piece_part, np.unique(part[border]), nodes, spacing)
    normal = node_axes(centre, pairs)
    new = np.cumsum(used) - 1
    members = ids[np.argsort(piece, kind="stable")]
    keep_p = np.flatnonzero(used)
    m_counts = count[keep_p]
    m_idx = members[run_positions(np.cumsum(count)[keep_p] - m_counts, m_counts)]
    return ThinParts(centre[keep_p], rad[keep_p], normal[keep_p], new[pairs].reshape(-1, 2),
                     np.stack([new[attach[:, 0]], attach[:, 1]], axis=1).reshape(-1, 2),
                     np.concatenate([[0], np.cumsum(m_counts)]), m_idx.astype(np.int64))


def _rejoin(centre: np.ndarray, pairs: np.ndarray, attach: np.ndarray, used: np.ndarray, piece_part: np.ndarray,
            rooted: np.ndarray, nodes: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """A run of pieces cut off from where its part grew from the slice skeleton (the band
    links broke between two thin bands, or its root piece was pruned) joins at its piece
    nearest to the skeleton grown so far (a joined piece or a slice-skeleton node): one
    part of the scan stays one tree. A part that never touched the skeleton (not in
    `rooted`, an island) stays apart."""
    comp = component_labels(len(centre), pairs[:, 0], pairs[:, 1])
    joined = used & np.isin(comp, comp[attach[:, 0]])
    orphan = np.flatnonzero(used & ~joined & np.isin(piece_part, rooted))
    if not len(orphan):
        return pairs, attach
    to_piece = np.flatnonzero(joined)
    targets = np.vstack([centre[to_piece], nodes])
    if not len(targets):
        return pairs, attach
    near, dist = Grid(targets, 2.0 * spacing).knn(centre[orphan], 1)
    near, dist = near[:, 0], dist[:, 0]
    # per run, its one piece nearest to a target
    first = _least_per_group(comp[orphan], dist)
    a, b = orphan[first], near[first]
    onto_piece = b < len(to_piece)
    pairs = np.vstack([pairs, np.stack([a[onto_piece], to_piece[b[onto_piece]]], axis=1)])
    attach = np.vstack([attach, np.stack([a[~onto_piece], b[~onto_piece] - len(to_piece)], axis=1)])
    return pairs.astype(np.int64), attach.astype(np.int64)


def _cables(rad: np.ndarray, piece: np.ndarray, part: np.ndarray, spacing: float) -> np.ndarray:
    """Which parts (by part label) are cables: nine in ten of their pieces (radii `rad`,
    `piece` and `part` of every point) are at most CABLE spacings in radius. A tube that
    narrow holds fewer than some 16 points round, no ring the planes resolve; a leaf's,
    a wing's or a fold's bands are strips many spacings long."""
    piece_part = np.zeros(len(rad), np.int64)
    piece_part[piece] = part
    has = np.bincount(piece_part, minlength=len(part)) > 0
    return has & (_nine_in_ten(rad, piece_part, len(part)) <= CABLE * spacing)


def _nine_in_ten(value: np.ndarray, group: np.ndarray, n: int) -> np.ndarray:
    """(n,) per group 0..n-1, the value nine in ten of its members are at most (0 for an
    empty group)."""
    order = np.lexsort((value, group))
    per = np.bincount(group, minlength=n)
    start = np.concatenate([[0], np.cumsum(per)[:-1]])
    has = per > 0
    out = np.zeros(n)
    out[has] = value[order[start[has] + np.floor(0.9 * (per[has] - 1)).astype(np.int64)]]
    return out


def _bands(at: np.ndarray, dist: np.ndarray, width: np.ndarray, u: np.ndarray, v: np.ndarray, spacing: float):
    """The geodesic distance `dist` cut into bands `width` wide (per point), and the
    pieces: connected within one band (edges u-v): band, piece of every point, and each
    piece's point count, centroid and mean radius (at least half a spacing)."""
    band = np.floor(dist / width).astype(np.int64)
    same = band[u] == band[v]
    _, piece = np.unique(component_labels(len(at), u[same], v[same]), return_inverse=True)
    piece = piece.ravel()
    return (band, piece, *_pieces(at, piece, spacing))


def _pieces(at: np.ndarray, piece: np.ndarray, spacing: float):
    """Each piece's point count, centroid and mean radius (at least half a spacing)."""
    n_pieces = int(piece.max()) + 1
    count = np.bincount(piece, minlength=n_pieces)
    centre = np.zeros((n_pieces, 3))
    np.add.at(centre, piece, at)
    centre /= count[:, None]
    rad = np.bincount(piece, weights=np.linalg.norm(at - centre[piece], axis=1), minlength=n_pieces) / count
    return count, centre, np.maximum(rad, 0.5 * spacing)


def _half_width(at: np.ndarray, piece: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Each piece's half-width: nine in ten of its points lie within this distance of
    its centroid. A ring's radius, as its mean distance is; half the length of a strip
    across a sheet, twice its mean distance (which would let a flap as long as it is wide
    pass for a part)."""
    return _nine_in_ten(np.linalg.norm(at - centre[piece], axis=1), piece, len(centre))


def _split_strips(at: np.ndarray, piece: np.ndarray, centre: np.ndarray, in_cable: np.ndarray, spacing: float):
    """Cable pieces (`in_cable`, per point) that are strips along their cable, cut into
    lengths of one cable band. A piece of a cable should be a ring across it; where the
    geodesic front reached the cable from the side (over a neighbour link from a denser
    part beside it, a bundle of neuron cables), one band runs along the cable instead,
    and its centroid sits beside the cable's middle. Such a piece is elongated (its
    points spread STRIP times more along one axis than across it) and longer than a
    band: cut along that axis, each length lies on the cable. `centre`: the pieces'
    centroids. Returns the new piece of every point and each piece's count, centroid and
    radius."""
    n = len(centre)
    rel = at - centre[piece]
    cov = np.zeros((n, 3, 3))
    np.add.at(cov, piece, rel[:, :, None] * rel[:, None, :])
    spread, axes = np.linalg.eigh(cov)
    t = np.einsum("ij,ij->i", rel, axes[piece, :, 2])
    lo = np.full(n, np.inf)
    np.minimum.at(lo, piece, t)
    hi = np.full(n, -np.inf)
    np.maximum.at(hi, piece, t)
    length = CABLE_BAND * spacing
    strip = (spread[:, 2] > STRIP**2 * spread[:, 1]) & (hi - lo > length)
    cut = np.where(in_cable & strip[piece], np.floor((t - lo[piece]) / length), 0).astype(np.int64)
    _, piece = np.unique(piece * (int(cut.max()) + 1) + cut, return_inverse=True)
    piece = piece.ravel()
    return (piece, *_pieces(at, piece, spacing))


def _prune(centre: np.ndarray, reach: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Twigs shorter than TWIG times (their fork piece's radius plus a band) are band
    scatter (a bump, a leaf, a noise speck): removed, the shortest first, as the slice
    skeleton's twigs are (and, like those, kept when thin enough to stick out of the
    fork's piece: core/graph.PROTRUDE)."""
    if not len(pairs):
        return pairs
    adj = _adjacency(len(centre), pairs)
    prune_twigs(centre, reach, adj, TWIG)
    out = np.array([(a, b) for a in range(len(adj)) for b in adj[a] if a < b], np.int64)
    return out.reshape(-1, 2)


def _smooth(centre: np.ndarray, pairs: np.ndarray, passes: int = 3) -> np.ndarray:
    """Pieces along a run (two neighbours) moved halfway to their neighbours' mean, a few
    times: the band centroids zig-zag by a fraction of a spacing."""
    deg = np.bincount(pairs.ravel(), minlength=len(centre))
    inner = deg == 2
    p = centre.copy()
    for _ in range(passes):
        total = np.zeros_like(p)
        np.add.at(total, pairs[:, 0], p[pairs[:, 1]])
        np.add.at(total, pairs[:, 1], p[pairs[:, 0]])
        p[inner] = 0.5 * p[inner] + 0.25 * total[inner]
    return p

# SPDX-License-Identifier: GPL-3.0-or-later
"""Slice memberships + bones -> per-point bone weights (at most 4 influences).

Three steps, all vectorised over all points:

1. Slices choose the bones. Each slice votes for the deforming bones nearest its
   centre (every bone within VOTE slice radii of the nearest one, smoothly less); a
   point sums the votes of the slices it belongs to, and its (up to 4) best-voted bones
   are its candidates. Because a slice is the connected cross-section through its seed,
   a point of one leg gets the bone of the leg beside it only through a stray slice
   across both (a torso ring running into both legs' tops); such small shares fall
   under MIN_WEIGHT and are dropped.
2. The point's own place sets the shares: full weight for the candidate it lies
   alongside, falling linearly to zero `blend` of its slice radius past that bone's end
   (`_blend_along`; of NEAREST_BONE x its distance to the bone where that is less),
   scaled down for a candidate with a small share of the point's votes (VOTE_SHARE).
   Across a joint of a tube the weights cross over within `blend` r either side of the
   joint plane, exactly, whatever the tilt of the slices: points farther than that move
   rigidly with their bone.
3. The weights are averaged over each point's 8 nearest, twice (`_smoothed`; on a
   sample of at most SMOOTH_POINTS, the rest taking their nearest sample point's), so
   that where the candidates change from one point to the next (their slices differ) the
   skin folds instead of creasing. A 60 degree bend is rigid beyond one radius and folds
   without tearing (tests/blender/test_rig.py measures both, and the ±15% bone distance).

Binding needs only the stored slices and the current bones, never the skeleton nodes, so
"Rebind" after an artist has moved, added or deleted bones is the same call with the new
bone list.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bones import Bones
from .errors import SliceRigError
from .levels import sample_spacing
from .neighbours import Grid, run_positions

INFLUENCES = 4  # per point; what glTF and game engines accept
BLEND = 0.4  # half-width of the blend across a joint, in the point's mean slice radius
VOTE = 1.2  # a slice nominates every bone within this many of its radii of the nearest one
NEAREST_BONE = 1.5  # ... or over this many times the point's distance to its nearest candidate, if less
# A candidate's share falls to 0 where it has under 15% of the point's slice votes (full
# from 30%): the belly behind a leg's first bone, which runs inside the torso from the
# spine junction, lies as near that bone as the spine, and the few junction slices that
# nominate the leg there would give it half the belly (0.76 r off rigid in a leg swing).
VOTE_SHARE = (0.15, 0.3)
SMOOTH_PASSES = 2  # the weights are then averaged over each point and its 8 nearest, twice:
SMOOTH_NEIGHBOURS = 8  # where the candidates change from point to point the skin would crease
SMOOTH_POINTS = 50_000  # ... on a random sample of at most this many points
MIN_WEIGHT = 0.03  # smaller shares are dropped (as Clean Vertex Group Weights would): they only
# clutter the vertex groups, and a stray share from a slice across two legs would drag a point
_CHUNK = 1 << 22  # elements of the largest temporary (rows x bones)


@dataclass(frozen=True, eq=False)
class Weights:
    """Bone weights of every input point: rows sum to 1, slots sorted by weight."""

    bone: np.ndarray  # (N,4) int32 bone index into Bones; the row's main bone where weight is 0
    weight: np.ndarray  # (N,4) float32
    fallback: int  # points no slice reached, weighted 1 to the nearest bone


def bind_weights(points: np.ndarray, point_group: np.ndarray, group_ptr: np.ndarray, group_idx: np.ndarray,
                 slice_centre: np.ndarray, slice_radius: np.ndarray, bones: Bones, blend: float = BLEND) -> Weights:
    """Weights of points (N,3) from their slices (point i is in the slices of group
    g = point_group[i]: group_idx[group_ptr[g]:group_ptr[g+1]], indices into the S
    slices) and the slices' centres (S,3) and radii (S,). Reads only bones.head,
    bones.tail and bones.deform."""
    p, group, ptr, idx, centre, radius = _check(points, point_group, group_ptr, group_idx, slice_centre,
                                                slice_radius)
    if not (np.isfinite(blend) and blend > 0):
        raise SliceRigError(f"The joint blend must be a positive number of radii; got {blend}.")
    deform = np.flatnonzero(np.asarray(bones.deform, bool))
    if len(deform) == 0:
        raise SliceRigError("No bone deforms, so there is nothing to bind to. Enable Deform on at least one bone.")
    head = np.asarray(bones.head, np.float64)[deform]
    tail = np.asarray(bones.tail, np.float64)[deform]
    if not (np.all(np.isfinite(head)) and np.all(np.isfinite(tail))):
        raise SliceRigError("Some bones have NaN or infinite coordinates; fix or delete them and bind again.")

    vote_bone, vote_weight = _slice_votes(centre, radius, head, tail, VOTE)
    split = vote_weight[:, 1] > 0  # slices near a joint
    n, b = len(p), len(head)
    out_bone = np.zeros((n, INFLUENCES), np.int32)  # (n,4) per point: int32 keeps 5M points light
    out_weight = np.zeros((n, INFLUENCES))
    own_radius = np.zeros(n)  # each point's mean slice radius
    group_counts = np.diff(ptr)
    # both temporaries stay under _CHUNK elements: the tally and the gathered votes
    slices_per_point = float(np.mean(group_counts[group])) if n else 0.0
    per_row = max(b, INFLUENCES * slices_per_point)
    rows_per_chunk = max(1, int(_CHUNK // per_row))
    for start in range(0, n, rows_per_chunk):
        stop = min(n, start + rows_per_chunk)
        counts = group_counts[group[start:stop]]
        if not counts.any():
            continue
        # dense (rows, bones) tally of this chunk's votes: one bincount, no Python per point.
        # Most slices vote for one bone; only the entries of the others gather 4 columns.
        row = np.repeat(np.arange(stop - start), counts)
        s = idx[run_positions(ptr[group[start:stop]], counts)]
        mixed = np.flatnonzero(split[s])
        key = np.concatenate([row * b + vote_bone[s, 0], (row[mixed, None] * b + vote_bone[s[mixed], 1:]).ravel()])
        share = np.concatenate([vote_weight[s, 0], vote_weight[s[mixed], 1:].ravel()])
        tally = np.bincount(key, weights=share, minlength=(stop - start) * b)
        out_bone[start:stop], out_weight[start:stop] = _top(tally.reshape(stop - start, b))
        own_radius[start:stop] = (np.bincount(row, weights=radius[s], minlength=stop - start)
                                  / np.maximum(counts, 1))

    # the candidates' shares from where each point lies along them
    voted = np.flatnonzero(out_weight.sum(axis=1) > 0)
    step = max(1, _CHUNK // (3 * INFLUENCES))
    for first in range(0, len(voted), step):
        rows = voted[first:first + step]
        votes = out_weight[rows]
        w = _blend_along(p[rows], head, tail, out_bone[rows], votes > 0, own_radius[rows], blend)
        # a candidate only a few of the point's slices voted for gets a smaller share
        lo, hi = VOTE_SHARE
        ramped = w * np.clip((votes - lo) / (hi - lo), 0.0, 1.0)
        w = np.where(ramped.sum(axis=1, keepdims=True) > 0, ramped, w)
        out_weight[rows] = w / w.sum(axis=1, keepdims=True)

    # points that no slice reached (or whose votes vanished) take the nearest bone whole
    lonely = np.setdiff1d(np.arange(n), voted)
    step = max(1, _CHUNK // (3 * b))
    for first in range(0, len(lonely), step):
        rows = lonely[first:first + step]
        out_bone[rows] = np.argmin(segment_distance(p[rows], head, tail), axis=1)[:, None]
        out_weight[rows] = 0.0
        out_weight[rows, 0] = 1.0

    out_bone, out_weight = _smoothed(p, out_bone, out_weight, b)
    out_weight[out_weight < MIN_WEIGHT] = 0.0
    out_weight /= out_weight.sum(axis=1, keepdims=True)
    out_bone = np.where(out_weight > 0, out_bone, out_bone[:, :1])
    weight = out_weight.astype(np.float32)
    weight[:, 0] += np.float32(1.0) - weight.sum(axis=1)  # exact row sums after rounding
    return Weights(deform.astype(np.int32)[out_bone], weight, int(len(lonely)))


def _blend_along(p, head, tail, cand, valid, radius, blend) -> np.ndarray:
    """(n,4) weights of the candidate bones `cand` (n,4) of points p (n,3): full weight on
    the bone the point lies alongside, falling to zero over `blend` x `radius` (the point's
    mean slice radius) past a bone's end, or over `blend` x NEAREST_BONE x its distance to
    the nearest candidate where that is less: a surface point's distance to its bone is
    its tube's radius, and at a junction a leg point in slices across the body (radius
    the body's) would otherwise blend into the other leg.

    A bone's excess is how far the point lies beyond the segment's ends along its axis,
    plus how much farther from its axis the point is than from the nearest candidate's
    (so across a junction the limb a point hangs in wins over the body beside it)."""
    h, t = head[cand], tail[cand]  # (n,4,3)
    ab = t - h
    length_sq = np.maximum(np.einsum("nkj,nkj->nk", ab, ab), 1e-300)
    u = np.einsum("nkj,nkj->nk", p[:, None] - h, ab) / length_sq
    beyond = np.maximum(np.maximum(-u, u - 1.0), 0.0) * np.sqrt(length_sq)
    foot = h + np.clip(u, 0.0, 1.0)[..., None] * ab
    dist_sq = np.einsum("nkj,nkj->nk", p[:, None] - foot, p[:, None] - foot)
    off_axis = np.sqrt(np.maximum(dist_sq - beyond**2, 0.0))
    off_axis = np.where(valid, off_axis, np.inf)
    excess = np.hypot(beyond, off_axis - off_axis.min(axis=1, keepdims=True))
    excess = np.where(valid, excess, np.inf)
    nearest = np.sqrt(np.where(valid, dist_sq, np.inf).min(axis=1))
    width = blend * np.minimum(radius, NEAREST_BONE * nearest)
    x = np.clip((excess - excess.min(axis=1, keepdims=True)) / np.maximum(width, 1e-300)[:, None], 0.0, 1.0)
    w = np.where(valid, 1.0 - x, 0.0)
    return w / w.sum(axis=1, keepdims=True)


def _smoothed(p: np.ndarray, bone: np.ndarray, weight: np.ndarray, n_bones: int) -> tuple[np.ndarray, np.ndarray]:
    """The weights blurred at the scale of a SMOOTH_POINTS sample: on a random sample of
    that many points (all of them when fewer), averaged SMOOTH_PASSES times over each
    sample point and its SMOOTH_NEIGHBOURS nearest (the best 4 bones kept,
    renormalised); a point outside the sample takes its nearest sample point's. At a
    million points a neighbour search over every point would take most of a minute;
    over the sample, a few seconds."""
    n = len(p)
    if n <= SMOOTH_NEIGHBOURS:
        return bone, weight
    rng = np.random.default_rng(0)
    sample = np.arange(n) if n <= SMOOTH_POINTS else np.sort(rng.choice(n, SMOOTH_POINTS, replace=False))
    grid = Grid(p[sample], max(2.0 * sample_spacing(p[sample], rng), 1e-12))
    nb = grid.knn(p[sample], SMOOTH_NEIGHBOURS + 1)[0]
    s_bone, s_weight = bone[sample], weight[sample]
    for _ in range(SMOOTH_PASSES):
        s_bone, s_weight = _mean_of(s_bone, s_weight, nb, n_bones)
    if len(sample) == n:
        return s_bone, s_weight
    near = grid.knn(p, 1)[0][:, 0]
    return s_bone[near], s_weight[near]


def _mean_of(bone: np.ndarray, weight: np.ndarray, nb: np.ndarray, n_bones: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the best 4 bones of the summed weights of its neighbours `nb` (rows of
    `bone` / `weight`, (m,4) each)."""
    m = len(bone)
    out_bone, out_weight = np.empty((m, INFLUENCES), np.int32), np.empty((m, INFLUENCES))
    rows_per_chunk = max(1, _CHUNK // max(n_bones, nb.shape[1] * INFLUENCES))
    for start in range(0, m, rows_per_chunk):
        stop = min(m, start + rows_per_chunk)
        key = np.arange(stop - start)[:, None, None] * n_bones + bone[nb[start:stop]]
        tally = np.bincount(key.ravel(), weights=weight[nb[start:stop]].ravel(), minlength=(stop - start) * n_bones)
        out_bone[start:stop], out_weight[start:stop] = _top(tally.reshape(stop - start, n_bones))
    return out_bone, out_weight


def segment_distance(p: np.ndarray, head: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """(n,B) distance from each point to each bone segment head-tail."""
    ab = tail - head
    length_sq = np.maximum(np.einsum("bj,bj->b", ab, ab), 1e-300)  # a zero-length bone is a point
    ap = p[:, None, :] - head[None]
    t = np.clip(np.einsum("nbj,bj->nb", ap, ab) / length_sq, 0.0, 1.0)
    ap -= t[..., None] * ab
    return np.sqrt(np.einsum("nbj,nbj->nb", ap, ap))


def _slice_votes(centre, radius, head, tail, reach) -> tuple[np.ndarray, np.ndarray]:
    """(S,4) bones and (S,4) shares (summing to 1, largest first) of every slice's vote:
    the nearest bone, and the others less the farther they are, down to none at `reach`
    slice radii farther than the nearest."""
    s, b = len(centre), len(head)
    k = min(INFLUENCES, b)
    bone = np.zeros((s, INFLUENCES), np.int64)
    share = np.zeros((s, INFLUENCES))
    width = reach * np.maximum(radius, 1e-12 * max(float(np.ptp(centre, axis=0).max()), 1e-300))
    step = max(1, _CHUNK // (3 * b))
    for first in range(0, s, step):
        sl = slice(first, min(s, first + step))
        d = segment_distance(centre[sl], head, tail)
        x = np.clip((d - d.min(axis=1, keepdims=True)) / width[sl, None], 0.0, 1.0)
        w = 1.0 - x * x * (3.0 - 2.0 * x)  # smoothstep: flat at the nearest bone and at the edge
        top = np.argpartition(-w, k - 1, axis=1)[:, :k] if k < b else np.broadcast_to(np.arange(b), (len(w), b))
        wk = np.take_along_axis(w, top, axis=1)
        order = np.argsort(-wk, axis=1, kind="stable")  # column 0: the nearest bone
        top, wk = np.take_along_axis(top, order, axis=1), np.take_along_axis(wk, order, axis=1)
        bone[sl, :k] = top
        share[sl, :k] = wk / wk.sum(axis=1, keepdims=True)
    return bone, share


def _top(tally: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 4 largest entries of each row, largest first, normalised to sum 1 (0 rows stay 0)."""
    rows, b = tally.shape
    k = min(INFLUENCES, b)
    top = np.argpartition(-tally, k - 1, axis=1)[:, :k] if k < b else np.broadcast_to(np.arange(b), (rows, b))
    w = np.take_along_axis(tally, top, axis=1)
    order = np.argsort(-w, axis=1, kind="stable")
    top, w = np.take_along_axis(top, order, axis=1), np.take_along_axis(w, order, axis=1)
    total = w.sum(axis=1, keepdims=True)
    bone = np.zeros((rows, INFLUENCES), np.int64)
    weight = np.zeros((rows, INFLUENCES))
    bone[:, :k] = top
    weight[:, :k] = np.divide(w, total, out=np.zeros_like(w), where=total > 0)
    return bone, weight


def _check(points, point_group, group_ptr, group_idx, slice_centre, slice_radius):
    p = np.asarray(points, np.float64)
    group = np.asarray(point_group)
    ptr = np.asarray(group_ptr)
    idx = np.asarray(group_idx)
    centre = np.asarray(slice_centre, np.float64)
    radius = np.asarray(slice_radius, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise SliceRigError(f"Points must be an (N, 3) array; got shape {p.shape}.")
    if not np.all(np.isfinite(p)):
        raise SliceRigError("Some points have NaN or infinite coordinates; remove them and bind again.")
    if centre.ndim != 2 or centre.shape[1] != 3 or radius.shape != (len(centre),):
        raise SliceRigError(f"Slices need (S, 3) centres and (S,) radii; got {centre.shape} and {radius.shape}.")
    if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(radius))):
        raise SliceRigError("The stored slices have NaN or infinite values; extract the skeleton again.")
    integers = all(np.issubdtype(a.dtype if a.size else np.dtype(np.int64), np.integer) for a in (group, ptr, idx))
    if group.shape != (len(p),) or ptr.ndim != 1 or len(ptr) < 1 or not integers:
        raise SliceRigError(f"The point -> slice table does not fit {len(p)} points; extract the skeleton again "
                            "(the stored slices belong to a different mesh).")
    if ptr[0] != 0 or ptr[-1] != len(idx) or np.any(np.diff(ptr) < 0) or \
            (len(group) and (group.min() < 0 or group.max() >= len(ptr) - 1)):
        raise SliceRigError("The point -> slice table is corrupt; extract the skeleton again.")
    if len(idx) and (idx.min() < 0 or idx.max() >= len(centre)):
        raise SliceRigError("The point -> slice table refers to missing slices; extract the skeleton again.")
    return p, group, ptr.astype(np.int64), idx, centre, radius

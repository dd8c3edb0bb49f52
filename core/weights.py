# SPDX-License-Identifier: GPL-3.0-or-later
"""Slice memberships + bones -> per-point bone weights (at most 4 influences).

Each slice votes for the deforming bones nearest its centre; every point sums the votes
of the slices it belongs to. Binding needs only the stored slices and the current bones,
never the skeleton nodes, so "Rebind" after an artist has moved, added or deleted bones
is the same call with the new bone list.

A slice whose centre is equally near two bones (a joint) splits its vote; the share of
a bone falls smoothly to zero once that bone is `blend` slice radii farther than the
nearest one. Along a tube the distance to the next bone is the distance to the joint,
so the weights cross over within `blend` radii either side of it: bending gives a fold,
not a seam. The default 0.6 leaves the points one radius from a joint rigid even
through slices tilted by 20 degrees (their centres sit r tan(20) = 0.36 r off), and
still spreads a 60 degree bend over enough points that no neighbour pair stretches
more than about 2x (tests/blender/test_rig.py measures both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bones import Bones
from .errors import SliceRigError

INFLUENCES = 4  # per point; what glTF and game engines accept
BLEND = 0.6  # half-width of the blend across a joint, in slice radii
MIN_WEIGHT = 1e-3  # smaller shares are dropped: they only clutter the vertex groups
_CHUNK = 1 << 22  # elements of the largest temporary (rows x bones)


@dataclass(frozen=True, eq=False)
class Weights:
    """Bone weights of every input point: rows sum to 1, slots sorted by weight."""

    bone: np.ndarray  # (N,4) int32 bone index into Bones; the row's main bone where weight is 0
    weight: np.ndarray  # (N,4) float32
    fallback: int  # points no slice reached, weighted 1 to the nearest bone


def bind_weights(points: np.ndarray, point_ptr: np.ndarray, point_idx: np.ndarray, slice_centre: np.ndarray,
                 slice_radius: np.ndarray, bones: Bones, blend: float = BLEND) -> Weights:
    """Weights of points (N,3) from their slices (CSR point_ptr (N+1,), point_idx into the
    S slices) and the slices' centres (S,3) and radii (S,). Reads only bones.head,
    bones.tail and bones.deform."""
    p, ptr, idx, centre, radius = _check(points, point_ptr, point_idx, slice_centre, slice_radius)
    if not (np.isfinite(blend) and blend > 0):
        raise SliceRigError(f"The joint blend must be a positive number of radii; got {blend}.")
    deform = np.flatnonzero(np.asarray(bones.deform, bool))
    if len(deform) == 0:
        raise SliceRigError("No bone deforms, so there is nothing to bind to. Enable Deform on at least one bone.")
    head = np.asarray(bones.head, np.float64)[deform]
    tail = np.asarray(bones.tail, np.float64)[deform]
    if not (np.all(np.isfinite(head)) and np.all(np.isfinite(tail))):
        raise SliceRigError("Some bones have NaN or infinite coordinates; fix or delete them and bind again.")

    vote_bone, vote_weight = _slice_votes(centre, radius, head, tail, blend)
    split = vote_weight[:, 1] > 0  # slices near a joint
    n, b = len(p), len(head)
    out_bone = np.zeros((n, INFLUENCES), np.int64)
    out_weight = np.zeros((n, INFLUENCES))
    counts = np.diff(ptr)
    # both temporaries stay under _CHUNK elements: the tally and the gathered votes
    per_row = max(b, INFLUENCES * (len(idx) / max(n, 1)))
    rows_per_chunk = max(1, int(_CHUNK // per_row))
    for start in range(0, n, rows_per_chunk):
        stop = min(n, start + rows_per_chunk)
        lo, hi = int(ptr[start]), int(ptr[stop])
        if hi == lo:
            continue
        # dense (rows, bones) tally of this chunk's votes: one bincount, no Python per point.
        # Most slices vote for one bone; only the entries of the others gather 4 columns.
        row = np.repeat(np.arange(stop - start), counts[start:stop])
        s = idx[lo:hi]
        mixed = np.flatnonzero(split[s])
        key = np.concatenate([row * b + vote_bone[s, 0], (row[mixed, None] * b + vote_bone[s[mixed], 1:]).ravel()])
        share = np.concatenate([vote_weight[s, 0], vote_weight[s[mixed], 1:].ravel()])
        tally = np.bincount(key, weights=share, minlength=(stop - start) * b)
        out_bone[start:stop], out_weight[start:stop] = _top(tally.reshape(stop - start, b))

    # points that no slice reached (or whose votes vanished) take the nearest bone whole
    lonely = np.flatnonzero(out_weight.sum(axis=1) <= 0)
    step = max(1, _CHUNK // (3 * b))
    for first in range(0, len(lonely), step):
        rows = lonely[first:first + step]
        out_bone[rows] = np.argmin(segment_distance(p[rows], head, tail), axis=1)[:, None]
        out_weight[rows] = 0.0
        out_weight[rows, 0] = 1.0

    out_weight[out_weight < MIN_WEIGHT] = 0.0
    out_weight /= out_weight.sum(axis=1, keepdims=True)
    out_bone = np.where(out_weight > 0, out_bone, out_bone[:, :1])
    weight = out_weight.astype(np.float32)
    weight[:, 0] += np.float32(1.0) - weight.sum(axis=1)  # exact row sums after rounding
    return Weights(deform[out_bone].astype(np.int32), weight, int(len(lonely)))


def segment_distance(p: np.ndarray, head: np.ndarray, tail: np.ndarray) -> np.ndarray:
    """(n,B) distance from each point to each bone segment head-tail."""
    ab = tail - head
    length_sq = np.maximum(np.einsum("bj,bj->b", ab, ab), 1e-300)  # a zero-length bone is a point
    ap = p[:, None, :] - head[None]
    t = np.clip(np.einsum("nbj,bj->nb", ap, ab) / length_sq, 0.0, 1.0)
    ap -= t[..., None] * ab
    return np.sqrt(np.einsum("nbj,nbj->nb", ap, ap))


def _slice_votes(centre, radius, head, tail, blend) -> tuple[np.ndarray, np.ndarray]:
    """(S,4) bones and (S,4) shares (summing to 1, largest first) of every slice's vote."""
    s, b = len(centre), len(head)
    k = min(INFLUENCES, b)
    bone = np.zeros((s, INFLUENCES), np.int64)
    share = np.zeros((s, INFLUENCES))
    width = blend * np.maximum(radius, 1e-12 * max(float(np.ptp(centre, axis=0).max()), 1e-300))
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


def _check(points, point_ptr, point_idx, slice_centre, slice_radius):
    p = np.asarray(points, np.float64)
    ptr = np.asarray(point_ptr)
    idx = np.asarray(point_idx)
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
    if ptr.shape != (len(p) + 1,) or not np.issubdtype(ptr.dtype, np.integer) or \
            not np.issubdtype(idx.dtype if idx.size else np.dtype(np.int64), np.integer):
        raise SliceRigError(f"The point -> slice table does not fit {len(p)} points; extract the skeleton again "
                            "(the stored slices belong to a different mesh).")
    if ptr[0] != 0 or ptr[-1] != len(idx) or np.any(np.diff(ptr) < 0):
        raise SliceRigError("The point -> slice table is corrupt; extract the skeleton again.")
    if len(idx) and (idx.min() < 0 or idx.max() >= len(centre)):
        raise SliceRigError("The point -> slice table refers to missing slices; extract the skeleton again.")
    return p, ptr.astype(np.int64), idx.astype(np.int64), centre, radius

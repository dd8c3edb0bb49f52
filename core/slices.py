"""Seeds, their optimal slices at the scale that fits them, and the points of each slice.

The local radius is estimated first: sparse seeds are cut on a coarse level with balls
grown (in place, then coarser) until their slices close. That radius field sends every
region to the level whose spacing fits it for evaluating planes (and no finer than the
scan's own sampling there), and takes its seeds from a sparser level. A slice that still
reaches the rim of its ball is retried once, one level coarser with a ball twice as large.
A slice's points are its connected part on its level, expanded to the level-0 points each
of them stands for.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .cutting import MIN_MEMBERS, Cuts, frame, optimal_cuts
from .levels import Level
from .neighbours import Grid, csr_rows, run_positions
from .params import SkeletonParams


RING_SPACINGS = 4.0 * 2**0.5  # local radius / level spacing wanted for cutting
_COARSE_POINTS = 1500  # the radius estimate starts on the coarsest level with this many points
_SPARSE_SEEDS = 600  # ... from the seeds of the level nearest this many (x4 steps: 300-1200)
LINK = 2.0  # in-slab link distance, in level spacings
_WIDEST_BALL = 24.0  # the radius estimate grows a ball up to this many spacings before going coarser
_COMPANY = 4  # other slice centres a skeleton point needs within half its radius
_ALIKE = 0.3  # ... with a radius within this share of its own
_COMPANY_SPACINGS = 1.5  # ... or within this many spacings of its level, if farther (a thin, sparse tail)
# A slab through a torso where legs hang from it also runs down the legs' walls, connected
# to its ring: spokes. Around the slice centre, a ring's points in any direction (one of
# SECTORS) lie within SPOKE slice radii of the nearest one there; farther ones are cut off
# (an oval of aspect 2 varies by 0.13 radii across a sector)
SPOKE = 0.3
SECTORS = 32
_PAIRS_BUDGET = 4_000_000  # bounds the connection re-check's temporary arrays


@dataclass(frozen=True)
class Slices:
    centre: np.ndarray  # (S,3)
    normal: np.ndarray  # (S,3)
    radius: np.ndarray  # (S,)
    level: np.ndarray  # (S,) pyramid level the slice was evaluated on
    # members among the level-0 representatives, CSR
    member_ptr: np.ndarray  # (S+1,)
    member_idx: np.ndarray  # (K,)


def _level_for(radius: np.ndarray, levels: list[Level]) -> np.ndarray:
    """The finest level whose spacing is at least radius / RING_SPACINGS (a ring of some
    18 to 36 points)."""
    h0 = levels[0].spacing
    lv = np.ceil(np.log2(np.maximum(radius, 1e-300) / (RING_SPACINGS * h0)))
    return np.clip(lv, 0, len(levels) - 1).astype(np.int64)


def _cut_with_retries(levels: list[Level], params: SkeletonParams, seeds: np.ndarray,
                      level: np.ndarray, radius: np.ndarray, on_done: Callable[[int], None],
                      check: Callable[[], None], grow_in_place: bool = False,
                      floor: np.ndarray | None = None, exact: bool = True) -> list[tuple[np.ndarray, Cuts, int]]:
    """Cut every seed at its level; retry a slice that reaches the rim of its ball once,
    one level coarser with twice the ball (`grow_in_place`: on the same level while the
    ball is at most _WIDEST_BALL spacings, and as often as it takes), and a ring too small
    for its level's spacing one level finer; at or below `floor` (per seed, the level of
    the scan's own sampling) a copy of such a seed also goes one level coarser, where its
    ring may be narrower than a valid ring there. `exact`: see cutting.optimal_cuts.
    Returns (seed ids, cuts, level) groups of accepted slices."""
    level, radius = level.copy(), radius.copy()
    floor = np.zeros(len(seeds), np.int64) if floor is None else floor
    went_up = np.zeros(len(seeds), bool)  # a seed moves one way only: no ping-pong
    went_down = np.zeros(len(seeds), bool)
    origin = np.arange(len(seeds))  # the seed each (copied) entry stands for
    copied = np.zeros(len(seeds), bool)
    accepted = []
    pending = np.arange(len(seeds))
    for _ in range(6):
        if not len(pending):
            break
        groups = [(lv, pending[level[pending] == lv]) for lv in np.unique(level[pending])]
        retry = []
        for lv, ids in groups:
            lvl = levels[lv]
            # a seed's normal is taken on the level it is cut on, at the scale of the ring
            # (a seed is a point of every level finer than its own; the normal of the sparse
            # level it was picked from spans the gap between a leg and the torso above it)
            at = lvl.grid.knn(seeds[ids], 1)[0][:, 0]
            if lv > 0:
                # a part thinner than this level's spacing shows no ring here: go finer
                thin = lvl.thin[at] & ~went_up[ids]
                finer = ids[thin]
                radius[finer] = np.minimum(radius[finer], lvl.spacing)
                level[finer] = np.minimum(lv - 1, _level_for(radius[finer], levels))
                retry.append(finer)
                ids, at = ids[~thin], at[~thin]
                if not len(ids):
                    continue
            lam = params.thickness * lvl.spacing
            rho = float(np.median(np.maximum(params.ball * radius[ids], 6.0 * lvl.spacing)))
            cuts = optimal_cuts(lvl.grid, lvl.normals, lvl.border, seeds[ids], lvl.normals[at], rho, lam,
                                params.angle_step, LINK * lvl.spacing, check, exact)
            ok = cuts.closed & cuts.valid
            # a copy's level is coarser than its ring by design: its ring need not span 1.5
            # spacings, only be round, through its seed and of MIN_MEMBERS points
            ok |= cuts.closed & cuts.shaped & copied[ids] & (cuts.members >= MIN_MEMBERS)
            if ok.any():
                accepted.append((origin[ids[ok]], cuts.take(ok), int(lv)))
            up = ~cuts.closed & (lv < len(levels) - 1) & (grow_in_place | ~went_up[ids])
            down = cuts.closed & ~cuts.resolved & (lv > 0) & ~went_up[ids]
            # at the scan's own sampling (`floor`) a ring that closed but did not resolve
            # may have broken into arcs (a thin tail three spacings round, at 20k points),
            # where a finer level has no more points: a copy of the seed tries one level
            # coarser, whose links close the ring
            broken = cuts.closed & ~cuts.resolved & (lv <= floor[ids]) & (lv < len(levels) - 1)
            copy = ids[broken & ~went_up[ids] & ~went_down[ids]]
            if len(copy):
                retry.append(np.arange(len(seeds), len(seeds) + len(copy)))
                seeds, radius, floor = np.vstack([seeds, seeds[copy]]), np.append(radius, radius[copy]), np.append(floor, floor[copy])
                level = np.append(level, np.full(len(copy), lv + 1))
                went_up, went_down = np.append(went_up, np.ones(len(copy), bool)), np.append(went_down, np.zeros(len(copy), bool))
                origin = np.append(origin, origin[copy])
                copied = np.append(copied, np.ones(len(copy), bool))
            grow, finer = ids[up], ids[down]
            radius[grow] = np.maximum(radius[grow], rho / params.ball) * 2.0
            level[grow] = np.maximum(lv + 1, _level_for(radius[grow], levels))
            if grow_in_place:
                level[grow] = np.where(2.0 * rho <= _WIDEST_BALL * lvl.spacing, lv, level[grow])
            went_up[grow] = True
            # the unresolved ring's own radius says how fine to go
            radius[finer] = cuts.radius[down]
            level[finer] = np.minimum(lv - 1, _level_for(radius[finer], levels))
            went_down[finer] = True
            retry += [grow, finer]
            on_done(int(ok.sum()))
        pending = np.concatenate(retry)
    return accepted


def find_slices(levels: list[Level], params: SkeletonParams,
                progress: Callable[[float, str], None], check: Callable[[], None], noisy: bool = False) -> Slices:
    """The slices of the pyramid `levels`. On a `noisy` scan (core/denoise.py) no seed is
    swept again on its slab's piece through it (core/cutting.py, `exact`): the averaged
    shell still folds, so which points of a slab link up is the noise's doing."""
    # 1. the local radius, from sparse seeds cut coarse to fine
    coarse_lv = _coarsest_with(levels, _COARSE_POINTS)
    sparse_lv = int(np.argmin([abs(np.log(len(lv.points) / _SPARSE_SEEDS)) for lv in levels]))
    sparse = levels[sparse_lv]
    progress(0.05, "estimating local radius")
    start_lv = np.full(len(sparse.points), coarse_lv)
    found = []
    # a ball of 6 spacings suits most scans; where no sparse seed closes in it nor in its
    # coarser retry (a part just over the ball, unresolved one level up), start wider
    for start in (6.0, 9.0, 13.5):
        start_r = np.full(len(sparse.points), start * levels[coarse_lv].spacing / params.ball)
        found = _cut_with_retries(levels, params, sparse.points, start_lv, start_r,
                                  lambda n: None, check, grow_in_place=True, exact=not noisy)
        if found:
            break
    # radii on the coarse level's points, then every level-0 point takes its coarse owner's
    coarse = levels[coarse_lv]
    if found:
        at = np.concatenate([sparse.points[i] for i, _, _ in found])
        rad = np.concatenate([c.radius for _, c, _ in found])
        nb, _ = Grid(at, 2.0 * sparse.spacing).knn(coarse.points, min(3, len(at)))
        r_coarse = np.median(rad[nb], axis=1)
    else:
        r_coarse = np.full(len(coarse.points), coarse.spacing)
    # the coarse slices cannot see a part thinner than their spacing (a tail); there the
    # neighbourhood is a line, and its spread across gives the radius instead
    r0 = np.minimum(r_coarse, _line_radius(coarse))[coarse.owner]
    # ... and no finer than the scan's own sampling there
    sparse_of = _sparse_level(levels)
    want = np.maximum(_level_for(r0, levels), sparse_of)

    # 2. seeds: the points of the finest level at least seed_spacing radii apart (and no
    # finer than the level their planes are evaluated on, the one that fits the radius)
    h0 = levels[0].spacing
    seed_level = np.ceil(np.log2(np.maximum(r0 * params.seed_spacing, 1e-300) / h0))
    seed_level = np.clip(np.maximum(seed_level, want), 0, len(levels) - 1).astype(np.int64)
    picks = [seed_level[lv.base] == i for i, lv in enumerate(levels)]
    seeds = np.concatenate([lv.points[p] for lv, p in zip(levels, picks)])
    seed_lv = np.concatenate([want[lv.base[p]] for lv, p in zip(levels, picks)])
    seed_r = np.concatenate([r0[lv.base[p]] for lv, p in zip(levels, picks)])
    done = [0]

    def on_done(n: int) -> None:
        done[0] += n
        progress(0.1 + 0.6 * min(done[0] / max(len(seeds), 1), 1.0), f"cutting planes: {done[0]} slices")

    seed_floor = np.concatenate([sparse_of[lv.base[p]] for lv, p in zip(levels, picks)])
    accepted = _cut_with_retries(levels, params, seeds, seed_lv, seed_r, on_done, check, floor=seed_floor,
                                 exact=not noisy)
    if not accepted:  # no ring anywhere: the thin parts' following (core/thin.py) is all there is
        return Slices(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros(1, np.int64),
                      np.zeros(0, np.int64))
    cuts = Cuts.join([c for _, c, _ in accepted])
    level_of = np.concatenate([np.full(len(i), lv) for i, _, lv in accepted])
    # a cross-section's farthest point is about one radius out (1.5 for an oval); far
    # more means the slice ran along the surface instead of across it
    spacing_of = np.array([lv.spacing for lv in levels])[level_of]
    keep = _consensus(cuts.centre, cuts.radius, spacing_of) & (cuts.extent < 2.0 * cuts.radius)
    cuts, level_of, spacing_of = cuts.take(keep), level_of[keep], spacing_of[keep]
    # members: within a spacing of the plane, or half the slab where it is thicker
    half = np.maximum(1.0, params.thickness / 2.0) * spacing_of
    progress(0.72, "collecting slice members")
    ptr, idx = _members(levels, cuts, level_of, half, sparse_of, check)
    return Slices(cuts.centre, cuts.normal, cuts.radius, level_of, ptr, idx)


def _sparse_level(levels: list[Level], k: int = 8) -> np.ndarray:
    """Per level-0 point, the level whose spacing is nearest its own sampling: the square
    root of the surface area per point, from the disc that holds its k nearest. Where a
    scan is sparse (a thin tail scanned from afar), the finer levels hold the same few
    points and their spacing would make slabs and links too short to hold a ring."""
    base = levels[0]
    nb, dist = base.grid.knn(base.points, k + 1)
    local = np.median(dist[:, k][nb], axis=1) * np.sqrt(np.pi / k)
    lv = np.round(np.log2(np.maximum(local, 1e-300) / base.spacing))
    return np.clip(lv, 0, len(levels) - 1).astype(np.int64)


def _coarsest_with(levels: list[Level], count: int) -> int:
    """The coarsest level that still has `count` points (the finest if none has). Levels
    quarter in size, so "the first below N" would land anywhere from N/4 to N with the
    cloud's size: a leg resolved at one size would vanish at another."""
    return max((i for i, lv in enumerate(levels) if len(lv.points) >= count), default=0)


def _line_radius(level: Level, k: int = 48) -> np.ndarray:
    """Radius of the tube where a point's k neighbours lie along a line (inf elsewhere):
    around a thin tube the two small principal variances are r^2/2 each."""
    idx, _ = level.grid.knn(level.points, min(k, len(level.points)))
    nb = level.points[idx]
    rel = nb - nb.mean(axis=1, keepdims=True)
    vals = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", rel, rel) / idx.shape[1])
    line = vals[:, 1] < 0.25 * vals[:, 2]
    return np.where(line, np.sqrt(vals[:, 0] + vals[:, 1]), np.inf)


def _consensus(centre: np.ndarray, radius: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """Slices whose centre has company: every seed around a ring finds the same centre,
    so a true skeleton point has many neighbours within half a radius (or 1.5 spacings of
    its level, where a thin part has few seeds around each ring); a slice that went astray
    (a plane through two parts, a tip) stands alone."""
    grid = Grid(centre, max(float(np.median(radius)) * 0.5, 1e-12))
    reach = np.maximum(0.5 * radius, _COMPANY_SPACINGS * spacing)
    ptr, idx = grid.radius(centre, reach)
    # company means the same ring: a bloated slice (an oblique cut through a bend) has a
    # wide circle of "company" among the true centres, but not of its own size
    rows = csr_rows(ptr)
    alike = np.abs(radius[idx] - radius[rows]) < _ALIKE * radius[rows]
    return np.bincount(rows[alike], minlength=len(centre)) > _COMPANY


def _base_pairs(levels: list[Level], level_of: np.ndarray, cuts: Cuts, chunk: int = 200_000):
    """(slice, level-0 point) pairs, in chunks: every level-0 point that each member of
    a slice (a point of the level it was cut on) stands for."""
    slice_rows = csr_rows(cuts.member_ptr)
    for lv in np.unique(level_of):
        owner = levels[lv].owner
        cell_order = np.argsort(owner, kind="stable")  # level-0 points grouped by their owner
        cell_ptr = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=len(levels[lv].points)))])
        sel = np.flatnonzero(level_of[slice_rows] == lv)
        for lo in range(0, len(sel), chunk):
            part = sel[lo : lo + chunk]
            m = cuts.member_idx[part]
            counts = cell_ptr[m + 1] - cell_ptr[m]
            yield np.repeat(slice_rows[part], counts), cell_order[run_positions(cell_ptr[m], counts)]


def _sector(rel: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each offset's sector around its slice centre (0..SECTORS-1) and its in-plane
    distance; e1, e2 span each row's plane."""
    x, y = np.einsum("kc,kc->k", rel, e1), np.einsum("kc,kc->k", rel, e2)
    sec = ((np.arctan2(y, x) + np.pi) * (SECTORS / (2.0 * np.pi))).astype(np.int64)
    return np.minimum(sec, SECTORS - 1), np.hypot(x, y)


def _on_ring(rows: np.ndarray, sec: np.ndarray, dist: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Which slice points (slice `rows`, sector, in-plane distance from the centre) lie on
    their ring and not on a spoke: within SPOKE slice radii of the nearest point of their
    sector."""
    near = np.full((len(radius), SECTORS), np.inf, np.float32)
    np.minimum.at(near, (rows, sec), dist)
    return dist <= near[rows, sec] + SPOKE * radius[rows]


def _components(pts: np.ndarray, mask: np.ndarray, link: float) -> np.ndarray:
    """Per row, a label per point: the least index among the points it reaches in steps
    shorter than `link` (padding: -1)."""
    sq = np.einsum("bmc,bmc->bm", pts, pts)
    d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * np.matmul(pts, pts.transpose(0, 2, 1))
    adj = (d2 < link * link) & mask[:, :, None] & mask[:, None, :]
    big = pts.shape[1]
    label = np.where(mask, np.arange(big)[None, :], big)
    for _ in range(big):
        new = np.where(adj, label[:, None, :], big).min(axis=2)
        new = np.minimum(new, label)
        if np.array_equal(new, label):
            break
        label = new
    return np.where(mask, label, -1)


def _unbridged(levels: list[Level], rows: np.ndarray, idx: np.ndarray, check_on: np.ndarray) -> np.ndarray:
    """Which (slice, level-0 point) pairs lie in their slice's largest connected part on
    the level `check_on` of the slice (-1: none). A slice cut on a level coarser than its
    ring needs (a seed retried with a larger ball) has links as long as the air between
    two legs; one level that fits the ring tells them apart."""
    keep = np.ones(len(rows), bool)
    for f in np.unique(check_on[check_on >= 0]):
        sel = np.flatnonzero(check_on[rows] == f)
        lvl = levels[f]
        key, inv = np.unique(rows[sel] * len(lvl.points) + lvl.owner[idx[sel]], return_inverse=True)
        srow, srep = key // len(lvl.points), key % len(lvl.points)
        first = np.flatnonzero(np.r_[True, srow[1:] != srow[:-1]])
        counts = np.diff(np.r_[first, len(srow)])
        in_main = np.zeros(len(key), bool)
        order = np.argsort(counts, kind="stable")
        lo = 0
        while lo < len(order):
            # slices of similar size together, at most _PAIRS_BUDGET (slice, point, point) entries
            m = int(counts[order[min(lo + 63, len(order) - 1)]])
            part = order[lo : lo + max(1, min(64, _PAIRS_BUDGET // max(m * m, 1)))]
            lo += len(part)
            m = int(counts[part].max())
            col = np.arange(m)
            mask = col[None, :] < counts[part][:, None]
            at = np.where(mask, first[part][:, None] + col[None, :], 0)
            pts = lvl.points[srep[at]] - lvl.points[srep[first[part]]][:, None]
            label = _components(pts, mask, LINK * lvl.spacing)
            row = np.arange(len(part))[:, None] * m
            size = np.bincount((row + label)[mask], minlength=len(part) * m).reshape(len(part), m)
            main = np.argmax(size, axis=1)
            in_main[at[mask]] = (label == main[:, None])[mask]
        keep[sel] = in_main[inv]
    return keep


def _members(levels: list[Level], cuts: Cuts, level_of: np.ndarray, half: np.ndarray, sparse_of: np.ndarray,
             check: Callable[[], None]) -> tuple[np.ndarray, np.ndarray]:
    """Level-0 points of each slice: the level-0 points each of its members (on the level
    it was cut on) stands for, within the slab (half-thickness `half`) and on the ring (no
    spokes, see SPOKE). Only the slice's connected part counts, so a plane through
    two legs gives each leg its own slice. Every point
    ends up in at least one slice (fallback: a slice of its nearest covered neighbour)."""
    base = levels[0]
    e1, e2 = frame(cuts.normal)
    rows_all, idx_all, sec_all, dist_all = [], [], [], []
    for s, pts in _base_pairs(levels, level_of, cuts):
        check()
        rel = base.points[pts] - cuts.centre[s]
        keep = np.abs(np.einsum("kc,kc->k", rel, cuts.normal[s])) <= half[s]
        s, pts, rel = s[keep], pts[keep], rel[keep]
        sec, dist = _sector(rel, e1[s], e2[s])
        rows_all.append(s)
        idx_all.append(pts)
        sec_all.append(sec.astype(np.int8))
        dist_all.append(dist.astype(np.float32))
    rows = np.concatenate(rows_all) if rows_all else np.zeros(0, np.int64)
    idx = np.concatenate(idx_all) if idx_all else np.zeros(0, np.int64)
    if len(rows):
        # ... connected on the level that fits the ring (not only the one it was cut on)
        sparse = np.rint(np.bincount(rows, sparse_of[idx], len(cuts.centre))
                         / np.maximum(np.bincount(rows, minlength=len(cuts.centre)), 1)).astype(np.int64)
        fits = np.maximum(_level_for(cuts.radius, levels), sparse)
        linked = _unbridged(levels, rows, idx, np.where(level_of > fits, fits, -1))
        rows, idx = rows[linked], idx[linked]
        sec, dist = np.concatenate(sec_all)[linked], np.concatenate(dist_all)[linked]
        # ... and on the ring: a slab through a torso also runs down the legs below it
        ring = _on_ring(rows, sec, dist, cuts.radius.astype(np.float32))
        rows, idx = rows[ring], idx[ring]
    covered = np.zeros(len(base.points), bool)
    covered[idx] = True
    lost = np.flatnonzero(~covered)
    if len(lost) and len(idx):
        # a point no slab reached joins a slice of its nearest covered neighbour: a
        # neighbour on the surface, never a centre across empty space
        got = np.flatnonzero(covered)
        first_of, first_at = np.unique(idx, return_index=True)
        slice_of_point = np.full(len(base.points), -1)
        slice_of_point[first_of] = rows[first_at]
        nearest, _ = Grid(base.points[got], 2.0 * base.spacing).knn(base.points[lost], 1)
        rows = np.concatenate([rows, slice_of_point[got[nearest[:, 0]]]])
        idx = np.concatenate([idx, lost])
    order = np.lexsort((idx, rows))
    rows, idx = rows[order], idx[order]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=len(cuts.centre)))])
    return ptr, idx

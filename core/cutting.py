"""The optimal cutting plane of a seed point (the paper's section 3.1), vectorised over seeds.

For a seed P with normal n, candidate planes pass through P and are slabs of thickness λ.
Sweep 1 rotates a plane that contains the normal line about n in steps of θ over 180°;
sweep 2 tilts the winner about n × n' in steps of θ, staying clear of the tangent plane.
The "size" of a slice is the mean distance from its centre to its points, and the
smallest slice wins, its size weighed by how much the plane tilts against the surface
(see TILT). Candidates come from a ball of radius ρ around P; a slice
that reaches the rim of the ball is not "closed" and the caller retries it with a larger
ball.

The sweeps judge each plane by its whole slab in the ball, which is fast. Where that finds
no ring, the slab has usually caught another part as well (a second leg beside this one,
an arm hanging past the rim of the ball): it looks cut short, or too big, or off centre.
Such seeds are swept again with each plane's slice reduced to its piece connected to the
seed, the way the winning slice always is (_best_plane_exact).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Callable

import numpy as np

from .neighbours import Grid, csr_rows, run_positions

MIN_MEMBERS = 8  # a slice with fewer points is a tangent-like sliver, not a cross-section
GRAZING = 0.6  # mean |normal . plane normal| above which a slice grazes the surface
ALIGNED = 0.75  # cosine between P's normal line and P -> centre for a true cross-section
ON_RING = 0.5  # least |P -> centre| over the slice radius: P is on the ring, not inside it
ROUND = (0.5, 1.6)  # a ring's 5th / 95th percentile distance from its centre, in slice radii
SECOND_GAP = 60.0  # degrees: a ring has at most one gap wider than this around its centre
# ... or than SPARSE_GAP times the mean gap (360 / members): 8 points round a sparse tail's
# ring leave second gaps of 70-100 degrees by chance; two parts joined leave two of ~180
SPARSE_GAP = 2.0
# In both sweeps a slice's size counts 1 + TILT x its members' mean cos^2 against the plane
# normal (0 across a tube, sin^2(t)/2 tilted by t). By size alone, at a bulge (a vase's
# belly, a torso's) tilting toward the narrower side always wins, so no centre ever lands
# on the bulge and the skeleton cuts the corner (the vase: 0.070 r off centre, 0.010 with it);
# in sweep 1 too, a plane across a leg no longer loses to one leaning on the leg beside it.
TILT = 1.0
TOP = 4  # planes per sweep whose size is evaluated exactly
# where the fast sweep finds no ring, SHORTLIST planes per sweep are searched again for the
# seed's own piece of their slab, picked by their slab within NEAR of the ball's radius
# (where the seed's own ring lies: two radii of a 2.8-radius ball)
SHORTLIST = 8
NEAR = 0.7
_BUDGET = 1_500_000  # seeds x candidates x planes per batch: bounds temporary memory


@dataclass(frozen=True)
class Cuts:
    """One optimal slice per seed (rows align with the seeds)."""

    centre: np.ndarray  # (B,3) skeleton point
    normal: np.ndarray  # (B,3) plane normal = local axis direction
    radius: np.ndarray  # (B,) mean distance from the centre to the slice's points
    extent: np.ndarray  # (B,) largest distance from the centre to a slice point
    closed: np.ndarray  # (B,) bool: the slice lies well inside the search ball
    valid: np.ndarray  # (B,) bool: a round, resolved ring through the seed (see optimal_cuts)
    members: np.ndarray  # (B,) points in the slice
    resolved: np.ndarray  # (B,) bool: the ring is at least 1.5 level spacings in radius
    shaped: np.ndarray  # (B,) bool: the ring passes every test of `valid` but its size (members, spacings)
    # the grid points of each slice's connected part, CSR: member_idx[member_ptr[b]:member_ptr[b+1]]
    member_ptr: np.ndarray  # (B+1,)
    member_idx: np.ndarray  # (K,)

    def take(self, which: np.ndarray) -> Cuts:
        """The rows `which` (a boolean mask or indices, in that order), member lists included."""
        which = np.flatnonzero(which) if np.asarray(which).dtype == bool else np.asarray(which, np.int64)
        rows = {f.name: getattr(self, f.name)[which] for f in fields(self) if not f.name.startswith("member_")}
        counts = np.diff(self.member_ptr)[which]
        idx = self.member_idx[run_positions(self.member_ptr[which], counts)]
        return Cuts(**rows, member_ptr=np.concatenate([[0], np.cumsum(counts)]), member_idx=idx)

    @staticmethod
    def join(parts: list[Cuts]) -> Cuts:
        out = {f.name: np.concatenate([getattr(c, f.name) for c in parts]) for f in fields(Cuts)
               if not f.name.startswith("member_")}
        counts = np.concatenate([np.diff(c.member_ptr) for c in parts])
        out["member_ptr"] = np.concatenate([[0], np.cumsum(counts)])
        out["member_idx"] = np.concatenate([c.member_idx for c in parts])
        return Cuts(**out)


def frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing n to an orthonormal frame."""
    helper = np.zeros_like(n)
    helper[np.arange(len(n)), np.argmin(np.abs(n), axis=1)] = 1.0
    u = np.cross(n, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(n, u)


def _features(q: np.ndarray, qn: np.ndarray, rim: np.ndarray, border: np.ndarray) -> np.ndarray:
    """Per candidate point, what a slice sums over its members: 1, the position, its
    squared length, the rim and border flags, and the six second moments of the normal."""
    f = np.empty(q.shape[:2] + (13,), np.float32)
    f[..., 0] = 1.0
    f[..., 1:4] = q
    f[..., 4] = np.einsum("bkc,bkc->bk", q, q)
    f[..., 5] = rim
    f[..., 6] = border
    f[..., 7:10] = qn * qn
    f[..., 10] = qn[..., 0] * qn[..., 1]
    f[..., 11] = qn[..., 0] * qn[..., 2]
    f[..., 12] = qn[..., 1] * qn[..., 2]
    return f


def _best_plane(q: np.ndarray, qn: np.ndarray, n: np.ndarray, mask: np.ndarray, feats: np.ndarray,
                planes: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The smallest slice of each seed's sweep, by the paper's size: the mean distance
    from the slice centre to its points, times 1 + TILT x the members' mean
    squared cosine against the plane normal.

    A slice that touches a rim point (near the edge of the search ball) or a border
    point (the open border of the scan) is truncated: cut short, it looks smaller than
    any true cross-section, which is what produces the paper's noise at open tube ends.
    A slice whose members' normals face the plane normal (mean |cos| > GRAZING) runs
    along the surface, not across it, and one whose centroid is off P's normal line is no
    cross-section through P. None of these can win, except that where every plane runs
    into the scan's border (a hole across the ring) the cut-short rings compete.

    Two stages, so that no (seed, plane, point) array is touched more than a few times:
    one matrix product gives every plane's count, centroid, RMS radius, rim and border
    hits and normal moments; the mean distance and the mean |cos| are then evaluated
    exactly on the TOP planes by RMS radius (mean <= RMS, and they rank alike).
    Returns the winning plane index (-1: none), whether any plane was clear, and whether
    the only obstacle was the rim (the ball is too small)."""
    b = np.arange(len(q))[:, None]
    d = np.matmul(planes, q.transpose(0, 2, 1))  # (B,K,k)
    np.abs(d, out=d)
    member = d < half
    member &= mask[:, None, :]
    sums = np.matmul(member.astype(np.float32), feats)  # (B,K,13)
    count, inv, centre, rms, cos2 = _moments(sums, planes)
    enough = count >= MIN_MEMBERS
    # |cos| >= cos^2, so a mean cos^2 over GRAZING is grazing for sure
    may_cross = enough & (cos2 <= GRAZING)
    rim_cut, border_cut = sums[..., 5] > 0, sums[..., 6] > 0
    # a cross-section through P has its centre straight inside, along P's normal line
    inward = np.abs(np.einsum("bpc,bc->bp", centre, n)) > ALIGNED * np.sqrt(np.einsum("bpc,bpc->bp", centre, centre))
    candidate = _prefer_whole(may_cross & ~rim_cut & inward, border_cut)
    tilt = 1.0 + TILT * cos2
    top = np.argpartition(np.where(candidate, rms * tilt, np.inf), TOP - 1, axis=1)[:, :TOP]  # (B,T)
    # exact size and facing of the TOP planes
    pt = planes[b, top]  # (B,T,3)
    wt = ((np.abs(np.matmul(pt, q.transpose(0, 2, 1))) < half) & mask[:, None, :]).astype(np.float32)
    ct = centre[b, top]
    dist = np.matmul(ct, q.transpose(0, 2, 1))  # (B,T,k): |q - c| by the Gram identity
    dist *= -2.0
    dist += feats[:, None, :, 4]
    dist += np.einsum("btc,btc->bt", ct, ct)[:, :, None]
    np.maximum(dist, 0.0, out=dist)
    np.sqrt(dist, out=dist)
    size = np.einsum("btk,btk->bt", dist, wt) * inv[b, top] * tilt[b, top]
    facing = np.abs(np.matmul(pt, qn.transpose(0, 2, 1)))
    crosses = np.einsum("btk,btk->bt", facing, wt) <= GRAZING * count[b, top]
    size = np.where(candidate[b, top] & crosses, size, np.inf)
    pick = np.argmin(size, axis=1)
    clear = np.isfinite(size[b[:, 0], pick])
    best = np.where(clear, top[b[:, 0], pick], -1)
    # every plane runs into the rim, but some only into the rim: the ball is too small
    too_small = ~clear & (may_cross & rim_cut & ~border_cut).any(axis=1)
    return best, clear, too_small


def _connected_from_seed(pts: np.ndarray, mask: np.ndarray, link: float) -> np.ndarray:
    """Members reachable from column 0 (the seed) in steps shorter than `link`.

    This is where we depart from the paper's min_D rotating-line split (section 3.2): a
    plane that cuts two legs gives two rings, and keeping only the ring connected to the
    seed subsumes the split without a per-shape min_D.
    """
    # rows of similar member counts together: the (B, m, m) work pads to each group's widest
    size = mask.sum(axis=1)
    order = np.argsort(size, kind="stable")
    reach = np.zeros(mask.shape, bool)
    for lo in range(0, len(order), 64):
        rows = order[lo : lo + 64]
        m = int(size[rows].max())
        reach[rows, :m] = _reach(pts[rows, :m], mask[rows, :m], link)
    return reach


def _reach(pts: np.ndarray, mask: np.ndarray, link: float) -> np.ndarray:
    # squared distances by the Gram identity: no (B, m, m, 3) temporary; in float32, the
    # precision the ball's points come in (four times faster than float64 here)
    p = pts.astype(np.float32, copy=False)
    sq = np.einsum("bmc,bmc->bm", p, p)
    d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * np.matmul(p, p.transpose(0, 2, 1))
    adj = ((d2 < link * link) & mask[:, :, None] & mask[:, None, :]).astype(np.float32)
    reach = np.zeros(mask.shape, bool)
    reach[:, 0] = True
    for _ in range(mask.shape[1]):
        # one step further: a batched matrix-vector product instead of a boolean any()
        grown = reach | (np.matmul(adj, reach[..., None].astype(np.float32))[..., 0] > 0)
        if np.array_equal(grown, reach):
            break
        reach = grown
    return reach


def _spread(dist: np.ndarray, member: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 5th and 95th percentile of each row's member distances."""
    d = np.sort(np.where(member, dist, np.inf), axis=1)
    count = member.sum(axis=1)
    lo = np.take_along_axis(d, (0.05 * np.maximum(count - 1, 0)).astype(np.int64)[:, None], axis=1)[:, 0]
    hi = np.take_along_axis(d, (0.95 * np.maximum(count - 1, 0)).astype(np.int64)[:, None], axis=1)[:, 0]
    return lo, hi


def _second_gap(rel: np.ndarray, member: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """The second-widest angular gap (radians) between the members around the centre."""
    ang = np.arctan2(np.einsum("bkc,bc->bk", rel, e2), np.einsum("bkc,bc->bk", rel, e1))
    ang = np.sort(np.where(member, ang, np.inf), axis=1)
    count = member.sum(axis=1)
    with np.errstate(invalid="ignore"):  # inf - inf past the last member
        gaps = np.diff(ang, axis=1)
    gaps[~np.isfinite(gaps)] = 0.0
    # the gap across +-pi, from the last member back to the first
    last = np.take_along_axis(ang, np.maximum(count - 1, 0)[:, None], axis=1)[:, 0]
    wrap = ang[:, 0] + 2.0 * np.pi - last
    gaps = np.concatenate([gaps, wrap[:, None]], axis=1)
    gaps.sort(axis=1)
    return np.where(count >= 3, gaps[:, -2], np.pi)


def _centre(pts: np.ndarray, w: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Slice centre robust to a missing arc: a least-squares circle in the plane, falling
    back to the centroid where the fit is ill-posed (too few points, a straight arc)."""
    count = np.maximum(w.sum(axis=1), 1.0)
    centroid = np.einsum("bk,bkc->bc", w, pts) / count[:, None]
    x = np.einsum("bkc,bc->bk", pts, e1)
    y = np.einsum("bkc,bc->bk", pts, e2)
    a = np.stack([x, y, np.ones_like(x)], axis=2) * w[..., None]
    rhs = (x * x + y * y) * w
    ata = np.einsum("bki,bkj->bij", a, a)
    atb = np.einsum("bki,bk->bi", a, rhs)
    det = np.linalg.det(ata)
    ok = np.abs(det) > 1e-12 * np.maximum(np.einsum("bii->b", ata), 1e-30) ** 3
    sol = np.zeros((len(w), 3))
    if ok.any():
        sol[ok] = np.linalg.solve(ata[ok], atb[ok][..., None])[..., 0]
    cx, cy = sol[:, 0] / 2.0, sol[:, 1] / 2.0
    fitted = cx[:, None] * e1 + cy[:, None] * e2
    # the plane offset of the slab's points is kept from the centroid
    normal = np.cross(e1, e2)
    fitted += np.einsum("bc,bc->b", centroid, normal)[:, None] * normal
    spread = np.einsum("bk,bk->b", w, np.linalg.norm(pts - centroid[:, None], axis=2)) / count
    sane = ok & np.all(np.isfinite(fitted), axis=1)
    sane &= np.linalg.norm(fitted - centroid, axis=1) < 1.0 * spread
    return np.where(sane[:, None], fitted, centroid)


def sweep_angles(angle_step: float) -> tuple[np.ndarray, np.ndarray]:
    """The two sweeps' angles in radians: about the normal over [0°, 180°), and tilts that
    stop one step short of ±90°, where the plane would be the tangent plane. A step that
    divides 180° within float32 rounding divides it: 5° read back from single precision
    (4.99999985°) must sweep the same planes as 5° (not one more, a copy of the first)."""
    step = np.radians(angle_step)
    slack = 1e-3 * step
    alphas = np.arange(0.0, np.pi - slack, step)
    phis = np.arange(-np.pi / 2 + step, np.pi / 2 - step + slack, step)
    return alphas, phis


def optimal_cuts(
    grid: Grid,
    grid_normals: np.ndarray,
    border: np.ndarray,
    seeds: np.ndarray,
    normals: np.ndarray,
    rho: float,
    thickness: float,
    angle_step: float,
    link: float,
    check: Callable[[], None] | None = None,
    exact: bool = True,
) -> Cuts:
    """Optimal cutting planes for `seeds` among the points of `grid` within `rho`;
    `grid_normals` are their unoriented normals and `border` flags the grid points on an
    open border of the scan. `exact`: seeds the fast sweep leaves without a ring are swept
    again on each plane's piece through the seed (_best_plane_exact)."""
    alphas, phis = sweep_angles(angle_step)
    half = thickness / 2.0
    batches: list[Cuts] = []

    # seeds in order of their candidate count, so that a batch pads little
    ptr, idx = grid.radius(seeds, rho)
    counts = np.diff(ptr)
    by_count = np.argsort(counts, kind="stable")
    seeds, normals, counts = seeds[by_count], normals[by_count], counts[by_count]
    idx = idx[run_positions(ptr[by_count], counts)]
    ptr = np.concatenate([[0], np.cumsum(counts)])
    per_seed = (int(np.median(counts)) if len(counts) else 0) + 1
    batch = max(8, _BUDGET // max(per_seed * max(len(alphas), len(phis)), 1))
    for lo in range(0, len(seeds), batch):
        if check is not None:
            check()
        hi = min(lo + batch, len(seeds))
        p = seeds[lo:hi]
        n = normals[lo:hi] / np.linalg.norm(normals[lo:hi], axis=1, keepdims=True)
        sub_ptr = ptr[lo : hi + 1] - ptr[lo]
        sub_idx = idx[ptr[lo] : ptr[hi]]
        width = int(np.diff(sub_ptr).max(initial=0)) + 1
        rows = csr_rows(sub_ptr)
        cols = 1 + np.arange(len(sub_idx)) - sub_ptr[rows]
        q = np.zeros((hi - lo, width, 3), np.float32)  # column 0 is the seed itself
        mask = np.zeros((hi - lo, width), bool)
        mask[:, 0] = True
        q[rows, cols] = grid.points[sub_idx] - p[rows]
        mask[rows, cols] = True
        qn = np.zeros((hi - lo, width, 3), np.float32)
        qn[:, 0] = n
        qn[rows, cols] = grid_normals[sub_idx]
        grid_idx = np.full((hi - lo, width), -1, np.int64)  # the seed's own column is no grid point
        grid_idx[rows, cols] = sub_idx
        on_border = np.zeros((hi - lo, width), bool)
        on_border[rows, cols] = border[sub_idx]
        rim = np.einsum("bkc,bkc->bk", q, q) > (0.9 * rho) ** 2

        feats = _features(q, qn, rim, on_border)
        cuts = _cut_batch(q, qn, n, p, mask, grid_idx, feats, alphas, phis, rho, half, link, exact=False)
        # where the slab also caught another part (a leg beside this one, an arm across the
        # ball's rim), only the seed's own piece of it is the slice: evaluated again so
        redo = np.flatnonzero(~(cuts.valid & cuts.closed)) if exact else np.zeros(0, np.int64)
        if len(redo):
            again = _cut_batch(q[redo], qn[redo], n[redo], p[redo], mask[redo], grid_idx[redo], feats[redo],
                               alphas, phis, rho, half, link, exact=True)
            better = again.valid & again.closed
            if better.any():
                keep = np.setdiff1d(np.arange(len(p)), redo[better])
                cuts = Cuts.join([cuts.take(keep), again.take(better)])
                cuts = cuts.take(np.argsort(np.concatenate([keep, redo[better]])))
        batches.append(cuts)
    if not batches:
        return Cuts(*(np.zeros((0, 3) if f.name in ("centre", "normal") else 1 if f.name == "member_ptr" else 0,
                               np.int64 if f.name.startswith("member_") else float) for f in fields(Cuts)))
    return Cuts.join(batches).take(np.argsort(by_count))


def _cut_batch(q: np.ndarray, qn: np.ndarray, n: np.ndarray, p: np.ndarray, mask: np.ndarray,
               grid_idx: np.ndarray, feats: np.ndarray, alphas: np.ndarray, phis: np.ndarray, rho: float,
               half: float, link: float, exact: bool) -> Cuts:
    """The two sweeps and the winning slice of a batch of seeds `p` (normals `n`), their
    ball's points `q` relative to them (column 0: the seed; `mask` which are real,
    `grid_idx` their grid indices, `feats` from _features). `exact`: every plane's slice
    is first reduced to the seed's connected piece (_best_plane_exact)."""
    u, v = frame(n)
    n32 = n.astype(np.float32)
    planes1 = np.cos(alphas)[None, :, None] * u[:, None] + np.sin(alphas)[None, :, None] * v[:, None]
    if exact:
        i1, clear1, small1 = _best_plane_exact(q, qn, n32, mask, feats, planes1.astype(np.float32), half, link,
                                               NEAR * rho)
    else:
        i1, clear1, small1 = _best_plane(q, qn, n32, mask, feats, planes1.astype(np.float32), half)
    best1 = planes1[np.arange(len(p)), np.maximum(i1, 0)]
    planes2 = np.cos(phis)[None, :, None] * best1[:, None] + np.sin(phis)[None, :, None] * n[:, None]
    if exact:
        # the untilted plane, sweep 1's winner, stays on the shortlist: the near part of a
        # tilted slab is the smaller, so the shortlist alone would prefer tilts
        i2, clear2, small2 = _best_plane_exact(q, qn, n32, mask, feats, planes2.astype(np.float32), half, link,
                                               NEAR * rho, listed=int(np.argmin(np.abs(phis))))
    else:
        i2, clear2, small2 = _best_plane(q, qn, n32, mask, feats, planes2.astype(np.float32), half)
    m = planes2[np.arange(len(p)), np.maximum(i2, 0)]

    # the winning slice, reduced to the part connected to the seed
    member = (np.abs(np.einsum("bkc,bc->bk", q, m.astype(np.float32))) < half) & mask
    pts, conn, order = _seed_pieces(q, member, link)
    gi = np.take_along_axis(grid_idx, order, axis=1)
    in_grid = conn & (gi >= 0)
    w = conn.astype(np.float64)
    e1, e2 = frame(m)
    centre_rel = _centre(pts, w, e1, e2)
    dist_c = np.linalg.norm(pts - centre_rel[:, None], axis=2)
    count = conn.sum(axis=1)
    radius = np.sum(dist_c * w, axis=1) / np.maximum(count, 1)
    reach = np.max(np.where(conn, np.linalg.norm(pts, axis=2), 0.0), axis=1)
    # a ring of fewer than ~10 points (radius under 1.5 spacings) is not resolved
    resolved = (count >= MIN_MEMBERS) & (radius >= 1.5 * link / 2.0)
    # a cross-section through P has its centre straight inside, along P's normal line
    inward = np.abs(np.einsum("bc,bc->b", centre_rel, n)) > ALIGNED * np.linalg.norm(centre_rel, axis=1)
    # ... and P lies on its ring: an arc cut off by a sparse patch (no ring closes
    # through it) has its centroid next to P
    inward &= np.linalg.norm(centre_rel, axis=1) >= ON_RING * radius
    # ... and the ring goes round its centre, with at most one wide gap (a hole): two
    # parts joined by a coarse level's link (two legs) leave two
    inward &= _second_gap(pts - centre_rel[:, None], conn, e1, e2) <= np.maximum(
        np.radians(SECOND_GAP), SPARSE_GAP * 2.0 * np.pi / np.maximum(count, 1))
    # ... and it is round enough: a ring's points all lie about one radius out (an
    # oval's from half to one and a half); a slab along the surface (two strips, the
    # centre between them) has points near its centre and far beyond
    near_c, far_c = _spread(dist_c, conn)
    inward &= (near_c >= ROUND[0] * radius) & (far_c <= ROUND[1] * radius)
    counts = in_grid.sum(axis=1)
    return Cuts(centre=p + centre_rel, normal=m, radius=radius, extent=np.max(np.where(conn, dist_c, 0.0), axis=1),
                closed=(reach < 0.85 * rho) & ~(small1 | small2), valid=resolved & inward & clear1 & clear2,
                members=count, resolved=radius >= 1.5 * link / 2.0, shaped=inward & clear1 & clear2,
                member_ptr=np.concatenate([[0], np.cumsum(counts)]), member_idx=gi[in_grid])


def _seed_pieces(q: np.ndarray, member: np.ndarray, link: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each row's slab members (`member` of the points `q`, column 0 the seed) compacted
    to the front, seed first: their positions, which are connected to the seed in steps
    shorter than `link`, and the column order that compacted them."""
    width = int(member.sum(axis=1).max())
    order = np.argsort(~member, axis=1, kind="stable")[:, :width]  # members first, seed first
    pts = np.take_along_axis(q, order[..., None], axis=1).astype(np.float64)
    conn = _connected_from_seed(pts, np.take_along_axis(member, order, axis=1), link)
    return pts, conn, order


def _best_plane_exact(q: np.ndarray, qn: np.ndarray, n: np.ndarray, mask: np.ndarray, feats: np.ndarray,
                      planes: np.ndarray, half: float, link: float, near: float,
                      listed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """_best_plane with each plane's slice first reduced to its piece connected to the
    seed: another part the slab passes through (a second leg, an arm reaching the rim of
    the ball) neither sizes the slice nor cuts it short. The connectivity search is costly,
    so it runs on a shortlist: the SHORTLIST planes by the size of their slab within `near`
    of the seed (where the seed's own ring lies) and the plane `listed`, then the same
    tests and size as _best_plane on each one's piece."""
    b = len(q)
    d = np.abs(np.matmul(planes, q.transpose(0, 2, 1)))  # (B,K,k)
    member = (d < half) & mask[:, None, :]
    close = np.einsum("bkc,bkc->bk", q, q) < near * near
    sums = np.matmul((member & close[:, None, :]).astype(np.float32), feats)
    count, inv, centre, rms, cos2 = _moments(sums, planes)
    shortlist = (count >= MIN_MEMBERS) & (cos2 <= GRAZING)
    rank = np.where(shortlist, rms * (1.0 + TILT * cos2), np.inf)
    if listed is not None:
        rank[:, listed] = np.where(shortlist[:, listed], -1.0, np.inf)
    t = min(SHORTLIST, planes.shape[1])
    top = np.argsort(rank, axis=1)[:, :t]  # (B,T)
    on_list = np.take_along_axis(shortlist, top, axis=1)
    rows = np.repeat(np.arange(b), t)
    pt = planes[rows, top.ravel()]  # (B*T,3)
    slab = member[rows, top.ravel()] & on_list.ravel()[:, None]
    slab[:, 0] = True  # the seed: a row with no listed plane still has its column
    pts, conn, order = _seed_pieces(q[rows], slab, link)
    w = conn.astype(np.float32)
    f = np.take_along_axis(feats[rows], order[..., None], axis=1)
    sums = np.einsum("rk,rkf->rf", w, f)
    count, inv, centre, _, cos2 = _moments(sums, pt)
    qn_piece = np.take_along_axis(qn[rows], order[..., None], axis=1)
    facing = np.einsum("rk,rk->r", np.abs(np.einsum("rkc,rc->rk", qn_piece, pt)), w) * inv
    size = np.einsum("rk,rk->r", np.linalg.norm(pts - centre[:, None], axis=2), w) * inv * (1.0 + TILT * cos2)
    may_cross = on_list.ravel() & (count >= MIN_MEMBERS) & (cos2 <= GRAZING) & (facing <= GRAZING)
    rim_cut, border_cut = sums[:, 5] > 0, sums[:, 6] > 0
    inward = np.abs(np.einsum("rc,rc->r", centre, n[rows])) > ALIGNED * np.linalg.norm(centre, axis=1)
    candidate = _prefer_whole((may_cross & ~rim_cut & inward).reshape(b, t), border_cut.reshape(b, t))
    size = np.where(candidate, size.reshape(b, t), np.inf)
    pick = np.argmin(size, axis=1)
    clear = np.isfinite(size[np.arange(b), pick])
    best = np.where(clear, top[np.arange(b), pick], -1)
    too_small = ~clear & (may_cross & rim_cut & ~border_cut).reshape(b, t).any(axis=1)
    return best, clear, too_small


def _moments(sums: np.ndarray, planes: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each slice's count, 1 / count, centroid, RMS radius and mean squared cosine of its
    members' normals against its plane, from its summed features (_features)."""
    count = sums[..., 0]
    inv = 1.0 / np.maximum(count, 1.0)
    centre = sums[..., 1:4] * inv[..., None]
    rms = np.sqrt(np.maximum(sums[..., 4] * inv - np.einsum("...c,...c->...", centre, centre), 0.0))
    return count, inv, centre, rms, _cos2(sums, planes) * inv


def _prefer_whole(candidate: np.ndarray, border_cut: np.ndarray) -> np.ndarray:
    """The candidates (seeds x planes) not cut short by the scan's border; where every
    plane runs into the border (a hole across the ring), the cut-short rings compete among
    themselves: the circle fit still finds their centre."""
    whole = candidate & ~border_cut
    return np.where(whole.any(axis=1, keepdims=True), whole, candidate)


def _cos2(sums: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Sum over a slice's members of (normal . m)^2, from their summed normal moments
    (columns 7-12 of _features)."""
    return (sums[..., 7] * m[..., 0] ** 2 + sums[..., 8] * m[..., 1] ** 2 + sums[..., 9] * m[..., 2] ** 2
            + 2.0 * (sums[..., 10] * m[..., 0] * m[..., 1] + sums[..., 11] * m[..., 0] * m[..., 2]
                     + sums[..., 12] * m[..., 1] * m[..., 2]))

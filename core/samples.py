# SPDX-License-Identifier: GPL-3.0-or-later
"""Seeded synthetic scans with exact ground truth: point clouds on unions of tubes.

Every shape is a few tubes (a dense centreline polyline with a radius per vertex) plus
one ball per junction, so that the tubes meeting there blend into a rounded union instead
of leaving notches. Points are drawn uniformly by area on every tube, cap and ball, and a
point is dropped when it lies inside another part: what remains is the surface of the
solid union with no interior points. The ground truth is the tubes' own centrelines, so a
skeleton can be scored against exactly what the points were drawn from.

`make_sample(shape, variant, n_points, seed)` is deterministic (bit-identical on numpy
1.26 and 2.x here); "noise", "heavy_noise" and "hole" are the "clean" cloud of the same (shape, seed)
with something done to it.

Precision: the centrelines are polylines within ~1e-4 r of the smooth curves the walls
are drawn around; where a tube both bends and changes radius (the quadruped's head) a
wall point's distance to the polyline differs from the radius there by up to ~2e-3 r.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import SliceRigError

SHAPES = ("tube", "bent_tube", "helix", "y_branch", "quadruped", "vase")
VARIANTS = ("clean", "noise", "hole", "nonuniform", "heavy_noise")

# Vertex spacing of every centreline, relative to the smallest radius of its tube. The
# truth needs <= 0.1; half that keeps the polyline within ~1e-4 r of the smooth curve,
# which is what the surface is drawn around.
_SPACING = 0.05
_HOLE_SHARE = 0.15  # share of n_points removed by the "hole" variant
_NOISE_SHARE = 0.01  # noise sigma relative to the bounding-box diagonal
_HEAVY_NOISE_SHARE = 0.03  # ... in the "heavy_noise" variant
_DENSITY_RATIO = 8.0  # densest / sparsest in the "nonuniform" variant


# eq=False: the fields are arrays, so a generated __eq__/__hash__ would be meaningless.
@dataclass(frozen=True, eq=False)
class Centreline:
    """Ground-truth curve-skeleton: a graph of dense polylines with the true tube radius."""

    nodes: np.ndarray  # (K,3) float64
    edges: np.ndarray  # (E,2) int64
    radius: np.ndarray  # (K,) float64
    junctions: int  # nodes of degree >= 3
    ends: int  # nodes of degree 1


@dataclass(frozen=True, eq=False)
class Sample:
    """A synthetic scan: surface points, their exact outward normals and the truth."""

    name: str
    points: np.ndarray  # (N,3) float64
    normals: np.ndarray  # (N,3) float64, unit, outward
    truth: Centreline


# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True, eq=False)
class _Tube:
    """One tube: centreline vertices and the differential data the surface sampler needs."""

    c: np.ndarray  # (K,3) centreline vertices
    r: np.ndarray  # (K,) radius
    t: np.ndarray  # (K,3) unit tangents
    u: np.ndarray  # (K,3) parallel-transported normal; v = t x u
    k: np.ndarray  # (K,3) curvature vector dt/ds
    start: int  # junction id at c[0], or -1 for a free end
    end: int  # junction id at c[-1], or -1


@dataclass(frozen=True, eq=False)
class _Shape:
    tubes: tuple[_Tube, ...]
    junctions: np.ndarray  # (J,3)
    capped: bool  # free ends get flat disc caps


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _minimal_rotations(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,3,3) rotations taking unit a[i] to unit b[i] about a x b (Rodrigues)."""
    w = np.cross(a, b)
    c = np.einsum("ij,ij->i", a, b)
    wx = np.zeros((len(a), 3, 3))
    wx[:, 0, 1], wx[:, 0, 2], wx[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    wx -= wx.transpose(0, 2, 1)
    return np.eye(3) + wx + (wx @ wx) / (1.0 + c)[:, None, None]


def _parallel_transport(t: np.ndarray) -> np.ndarray:
    """Rotation-minimising normals along tangents t, so frames never twist.

    Frenet frames flip at inflections and spin along a helix; parallel transport rotates
    each frame only by the minimal rotation between consecutive tangents. The running
    product of those rotations is a prefix scan, done in log2(K) batched matmuls.
    """
    rot = _minimal_rotations(t[:-1], t[1:])
    step = 1
    while step < len(rot):
        rot[step:] = rot[step:] @ rot[:-step]  # RHS is evaluated before the write
        step *= 2
    helper = np.eye(3)[np.argmin(np.abs(t[0]))]
    u0 = _unit(np.cross(t[0], helper))
    return np.vstack([u0, _unit(rot @ u0)])


def _make_tube(
    dense: np.ndarray, radius: Callable[[np.ndarray], np.ndarray], start: int = -1, end: int = -1
) -> _Tube:
    """Resample a finely evaluated curve at equal arc length and attach its frames.

    `radius` maps the arc-length fraction in [0, 1] to the tube radius.
    """
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    r_min = radius(np.linspace(0.0, 1.0, 2001)).min()
    n = max(2, int(np.ceil(s[-1] / (_SPACING * r_min))) + 1)
    target = np.linspace(0.0, s[-1], n)
    c = np.stack([np.interp(target, s, dense[:, j]) for j in range(3)], axis=1)
    r = radius(target / s[-1])
    t = np.empty_like(c)
    t[1:-1] = c[2:] - c[:-2]
    t[0], t[-1] = c[1] - c[0], c[-1] - c[-2]
    t = _unit(t)
    k = np.gradient(t, target, axis=0)
    return _Tube(c=c, r=r, t=t, u=_parallel_transport(t), k=k, start=start, end=end)


def _line(a, b, n: int = 64) -> np.ndarray:
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


def _bezier(p0, p1, p2, p3, n: int = 4096) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    m = 1 - s
    p = [np.asarray(q, float) for q in (p0, p1, p2, p3)]
    # Products, not powers: numpy versions round x**3 differently, and the clouds should
    # be bit-identical on every supported numpy.
    return m * m * m * p[0] + 3 * m * m * s * p[1] + 3 * m * s * s * p[2] + s * s * s * p[3]


def _join(*pieces: np.ndarray) -> np.ndarray:
    """Concatenate dense pieces that share their end points."""
    return np.vstack([pieces[0]] + [p[1:] for p in pieces[1:]])


def _const(value: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda s: np.full(np.shape(s), float(value))


def _profile(knots: list[float], values: list[float]) -> Callable[[np.ndarray], np.ndarray]:
    """Radius profile through (knot, value) pairs, smoothstep between them (C1, flat at knots)."""
    kn, va = np.asarray(knots, float), np.asarray(values, float)

    def f(s: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(kn, s, side="right") - 1, 0, len(kn) - 2)
        x = np.clip((s - kn[i]) / (kn[i + 1] - kn[i]), 0.0, 1.0)
        return va[i] + (va[i + 1] - va[i]) * x * x * (3 - 2 * x)

    return f


# ------------------------------------------------------------------------------ shapes


def _shape_tube() -> _Shape:
    tube = _make_tube(_line((0, 0, 0), (0, 0, 1.0)), _const(0.1))
    return _Shape((tube,), np.zeros((0, 3)), capped=False)


def _shape_bent_tube() -> _Shape:
    # 90 degree bend of radius 4r in the x-z plane between two straight parts of 3r.
    r, bend = 0.1, 0.4
    th = np.linspace(0.0, np.pi / 2, 2048)[:, None]
    arc = np.array([bend, 0.0, 0.3]) + bend * np.hstack([-np.cos(th), 0 * th, np.sin(th)])
    dense = _join(_line((0, 0, 0), (0, 0, 0.3)), arc, _line((bend, 0, 0.3 + bend), (bend + 0.3, 0, 0.3 + bend)))
    return _Shape((_make_tube(dense, _const(r)),), np.zeros((0, 3)), capped=True)


def _shape_helix() -> _Shape:
    # Tube radius r, helix radius 4r, pitch 5r: neighbouring turns stay 3r apart.
    r, big, pitch = 0.05, 0.2, 0.25
    th = np.linspace(0.0, 4 * np.pi, 8192)
    dense = np.stack([big * np.cos(th), big * np.sin(th), pitch * th / (2 * np.pi)], axis=1)
    return _Shape((_make_tube(dense, _const(r)),), np.zeros((0, 3)), capped=True)


def _shape_y_branch() -> _Shape:
    # Stem r 0.1 up to the junction at z 0.5; branches r 0.07, 0.55 long, 35 degrees
    # either side of vertical.
    j = np.array([0.0, 0.0, 0.5])
    a = np.radians(35.0)
    stem = _make_tube(_line((0, 0, 0), j), _const(0.1), end=0)
    left = _make_tube(_line(j, j + 0.55 * np.array([-np.sin(a), 0, np.cos(a)])), _const(0.07), start=0)
    right = _make_tube(_line(j, j + 0.55 * np.array([np.sin(a), 0, np.cos(a)])), _const(0.07), start=0)
    return _Shape((stem, left, right), j[None], capped=True)


def _shape_vase() -> _Shape:
    # r from r0 (neck, 80% up) to 2.5 r0 (belly, 30% up); 1.5 r0 at foot and lip.
    r0, height = 0.1, 1.2
    radius = lambda s: r0 * (1.75 + 0.75 * np.cos(2 * np.pi * (np.asarray(s) - 0.3)))  # noqa: E731
    tube = _make_tube(_line((0, 0, 0), (0, 0, height), 4096), radius)
    return _Shape((tube,), np.zeros((0, 3)), capped=False)


# Quadruped proportions (metres): x forward, y left, z up. Torso 2.75 leg radii, tail half
# a leg radius; about 1.46 m from tail tip to muzzle, 0.9 m tall at the head.
_Q_TORSO, _Q_LEG, _Q_TAIL = 0.11, 0.04, 0.02
_Q_HEIGHT = 0.55  # spine height; feet at z = 0
_Q_HIP, _Q_SHOULDER = -0.32, 0.32  # x of the two junctions
_Q_LEG_Y = 2 * _Q_LEG  # leg axes at +-2 r: one leg diameter of air between the legs


def _leg(x: float, side: float) -> np.ndarray:
    # Out of the junction sideways, a quarter circle of radius _Q_LEG_Y turning down (inside
    # the torso but for a slight haunch on the flank), then straight down to the ground.
    th = np.linspace(0.0, np.pi / 2, 2048)[:, None]
    d = _Q_LEG_Y
    arc = np.array([x, 0.0, _Q_HEIGHT - d]) + d * np.hstack([0 * th, side * np.sin(th), np.cos(th)])
    return _join(arc, _line((x, side * d, _Q_HEIGHT - d), (x, side * d, 0.0)))


def _shape_quadruped() -> _Shape:
    hip = np.array([_Q_HIP, 0.0, _Q_HEIGHT])
    shoulder = np.array([_Q_SHOULDER, 0.0, _Q_HEIGHT])
    neck_head = _bezier(shoulder, (0.44, 0, 0.70), (0.50, 0, 0.84), (0.72, 0, 0.80))
    # The neck thins from 0.08 to 0.05, the head swells to 0.08, the muzzle ends at 0.055.
    # It starts clearly thinner than the chest ball: a curved tube that starts as wide as
    # the ball is tangent to it around a whole circle, and there the inside tests of the
    # two (each exact only to ~1e-3 r) can remove both surfaces, leaving a slit.
    neck_r = _profile([0.0, 0.3, 0.55, 0.8, 1.0], [0.08, 0.05, 0.05, 0.08, 0.055])
    tail = _bezier(hip, (-0.45, 0, 0.58), (-0.58, 0, 0.50), (-0.72, 0, 0.36))
    tubes = (
        _make_tube(_line(hip, shoulder), _const(_Q_TORSO), start=0, end=1),
        _make_tube(neck_head, neck_r, start=1),
        _make_tube(tail, _const(_Q_TAIL), start=0),
        _make_tube(_leg(_Q_SHOULDER, +1), _const(_Q_LEG), start=1),
        _make_tube(_leg(_Q_SHOULDER, -1), _const(_Q_LEG), start=1),
        _make_tube(_leg(_Q_HIP, +1), _const(_Q_LEG), start=0),
        _make_tube(_leg(_Q_HIP, -1), _const(_Q_LEG), start=0),
    )
    return _Shape(tubes, np.stack([hip, shoulder]), capped=True)


_BUILDERS: dict[str, Callable[[], _Shape]] = {
    "tube": _shape_tube,
    "bent_tube": _shape_bent_tube,
    "helix": _shape_helix,
    "y_branch": _shape_y_branch,
    "quadruped": _shape_quadruped,
    "vase": _shape_vase,
}


def _truth(shape: _Shape) -> Centreline:
    """Merge the tubes' polylines into one graph; junction nodes come first."""
    nj = len(shape.junctions)
    nodes, radius, edges = [shape.junctions], [_ball_radii(shape)], []
    offset = nj
    for tube in shape.tubes:
        k = len(tube.c)
        first = 1 if tube.start >= 0 else 0
        last = k - 1 if tube.end >= 0 else k
        idx = np.empty(k, np.int64)
        idx[first:last] = offset + np.arange(last - first)
        if tube.start >= 0:
            idx[0] = tube.start
        if tube.end >= 0:
            idx[-1] = tube.end
        nodes.append(tube.c[first:last])
        radius.append(tube.r[first:last])
        edges.append(np.stack([idx[:-1], idx[1:]], axis=1))
        offset += last - first
    all_edges = np.vstack(edges)
    degree = np.bincount(all_edges.ravel(), minlength=offset)
    return Centreline(
        nodes=np.vstack(nodes),
        edges=all_edges,
        radius=np.concatenate(radius),
        junctions=int((degree >= 3).sum()),
        ends=int((degree == 1).sum()),
    )


def _ball_radii(shape: _Shape) -> np.ndarray:
    """Each junction's ball radius: the largest radius of the tube ends meeting there.

    The ball is then tangent to that widest tube, which is clean only if the tube is
    straight at the junction (the torso, the stem): keep it so when adding shapes.
    """
    radii = np.zeros(len(shape.junctions))
    for tube in shape.tubes:
        for junction, r in ((tube.start, tube.r[0]), (tube.end, tube.r[-1])):
            if junction >= 0:
                radii[junction] = max(radii[junction], r)
    return radii


# ----------------------------------------------------------------------------- sampling


def _sample_wall(tube: _Tube, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n points uniform by area on a tube wall, with their exact outward normals.

    The wall is X(s, phi) = c(s) + r(s) e(phi), e = cos(phi) u + sin(phi) v. With a
    parallel-transported frame, |dX/ds x dX/dphi| = r sqrt((1 - r k.e)^2 + r'^2): thinner
    on the inside of a bend, wider on a flaring radius. Segments are proposed by an upper
    bound of that density and points are accepted by the exact ratio.
    """
    length = np.linalg.norm(np.diff(tube.c, axis=0), axis=1)
    r_max = np.maximum(tube.r[:-1], tube.r[1:])
    k_norm = np.linalg.norm(tube.k, axis=1)
    k_max = np.maximum(k_norm[:-1], k_norm[1:])
    slope = np.diff(tube.r) / length
    bound = r_max * np.sqrt((1 + r_max * k_max) ** 2 + slope**2)
    cdf = np.cumsum(length * bound)
    accept = _wall_area(tube) / (2 * np.pi * cdf[-1])  # expected acceptance rate
    cdf /= cdf[-1]
    # One table of everything interpolated along a segment: a single gather per end.
    table = np.hstack([tube.c, tube.t, tube.u, tube.k, tube.r[:, None]])
    pts, nrm, have = [], [], 0
    while have < n:
        m = int((n - have) / accept * 1.05) + 64
        i = np.minimum(np.searchsorted(cdf, rng.random(m)), len(length) - 1)
        a = rng.random(m)[:, None]
        phi = rng.random(m) * (2 * np.pi)
        lo = table[i]
        g = lo + a * (table[i + 1] - lo)
        c, t, u, kk, r = g[:, 0:3], _unit(g[:, 3:6]), g[:, 6:9], g[:, 9:12], g[:, 12]
        u = _unit(u - np.einsum("ij,ij->i", u, t)[:, None] * t)
        e = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * np.cross(t, u)
        stretch = 1 - r * np.einsum("ij,ij->i", kk, e)
        density = r * np.sqrt(stretch**2 + slope[i] ** 2)
        ok = rng.random(m) * bound[i] < density
        pts.append((c + r[:, None] * e)[ok])
        nrm.append(_unit(stretch[:, None] * e - slope[i][:, None] * t)[ok])
        have += int(ok.sum())
    return np.vstack(pts)[:n], np.vstack(nrm)[:n]


def _wall_area(tube: _Tube) -> float:
    # Frustum areas; the bend term integrates to zero around the circle.
    length = np.linalg.norm(np.diff(tube.c, axis=0), axis=1)
    slope = np.diff(tube.r) / length
    return float(np.sum(np.pi * (tube.r[:-1] + tube.r[1:]) * length * np.sqrt(1 + slope**2)))


def _sample_disc(centre, normal, u, radius, n, rng) -> tuple[np.ndarray, np.ndarray]:
    rho = radius * np.sqrt(rng.random(n))[:, None]
    phi = rng.random(n)[:, None] * (2 * np.pi)
    v = np.cross(normal, u)
    pts = centre + rho * (np.cos(phi) * u + np.sin(phi) * v)
    return pts, np.broadcast_to(normal, pts.shape).copy()


def _sample_ball(centre, radius, n, rng) -> tuple[np.ndarray, np.ndarray]:
    nrm = _unit(rng.standard_normal((n, 3)))
    return centre + radius * nrm, nrm


def _inside_tube(x: np.ndarray, tube: _Tube, block: int = 8) -> np.ndarray:
    """Mask of points strictly inside the solid tube (by a relative 1e-6 of the radius).

    Consecutive segments are grouped in blocks with a bounding sphere, so only the few
    blocks near a point are measured exactly: linear in N, not N x segments. Beyond a
    free end the solid stops at the cap plane; at a joined end the rounded end of the
    last segment is kept, which the junction ball contains anyway.
    """
    nv = len(tube.c)
    nblk = -(-(nv - 1) // block)
    # Blocked vertices (nblk, block+1); the last block is padded with zero-length segments.
    vid = np.minimum(np.arange(nblk)[:, None] * block + np.arange(block + 1), nv - 1)
    verts, rad = tube.c[vid], tube.r[vid]
    seg = verts[:, 1:] - verts[:, :-1]
    seg_sq = np.maximum(np.einsum("bkj,bkj->bk", seg, seg), 1e-300)
    centre = verts.mean(axis=1)
    reach = np.linalg.norm(verts - centre[:, None], axis=2).max(axis=1) + rad.max(axis=1)
    free_lo = np.zeros(seg_sq.shape, bool)
    free_hi = np.zeros(seg_sq.shape, bool)
    free_lo[0, 0] = tube.start < 0
    free_hi[(nv - 2) // block, (nv - 2) % block] = tube.end < 0

    inside = np.zeros(len(x), bool)
    lo, hi = tube.c.min(0) - tube.r.max(), tube.c.max(0) + tube.r.max()
    cand = np.flatnonzero(np.all((x > lo) & (x < hi), axis=1))
    for first in range(0, len(cand), 16384):
        pid = cand[first : first + 16384]
        p = x[pid]
        qi, bi = np.nonzero(np.linalg.norm(p[:, None] - centre[None], axis=2) < reach[None])
        if len(qi) == 0:
            continue
        v, d, rr = verts[bi], seg[bi], rad[bi]  # (P, block(+1), ...)
        w = p[qi][:, None] - v[:, :-1]
        tt = np.einsum("pkj,pkj->pk", w, d) / seg_sq[bi]
        beyond = (free_lo[bi] & (tt < 0)) | (free_hi[bi] & (tt > 1))
        tt = np.clip(tt, 0.0, 1.0)
        w -= tt[..., None] * d
        r = (rr[:, :-1] + tt * (rr[:, 1:] - rr[:, :-1])) * (1 - 1e-6)
        hit = ((np.einsum("pkj,pkj->pk", w, w) < r * r) & ~beyond).any(axis=1)
        inside[pid[qi[hit]]] = True
    return inside


@dataclass(frozen=True, eq=False)
class _Part:
    area: float
    draw: Callable[[int, np.random.Generator], tuple[np.ndarray, np.ndarray]]
    tube: int = -1  # owning tube (wall or cap), never tested against itself
    ball: int = -1  # owning junction ball


def _parts(shape: _Shape) -> list[_Part]:
    parts = []
    for i, tube in enumerate(shape.tubes):
        parts.append(_Part(_wall_area(tube), lambda n, g, tb=tube: _sample_wall(tb, n, g), tube=i))
        if not shape.capped:
            continue
        for end, sign, junction in ((0, -1.0, tube.start), (-1, 1.0, tube.end)):
            if junction < 0:
                c, nrm, u, r = tube.c[end], sign * tube.t[end], tube.u[end], tube.r[end]
                draw = lambda n, g, c=c, nrm=nrm, u=u, r=r: _sample_disc(c, nrm, u, r, n, g)  # noqa: E731
                parts.append(_Part(float(np.pi * r * r), draw, tube=i))
    for j, (centre, r) in enumerate(zip(shape.junctions, _ball_radii(shape))):
        parts.append(_Part(4 * np.pi * r * r, lambda n, g, c=centre, r=r: _sample_ball(c, r, n, g), ball=j))
    return parts


def _sample_union(
    shape: _Shape,
    n: int,
    rng: np.random.Generator,
    thin: Callable[[np.ndarray], np.ndarray] | None = None,
    keep_rate: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """n points uniform by area on the surface of the union, in random order.

    Each round draws candidates on all parts in proportion to their area and drops the
    ones inside another part; the survivors are uniform on the union's surface, so
    rounds can be pooled and any random subset of the pool kept. `thin` (a keep-mask of
    candidate points) makes the density non-uniform; it runs before the inside tests
    because it is cheap and they are not. `keep_rate` is a first guess of the share of
    candidates kept.
    """
    parts = _parts(shape)
    areas = np.array([p.area for p in parts])
    ball_r = _ball_radii(shape)
    pts, nrm, have = [], [], 0
    while have < n:
        m = int(np.ceil((n - have) / keep_rate * 1.05)) + 64
        counts = rng.multinomial(m, areas / areas.sum())
        kept = 0
        for part, count in zip(parts, counts):
            if count == 0:
                continue
            p, q = part.draw(int(count), rng)
            if thin is not None:
                keep = thin(p)
                p, q = p[keep], q[keep]
            drop = np.zeros(len(p), bool)
            for i, tube in enumerate(shape.tubes):
                if i != part.tube:
                    drop |= _inside_tube(p, tube)
            for j, centre in enumerate(shape.junctions):
                if j != part.ball:
                    drop |= np.linalg.norm(p - centre, axis=1) < ball_r[j] * (1 - 1e-6)
            pts.append(p[~drop])
            nrm.append(q[~drop])
            kept += int((~drop).sum())
        keep_rate = max(kept / m, 0.01)
        have += kept
    pick = rng.permutation(have)[:n]
    return np.vstack(pts)[pick], np.vstack(nrm)[pick]


# ----------------------------------------------------------------------------- variants


def _axes(lo: np.ndarray, hi: np.ndarray) -> tuple[int, int]:
    """The longest bounding-box axis, and the next axis after it (x -> y -> z -> x)."""
    main = int(np.argmax(hi - lo))
    return main, (main + 1) % 3


def _punch_hole(points: np.ndarray, normals: np.ndarray, remove: int) -> np.ndarray:
    """Keep-mask that removes `remove` points facing one side, in one band along the shape.

    Candidates are the points whose normal points along +side (the axis after the longest
    one); the band is the run of `remove` candidates around their median position along
    the longest axis. A slice through the band misses one arc of its ring, so its plain
    centroid is pulled to the other side: that is what this variant tests.
    """
    main, side = _axes(points.min(0), points.max(0))
    cand = np.flatnonzero(normals[:, side] > 0)
    order = cand[np.argsort(points[cand, main], kind="stable")]
    remove = min(remove, len(order))
    first = max(0, len(order) // 2 - remove // 2)
    keep = np.ones(len(points), bool)
    keep[order[first : first + remove]] = False
    return keep


def _density(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Acceptance probability: 1/_DENSITY_RATIO at lo rising smoothly (smoothstep) to 1 at hi."""
    s = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return _DENSITY_RATIO ** (s * s * (3 - 2 * s) - 1)


def _sample_nonuniform(
    shape: _Shape, truth: Centreline, n: int, base: np.random.Generator, extra: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """n points whose density follows _density along the longest axis (rejection)."""
    # The extent and the expected acceptance come from the truth (area ~ radius x length),
    # known before sampling, so the first round is about the right size.
    lo = (truth.nodes - truth.radius[:, None]).min(0)
    hi = (truth.nodes + truth.radius[:, None]).max(0)
    main, _ = _axes(lo, hi)
    a, b = truth.nodes[truth.edges[:, 0]], truth.nodes[truth.edges[:, 1]]
    area = np.linalg.norm(b - a, axis=1) * truth.radius[truth.edges].mean(axis=1)
    rate = float(np.sum(area * _density((a[:, main] + b[:, main]) / 2, lo[main], hi[main])) / area.sum())

    def thin(p: np.ndarray) -> np.ndarray:
        return extra.random(len(p)) < _density(p[:, main], lo[main], hi[main])

    return _sample_union(shape, n, base, thin, keep_rate=rate)


def make_sample(shape: str, variant: str = "clean", n_points: int = 20000, seed: int = 0) -> Sample:
    """A seeded synthetic scan of `shape` (one of SHAPES) in `variant` (one of VARIANTS).

    - clean: n_points uniform by area on the surface, exact outward normals.
    - noise: the clean points moved by N(0, sigma) along uniformly random directions,
      sigma = 1% of the bounding-box diagonal; normals stay the clean ones.
    - heavy_noise: the same with sigma = 3% of the diagonal (on the quadruped about a
      leg's radius).
    - hole: the clean points minus round(0.15 * n_points) points on one side of one band,
      so the result has ~0.85 * n_points points (n_points counts before the removal).
    - nonuniform: n_points whose density falls smoothly by a factor of 8 along the
      longest axis (rejection sampling of a larger uniform draw).

    The same arguments give identical arrays; the clean cloud of (shape, seed) does not
    depend on the variant.
    """
    if shape not in _BUILDERS:
        raise SliceRigError(f"Unknown sample shape {shape!r}; choose one of {', '.join(SHAPES)}.")
    if variant not in VARIANTS:
        raise SliceRigError(f"Unknown sample variant {variant!r}; choose one of {', '.join(VARIANTS)}.")
    if int(n_points) < 1 or int(seed) < 0:
        raise SliceRigError("A sample needs n_points >= 1 and a seed >= 0.")
    n_points, seed = int(n_points), int(seed)
    geometry = _BUILDERS[shape]()
    truth = _truth(geometry)
    base = np.random.default_rng([seed, SHAPES.index(shape)])
    extra = np.random.default_rng([seed, SHAPES.index(shape), 1 + VARIANTS.index(variant)])
    name = f"{shape}-{variant}"

    if variant == "nonuniform":
        points, normals = _sample_nonuniform(geometry, truth, n_points, base, extra)
        return Sample(name, points, normals, truth)

    points, normals = _sample_union(geometry, n_points, base)
    if variant in ("noise", "heavy_noise"):
        share = _NOISE_SHARE if variant == "noise" else _HEAVY_NOISE_SHARE
        sigma = share * np.linalg.norm(points.max(0) - points.min(0))
        direction = _unit(extra.standard_normal((n_points, 3)))
        points = points + direction * (sigma * extra.standard_normal(n_points))[:, None]
    elif variant == "hole":
        keep = _punch_hole(points, normals, int(round(_HOLE_SHARE * n_points)))
        points, normals = points[keep], normals[keep]
    return Sample(name, points, normals, truth)


def quadruped_cloud(n_points: int = 20000, seed: int = 0) -> Sample:
    """The built-in demo scan: a clean four-legged animal about 1.5 m long."""
    return make_sample("quadruped", "clean", n_points, seed)

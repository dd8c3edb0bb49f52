# SPDX-License-Identifier: GPL-3.0-or-later
"""A curve-skeleton tree -> armature bones an animator can pose.

The tree is cut into chains (paths between nodes whose degree is not 2) and rooted at
its most central junction; every chain becomes a few bones of equal arc length lying on
the skeleton polyline and pointing away from the root. A non-deforming "root" bone per
tree gives one handle that moves the whole rig.

Names say what each chain is (core/chains.py: spine, neck and head, tail, leg_fore,
leg_hind, arm, branch) and follow Blender's mirror rules: a side letter after the last
separator of the base name ("leg_fore.L"), then the number extension ("leg_fore.L.001").
Blender strips the number, flips the side and puts the number back, so "arm.L.003" <->
"arm.R.003" under Flip Names, Symmetrize and Paste X-Flipped. Sides come from a detected
mirror plane and name the body's own left and right; paired chains get the same bone
count so that every bone has its counterpart.

Rolls: each bone's local X (Blender's bend axis: y x z) is the mirror-plane normal made
perpendicular to the bone, parallel-transported along the chain. Bones in or parallel to
the mirror plane then all bend in that plane when rotated about X, and mirrored bones
get mirrored frames, which is what Blender's symmetric tools expect.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .chains import Chain, label_chains
from .errors import SliceRigError
from .graph import connected_parts

SHORT_CHAIN = 0.5  # chains shorter than this many radii of their first node give no bones
MIRROR_TOLERANCE = 1.0  # mirrored chains pair when they match within this many radii (mean)
_SAMPLES = 16  # points per chain when comparing chains for the mirror test
_UP = np.array([0.0, 0.0, 1.0])  # Blender's world up


@dataclass(frozen=True, eq=False)
class Bones:
    """An armature in world space; bones are ordered so that a parent comes first."""

    names: tuple[str, ...]
    head: np.ndarray  # (B,3)
    tail: np.ndarray  # (B,3)
    parent: np.ndarray  # (B,) int64, -1 for a root
    connected: np.ndarray  # (B,) bool: head == parent's tail (Blender use_connect)
    z_axis: np.ndarray  # (B,3) unit, perpendicular to the bone: its local Z (sets the roll)
    chain: np.ndarray  # (B,) int64 chain id, -1 for the root control bones
    # Blender's use_deform: control bones (the root, an artist's IK targets) get no weights.
    # None means every bone deforms, so a rebind can build Bones from a plain bone list.
    deform: np.ndarray = field(default=None)  # type: ignore[assignment]
    # what each chain is (core/chains.py): chain_kind[chain[i]] of bone i; () when unknown
    chain_kind: tuple[str, ...] = ()
    radius: np.ndarray | None = None  # (B,) the skeleton's radius at each bone's middle; None when unknown

    def __post_init__(self) -> None:
        if self.deform is None:
            object.__setattr__(self, "deform", np.ones(len(self.head), bool))

    def __len__(self) -> int:
        return len(self.head)


@dataclass
class _Chain:
    points: np.ndarray  # (k,3) polyline from the root side outwards
    radius: np.ndarray  # (k,)
    parent: int  # chain whose end this chain starts from, -1 at the root
    tree: int

    @property
    def length(self) -> float:
        return float(_arc(self.points)[-1])

    @property
    def mean_radius(self) -> float:
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        if seg.sum() <= 0:
            return float(self.radius.mean())
        return float(np.sum(seg * 0.5 * (self.radius[:-1] + self.radius[1:])) / seg.sum())


def skeleton_to_bones(nodes: np.ndarray, edges: np.ndarray, radius: np.ndarray, bone_length: float = 2.5,
                      min_bones_per_chain: int = 1, root_bone: bool = True, up: str = "+z") -> Bones:
    """Bones along a curve-skeleton forest (nodes (M,3), edges (E,2), radius (M,)).

    `up` is the scan's up direction ("+z", "-y", ...; "auto": +z unless another axis
    stands the skeleton on its legs far better, see upright_rotation): what the chain
    labels, the ground and the root's place are read against.

    Each chain gets ceil(length / (bone_length * its mean radius)) bones, at least
    `min_bones_per_chain`. With `root_bone`, every tree gets a non-deforming "root" bone,
    parent of the chains that start at its root joint: on the ground (the scan's lowest
    point, z up, see `_ground`) under that joint, lying along the body (the mirror plane's forward
    axis, else the skeleton's longest horizontal extent), as engines and Rigify place
    the root; exports carry it as the one bone that does not deform.
    """
    nodes, edges, radius = _check(nodes, edges, radius)
    if up == "auto":
        found = upright_rotation(nodes, edges, radius)
        up = found[0] if found is not None else "+z"
    if up not in _UPRIGHT:
        raise SliceRigError(f"Unknown up direction {up!r}: use auto or one of {', '.join(_UPRIGHT)}")
    turn = _UPRIGHT[up]
    b = _bones_z_up(nodes if up == "+z" else nodes @ turn.T, edges, radius, bone_length, min_bones_per_chain, root_bone)
    if up == "+z":
        return b
    return replace(b, head=b.head @ turn, tail=b.tail @ turn, z_axis=b.z_axis @ turn)


def _bones_z_up(nodes, edges, radius, bone_length, min_bones_per_chain, root_bone) -> Bones:
    """skeleton_to_bones with z up."""
    if not (np.isfinite(bone_length) and bone_length > 0):
        raise SliceRigError(f"Bone length must be a positive number of radii; got {bone_length}.")
    if int(min_bones_per_chain) < 1:
        raise SliceRigError(f"Each chain needs at least one bone; got min_bones_per_chain={min_bones_per_chain}.")

    adj = _adjacency(len(nodes), edges)
    chains: list[_Chain] = []
    roots: list[tuple[np.ndarray, float]] = []  # per tree: root position, radius
    for tree in _components(adj):
        found = _rooted_chains(nodes, radius, adj, tree, len(roots), len(chains))
        if found is None:
            continue
        root_pos, root_r, tree_chains = found
        roots.append((root_pos, root_r))
        chains.extend(tree_chains)
    if not chains:
        raise SliceRigError("The skeleton has no edges of non-zero length, so there is nothing to put bones on. "
                            "Check that the scan is a tube-like shape and extract the skeleton again.")

    keep = _keep_chains(chains)
    kept = np.flatnonzero(keep)
    mirror = _find_mirror([chains[c] for c in kept])
    lateral = mirror[0] if mirror is not None else _fallback_lateral(nodes)
    pair = [-1] * len(kept)  # among the kept chains
    for a, b in (mirror[2] if mirror is not None else []):
        pair[a], pair[b] = b, a
    ground = _ground(nodes, edges, radius)
    labels = label_chains([Chain(chains[c].points, chains[c].mean_radius, _kept_parent(chains, keep, c, kept),
                                 chains[c].tree) for c in kept],
                          pair, (mirror[0], mirror[1]) if mirror is not None else None, ground)
    side, base = [""] * len(chains), [""] * len(chains)
    for k, c in enumerate(kept):
        side[c], base[c] = labels.side[k], labels.base[k]

    counts = [max(int(min_bones_per_chain), int(np.ceil(c.length / (bone_length * c.mean_radius) - 1e-9)))
              for c in chains]
    for a, b in enumerate(labels.pair):
        if b >= 0:  # every bone needs its mirrored counterpart
            counts[kept[a]] = max(counts[kept[a]], counts[kept[b]])
    refs = (lateral, _UP if abs(lateral[2]) < 0.7 else np.array([1.0, 0.0, 0.0]))

    out = _Out()
    root_index = [-1] * len(roots)
    if root_bone:
        along = labels.forward if labels.forward is not None else _along_ground(nodes, lateral if mirror is not None else None)
        for t, (pos, r) in enumerate(roots):
            head = np.array([pos[0], pos[1], ground])
            tree_nodes = np.concatenate([chains[c].points for c in range(len(chains)) if chains[c].tree == t])
            sign = 1.0 if (tree_nodes.mean(axis=0) - pos) @ along >= 0 else -1.0  # towards the body's bulk
            tail = head + sign * along * bone_length * r
            root_index[t] = out.add(["root" if t == 0 else f"root_{t + 1}"], head[None], tail[None], -1, -1,
                                    _chain_z(head[None], tail[None], (_UP, refs[0])), deform=False, radius=[r])

    last_bone = [-1] * len(chains)  # the bone a chain's children hang from
    numbered: dict[str, int] = {}  # bones so far per name base: chains of one base number on
    for c, chain in enumerate(chains):
        attach = last_bone[chain.parent] if chain.parent >= 0 else root_index[chain.tree]
        if not keep[c]:
            last_bone[c] = attach  # a merged stub: its children hang from its parent
            continue
        n = counts[c]
        pts = _resample(chain.points, n + 1)
        bone_names = _bone_names(base[c], n, numbered)
        z = _chain_z(pts[:-1], pts[1:], refs, side[c] == "R")
        s = _arc(chain.points)
        mid_r = np.interp((np.arange(n) + 0.5) * s[-1] / n, s, chain.radius)
        last_bone[c] = out.add(bone_names, pts[:-1], pts[1:], attach, out.chains, z, deform=True, radius=mid_r)
        out.kinds.append(labels.kind[int(np.searchsorted(kept, c))])
        out.chains += 1
    return out.bones(float(np.ptp(nodes, axis=0).max()) or 1.0)


def _kept_parent(chains: list[_Chain], keep: np.ndarray, c: int, kept: np.ndarray) -> int:
    """Index among the kept chains of the chain c hangs from (through merged stubs), or -1."""
    up = chains[c].parent
    while up >= 0 and not keep[up]:
        up = chains[up].parent
    return int(np.searchsorted(kept, up)) if up >= 0 else -1


def _bone_names(base: str, n: int, numbered: dict[str, int]) -> list[str]:
    """'spine.001'..., numbered on from the chains of the same base; the head chain's
    bones are the neck's ('neck.003') but for the last, 'head'."""
    stem = "neck" if base == "head" else base
    first = numbered.get(stem, 0)
    count = n - 1 if base == "head" else n
    numbered[stem] = first + count
    names = [f"{stem}.{first + i:03d}" for i in range(1, count + 1)]
    return names + ["head"] if base == "head" else names


# The six ways to stand a scan up: rotations taking each scene axis direction to +Z.
_UPRIGHT = {
    "+z": np.eye(3), "-z": np.diag([1.0, -1.0, -1.0]),
    "+y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "+x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
    "-x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
}
# another up must stand the skeleton better by more than a pair of straight legs (2.0): a
# four-legged scan (horse1 3.6, wolf 3.2, camel 2.8 once stood up) turns, while a Y or a
# figure (one pair) keeps its stored up
STAND_MARGIN = 2.5


def standing(bones: Bones) -> float:
    """How well the skeleton stands on legs, z up: the sum over the legs (core/chains.py:
    limbs that reach the ground) of how straight down they hang (drop / length, <= 1)."""
    total = 0.0
    for c, kind in enumerate(bones.chain_kind):
        if kind.startswith("leg"):
            idx = np.flatnonzero(bones.chain == c)
            length = float(np.linalg.norm(bones.tail[idx] - bones.head[idx], axis=1).sum())
            total += max(0.0, float(bones.head[idx[0], 2] - bones.tail[idx[-1], 2])) / max(length, 1e-300)
    return total


def upright_rotation(nodes: np.ndarray, edges: np.ndarray, radius: np.ndarray) -> tuple[str, np.ndarray] | None:
    """(axis, rotation) that stands the skeleton on its legs when its current z-up does
    not: of the six axis directions taken as up, the one whose legs hang straightest down
    (`standing`), if it beats the current up by STAND_MARGIN legs; else None. A
    four-legged scan stored lying, upside down or with another up axis is stood on its
    feet; a figure lying on its back stays (its legs do not hang), and so does anything
    with one pair of legs (a Y, a figure upside down: give its up axis)."""
    nodes, edges, radius = _check(nodes, edges, radius)
    score = {axis: standing(_bones_z_up(nodes @ r.T, edges, radius, 2.5, 1, True)) for axis, r in _UPRIGHT.items()}
    best = max(score, key=lambda a: (score[a], a == "+z"))
    if score[best] < score["+z"] + STAND_MARGIN:
        return None
    return best, _UPRIGHT[best]


class _Out:
    """Bones collected chain by chain, each chain's bones parented in a row."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.count = 0
        self.chains = 0
        self.kinds: list[str] = []

    def add(self, names, head, tail, attach: int, chain: int, z, deform: bool, radius) -> int:
        """Append a chain hanging from bone `attach`; returns the index of its last bone."""
        n = len(names)
        parent = np.concatenate([[attach], self.count + np.arange(n - 1)])
        self.names.extend(names)
        self.parts.append((head, tail, parent, np.full(n, chain), z, np.full(n, deform), np.asarray(radius, float)))
        self.count += n
        return self.count - 1

    def bones(self, scale: float) -> Bones:
        head, tail, parent, chain, z, deform, radius = (np.concatenate(x) for x in zip(*self.parts))
        parent = parent.astype(np.int64)
        gap = np.linalg.norm(head - tail[np.maximum(parent, 0)], axis=1)
        connected = (parent >= 0) & (gap <= 1e-9 * scale)
        return Bones(tuple(self.names), head, tail, parent, connected, z, chain.astype(np.int64), deform.astype(bool),
                     tuple(self.kinds), radius)


# ------------------------------------------------------------------------ input, graph


def _check(nodes, edges, radius) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(nodes, dtype=np.float64)
    e = np.asarray(edges)
    r = np.asarray(radius, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise SliceRigError(f"Skeleton nodes must be a non-empty (M, 3) array; got shape {p.shape}.")
    if e.size == 0:
        e = np.zeros((0, 2), np.int64)
    if e.ndim != 2 or e.shape[1] != 2 or not np.issubdtype(e.dtype, np.integer):
        raise SliceRigError(f"Skeleton edges must be an (E, 2) integer array of node pairs; got {e.shape} {e.dtype}.")
    e = e.astype(np.int64)
    if r.shape != (len(p),):
        raise SliceRigError(f"The skeleton needs one radius per node: {r.shape} radii for {len(p)} nodes.")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise SliceRigError("The skeleton has NaN or infinite coordinates or radii; extract it again.")
    if np.any(r <= 0):
        raise SliceRigError("Every skeleton radius must be positive; extract the skeleton again.")
    if len(e) and (e.min() < 0 or e.max() >= len(p) or np.any(e[:, 0] == e[:, 1])):
        raise SliceRigError("Skeleton edges refer to missing nodes or join a node to itself; extract it again.")
    if len(np.unique(np.sort(e, axis=1), axis=0)) != len(e):
        raise SliceRigError("The skeleton has duplicate edges; it must be a tree. Extract it again.")
    return p, e, r


def _adjacency(m: int, edges: np.ndarray) -> list[list[int]]:
    adj: list[list[int]] = [[] for _ in range(m)]
    for a, b in edges.tolist():
        adj[a].append(b)
        adj[b].append(a)
    return adj


def _components(adj: list[list[int]]) -> list[list[int]]:
    """Connected parts with at least one edge; SliceRigError if one has a loop."""
    parts = connected_parts(adj)
    for part in parts:
        if sum(len(adj[v]) for v in part) // 2 != len(part) - 1:
            raise SliceRigError("The skeleton has a loop, so it is not a tree and has no root to hang bones from. "
                                "Extract the skeleton again, or cut the loop.")
    return parts


def _paths(adj: list[list[int]], part: list[int]) -> list[list[int]]:
    """The tree cut at every node whose degree is not 2, each path once."""
    out, seen = [], set()
    for s in part:
        if len(adj[s]) == 2:
            continue
        for nb in adj[s]:
            if (s, nb) in seen:
                continue
            path = [s, nb]
            while len(adj[path[-1]]) == 2:
                a, b = adj[path[-1]]
                path.append(a if a != path[-2] else b)
            seen.add((path[-1], path[-2]))
            out.append(path)
    return out


def _rooted_chains(nodes, radius, adj, part, tree: int, offset: int):
    """(root position, root radius, chains oriented away from the root) of one tree.

    The root is the junction with the smallest (max + mean) geodesic distance to the
    ends: the joint an animator would pick to hold the shape. A tree without junctions
    is one chain, split at its middle into two chains pointing away from it."""
    paths = _paths(adj, part)
    if all(len(adj[v]) < 3 for v in part):
        path = paths[0]
        p, r = nodes[path], radius[path]
        s = _arc(p)
        if s[-1] <= 0:
            return None
        half = 0.5 * s[-1]
        j = int(np.searchsorted(s, half, side="left"))  # vertices before the middle: p[:j]
        i = int(np.searchsorted(s, half, side="right"))  # and after it: p[i:]
        mid = np.array([np.interp(half, s, p[:, k]) for k in range(3)])
        mid_r = float(np.interp(half, s, r))
        down = _Chain(np.vstack([mid, p[:j][::-1]]), np.concatenate([[mid_r], r[:j][::-1]]), -1, tree)
        up = _Chain(np.vstack([mid, p[i:]]), np.concatenate([[mid_r], r[i:]]), -1, tree)
        return mid, mid_r, [down, up]

    length = [float(_arc(nodes[q])[-1]) for q in paths]
    key_edges: dict[int, list[int]] = {}
    for k, q in enumerate(paths):
        key_edges.setdefault(q[0], []).append(k)
        key_edges.setdefault(q[-1], []).append(k)
    ends = [v for v in key_edges if len(adj[v]) == 1]

    def distances(src: int) -> dict[int, float]:
        dist, stack = {src: 0.0}, [src]
        while stack:
            v = stack.pop()
            for k in key_edges[v]:
                w = paths[k][-1] if paths[k][0] == v else paths[k][0]
                if w not in dist:
                    dist[w] = dist[v] + length[k]
                    stack.append(w)
        return dist

    def score(j: int) -> float:
        d = distances(j)
        to_ends = np.array([d[v] for v in ends])
        return float(to_ends.max() + to_ends.mean())

    root = min(sorted(v for v in key_edges if len(adj[v]) >= 3), key=score)
    chains: list[_Chain] = []
    queue, head = [(root, -1)], 0
    used = set()
    while head < len(queue):
        v, parent = queue[head]
        head += 1
        for k in key_edges[v]:
            if k in used:
                continue
            used.add(k)
            q = paths[k] if paths[k][0] == v else paths[k][::-1]
            chains.append(_Chain(nodes[q], radius[q], parent, tree))
            queue.append((q[-1], offset + len(chains) - 1))
    return nodes[root], float(radius[root]), chains


def _keep_chains(chains: list[_Chain]) -> np.ndarray:
    """Chains long enough for bones; stubs are twigs or junction scatter, not limbs."""
    keep = np.array([c.length >= SHORT_CHAIN * c.radius[0] for c in chains])
    tree = np.array([c.tree for c in chains])
    for t in np.unique(tree):
        if not keep[tree == t].any():  # a tiny shape still gets its bones
            keep[tree == t] = np.array([c.length > 0 for c in chains])[tree == t]
    return keep


# ------------------------------------------------------------------------- polylines


def _arc(p: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _resample(p: np.ndarray, n: int) -> np.ndarray:
    """n points at equal arc length along the polyline, both ends included."""
    s = _arc(p)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, p[:, j]) for j in range(3)], axis=1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


# ---------------------------------------------------------------------------- mirror


def _find_mirror(chains: list[_Chain]):
    """(normal, offset, pairs) of the plane the chains are mirror-symmetric about, or None.

    Candidates are the world axes and the principal axes of the skeleton through its
    length-weighted centroid; the plane is then refitted to the pairs it found (their
    differences give the normal, their midpoints the offset), which tolerates a scan that
    is a little rotated. A plane counts only if it pairs two chains and leaves at least
    one chain its own mirror image (a spine, a stem): a straight tube is symmetric about
    a plane across its middle, but its two halves are not a left and a right. The best
    plane explains the most skeleton length. `pairs` are (left, right) chain indices."""
    if len(chains) < 2:
        return None
    samples = np.stack([_resample(c.points, _SAMPLES) for c in chains])  # (C,K,3)
    length = np.array([c.length for c in chains])
    tol = MIRROR_TOLERANCE * np.array([c.mean_radius for c in chains])
    w = np.repeat(length / _SAMPLES, _SAMPLES)
    flat = samples.reshape(-1, 3)
    centroid = (flat * w[:, None]).sum(0) / max(w.sum(), 1e-300)
    cov = ((flat - centroid) * w[:, None]).T @ (flat - centroid)
    axes = np.vstack([np.eye(3), np.linalg.eigh(cov)[1].T])

    best, best_score = None, 0.0
    for n in axes:
        n = _orient(n)
        offset = float(centroid @ n)
        found = _pair(samples, length, tol, n, offset)
        if found is None:
            continue
        candidates = [(n, offset, found)]
        n2, offset2 = _refit(samples, found[0], n)
        refit = _pair(samples, length, tol, n2, offset2)
        if refit is not None:
            candidates.insert(0, (n2, offset2, refit))
        for n, offset, (pairs, score) in candidates:
            if score > best_score + 1e-12:
                best, best_score = (n, offset, pairs), score
    if best is None:
        return None
    n, offset, pairs = best
    sided = [(a, b) if samples[a].mean(0) @ n > samples[b].mean(0) @ n else (b, a) for a, b in pairs]
    return n, offset, sided


def _orient(n: np.ndarray) -> np.ndarray:
    """Unit normal whose largest world component is positive: +X (Blender's left) is .L."""
    n = n / np.linalg.norm(n)
    return n if n[np.argmax(np.abs(n))] > 0 else -n


def _pair(samples, length, tol, n, offset):
    """Greedy pairing of chains whose mirror images match: (pairs, explained length)."""
    mirrored = samples - 2.0 * ((samples @ n) - offset)[..., None] * n
    diff = np.linalg.norm(mirrored[:, None] - samples[None], axis=3).mean(axis=2)  # (C,C)
    back = np.linalg.norm(mirrored[:, None] - samples[None, :, ::-1], axis=3).mean(axis=2)
    cost = np.minimum(diff, back) / np.maximum(tol[:, None], tol[None, :])
    cost = np.minimum(cost, cost.T)
    used = np.zeros(len(samples), bool)
    pairs, explained, midline = [], 0.0, 0
    for flat in np.argsort(cost, axis=None, kind="stable"):
        a, b = divmod(int(flat), len(samples))
        if cost[a, b] > 1.0:
            break
        if a > b or used[a] or used[b]:
            continue
        used[a] = used[b] = True
        explained += length[a] + (length[b] if a != b else 0.0)
        if a != b:
            pairs.append((a, b))
        else:
            midline += 1
    return (pairs, explained) if pairs and midline else None


def _refit(samples, pairs, n):
    d = np.concatenate([samples[a] - samples[b] for a, b in pairs])
    d *= np.sign(d @ n)[:, None] + (d @ n == 0)[:, None]
    fitted = _orient(np.linalg.eigh(d.T @ d)[1][:, -1])
    mid = np.concatenate([0.5 * (samples[a] + samples[b]) for a, b in pairs])
    return fitted, float(np.mean(mid @ fitted))


def _fallback_lateral(nodes: np.ndarray) -> np.ndarray:
    """Without a mirror plane: the world axis most perpendicular to the shape's main axis,
    X before Y before Z, so a standing figure bends forward and a lying one sideways."""
    centred = nodes - nodes.mean(0)
    main = np.linalg.eigh(centred.T @ centred)[1][:, -1]
    along = np.round(np.abs(main), 6)
    return np.eye(3)[int(np.argmin(along))]


# ----------------------------------------------------------------------------- rolls


def _ground(nodes: np.ndarray, edges: np.ndarray, radius: np.ndarray) -> float:
    """The height of the scan's lowest point, from the skeleton: the lowest point of the
    round cross-section at each end of each edge (a tube lying flat reaches its radius
    below its axis, a standing one ends at its end node). An end node is the tip itself,
    on the scan's surface: no cross-section below it (a foot's last edge, a little
    tilted, would put the ground under the foot)."""
    d = nodes[edges[:, 1]] - nodes[edges[:, 0]]
    flat = np.sqrt(np.clip(1.0 - (d[:, 2] / np.maximum(np.linalg.norm(d, axis=1), 1e-300)) ** 2, 0.0, 1.0))
    inner = radius * (np.bincount(edges.ravel(), minlength=len(nodes)) != 1)
    low = np.minimum(nodes[edges[:, 0], 2] - inner[edges[:, 0]] * flat, nodes[edges[:, 1], 2] - inner[edges[:, 1]] * flat)
    return float(low.min())


def _along_ground(nodes: np.ndarray, lateral: np.ndarray | None) -> np.ndarray:
    """A horizontal unit direction along the body: across the mirror plane's normal (the
    body's forward axis), else the skeleton's widest horizontal principal axis."""
    if lateral is not None:
        forward = np.cross(lateral, _UP)
        if np.linalg.norm(forward) > 1e-6:
            return _unit(forward)
    flat = nodes[:, :2] - nodes[:, :2].mean(axis=0)
    if len(flat) >= 2 and np.ptp(flat, axis=0).max() > 0:
        axis = np.linalg.svd(flat, full_matrices=False)[2][0]
        return _unit(np.array([axis[0], axis[1], 0.0]))
    return np.array([1.0, 0.0, 0.0])


def _chain_z(head: np.ndarray, tail: np.ndarray, refs: tuple[np.ndarray, ...], right: bool = False) -> np.ndarray:
    """Local Z of each bone of a chain: X starts as the first reference direction made
    perpendicular to the bone where that is best conditioned, then is parallel-
    transported (minimal rotation between consecutive bones) both ways along the chain,
    so the frame never twists or flips.

    Mirrored bones need x_R = -M x_L (M the mirror): true of the plane normal itself, but
    a reference lying in the plane (the fallback for bones along the normal, e.g. arms
    in a T-pose) must be negated on the right side."""
    y = _unit(tail - head)
    for k, ref in enumerate(refs):
        ref = -ref if (right and k > 0) else ref
        proj = ref - (y @ ref)[:, None] * y
        norm = np.linalg.norm(proj, axis=1)
        start = int(np.argmax(norm))
        if norm[start] > 0.5:  # the bone is at least 30 degrees off the reference
            break
    x = np.zeros_like(y)
    x[start] = proj[start] / max(norm[start], 1e-300)
    for i in range(start + 1, len(y)):
        x[i] = _transport(x[i - 1], y[i - 1], y[i])
    for i in range(start - 1, -1, -1):
        x[i] = _transport(x[i + 1], y[i + 1], y[i])
    return _unit(np.cross(x, y))  # Blender: z = x cross y


def _transport(v: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """v rotated by the minimal rotation taking unit a to unit b, kept perpendicular to b."""
    c = float(a @ b)
    if c > -0.999:
        w = np.cross(a, b)
        v = v * c + np.cross(w, v) + w * (w @ v) / (1.0 + c)
    v = v - (v @ b) * b  # a hairpin has no minimal rotation: projecting is the best guess
    norm = np.linalg.norm(v)
    if norm < 1e-9:
        v = np.cross(b, np.eye(3)[int(np.argmin(np.abs(b)))])
        norm = np.linalg.norm(v)
    return v / norm

# SPDX-License-Identifier: GPL-3.0-or-later
"""What each chain of the armature is: spine, neck and head, tail, leg, arm, or branch.

Read from the skeleton's topology and geometry, z up, after the mirror plane has paired
the chains (core/bones.py):

- a *limb* is a mirrored pair's chain whose parent is not mirrored itself; a limb whose
  chains come down to the ground (within GROUND of the skeleton's height) is a leg, any
  other an arm; chains hanging from a limb are its digits (toe, finger);
- the *body line* is the longest run of chains lying in the mirror plane; between the
  first and the last junction where limbs hang from it, it is the spine; beyond, at one
  end the neck and head, at the other the tail;
- the head's end: the upper one of an upright body (with one end beyond the limbs: the
  head's when it leaves from the upper limb junction, or rises from the only one); else
  the arms' end when the body has arms and legs; else the thicker end (a head is thicker
  than a tail);
- the body's forward axis points from the tail's end to the head's (an upright body's,
  which its topology does not tell: where its feet point, if the skeleton has feet), and
  its left is up x forward (Blender's convention: a figure facing -Y has its left at +X),
  so .L/.R name the body's own sides; with two or more leg pairs the front ones are
  leg_fore, the back ones leg_hind;
- anything else (no mirror plane, chains off the plane, a plant, a neuron) is a branch:
  the fallback that always applies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GROUND = 0.15  # a limb ends on the ground within this share of the skeleton's height
# a chain lies in the mirror plane when its mirror image matches it as a mirrored pair must
# (core/bones.MIRROR_TOLERANCE = 1 mean radius): within half a radius of the plane on average
IN_PLANE = 0.5
LOOSE = 2.0  # legs in a stride (see _pair_loose) pair if their lengths are within this factor
# a foot: a leg's end within one of its radii of the leg's lowest point, reaching at least
# FOOT of its radii forward along the ground (a leg that ends straight down reaches none)
FOOT = 1.5
_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Chain:
    """What the labelling needs of a chain: its polyline away from the root, its
    mean radius, and the kept chain it hangs from (-1 at a tree's root)."""

    points: np.ndarray
    mean_radius: float
    parent: int
    tree: int

    @property
    def length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.points, axis=0), axis=1)))


@dataclass(frozen=True)
class Labels:
    kind: tuple[str, ...]  # per chain: spine, neck, head, tail, leg, arm, toe, finger, branch
    base: tuple[str, ...]  # per chain: the bone name base, e.g. "leg_fore.L", "spine", "branch.03"
    side: tuple[str, ...]  # per chain: "L", "R" or ""
    pair: tuple[int, ...]  # per chain: its mirrored counterpart, or -1
    forward: np.ndarray | None  # the body's forward axis, None without one


def label_chains(chains: list[Chain], pair: list[int], mirror: tuple[np.ndarray, float] | None,
                 ground: float) -> Labels:
    """Kinds, sides and name bases of `chains` (pair[c]: the mirrored chain of c, or -1).

    Legs in a stride fail the mirror test; they are paired here (see _pair_loose)."""
    n = len(chains)
    pair = list(pair)
    top = max(float(c.points[:, 2].max()) for c in chains) if chains else ground
    height = max(top - ground, 1e-300)
    low = [float(c.points[:, 2].min()) <= ground + GROUND * height for c in chains]  # reaches the ground
    midline = [False] * n
    if mirror is not None:
        normal, offset = mirror
        _pair_loose(chains, pair, low, [float(c.points[-1] @ normal - offset) for c in chains])
        midline = [pair[c] < 0 and np.mean(np.abs(chains[c].points @ normal - offset)) <= IN_PLANE * chains[c].mean_radius
                   for c in range(n)]
    kind = ["branch"] * n
    children: list[list[int]] = [[] for _ in range(n)]
    for c, ch in enumerate(chains):
        if ch.parent >= 0:
            children[ch.parent].append(c)

    limb_roots = [c for c in range(n) if pair[c] >= 0 and (chains[c].parent < 0 or pair[chains[c].parent] < 0)]
    for r in limb_roots:
        sub = _subtree(r, children)
        kind[r] = "leg" if any(low[c] for c in sub) else "arm"
        for c in sub[1:]:
            kind[c] = "toe" if kind[r] == "leg" else "finger"

    line = _body_line(chains, midline) if mirror is not None else []
    forward = _label_body(chains, line, limb_roots, kind) if line else None
    if forward is None and mirror is not None:
        forward = _feet_forward(chains, limb_roots, kind, mirror[0])

    side = _sides(chains, pair, mirror, forward)
    _fore_hind(chains, pair, limb_roots, kind, forward)
    return Labels(tuple(kind), _bases(chains, kind, side, pair), tuple(side), tuple(pair), forward)


def _pair_loose(chains: list[Chain], pair: list[int], low: list[bool], tip: list[float]) -> None:
    """Legs in a stride: unpaired chains that hang from one junction, reach the ground
    and end on opposite sides of the plane (tips more than IN_PLANE of their radius off
    it); the longest on each side pair while their lengths are within LOOSE."""
    groups: dict[tuple, list[int]] = {}
    for c in range(len(chains)):
        if pair[c] < 0 and low[c] and abs(tip[c]) > IN_PLANE * chains[c].mean_radius:
            groups.setdefault(_start_key(chains, c), []).append(c)
    length = [ch.length for ch in chains]
    for group in groups.values():
        pos = sorted((c for c in group if tip[c] > 0), key=lambda c: -length[c])
        neg = sorted((c for c in group if tip[c] < 0), key=lambda c: -length[c])
        for a, b in zip(pos, neg):
            if max(length[a], length[b]) <= LOOSE * max(min(length[a], length[b]), 1e-300):
                pair[a], pair[b] = b, a


def _subtree(root: int, children: list[list[int]]) -> list[int]:
    out, stack = [], [root]
    while stack:
        c = stack.pop()
        out.append(c)
        stack.extend(children[c])
    return out


def _body_line(chains: list[Chain], midline: list[bool]) -> list[int]:
    """The longest run of in-plane chains, as chain indices in order along it.

    Chains are edges between junctions: chain c runs from its start (its parent's end, or
    its tree's root) to its own end."""
    adj: dict[tuple, list[tuple[tuple, int]]] = {}
    for c in range(len(chains)):
        if midline[c]:
            a, b = _start_key(chains, c), ("end", c)
            adj.setdefault(a, []).append((b, c))
            adj.setdefault(b, []).append((a, c))
    length = [ch.length for ch in chains]

    def farthest(src: tuple) -> tuple[tuple, float, dict]:
        best, best_d, via = src, 0.0, {src: None}
        dist, stack = {src: 0.0}, [src]
        while stack:
            v = stack.pop()
            for w, c in adj[v]:
                if w not in dist:
                    dist[w], via[w] = dist[v] + length[c], (v, c)
                    stack.append(w)
                    if dist[w] > best_d:
                        best, best_d = w, dist[w]
        return best, best_d, via

    best_path: list[int] = []
    best_len, seen = 0.0, set()
    for s in adj:
        if s in seen:
            continue
        a, _, via = farthest(s)
        seen.update(via)
        b, d, via = farthest(a)
        if d > best_len:
            path, v = [], b
            while via[v] is not None:
                v, c = via[v]
                path.append(c)
            best_path, best_len = path, d
    return best_path


def _label_body(chains: list[Chain], line: list[int], limb_roots: list[int], kind: list[str]) -> np.ndarray | None:
    """Spine, neck, head and tail along the body line; returns the forward axis."""
    # the line's junctions in order: the start of its first chain, then each chain's far end
    junctions = _line_junctions(chains, line)
    def at(kinds: tuple[str, ...]) -> list[int]:  # where on the line limbs of these kinds hang
        return [junctions.index(_start_key(chains, r)) for r in limb_roots
                if kind[r] in kinds and _start_key(chains, r) in junctions]

    attached = set(at(("leg", "arm")))
    if not attached:
        for c in line:
            kind[c] = "spine"
        return None
    i0, i1 = min(attached), max(attached)
    for k, c in enumerate(line):  # chain k runs from junction k to junction k+1
        kind[c] = "spine" if i0 <= k < i1 else ""
    end_a, end_b = line[:i0], line[i1:]  # chain lists beyond the outer limbs, a: towards junction 0

    def tip(seg: list[int], at_start: bool) -> np.ndarray:
        c = seg[0] if at_start else seg[-1]
        return _oriented(chains, junctions, line, c)[0 if at_start else -1]

    pts = np.concatenate([chains[c].points for c in line])
    upright = np.ptp(pts[:, 2]) > np.ptp(pts[:, :2], axis=0).max()
    head_at_a = None
    if end_a and end_b and upright:
        head_at_a = tip(end_a, True)[2] > tip(end_b, False)[2]
    elif upright and (end_a or end_b):
        # one end beyond the limbs: the head's when it leaves from the upper of the outer
        # limb junctions; with all limbs at one, when it rises from there on the whole
        # (its tip may hang: an elephant's trunk)
        lone = end_a or end_b
        leaves, other = (_point(chains, junctions[k])[2] for k in ((i0, i1) if end_a else (i1, i0)))
        if i0 == i1:
            leaves, other = np.concatenate([chains[c].points[:, 2] for c in lone]).mean(), leaves
        head_at_a = bool(end_a) == (leaves > other)
    if head_at_a is None:
        arm_at, leg_at = at(("arm",)), at(("leg",))
        if arm_at and leg_at and np.mean(arm_at) != np.mean(leg_at):
            head_at_a = np.mean(arm_at) < np.mean(leg_at)
        else:
            thick_a = np.mean([chains[c].mean_radius for c in end_a]) if end_a else 0.0
            thick_b = np.mean([chains[c].mean_radius for c in end_b]) if end_b else 0.0
            if thick_a == thick_b:
                return None
            head_at_a = thick_a > thick_b
    head, tail = (end_a[::-1], end_b) if head_at_a else (end_b, end_a[::-1])  # both from the body outwards
    for k, c in enumerate(head):
        kind[c] = "head" if k == len(head) - 1 else "neck"
    for c in tail:
        kind[c] = "tail"
    front = junctions[0] if head_at_a else junctions[-1]
    back = junctions[-1] if head_at_a else junctions[0]
    forward = _point(chains, front) - _point(chains, back)
    forward = forward - (forward @ _UP) * _UP
    if upright or np.linalg.norm(forward) < 1e-9:
        return None  # an upright body's front is not in its topology
    return forward / np.linalg.norm(forward)


def _feet_forward(chains: list[Chain], limb_roots: list[int], kind: list[str], normal: np.ndarray) -> np.ndarray | None:
    """Where the feet point, when a body's topology gives no front (an upright figure):
    the legs that end in a foot (FOOT; the skeleton may miss one) point the same way
    (within 45 degrees of each other), along the body rather than across it; else None."""
    lateral = normal - (normal @ _UP) * _UP
    lateral = lateral / max(float(np.linalg.norm(lateral)), 1e-300)
    feet = []
    for r in (r for r in limb_roots if kind[r] == "leg"):
        p, rad = chains[r].points, chains[r].mean_radius
        low = np.flatnonzero(p[:, 2] <= p[:, 2].min() + rad)
        step = p[-1] - p[low[0]]  # from where the leg comes down to the ground to its end
        step = step - (step @ _UP) * _UP
        if np.linalg.norm(step) >= FOOT * rad:
            feet.append(step / np.linalg.norm(step))
    if not feet:
        return None
    mean = np.mean(feet, axis=0)
    if min(float(f @ mean) for f in feet) < np.cos(np.radians(22.5)) * np.linalg.norm(mean):
        return None  # (every foot within 22.5 degrees of their mean: two within 45 of each other)
    forward = mean - (mean @ lateral) * lateral
    if np.linalg.norm(forward) < np.cos(np.radians(45.0)) * np.linalg.norm(mean):
        return None  # the feet point sideways: no front to read
    return forward / np.linalg.norm(forward)


def _start_key(chains: list[Chain], c: int) -> tuple:
    return ("end", chains[c].parent) if chains[c].parent >= 0 else ("root", chains[c].tree)


def _line_junctions(chains: list[Chain], line: list[int]) -> list[tuple]:
    """Junction keys along the line: len(line) + 1 of them."""
    keys = []
    for k, c in enumerate(line):
        a, b = _start_key(chains, c), ("end", c)
        if k == 0:
            nxt = (_start_key(chains, line[1]), ("end", line[1])) if len(line) > 1 else ()
            keys.append(b if a in nxt else a)
            keys.append(a if a in nxt else b)
        else:
            keys.append(b if keys[-1] == a else a)
    return keys


def _point(chains: list[Chain], key: tuple) -> np.ndarray:
    kind, c = key
    if kind == "end":
        return chains[c].points[-1]
    return next(ch.points[0] for ch in chains if ch.tree == c and ch.parent < 0)


def _oriented(chains: list[Chain], junctions: list[tuple], line: list[int], c: int) -> np.ndarray:
    """Chain c's points in the line's direction (from junction 0 onwards; `junctions`:
    _line_junctions of the line)."""
    return chains[c].points if junctions[line.index(c)] == _start_key(chains, c) else chains[c].points[::-1]


def _sides(chains, pair, mirror, forward) -> list[str]:
    """L on the side of the mirror normal (+X first, see core/bones._orient), flipped to
    the body's own left (up x forward) when the forward axis is known."""
    side = [""] * len(chains)
    if mirror is None:
        return side
    normal, offset = mirror
    flip = forward is not None and np.cross(_UP, forward) @ normal < 0
    for a, b in enumerate(pair):
        if b > a:
            a_left = (chains[a].points.mean(0) @ normal - offset) >= (chains[b].points.mean(0) @ normal - offset)
            if flip:
                a_left = not a_left
            side[a], side[b] = ("L", "R") if a_left else ("R", "L")
    return side


def _fore_hind(chains, pair, limb_roots, kind, forward) -> None:
    """With two or more leg pairs along a known forward axis: leg_fore, leg_mid, leg_hind."""
    legs = [r for r in limb_roots if kind[r] == "leg"]
    if forward is None or len(legs) < 4:
        return
    along = {r: float(0.5 * (chains[r].points[0] + chains[pair[r]].points[0]) @ forward) for r in legs}
    order = sorted(legs, key=lambda r: -along[r])
    spread = along[order[0]] - along[order[-1]]
    for r in legs:
        if along[r] >= along[order[0]] - 0.25 * spread:
            kind[r] = "leg_fore"
        elif along[r] <= along[order[-1]] + 0.25 * spread:
            kind[r] = "leg_hind"
        else:
            kind[r] = "leg_mid"


def _bases(chains, kind, side, pair) -> tuple[str, ...]:
    """Unique name bases: one per kind and side ('leg_fore.L'), numbered from the second
    on ('leg_mid_2.L'); paired chains share their number; spine, neck, head and tail
    chains share one base each (their bones are numbered on along them); branches
    'branch.01', 'branch.02'."""
    base = [""] * len(chains)
    used: dict[str, int] = {}
    branches = 0
    for c in range(len(chains)):
        if base[c]:
            continue
        k = kind[c]
        if k in ("spine", "neck", "head", "tail"):
            base[c] = k
        elif k == "branch":  # never paired: a mirrored pair is a limb or its digits
            branches += 1
            base[c] = f"branch.{branches:02d}"
        else:
            used[k] = used.get(k, 0) + 1
            stem = k if used[k] == 1 else f"{k}_{used[k]}"
            base[c] = f"{stem}.{side[c]}" if side[c] else stem
            if pair[c] >= 0:
                base[pair[c]] = f"{stem}.{side[pair[c]]}"
    return tuple(base)

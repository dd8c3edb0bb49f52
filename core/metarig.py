# SPDX-License-Identifier: GPL-3.0-or-later
"""A Rigify metarig from the armature's labelled chains (core/chains.py).

Rigify (shipped with Blender) turns a metarig, an armature whose chains carry a
`rigify_type`, into a control rig: IK legs and arms with pole targets, a torso with hips
and chest controls, FK necks and tails. Each rig type wants a chain of its own shape, so
the chains are laid out again over the same skeleton:

- the spine runs from the hips (the tail's end of the body) to the chest, whatever
  junction the deform rig is rooted at: spines.basic_spine, at least 3 bones;
- neck and head from the chest outwards: spines.super_head; the tail from the hips:
  spines.basic_tail; both joined to the spine (connect_chain);
- a leg is 4 bones (thigh, shin, foot, toe: limbs.paw, which needs no heel), an arm 3
  (upper arm, forearm, hand: limbs.arm), one deform bone per bone (segments 1), named as
  Rigify names them (thigh_fore.L, ..., so the IK control is foot_fore_ik.L);
- toes, fingers and branches keep their deform bones: limbs.simple_tentacle.

Every metarig bone becomes one DEF- bone of the generated rig, so the scan is weighted to
those from its own slices (core/weights.py), as it is to the deform rig's bones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bones import Bones, _arc, _resample, _unit
from .weights import segment_distance

RIGIFY_TYPE = {"spine": "spines.basic_spine", "head": "spines.super_head", "tail": "spines.basic_tail",
               "leg": "limbs.paw", "arm": "limbs.arm", "other": "limbs.simple_tentacle"}
LEG = (("thigh", 0.3), ("shin", 0.3), ("foot", 0.25), ("toe", 0.15))  # bones and their shares of a leg
ARM = (("upper_arm", 0.4), ("forearm", 0.4), ("hand", 0.2))
DEF = "DEF-"  # Rigify's prefix of the deform bone made from each metarig bone


@dataclass(frozen=True, eq=False)
class MetaRig:
    names: tuple[str, ...]
    head: np.ndarray
    tail: np.ndarray
    parent: np.ndarray  # -1: none (Rigify adds its root)
    connected: np.ndarray
    z_axis: np.ndarray
    rigify_type: tuple[str, ...]  # on the first bone of each chain, "" elsewhere
    params: tuple[dict, ...]  # rigify_parameters of the first bone of each chain


def metarig(bones: Bones) -> MetaRig:
    """The metarig of a deform armature from core/bones.skeleton_to_bones (its chain kinds)."""
    chains: dict[int, list[int]] = {}
    for i in np.flatnonzero(bones.deform):
        chains.setdefault(int(bones.chain[i]), []).append(int(i))
    kind = {c: (bones.chain_kind[c] if c < len(bones.chain_kind) else "branch") for c in chains}
    poly = {c: np.vstack([bones.head[idx[0]], bones.tail[idx]]) for c, idx in chains.items()}
    parent_chain = {}
    for c, idx in chains.items():
        p = int(bones.parent[idx[0]])
        parent_chain[c] = int(bones.chain[p]) if p >= 0 and bones.deform[p] else -1

    out = _Out(bones)
    made: dict[int, list[int]] = {}  # deform chain -> its metarig bones
    spine = [c for c in chains if kind[c] == "spine"]
    neck = [c for c in chains if kind[c] in ("neck", "head")]
    tail = [c for c in chains if kind[c] == "tail"]
    spine_bones: list[int] = []
    if spine:
        path = _join([poly[c] for c in spine])
        towards = [poly[c][0] for c in neck] or []
        if towards and _dist(path[0], towards) < _dist(path[-1], towards):
            path = path[::-1]  # from the hips to the chest
        elif not towards and tail and _dist(path[-1], [poly[c][0] for c in tail]) < _dist(path[0], [poly[c][0] for c in tail]):
            path = path[::-1]
        n = max(3, sum(len(chains[c]) for c in spine))
        spine_bones = out.chain(_resample(path, n + 1), "spine", -1, "spine", {"pivot_pos": n // 2}, spine)
        for c in spine:
            made[c] = spine_bones
    if neck:
        path = _join([poly[c] for c in neck], start=out.tail[spine_bones[-1]] if spine_bones else None)
        n = max(2, sum(len(chains[c]) for c in neck))
        attach = spine_bones[-1] if spine_bones else -1
        names = [f"neck.{i:03d}" for i in range(1, n)] + ["head"]
        got = out.chain(_resample(path, n + 1), names, attach, "head", {"connect_chain": attach >= 0}, neck)
        for c in neck:
            made[c] = got
    if tail:
        path = _join([poly[c] for c in tail], start=out.head[spine_bones[0]] if spine_bones else None)
        n = max(2, sum(len(chains[c]) for c in tail))
        attach = spine_bones[0] if spine_bones else -1
        got = out.chain(_resample(path, n + 1), "tail", attach, "tail", {"connect_chain": attach >= 0}, tail)
        for c in tail:
            made[c] = got

    for c, idx in chains.items():
        if c in made:
            continue
        pc = parent_chain[c]
        candidates = made.get(pc, spine_bones) if pc >= 0 else spine_bones
        attach = out.nearest(candidates, poly[c][0])
        base = bones.names[idx[0]].rsplit(".", 1)[0]
        if kind[c].startswith("leg") or kind[c] == "arm":
            parts = LEG if kind[c].startswith("leg") else ARM
            got = out.chain(_shares(poly[c], [share for _, share in parts]), _limb_names(base, parts), attach,
                            "leg" if parts is LEG else "arm", {"segments": 1}, [c])
        else:
            got = out.chain(poly[c], base, attach, "other", {}, [c])
        made[c] = got
    return out.result()


class _Out:
    def __init__(self, bones: Bones) -> None:
        self.src = bones
        self.names: list[str] = []
        self.head: list[np.ndarray] = []
        self.tail: list[np.ndarray] = []
        self.parent: list[int] = []
        self.connected: list[bool] = []
        self.z: list[np.ndarray] = []
        self.types: list[str] = []
        self.params: list[dict] = []

    def chain(self, pts: np.ndarray, names, attach: int, rig: str, params: dict, sources: list[int]) -> list[int]:
        """Bones along pts (k+1 points -> k bones); names: a list, or a base numbered .001..."""
        k = len(pts) - 1
        if isinstance(names, str):
            names = [f"{names}.{i:03d}" for i in range(1, k + 1)]
        src = np.flatnonzero(np.isin(self.src.chain, sources) & self.src.deform)
        mid_src = 0.5 * (self.src.head[src] + self.src.tail[src])
        first = len(self.names)
        for i in range(k):
            y = _unit(pts[i + 1] - pts[i])
            near = src[np.argmin(np.linalg.norm(mid_src - 0.5 * (pts[i] + pts[i + 1]), axis=1))]
            z = self.src.z_axis[near] - (self.src.z_axis[near] @ y) * y
            if np.linalg.norm(z) < 1e-6:
                z = np.cross(y, np.eye(3)[int(np.argmin(np.abs(y)))])
            self.names.append(names[i])
            self.head.append(pts[i])
            self.tail.append(pts[i + 1])
            self.parent.append(attach if i == 0 else first + i - 1)
            self.connected.append(i > 0)
            self.z.append(_unit(z))
            self.types.append(RIGIFY_TYPE[rig] if i == 0 else "")
            self.params.append(params if i == 0 else {})
        return list(range(first, first + k))

    def nearest(self, candidates: list[int], point: np.ndarray) -> int:
        """The candidate bone whose segment passes nearest `point`, or -1 without any."""
        if not candidates:
            return -1
        h, t = np.array([self.head[i] for i in candidates]), np.array([self.tail[i] for i in candidates])
        return candidates[int(np.argmin(segment_distance(point[None], h, t)[0]))]

    def result(self) -> MetaRig:
        return MetaRig(tuple(self.names), np.array(self.head), np.array(self.tail), np.array(self.parent, np.int64),
                       np.array(self.connected), np.array(self.z), tuple(self.types), tuple(self.params))


def _limb_names(base: str, parts) -> list[str]:
    """Rigify's own limb names, qualified as the chain is: 'leg_fore.L' -> thigh_fore.L,
    shin_fore.L, foot_fore.L, toe_fore.L (so its IK control is foot_fore_ik.L); 'arm.R'
    -> upper_arm.R, forearm.R, hand.R; 'leg_2.L' -> thigh_2.L..."""
    stem, _, side = base.partition(".")
    qualifier = stem.split("_", 1)[1] if "_" in stem else ""
    return [f"{part}{'_' + qualifier if qualifier else ''}{'.' + side if side else ''}" for part, _ in parts]


def _dist(p: np.ndarray, points: list[np.ndarray]) -> float:
    return float(min(np.linalg.norm(p - q) for q in points))


def _join(polys: list[np.ndarray], start: np.ndarray | None = None) -> np.ndarray:
    """One polyline through chains that meet end to end (in any direction), from the end
    nearest `start` when given."""
    left = list(polys)
    if start is not None:
        first = min(range(len(left)), key=lambda i: min(np.linalg.norm(left[i][[0, -1]] - start, axis=1)))
    else:
        first = 0
    path = left.pop(first)
    if start is not None and np.linalg.norm(path[-1] - start) < np.linalg.norm(path[0] - start):
        path = path[::-1]
    while left:
        ends = [(min(np.linalg.norm(p[0] - path[-1]), np.linalg.norm(p[-1] - path[-1])), i) for i, p in enumerate(left)]
        _, i = min(ends)
        p = left.pop(i)
        p = p if np.linalg.norm(p[0] - path[-1]) <= np.linalg.norm(p[-1] - path[-1]) else p[::-1]
        path = np.vstack([path, p[1:]])
    return path


def _shares(path: np.ndarray, shares: list[float]) -> np.ndarray:
    return _at(path, np.concatenate([[0.0], np.cumsum(shares) / np.sum(shares)]))


def _at(path: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    s = _arc(path)
    t = fractions * s[-1]
    return np.stack([np.interp(t, s, path[:, j]) for j in range(3)], axis=1)

# SPDX-License-Identifier: GPL-3.0-or-later
"""A basic control rig over the deform armature, without any add-on ("two trees").

The deform bones keep their own tree (root, spine, legs..., the one that exports and
that the vertex groups name) and follow a second tree by Copy Transforms:

- CTRL-root on the ground (the deform root's place) moves everything;
- CTRL-body at the root joint (the body's centre, where the chains meet) carries the
  body: every chain that hangs from the root hangs from it;
- every bone of the spine, neck, head, tail, arms and branches has an FK control
  CTRL-<bone>, parented as the bones are;
- every leg (a chain that ends on the ground, core/chains.py) is an IK chain of
  mechanism bones MCH-<bone>, reaching for CTRL-<leg>_ik.<side> at the foot (parented to
  CTRL-root, so moving the body keeps the feet planted) and bending towards a pole
  target CTRL-<leg>_pole.<side> in front of the knee.

Bone collections: Controls (shown), Deform and Mechanism (hidden).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .bones import Bones, _unit

CTRL, MCH = "CTRL-", "MCH-"
POLE_OUT = 0.5  # the pole target sits this many leg lengths in front of the knee
CONTROL_SIZE = 1.6  # FK circles are this many local radii across (out of the surface, easy to click)


@dataclass
class Controls:
    """Bones to add (world space) and constraints to set, by name."""

    names: list[str] = field(default_factory=list)
    head: list[np.ndarray] = field(default_factory=list)
    tail: list[np.ndarray] = field(default_factory=list)
    z_axis: list[np.ndarray] = field(default_factory=list)
    parent: list[str] = field(default_factory=list)  # a name among these or the deform bones, "" for none
    collection: list[str] = field(default_factory=list)  # Controls or Mechanism
    shape: list[str] = field(default_factory=list)  # "circle", "square", "sphere", "" (none)
    size: list[float] = field(default_factory=list)  # the shape's radius, scene units
    copy: dict[str, str] = field(default_factory=dict)  # deform bone -> the bone it copies transforms from
    ik: list[dict] = field(default_factory=list)  # bone, target, pole, chain_count, pole_angle

    def add(self, name, head, tail, z, parent, collection, shape, size) -> str:
        self.names.append(name)
        self.head.append(np.asarray(head, float))
        self.tail.append(np.asarray(tail, float))
        self.z_axis.append(_unit(np.asarray(z, float)))
        self.parent.append(parent)
        self.collection.append(collection)
        self.shape.append(shape)
        self.size.append(float(size))
        return name


def basic_controls(bones: Bones) -> Controls:
    """The control tree of `bones` (from core/bones.skeleton_to_bones: kinds and radii)."""
    if bones.radius is None or not bones.chain_kind:
        raise ValueError("basic_controls needs bones from skeleton_to_bones (chain kinds and radii)")
    out = Controls()
    names = bones.names
    radius = np.asarray(bones.radius, float)
    length = np.linalg.norm(bones.tail - bones.head, axis=1)
    legs = {int(c) for c, k in enumerate(bones.chain_kind) if k.startswith("leg")}
    control_of: dict[str, str] = {}  # deform tree bone -> the bone its children's controls hang from

    for i in np.flatnonzero(bones.parent < 0):  # the roots (one per tree) and the body on each
        root = out.add(CTRL + names[i], bones.head[i], bones.tail[i], bones.z_axis[i], "", "Controls", "square",
                       2.0 * length[i])
        out.copy[names[i]] = root
        joint = _root_joint(bones, i)
        body = out.add(CTRL + ("body" if i == 0 else f"body_{names[i]}"), joint,
                       joint + (bones.tail[i] - bones.head[i]) * 0.5, bones.z_axis[i], root, "Controls", "circle",
                       3.0 * radius[i])
        control_of[names[i]] = body

    i = 0
    n = len(names)
    while i < n:
        if bones.parent[i] < 0:
            i += 1
            continue
        chain = int(bones.chain[i])
        run = [i]
        while run[-1] + 1 < n and bones.chain[run[-1] + 1] == chain and bones.parent[run[-1] + 1] == run[-1]:
            run.append(run[-1] + 1)
        hang = control_of[names[bones.parent[i]]]
        if chain in legs and len(run) >= 2:
            _ik_leg(out, bones, run, hang, radius, length)
            for j in run:
                control_of[names[j]] = MCH + names[j]
        else:
            for k, j in enumerate(run):
                parent = hang if k == 0 else CTRL + names[run[k - 1]]
                out.add(CTRL + names[j], bones.head[j], bones.tail[j], bones.z_axis[j], parent, "Controls", "circle",
                        0.5 * CONTROL_SIZE * radius[j])
                out.copy[names[j]] = CTRL + names[j]
                control_of[names[j]] = CTRL + names[j]
        i = run[-1] + 1
    return out


def _root_joint(bones: Bones, root: int) -> np.ndarray:
    """Where the chains hanging from root bone `root` start (the skeleton's root joint)."""
    kids = np.flatnonzero(bones.parent == root)
    return bones.head[kids].mean(axis=0) if len(kids) else bones.head[root]


def _ik_leg(out: Controls, bones: Bones, run: list[int], hang: str, radius, length) -> None:
    names = bones.names
    base = names[run[0]].rsplit(".", 1)[0]  # "leg_fore.L"
    stem, _, side = base.partition(".")
    suffix = f".{side}" if side else ""
    for k, j in enumerate(run):
        out.add(MCH + names[j], bones.head[j], bones.tail[j], bones.z_axis[j],
                hang if k == 0 else MCH + names[run[k - 1]], "Mechanism", "", 0.0)
        out.copy[names[j]] = MCH + names[j]
    top, foot = bones.head[run[0]], bones.tail[run[-1]]
    leg_length = float(length[run].sum())
    r = float(radius[run[-1]])
    forward = bones.tail[run[-1]] - bones.head[run[-1]]
    forward[2] = 0.0
    if np.linalg.norm(forward) < 1e-6 * leg_length:
        forward = np.cross(bones.z_axis[run[-1]], (0.0, 0.0, 1.0))  # across the bend axis
    forward = _unit(forward)
    root = CTRL + names[_root_of(bones, run[0])]  # feet and poles stay put when the body moves
    target = out.add(f"{CTRL}{stem}_ik{suffix}", foot, foot + forward * max(2.0 * r, 0.15 * leg_length),
                     (0.0, 0.0, 1.0), root, "Controls", "square", 1.5 * r)

    knee = bones.tail[run[(len(run) - 1) // 2]]
    line = _unit(foot - top)
    bend = knee - top - ((knee - top) @ line) * line
    if np.linalg.norm(bend) < 0.05 * leg_length:  # a straight leg: bend across its bend axis (bone X)
        x = np.cross(bones.tail[run[0]] - bones.head[run[0]], bones.z_axis[run[0]])
        bend = np.cross(x, line)
    pole_at = knee + _unit(bend) * POLE_OUT * leg_length
    pole = out.add(f"{CTRL}{stem}_pole{suffix}", pole_at, pole_at + np.array([0.0, 0.0, 1.0]) * 1.5 * r,
                   (1.0, 0.0, 0.0) if abs(line[0]) < 0.9 else (0.0, 1.0, 0.0), root, "Controls", "sphere", 0.8 * r)
    out.ik.append({"bone": MCH + names[run[-1]], "target": target, "pole": pole, "chain_count": len(run),
                   "pole_angle": pole_angle(bones, run[0], run[-1], pole_at)})


def _root_of(bones: Bones, i: int) -> int:
    while bones.parent[i] >= 0:
        i = int(bones.parent[i])
    return i


def pole_angle(bones: Bones, first: int, last: int, pole: np.ndarray) -> float:
    """Blender's IK pole angle that leaves the chain as it is at rest: minus the signed
    angle about the first bone from its X axis to the pole's direction (made
    perpendicular to the first bone within the plane of the chain and the pole)."""
    head, tail = bones.head[first], bones.tail[first]
    y = _unit(tail - head)
    x = np.cross(y, bones.z_axis[first])  # Blender: x = y cross z
    normal = np.cross(bones.tail[last] - head, pole - head)
    towards = np.cross(normal, tail - head)
    return float(-np.arctan2(np.cross(x, towards) @ y, x @ towards))

# SPDX-License-Identifier: GPL-3.0-or-later
"""Bones from a curve-skeleton: what an animator sees in the armature."""

from __future__ import annotations

import re

import numpy as np
import pytest

from slice_rig.core.bones import Bones, skeleton_to_bones
from slice_rig.core.errors import SliceRigError
from slice_rig.core.samples import make_sample


def line(a, b, n: int = 51) -> tuple[np.ndarray, np.ndarray]:
    nodes = np.linspace(np.asarray(a, float), np.asarray(b, float), n)
    return nodes, np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)


def truth(shape: str):
    t = make_sample(shape, "clean", 50).truth
    return t.nodes, t.edges, t.radius


def flip(name: str) -> str:
    """Blender's side flip for our names: the side letter before the number extension."""
    return re.sub(r"\.([LR])(\.\d{3})?$", lambda m: ".{}{}".format("R" if m[1] == "L" else "L", m[2] or ""), name)


def check_structure(b: Bones) -> None:
    n = len(b)
    assert len(b.names) == len(set(b.names)) == n
    assert np.all(b.parent < np.arange(n))  # a parent always comes first
    ok = b.connected
    assert np.allclose(b.head[ok], b.tail[b.parent[ok]])
    length = np.linalg.norm(b.tail - b.head, axis=1)
    assert np.all(length > 0)
    y = (b.tail - b.head) / length[:, None]
    assert np.allclose(np.linalg.norm(b.z_axis, axis=1), 1) and np.abs(np.sum(y * b.z_axis, axis=1)).max() < 1e-9


def test_tube_bone_count_follows_radius_and_bone_length():
    nodes, edges = line((0, 0, 0), (0, 0, 1))  # length 1, radius 0.1
    for bone_length, per_half in ((2.5, 2), (1.0, 5), (10.0, 1)):
        b = skeleton_to_bones(nodes, edges, np.full(len(nodes), 0.1), bone_length=bone_length)
        check_structure(b)
        assert b.deform.sum() == 2 * per_half  # root in the middle: two chains of ceil(0.5 / (L r))
        assert len(np.unique(b.chain[b.deform])) == 2
    b = skeleton_to_bones(nodes, edges, np.full(len(nodes), 0.1), bone_length=10.0, min_bones_per_chain=3)
    assert b.deform.sum() == 6


def test_tube_bones_lie_on_the_skeleton_and_point_away_from_the_root():
    nodes, edges = line((0, 0, 0), (0, 0, 1))
    b = skeleton_to_bones(nodes, edges, np.full(len(nodes), 0.1))
    check_structure(b)
    assert b.names[0] == "root" and not b.deform[0] and b.parent[0] == -1
    # on the ground (the standing tube's lowest point, its bottom end) under the root joint, lying flat
    assert np.allclose(b.head[0], (0, 0, 0)) and np.isclose(b.tail[0, 2], 0)
    bones = np.flatnonzero(b.deform)
    assert np.allclose(b.head[bones, :2], 0) and np.allclose(b.tail[bones, :2], 0)
    away = np.abs(b.tail[bones, 2] - 0.5) > np.abs(b.head[bones, 2] - 0.5)
    assert away.all()
    length = np.linalg.norm(b.tail[bones] - b.head[bones], axis=1)
    assert np.allclose(length, 0.25)  # equal arc length
    assert np.all(b.parent[bones] >= 0) and np.all(b.connected[bones] == (b.parent[bones] != 0))


def test_y_branch_roots_at_the_junction_with_three_chains():
    nodes, edges, radius = truth("y_branch")
    b = skeleton_to_bones(nodes, edges, radius)
    check_structure(b)
    ground = 0.0  # the stem stands on z = 0
    assert np.allclose(b.head[0], (0, 0, ground)) and np.isclose(b.tail[0, 2], ground), "the root lies on the ground"
    assert abs(b.tail[0, 0]) < 1e-9, "in the mirror plane, along the body"
    assert len(np.unique(b.chain[b.deform])) == 3
    firsts = [np.flatnonzero(b.chain == c)[0] for c in np.unique(b.chain[b.deform])]
    assert np.all(b.parent[firsts] == 0) and np.allclose(b.head[firsts], (0, 0, 0.5))
    # the branches are a mirrored pair, +x is .L (Blender's convention), the stem is not sided
    sided = [n for n in b.names if re.search(r"\.[LR]\.\d{3}$", n)]
    assert len(sided) == 8 and all(flip(n) in b.names for n in sided)
    left = [i for i, n in enumerate(b.names) if ".L." in n]
    assert np.all(b.tail[left, 0] > 0)


def test_quadruped_legs_are_paired_left_and_right():
    nodes, edges, radius = truth("quadruped")
    b = skeleton_to_bones(nodes, edges, radius)
    check_structure(b)
    names = list(b.names)
    left = [n for n in names if ".L." in n]
    right = [n for n in names if ".R." in n]
    assert len(left) == len(right) > 0
    assert all(flip(n) in names for n in left + right)
    legs = {n.rsplit(".", 1)[0] for n in left + right}
    assert len(legs) == 4  # two front, two hind
    for leg in legs:
        count = sum(n.startswith(leg + ".") for n in names)
        assert 3 <= count <= 10  # several bones per leg, not one per node
    spine = [n for n in names if n.startswith("spine")]
    assert 2 <= len(spine) <= 5
    # mirrored bones have mirrored heads and frames (y is the animal's left)
    mirror = np.array([1.0, -1.0, 1.0])
    for n in left:
        i, j = names.index(n), names.index(flip(n))
        assert np.allclose(b.head[i] * mirror, b.head[j], atol=1e-6)
        assert np.allclose(b.z_axis[i] * mirror, b.z_axis[j], atol=1e-6)
        assert b.tail[i, 1] > 0


@pytest.mark.parametrize("shape", ["bent_tube", "helix", "quadruped"])
def test_rolls_are_continuous_along_chains(shape):
    """Z turns with the bones and never twists or flips. Bones of one radius keep the
    turn between neighbours small enough (<= 15 degrees) for the chain to be smooth."""
    nodes, edges, radius = truth(shape)
    b = skeleton_to_bones(nodes, edges, radius, bone_length=1.0)
    check_structure(b)
    for c in np.unique(b.chain[b.deform]):
        z = b.z_axis[b.chain == c]
        assert len(z) > 1 and np.min(np.sum(z[1:] * z[:-1], axis=1)) > 0.9


def test_rolls_bend_mirrored_and_midline_chains_the_same_way():
    """Rotating about local X bends every bone of the quadruped in its sagittal plane."""
    nodes, edges, radius = truth("quadruped")
    b = skeleton_to_bones(nodes, edges, radius)
    y = (b.tail - b.head) / np.linalg.norm(b.tail - b.head, axis=1)[:, None]
    x = np.cross(y, b.z_axis)  # Blender: x = y cross z
    vertical = np.abs(y[:, 2]) > 0.99  # the straight part of the legs
    assert vertical.sum() >= 8 and np.all(x[vertical, 1] > 0.99)
    spine = [i for i, n in enumerate(b.names) if n.startswith("spine")]
    assert np.allclose(x[spine], (0, 1, 0), atol=1e-6)


def test_forest_gets_one_root_per_tree():
    a, ea = line((0, 0, 0), (0, 0, 1))
    c, ec = line((2, 0, 0), (2, 0, 1))
    b = skeleton_to_bones(np.vstack([a, c]), np.vstack([ea, ec + len(a)]), np.full(2 * len(a), 0.1))
    check_structure(b)
    assert [b.names[i] for i in np.flatnonzero(b.parent < 0)] == ["root", "root_2"]
    assert len(np.unique(b.chain[b.deform])) == 4
    without = skeleton_to_bones(np.vstack([a, c]), np.vstack([ea, ec + len(a)]), np.full(2 * len(a), 0.1),
                                root_bone=False)
    assert without.deform.all() and np.sum(without.parent < 0) == 4


def test_short_twig_at_a_junction_gets_no_bones():
    nodes, edges, radius = truth("y_branch")
    junction = int(np.argmax(np.bincount(edges.ravel())))
    twig = nodes[junction] + np.array([[0.0, 0.02, 0.0]])  # 0.2 radii long
    b = skeleton_to_bones(np.vstack([nodes, twig]), np.vstack([edges, [[junction, len(nodes)]]]),
                          np.append(radius, 0.05))
    assert len(np.unique(b.chain[b.deform])) == 3


def test_bad_skeletons_are_reported():
    nodes, edges = line((0, 0, 0), (0, 0, 1), 4)
    r = np.full(4, 0.1)
    with pytest.raises(SliceRigError, match="loop"):
        skeleton_to_bones(nodes, np.vstack([edges, [[3, 0]]]), r)
    with pytest.raises(SliceRigError, match="nothing to put bones on"):
        skeleton_to_bones(nodes, np.zeros((0, 2), np.int64), r)
    with pytest.raises(SliceRigError, match="radius"):
        skeleton_to_bones(nodes, edges, r[:3])
    with pytest.raises(SliceRigError, match="positive"):
        skeleton_to_bones(nodes, edges, r, bone_length=0)


# ----------------------------------------------------------------------- what chains are


def _turn(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _chain_tips(b: Bones) -> dict[str, np.ndarray]:
    """Name base -> the chain's last bone's tail ("neck" holds the head)."""
    tips = {}
    for i, n in enumerate(b.names):
        if b.deform[i]:
            tips["neck" if n == "head" else n.rsplit(".", 1)[0]] = b.tail[i]
    return tips


@pytest.mark.parametrize("turn", [0.0, 90.0, 200.0])
@pytest.mark.parametrize("mirrored", [False, True])
def test_a_quadrupeds_chains_are_named_for_what_they_are_on_its_own_left_and_right(turn, mirrored):
    """The sample dog (x forward, y its left, z up), turned about z and mirrored: legs
    fore and hind on the body's own sides, spine, neck and head, tail."""
    nodes, edges, radius = truth("quadruped")
    m = _turn(turn) @ np.diag([1.0, -1.0 if mirrored else 1.0, 1.0])
    b = skeleton_to_bones(nodes @ m.T, edges, radius)
    check_structure(b)
    tips = {k: v @ m for k, v in _chain_tips(b).items()}  # back in the dog's own frame
    assert set(tips) == {"spine", "neck", "tail", "leg_fore.L", "leg_fore.R", "leg_hind.L", "leg_hind.R"}
    assert "head" in b.names and sorted(set(b.chain_kind)) == ["head", "leg_fore", "leg_hind", "spine", "tail"]
    left = -1.0 if mirrored else 1.0  # a mirrored dog's left is at -y of its unmirrored frame
    for leg in ("leg_fore", "leg_hind"):
        assert tips[f"{leg}.L"][1] * left > 0 > tips[f"{leg}.R"][1] * left
        assert tips[f"{leg}.L"][2] < nodes[:, 2].min() + 0.1
    assert tips["leg_fore.L"][0] > 0 > tips["leg_hind.L"][0]
    assert tips["neck"][0] > 0.5 and tips["tail"][0] < -0.5


def _stick_figure(parts=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A standing figure facing -y (Blender's front view), mid-stride: hips at 1 m,
    chest at 1.45 m, head up to 1.75 m, arms hanging, the left leg (+x) forward; or
    `parts`, straight (start, end, radius) pieces."""
    parts = parts or [((0, 0, 1.0), (0, 0, 1.45), 0.12), ((0, 0, 1.45), (0, 0, 1.75), 0.09),
                      ((0, 0, 1.45), (0.45, 0.0, 1.0), 0.05), ((0, 0, 1.45), (-0.45, 0.0, 1.0), 0.05),
                      ((0, 0, 1.0), (0.12, -0.25, 0.0), 0.07), ((0, 0, 1.0), (-0.12, 0.15, 0.0), 0.07)]
    nodes, edges, radius = [], [], []
    ids = {}
    for a, b, r in parts:
        pts = np.linspace(a, b, 21)
        idx = []
        for p in pts:
            key = tuple(np.round(p, 9))
            if key not in ids:
                ids[key] = len(nodes)
                nodes.append(p)
                radius.append(r)
            idx.append(ids[key])
        edges += list(zip(idx[:-1], idx[1:]))
    return np.array(nodes), np.array(edges), np.array(radius)


def test_a_standing_figure_gets_legs_in_a_stride_arms_spine_and_head():
    b = skeleton_to_bones(*_stick_figure())
    check_structure(b)
    tips = _chain_tips(b)
    assert set(tips) == {"spine", "neck", "arm.L", "arm.R", "leg.L", "leg.R"}, sorted(tips)
    assert tips["leg.L"][0] > 0 > tips["leg.R"][0] and tips["arm.L"][0] > 0 > tips["arm.R"][0]
    assert tips["neck"][2] > 1.7  # the head is the top


def test_a_standing_figure_faces_where_its_feet_point():
    """Its topology gives an upright figure no front: its feet do. Feet pointing +y: the
    figure faces +y, so its left leg and arm are at -x; pointing -y, at +x."""
    for toe in (0.2, -0.2):
        b = skeleton_to_bones(*_stick_figure([
            ((0, 0, 1.0), (0, 0, 1.45), 0.12), ((0, 0, 1.45), (0, 0, 1.75), 0.09),
            ((0, 0, 1.45), (0.45, 0.0, 1.0), 0.05), ((0, 0, 1.45), (-0.45, 0.0, 1.0), 0.05),
            ((0, 0, 1.0), (0.12, 0, 0.05), 0.07), ((0.12, 0, 0.05), (0.12, toe, 0.0), 0.05),
            ((0, 0, 1.0), (-0.12, 0, 0.05), 0.07), ((-0.12, 0, 0.05), (-0.12, toe, 0.0), 0.05)]))
        check_structure(b)
        tips = _chain_tips(b)
        left = -np.sign(toe)  # up x forward: +y forward puts the left at -x
        assert tips["leg.L"][0] * left > 0 > tips["leg.R"][0] * left, (toe, tips["leg.L"])
        assert tips["arm.L"][0] * left > 0 > tips["arm.R"][0] * left, toe


def test_a_sitting_up_figure_whose_trunk_hangs_from_its_head_has_a_head_not_a_tail():
    """An elephant sitting up (its skeleton's legs and arms from one junction): the neck
    rises to the head, whose trunk hangs down in front, below the head's junction. Its
    ears are a limb pair too (arm_2), so the neck runs between limbs: a spine."""
    body, head = (0, 0, 0.5), (0, 0, 1.0)
    b = skeleton_to_bones(*_stick_figure([
        (body, head, 0.2), (head, (0, -0.3, 0.45), 0.06),  # neck, trunk
        (head, (0.3, 0.05, 1.1), 0.05), (head, (-0.3, 0.05, 1.1), 0.05),  # ears
        (body, (0.3, 0, 0.55), 0.08), (body, (-0.3, 0, 0.55), 0.08),  # arms
        (body, (0.15, 0, 0.0), 0.1), (body, (-0.15, 0, 0.0), 0.1)]))  # legs
    check_structure(b)
    assert sorted(set(b.chain_kind)) == ["arm", "head", "leg", "spine"], b.chain_kind
    tips = _chain_tips(b)
    assert tips["neck"][2] < 0.5, "the head chain is the trunk, down to its tip"
    assert tips["leg.L"][0] > 0 > tips["leg.R"][0] and tips["arm.L"][0] > 0 > tips["arm.R"][0]


def test_shapes_without_a_body_are_branches():
    """A tube, a helix, a plant: no mirror plane, so every chain is a numbered branch."""
    for shape in ("tube", "helix"):
        b = skeleton_to_bones(*truth(shape))
        check_structure(b)
        assert set(b.chain_kind) == {"branch"}
        assert all(re.fullmatch(r"branch\.\d\d\.\d{3}", n) for n in b.names[1:])


def test_up_names_the_chains_of_a_scan_lying_in_any_direction():
    """The sample dog turned so that its up is the scene's -y: with up "-y" (or "auto",
    which finds it) its legs are legs and the root lies on its ground, under it in -y."""
    nodes, edges, radius = truth("quadruped")
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # the dog's +z becomes -y
    lying = nodes @ turn.T
    as_is = skeleton_to_bones(lying, edges, radius)
    assert not any(k.startswith("leg") for k in as_is.chain_kind), "z up: its legs point sideways"
    for up in ("-y", "auto"):
        b = skeleton_to_bones(lying, edges, radius, up=up)
        check_structure(b)
        assert sorted(k for k in b.chain_kind if k.startswith("leg")) == ["leg_fore"] * 2 + ["leg_hind"] * 2
        assert abs(b.head[0, 1] - lying[:, 1].max()) < 0.05, "the root on the ground (its ground is at +y max)"

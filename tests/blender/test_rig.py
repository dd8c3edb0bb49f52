# SPDX-License-Identifier: GPL-3.0-or-later
"""The rig as a user animates it: a bent joint moves the scan rigidly away from the joint,
keyframes interpolate, and the pose survives a .blend round trip and a glTF export.

Two tubes with faces are rigged once per session and saved; each test opens that file.
Both are rotated and moved, so the armature placement is tested too: "tube" is scaled
evenly, "oval" unevenly (an elliptic cross-section in world space)."""

from __future__ import annotations

import math

import bpy
import numpy as np
import pytest
from mathutils import Matrix

import slice_rig
from slice_rig.core.samples import make_sample
from slice_rig.core.weights import BLEND
from test_operators import cloud_object, glb_json, select_only, tube_mesh, world_vertices

ANGLE = math.radians(60.0)


def rig_and_save(path: str, make_scans) -> str:
    """In an empty scene: `make_scans()` -> objects, Rig Selected on them, saved to `path`."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    slice_rig.register()
    try:
        scans = make_scans()
        bpy.context.view_layer.update()
        select_only(*scans)
        assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
        bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    finally:
        slice_rig.unregister()
    return path


@pytest.fixture(scope="session")
def rigged_tube(tmp_path_factory) -> str:
    """Path of a .blend with the tubes 'tube' and 'oval' auto-rigged, at rest."""
    def tubes():
        tube, oval = tube_mesh("tube"), tube_mesh("oval")
        tube.location = oval.location = (0.4, -0.3, 0.2)  # each is rigged from its own points
        tube.rotation_euler = oval.rotation_euler = (math.radians(30), 0.0, math.radians(45))
        tube.scale, oval.scale = (1.2, 1.2, 1.2), (1.2, 1.0, 0.9)
        return tube, oval

    return rig_and_save(str(tmp_path_factory.mktemp("rig") / "tube.blend"), tubes)


@pytest.fixture
def rig(rigged_tube, request):
    """(scan, armature) of a fresh copy of the rigged "tube" (or of the parametrised
    name), add-on registered."""
    slice_rig.register()
    bpy.ops.wm.open_mainfile(filepath=rigged_tube, load_ui=False)
    obj = bpy.data.objects[getattr(request, "param", "tube")]
    yield obj, obj.slice_rig.armature
    slice_rig.unregister()


BEND_CASES = pytest.mark.parametrize("rig", ["tube", "oval"], indirect=True)
TEAR = 3.0  # the bar: no rest-neighbour pair (8 nearest) stretched more than 3x, 99.9th percentile


def middle_bone(obj, arm):
    """A bone with a parent whose head is nearest the middle of the tube: its joint has
    scan on both sides."""
    middle = obj.matrix_world @ obj.data.vertices[len(obj.data.vertices) // 2].co
    bones = [b for b in arm.data.bones if b.parent is not None] or list(arm.data.bones)
    return min(bones, key=lambda b: (arm.matrix_world @ b.head_local - middle).length)


def subtree(bone) -> set[str]:
    return {bone.name} | {b.name for b in bone.children_recursive}


def own_bone(points: np.ndarray, obj, arm) -> np.ndarray:
    """Index into arm.data.bones of the deforming bone whose tube each point lies on: the
    least distance to the bone's segment less the bone's radius (the skeleton radius nearest
    the bone's middle). By distance to the axis alone, the belly behind a leg's first bone,
    which runs inside the torso from the spine junction to the leg's top, belongs to that
    bone (0.109 from it, 0.110 from the spine), though it lies on the torso's surface."""
    m = np.array(arm.matrix_world)
    deform = np.array([b.use_deform for b in arm.data.bones])
    h = np.array([b.head_local for b in arm.data.bones]) @ m[:3, :3].T + m[:3, 3]
    t = np.array([b.tail_local for b in arm.data.bones]) @ m[:3, :3].T + m[:3, 3]
    radius = skeleton_radius(obj, 0.5 * (h + t))
    d = t - h
    u = np.clip(np.einsum("bk,nbk->nb", d, points[:, None] - h[None]) / np.einsum("bk,bk->b", d, d), 0, 1)
    dist = np.linalg.norm(points[:, None] - (h[None] + u[..., None] * d[None]), axis=2) - radius[None]
    dist[:, ~deform] = np.inf
    return np.argmin(dist, axis=1)


def bend(arm, name: str, angle: float = ANGLE):
    """Rotate one pose bone about its own X axis (a hinge at its head)."""
    pb = arm.pose.bones[name]
    pb.rotation_mode = "QUATERNION"
    pb.rotation_quaternion = Matrix.Rotation(angle, 4, "X").to_quaternion()
    bpy.context.view_layer.update()
    return pb


def deform_matrix(arm, name: str) -> np.ndarray:
    """World-space rest -> pose transform of one bone."""
    pb, bone = arm.pose.bones[name], arm.data.bones[name]
    return np.array(arm.matrix_world @ pb.matrix @ bone.matrix_local.inverted() @ arm.matrix_world.inverted())


def stretch(rest: np.ndarray, posed: np.ndarray, k: int = 8) -> np.ndarray:
    """(N,k) posed / rest length of each point's pairs with its k nearest rest neighbours."""
    from slice_rig.core.neighbours import Grid

    nb, _ = Grid(rest, float(np.ptp(rest, axis=0).max()) / 50).knn(rest, k + 1)
    nb = nb[:, 1:]
    rest_len = np.linalg.norm(rest[:, None] - rest[nb], axis=2)
    return np.linalg.norm(posed[:, None] - posed[nb], axis=2) / np.maximum(rest_len, 1e-12)


def bone_segments(arm, posed: bool) -> tuple[np.ndarray, np.ndarray]:
    """World heads and tails of the deforming bones, at rest or as posed."""
    m = arm.matrix_world
    bones = [(pb, pb.bone) for pb in arm.pose.bones if pb.bone.use_deform]
    if posed:
        return np.array([m @ pb.head for pb, _ in bones]), np.array([m @ pb.tail for pb, _ in bones])
    return np.array([m @ b.head_local for _, b in bones]), np.array([m @ b.tail_local for _, b in bones])


def bone_distance_kept(arm, rest: np.ndarray, posed: np.ndarray) -> float:
    """Share of points whose distance to the nearest posed bone is within 15% of their rest
    distance to the nearest rest bone."""
    from slice_rig.core.weights import segment_distance

    d_rest = segment_distance(rest, *bone_segments(arm, False)).min(axis=1)
    d_posed = segment_distance(posed, *bone_segments(arm, True)).min(axis=1)
    return float(np.mean(np.abs(d_posed / np.maximum(d_rest, 1e-12) - 1.0) <= 0.15))


def skeleton_radius(obj, at: np.ndarray) -> np.ndarray:
    """The stored skeleton's radius at the node nearest each of the points `at` (k,3)."""
    nodes = np.asarray(obj.slice_rig["nodes"]).reshape(-1, 3)
    radius = np.asarray(obj.slice_rig["radius"])
    return radius[np.argmin(np.linalg.norm(np.atleast_2d(at)[:, None] - nodes[None], axis=2), axis=1)]


# ---------------------------------------------------------------------------------- tests


@pytest.mark.parametrize("rig", ["tube", "oval"], indirect=True)
def test_at_rest_the_rig_leaves_every_point_in_place(rig):
    obj, arm = rig
    assert obj.parent == arm
    rest = world_vertices(obj)
    assert np.abs(world_vertices(obj, evaluated=True) - rest).max() < 1e-5


def bend_report(obj, arm, bone_name: str, reach: float = 1.0) -> dict:
    """Rotate one bone 60 degrees about its X axis and measure what the issue judges:
    - rigid: largest error, in local radii r at the joint, of the points farther than
      `reach` r from the joint (from its cross-section disc: along the bone axis, or
      beyond r from it) against moving rigidly with their bone, or staying put when
      their nearest bone is not below the bent one;
    - tear: 99.9th percentile stretch of the rest 8-neighbour pairs;
    - kept: share of points whose distance to the nearest bone stays within 15%."""
    bone = arm.data.bones[bone_name]
    rest = world_vertices(obj)
    m = np.array(arm.matrix_world)
    joint = m[:3, :3] @ np.array(bone.head_local) + m[:3, 3]
    axis = m[:3, :3] @ np.array(bone.tail_local - bone.head_local)
    axis /= np.linalg.norm(axis)
    r = float(skeleton_radius(obj, joint)[0])

    bend(arm, bone_name)
    posed = world_vertices(obj, evaluated=True)
    d = deform_matrix(arm, bone_name)
    expected = rest @ d[:3, :3].T + d[:3, 3]

    names = np.array([b.name for b in arm.data.bones])
    moving = np.isin(names[own_bone(rest, obj, arm)], sorted(subtree(bone)))
    rel = rest - joint
    along = rel @ axis
    across = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    far = np.hypot(along, np.maximum(across - r, 0.0)) > reach * r
    err = np.where(moving, np.linalg.norm(posed - expected, axis=1), np.linalg.norm(posed - rest, axis=1))
    return dict(
        rigid=float(err[far].max() / r), tear=float(np.percentile(stretch(rest, posed), 99.9)),
        kept=bone_distance_kept(arm, rest, posed), far_moving=int((far & moving).sum()),
        far_static=int((far & ~moving).sum()),
        swing=float(np.linalg.norm(posed[far & moving] - rest[far & moving], axis=1).max(initial=0.0) / r))


def assert_bends_well(report: dict) -> None:
    print("bend:", {k: round(v, 4) if isinstance(v, float) else v for k, v in report.items()})  # shown with pytest -rP
    assert report["far_moving"] > 100 and report["far_static"] > 100, report
    assert report["swing"] > 1.0, f"the bend is really there: the child side moves {report['swing']:.2f} r"
    assert report["rigid"] < 0.01, f"points beyond one radius off rigid by {report['rigid']:.2%} of r"
    assert report["tear"] < TEAR, f"neighbours stretched {report['tear']:.2f}x at the joint (99.9th percentile)"
    assert report["kept"] >= 0.95, f"only {report['kept']:.1%} keep their distance to the bones within 15%"


@BEND_CASES
def test_a_60_degree_bend_is_rigid_beyond_one_radius_and_folds_without_tearing(rig):
    obj, arm = rig
    assert_bends_well(bend_report(obj, arm, middle_bone(obj, arm).name))


@pytest.fixture
def cloud_rig():
    """A vertex-only tube cloud (6000 points), auto-rigged; add-on registered."""
    slice_rig.register()
    obj = cloud_object(make_sample("tube", "clean", 6000).points, "cloud")
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    yield obj, obj.slice_rig.armature
    slice_rig.unregister()


def test_on_a_vertex_only_cloud_slice_weights_fold_where_blenders_automatic_weights_tear(cloud_rig):
    obj, arm = cloud_rig
    bone = middle_bone(obj, arm).name
    ours = bend_report(obj, arm, bone)
    assert_bends_well(ours)

    # the same cloud and armature, parented With Automatic Weights instead
    arm.pose.bones[bone].rotation_quaternion = (1, 0, 0, 0)
    for mod in list(obj.modifiers):
        obj.modifiers.remove(mod)
    obj.vertex_groups.clear()
    world = obj.matrix_world.copy()
    obj.parent = None
    obj.matrix_world = world
    select_only(arm, obj)
    assert bpy.ops.object.parent_set(type="ARMATURE_AUTO") == {"FINISHED"}
    theirs = bend_report(obj, arm, bone)
    print("automatic weights bend:", {k: round(v, 4) if isinstance(v, float) else v for k, v in theirs.items()})
    assert theirs["tear"] > TEAR, f"automatic weights gave a smooth fold ({theirs['tear']:.2f}x)?"
    assert theirs["tear"] > 2 * ours["tear"]


@pytest.fixture(scope="module")
def quadruped_blend(tmp_path_factory) -> str:
    """The four-legged benchmark animal (20k points, vertex-only), auto-rigged once."""
    return rig_and_save(str(tmp_path_factory.mktemp("quadruped") / "quadruped.blend"),
                        lambda: [cloud_object(make_sample("quadruped", "clean", 20000).points, "quadruped")])


def _legs(arm) -> dict[str, list[str]]:
    """The four leg chains, bone names from the junction down, keyed "front-left" and so on
    (the benchmark animal's head points to +x, its left is +y): each chain is the run of
    single-child bones above one of the four lowest tips."""
    m = arm.matrix_world
    feet = sorted((b for b in arm.data.bones if not b.children), key=lambda b: (m @ b.tail_local).z)[:4]
    legs = {}
    for foot in feet:
        chain = [foot]
        while chain[-1].parent is not None and len(chain[-1].parent.children) == 1:
            chain.append(chain[-1].parent)
        tip = m @ foot.tail_local
        legs[("front" if tip.x > 0 else "hind") + "-" + ("left" if tip.y > 0 else "right")] = [b.name for b in reversed(chain)]
    assert len(legs) == 4, f"the animal's four feet are its four lowest tips: {sorted(legs)}"
    return legs


LEGS = ["front-left", "front-right", "hind-left", "hind-right"]


@pytest.fixture
def quadruped(quadruped_blend):
    """(scan, armature) of a fresh copy of the rigged animal, add-on registered."""
    slice_rig.register()
    bpy.ops.wm.open_mainfile(filepath=quadruped_blend, load_ui=False)
    obj = bpy.data.objects["quadruped"]
    yield obj, obj.slice_rig.armature
    slice_rig.unregister()


def test_the_four_legged_animal_bends_at_the_spine(quadruped):
    obj, arm = quadruped
    spine = next(b.name for b in arm.data.bones if b.name.startswith("spine") and b.parent and b.parent.use_deform)
    assert_bends_well(bend_report(obj, arm, spine))


@pytest.mark.parametrize("leg", LEGS)
def test_each_leg_of_the_four_legged_animal_bends_at_the_knee(quadruped, leg):
    obj, arm = quadruped
    chain = _legs(arm)[leg]
    assert len(chain) >= 4, chain
    assert_bends_well(bend_report(obj, arm, chain[len(chain) // 2]))


# A leg's first bone runs inside the torso, from the spine junction to the leg's top, so
# swinging it is the hardest bend here: the belly behind the leg is as near that bone as
# the spine, and only the few junction slices vote for the leg there (see core/weights.py,
# VOTE_SHARE). The joint is then the seam where the leg leaves the body, which lies one
# body radius from the junction (the bone's head): the skin folds across that seam, over
# the blend of the leg's own radius, and is rigid beyond it. (Measured with the reach at
# one body radius, the seam's points decided the test: 0.95 r failed the hind legs, 1.0 r
# passed them by a few points.)
@pytest.mark.parametrize("leg", LEGS)
def test_each_leg_of_the_four_legged_animal_swings_from_its_root(quadruped, leg):
    obj, arm = quadruped
    bone = arm.data.bones[_legs(arm)[leg][0]]
    body, limb = skeleton_radius(obj, np.array([arm.matrix_world @ bone.head_local, arm.matrix_world @ bone.tail_local]))
    assert_bends_well(bend_report(obj, arm, bone.name, reach=1.0 + BLEND * limb / body))


def test_keyframes_interpolate_and_play_back_after_save_and_reload(rig, tmp_path):
    obj, arm = rig
    scene = bpy.context.scene
    name = middle_bone(obj, arm).name
    pb = bend(arm, name, 0.0)
    pb.keyframe_insert("rotation_quaternion", frame=1)
    bend(arm, name, ANGLE)
    pb.keyframe_insert("rotation_quaternion", frame=20)
    assert arm.animation_data is not None and arm.animation_data.action is not None

    frames = {}
    for frame in (1, 10, 20):
        scene.frame_set(frame)
        frames[frame] = world_vertices(obj, evaluated=True)
    scene.frame_set(10)
    angle_10 = arm.pose.bones[name].matrix_basis.to_quaternion().angle
    assert 0.05 * ANGLE < angle_10 < 0.95 * ANGLE, "frame 10 lies between the two keys"
    moved_10 = np.linalg.norm(frames[10] - frames[1], axis=1).max()
    moved_20 = np.linalg.norm(frames[20] - frames[1], axis=1).max()
    assert 0 < moved_10 < moved_20
    assert np.abs(frames[1] - world_vertices(obj)).max() < 1e-5

    path = str(tmp_path / "posed.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    obj = bpy.data.objects["tube"]
    arm = obj.slice_rig.armature
    assert arm is not None and arm.animation_data.action is not None
    for frame in (10, 20):
        bpy.context.scene.frame_set(frame)
        assert np.abs(world_vertices(obj, evaluated=True) - frames[frame]).max() < 1e-5, f"frame {frame}"


def test_stored_slices_survive_save_and_reload_so_rebind_needs_no_extract(rig, tmp_path):
    obj, arm = rig
    n_groups = len(obj.vertex_groups)
    path = str(tmp_path / "again.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    obj = bpy.data.objects["tube"]
    assert len(obj.slice_rig["point_group"]) == len(obj.data.vertices)
    # Move the armature's last bone tip a little: Rebind re-weights from the stored slices.
    arm = obj.slice_rig.armature
    select_only(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    tip = next(eb for eb in arm.data.edit_bones if not eb.children)
    tip.tail = tip.tail + (tip.tail - tip.head) * 0.2
    bpy.ops.object.mode_set(mode="OBJECT")
    select_only(obj)
    assert bpy.ops.object.slice_rig_rebind() == {"FINISHED"}
    assert len(obj.vertex_groups) == n_groups
    assert obj.modifiers[-1].type == "ARMATURE" and obj.modifiers[-1].object == arm


def test_gltf_export_and_reimport_keeps_the_bones(rig, tmp_path):
    obj, arm = rig
    n_bones, name = len(arm.data.bones), obj.name
    deforming = {b.name for b in arm.data.bones if b.use_deform}
    path = str(tmp_path / "tube.glb")
    select_only(obj, arm)
    assert bpy.ops.export_scene.gltf(filepath=path, export_format="GLB", use_selection=True) == {"FINISHED"}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_scene.gltf(filepath=path) == {"FINISHED"}
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(arms) == 1 and len(arms[0].data.bones) == n_bones
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and o.find_armature() is not None]
    assert len(meshes) == 1 and meshes[0].name.startswith(name)
    assert {g.name for g in meshes[0].vertex_groups} >= deforming


def test_a_vertex_only_cloud_survives_gltf_as_loose_points(rig, tmp_path):
    """A mesh without faces has no triangles for the glTF exporter; its Loose Points
    option writes the vertices as a POINTS primitive, skinned like a surface."""
    import bmesh

    obj, arm = rig
    n, n_bones = len(obj.data.vertices), len(arm.data.bones)
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.delete(bm, geom=list(bm.edges), context="EDGES_FACES")  # vertices and weights stay
    bm.to_mesh(obj.data)
    bm.free()
    assert len(obj.data.polygons) == 0 and len(obj.data.vertices) == n
    path = str(tmp_path / "cloud.glb")
    select_only(obj, arm)
    assert bpy.ops.export_scene.gltf(filepath=path, export_format="GLB", use_selection=True,
                                     use_mesh_vertices=True) == {"FINISHED"}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_scene.gltf(filepath=path) == {"FINISHED"}
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and o.find_armature() is not None]
    assert len(meshes) == 1 and len(meshes[0].data.vertices) == n and len(meshes[0].data.polygons) == 0
    assert len(meshes[0].vertex_groups) >= n_bones - 1  # all deforming bones (the root has none)


# ---------------------------------------------------------------------------------- demo


def grey(path) -> np.ndarray:
    """A PNG as (H, W) grey levels 0-255, read by Blender itself."""
    image = bpy.data.images.load(str(path))
    try:
        w, h = image.size
        px = np.empty(w * h * image.channels, dtype=np.float32)
        image.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(image)
    return 255 * px.reshape(h, w, -1)[..., :3].mean(axis=2)


def test_the_demo_writes_a_posed_animated_quadruped(tmp_path):
    """`bash tools/demo.sh` in small: the built-in quadruped, rigged, posed, exported."""
    from slice_rig.pipeline import demo

    out = tmp_path / "out"
    assert demo.main(["--out", str(out), "--points", "6000", "--resolution", "160x120"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["posed.png", "quadruped.abc", "quadruped.blend", "quadruped.glb", "rest.png"]

    gltf = glb_json(out / "quadruped.glb")
    assert len(gltf["skins"]) == 1 and len(gltf["skins"][0]["joints"]) >= 6
    assert gltf["meshes"][0]["primitives"][0].get("mode", 4) == 4, "the cloud's skin surface, as triangles"
    assert gltf.get("animations"), "the walk cycle is in the glTF"
    # one loop of exactly 1 s from t = 0, its last pose its first: played modulo its length
    # (as engines and three.js loop), no pose is held or shown twice
    times = [gltf["accessors"][smp["input"]] for smp in gltf["animations"][0]["samplers"]]
    assert all(abs(t["min"][0]) < 1e-6 and abs(t["max"][0] - 1.0) < 1e-6 for t in times), times[0]

    rest, posed = (grey(out / f) for f in ("rest.png", "posed.png"))
    assert rest.shape == (120, 160)
    assert (rest < 200).mean() > 0.02, "the scan is visible in the render"
    assert np.abs(rest - posed).mean() > 0.5, "the posed render differs from the rest pose"

    slice_rig.register()
    try:
        bpy.ops.wm.open_mainfile(filepath=str(out / "quadruped.blend"), load_ui=False)
        arm = bpy.data.objects["quadruped"].slice_rig.armature
        assert arm.animation_data.action is not None
        scene = bpy.context.scene
        assert (scene.frame_start, scene.frame_end) == (0, demo.CYCLE - 1), "the scene plays one cycle, once"
    finally:
        slice_rig.unregister()


def test_a_tiny_scan_in_two_islands_gets_bones_in_both_and_every_point_weighted():
    """Scale must not matter (a 1 mm part, 0.1 mm thick) and separate islands of one
    object each get their own bones."""
    from test_operators import vertex_weights

    tube = make_sample("tube", "clean", 3000).points * 0.001
    islands = np.vstack([tube, tube + np.array([0.0006, 0.0, 0.0])])  # 6 radii apart
    slice_rig.register()
    try:
        obj = cloud_object(islands, "tiny")
        select_only(obj)
        assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
        arm = obj.slice_rig.armature
        heads = np.array([arm.matrix_world @ b.head_local for b in arm.data.bones if b.use_deform])
        for x0 in (0.0, 0.0006):
            near = np.abs(heads[:, 0] - x0) < 0.0002
            assert near.sum() >= 2, f"island at x={x0} has {near.sum()} bones"
        assert np.allclose(vertex_weights(obj), 1.0, atol=1e-3), "every point is weighted"
        assert_bends_well(bend_report(obj, arm, middle_bone(obj, arm).name))
    finally:
        slice_rig.unregister()

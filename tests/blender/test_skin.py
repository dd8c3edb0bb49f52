# SPDX-License-Identifier: GPL-3.0-or-later
"""The skin surface of a point scan in Blender: made by Rig Selected and Bind, bound to
the same bones as the points, kept by Rebind, removed by Build and Remove, undone by
Undo, and what the glTF export carries (an orphaned skin: test_faults)."""

from __future__ import annotations

import bpy
import numpy as np

from slice_rig.core.levels import sample_spacing
from slice_rig.core.samples import quadruped_cloud
from slice_rig.core.surface import boundary_edges, nearest_points, surface_distance
from slice_rig.operators.blender_io import read_faces
from slice_rig.pipeline import demo
from test_operators import (cloud_object, glb_json, sample_object, select_only, snapshot, tube_mesh, vertex_weights,
                            world_vertices)


def test_rig_selected_gives_a_point_scan_a_closed_skin_bound_like_its_points(addon, capfd):
    points = quadruped_cloud(20000).points
    obj = cloud_object(points, "quadruped")
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    skin, arm = obj.slice_rig.skin, obj.slice_rig.armature
    assert skin is not None and skin.type == "MESH" and skin.slice_rig.role == "SKIN" and skin.slice_rig.source == obj
    assert f"skin surface of {len(skin.data.vertices)} vertices" in capfd.readouterr().out
    assert all(p.use_smooth for p in skin.data.polygons[:100]), "smooth shaded"
    assert obj.slice_rig.skeleton is None, "the static preview goes once the rig shows the skeleton"
    obj.slice_rig.show_skeleton = True
    assert obj.slice_rig.skeleton is not None and obj.slice_rig.skeleton.name in bpy.context.scene.objects
    obj.slice_rig.show_skeleton = False
    assert obj.slice_rig.skeleton is None and not any(o.slice_rig.role == "SKELETON" for o in bpy.data.objects)

    verts = world_vertices(skin)
    tris = read_faces(skin)
    assert boundary_edges(tris) == 0, "watertight"
    h = sample_spacing(points, np.random.default_rng(0))
    assert surface_distance(points, verts, tris).max() <= 1.5 * h, "every point within 1.5 spacings of the skin"

    # bound to the same bones, with the points' weighting
    mod = skin.modifiers[-1]
    assert mod.type == "ARMATURE" and mod.object == arm and skin.parent == arm
    assert {g.name for g in skin.vertex_groups} == {b.name for b in arm.data.bones if b.use_deform}
    assert np.allclose(vertex_weights(skin)[::50], 1.0, atol=4 / 1024)

    # posed, the skin goes where the points go
    leg = demo.chains(arm)["leg_fore.L"][0]
    pose = arm.pose.bones[leg]
    pose.rotation_mode = "XYZ"
    pose.rotation_euler = (0.6, 0.0, 0.0)
    bpy.context.view_layer.update()
    moved_points = world_vertices(obj, evaluated=True) - points
    moved_skin = world_vertices(skin, evaluated=True) - verts
    nearest = nearest_points(verts, points)
    swing = np.linalg.norm(moved_points, axis=1).max()
    assert swing > 0.1, "the leg swung"
    gap = np.linalg.norm(moved_skin - moved_points[nearest], axis=1)
    assert np.median(gap[np.linalg.norm(moved_skin, axis=1) > 1e-3]) < 0.02 * swing
    assert np.percentile(gap, 99) < 0.1 * swing


def test_rebind_keeps_the_skin_build_drops_it_bind_makes_it_remove_deletes_it(addon):
    obj = sample_object("y_branch", 4000)
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    skin = obj.slice_rig.skin
    name, count = skin.name, len(skin.data.vertices)

    arm = obj.slice_rig.armature
    leaf = next(b.name for b in arm.data.bones if not b.children)
    select_only(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    arm.data.edit_bones.remove(arm.data.edit_bones[leaf])
    bpy.ops.object.mode_set(mode="OBJECT")
    assert bpy.ops.object.slice_rig_rebind() == {"FINISHED"}
    assert obj.slice_rig.skin.name == name and len(obj.slice_rig.skin.data.vertices) == count, "the same surface"
    assert leaf not in obj.slice_rig.skin.vertex_groups, "weighted to the bones as they are now"
    assert np.allclose(vertex_weights(obj.slice_rig.skin)[::20], 1.0, atol=4 / 1024)

    select_only(obj)
    assert bpy.ops.object.slice_rig_build() == {"FINISHED"}
    assert obj.slice_rig.skin is None and name not in bpy.data.objects, "a new armature unbinds the skin too"
    assert bpy.ops.object.slice_rig_bind() == {"FINISHED"}
    assert obj.slice_rig.skin is not None and obj.slice_rig.skin.modifiers[-1].object == obj.slice_rig.armature

    assert bpy.ops.object.slice_rig_remove() == {"FINISHED"}
    assert [o.name for o in bpy.data.objects] == [obj.name]
    assert sorted(bpy.data.meshes.keys()) == [obj.data.name]


def test_no_skin_for_a_mesh_with_faces_or_with_the_setting_off(addon):
    mesh = tube_mesh()
    cloud = sample_object("tube", 2000, "cloud")
    bpy.context.scene.slice_rig.skin_surface = False
    select_only(mesh, cloud)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    assert mesh.slice_rig.skin is None and cloud.slice_rig.skin is None
    assert not [o for o in bpy.data.objects if o.slice_rig.role == "SKIN"]
    bpy.context.scene.slice_rig.skin_surface = True
    select_only(cloud)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    assert cloud.slice_rig.skin is not None


def test_undo_takes_the_skin_away_with_the_rig(addon):
    obj = sample_object("tube", 2000)
    select_only(obj)
    bpy.ops.ed.undo_push(message="before Slice Rig")
    before = snapshot()
    assert bpy.ops.object.slice_rig_auto("EXEC_DEFAULT", True) == {"FINISHED"}
    assert "tube_skin" in bpy.data.objects
    assert bpy.ops.ed.undo() == {"FINISHED"}
    assert snapshot() == before and "tube_skin" not in bpy.data.objects


def test_the_demo_exports_the_skin_as_skinned_triangles(tmp_path):
    out = tmp_path / "out"
    assert demo.main(["--out", str(out), "--points", "6000", "--no-render"]) == 0
    gltf = glb_json(out / "quadruped.glb")
    (mesh,) = gltf["meshes"]
    prim = mesh["primitives"][0]
    assert prim.get("mode", 4) == 4, "triangles, which every engine and three.js skins"
    assert {"JOINTS_0", "WEIGHTS_0", "NORMAL"} <= set(prim["attributes"])
    assert mesh["name"].startswith("quadruped_skin")
    assert len(gltf["nodes"]) - len(gltf["skins"][0]["joints"]) <= 2, "the armature and the skin, no preview"

    points_only = tmp_path / "points"
    assert demo.main(["--out", str(points_only), "--points", "6000", "--no-render", "--points-only"]) == 0
    gltf = glb_json(points_only / "quadruped.glb")
    prim = gltf["meshes"][0]["primitives"][0]
    count = gltf["accessors"][prim["attributes"]["POSITION"]]["count"]
    assert prim.get("mode", 4) == 4 and count == 3 * 6000, "--points-only: a triangle (splat) per point"
    assert not [o for o in bpy.data.objects if o.name.endswith("_points")], "the splats were only for the export"

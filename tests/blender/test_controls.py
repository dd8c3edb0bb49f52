# SPDX-License-Identifier: GPL-3.0-or-later
"""Basic controls (Controls: Basic Controls): the deform tree follows a control tree by
constraints. At rest nothing moves; CTRL-root moves everything; CTRL-body moves the body
while the IK feet stay planted; FK controls bend the tail; the export holds deform bones
only."""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix, Vector

from slice_rig.core.samples import quadruped_cloud
from test_operators import cloud_object, glb_json, select_only, world_vertices


def _rigged(controls: str = "BASIC"):
    obj = cloud_object(quadruped_cloud(20000).points, "quadruped")
    bpy.context.scene.slice_rig.controls = controls
    bpy.context.scene.slice_rig.skin_surface = False
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    return obj, obj.slice_rig.armature


def _move(arm, name: str, offset) -> None:
    pb = arm.pose.bones[name]
    pb.matrix = Matrix.Translation(Vector(offset)) @ pb.matrix
    bpy.context.view_layer.update()


def test_controls_drive_the_deform_bones_root_moves_all_body_moves_with_feet_planted(addon):
    obj, arm = _rigged()
    data = arm.data
    assert {c.name for c in data.collections} >= {"Controls", "Deform", "Mechanism"}
    assert data.collections["Controls"].is_visible and not data.collections["Deform"].is_visible
    controls = {b.name for b in data.collections["Controls"].bones}
    assert {"CTRL-root", "CTRL-body", "CTRL-leg_fore_ik.L", "CTRL-leg_fore_pole.L", "CTRL-leg_hind_ik.R"} <= controls
    assert all(not b.use_deform for b in data.bones if b.name.startswith(("CTRL-", "MCH-")))
    assert {g.name for g in obj.vertex_groups} == {b.name for b in data.bones if b.use_deform}
    assert all(arm.pose.bones[n].custom_shape is not None for n in controls)
    assert not any(arm.pose.bones[n].custom_shape.users_scene for n in controls), "widgets are in no scene"

    rest = world_vertices(obj)
    posed = world_vertices(obj, evaluated=True)
    assert np.abs(posed - rest).max() < 1e-5, "the controls reproduce the rest pose"

    _move(arm, "CTRL-root", (0.3, -0.2, 0.1))
    moved = world_vertices(obj, evaluated=True) - rest
    assert np.allclose(moved, (0.3, -0.2, 0.1), atol=1e-4), "the root moves everything"
    _move(arm, "CTRL-root", (-0.3, 0.2, -0.1))

    feet = [arm.pose.bones[n] for n in ("leg_fore.L", "leg_fore.R", "leg_hind.L", "leg_hind.R")
            for n in [max(b.name for b in data.bones if b.name.startswith(n + "."))]]
    before = [np.array(arm.matrix_world @ f.tail) for f in feet]
    leg_length = max(sum(b.length for b in data.bones if b.name.startswith(n.name.rsplit(".", 1)[0] + "."))
                     for n in feet)
    _move(arm, "CTRL-body", (0.05, 0.0, -0.06))
    after = [np.array(arm.matrix_world @ f.tail) for f in feet]
    drift = max(np.linalg.norm(a - b) for a, b in zip(after, before))
    assert drift < 0.01 * leg_length, f"feet moved {drift:.4f} with the body"
    body = world_vertices(obj, evaluated=True) - rest
    top = rest[:, 2] > rest[:, 2].min() + 0.8 * np.ptp(rest[:, 2])
    assert np.median(body[top, 2]) < -0.04, "the back went down with the body"

    select_only(arm)
    bpy.ops.object.mode_set(mode="OBJECT")


def test_fk_controls_bend_the_tail_and_the_export_holds_deform_bones_only(addon, tmp_path):
    obj, arm = _rigged()
    rest = world_vertices(obj)
    tail = sorted(b.name for b in arm.data.bones if b.name.startswith("CTRL-tail."))
    pb = arm.pose.bones[tail[0]]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.0, 0.0, 0.6)
    bpy.context.view_layer.update()
    moved = np.linalg.norm(world_vertices(obj, evaluated=True) - rest, axis=1)
    assert moved[rest[:, 0] < -0.65].min() > 0.05 and np.percentile(moved[rest[:, 0] > 0], 99) < 1e-4

    from slice_rig.pipeline import demo

    path = tmp_path / "rig.glb"
    demo.export_glb(bpy, obj, arm, path)
    joints = {n["name"] for n in glb_json(path)["nodes"] if "name" in n}
    deform = {b.name for b in arm.data.bones if b.use_deform}
    assert deform | {"root"} <= joints and not any(j.startswith(("CTRL-", "MCH-")) for j in joints)
    assert not any(b.use_deform for b in arm.data.bones if b.name == "root"), "the export leaves the rig as it was"


def test_rebuild_without_controls_leaves_no_collections_or_widgets(addon):
    obj, arm = _rigged()
    bpy.context.scene.slice_rig.controls = "NONE"
    select_only(obj)
    assert bpy.ops.object.slice_rig_build() == {"FINISHED"}
    assert not any(b.name.startswith(("CTRL-", "MCH-")) for b in arm.data.bones)
    assert not arm.data.collections and not [o for o in bpy.data.objects if o.slice_rig.role == "WIDGET"]

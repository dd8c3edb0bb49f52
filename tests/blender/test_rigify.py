# SPDX-License-Identifier: GPL-3.0-or-later
"""The Rigify route: Rigify Metarig writes a metarig from the skeleton, Rigify's own
Generate Rig (its API in the bpy module) makes the control rig, Bind to Rigify Rig
weights the scan to its DEF- bones from the stored slices; an IK foot control then moves
the foot and nothing far from it."""

from __future__ import annotations

from pathlib import Path

import addon_utils
import bpy
import numpy as np
import pytest
from mathutils import Matrix, Vector

from slice_rig.core.samples import quadruped_cloud
from test_operators import cloud_object, select_only, world_vertices


@pytest.fixture
def rigify():
    """Rigify enabled for the test, disabled after it, and the UI classes of the rigs it
    generated (a text block's, registered with the rig's id) unregistered: bpy 4.5 hangs
    at exit while they are registered."""
    before = set(dir(bpy.types))
    addon_utils.enable("rigify", default_set=True)
    yield
    for name in set(dir(bpy.types)) - before:
        cls = getattr(bpy.types, name, None)
        if cls is not None and getattr(cls, "__module__", "") == "builtins" and hasattr(cls, "bl_rna"):
            bpy.utils.unregister_class(cls)
    addon_utils.disable("rigify", default_set=True)


def _rigged_quadruped():
    obj = cloud_object(quadruped_cloud(20000).points, "quadruped")
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    return obj


def test_metarig_needs_rigify_enabled_and_says_so(addon):
    obj = _rigged_quadruped()
    with pytest.raises(RuntimeError, match="Rigify add-on is not enabled"):
        bpy.ops.object.slice_rig_metarig()
    assert obj.slice_rig.metarig is None


def test_rigify_generates_from_the_metarig_and_its_ik_foot_moves_the_scans_foot(addon, rigify, capfd):
    obj = _rigged_quadruped()
    assert bpy.ops.object.slice_rig_metarig() == {"FINISHED"}
    meta = obj.slice_rig.metarig
    assert meta is not None and meta.slice_rig.role == "METARIG"
    types = {pb.name: pb.rigify_type for pb in meta.pose.bones if pb.rigify_type}
    assert sorted(types.values()) == sorted(["spines.basic_spine", "spines.super_head", "spines.basic_tail"]
                                            + ["limbs.paw"] * 4), types
    assert "metarig of" in capfd.readouterr().out

    from rigify import generate

    generate.generate_rig(bpy.context, meta)
    rig = meta.data.rigify_target_rig
    assert rig is not None and any(b.name.startswith("DEF-") for b in rig.data.bones)
    bpy.ops.object.mode_set(mode="OBJECT")
    select_only(obj)
    assert bpy.ops.object.slice_rig_bind_rigify() == {"FINISHED"}
    mod = obj.modifiers[obj.slice_rig.modifier]
    assert mod.object == rig and obj.parent == rig
    deform = {b.name for b in rig.data.bones if b.use_deform}
    assert {g.name for g in obj.vertex_groups} == {"DEF-" + n for n in meta.data.bones.keys()} <= deform
    assert obj.slice_rig.armature.hide_get() and meta.hide_get(), "one armature shows: the control rig"

    rest = world_vertices(obj, evaluated=True)
    control = rig.pose.bones["foot_fore_ik.L"]  # Rigify's IK control of the front left paw
    up = 0.15
    foot = np.array(rig.matrix_world @ control.head)
    control.matrix = Matrix.Translation(Vector((0.0, 0.0, up))) @ control.matrix
    bpy.context.view_layer.update()
    moved = np.linalg.norm(world_vertices(obj, evaluated=True) - rest, axis=1)
    near = np.linalg.norm(rest - foot, axis=1) < 0.06
    assert near.sum() > 20 and np.median(moved[near]) > 0.5 * up, "the paw lifts with its IK control"
    far = rest[:, 0] < -0.2  # the hind half of the dog
    assert np.percentile(moved[far], 99) < 0.01, "the hind legs stay where they were"


DATA = Path(__file__).resolve().parents[3] / "shared" / "data"


@pytest.mark.parametrize("name, up", [("wolf.obj", "z"), ("elephant.obj", "auto")])
def test_rigify_generates_the_metarig_of_real_scans(addon, rigify, name, up):
    """The wolf (named legs, spine, head, tail) and the elephant (legs, a head, its ears
    named as arms: see README, chain names) both generate, and bind to the DEF- bones."""
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"{path} is not here (the shared test data lives beside the repository)")
    from slice_rig.pipeline import demo

    obj = demo.load_scan(bpy, str(path), 0, up=up)
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    assert bpy.ops.object.slice_rig_metarig() == {"FINISHED"}
    meta = obj.slice_rig.metarig
    types = [pb.rigify_type for pb in meta.pose.bones if pb.rigify_type]
    if name == "wolf.obj":
        assert types.count("limbs.paw") == 4 and "spines.super_head" in types and "spines.basic_tail" in types
    from rigify import generate

    generate.generate_rig(bpy.context, meta)
    bpy.ops.object.mode_set(mode="OBJECT")
    select_only(obj)
    assert bpy.ops.object.slice_rig_bind_rigify() == {"FINISHED"}
    assert obj.modifiers[obj.slice_rig.modifier].object == meta.data.rigify_target_rig
    rig = meta.data.rigify_target_rig
    assert bpy.ops.object.slice_rig_remove() == {"FINISHED"}
    assert "META-" + obj.name not in bpy.data.objects and obj.slice_rig.metarig is None, "Remove deletes the metarig"
    assert not obj.vertex_groups and obj.slice_rig.modifier == "" and obj.parent is None
    assert rig.name in bpy.data.objects, "the generated rig is Rigify's and stays"


def test_undo_takes_the_metarig_away(addon, rigify):
    from test_operators import tube_mesh

    obj = tube_mesh()
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    bpy.ops.ed.undo_push(message="rigged")
    assert bpy.ops.object.slice_rig_metarig("EXEC_DEFAULT", True) == {"FINISHED"}
    assert "META-tube" in bpy.data.objects
    assert bpy.ops.ed.undo() == {"FINISHED"}
    assert "META-tube" not in bpy.data.objects and bpy.data.objects["tube"].slice_rig.metarig is None

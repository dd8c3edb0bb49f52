# SPDX-License-Identifier: GPL-3.0-or-later
"""Every Slice Rig operator through bpy.ops on real objects: what a user sees in the
scene afterwards, the error each bad input gives, and that a failure changes nothing."""

from __future__ import annotations

import time

import bpy
import numpy as np
import pytest

from slice_rig.core.errors import Cancelled, SliceRigError
from slice_rig.core.samples import make_sample
from slice_rig.operators import background, steps
from slice_rig.pipeline import demo

OPS = ("extract", "build", "bind", "rebind", "remove", "auto")
STORED = ("matrix", "nodes", "edges", "radius", "slice_centre", "slice_radius", "point_group", "group_ptr",
          "group_idx")


# ------------------------------------------------------------------------------ helpers


def link(obj):
    bpy.context.scene.collection.objects.link(obj)
    return obj


def select_only(*objs):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0] if objs else None


def cloud_object(points: np.ndarray, name: str = "scan"):
    """A vertex-only mesh, the way a point scan arrives."""
    return demo.link_cloud(bpy, name, points)


def tube_mesh(name: str = "tube", radius: float = 0.1, length: float = 1.0, rings: int = 61, segments: int = 40):
    """An open tube along +z made of quads (a mesh with faces), radius 0.1 m, 1 m long."""
    z = np.linspace(0.0, length, rings)
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    co = np.stack([np.tile(radius * np.cos(a), rings), np.tile(radius * np.sin(a), rings), np.repeat(z, segments)], 1)
    i = np.arange(rings - 1)[:, None] * segments
    j = np.arange(segments)[None, :]
    quads = np.stack([i + j, i + (j + 1) % segments, i + segments + (j + 1) % segments, i + segments + j], -1)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(co.tolist(), [], quads.reshape(-1, 4).tolist())
    mesh.update()
    return link(bpy.data.objects.new(name, mesh))


def sample_object(shape: str = "y_branch", n: int = 3000, name: str | None = None):
    return cloud_object(make_sample(shape, "clean", n).points, name or shape)


def snapshot() -> dict:
    """Everything a failed operator must leave as it was."""
    objs = {}
    for o in bpy.data.objects:
        objs[o.name] = dict(
            type=o.type,
            parent=o.parent.name if o.parent else None,
            groups=[g.name for g in o.vertex_groups] if o.type == "MESH" else [],
            modifiers=[(m.name, m.type) for m in o.modifiers],
            # (reading an unset pointer may create an empty ID property: compare the data)
            stored=sorted(k for k in o.slice_rig.keys() if k in STORED) if hasattr(o, "slice_rig") else [],
            state=(o.slice_rig.role, o.slice_rig.state, getattr(o.slice_rig.armature, "name", None))
            if hasattr(o, "slice_rig") else None,
            matrix=[round(v, 6) for row in o.matrix_world for v in row],
        )
    return dict(objects=objs, meshes=sorted(bpy.data.meshes.keys()), armatures=sorted(bpy.data.armatures.keys()))


def world_vertices(obj, evaluated: bool = False) -> np.ndarray:
    if evaluated:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        eval_obj = obj.evaluated_get(depsgraph)
        mesh = eval_obj.to_mesh()
        try:
            co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
            mesh.vertices.foreach_get("co", co)
        finally:
            eval_obj.to_mesh_clear()
    else:
        co = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
        obj.data.vertices.foreach_get("co", co)
    m = np.array(obj.matrix_world)
    return co.reshape(-1, 3).astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def glb_json(path) -> dict:
    """The JSON chunk of a binary glTF file (its first chunk, after the 12-byte header)."""
    import json
    import struct

    data = open(path, "rb").read()
    return json.loads(data[20:20 + struct.unpack("<I", data[12:16])[0]])


def refused(op: str, match: str) -> str:
    """Run bpy.ops.object.slice_rig_<op>(): it must refuse with an error matching `match`
    and leave the scene exactly as it was. Returns the error text."""
    before = snapshot()
    with pytest.raises(RuntimeError, match=match) as info:
        getattr(bpy.ops.object, f"slice_rig_{op}")()
    assert snapshot() == before
    return str(info.value)


def vertex_weights(obj) -> np.ndarray:
    """(N,) sum of the weights in Slice Rig's groups per vertex (test-only per-vertex loop)."""
    ours = {obj.vertex_groups[g.name].index for g in obj.slice_rig.groups}
    return np.array([sum(e.weight for e in v.groups if e.group in ours) for v in obj.data.vertices])


def poll_error(op: str) -> str:
    with pytest.raises(RuntimeError) as info:
        getattr(bpy.ops.object, f"slice_rig_{op}")()
    return str(info.value)


# --------------------------------------------------------------------------- the steps


def test_operators_are_registered_with_house_names(addon):
    for op in OPS:
        cls = getattr(bpy.types, f"OBJECT_OT_slice_rig_{op}")
        assert cls.bl_idname == f"object.slice_rig_{op}"
        assert cls.bl_options == {"REGISTER", "UNDO"}
        assert cls.__doc__ and len(cls.__doc__) > 20, f"{op} needs a tooltip"
    assert type(bpy.context.scene.slice_rig).__name__ == "SLICE_RIG_PG_settings"
    assert type(bpy.data.objects.new("e", None).slice_rig).__name__ == "SLICE_RIG_PG_object"
    assert bpy.types.VIEW3D_PT_slice_rig_main.bl_category == "Slice Rig"


def test_the_panels_defaults_are_the_command_lines(addon):
    """Blender keeps the settings in single precision (5 degrees comes back as
    4.99999985, 0.35 as 0.3499999940): the extractor must see the command line's values,
    or a scan rigged from the sidebar gets another skeleton (the elephant: 1 junction and
    63 % of its points reached against 2 and 79 %)."""
    from slice_rig.core.params import SkeletonParams

    settings = bpy.context.scene.slice_rig
    assert settings.skeleton_params() == SkeletonParams()
    settings.seed_spacing = 0.45
    assert settings.skeleton_params().seed_spacing == 0.45
    settings.property_unset("seed_spacing")


def test_extract_says_when_it_averaged_a_noisy_scan(addon, capfd):
    noisy = cloud_object(make_sample("tube", "noise", 10000).points, "noisy")
    clean = sample_object("tube", 3000, "clean")
    for obj in (noisy, clean):
        select_only(obj)
        assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
        out = capfd.readouterr().out
        assert ("noisy: positions averaged before cutting" in out) == (obj is noisy), out


def test_a_noisy_mesh_is_smoothed_for_cutting_and_left_as_it_was(addon, capfd):
    """Vertices pushed off a tube by half its radius at random: the extractor smooths a copy
    of the mesh over its edges (the report says so), the bones run along the tube, and the
    user's vertices stay exactly where they were."""
    obj = tube_mesh("noisy_mesh", radius=0.1, length=1.0, rings=61, segments=40)
    co = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
    obj.data.vertices.foreach_get("co", co)
    co += np.random.default_rng(1).normal(0.0, 0.05, co.shape).astype(np.float32)
    obj.data.vertices.foreach_set("co", co)
    obj.data.update()
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    out = capfd.readouterr().out
    assert "noisy: mesh smoothed over its edges" in out, out
    after = np.empty_like(co)
    obj.data.vertices.foreach_get("co", after)
    np.testing.assert_array_equal(after, co)
    arm = obj.slice_rig.armature
    heads = np.array([arm.matrix_world @ b.head_local for b in arm.data.bones])
    assert len(heads) >= 3 and np.max(np.hypot(heads[:, 0], heads[:, 1])) < 0.03


def test_a_coarse_mesh_rigs_through_its_faces(addon, capfd):
    """Eight vertices round a tube, rings 1.5 radii apart (as neuron meshes come): the
    vertices alone are too few to cut; the faces are sampled, every vertex is weighted,
    and the report says how much of the scan the skeleton reaches with which slabs."""
    obj = tube_mesh("coarse", radius=0.08, length=1.0, rings=9, segments=8)
    assert len(obj.data.vertices) == 72
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    out = capfd.readouterr().out
    assert "% of the points reached, slabs 1.5 spacings of " in out, out
    arm = obj.slice_rig.armature
    assert arm is not None and len(arm.data.bones) >= 2
    np.testing.assert_allclose(vertex_weights(obj), 1.0, atol=2e-3)  # groups store weights coarsely
    # the bones run along the tube's axis (z), not across it
    heads = np.array([arm.matrix_world @ b.head_local for b in arm.data.bones])
    assert np.max(np.hypot(heads[:, 0], heads[:, 1])) < 0.03


def test_step_by_step_on_a_vertex_only_cloud(addon, capfd):
    obj = sample_object("y_branch", 3000)
    select_only(obj)

    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    preview = obj.slice_rig.skeleton
    assert preview is not None and preview.hide_render and preview.show_in_front
    tubes = preview.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    assert len(tubes.polygons) > 0 and preview.data.materials[0].diffuse_color[0] > 0.9, "drawn as orange tubes"
    preview.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh_clear()
    nodes = len(obj.slice_rig["nodes"]) // 3
    assert len(preview.data.edges) == nodes - 1  # one tree: the y has no loops
    assert len(preview.data.vertices) == nodes + len(obj.slice_rig["slice_radius"])
    degree = np.bincount(np.asarray(obj.slice_rig["edges"]), minlength=nodes)
    assert int(np.sum(degree >= 3)) >= 1 and int(np.sum(degree == 1)) == 3, "a Y has one fork and three ends"
    assert obj.slice_rig.state == "EXTRACTED" and obj.slice_rig.armature is None
    assert not preview.hide_get(), "after Extract the preview is what shows the skeleton"
    assert "3000 points" in capfd.readouterr().out

    assert bpy.ops.object.slice_rig_build() == {"FINISHED"}
    arm = obj.slice_rig.armature
    assert arm.type == "ARMATURE" and arm.slice_rig.source == obj
    n_bones = len(arm.data.bones)
    assert n_bones >= 3
    roots = [b for b in arm.data.bones if b.parent is None]
    assert len(roots) == 1, "one tree, one root bone"
    heads = np.array([arm.matrix_world @ b.head_local for b in arm.data.bones])
    middle = 0.5 * (heads.min(axis=0) + heads.max(axis=0))
    assert np.linalg.norm(np.array(arm.matrix_world.translation) - middle) < 0.5, "the rig's origin is by its bones"
    lo, hi = obj.bound_box[0], obj.bound_box[6]
    assert np.all(heads > np.array(lo) - 0.05) and np.all(heads < np.array(hi) + 0.05), "bones inside the scan"
    assert len(obj.vertex_groups) == 0, "Build does not bind"

    assert bpy.ops.object.slice_rig_bind() == {"FINISHED"}
    deforming = [b.name for b in arm.data.bones if b.use_deform]
    assert [g.name for g in obj.vertex_groups] == deforming
    assert len(deforming) >= n_bones - 1, "at most a control root bone gets no group"
    mod = obj.modifiers[-1]
    assert mod.type == "ARMATURE" and mod.object == arm
    assert not mod.use_deform_preserve_volume, "linear skinning, as glTF, FBX and engines skin"
    assert obj.parent == arm
    total = vertex_weights(obj)
    assert np.allclose(total, 1.0, atol=4 / 1024), "every point's weights sum to 1"
    assert f"{n_bones} bones" in capfd.readouterr().out

    # Edit the armature: drop a leaf bone and rename another; Rebind follows, no extract.
    leaf = next(b.name for b in arm.data.bones if not b.children)
    renamed = next(b.name for b in arm.data.bones if b.name != leaf and b.use_deform)
    select_only(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    arm.data.edit_bones.remove(arm.data.edit_bones[leaf])
    arm.data.edit_bones[renamed].name = "renamed_bone"
    bpy.ops.object.mode_set(mode="OBJECT")
    select_only(arm)  # the armature stands for its scan
    assert bpy.ops.object.slice_rig_rebind() == {"FINISHED"}
    names = [g.name for g in obj.vertex_groups]
    assert leaf not in names and "renamed_bone" in names and renamed not in names
    assert len(names) == len(deforming) - 1
    assert np.allclose(vertex_weights(obj), 1.0, atol=4 / 1024)

    select_only(obj)
    assert bpy.ops.object.slice_rig_remove() == {"FINISHED"}
    assert [o.name for o in bpy.data.objects] == [obj.name]
    assert len(obj.vertex_groups) == 0 and len(obj.modifiers) == 0 and obj.parent is None
    assert len(bpy.data.armatures) == 0 and sorted(bpy.data.meshes.keys()) == [obj.data.name]
    assert obj.slice_rig.state == "NONE" and "nodes" not in obj.slice_rig


def test_a_skeleton_stored_per_point_by_an_earlier_release_still_rebinds(addon):
    """Earlier releases stored each point's own slice list (point_ptr, point_idx); a .blend
    saved then rebinds to the same weights, and the next extraction stores groups again."""
    obj = sample_object("tube", 2000)
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}

    def weights() -> dict:
        names = {vg.index: vg.name for vg in obj.vertex_groups}
        return {(v.index, names[e.group]): round(e.weight, 3) for v in obj.data.vertices for e in v.groups}

    before = weights()
    g = obj.slice_rig
    group, ptr, idx = (np.asarray(g[k], np.int64) for k in ("point_group", "group_ptr", "group_idx"))
    counts = np.diff(ptr)[group]
    g["point_ptr"] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    g["point_idx"] = np.concatenate([idx[ptr[k]:ptr[k + 1]] for k in group]).astype(np.int32)
    for key in ("point_group", "group_ptr", "group_idx"):
        del g[key]
    assert bpy.ops.object.slice_rig_rebind() == {"FINISHED"}
    assert weights() == before
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    assert "point_group" in obj.slice_rig and "point_idx" not in obj.slice_rig


def test_preserve_volume_is_a_setting_that_rebind_applies(addon):
    obj = sample_object("tube", 2000)
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    assert not obj.modifiers[-1].use_deform_preserve_volume
    bpy.context.scene.slice_rig.preserve_volume = True
    assert bpy.ops.object.slice_rig_rebind() == {"FINISHED"}
    assert obj.modifiers[-1].type == "ARMATURE" and obj.modifiers[-1].use_deform_preserve_volume


def test_auto_on_a_mesh_with_faces_keeps_user_data_and_reruns_cleanly(addon):
    obj = tube_mesh()
    mine = obj.vertex_groups.new(name="my_group")
    mine.add([0, 1, 2], 0.5, "REPLACE")
    obj.modifiers.new("My Subsurf", "SUBSURF")
    select_only(obj)

    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    arm = obj.slice_rig.armature
    first_bones = sorted(b.name for b in arm.data.bones)
    assert len(first_bones) >= 3, "a 10-radii tube at 2.5 radii per bone"
    assert [m.name for m in obj.modifiers][0] == "My Subsurf" and obj.modifiers[-1].type == "ARMATURE"

    # Re-run with other settings: same armature object, groups replaced, user data kept.
    bpy.context.scene.slice_rig.bone_length = 5.0
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    assert obj.slice_rig.armature == arm
    assert len([o for o in bpy.data.objects if o.type == "ARMATURE"]) == 1
    assert not [o for o in bpy.data.objects if o.name.endswith("_skeleton")], "no preview left once bound"
    assert len(arm.data.bones) < len(first_bones), "longer bones, fewer of them"
    groups = [g.name for g in obj.vertex_groups]
    assert groups[0] == "my_group" and sorted(groups[1:]) == sorted(b.name for b in arm.data.bones if b.use_deform)
    assert [m.type for m in obj.modifiers] == ["SUBSURF", "ARMATURE"]
    assert [v.groups[0].weight for v in obj.data.vertices[:3]] == [0.5] * 3

    assert bpy.ops.object.slice_rig_remove() == {"FINISHED"}
    assert [g.name for g in obj.vertex_groups] == ["my_group"]
    assert [m.name for m in obj.modifiers] == ["My Subsurf"]
    assert [o.name for o in bpy.data.objects] == [obj.name]


def test_several_selected_objects_are_each_rigged(addon, capfd):
    a = sample_object("tube", 2000, "tube_a")
    b = sample_object("bent_tube", 2500, "tube_b")
    cam = link(bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera")))
    select_only(a, b, cam)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    for obj in (a, b):
        assert obj.slice_rig.state == "BOUND" and len(obj.slice_rig.armature.data.bones) >= 2
    out = capfd.readouterr()
    assert "tube_a: 2000 points" in out.out and "tube_b: 2500 points" in out.out
    assert "Skipped 'Camera' is a Camera" in out.out + out.err


def test_point_cloud_object_extracts_and_builds_but_cannot_bind(addon):
    if getattr(bpy.types, "PointCloud", None) is None:
        pytest.skip("this Blender has no Point Cloud objects")
    obj = sample_object("tube", 2000, "cloud")
    select_only(obj)
    bpy.ops.object.convert(target="POINTCLOUD")
    obj = bpy.context.active_object
    assert obj.type == "POINTCLOUD" and len(obj.data.points) == 2000
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    assert bpy.ops.object.slice_rig_build() == {"FINISHED"}
    assert len(obj.slice_rig.armature.data.bones) >= 2
    refused("bind", "Convert > Mesh")


# ------------------------------------------------------------------------- bad inputs


def test_polls_explain_why_they_are_greyed_out(addon):
    assert "Select a mesh or point cloud" in poll_error("extract")

    cam = link(bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera")))
    select_only(cam)
    for op in ("extract", "auto"):
        assert "'Camera' is a Camera: select a mesh or point cloud" in poll_error(op)

    obj = sample_object("tube", 2000)
    select_only(obj)
    assert "run Extract Skeleton first" in poll_error("build")
    assert "run Build Armature first" in poll_error("bind")
    assert "use Bind first" in poll_error("rebind")
    assert "Nothing to remove" in poll_error("remove")

    bpy.ops.object.mode_set(mode="EDIT")
    for op in OPS:
        assert "Switch to Object Mode first" in poll_error(op)
    bpy.ops.object.mode_set(mode="OBJECT")


@pytest.mark.parametrize(
    "points, message",
    [
        (np.zeros((0, 3)), "has no points"),
        (np.random.default_rng(0).random((50, 3)), "Only 50 points"),
        (np.where(np.arange(3000)[:, None] == 7, np.nan, make_sample("tube", "clean", 3000).points),
         "1 of 3000 points have NaN"),
        (np.c_[np.random.default_rng(0).random((500, 2)), np.zeros(500)], "on one plane"),
    ],
    ids=["empty", "too-few", "nan", "flat"],
)
def test_bad_scans_give_their_error_and_change_nothing(addon, points, message):
    obj = cloud_object(points, "bad")
    obj.vertex_groups.new(name="keep_me")
    select_only(obj)
    for op in ("extract", "auto"):
        assert "'bad'" in refused(op, message), "the message names the object"


def test_one_bad_object_in_a_batch_stops_the_batch_before_anything_is_written(addon):
    good = sample_object("tube", 2000, "good")
    bad = cloud_object(np.zeros((0, 3)), "empty")
    select_only(good, bad)
    refused("auto", "'empty'")


def test_a_users_vertex_group_named_like_a_bone_is_never_overwritten(addon):
    obj = sample_object("tube", 2000)
    select_only(obj)
    bpy.ops.object.slice_rig_extract()
    bpy.ops.object.slice_rig_build()
    taken = next(b.name for b in obj.slice_rig.armature.data.bones if b.use_deform)
    obj.vertex_groups.new(name=taken).add([0], 0.25, "REPLACE")
    refused("bind", f"vertex group.*{taken}.*rename")
    assert obj.data.vertices[0].groups[0].weight == 0.25


def test_settings_the_extractor_rejects_are_reported_and_change_nothing(addon):
    from slice_rig.panels.properties import ADVANCED

    if "max_points" not in ADVANCED:
        pytest.skip("no Plane Points setting in this version of the extractor")
    obj = sample_object("tube", 2000)
    select_only(obj)
    bpy.context.scene.slice_rig.max_points = 10
    refused("auto", "at least 2000 points")


# ------------------------------------------------------------- background work, cancel


def _started_worker(obj, rig: bool):
    """What the modal operator does on a click: read the scan, start the worker thread."""
    job = steps.Job(bpy.context, [obj], bpy.context.scene.slice_rig, rig=rig)
    worker = background.Worker(job)
    worker.start()
    return job, worker


def test_cancel_stops_the_worker_and_leaves_the_scene_untouched(addon):
    """Esc in the modal operator calls Worker.cancel(); the bpy module has no window to
    send Esc, so the test drives the same Worker the modal handler drives."""
    obj = sample_object("quadruped", 20000)
    obj.vertex_groups.new(name="keep_me")
    select_only(obj)
    before = snapshot()
    job, worker = _started_worker(obj, rig=True)
    deadline = time.monotonic() + 60
    while job.fraction < 0.05 and not worker.done and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not worker.done, "the extraction ended before it could be cancelled"
    worker.cancel()
    worker.join(30)
    assert worker.done and isinstance(worker.error, Cancelled), worker.error
    assert job.fraction < 0.9, "cancel stopped the work, it did not run to the end"
    assert snapshot() == before


def test_a_finished_worker_writes_the_rig_and_refuses_an_object_moved_meanwhile(addon):
    obj = sample_object("y_branch", 3000)
    select_only(obj)
    job, worker = _started_worker(obj, rig=True)
    assert steps.BUSY == set(), "only the modal operator marks scans busy"
    worker.join(120)
    assert worker.error is None and worker.done

    obj.location.x += 1.0  # the viewport stays live: the user moved the scan meanwhile
    bpy.context.view_layer.update()
    before = snapshot()
    with pytest.raises(SliceRigError, match="'y_branch' was edited or moved while Slice Rig worked"):
        job.write(bpy.context)
    assert snapshot() == before

    obj.location.x -= 1.0
    bpy.context.view_layer.update()
    outcomes, _ = job.write(bpy.context)
    assert obj.slice_rig.state == "BOUND" and len(obj.slice_rig.armature.data.bones) == outcomes[0].bones


def test_busy_scans_grey_out_every_step(addon):
    obj = sample_object("tube", 2000)
    select_only(obj)
    steps.BUSY.add(obj.name)
    try:
        for op in OPS:
            assert "Slice Rig is still working on tube (Esc cancels)" in poll_error(op)
    finally:
        steps.BUSY.clear()


def test_invoked_headless_the_extractors_run_blocking(addon):
    """No event loop runs in background mode, so a modal handler would never get a timer."""
    obj = sample_object("tube", 2000)
    select_only(obj)
    assert bpy.app.background
    assert bpy.ops.object.slice_rig_extract("INVOKE_DEFAULT") == {"FINISHED"}
    assert obj.slice_rig.state == "EXTRACTED"
    assert bpy.ops.object.slice_rig_auto("INVOKE_DEFAULT") == {"FINISHED"}
    assert obj.slice_rig.state == "BOUND"


# ------------------------------------------------------------------------------- undo


def test_undo_restores_the_scene_before_the_rig(addon):
    """Headless Blender starts without an undo stack (wm_files: only `if (!G.background)`);
    ed.undo_push creates it, and an operator called with undo=True pushes its own step,
    as a click in the UI does. Then ed.undo works in the bpy module too."""
    obj = tube_mesh()
    obj.vertex_groups.new(name="mine")
    select_only(obj)
    bpy.ops.ed.undo_push(message="before Slice Rig")
    before = snapshot()
    assert bpy.ops.object.slice_rig_auto("EXEC_DEFAULT", True) == {"FINISHED"}
    assert snapshot() != before
    assert bpy.ops.ed.undo() == {"FINISHED"}
    assert snapshot() == before
    obj = bpy.data.objects["tube"]  # undo reloads the data: old Python references are stale
    assert obj.slice_rig.armature is None and "group_idx" not in obj.slice_rig
    assert bpy.ops.ed.redo() == {"FINISHED"}
    obj = bpy.data.objects["tube"]
    assert obj.slice_rig.state == "BOUND" and obj.slice_rig.armature is not None
    assert len(obj.slice_rig["point_group"]) == len(obj.data.vertices), "the stored slices come back too"


# ------------------------------------------------------------------ installed extension


def test_auto_rig_runs_from_the_installed_extension_zip(installed_blender):
    """The operators work as `bl_ext.user_default.slice_rig` too (relative imports only),
    from a zip that holds the add-on and the core it uses (no command line, samples or
    file readers)."""
    out = installed_blender(
        """
        import numpy as np
        for name in (".pipeline", ".core.samples", ".core.pointio"):
            result.setdefault("shipped", []).append(importlib.util.find_spec(MODULE + name) is not None)
        # a scanned tube: 2000 points on a bent cylinder
        rng = np.random.default_rng(0)
        t, a = rng.random(2000), rng.random(2000) * 2 * np.pi
        axis = np.stack([np.zeros(2000), 0.4 * np.sin(2 * t), 2.0 * t], axis=1)
        points = axis + 0.15 * np.stack([np.cos(a), np.sin(a), np.zeros(2000)], axis=1)
        mesh = bpy.data.meshes.new("scan")
        mesh.from_pydata(points.tolist(), [], [])
        obj = bpy.data.objects.new("scan", mesh)
        bpy.context.scene.collection.objects.link(obj)
        for o in bpy.context.view_layer.objects:
            o.select_set(o is obj)
        bpy.context.view_layer.objects.active = obj
        result["auto"] = sorted(bpy.ops.object.slice_rig_auto())
        result["bones"] = len(obj.slice_rig.armature.data.bones)
        result["groups"] = len(obj.vertex_groups)  # the deforming bones: all but the root
        result["operator_module"] = bpy.types.OBJECT_OT_slice_rig_auto.__module__
        result["display"] = obj.slice_rig.armature.data.display_type
        prefs = bpy.context.preferences.addons[MODULE].preferences
        prefs.bone_display, prefs.in_front = "WIRE", False
        bpy.ops.object.slice_rig_remove()
        bpy.ops.object.slice_rig_auto()
        arm = obj.slice_rig.armature
        result["display_pref"] = [arm.data.display_type, arm.show_in_front]
        bpy.ops.preferences.addon_disable(module=MODULE)
        """
    )
    res = out["result"]
    assert res["shipped"] == [False, False, False], "the zip ships the command line's modules"
    assert res["auto"] == ["FINISHED"]
    assert res["display"] == "STICK", "the preference's default bone display"
    assert res["display_pref"] == ["WIRE", False], "a new armature follows the user's preference"
    assert res["bones"] >= 2 and res["groups"] >= res["bones"] - 1
    assert res["operator_module"].startswith("bl_ext.user_default.slice_rig.")


# ------------------------------------------------------------------------------- panels


class _Layout:
    """Stands in for UILayout (panels cannot draw without a window): records what a
    panel shows and checks each property and operator exists."""

    def __init__(self, log):
        self.log = log

    def __getattr__(self, name):  # use_property_split and friends
        return None

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def _sub(self, *args, **kw):
        return _Layout(self.log)

    column = row = box = _sub

    def separator(self, **kw):
        pass

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, f"panel shows unknown property {name}"
        self.log.append(("prop", kw.get("text", data.bl_rna.properties[name].name), self.use_property_split))

    def operator(self, idname, **kw):
        sub, op = idname.split(".")
        assert hasattr(getattr(bpy.ops, sub), op), idname
        self.log.append(("operator", idname))

    def label(self, text="", **kw):
        self.log.append(("label", text))


def test_sidebar_panels_show_the_settings_and_every_step(addon):
    from types import SimpleNamespace

    obj = sample_object("tube", 2000)
    select_only(obj)
    log = []
    for panel in (bpy.types.VIEW3D_PT_slice_rig_main, bpy.types.VIEW3D_PT_slice_rig_advanced):
        assert panel.bl_space_type == "VIEW_3D" and panel.bl_region_type == "UI" and panel.bl_category == "Slice Rig"
        panel.draw(SimpleNamespace(layout=_Layout(log)), bpy.context)
    shown = [entry[1] for entry in log]
    for op in OPS:
        assert f"object.slice_rig_{op}" in shown
    for label in ("Slice Thickness", "Angle Step", "Bone Length", "Preserve Volume"):
        assert label in shown
    # labels beside a value get some 40% of the default sidebar: "Bone Length (radii)",
    # "Merge Junctions" and "Smoothing Passes" were cut there, "Slice Thickness" fits
    split = [entry[1] for entry in log if entry[0] == "prop" and entry[2] is not False]
    assert all(len(label) <= 15 and label not in ("Merge Junctions", "Smoothing Passes") for label in split), split
    assert "Not Rigged" in shown, "the active scan's state"
    assert bpy.types.VIEW3D_PT_slice_rig_advanced.bl_parent_id == "VIEW3D_PT_slice_rig_main"

# SPDX-License-Identifier: GPL-3.0-or-later
"""Faults and bad inputs against the operators and `python -m slice_rig rig`, as the most
demanding user meets them: linked duplicates, parented and far-away scans, skeletons gone
stale, orphaned rigs; batches into the scans' own folder, re-runs, crashes and Ctrl-C.
Each asserts the outcome a user sees and that nothing of theirs changed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import bpy
import numpy as np
import pytest
from mathutils import Vector

from slice_rig.core.pointio import write_ply
from slice_rig.core.samples import make_sample
from slice_rig.pipeline import demo
from test_operators import glb_json, refused, sample_object, select_only, world_vertices

OUTPUTS = (".abc", ".blend", ".glb", ".json")


# ------------------------------------------------------------------------- operators


def test_linked_duplicates_are_refused_with_how_to_fix_and_nothing_changes(addon):
    obj = sample_object("tube", 2000)
    twin = obj.copy()  # Alt+D: a second object on the same mesh
    bpy.context.scene.collection.objects.link(twin)
    select_only(obj)
    refused("auto", "shares its mesh .* Make Single User")
    twin.data = twin.data.copy()  # made single-user: now it rigs, and only this object gets weights
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    assert len(obj.vertex_groups) > 0 and len(twin.vertex_groups) == 0


def test_the_rig_follows_the_scans_own_parent(addon):
    obj = sample_object("tube", 2000)
    holder = bpy.data.objects.new("holder", None)
    bpy.context.scene.collection.objects.link(holder)
    obj.parent = holder
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    arm = obj.slice_rig.armature
    assert obj.parent == holder and arm.parent == holder
    rest = world_vertices(obj)
    holder.location = (2.0, -1.0, 0.5)
    bpy.context.view_layer.update()
    moved = world_vertices(obj, evaluated=True)
    # moving the parent carries scan and rig along together: no deformation, a plain shift
    assert np.abs(moved - rest - np.array([2.0, -1.0, 0.5])).max() < 1e-4


def test_a_scan_far_from_the_origin_keeps_its_bones(addon):
    near = sample_object("y_branch", 3000, "near")
    select_only(near)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    far = sample_object("y_branch", 3000, "far")
    far.location = (1e7, 0.0, 0.0)
    select_only(far)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    near_arm, far_arm = near.slice_rig.armature, far.slice_rig.armature
    assert len(far_arm.data.bones) == len(near_arm.data.bones)
    lengths = sorted(b.length for b in far_arm.data.bones)
    np.testing.assert_allclose(lengths, sorted(b.length for b in near_arm.data.bones), rtol=0.02)
    # and at rest the far scan stays where it is (float32 bone matrices near their own origin)
    assert np.abs(world_vertices(far, evaluated=True) - world_vertices(far)).max() < 1e-2


def test_a_far_scan_read_by_slice_rig_keeps_its_shape_and_vertices_that_lost_it_are_refused(addon):
    points = make_sample("tube", "clean", 3000).points + np.array([1e7, 0.0, 0.0])
    kept = demo.link_cloud(bpy, "far_scan", points)  # how the batch and the demo load a file
    np.testing.assert_allclose(world_vertices(kept), points, rtol=0, atol=0.5)  # the origin's float32 step
    assert np.ptp(np.asarray([v.co.x for v in kept.data.vertices])) > 0.1, "the shape survived"
    select_only(kept)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    # vertices stored at x = 1e7 themselves (as an importer without an offset does)
    mesh = bpy.data.meshes.new("far_vertices")
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", points.astype(np.float32).ravel())
    obj = bpy.data.objects.new("far_vertices", mesh)
    bpy.context.scene.collection.objects.link(obj)
    select_only(obj)
    refused("auto", "single-precision coordinates step by 1.*lost their shape")


def test_extracting_again_after_an_edit_stores_the_new_skeleton_whole(addon):
    """Blender keeps an ID-property array's length when another array is assigned to it:
    Rig Selected after bending an extracted tube stored the new, longer skeleton into the
    old one's arrays and crashed Blender. Now the rig follows the bent tube, and a shorter
    skeleton is stored whole too."""
    from slice_rig.operators import blender_io as io

    obj = sample_object("tube", 2000)
    select_only(obj)
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    before = len(io.load_skeleton(obj).nodes)
    co = world_vertices(obj)
    bent = co + np.stack([co[:, 2] ** 2, np.zeros(len(co)), np.zeros(len(co))], axis=1)  # 1 sideways at the top
    obj.data.vertices.foreach_set("co", bent.astype(np.float32).ravel())
    obj.data.update()
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    stored = io.load_skeleton(obj)
    assert len(stored.nodes) != before and len(stored.radius) == len(stored.nodes) > stored.edges.max()
    arm = obj.slice_rig.armature
    tips = np.array([arm.matrix_world @ b.tail_local for b in arm.data.bones])
    assert tips[:, 0].max() > 0.8  # the bones reach the bent top
    obj.data.vertices.foreach_set("co", co.astype(np.float32).ravel())  # straight again: fewer nodes
    obj.data.update()
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    stored = io.load_skeleton(obj)
    assert len(stored.nodes) == before and len(stored.radius) == before > stored.edges.max()


def test_a_skeleton_stored_damaged_is_refused_until_extracted_again(addon):
    """A .blend saved after such a second extraction holds arrays of different sizes (the
    radii of one skeleton, the nodes of another): Build refuses it by name, and a new
    extraction mends it."""
    obj = sample_object("tube", 2000)
    select_only(obj)
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    radius = np.asarray(obj.slice_rig["radius"])
    del obj.slice_rig["radius"]
    obj.slice_rig["radius"] = radius[:-3]  # as the old store left it
    refused("build", "stored skeleton is damaged .* run Extract Skeleton again")
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    assert bpy.ops.object.slice_rig_build() == {"FINISHED"}


def test_a_skeleton_gone_stale_after_editing_vertices_is_refused(addon):
    obj = sample_object("tube", 2000)
    select_only(obj)
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    obj.data.vertices[5].co += Vector((0.0, 0.0, 0.3))  # an edit that keeps the vertex count
    refused("build", "was edited since its skeleton was extracted")
    obj.data.vertices[5].co -= Vector((0.0, 0.0, 0.3))
    assert bpy.ops.object.slice_rig_build() == {"FINISHED"}
    obj.data.vertices[5].co += Vector((0.0, 0.0, 0.3))
    with pytest.raises(RuntimeError, match="was edited since its skeleton was extracted"):
        bpy.ops.object.slice_rig_bind()
    assert len(obj.vertex_groups) == 0


def test_an_orphaned_armature_preview_and_skin_can_be_removed(addon):
    obj = sample_object("tube", 2000)
    select_only(obj)
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    obj.slice_rig.show_skeleton = True  # the preview goes once bound: the sidebar's toggle brings it back
    names = [obj.slice_rig.armature.name, obj.slice_rig.skeleton.name, obj.slice_rig.skin.name]
    bpy.data.objects.remove(obj)  # the scan is deleted; its rig stays behind
    bpy.context.view_layer.update()
    select_only(*(bpy.data.objects[n] for n in names))
    assert bpy.ops.object.slice_rig_remove() == {"FINISHED"}
    assert not any(n in bpy.data.objects for n in names)


def test_the_panels_own_angle_step_limit_is_accepted(addon):
    obj = sample_object("tube", 2000)
    select_only(obj)
    bpy.context.scene.slice_rig.angle_step = 0.5  # stored as float32: 0.49999999
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}


# ---------------------------------------------------------------------------- the batch


@pytest.fixture
def scans(tmp_path):
    folder = tmp_path / "scans"
    folder.mkdir()
    for shape in ("tube", "y_branch", "bent_tube"):
        sample = make_sample(shape, "clean", 3000)
        write_ply(folder / f"{shape}.ply", sample.points, sample.normals)
    return folder


def _rig(*args, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "slice_rig", "rig", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=dict(os.environ))


def _in_the_foreground() -> None:
    """Ctrl-C reaches the batch as in a terminal: a shell starts a command it runs in the
    background (`tools/test.sh &`, a CI step) with SIGINT ignored, and children inherit that."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "slice_rig", "rig", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ), preexec_fn=_in_the_foreground)


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _wait_for_worker(proc: subprocess.Popen, out: Path) -> list[int]:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        workers = _children(proc.pid)
        if workers and any(p.name.startswith(".slice_rig-") for p in out.iterdir()):
            time.sleep(2.0)  # well into the file
            return workers
        time.sleep(0.1)
    raise AssertionError("no worker started")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _sets(out: Path) -> dict[str, list[str]]:
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.startswith(".") or n.endswith(".blend1")], names
    stems = {}
    for n in names:
        stems.setdefault(Path(n).stem, []).append(Path(n).suffix)
    for stem, exts in stems.items():
        assert sorted(exts) == sorted(OUTPUTS), f"{stem}: an incomplete set {exts}"
    return stems


def test_an_output_folder_holding_the_scans_is_refused_before_any_work(scans):
    before = {p.name: p.read_bytes() for p in scans.iterdir()}
    (scans / "tube.json").write_text('{"mine": true}')  # the user's own file beside the scan
    run = _rig(scans, "--out", scans)
    assert run.returncode == 2 and "holds the input" in run.stderr and "Choose another --out" in run.stderr
    assert {p.name: p.read_bytes() for p in scans.iterdir() if p.name != "tube.json"} == before
    assert (scans / "tube.json").read_text() == '{"mine": true}'


def test_rerunning_into_the_same_folder_leaves_one_whole_set_per_file_and_no_stale_outputs(scans, tmp_path):
    out = tmp_path / "out"
    assert _rig(scans / "tube.ply", scans / "y_branch.ply", "--out", out, "--jobs", 2).returncode == 0
    assert _rig(scans / "tube.ply", "--out", out, "--jobs", 1).returncode == 0
    assert set(_sets(out)) == {"tube", "y_branch"}, "no .blend1 backups, no temporary folders"
    (scans / "y_branch.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nend_header\n1 2\n")
    run = _rig(scans / "y_branch.ply", "--out", out)
    assert run.returncode == 1 and run.stdout.startswith("FAILED y_branch.ply: ")
    assert set(_sets(out)) == {"tube"}, "the failing file's outputs from the earlier run are gone"


def test_bad_scans_in_a_batch_fail_by_name_and_the_others_are_rigged(scans, tmp_path):
    bad = make_sample("tube", "clean", 3000).points
    bad[3] = np.nan
    write_ply(scans / "nan.ply", bad)
    (tmp_path / "elsewhere.mtl").write_text("newmtl m\n")
    (scans / "outside.obj").write_text("mtllib ../elsewhere.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out = tmp_path / "out"
    run = _rig(scans, "--out", out, "--jobs", 2)
    assert run.returncode == 1
    lines = run.stdout.splitlines()
    assert any(ln.startswith("FAILED nan.ply: ") and "NaN or infinite" in ln for ln in lines), run.stdout
    assert any(ln.startswith("FAILED outside.obj: ") and "--allow-external" in ln for ln in lines), run.stdout
    assert set(_sets(out)) == {"tube", "y_branch", "bent_tube"}


def test_a_crashing_worker_fails_its_file_and_the_batch_goes_on_with_one_job(scans, tmp_path):
    out = tmp_path / "out"
    proc = _start(scans, "--out", out, "--jobs", 1)
    (worker,) = _wait_for_worker(proc, out)
    os.kill(worker, signal.SIGKILL)  # as a segfault or the out-of-memory killer would
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 1, stdout + stderr
    lines = stdout.splitlines()
    assert lines[0].startswith("FAILED bent_tube.ply: worker process failed"), stdout
    assert len(lines) == 3 and all(ln.startswith("[") for ln in lines[1:]), stdout
    assert set(_sets(out)) == {"tube", "y_branch"}


@pytest.mark.parametrize("how, jobs", [(signal.SIGINT, 1), (signal.SIGTERM, 2)], ids=["ctrl-c", "sigterm"])
def test_an_interrupted_batch_stops_at_once_and_leaves_only_whole_sets(scans, tmp_path, how, jobs):
    out = tmp_path / "out"
    proc = _start(scans, "--out", out, "--jobs", jobs)
    workers = _wait_for_worker(proc, out)
    proc.send_signal(how)
    start = time.monotonic()
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout + stderr
    assert time.monotonic() - start < 20, "the batch stops promptly"
    assert "interrupted" in stderr
    _sets(out)  # whole sets only, nothing temporary
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "the workers were stopped too"


def test_a_mesh_without_normals_exports_smooth_with_its_vertices_shared(addon, tmp_path):
    """An OBJ with no `vn` lines, or an OFF, comes in smooth: the .glb keeps one vertex per
    scan vertex instead of splitting every flat face's corners."""
    rings, seg = 41, 24
    a = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    co = [(0.1 * np.cos(t), 0.1 * np.sin(t), z) for z in np.linspace(0, 1, rings) for t in a]
    quads = [(r * seg + j + 1, r * seg + (j + 1) % seg + 1, (r + 1) * seg + (j + 1) % seg + 1, (r + 1) * seg + j + 1)
             for r in range(rings - 1) for j in range(seg)]
    path = tmp_path / "tube.obj"
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in co) + "".join(f"f {a} {b} {c} {d}\n" for a, b, c, d in quads))
    obj = demo.load_scan(bpy, str(path), 0)
    assert all(poly.use_smooth for poly in obj.data.polygons)
    arm = demo.auto_rig(bpy, obj)
    demo.export_glb(bpy, obj, arm, tmp_path / "tube.glb")
    gltf = glb_json(tmp_path / "tube.glb")
    positions = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    assert positions["count"] == len(co), f"{positions['count']} exported vertices for {len(co)}"


def test_a_mesh_another_rig_deforms_is_refused_until_that_modifier_is_applied_or_off(addon):
    """A rigged character imported with its armature: its mesh's own vertices are not the
    shape on screen. Rigging them would fit a shape nobody sees and deform the mesh twice,
    so it is refused, saying how to go on; applied or switched off, it rigs. Slice Rig's
    own Armature modifier never counts (rigging again after binding)."""
    obj = sample_object("tube", 2000)
    rig = bpy.data.objects.new("their_rig", bpy.data.armatures.new("their_rig"))
    bpy.context.scene.collection.objects.link(rig)
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = rig
    select_only(obj)
    for op in ("auto", "extract"):
        refused(op, "already deformed by the armature 'their_rig' \\(modifier 'Armature'\\).*apply that modifier")
    mod.show_viewport = False  # still deforms the renders
    refused("auto", "already deformed by the armature 'their_rig'")
    mod.show_render = False
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}  # bound: our own modifier is no other rig's
    assert bpy.ops.object.slice_rig_remove() == {"FINISHED"}
    mod.show_viewport = mod.show_render = True
    select_only(obj)
    assert bpy.ops.object.modifier_apply(modifier="Armature") == {"FINISHED"}
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    assert [m.type for m in obj.modifiers] == ["ARMATURE"] and obj.modifiers[0].object != rig


def test_a_mesh_its_shape_keys_bend_is_refused_until_they_are_applied_or_off(addon):
    """Shape keys move what is shown off the mesh's own vertices (its Basis, which is what
    Slice Rig reads): a key with a weight is refused, saying how to go on; at 0 or muted
    the Basis rigs; applied, the shape as shown rigs."""
    obj = sample_object("tube", 2000)
    obj.shape_key_add(name="Basis")
    bent = obj.shape_key_add(name="Bent")
    co = world_vertices(obj)
    co[:, 0] += co[:, 2] ** 2  # the tube bent sideways
    bent.data.foreach_set("co", co.astype(np.float32).ravel())
    bent.value = 1.0
    select_only(obj)
    for op in ("auto", "extract"):
        refused(op, "is shaped by its shape key 'Bent'.*Apply All Shape Keys")
    bent.mute = True
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    bent.mute, bent.value = False, 0.0
    assert bpy.ops.object.slice_rig_extract() == {"FINISHED"}
    bent.value = 1.0
    assert bpy.ops.object.shape_key_remove(all=True, apply_mix=True) == {"FINISHED"}
    assert bpy.ops.object.slice_rig_auto() == {"FINISHED"}
    np.testing.assert_allclose(world_vertices(obj), co, atol=1e-5)  # the bent shape was rigged


def test_a_skinned_gltf_comes_in_standing_as_its_rig_poses_it():
    """RiggedFigure.glb: a skinned mesh whose own vertices are the bind pose (a T-pose,
    lying along -Y once its armature is gone). It comes in as its rig poses it, standing
    1.47 tall along +Z with its arms down, vertex for vertex within 2.5 cm (of 1.47 m) of
    what Slice Rig's own reader gives."""
    from slice_rig.core.pointio import read_scan

    path = Path(__file__).resolve().parents[3] / "shared" / "data" / "RiggedFigure.glb"
    if not path.is_file():
        pytest.skip(f"{path} is not here (the shared test data lives beside the repository)")
    obj = demo.load_scan(bpy, str(path), 0)
    scene = world_vertices(obj)
    assert [o.type for o in bpy.context.scene.objects] == ["MESH"] and not obj.modifiers
    assert abs(np.ptp(scene[:, 2]) - 1.47) < 0.01 and np.ptp(scene[:, 0]) < 0.6, np.ptp(scene, axis=0)
    ours = read_scan(path).points @ demo.UP_ROTATIONS["y"].T
    assert np.abs(scene - ours).max() < 0.025


@pytest.mark.parametrize("up, scene_axis", [("auto", 2), ("y", 2), ("z", 1)])
def test_the_up_axis_turns_the_scene_and_the_json_stays_in_the_files_frame(tmp_path, up, scene_axis):
    """A y-up OBJ (the format's convention) of a tube standing along the file's +y: with
    --up auto or y it stands along Blender's +Z; --up z keeps the file's axes (the tube
    lies along Blender's Y). The skeleton JSON is in the file's frame either way."""
    import json

    from slice_rig.core.pointio import read_scan
    from slice_rig.core.skeleton import extract_skeleton
    from slice_rig.pipeline import batch

    tube = make_sample("tube", "clean", 3000).points[:, [0, 2, 1]] * [1, 1, -1]  # its axis along +y
    path = tmp_path / "tube.obj"
    path.write_text("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in tube))
    result = batch.rig_file(str(path), str(tmp_path), up=up)
    assert result.error is None, result.error
    scene = world_vertices(bpy.data.objects["tube"])
    assert int(np.argmax(np.ptp(scene, axis=0))) == scene_axis
    if scene_axis == 2:
        assert scene[:, 2].min() > -0.01, "it stands up (+y of the file is +Z), not upside down"
    nodes = np.array(json.loads((tmp_path / "tube.json").read_text())["nodes"])
    direct = extract_skeleton(read_scan(path).points).nodes  # what `skeleton` writes
    assert int(np.argmax(np.ptp(nodes, axis=0))) == 1, "the JSON runs along the file's y"
    np.testing.assert_allclose(nodes.min(axis=0), direct.min(axis=0), atol=0.02)
    np.testing.assert_allclose(nodes.max(axis=0), direct.max(axis=0), atol=0.02)

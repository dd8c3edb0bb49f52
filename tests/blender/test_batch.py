# SPDX-License-Identifier: GPL-3.0-or-later
"""`python -m slice_rig rig`: the headless batch, run as a user runs it (a subprocess of
this interpreter, so the same bpy), in worker processes. One corrupt file
fails on its own line; the good ones are still written; the exit status says so."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from slice_rig.core.pointio import write_ply
from slice_rig.core.samples import make_sample
from test_operators import glb_json

GOOD = ("tube", "y_branch", "bent_tube")
OUTPUTS = ("abc", "blend", "glb", "json")


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scans")
    for shape in GOOD:
        sample = make_sample(shape, "clean", 4000)
        write_ply(folder / f"{shape}.ply", sample.points, sample.normals)
    (folder / "corrupt.ply").write_bytes(bytes(range(256)) * 8)
    (folder / "notes.txt").write_text("not a scan: folders are filtered by extension")
    return folder


def _rig(*args, timeout=120) -> subprocess.CompletedProcess:
    # The subprocess inherits this environment: PYTHONPATH (slice_rig) and the tests'
    # own BLENDER_USER_RESOURCES. A hang (bpy 4.5 at exit) fails through the timeout.
    return subprocess.run([sys.executable, "-m", "slice_rig", "rig", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=dict(os.environ))


@pytest.mark.parametrize("jobs", [2, 1])
def test_batch_folder_with_a_corrupt_file(scans, tmp_path, jobs):
    out = tmp_path / "out"
    run = _rig(scans, "--out", out, "--jobs", jobs)
    assert run.returncode == 1, run.stdout + run.stderr
    lines = run.stdout.splitlines()
    assert len(lines) == 4, run.stdout  # one line per file, Blender's own output is on stderr
    failed = [ln for ln in lines if ln.startswith("FAILED ")]
    assert len(failed) == 1 and failed[0].startswith("FAILED corrupt.ply: "), run.stdout
    for shape in GOOD:
        assert any(ln.startswith("[") and f"] {shape}.ply: " in ln and " bones, 4000 points, " in ln
                   for ln in lines), run.stdout
    written = sorted(p.name for p in out.iterdir())
    assert written == sorted(f"{s}.{ext}" for s in GOOD for ext in OUTPUTS), written
    for shape in GOOD:
        skeleton = json.loads((out / f"{shape}.json").read_text())
        assert set(skeleton) == {"nodes", "edges", "radius"}
        assert len(skeleton["nodes"]) == len(skeleton["radius"]) >= 2 and skeleton["edges"]
        assert (out / f"{shape}.glb").read_bytes()[:4] == b"glTF"
        assert (out / f"{shape}.blend").stat().st_size > 0


def test_batch_all_good_exits_zero(scans, tmp_path):
    out = tmp_path / "out"
    run = _rig(scans / "tube.ply", "--out", out, "--jobs", 2)  # one file: in-process
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.startswith("[1/1] tube.ply: "), run.stdout
    assert sorted(p.name for p in out.iterdir()) == [f"tube.{ext}" for ext in OUTPUTS]


def _alembic_frames(path: Path, frames) -> list[np.ndarray]:
    """World positions of the one mesh in an Alembic file at `frames`, read back by Blender."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.alembic_import(filepath=str(path))
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    out = []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        mesh = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        out.append(co.reshape(-1, 3))
    return out


# A stand-in for the Blender binary (none on the test machines): the bpy module's
# interpreter taking Blender's command line. Like Blender's own Python it cannot import
# slice_rig until the worker's --python-expr puts the package's folder on its path.
STAND_IN = f"""#!{sys.executable}
import os, sys
args = sys.argv[1:]
with open(os.path.join(os.path.dirname(__file__), "calls"), "a") as log:
    log.write(" ".join(args[:1]) + "\\n")
import bpy
if args == ["--version"]:
    print("Blender", bpy.app.version_string)
    sys.exit(0)
assert args[:5] == ["-b", "--factory-startup", "--python-exit-code", "1", "--python-expr"], args
sys.path[:] = [p for p in sys.path if not os.path.exists(os.path.join(p or ".", "slice_rig"))]
exec(compile(args[5], "<python-expr>", "exec"), {{"__name__": "__main__"}})
"""


def test_workers_in_a_blender_binary_rig_an_animated_point_cache(scans, tmp_path):
    """`slice-rig rig ... --blender PATH` rigs in the Blender binary at PATH, which finds
    Slice Rig where this command found it (a checkout or a pip install, any folder name);
    the command itself runs without bpy."""
    blender = tmp_path / "bin" / "blender"
    blender.parent.mkdir()
    blender.write_text(STAND_IN)
    blender.chmod(0o755)
    out = tmp_path / "out"
    no_bpy = "import sys; sys.modules['bpy'] = None; from slice_rig.__main__ import main; sys.exit(main())"
    run = subprocess.run([sys.executable, "-c", no_bpy, "rig", str(scans / "tube.ply"), str(scans / "y_branch.ply"),
                          "--out", str(out), "--jobs", "2", "--animate", "--points-only", "--blender", str(blender)],
                         capture_output=True, text=True, timeout=240, env=dict(os.environ))
    assert run.returncode == 0, run.stdout + run.stderr
    calls = sorted((blender.parent / "calls").read_text().split())
    assert calls == ["--version", "-b", "-b"], "asked its version once, then two workers ran in it"
    assert sorted(ln.split("] ")[1].split(":")[0] for ln in run.stdout.splitlines()) == ["tube.ply", "y_branch.ply"]
    rest, swung = _alembic_frames(out / "y_branch.abc", (1, 7))
    assert len(rest) == 4000, "every scan point is in the point cache"
    moved = np.linalg.norm(swung - rest, axis=1)
    assert moved.max() > 0.05 and np.median(moved) < moved.max(), "the cycle moves the limbs, not everything"


@pytest.mark.parametrize("what, said", [("missing", "no such executable file"), ("not_blender", "is not Blender"),
                                        ("old", "is Blender 3.6; Slice Rig needs 4.2 or newer")])
def test_a_wrong_blender_binary_is_refused_before_any_work(scans, tmp_path, what, said):
    binary = tmp_path / what
    if what != "missing":
        answer = "Blender 3.6.5" if what == "old" else "Python 3.11"
        binary.write_text(f"#!/bin/sh\necho '{answer}'\n")
        binary.chmod(0o755)
    out = tmp_path / "out"
    run = _rig(scans / "tube.ply", "--out", out, "--blender", binary)
    assert run.returncode == 2 and run.stderr.startswith("error: --blender ") and said in run.stderr, run.stderr
    assert not out.exists(), "nothing is written"


def test_a_point_scan_goes_out_as_its_closed_skin_surface(scans, tmp_path):
    """By default the .glb and .abc of a point scan carry its skin surface (triangles,
    which engines skin), bound to the same bones; the .blend keeps the points rigged too."""
    from slice_rig.core.surface import boundary_edges
    from slice_rig.operators.blender_io import read_faces

    out = tmp_path / "out"
    assert _rig(scans / "tube.ply", "--out", out, "--jobs", 1).returncode == 0
    gltf = glb_json(out / "tube.glb")
    prim = gltf["meshes"][0]["primitives"][0]
    assert prim.get("mode", 4) == 4 and "JOINTS_0" in prim["attributes"]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.alembic_import(filepath=str(out / "tube.abc"))
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    tris = read_faces(obj)
    assert tris is not None and boundary_edges(tris) == 0, "the cache holds the closed skin"


def test_formats_pick_the_outputs_and_the_fbx_holds_the_deform_bones_at_scale(scans, tmp_path):
    """`--formats glb,fbx`: the .json, .glb and .fbx only. The FBX, read back by Blender's
    importer, has the deform bones and one root (on the ground under the body, not a
    spike out of it), the skin bound to them, the scan's size in metres (scale 1 on every
    object) and the animation. With --controls basic the exports still hold the deform
    bones only."""
    out = tmp_path / "out"
    run = _rig(scans / "y_branch.ply", "--out", out, "--jobs", 1, "--formats", "glb,fbx", "--animate",
               "--controls", "basic")
    assert run.returncode == 0, run.stdout + run.stderr
    assert sorted(p.name for p in out.iterdir()) == ["y_branch.fbx", "y_branch.glb", "y_branch.json"]
    bones = len(json.loads((out / "y_branch.json").read_text())["nodes"])
    assert bones > 3
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.import_scene.fbx(filepath=str(out / "y_branch.fbx")) == {"FINISHED"}
    (arm,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    (mesh,) = [o for o in bpy.data.objects if o.type == "MESH"]
    roots = [b for b in arm.data.bones if b.parent is None]
    assert [b.name for b in roots] == ["root"], "one root, the parent of every chain"
    assert not any(b.name.startswith(("CTRL-", "MCH-")) for b in arm.data.bones), "no controls in the FBX"
    glb_nodes = {n.get("name", "") for n in glb_json(out / "y_branch.glb")["nodes"]}
    assert "root" in glb_nodes and not any(n.startswith(("CTRL-", "MCH-")) for n in glb_nodes), "nor in the glTF"
    assert {g.name for g in mesh.vertex_groups} <= {b.name for b in arm.data.bones} and len(mesh.vertex_groups) >= 3
    assert all(tuple(o.scale) == pytest.approx((1, 1, 1)) for o in (arm, mesh))
    co = np.empty(len(mesh.data.vertices) * 3, np.float32)
    mesh.data.vertices.foreach_get("co", co)
    m = np.array(mesh.matrix_world)
    world = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    sample = make_sample("y_branch", "clean", 4000).points
    np.testing.assert_allclose(np.ptp(world, axis=0), np.ptp(sample, axis=0), rtol=0.02, atol=0.005)
    root = [arm.matrix_world @ roots[0].head_local, arm.matrix_world @ roots[0].tail_local]
    assert all(abs(p.z - world[:, 2].min()) < 0.01 for p in root), "the root lies on the ground"
    assert arm.animation_data is not None and arm.animation_data.action is not None


def test_unknown_formats_are_refused_before_any_work(scans, tmp_path):
    run = _rig(scans / "tube.ply", "--out", tmp_path / "out", "--formats", "glb,usd")
    assert run.returncode == 2 and "--formats takes a comma-separated list of blend, glb, fbx, abc" in run.stderr
    assert not (tmp_path / "out").exists()


def test_without_animation_the_point_cache_is_the_rest_pose(scans, tmp_path):
    out = tmp_path / "out"
    assert _rig(scans / "tube.ply", "--out", out, "--jobs", 1, "--points-only").returncode == 0
    (rest,) = _alembic_frames(out / "tube.abc", (1,))
    sample = make_sample("tube", "clean", 4000).points
    assert np.abs(np.sort(rest, axis=0) - np.sort(sample, axis=0)).max() < 1e-4


def test_up_auto_stands_a_four_legged_scan_on_its_feet(tmp_path):
    """The sample dog written lying with its up along the file's +y (a PLY is taken as
    stored, z up): `--up auto` finds that its legs hang down only with +y up, turns it and
    rigs it again; the .json skeleton stays in the file's own frame."""
    from slice_rig.pipeline.demo import UP_ROTATIONS

    points = make_sample("quadruped", "clean", 8000).points
    in_file = points @ UP_ROTATIONS["y"]  # scene = R @ file, so these rows are the file's
    write_ply(tmp_path / "dog.ply", in_file)
    out = tmp_path / "out"
    run = _rig(tmp_path / "dog.ply", "--out", out, "--jobs", 1, "--formats", "blend", timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "stood on its legs: the file's +y axis is up" in run.stdout
    nodes = np.array(json.loads((out / "dog.json").read_text())["nodes"])
    lo, hi = in_file.min(axis=0), in_file.max(axis=0)
    assert np.all(nodes >= lo - 0.05) and np.all(nodes <= hi + 0.05), "the skeleton is in the file's frame"
    bpy.ops.wm.open_mainfile(filepath=str(out / "dog.blend"))
    (arm,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    feet = [b for b in arm.data.bones if b.name.startswith("leg_") and not b.children]
    assert len(feet) == 4 and all((arm.matrix_world @ b.tail_local).z < 0.05 for b in feet), "it stands on four feet"
